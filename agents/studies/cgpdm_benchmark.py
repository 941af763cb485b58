"""The CGPDM's costs: fit for P training sequences, batched open-loop rollouts, ``encode``, peak memory.

    result = run_cgpdm_benchmark(CGPDMBenchmarkConfig(sizes=(5, 10, 20)))
    print(report_cgpdm_benchmark(result))  # Markdown tables with the issue's targets

On P = ``sizes`` sequences of N = ``horizon`` + 1 rows (D = 192, d = 3): the lifted pendulum "cloth"
(:func:`cgpdm.benchmarks.benchmark_sequences`, E = 1) or, with ``cloth``, the PyBullet cloth at
R = 90° (E = 2). Cases, each in a fresh interpreter (:func:`agents.studies.isolated.run_isolated`) so
that its peak resident memory (``ru_maxrss``, which also sees torch's allocations) is its own:

- ``fit:P``: fit wall time (s), L-BFGS iterations and loss evaluations, one loss+gradient (best of 3, s),
  final loss, open-loop error on ``n_test`` held-out sequences (mean node distance, m), peak RSS and its
  growth during the fit (MB); the fit at P = :data:`ROLLOUT_MODEL_P` is always run and its model saved;
- ``rollout:B``: B open-loop rollouts of ``horizon`` steps of that model, latent only and decoding every
  step (wall s, best of ``repeats``), peak RSS growth (MB);
- ``encode``: ``encode`` of the held-out meshes (wall s, best of ``repeats``), decode(encode(y)) error
  beside a rank-3 PCA reconstruction and the nearest training mesh (m), encode(decode(x)) round trips.

"peak RSS Δ" is the growth during the measured work over the process's peak after imports and data
loading. Timings are wall clock; on a shared machine they are noisy. The command line is
``scripts/bench_cgpdm.py``.
"""

from __future__ import annotations

import functools
import platform
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import torch
from tqdm.auto import tqdm

from agents.studies.isolated import peak_rss_mb, run_isolated, serve_case
from cgpdm import CGPDM, mean_node_distance
from cgpdm.benchmarks import benchmark_sequences
from cgpdm.metrics import open_loop_error
from cloth_gym.utils import check_int, check_seed, show_progress

TARGET_FIT_10_S = 30.0
TARGET_ROLLOUT_LATENT_S = 0.5
TARGET_ROLLOUT_DECODE_S = 3.0
ROLLOUT_MODEL_P = 10
"""The fit whose model the rollout and encode cases load."""
TEST_SEED_OFFSET = 1000
"""Held-out sequences use ``seed + TEST_SEED_OFFSET``."""
STRUCTURES = ("advanced", "naive")
MODULE = "agents.studies.cgpdm_benchmark"
"""This module's name: the cases run as ``python -m MODULE`` (:func:`agents.studies.isolated.run_isolated`)."""


@dataclass(frozen=True)
class CGPDMBenchmarkConfig:
    """Settings of :func:`run_cgpdm_benchmark` (the flags of ``scripts/bench_cgpdm.py``).

    ``cloth``: PyBullet cloth data instead of the lifted pendulum; ``threads``: torch/OpenMP threads per case;
    ``sizes``: numbers P of training sequences; ``structure``: the CGPDM's; ``balance``: λ as text (a float
    or ``"auto"``; None: the model's default); ``max_iter``: L-BFGS iterations (None: fit's default);
    ``batch_sizes``: rollout batches B; ``horizon``: rollout steps T; ``n_test``: held-out sequences;
    ``repeats``: timed repeats of rollouts and encoding (best kept); ``device``: torch device; ``seed``:
    data, model and rollout-control seed (held-out data: ``seed + TEST_SEED_OFFSET``)."""

    cloth: bool = False
    threads: int = 1
    sizes: tuple[int, ...] = (5, 10, 20)
    structure: str = "advanced"
    balance: str | None = None
    max_iter: int | None = None
    batch_sizes: tuple[int, ...] = (1, 1024)
    horizon: int = 100
    n_test: int = 5
    repeats: int = 3
    device: str = "cpu"
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("sizes", "batch_sizes"):
            values = tuple(check_int(v, name, minimum=1) for v in getattr(self, name))
            if not values:
                raise ValueError(f"{name} must hold at least one count")
            object.__setattr__(self, name, values)
        for name in ("threads", "horizon", "n_test", "repeats"):
            object.__setattr__(self, name, check_int(getattr(self, name), name, minimum=1))
        if self.max_iter is not None:
            object.__setattr__(self, "max_iter", check_int(self.max_iter, "max_iter", minimum=0))
        if self.structure not in STRUCTURES:
            raise ValueError(f"structure must be one of {list(STRUCTURES)}, got {self.structure!r}")
        if self.balance is not None and self.balance != "auto":
            try:
                float(self.balance)
            except ValueError:
                raise ValueError(f"balance must be a number or 'auto', got {self.balance!r}") from None
        object.__setattr__(self, "seed", check_seed(self.seed))
        check_seed(self.seed + TEST_SEED_OFFSET, "seed + TEST_SEED_OFFSET")  # the held-out data's seed

    @property
    def cases(self) -> list[str]:
        """The cases in run order: the rollout model's fit first when ``sizes`` lacks it, every fit, rollout, encode."""
        fits = [f"fit:{P}" for P in self.sizes]
        if ROLLOUT_MODEL_P not in self.sizes:
            fits.insert(0, f"fit:{ROLLOUT_MODEL_P}")
        return fits + [f"rollout:{B}" for B in self.batch_sizes] + ["encode"]


@dataclass
class CGPDMBenchmarkResult:
    """``source``: the data in words; ``fits`` (per ``sizes``), ``rollouts`` (per ``batch_sizes``) and ``encode``:
    the cases' dicts (keys as in :func:`case_fit`, :func:`case_rollout`, :func:`case_encode`)."""

    config: CGPDMBenchmarkConfig
    source: str
    fits: list[dict[str, Any]]
    rollouts: list[dict[str, Any]]
    encode: dict[str, Any] | None = None
    environment: str = field(default_factory=lambda: (f"torch {torch.__version__}, "
                                                      f"{platform.processor() or platform.machine()}"))


# ---------------------------------------------------------------------------- cases (in the child)


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def _load_data(workdir: Path) -> dict[str, list[np.ndarray]]:
    with np.load(workdir / "data.npz") as npz:
        return {key: list(npz[key]) for key in npz.files}


def _model_kwargs(config: CGPDMBenchmarkConfig) -> dict[str, Any]:
    kwargs: dict[str, Any] = {"structure": config.structure, "seed": config.seed, "device": config.device}
    if config.balance is not None:
        kwargs["balance"] = config.balance if config.balance == "auto" else float(config.balance)
    return kwargs


def case_fit(workdir: Path, P: int, config: CGPDMBenchmarkConfig) -> dict[str, Any]:
    """Fit on the first ``P`` training sequences: time (s), iterations, loss evaluations, one loss+gradient
    (s), final loss, held-out open-loop error (m), peak RSS and its growth (MB); saves the model at
    P = :data:`ROLLOUT_MODEL_P`."""
    data = _load_data(workdir)
    Ys, Us = data["Y_train"][:P], data["U_train"][:P]
    model = CGPDM(3, **_model_kwargs(config))
    fit_kwargs = {} if config.max_iter is None else {"max_iter": config.max_iter}
    rss_before = peak_rss_mb()
    start = time.perf_counter()
    model.fit(Ys, Us, progress=False, **fit_kwargs)
    _sync(config.device)
    fit_s = time.perf_counter() - start
    rss_peak = peak_rss_mb()
    per_eval = []
    for _ in range(3):
        model.zero_grad()
        start = time.perf_counter()
        model.loss().backward()
        _sync(config.device)
        per_eval.append(time.perf_counter() - start)
    error = open_loop_error(cast(Callable[..., np.ndarray], model.predict), data["Y_test"], data["U_test"],
                            mean_node_distance)
    if P == ROLLOUT_MODEL_P:
        model.save(workdir / "model.pt")
    return {"P": P, "N": int(sum(len(y) for y in Ys)), "fit_s": fit_s, "iterations": len(model.loss_history) - 1,
            "evals": model.n_loss_evaluations, "eval_s": min(per_eval), "final_loss": model.loss_history[-1],
            "test_error": error, "rss_delta_mb": rss_peak - rss_before, "rss_peak_mb": rss_peak}


def case_rollout(workdir: Path, B: int, config: CGPDMBenchmarkConfig) -> dict[str, Any]:
    """``B`` rollouts of ``horizon`` steps (held-out controls scaled by seeded factors in [0.8, 1.2]):
    best wall time (s) latent only and decoded, peak RSS growth (MB)."""
    data = _load_data(workdir)
    model = CGPDM.load(workdir / "model.pt", device=config.device)
    rng = np.random.default_rng(config.seed)
    pool = np.stack([u[:config.horizon] for u in data["U_test"]])  # [n_test, T, E]
    U = pool[rng.integers(len(pool), size=B)] * rng.uniform(0.8, 1.2, size=(B, 1, 1))
    model.rollout(U[:, :2])  # warm-up (allocator, kernels)
    rss_before = peak_rss_mb()
    result: dict[str, Any] = {"B": B, "T": config.horizon}
    for key, return_Y in (("latent_s", False), ("decode_s", True)):
        times = []
        for _ in range(config.repeats):
            start = time.perf_counter()
            model.rollout(U, return_Y=return_Y)
            _sync(config.device)
            times.append(time.perf_counter() - start)
        result[key] = min(times)
    result["rss_delta_mb"] = peak_rss_mb() - rss_before
    return result


def case_encode(workdir: Path, config: CGPDMBenchmarkConfig) -> dict[str, Any]:
    """``encode`` of the held-out meshes: best time (s), reconstruction errors (m), round trips, latent std."""
    data = _load_data(workdir)
    model = CGPDM.load(workdir / "model.pt", device=config.device)
    Y = np.concatenate(data["Y_test"])  # held-out meshes [M, D]
    times = []
    for _ in range(config.repeats):
        start = time.perf_counter()
        X = model.encode(Y)
        _sync(config.device)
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
            "pca_error": pca_reconstruction_error(Y_train, Y, model.latent_dim),
            "nearest_error": mean_node_distance(Y, nearest), "roundtrip_encoded": roundtrip["encoded"],
            "roundtrip_predicted": roundtrip["predicted"],
            "latent_std": float(np.concatenate(model.latent_trajectories).std(0).mean())}


def pca_reconstruction_error(Y_train: np.ndarray, Y: np.ndarray, d: int) -> float:
    """Reference for decode(encode(y)): mean node distance (m) of a rank-``d`` PCA reconstruction of ``Y``
    [M, D] in the principal directions of ``Y_train`` [N, D]."""
    mean = Y_train.mean(0)
    _, _, vt = np.linalg.svd(Y_train - mean, full_matrices=False)
    V = vt[:d]
    return mean_node_distance(Y, (Y - mean) @ V.T @ V + mean)


def run_case(case: str, settings: dict[str, Any]) -> dict[str, Any]:
    """One case (``"fit:P"``, ``"rollout:B"`` or ``"encode"``) on the data under ``settings["workdir"]``
    with ``settings["config"]`` (the fields of :class:`CGPDMBenchmarkConfig`)."""
    workdir, config = Path(settings["workdir"]), CGPDMBenchmarkConfig(**settings["config"])
    kind, _, value = case.partition(":")
    if kind == "fit":
        return case_fit(workdir, int(value), config)
    if kind == "rollout":
        return case_rollout(workdir, int(value), config)
    return case_encode(workdir, config)


# ---------------------------------------------------------------------------- driver


def write_data(workdir: Path, config: CGPDMBenchmarkConfig) -> str:
    """The training and held-out sequences as ``workdir/data.npz``; the data in words."""
    n_train = max([*config.sizes, ROLLOUT_MODEL_P])
    simulator = _cloth_simulator() if config.cloth else None
    Ys, Us, _ = benchmark_sequences(n_train, seed=config.seed, simulator=simulator)
    Yt, Ut, Yt_clean = benchmark_sequences(config.n_test, seed=config.seed + TEST_SEED_OFFSET, simulator=simulator)
    np.savez(workdir / "data.npz", Y_train=np.stack(Ys), U_train=np.stack(Us), Y_test=np.stack(Yt_clean),
             U_test=np.stack(Ut))
    return (f"PyBullet cloth (cloth_gym default config), R = 90°, A = 0.1 m, E = {Us[0].shape[1]}" if config.cloth
            else "lifted pendulum (cgpdm.benchmarks.SheetEmbedding, noise 2 mm), E = 1")


def _cloth_simulator() -> Callable[..., Any]:
    """PyBullet cloth (default ``ClothConfig``) at R = 90° under the paper's oscillation law."""
    from cloth_gym.data import collect_dataset  # pybullet's data collection only for cloth data

    return functools.partial(collect_dataset, 90.0)


def run_cgpdm_benchmark(config: CGPDMBenchmarkConfig) -> CGPDMBenchmarkResult:
    """Write the data to a temporary folder, then run every case (:attr:`CGPDMBenchmarkConfig.cases`) in its
    own interpreter (a progress bar on a terminal)."""
    settings: dict[str, Any] = {"config": asdict(config)}
    with tempfile.TemporaryDirectory(prefix="bench_cgpdm_") as tmp:
        settings["workdir"] = tmp
        source = write_data(Path(tmp), config)
        results = {case: run_isolated(MODULE, case, settings, config.threads)
                   for case in tqdm(config.cases, desc="benchmark cases", unit="case",
                                    disable=not show_progress(True))}
    return CGPDMBenchmarkResult(config, source, fits=[results[f"fit:{P}"] for P in config.sizes],
                                rollouts=[results[f"rollout:{B}"] for B in config.batch_sizes],
                                encode=results["encode"])


def _status(ok: bool) -> str:
    return "✅" if ok else "❌"


def report_cgpdm_benchmark(result: CGPDMBenchmarkResult) -> str:
    """The Markdown tables: fits (with the P = 10 target), rollouts (with the B = 1024 targets), encode."""
    config = result.config
    lines = [f"## CGPDM benchmark ({config.structure} structure, d = 3, D = 192)", "",
             f"Data: {result.source}; N_p = {config.horizon + 1} per sequence. Device: {config.device}, "
             f"{config.threads} thread(s); {result.environment}.", "",
             "| P | N | fit wall [s] | iterations | loss evals | loss+grad [ms] | final loss | "
             "open-loop test error [m] | peak RSS [MB] (Δ during fit) | target |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in result.fits:
        target = f"≤ {TARGET_FIT_10_S:.0f} s {_status(r['fit_s'] <= TARGET_FIT_10_S)}" if r["P"] == 10 else ""
        lines.append(f"| {r['P']} | {r['N']} | {r['fit_s']:.1f} | {r['iterations']} | {r['evals']} | "
                     f"{1e3 * r['eval_s']:.1f} | {r['final_loss']:.6g} | {r['test_error']:.4f} | "
                     f"{r['rss_peak_mb']:.0f} ({r['rss_delta_mb']:+.0f}) | {target} |")
    lines += ["", f"Open-loop rollouts (model fitted on P = {ROLLOUT_MODEL_P}), T = {config.horizon} steps, "
              "mean propagation:", "",
              "| B | latent only [s] | trajectories/s | with decoding every step [s] | trajectories/s | "
              "peak RSS Δ [MB] | target (B = 1024) |",
              "|---|---|---|---|---|---|---|"]
    for r in result.rollouts:
        target = ""
        if r["B"] == 1024:
            target = (f"latent ≤ {TARGET_ROLLOUT_LATENT_S} s {_status(r['latent_s'] <= TARGET_ROLLOUT_LATENT_S)}, "
                      f"decoded ≤ {TARGET_ROLLOUT_DECODE_S:.0f} s {_status(r['decode_s'] <= TARGET_ROLLOUT_DECODE_S)}")
        lines.append(f"| {r['B']} | {r['latent_s']:.4f} | {r['B'] / r['latent_s']:.0f} | {r['decode_s']:.4f} | "
                     f"{r['B'] / r['decode_s']:.0f} | {r['rss_delta_mb']:.0f} | {target} |")
    if result.encode is not None:
        lines += _encode_table(result.encode)
    return "\n".join(lines)


def _encode_table(enc: dict[str, Any]) -> list[str]:
    return ["", f"`encode` on {enc['M']} held-out meshes (model fitted on P = {ROLLOUT_MODEL_P}):", "",
            "| time [s] | ms per mesh | decode(encode(y)) error [m] | rank-3 PCA reconstruction [m] | "
            "nearest training mesh [m] | RMS(encode(decode(x)) − x), x = encode(y) | same, x = predicted | "
            "latent std |",
            "|---|---|---|---|---|---|---|---|",
            f"| {enc['encode_s']:.3f} | {1e3 * enc['encode_s'] / enc['M']:.2f} | "
            f"{enc['decode_encode_error']:.4f} | {enc['pca_error']:.4f} | {enc['nearest_error']:.4f} | "
            f"{enc['roundtrip_encoded']:.2e} | {enc['roundtrip_predicted']:.2e} | {enc['latent_std']:.3f} |",
            "", "y: held-out meshes; x = predicted: the model's open-loop latent predictions for the held-out "
            "controls; errors are mean node distances."]


if __name__ == "__main__":
    serve_case(run_case)
