"""Models benchmark: the cloth's learned models on ClothDynamics-v0 data (issue 7's targets), one table.

    result = run_models_benchmark(ModelsBenchmarkConfig(ranges=(90.0,), train=10))
    print(report_models_benchmark(result))
    write_models_benchmark(result, "docs", command="python scripts/bench_models.py ...")  # .md, .csv, .png

Data: per oscillation range R, the simulator at its defaults (``ClothConfig()``, the env's cloth)
under the paper's seeded oscillation law (``cloth_gym.data.collect_dataset``); trajectory i of
range R is seeded by (seed, R, i). Indices [0, P) train, [P, P + V) validate (model selection
only), [P + V, P + V + T) test; the test trajectories are used for nothing but the final numbers.

Models, each fit on the same P training trajectories and scored open loop from the controls
alone (mean node distance over all 64 nodes and 101 states, m, mean over test trajectories):

- ``ClothModel(CGPDM(3, "advanced"))`` at the library's defaults, ``held_edge`` and ``world`` frames;
- the model chosen by :func:`agents.model.selection.select_model` on the validation trajectories over
  d ∈ ``dims``, ``structures``, ``select_frames`` and the options grid (:data:`SELECTION_GRID`);
- PCA + least-squares linear dynamics (``cgpdm.baselines.PCALinear``), d ∈ {3, 6, 10}, both frames;
- the paper's Table 1 (advanced CGPDM, Sim [10]) for comparison.

Also: error vs horizon (mean node distance over the first 0.5 / 1 / 2.5 / 5 s of the open-loop
prediction), calibration of the predictive variance (:func:`agents.model.selection.predictive_calibration`:
fraction of the free nodes' true coordinates inside μ ± 2σ; nominal 95.4 %; "decoder" = the decoder
variance along the mean latent path, "sampled" = ``samples`` latent trajectories, variance across them
plus the decoder variance), and fit time on one core (``torch.set_num_threads(1)``) at P = 10, with the
cost per L-BFGS iteration at P = ``scaling`` (fits capped at ``scaling_iters`` iterations, projected to
the P = 10 fit's iteration count: labelled as such; :func:`run_fit_scaling` runs only these). Timings
on a shared machine are noisy.
"""

from __future__ import annotations

import csv
import io
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.model.cloth_model import ClothModel
from agents.model.selection import predictive_calibration, select_model
from cgpdm import CGPDM
from cgpdm.baselines import PCALinear
from cgpdm.metrics import mean_node_distance
from cloth_gym.utils import atomic_open, check_int

PAPER_TABLE1_M = {30.0: 0.06, 60.0: 0.09, 90.0: 0.11, 120.0: 0.16}  # advanced CGPDM, Sim [10], Table 1
HORIZONS_S = (0.5, 1.0, 2.5, 5.0)
TARGET_ERROR_M = 0.04
TARGET_PCA_RATIO = 0.5
TARGET_FIT_S = 30.0
PCA_DIMS = (3, 6, 10)
NOMINAL_2SIGMA = 0.9545
DT = 0.05  # s, the data's sampling interval (20 Hz)
# Options tried by select_model besides d and structure: (model options, fit options) pairs.
# Only the library defaults: on the held-edge frame they beat the world-frame cloth settings on
# validation (R = 120°, P = 10, the 5 validation trajectories, mean node distance; advanced):
#   d = 3: defaults 0.030 m; optimise_latents=False 0.111; dynamics_noise_floor=1.0 0.051;
#          both (the README's best world-frame cloth setting) 0.042;
#   d = 4: defaults 0.038; fixed 0.199; floor 1.0 0.040; both 0.070.
SELECTION_GRID: list[tuple[dict[str, Any], dict[str, Any]]] = [
    ({}, {}),
]
STRUCTURES = ("advanced", "naive")
FRAMES = ("held_edge", "world")
QUICK = {"ranges": (90.0,), "train": 3, "val": 2, "test": 2, "n_steps": 30, "dims": (2, 3),
         "structures": ("advanced",), "max_iter": 10, "samples": 4, "scaling": (6,), "scaling_iters": 3}
"""The smoke-run settings (``scripts/bench_models.py --quick``): one range, tiny data, few iterations."""


def _counts(name: str, values: Any, minimum: int) -> tuple[int, ...]:
    if not isinstance(values, (tuple, list)):
        raise ValueError(f"{name} must be a list of integers >= {minimum}, got {values!r}")
    return tuple(check_int(v, name, minimum=minimum) for v in values)


def _choices(name: str, values: Any, choices: tuple[str, ...]) -> tuple[str, ...]:
    labels = tuple(values) if isinstance(values, (tuple, list)) else ()
    if not labels or any(v not in choices for v in labels):
        raise ValueError(f"{name} must be a non-empty list of {list(choices)}, got {values!r}")
    return labels


@dataclass(frozen=True)
class ModelsBenchmarkConfig:
    """Settings of :func:`run_models_benchmark` (the flags of ``scripts/bench_models.py``).

    ``ranges``: R in degrees; ``train``/``val``/``test``: trajectories P, V, T per range; ``seed``: data,
    model and sampling seed; ``dims``/``structures``/``select_frames``: the selection's axes;
    ``max_iter``: L-BFGS iterations (None: fit's default); ``samples``: sampled rollouts per test
    trajectory (calibration); ``scaling``: P values of the fit-cost rows, each fit capped at
    ``scaling_iters`` iterations; ``n_steps``: control steps per trajectory (20 Hz); ``workers``:
    simulation processes for the data collection."""

    ranges: tuple[float, ...] = (30.0, 60.0, 90.0, 120.0)
    train: int = 10
    val: int = 5
    test: int = 10
    seed: int = 0
    dims: tuple[int, ...] = (2, 3, 4, 6)
    structures: tuple[str, ...] = STRUCTURES
    select_frames: tuple[str, ...] = ("held_edge",)
    max_iter: int | None = None
    samples: int = 16
    scaling: tuple[int, ...] = (20, 40)
    scaling_iters: int = 15
    n_steps: int = 100
    workers: int = 1
    progress: bool = True

    def __post_init__(self) -> None:
        ranges = tuple(float(r) for r in self.ranges) if isinstance(self.ranges, (tuple, list)) else ()
        if not ranges or not all(0.0 < r <= 360.0 for r in ranges):
            raise ValueError(f"ranges must be a non-empty list of degrees in (0, 360], got {self.ranges!r}")
        object.__setattr__(self, "ranges", ranges)
        for name in ("train", "val", "test", "samples", "n_steps", "workers"):
            object.__setattr__(self, name, check_int(getattr(self, name), name, minimum=1))
        object.__setattr__(self, "seed", check_int(self.seed, "seed", minimum=0))
        object.__setattr__(self, "scaling_iters", check_int(self.scaling_iters, "scaling_iters", minimum=0))
        if self.max_iter is not None:
            object.__setattr__(self, "max_iter", check_int(self.max_iter, "max_iter", minimum=0))
        object.__setattr__(self, "dims", _counts("dims", self.dims, 1))
        object.__setattr__(self, "scaling", _counts("scaling", self.scaling, 1))
        object.__setattr__(self, "structures", _choices("structures", self.structures, STRUCTURES))
        object.__setattr__(self, "select_frames", _choices("select_frames", self.select_frames, FRAMES))

    @property
    def scale_range(self) -> float:
        """The range of the fit-cost rows: 90° when benchmarked, else the first range."""
        return 90.0 if 90.0 in self.ranges else self.ranges[0]

    @property
    def n_extra(self) -> int:
        """Trajectories beyond P + V + T that the largest scaling fit needs (collected at the scaling range only)."""
        return max([0, *(n - self.train for n in self.scaling)])

    def fit_options(self) -> dict[str, Any]:
        return {"progress": self.progress} | ({"max_iter": self.max_iter} if self.max_iter is not None else {})


# ---------------------------------------------------------------------------- data


def collect(R: float, n_total: int, config: ModelsBenchmarkConfig) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """n_total trajectories of range R at the simulator's defaults: (Ys [N, 192], Us [N, 2])."""
    from cloth_gym.data import collect_dataset

    ds = collect_dataset(R, n_total, config.seed, n_steps=config.n_steps, workers=config.workers,
                         progress=config.progress)
    if ds.unstable.any():
        raise RuntimeError(f"R = {R:g}°: the simulator went unstable on trajectories {np.flatnonzero(ds.unstable)}")
    return list(ds.Y), list(ds.U)


# ---------------------------------------------------------------------------- evaluation


@dataclass
class Scores:
    """Open-loop test scores of one model on one range."""

    error: float  # m, mean node distance over all nodes and states
    horizon: dict[float, float]  # s -> m, mean over the first s seconds
    calibration_decoder: float | None = None
    calibration_sampled: float | None = None
    fit_s: float = math.nan  # wall
    fit_cpu_s: float = math.nan
    fit_iterations: int | None = None  # L-BFGS iterations run (CGPDM)


def evaluate(model: Any, Ys: list[np.ndarray], Us: list[np.ndarray], dt: float, samples: int | None,
             seed: int) -> Scores:
    """Open-loop scores of a fitted ClothModel on test sequences of a common length: the error (one
    batched rollout from each sequence's own held edge; :func:`cgpdm.metrics.mean_node_distance` over
    the batch), its horizon curve and, with ``samples``, the two calibrations
    (:func:`agents.model.selection.predictive_calibration`)."""
    Y = np.stack(Ys)  # [B, N, D]
    U = np.stack([u[: Y.shape[1] - 1] for u in Us])
    roll = model.rollout(U, ee0=model.held_edge_of(Y[:, 0]))
    dist = np.linalg.norm((roll.Y - Y).reshape(*Y.shape[:2], -1, 3), axis=-1)  # [B, N, n_nodes]
    horizon = {h: float(dist[:, : int(round(h / dt)) + 1].mean()) for h in HORIZONS_S if round(h / dt) < Y.shape[1]}
    scores = Scores(error=mean_node_distance(Y, roll.Y), horizon=horizon)
    if samples is None:
        return scores
    scores.calibration_decoder = predictive_calibration(model, Ys, Us)
    scores.calibration_sampled = predictive_calibration(model, Ys, Us, n_samples=samples, seed=seed)
    return scores


def warm_up(Ys: list[np.ndarray], Us: list[np.ndarray]) -> None:
    """One tiny fit so that one-off costs (lazy imports, first torch calls) stay out of the timings."""
    ClothModel(CGPDM(2)).fit([y[:20] for y in Ys[:2]], [u[:20] for u in Us[:2]], max_iter=2, progress=False)


def timed_fit(model: Any, Ys: list[np.ndarray], Us: list[np.ndarray], **kwargs: Any) -> tuple[float, float]:
    """Fit; returns (wall s, CPU s of this process). With one thread the CPU time is the
    single-core cost, much less sensitive to other load on a shared machine than wall time."""
    wall, cpu = time.perf_counter(), time.process_time()
    model.fit(Ys, Us, **kwargs)
    return time.perf_counter() - wall, time.process_time() - cpu


# ---------------------------------------------------------------------------- one range


@dataclass
class RangeResult:
    R: float
    scores: dict[str, Scores] = field(default_factory=dict)  # model label -> scores
    selected_label: str = ""
    selection_markdown: str = ""
    selection_csv: str = ""


def bench_range(R: float, Ys: list[np.ndarray], Us: list[np.ndarray], config: ModelsBenchmarkConfig) -> RangeResult:
    """Fit and score every model of the table on range R."""
    P, V, T = config.train, config.val, config.test
    train, val, test = (Ys[:P], Us[:P]), (Ys[P:P + V], Us[P:P + V]), (Ys[P + V:P + V + T], Us[P + V:P + V + T])
    fit_kw = config.fit_options()
    result = RangeResult(R)
    grid_fit = [dict(fit_kw, **f) for _, f in SELECTION_GRID]
    grid_model = [m for m, _ in SELECTION_GRID]
    selection = _select(train, val, config, grid_model, grid_fit)
    best = selection.best
    result.scores["selected"] = evaluate(best, *test, DT, config.samples, config.seed)
    result.scores["selected"].fit_s = selection.best_row.fit_seconds
    result.scores["selected"].fit_cpu_s = selection.best_row.fit_cpu_seconds
    c = selection.best_row.candidate
    result.selected_label = f"{c.structure} d={c.latent_dim}, {c.frame}, {_short_options(c)}"
    result.selection_markdown, result.selection_csv = selection.to_markdown(), selection.to_csv()
    for frame in FRAMES:
        # The default d = 3 candidate of the selection is this very model (same data, seed, options): reuse it.
        reused = [(row, m) for row, m in zip(selection.rows, selection.models) if m is not None
                  and (row.candidate.frame, row.candidate.structure, row.candidate.latent_dim) == (frame, "advanced", 3)
                  and _short_options(row.candidate) == "default options"]
        if reused:
            row, model = reused[0]
            fit_s, fit_cpu = row.fit_seconds, row.fit_cpu_seconds
        else:
            model = ClothModel(CGPDM(3, "advanced", seed=config.seed), frame=frame)
            fit_s, fit_cpu = timed_fit(model, *train, **fit_kw)
        key = f"cgpdm3_{frame}"
        result.scores[key] = evaluate(model, *test, DT, config.samples, config.seed)
        result.scores[key].fit_s, result.scores[key].fit_cpu_s = fit_s, fit_cpu
        result.scores[key].fit_iterations = len(model.model.loss_history) - 1
    selection.models.clear()  # free the candidates' GPs
    for d in PCA_DIMS:
        for frame in FRAMES:
            model = ClothModel(PCALinear(d), frame=frame)
            fit_s, fit_cpu = timed_fit(model, *train)
            result.scores[f"pca{d}_{frame}"] = evaluate(model, *test, DT, None, config.seed)
            result.scores[f"pca{d}_{frame}"].fit_s, result.scores[f"pca{d}_{frame}"].fit_cpu_s = fit_s, fit_cpu
    return result


def _select(train: Any, val: Any, config: ModelsBenchmarkConfig, grid_model: list[dict[str, Any]],
            grid_fit: list[dict[str, Any]]) -> Any:
    """select_model over the (model options, fit options) pairs of SELECTION_GRID: one call per pair
    (the grid pairs options, select_model crosses its axes), merged into one table."""
    (Ys, Us), (val_Ys, val_Us) = train, val
    results = [select_model(Ys, Us, val_Ys, val_Us, latent_dims=config.dims, structures=config.structures,
                            frames=config.select_frames, fit_options=[f], model_options=[m], seed=config.seed,
                            progress=config.progress, keep_models=True) for m, f in zip(grid_model, grid_fit)]
    best = min(results, key=lambda r: r.best_row.val_error)
    best.rows = [row for r in results for row in r.rows]
    best.models = [m for r in results for m in r.models]
    return best


def _short_options(c: Any) -> str:
    items = {k: v for k, v in {**c.model_options, **c.fit_options}.items() if k not in ("progress", "max_iter")}
    return ", ".join(f"{k}={v}" for k, v in items.items()) or "default options"


# ---------------------------------------------------------------------------- fit-cost scaling


def scaling(R: float, Ys: list[np.ndarray], Us: list[np.ndarray], config: ModelsBenchmarkConfig,
            reference_fit_s: float, reference_iters: int) -> list[dict[str, Any]]:
    """CPU cost per L-BFGS iteration of the default held-edge CGPDM at P = train and each ``scaling`` P
    (the extra trajectories come after the test ones), projected to ``reference_iters`` iterations."""
    P, V, T = config.train, config.val, config.test
    pool_Y = Ys[:P] + Ys[P + V + T:]
    pool_U = Us[:P] + Us[P + V + T:]
    rows = []
    for n in [P, *config.scaling]:
        model = ClothModel(CGPDM(3, "advanced", seed=config.seed), frame="held_edge")
        wall, cpu = timed_fit(model, pool_Y[:n], pool_U[:n], max_iter=config.scaling_iters, progress=config.progress)
        iters = max(1, len(model.model.loss_history) - 1)
        per_iter = cpu / iters
        rows.append({"P": n, "N": n * (config.n_steps + 1), "iterations": iters, "wall_s": wall, "cpu_s": cpu,
                     "s_per_iteration": per_iter, "projected_fit_s": per_iter * reference_iters})
    if rows:
        rows[0]["measured_full_fit_s"] = reference_fit_s
    return rows


# ---------------------------------------------------------------------------- run


@dataclass
class ModelsBenchmarkResult:
    """Per range (``config.ranges`` order, the ranges done so far) the scores, and the fit-cost rows
    at ``config.scale_range`` (empty until every range is done, or without ``config.scaling``)."""

    config: ModelsBenchmarkConfig
    ranges: list[RangeResult] = field(default_factory=list)
    scale_rows: list[dict[str, Any]] = field(default_factory=list)


def run_models_benchmark(config: ModelsBenchmarkConfig,
                         on_range: Callable[[ModelsBenchmarkResult], None] | None = None) -> ModelsBenchmarkResult:
    """Every range's models, then the fit-cost rows (the largest fits, last). ``on_range(result)`` is
    called after each range with the ranges done so far (e.g. to write them: a crash keeps what is done).
    Torch runs on one thread (restored after)."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        result = ModelsBenchmarkResult(config)
        scale_R = config.scale_range
        scale_data = None
        for R in config.ranges:
            n_total = config.train + config.val + config.test + (config.n_extra if R == scale_R else 0)
            Ys, Us = collect(R, n_total, config)
            if not result.ranges:
                warm_up(Ys, Us)
            res = bench_range(R, Ys, Us, config)
            result.ranges.append(res)
            if R == scale_R:
                scale_data = (Ys, Us, res.scores["cgpdm3_held_edge"])
            if on_range is not None:
                on_range(result)
        if config.scaling and scale_data is not None:
            Ys, Us, reference = scale_data
            result.scale_rows = scaling(scale_R, Ys, Us, config, reference.fit_cpu_s, reference.fit_iterations or 0)
    finally:
        torch.set_num_threads(previous)
    return result


@dataclass
class FitScalingResult:
    """:func:`run_fit_scaling`: the reference fit at P = train (wall s, CPU s, iterations) and the rows."""

    config: ModelsBenchmarkConfig
    R: float
    wall_s: float
    cpu_s: float
    iterations: int
    rows: list[dict[str, Any]]


def run_fit_scaling(config: ModelsBenchmarkConfig) -> FitScalingResult:
    """Only the fit-cost rows at ``config.scale_range``: the full reference fit at P = train, then the
    capped scaling fits (``scripts/bench_models.py --scaling-only``). Torch on one thread (restored after)."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        R = config.scale_range
        Ys, Us = collect(R, config.train + config.val + config.test + config.n_extra, config)
        warm_up(Ys, Us)
        model = ClothModel(CGPDM(3, "advanced", seed=config.seed), frame="held_edge")
        wall, cpu = timed_fit(model, Ys[:config.train], Us[:config.train], **config.fit_options())
        iterations = len(model.model.loss_history) - 1
        rows = scaling(R, Ys, Us, config, cpu, iterations)
    finally:
        torch.set_num_threads(previous)
    return FitScalingResult(config, R, wall, cpu, iterations, rows)


def report_fit_scaling(result: FitScalingResult) -> str:
    """The fit-cost table of :func:`run_fit_scaling` (Markdown, a caption line first)."""
    lines = [f"Fit cost vs P (ClothModel(CGPDM d=3 advanced, defaults), held_edge, R = {result.R:g}°, one core; "
             f"the P = {result.config.train} fit ran {result.iterations} iterations in {result.cpu_s:.1f} CPU s, "
             f"{result.wall_s:.0f} s wall)", "",
             "| P | N | CPU s per L-BFGS iteration | iterations timed | projected fit [CPU s] | wall [s] |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['P']} | {r['N']} | {r['s_per_iteration']:.2f} | {r['iterations']} | "
              f"{r['projected_fit_s']:.0f} | {r['wall_s']:.0f} |" for r in result.rows]
    return "\n".join(lines)


# ---------------------------------------------------------------------------- report


ROW_LABELS = {
    "cgpdm3_held_edge": "ClothModel(CGPDM d=3 advanced, defaults), held_edge",
    "cgpdm3_world": "ClothModel(CGPDM d=3 advanced, defaults), world",
    "selected": "ClothModel(CGPDM), selected on validation",
    **{f"pca{d}_{f}": f"PCA({d}) + linear, {f}" for d in PCA_DIMS for f in ("held_edge", "world")},
}


def best_pca(res: RangeResult) -> tuple[str, float]:
    key = min((k for k in res.scores if k.startswith("pca")), key=lambda k: res.scores[k].error)
    return key, res.scores[key].error


def report_models_benchmark(result: ModelsBenchmarkResult) -> str:
    """The benchmark table (Markdown): one column per range done; errors, targets, horizons, calibration,
    fit times and (when run) the fit-cost rows."""
    return _table(result.ranges, result.scale_rows, result.config.scale_range)


def _table(results: list[RangeResult], scale_rows: list[dict[str, Any]], scale_R: float | None) -> str:
    cols = [f"{r.R:g}°" for r in results]
    lines = ["| quantity | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]

    def row(label: str, values: list[str]) -> None:
        lines.append(f"| {label} | " + " | ".join(values) + " |")

    def section(label: str) -> None:
        row(f"**{label}**", [""] * len(cols))

    section("open-loop test error [m] (mean node distance)")
    for key, label in ROW_LABELS.items():
        if all(key in r.scores for r in results):
            row(label, [f"{r.scores[key].error:.4f}" for r in results])
    row("selected configuration", [r.selected_label for r in results])
    row("best PCA + linear", [f"{best_pca(r)[1]:.4f} ({_pca_label(best_pca(r)[0])})" for r in results])
    row("paper Table 1 (advanced, Sim [10])", [f"{PAPER_TABLE1_M[r.R]:.2f}" if r.R in PAPER_TABLE1_M else "—"
                                                for r in results])
    section("targets (selected model)")
    row(f"selected ≤ {TARGET_ERROR_M} m", [_yes(r.scores["selected"].error <= TARGET_ERROR_M) for r in results])
    row("selected / best PCA + linear (≤ 0.5)",
        [f"{r.scores['selected'].error / best_pca(r)[1]:.2f} {_yes(r.scores['selected'].error <= TARGET_PCA_RATIO * best_pca(r)[1])}"
         for r in results])
    row("selected / paper Table 1", [f"{r.scores['selected'].error / PAPER_TABLE1_M[r.R]:.2f}" if r.R in PAPER_TABLE1_M
                                     else "—" for r in results])
    row("held_edge / world (CGPDM d=3 defaults)",
        [f"{r.scores['cgpdm3_held_edge'].error / r.scores['cgpdm3_world'].error:.2f}" for r in results])
    section("error vs horizon [m]: mean over the first h seconds")
    for key, name in (("selected", "selected"), ("cgpdm3_held_edge", "d=3 held_edge"), ("cgpdm3_world", "d=3 world")):
        for h in HORIZONS_S:
            if all(h in r.scores[key].horizon for r in results):
                row(f"{name}, {h:g} s", [f"{r.scores[key].horizon[h]:.4f}" for r in results])
    section(f"2σ calibration: fraction of free-node coordinates inside μ ± 2σ (nominal {NOMINAL_2SIGMA:.3f})")
    for key, name in (("selected", "selected"), ("cgpdm3_held_edge", "d=3 held_edge"), ("cgpdm3_world", "d=3 world")):
        row(f"{name}, decoder variance", [_pct(r.scores[key].calibration_decoder) for r in results])
        row(f"{name}, sampled rollouts + decoder", [_pct(r.scores[key].calibration_sampled) for r in results])
    section("fit time, one core: CPU s (wall s on the shared machine)")
    for key, name in (("selected", "selected"), ("cgpdm3_held_edge", "d=3 held_edge"), ("cgpdm3_world", "d=3 world")):
        row(f"{name} (target ≤ {TARGET_FIT_S:g} s)",
            [f"{r.scores[key].fit_cpu_s:.1f} ({r.scores[key].fit_s:.0f})" for r in results])
    if scale_rows:
        section(f"fit cost vs P (d=3 held_edge, R = {scale_R:g}°, CPU s per L-BFGS iteration over "
                f"{scale_rows[0]['iterations']}-iteration fits, × the P = {scale_rows[0]['P']} fit's iterations)")
        where = [f"{r.R:g}" == f"{scale_R:g}" for r in results]
        for s in scale_rows:
            text = f"{s['s_per_iteration']:.2f} CPU s/iter → {s['projected_fit_s']:.0f} s projected"
            if "measured_full_fit_s" in s:
                text += f" (measured {s['measured_full_fit_s']:.1f} CPU s)"
            row(f"P = {s['P']} (N = {s['N']})", [text if w else "—" for w in where])
    return "\n".join(lines)


def _pca_label(key: str) -> str:
    dims, frame = key.split("_", 1)
    return f"d={dims.removeprefix('pca')}, {frame}"


def _yes(ok: bool) -> str:
    return "yes" if ok else "**no**"


def _pct(value: float | None) -> str:
    return "—" if value is None else f"{100 * value:.1f} %"


def results_csv(results: list[RangeResult]) -> str:
    """One CSV row per range and model: errors, horizons, calibrations, fit times."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["R_deg", "model", "test_error_m", *[f"horizon_{h:g}s_m" for h in HORIZONS_S],
                     "calibration_decoder", "calibration_sampled", "fit_wall_s", "fit_cpu_s", "config"])
    for r in results:
        for key, s in r.scores.items():
            writer.writerow([f"{r.R:g}", key, s.error, *[s.horizon.get(h, "") for h in HORIZONS_S],
                             "" if s.calibration_decoder is None else s.calibration_decoder,
                             "" if s.calibration_sampled is None else s.calibration_sampled, s.fit_s, s.fit_cpu_s,
                             r.selected_label if key == "selected" else ""])
    return buffer.getvalue()


def plot(results: list[RangeResult], path: Path) -> None:
    """Errors per range (bars) and the horizon curves as a PNG, atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    x = np.arange(len(results))
    bars = [("cgpdm3_world", "CGPDM d=3, world"), ("cgpdm3_held_edge", "CGPDM d=3, held_edge"),
            ("selected", "CGPDM selected")]
    width = 0.8 / (len(bars) + 2)
    for i, (key, label) in enumerate(bars):
        ax1.bar(x + i * width, [r.scores[key].error for r in results], width, label=label)
    ax1.bar(x + len(bars) * width, [best_pca(r)[1] for r in results], width, label="best PCA + linear")
    ax1.bar(x + (len(bars) + 1) * width, [PAPER_TABLE1_M.get(r.R, np.nan) for r in results], width,
            label="paper Table 1", color="0.6")
    ax1.axhline(TARGET_ERROR_M, color="k", ls=":", lw=1, label=f"target {TARGET_ERROR_M} m")
    ax1.set_xticks(x + 0.4 - width / 2, [f"R = {r.R:g}°" for r in results])
    ax1.set_ylabel("open-loop test error [m]")
    ax1.legend(fontsize=8)
    for r in results:
        hs = sorted(r.scores["selected"].horizon)
        line, = ax2.plot(hs, [r.scores["selected"].horizon[h] for h in hs], "o-", label=f"R = {r.R:g}°, selected")
        ax2.plot(hs, [r.scores["cgpdm3_world"].horizon[h] for h in hs], "s--", color=line.get_color(),
                 label=f"R = {r.R:g}°, d=3 world")
    ax2.set_xlabel("horizon h [s]")
    ax2.set_ylabel("mean node distance over [0, h] [m]")
    ax2.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    with atomic_open(path, "wb") as handle:
        fig.savefig(handle, format="png", dpi=120)
    plt.close(fig)


def write_models_benchmark(result: ModelsBenchmarkResult, out_dir: str | Path, command: str) -> str:
    """``out_dir/bench_models.md`` (``command`` in backticks, the table and each range's selection table),
    ``.csv`` (:func:`results_csv`), ``_selection.csv`` (every candidate, with R) and ``.png``, atomically;
    returns the table."""
    out_dir = Path(out_dir)
    results = result.ranges
    table = report_models_benchmark(result)
    out_dir.mkdir(parents=True, exist_ok=True)
    with atomic_open(out_dir / "bench_models.md", "w") as handle:
        handle.write(f"`OMP_NUM_THREADS=1 {command.strip()}`\n\n{table}\n")
        for r in results:
            handle.write(f"\n### select_model, R = {r.R:g}° (validation: {result.config.val} trajectories)\n\n"
                         f"{r.selection_markdown}\n")
    with atomic_open(out_dir / "bench_models.csv", "w") as handle:
        handle.write(results_csv(results))
    with atomic_open(out_dir / "bench_models_selection.csv", "w") as handle:
        for i, r in enumerate(results):
            lines = r.selection_csv.splitlines()
            handle.write("\n".join((["R_deg," + lines[0]] if i == 0 else []) + [f"{r.R:g},{ln}" for ln in lines[1:]]) + "\n")
    plot(results, out_dir / "bench_models.png")
    return table


def write_fit_scaling(result: FitScalingResult, out_dir: str | Path, command: str) -> str:
    """``out_dir/bench_models_scaling.md`` (``command`` in backticks, then :func:`report_fit_scaling`); returns the table."""
    text = report_fit_scaling(result)
    with atomic_open(Path(out_dir) / "bench_models_scaling.md", "w") as handle:
        handle.write(f"`OMP_NUM_THREADS=1 {command.strip()}`\n\n{text}\n")
    return text
