"""Benchmark the CGPDM: fit cost for P = 5, 10, 20 sequences of N = 101 (D = 192, d = 3), batched
open-loop rollout throughput (B = 1 and 1024, T = 100; latent only and decoding every step),
``encode`` accuracy and time, and peak memory. Prints Markdown tables with the issue's targets.

    python scripts/bench_cgpdm.py                 # lifted pendulum "cloth" (D = 192, E = 1), 1 thread
    python scripts/bench_cgpdm.py --cloth         # PyBullet cloth, R = 90°, E = 2 (collects data first)
    python scripts/bench_cgpdm.py --threads 2 --sizes 10

Every case runs in a fresh subprocess so that its peak resident memory (``ru_maxrss``, which also
sees torch's allocations) can be reported; "peak RSS Δ" is the growth during the measured work
over the process's peak after imports and data loading. Timings are wall clock, best of
``--repeats`` for rollouts/encoding; on a shared machine they are noisy.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from cloth_gym import cli

REPO = Path(__file__).resolve().parents[1]

TARGET_FIT_10_S = 30.0
TARGET_ROLLOUT_LATENT_S = 0.5
TARGET_ROLLOUT_DECODE_S = 3.0
ROLLOUT_MODEL_P = 10


MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cloth", action="store_true", help="PyBullet cloth data (R = 90°) instead of the lifted pendulum")
    parser.add_argument("--threads", type=cli.integer(1, MAX_COUNT), default=1, help="torch / OpenMP threads per case (default 1 core)")
    parser.add_argument("--sizes", type=cli.integer(1, MAX_COUNT), nargs="+", default=[5, 10, 20], help="numbers of training sequences P")
    parser.add_argument("--structure", default="advanced", choices=["advanced", "naive"])
    parser.add_argument("--balance", default=None, help="λ (float or 'auto'); default: the model's default")
    parser.add_argument("--max-iter", type=cli.integer(0, MAX_COUNT), default=None, help="L-BFGS iterations; default: fit's default")
    parser.add_argument("--batch-sizes", type=cli.integer(1, MAX_COUNT), nargs="+", default=[1, 1024])
    parser.add_argument("--horizon", type=cli.integer(1, MAX_COUNT), default=100, help="rollout steps T")
    parser.add_argument("--n-test", type=cli.integer(1, MAX_COUNT), default=5, help="held-out sequences (prediction / encode accuracy)")
    parser.add_argument("--repeats", type=cli.integer(1, MAX_COUNT), default=3, help="timed repeats of rollouts and encoding (best kept)")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--seed", type=cli.seed(1000), default=0)
    parser.add_argument("--case", help=argparse.SUPPRESS)  # internal: run one case in this process
    parser.add_argument("--workdir", type=cli.output_dir(), help=argparse.SUPPRESS)
    return parser.parse_args(argv)


# ---------------------------------------------------------------------------- cases (subprocess side)


def _rss_mb() -> float:
    """Peak resident set size of this process so far, MB (Linux reports KiB)."""
    scale = 1 / 1024 if sys.platform != "darwin" else 1 / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale


def _sync(device: str) -> None:
    import torch

    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _load_data(workdir: Path) -> dict[str, list[np.ndarray]]:
    with np.load(workdir / "data.npz") as npz:
        return {key: list(npz[key]) for key in npz.files}


def _model_kwargs(structure: str, seed: int, device: str, balance: str | None) -> dict:
    kwargs = {"structure": structure, "seed": seed, "device": device}
    if balance is not None:
        kwargs["balance"] = balance if balance == "auto" else float(balance)
    return kwargs


def case_fit(workdir: Path, P: int, *, structure: str, seed: int, device: str, balance: str | None,
             max_iter: int | None) -> dict:
    from cgpdm import CGPDM, mean_node_distance
    from cgpdm.metrics import open_loop_error

    data = _load_data(workdir)
    Ys, Us = data["Y_train"][:P], data["U_train"][:P]
    model = CGPDM(3, **_model_kwargs(structure, seed, device, balance))
    fit_kwargs = {} if max_iter is None else {"max_iter": max_iter}
    rss_before = _rss_mb()
    start = time.perf_counter()
    model.fit(Ys, Us, progress=False, **fit_kwargs)
    _sync(device)
    fit_s = time.perf_counter() - start
    rss_peak = _rss_mb()
    per_eval = []
    for _ in range(3):
        model.zero_grad()
        start = time.perf_counter()
        model.loss().backward()
        _sync(device)
        per_eval.append(time.perf_counter() - start)
    error = open_loop_error(model.predict, data["Y_test"], data["U_test"], mean_node_distance)
    if P == ROLLOUT_MODEL_P:
        model.save(workdir / "model.pt")
    return {"P": P, "N": int(sum(len(y) for y in Ys)), "fit_s": fit_s, "iterations": len(model.loss_history) - 1,
            "evals": model.n_loss_evaluations, "eval_s": min(per_eval), "final_loss": model.loss_history[-1],
            "test_error": error, "rss_delta_mb": rss_peak - rss_before, "rss_peak_mb": rss_peak}


def case_rollout(workdir: Path, B: int, *, device: str, seed: int, horizon: int, repeats: int) -> dict:
    from cgpdm import CGPDM

    data = _load_data(workdir)
    model = CGPDM.load(workdir / "model.pt", device=device)
    rng = np.random.default_rng(seed)
    pool = np.stack([u[:horizon] for u in data["U_test"]])  # [n_test, T, E]
    U = pool[rng.integers(len(pool), size=B)] * rng.uniform(0.8, 1.2, size=(B, 1, 1))
    model.rollout(U[:, :2])  # warm-up (allocator, kernels)
    rss_before = _rss_mb()
    result = {"B": B, "T": horizon}
    for key, return_Y in (("latent_s", False), ("decode_s", True)):
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            model.rollout(U, return_Y=return_Y)
            _sync(device)
            times.append(time.perf_counter() - start)
        result[key] = min(times)
    result["rss_delta_mb"] = _rss_mb() - rss_before
    return result


def case_encode(workdir: Path, *, device: str, repeats: int) -> dict:
    import torch

    from cgpdm import CGPDM, mean_node_distance

    data = _load_data(workdir)
    model = CGPDM.load(workdir / "model.pt", device=device)
    Y = np.concatenate(data["Y_test"])  # held-out meshes [M, D]
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        X = model.encode(Y)
        _sync(device)
        times.append(time.perf_counter() - start)
    Y_back = model.decode(X)[0].cpu().numpy()
    # Round trips at held-out latents: encodings of held-out meshes, and the model's own open-loop
    # predictions for held-out controls (these may leave the training latents' support).
    T = len(data["Y_test"][0]) - 1
    X_pred, _ = model.rollout(np.stack([u[:T] for u in data["U_test"]]), return_Y=False)
    roundtrip = {}
    for key, X_at in (("encoded", X), ("predicted", X_pred.reshape(-1, model.latent_dim))):
        X_at = torch.as_tensor(X_at)
        X_round = model.encode(model.decode(X_at)[0])
        roundtrip[key] = float((X_round - X_at).square().mean().sqrt())
    Y_train = np.concatenate(data["Y_train"][:ROLLOUT_MODEL_P])
    nearest = Y_train[torch.cdist(torch.as_tensor(Y), torch.as_tensor(Y_train)).argmin(1).numpy()]
    return {"M": len(Y), "encode_s": min(times), "decode_encode_error": mean_node_distance(Y, Y_back),
            "pca_error": _pca_reconstruction_error(Y_train, Y, model.latent_dim),
            "nearest_error": mean_node_distance(Y, nearest), "roundtrip_encoded": roundtrip["encoded"],
            "roundtrip_predicted": roundtrip["predicted"],
            "latent_std": float(np.concatenate(model.latent_trajectories).std(0).mean())}


def _pca_reconstruction_error(Y_train: np.ndarray, Y: np.ndarray, d: int) -> float:
    """Reference for decode(encode(y)): mean node distance of a rank-d PCA reconstruction of Y."""
    from cgpdm import mean_node_distance

    mean = Y_train.mean(0)
    _, _, vt = np.linalg.svd(Y_train - mean, full_matrices=False)
    V = vt[:d]
    return mean_node_distance(Y, (Y - mean) @ V.T @ V + mean)


# ---------------------------------------------------------------------------- driver


def spawn(case: str, workdir: Path, forwarded: list[str], threads: int) -> dict:
    """Run one case in a fresh interpreter (with the flags ``forwarded``) with the thread limits set before
    torch loads."""
    env = dict(os.environ, OMP_NUM_THREADS=str(threads), MKL_NUM_THREADS=str(threads))
    proc = subprocess.run([sys.executable, __file__, "--case", case, "--workdir", str(workdir), *forwarded],
                          capture_output=True, text=True, env=env, cwd=REPO)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"benchmark case {case} failed:\n{proc.stderr[-3000:]}")
    return json.loads(lines[-1].removeprefix("RESULT "))


def write_data(workdir: Path, sizes: list[int], n_test: int, seed: int, cloth: bool) -> str:
    from cgpdm.benchmarks import benchmark_sequences

    n_train = max(sizes + [ROLLOUT_MODEL_P])
    simulator = _cloth_simulator() if cloth else None
    Ys, Us, _ = benchmark_sequences(n_train, seed=seed, simulator=simulator)
    Yt, Ut, Yt_clean = benchmark_sequences(n_test, seed=seed + 1000, simulator=simulator)
    np.savez(workdir / "data.npz", Y_train=np.stack(Ys), U_train=np.stack(Us), Y_test=np.stack(Yt_clean),
             U_test=np.stack(Ut))
    return (f"PyBullet cloth (cloth_gym default config), R = 90°, A = 0.1 m, E = {Us[0].shape[1]}" if cloth
            else "lifted pendulum (cgpdm.benchmarks.SheetEmbedding, noise 2 mm), E = 1")


def _cloth_simulator() -> Callable[..., Any]:
    """PyBullet cloth (default ``ClothConfig``) at R = 90° under the paper's oscillation law."""
    from cloth_gym.data import collect_dataset

    return functools.partial(collect_dataset, 90.0)


def _status(ok: bool) -> str:
    return "✅" if ok else "❌"


def report(source: str, fits: list[dict], rollouts: list[dict], enc: dict | None, *, structure: str,
           horizon: int, device: str, threads: int) -> str:
    import torch

    lines = [f"## CGPDM benchmark ({structure} structure, d = 3, D = 192)", "",
             f"Data: {source}; N_p = {horizon + 1} per sequence. Device: {device}, "
             f"{threads} thread(s); torch {torch.__version__}, {platform.processor() or platform.machine()}.", "",
             "| P | N | fit wall [s] | iterations | loss evals | loss+grad [ms] | final loss | "
             "open-loop test error [m] | peak RSS [MB] (Δ during fit) | target |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in fits:
        target = f"≤ {TARGET_FIT_10_S:.0f} s {_status(r['fit_s'] <= TARGET_FIT_10_S)}" if r["P"] == 10 else ""
        lines.append(f"| {r['P']} | {r['N']} | {r['fit_s']:.1f} | {r['iterations']} | {r['evals']} | "
                     f"{1e3 * r['eval_s']:.1f} | {r['final_loss']:.6g} | {r['test_error']:.4f} | "
                     f"{r['rss_peak_mb']:.0f} ({r['rss_delta_mb']:+.0f}) | {target} |")
    lines += ["", f"Open-loop rollouts (model fitted on P = {ROLLOUT_MODEL_P}), T = {horizon} steps, mean propagation:", "",
              "| B | latent only [s] | trajectories/s | with decoding every step [s] | trajectories/s | "
              "peak RSS Δ [MB] | target (B = 1024) |",
              "|---|---|---|---|---|---|---|"]
    for r in rollouts:
        target = ""
        if r["B"] == 1024:
            target = (f"latent ≤ {TARGET_ROLLOUT_LATENT_S} s {_status(r['latent_s'] <= TARGET_ROLLOUT_LATENT_S)}, "
                      f"decoded ≤ {TARGET_ROLLOUT_DECODE_S:.0f} s {_status(r['decode_s'] <= TARGET_ROLLOUT_DECODE_S)}")
        lines.append(f"| {r['B']} | {r['latent_s']:.4f} | {r['B'] / r['latent_s']:.0f} | {r['decode_s']:.4f} | "
                     f"{r['B'] / r['decode_s']:.0f} | {r['rss_delta_mb']:.0f} | {target} |")
    if enc is not None:
        lines += ["", f"`encode` on {enc['M']} held-out meshes (model fitted on P = {ROLLOUT_MODEL_P}):", "",
                  "| time [s] | ms per mesh | decode(encode(y)) error [m] | rank-3 PCA reconstruction [m] | "
                  "nearest training mesh [m] | RMS(encode(decode(x)) − x), x = encode(y) | same, x = predicted | "
                  "latent std |",
                  "|---|---|---|---|---|---|---|---|",
                  f"| {enc['encode_s']:.3f} | {1e3 * enc['encode_s'] / enc['M']:.2f} | "
                  f"{enc['decode_encode_error']:.4f} | {enc['pca_error']:.4f} | {enc['nearest_error']:.4f} | "
                  f"{enc['roundtrip_encoded']:.2e} | {enc['roundtrip_predicted']:.2e} | {enc['latent_std']:.3f} |",
                  "", "y: held-out meshes; x = predicted: the model's open-loop latent predictions for the held-out "
                  "controls; errors are mean node distances."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    if args.case:  # one case in this process (spawned by the driver below)
        import torch

        torch.set_num_threads(args.threads)
        kind, _, value = args.case.partition(":")
        if kind == "fit":
            result = case_fit(args.workdir, int(value), structure=args.structure, seed=args.seed, device=args.device,
                              balance=args.balance, max_iter=args.max_iter)
        elif kind == "rollout":
            result = case_rollout(args.workdir, int(value), device=args.device, seed=args.seed, horizon=args.horizon,
                                  repeats=args.repeats)
        else:
            result = case_encode(args.workdir, device=args.device, repeats=args.repeats)
        print("RESULT " + json.dumps(result))
        return
    from tqdm.auto import tqdm

    from cloth_gym.utils import show_progress

    cases = [f"fit:{P}" for P in args.sizes]
    if ROLLOUT_MODEL_P not in args.sizes:
        cases.insert(0, f"fit:{ROLLOUT_MODEL_P}")
    cases += [f"rollout:{B}" for B in args.batch_sizes] + ["encode"]
    forwarded = ["--threads", str(args.threads), "--structure", args.structure, "--horizon", str(args.horizon),
                 "--repeats", str(args.repeats), "--device", args.device, "--seed", str(args.seed)]
    if args.balance is not None:
        forwarded += ["--balance", args.balance]
    if args.max_iter is not None:
        forwarded += ["--max-iter", str(args.max_iter)]
    with tempfile.TemporaryDirectory(prefix="bench_cgpdm_") as tmp:
        workdir = Path(tmp)
        source = write_data(workdir, args.sizes, args.n_test, args.seed, args.cloth)
        results = {}
        for case in tqdm(cases, desc="benchmark cases", unit="case", disable=not show_progress(True)):
            results[case] = spawn(case, workdir, forwarded, args.threads)
    fits = [results[f"fit:{P}"] for P in args.sizes]
    rollouts = [results[f"rollout:{B}"] for B in args.batch_sizes]
    print(report(source, fits, rollouts, results["encode"], structure=args.structure, horizon=args.horizon,
                 device=args.device, threads=args.threads))


if __name__ == "__main__":
    main()
