"""Fits that scale past 20 trajectories: the exact :class:`cgpdm.CGPDM` against :class:`cgpdm.SparseCGPDM`.

    result = run_scale_benchmark(ScaleBenchmarkConfig(trajectories=(5, 10, 20, 50)))
    print(report_scale_benchmark(result), end="")

On P training trajectories of the lifted pendulum "cloth" (:func:`cgpdm.benchmarks.benchmark_sequences`:
D = 192, E = 1, 101 rows each), d = ``latent_dim``, for each P: fit CPU time (``time.process_time`` of
the fit, ``threads`` torch/OpenMP threads), peak memory (growth of the peak resident set size,
``ru_maxrss``, over the process's peak after imports and data generation; each fit runs in a fresh
interpreter, :func:`agents.studies.isolated.run_isolated`, so that it sees torch's allocations too) and
the open-loop RMSE on ``n_test`` held-out trajectories (mean over them of the RMSE of ``predict(U)``
against the noise-free observations), exact and sparse (``inducing`` = M) side by side. The exact
model is skipped above ``max_exact`` trajectories (its O(N³) fit).

Issue targets: 50 trajectories (N ≈ 5,000) fitted in ≤ 2 min on one core; open-loop error
≤ 1.1× the exact model's at 20 trajectories. The command line is ``scripts/bench_scale.py``.
"""

from __future__ import annotations

import platform
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, cast

import numpy as np

from agents.studies.isolated import peak_rss_mb, run_isolated, serve_case
from cgpdm import CGPDM, SparseCGPDM
from cgpdm.benchmarks import benchmark_sequences
from cgpdm.metrics import open_loop_error
from cloth_gym.utils import check_int, check_seed

TARGET_FIT_50_S = 120.0
TARGET_ERROR_RATIO_20 = 1.1
TEST_SEED_OFFSET = 10_000
"""Held-out trajectories use ``seed + TEST_SEED_OFFSET``."""
STRUCTURES = ("advanced", "naive")
KINDS = ("exact", "sparse")
MODULE = "agents.studies.scale_benchmark"
"""This module's name: each fit runs as ``python -m MODULE`` (:func:`agents.studies.isolated.run_isolated`)."""


@dataclass(frozen=True)
class FitSettings:
    """Every fit's settings (the child's): ``latent_dim`` d, the CGPDM ``structure``, ``inducing`` inputs per
    GP of the sparse model (``learn_inducing``: optimised too), L-BFGS ``max_iter``, ``n_test`` held-out
    trajectories, ``seed``, torch/OpenMP ``threads``."""

    latent_dim: int = 3
    structure: str = "advanced"
    inducing: int = 200
    learn_inducing: bool = False
    max_iter: int = 200
    n_test: int = 5
    seed: int = 0
    threads: int = 1

    def __post_init__(self) -> None:
        for name in ("latent_dim", "inducing", "n_test", "threads"):
            object.__setattr__(self, name, check_int(getattr(self, name), name, minimum=1))
        object.__setattr__(self, "max_iter", check_int(self.max_iter, "max_iter", minimum=0))
        if self.structure not in STRUCTURES:
            raise ValueError(f"structure must be one of {list(STRUCTURES)}, got {self.structure!r}")
        object.__setattr__(self, "seed", check_seed(self.seed))
        check_seed(self.seed + TEST_SEED_OFFSET, "seed + TEST_SEED_OFFSET")  # the held-out data's seed


@dataclass(frozen=True)
class ScaleBenchmarkConfig:
    """Settings of :func:`run_scale_benchmark` (the flags of ``scripts/bench_scale.py``): the numbers P of
    training ``trajectories``, the exact model up to ``max_exact`` of them, and the fits' settings."""

    trajectories: tuple[int, ...] = (5, 10, 20, 50)
    max_exact: int = 20
    fit: FitSettings = FitSettings()

    def __post_init__(self) -> None:
        values = tuple(check_int(P, "trajectories", minimum=1) for P in self.trajectories)
        if not values:
            raise ValueError("trajectories must hold at least one count")
        object.__setattr__(self, "trajectories", values)
        object.__setattr__(self, "max_exact", check_int(self.max_exact, "max_exact", minimum=1))


Row = tuple[dict[str, Any] | None, dict[str, Any]]


@dataclass
class ScaleBenchmarkResult:
    """Per P of ``config.trajectories``: (the exact fit's dict or None above ``max_exact``, the sparse fit's
    dict); keys as in :func:`run_case`."""

    config: ScaleBenchmarkConfig
    rows: list[Row]


def run_case(case: str, settings: dict[str, Any]) -> dict[str, Any]:
    """One fit, ``case`` = ``"exact:P"`` or ``"sparse:P"``, with ``settings`` (the fields of
    :class:`FitSettings`), in this process: kind, P, N, fit CPU s, iterations, loss evaluations, peak RSS
    growth (MB), held-out RMSE, final loss; the sparse fit also M (inducing inputs of the y and x GPs)."""
    fit = FitSettings(**settings)
    kind, P_text = case.split(":")
    if kind not in KINDS:
        raise ValueError(f"case must be 'exact:P' or 'sparse:P', got {case!r}")
    P = int(P_text)
    Ys, Us, _ = benchmark_sequences(P, seed=fit.seed)
    _, Us_test, Ys_test_clean = benchmark_sequences(fit.n_test, seed=fit.seed + TEST_SEED_OFFSET)
    model: CGPDM
    if kind == "exact":
        model = CGPDM(latent_dim=fit.latent_dim, structure=fit.structure, seed=fit.seed)
    else:
        model = SparseCGPDM(latent_dim=fit.latent_dim, structure=fit.structure, seed=fit.seed,
                            inducing=fit.inducing, learn_inducing=fit.learn_inducing)
    rss_before = peak_rss_mb()
    start = time.process_time()
    model.fit(Ys, Us, max_iter=fit.max_iter, progress=False)
    cpu = time.process_time() - start
    rss_peak = peak_rss_mb() - rss_before
    error = open_loop_error(cast(Callable[..., np.ndarray], model.predict), Ys_test_clean, Us_test)
    out: dict[str, Any] = {
        "kind": kind, "P": P, "N": int(sum(len(y) for y in Ys)), "cpu_s": cpu, "iterations": model.n_iterations,
        "evaluations": model.n_loss_evaluations, "rss_mb": rss_peak, "error": error,
        "final_loss": float(model.loss_history[-1]) if model.loss_history else float("nan")}
    if isinstance(model, SparseCGPDM):
        out["M"] = list(model.n_inducing)
    if not np.isfinite(error):
        raise RuntimeError(f"case {case}: non-finite held-out error {error}")
    return out


def run_scale_benchmark(config: ScaleBenchmarkConfig, echo: Callable[[str], None] | None = None) -> ScaleBenchmarkResult:
    """Every P: the exact fit (P ≤ ``max_exact``) and the sparse fit, each in its own interpreter; after each
    P a progress line goes to ``echo`` (a ``str -> None`` callable; None: silent)."""
    rows: list[Row] = []
    settings = asdict(config.fit)
    for P in config.trajectories:
        exact = run_isolated(MODULE, f"exact:{P}", settings, config.fit.threads) if P <= config.max_exact else None
        sparse = run_isolated(MODULE, f"sparse:{P}", settings, config.fit.threads)
        rows.append((exact, sparse))
        if echo is not None:
            echo(f"P = {P}: exact {exact and round(exact['cpu_s'], 1)} s, sparse {sparse['cpu_s']:.1f} s")
    return ScaleBenchmarkResult(config, rows)


def _fmt(value: float | None, spec: str) -> str:
    return "—" if value is None else format(value, spec)


def report_scale_benchmark(result: ScaleBenchmarkResult) -> str:
    """The Markdown table (a row per P) and the targets' verdicts, ending in a newline."""
    fit = result.config.fit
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
    for exact, sparse in result.rows:
        ratio = None if exact is None else sparse["error"] / exact["error"]
        exact_cpu = "—" if exact is None else f"{exact['cpu_s']:.1f} ({exact['iterations']})"
        lines.append(
            f"| {sparse['P']} | {sparse['N']} | {sparse['M'][0]}, {sparse['M'][1]} | {exact_cpu} "
            f"| {sparse['cpu_s']:.1f} ({sparse['iterations']}) | {_fmt(None if exact is None else exact['rss_mb'], '.0f')} "
            f"| {sparse['rss_mb']:.0f} | {_fmt(None if exact is None else exact['error'], '.4g')} "
            f"| {sparse['error']:.4g} | {_fmt(ratio, '.3f')} |")
    return "\n".join(lines + ["", *_verdicts(result.rows)]) + "\n"


def _verdicts(rows: list[Row]) -> list[str]:
    lines = [f"Targets: P = 50 fitted in ≤ {TARGET_FIT_50_S:.0f} s on one core; sparse / exact RMSE ≤ "
             f"{TARGET_ERROR_RATIO_20} at P = 20."]
    by_p = {sparse["P"]: (exact, sparse) for exact, sparse in rows}
    if 50 in by_p:
        cpu = by_p[50][1]["cpu_s"]
        lines.append(f"- P = 50: sparse fit {cpu:.1f} CPU s: {'met' if cpu <= TARGET_FIT_50_S else 'NOT met'}.")
    exact20 = by_p[20][0] if 20 in by_p else None
    if exact20 is not None:
        r = by_p[20][1]["error"] / exact20["error"]
        lines.append(f"- P = 20: RMSE ratio {r:.3f}: {'met' if r <= TARGET_ERROR_RATIO_20 else 'NOT met'}.")
    return lines


if __name__ == "__main__":
    serve_case(run_case)
