"""Benchmark fits that scale past 20 trajectories: the exact :class:`cgpdm.CGPDM` against
:class:`cgpdm.SparseCGPDM` (``inducing=M``) on P training trajectories of the lifted pendulum
"cloth" (:func:`cgpdm.benchmarks.benchmark_sequences`: D = 192, E = 1, 101 rows each), d = 3.

For each P: fit CPU time (``time.process_time`` of the fit, one torch/OpenMP thread), peak memory
(growth of the peak resident set size, ``ru_maxrss``, over the process's peak after imports and
data generation; each fit runs in a fresh subprocess so that it sees torch's allocations too) and
the open-loop RMSE on ``--n-test`` held-out trajectories (mean over them of the RMSE of
``predict(U)`` against the noise-free observations), exact and sparse side by side. The exact
model is skipped above ``--max-exact`` trajectories (its O(N³) fit). Prints a Markdown table and
writes it to ``--out`` (atomically).

    python scripts/bench_scale.py --trajectories 5 10 --max-iter 30 --out outputs/bench_scale.md
    OMP_NUM_THREADS=1 python scripts/bench_scale.py --trajectories 5 10 20 50 --out docs/bench_scale.md  # full size

Issue targets: 50 trajectories (N ≈ 5,000) fitted in ≤ 2 min on one core; open-loop error
≤ 1.1× the exact model's at 20 trajectories.

Results: docs/bench_scale.md (written by the full-size command with ``--out docs/bench_scale.md``).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cloth_gym import cli
from cloth_gym.utils import atomic_open

REPO = Path(__file__).resolve().parents[1]
TARGET_FIT_50_S = 120.0
TARGET_ERROR_RATIO_20 = 1.1


MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trajectories", type=cli.integer(1, MAX_COUNT), nargs="+", default=[5, 10, 20, 50],
                        help="numbers of training trajectories P")
    parser.add_argument("--max-exact", type=cli.integer(1, MAX_COUNT), default=20, help="fit the exact model only up to this P")
    parser.add_argument("--inducing", type=cli.integer(1, MAX_COUNT), default=200, help="M, inducing inputs per GP of SparseCGPDM")
    parser.add_argument("--learn-inducing", action="store_true", help="optimise the inducing inputs too")
    parser.add_argument("--max-iter", type=cli.integer(0, MAX_COUNT), default=200, help="L-BFGS iterations (fit's default: 200)")
    parser.add_argument("--latent-dim", type=cli.integer(1, MAX_COUNT), default=3)
    parser.add_argument("--structure", default="advanced", choices=["advanced", "naive"])
    parser.add_argument("--n-test", type=cli.integer(1, MAX_COUNT), default=5, help="held-out trajectories")
    parser.add_argument("--seed", type=cli.seed(10_000), default=0)
    parser.add_argument("--threads", type=cli.integer(1, MAX_COUNT), default=1, help="torch / OpenMP threads per fit")
    parser.add_argument("--out", type=cli.output_file(), default=None, help="write the Markdown table here (atomically)")
    parser.add_argument("--case", help=argparse.SUPPRESS)  # internal: "exact:P" or "sparse:P", one fit
    return parser.parse_args(argv)


def _rss_mb() -> float:
    scale = 1 / 1024 if sys.platform != "darwin" else 1 / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale


@dataclass(frozen=True)
class FitSettings:
    """Every fit's settings: the flags the parent forwards to each ``--case`` subprocess."""

    latent_dim: int
    structure: str
    inducing: int
    learn_inducing: bool
    max_iter: int
    n_test: int
    seed: int
    threads: int


def run_case(case: str, fit: FitSettings) -> dict[str, Any]:
    """One fit (``case``: "exact:P" or "sparse:P") in this process (called in a subprocess): the measured
    numbers as a dict."""
    import numpy as np
    import torch

    from cgpdm import CGPDM, SparseCGPDM
    from cgpdm.benchmarks import benchmark_sequences
    from cgpdm.metrics import open_loop_error

    torch.set_num_threads(fit.threads)
    kind, P = case.split(":")
    P = int(P)
    Ys, Us, _ = benchmark_sequences(P, seed=fit.seed)
    Ys_test, Us_test, Ys_test_clean = benchmark_sequences(fit.n_test, seed=fit.seed + 10_000)
    del Ys_test
    if kind == "exact":
        model: Any = CGPDM(latent_dim=fit.latent_dim, structure=fit.structure, seed=fit.seed)
    else:
        model = SparseCGPDM(latent_dim=fit.latent_dim, structure=fit.structure, seed=fit.seed,
                            inducing=fit.inducing, learn_inducing=fit.learn_inducing)
    rss_before = _rss_mb()
    start = time.process_time()
    model.fit(Ys, Us, max_iter=fit.max_iter, progress=False)
    cpu = time.process_time() - start
    rss_peak = _rss_mb() - rss_before
    error = open_loop_error(model.predict, Ys_test_clean, Us_test)
    out = {"kind": kind, "P": P, "N": int(sum(len(y) for y in Ys)), "cpu_s": cpu, "iterations": model.n_iterations,
           "evaluations": model.n_loss_evaluations, "rss_mb": rss_peak, "error": error,
           "final_loss": float(model.loss_history[-1]) if model.loss_history else float("nan")}
    if kind == "sparse":
        out["M"] = list(model.n_inducing)
    assert np.isfinite(error)
    return out


def _subprocess_case(case: str, fit: FitSettings) -> dict[str, Any]:
    argv = [sys.executable, str(Path(__file__).resolve()), "--case", case, "--inducing", str(fit.inducing),
            "--max-iter", str(fit.max_iter), "--latent-dim", str(fit.latent_dim), "--structure", fit.structure,
            "--n-test", str(fit.n_test), "--seed", str(fit.seed), "--threads", str(fit.threads)]
    if fit.learn_inducing:
        argv.append("--learn-inducing")
    env = {**os.environ, "OMP_NUM_THREADS": str(fit.threads), "MKL_NUM_THREADS": str(fit.threads),
           "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    result = subprocess.run(argv, env=env, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"case {case} failed:\n{result.stderr[-4000:]}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def _fmt(value: float | None, spec: str) -> str:
    return "—" if value is None else format(value, spec)


def table(results: list[tuple[dict[str, Any] | None, dict[str, Any]]], fit: FitSettings) -> str:
    lines = [
        f"# Exact CGPDM vs SparseCGPDM (inducing = {fit.inducing}{', learned' if fit.learn_inducing else ''})",
        "",
        f"Lifted pendulum (D = 192, E = 1, 101 rows per trajectory), d = {fit.latent_dim}, {fit.structure}, "
        f"max_iter = {fit.max_iter}, {fit.threads} thread(s), seed {fit.seed}; open-loop RMSE on {fit.n_test} "
        f"held-out trajectories (noise-free targets); fit CPU = time.process_time of fit; peak RSS Δ = growth of "
        f"ru_maxrss during the fit. {platform.processor() or platform.machine()}, Python "
        f"{platform.python_version()}.",
        "",
        "| P | N | M (y, x) | exact fit CPU s (its) | sparse fit CPU s (its) | exact peak RSS Δ MB "
        "| sparse peak RSS Δ MB | exact RMSE | sparse RMSE | sparse / exact RMSE |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for exact, sparse in results:
        ratio = None if exact is None else sparse["error"] / exact["error"]
        exact_cpu = "—" if exact is None else f"{exact['cpu_s']:.1f} ({exact['iterations']})"
        lines.append(
            f"| {sparse['P']} | {sparse['N']} | {sparse['M'][0]}, {sparse['M'][1]} | {exact_cpu} "
            f"| {sparse['cpu_s']:.1f} ({sparse['iterations']}) | {_fmt(None if exact is None else exact['rss_mb'], '.0f')} "
            f"| {sparse['rss_mb']:.0f} | {_fmt(None if exact is None else exact['error'], '.4g')} "
            f"| {sparse['error']:.4g} | {_fmt(ratio, '.3f')} |")
    lines += ["", f"Targets: P = 50 fitted in ≤ {TARGET_FIT_50_S:.0f} s on one core; sparse / exact RMSE ≤ "
              f"{TARGET_ERROR_RATIO_20} at P = 20."]
    by_p = {s["P"]: (e, s) for e, s in results}
    if 50 in by_p:
        cpu = by_p[50][1]["cpu_s"]
        lines.append(f"- P = 50: sparse fit {cpu:.1f} CPU s: {'met' if cpu <= TARGET_FIT_50_S else 'NOT met'}.")
    if 20 in by_p and by_p[20][0] is not None:
        exact20, sparse20 = by_p[20]
        assert exact20 is not None
        r = sparse20["error"] / exact20["error"]
        lines.append(f"- P = 20: RMSE ratio {r:.3f}: {'met' if r <= TARGET_ERROR_RATIO_20 else 'NOT met'}.")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    fit = FitSettings(latent_dim=args.latent_dim, structure=args.structure, inducing=args.inducing,
                      learn_inducing=args.learn_inducing, max_iter=args.max_iter, n_test=args.n_test, seed=args.seed,
                      threads=args.threads)
    if args.case:
        print(json.dumps(run_case(args.case, fit)))
        return 0
    results = []
    for P in args.trajectories:
        exact = _subprocess_case(f"exact:{P}", fit) if P <= args.max_exact else None
        sparse = _subprocess_case(f"sparse:{P}", fit)
        results.append((exact, sparse))
        print(f"P = {P}: exact {exact and round(exact['cpu_s'], 1)} s, sparse {sparse['cpu_s']:.1f} s",
              file=sys.stderr, flush=True)
    text = table(results, fit)
    print(text, end="")
    if args.out is not None:
        with atomic_open(args.out, "w") as handle:
            handle.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
