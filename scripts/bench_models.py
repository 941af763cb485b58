"""Benchmark the cloth's learned models on ClothDynamics-v0 data (issue 7's targets); prints one table.

    OMP_NUM_THREADS=1 python scripts/bench_models.py                  # R ∈ {30, 60, 90, 120}°, P = 10 + 10
    OMP_NUM_THREADS=1 python scripts/bench_models.py --quick          # smoke run (one range, tiny data)
    OMP_NUM_THREADS=1 python scripts/bench_models.py --out docs       # writes docs/bench_models.{md,csv,png}

Data: per oscillation range R, the simulator at its defaults (``ClothConfig()``, the env's cloth)
under the paper's seeded oscillation law (``cloth_gym.data.collect_dataset``); trajectory i of
range R is seeded by (seed, R, i). Indices [0, P) train, [P, P + V) validate (model selection
only), [P + V, P + V + T) test; the test trajectories are used for nothing but the final numbers.

Models, each fit on the same P training trajectories and scored open loop from the controls
alone (mean node distance over all 64 nodes and 101 states, m, mean over test trajectories):

- ``ClothModel(CGPDM(3, "advanced"))`` at the library's defaults, ``held_edge`` and ``world`` frames;
- the model chosen by ``agents.select_model`` on the validation trajectories over d ∈ --dims,
  --structures, --select-frames and the options grid (``SELECTION_GRID``, below);
- PCA + least-squares linear dynamics (``cgpdm.baselines.PCALinear``), d ∈ {3, 6, 10}, both frames;
- the paper's Table 1 (advanced CGPDM, Sim [10]) for comparison.

Also: error vs horizon (mean node distance over the first 0.5 / 1 / 2.5 / 5 s of the open-loop
prediction), calibration of the predictive variance (fraction of the free nodes' true
coordinates inside μ ± 2σ; nominal 95.4 %; "decoder" = the decoder variance along the mean
latent path, "sampled" = --samples latent trajectories, variance across them plus the decoder
variance), and fit time on one core (``torch.set_num_threads(1)``) at P = 10, with the cost per
L-BFGS iteration at P = --scaling (fits capped at --scaling-iters iterations, projected to the
P = 10 fit's iteration count: labelled as such). Timings on a shared machine are noisy.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cloth_gym import cli

PAPER_TABLE1_M = {30.0: 0.06, 60.0: 0.09, 90.0: 0.11, 120.0: 0.16}  # advanced CGPDM, Sim [10], Table 1
HORIZONS_S = (0.5, 1.0, 2.5, 5.0)
TARGET_ERROR_M = 0.04
TARGET_PCA_RATIO = 0.5
TARGET_FIT_S = 30.0
PCA_DIMS = (3, 6, 10)
NOMINAL_2SIGMA = 0.9545
# Options tried by select_model besides d and structure: (model options, fit options) pairs.
# Only the library defaults: on the held-edge frame they beat the world-frame cloth settings on
# validation (R = 120°, P = 10, the 5 validation trajectories, mean node distance; advanced):
#   d = 3: defaults 0.030 m; optimise_latents=False 0.111; dynamics_noise_floor=1.0 0.051;
#          both (the README's best world-frame cloth setting) 0.042;
#   d = 4: defaults 0.038; fixed 0.199; floor 1.0 0.040; both 0.070.
SELECTION_GRID: list[tuple[dict[str, Any], dict[str, Any]]] = [
    ({}, {}),
]


MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ranges", type=cli.real(0.0, 360.0, strict=True, unit="degrees"), nargs="+", default=[30.0, 60.0, 90.0, 120.0], help="R, degrees")
    parser.add_argument("--train", type=cli.integer(1, MAX_COUNT), default=10, help="training trajectories P per range")
    parser.add_argument("--val", type=cli.integer(1, MAX_COUNT), default=5, help="validation trajectories per range (model selection)")
    parser.add_argument("--test", type=cli.integer(1, MAX_COUNT), default=10, help="test trajectories per range")
    parser.add_argument("--seed", type=cli.seed(), default=0, help="data, model and sampling seed")
    parser.add_argument("--out", type=cli.output_dir(), default=Path("outputs/bench_models"), help="output folder")
    parser.add_argument("--quick", action="store_true", help="smoke run: one range, tiny data, few iterations")
    parser.add_argument("--dims", type=cli.integer(1, MAX_COUNT), nargs="+", default=[2, 3, 4, 6], help="latent dims for select_model")
    parser.add_argument("--structures", nargs="+", default=["advanced", "naive"], choices=["advanced", "naive"])
    parser.add_argument("--select-frames", nargs="+", default=["held_edge"], choices=["held_edge", "world"])
    parser.add_argument("--max-iter", type=cli.integer(0, MAX_COUNT), default=None, help="L-BFGS iterations (default: fit's default)")
    parser.add_argument("--samples", type=cli.integer(1, MAX_COUNT), default=16, help="sampled rollouts per test trajectory (calibration)")
    parser.add_argument("--scaling", type=cli.integer(1, MAX_COUNT), nargs="*", default=[20, 40], help="P values for the fit-cost scaling")
    parser.add_argument("--scaling-iters", type=cli.integer(0, MAX_COUNT), default=15, help="L-BFGS iterations of each scaling fit")
    parser.add_argument("--scaling-only", action="store_true",
                        help="only the fit-cost rows (R = 90° or the first range; a full P = train reference fit first)")
    parser.add_argument("--n-steps", type=cli.integer(1, MAX_COUNT), default=100, help="control steps per trajectory (20 Hz)")
    parser.add_argument("--workers", type=cli.integer(1, MAX_COUNT), default=1, help="simulation processes for data collection")
    parser.add_argument("--no-progress", action="store_true", help="hide progress bars")
    args = cli.parse(parser, argv)
    if args.quick:
        args.ranges, args.train, args.val, args.test, args.n_steps = [90.0], 3, 2, 2, 30
        args.dims, args.structures, args.max_iter, args.samples = [2, 3], ["advanced"], 10, 4
        args.scaling, args.scaling_iters = [6], 3
    for name in ("train", "val", "test", "samples", "n_steps"):
        if getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be ≥ 1")
    return args


# ---------------------------------------------------------------------------- data


def collect(R: float, n_total: int, args: argparse.Namespace) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """n_total trajectories of range R at the simulator's defaults: (Ys [N, 192], Us [N, 2])."""
    from cloth_gym.data import collect_dataset

    ds = collect_dataset(R, n_total, args.seed, n_steps=args.n_steps, workers=args.workers,
                         progress=not args.no_progress)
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


def evaluate(model, Ys, Us, dt: float, samples: int | None, seed: int) -> Scores:
    """Open-loop scores of a fitted ClothModel on test sequences of a common length."""
    Y = np.stack(Ys)  # [B, N, D]
    U = np.stack([u[: Y.shape[1] - 1] for u in Us])
    ee0 = model.held_edge_of(Y[:, 0])
    roll = model.rollout(U, ee0=ee0)
    dist = np.linalg.norm((roll.Y - Y).reshape(*Y.shape[:2], -1, 3), axis=-1)  # [B, N, n_nodes]
    horizon = {h: float(dist[:, : int(round(h / dt)) + 1].mean()) for h in HORIZONS_S if round(h / dt) < Y.shape[1]}
    scores = Scores(error=float(dist.mean()), horizon=horizon)
    if samples is None:
        return scores
    free = np.setdiff1d(np.arange(Y.shape[2] // 3), model.held_nodes)
    var = np.stack([model.predict(u, ee0=e, return_var=True)[1] for u, e in zip(U, ee0)])
    scores.calibration_decoder = _inside_2sigma(Y, roll.Y, var, free)
    sampled = model.rollout(U, ee0=ee0, n_samples=samples, seed=seed)  # Y [B, S, N, D]
    B, S, N, _ = sampled.Y.shape
    import torch

    _, dec_var = model.decode(torch.as_tensor(sampled.X.reshape(B * S * N, -1)), sampled.ee.reshape(-1, 3))
    total_var = sampled.Y.var(axis=1) + dec_var.numpy().reshape(B, S, N, -1).mean(axis=1)
    scores.calibration_sampled = _inside_2sigma(Y, sampled.Y.mean(axis=1), total_var, free)
    return scores


def _inside_2sigma(Y: np.ndarray, mean: np.ndarray, var: np.ndarray, free: np.ndarray) -> float:
    """Fraction of the free nodes' coordinates with |y − μ| ≤ 2σ."""
    shape = (*Y.shape[:-1], -1, 3)
    err = np.abs(Y - mean).reshape(shape)[..., free, :]
    sigma = np.sqrt(np.maximum(var, 0.0)).reshape(shape)[..., free, :]
    return float((err <= 2.0 * sigma).mean())


def warm_up(Ys, Us) -> None:
    """One tiny fit so that one-off costs (lazy imports, first torch calls) stay out of the timings."""
    from agents import ClothModel
    from cgpdm import CGPDM

    ClothModel(CGPDM(2)).fit([y[:20] for y in Ys[:2]], [u[:20] for u in Us[:2]], max_iter=2, progress=False)


def timed_fit(model, Ys, Us, **kwargs) -> tuple[float, float]:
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


def bench_range(R: float, Ys, Us, args: argparse.Namespace) -> RangeResult:
    """Fit and score every model of the table on range R."""
    from agents import ClothModel, select_model
    from cgpdm import CGPDM
    from cgpdm.baselines import PCALinear

    P, V, T = args.train, args.val, args.test
    train, val, test = (Ys[:P], Us[:P]), (Ys[P:P + V], Us[P:P + V]), (Ys[P + V:P + V + T], Us[P + V:P + V + T])
    dt = 0.05
    fit_kw = {"progress": not args.no_progress} | ({"max_iter": args.max_iter} if args.max_iter is not None else {})
    result = RangeResult(R)
    grid_fit = [dict(fit_kw, **f) for _, f in SELECTION_GRID]
    grid_model = [m for m, _ in SELECTION_GRID]
    selection = _select(select_model, train, val, args, grid_model, grid_fit)
    best = selection.best
    result.scores["selected"] = evaluate(best, *test, dt, args.samples, args.seed)
    result.scores["selected"].fit_s = selection.best_row.fit_seconds
    result.scores["selected"].fit_cpu_s = selection.best_row.fit_cpu_seconds
    c = selection.best_row.candidate
    result.selected_label = f"{c.structure} d={c.latent_dim}, {c.frame}, {_short_options(c)}"
    result.selection_markdown, result.selection_csv = selection.to_markdown(), selection.to_csv()
    for frame in ("held_edge", "world"):
        # The default d = 3 candidate of the selection is this very model (same data, seed, options): reuse it.
        reused = [(row, m) for row, m in zip(selection.rows, selection.models) if m is not None
                  and (row.candidate.frame, row.candidate.structure, row.candidate.latent_dim) == (frame, "advanced", 3)
                  and _short_options(row.candidate) == "default options"]
        if reused:
            row, model = reused[0]
            fit_s, fit_cpu = row.fit_seconds, row.fit_cpu_seconds
        else:
            model = ClothModel(CGPDM(3, "advanced", seed=args.seed), frame=frame)
            fit_s, fit_cpu = timed_fit(model, *train, **fit_kw)
        key = f"cgpdm3_{frame}"
        result.scores[key] = evaluate(model, *test, dt, args.samples, args.seed)
        result.scores[key].fit_s, result.scores[key].fit_cpu_s = fit_s, fit_cpu
        result.scores[key].fit_iterations = len(model.model.loss_history) - 1
    selection.models.clear()  # free the candidates' GPs
    for d in PCA_DIMS:
        for frame in ("held_edge", "world"):
            model = ClothModel(PCALinear(d), frame=frame)
            fit_s, fit_cpu = timed_fit(model, *train)
            result.scores[f"pca{d}_{frame}"] = evaluate(model, *test, dt, None, args.seed)
            result.scores[f"pca{d}_{frame}"].fit_s, result.scores[f"pca{d}_{frame}"].fit_cpu_s = fit_s, fit_cpu
    return result


def _select(select_model, train, val, args, grid_model, grid_fit):
    """select_model over the (model options, fit options) pairs of SELECTION_GRID: one call per pair
    (the grid pairs options, select_model crosses its axes), merged into one table."""
    results = [select_model(*train, *val, latent_dims=args.dims, structures=args.structures,
                            frames=args.select_frames, fit_options=[f], model_options=[m], seed=args.seed,
                            progress=not args.no_progress, keep_models=True) for m, f in zip(grid_model, grid_fit)]
    best = min(results, key=lambda r: r.best_row.val_error)
    best.rows = [row for r in results for row in r.rows]
    best.models = [m for r in results for m in r.models]
    return best


def _short_options(c) -> str:
    items = {k: v for k, v in {**c.model_options, **c.fit_options}.items() if k not in ("progress", "max_iter")}
    return ", ".join(f"{k}={v}" for k, v in items.items()) or "default options"


# ---------------------------------------------------------------------------- fit-cost scaling


def scaling(R: float, Ys, Us, args: argparse.Namespace, reference_fit_s: float, reference_iters: int) -> list[dict]:
    """CPU cost per L-BFGS iteration of the default held-edge CGPDM at P = train and each --scaling P
    (the extra trajectories come after the test ones), projected to ``reference_iters`` iterations."""
    from agents import ClothModel
    from cgpdm import CGPDM

    P, V, T = args.train, args.val, args.test
    pool_Y = Ys[:P] + Ys[P + V + T:]
    pool_U = Us[:P] + Us[P + V + T:]
    rows = []
    for n in [P, *args.scaling]:
        model = ClothModel(CGPDM(3, "advanced", seed=args.seed), frame="held_edge")
        wall, cpu = timed_fit(model, pool_Y[:n], pool_U[:n], max_iter=args.scaling_iters, progress=not args.no_progress)
        iters = max(1, len(model.model.loss_history) - 1)
        per_iter = cpu / iters
        rows.append({"P": n, "N": n * (args.n_steps + 1), "iterations": iters, "wall_s": wall, "cpu_s": cpu,
                     "s_per_iteration": per_iter, "projected_fit_s": per_iter * reference_iters})
    if rows:
        rows[0]["measured_full_fit_s"] = reference_fit_s
    return rows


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


def markdown_table(results: list[RangeResult], scale_rows: list[dict], scale_R: float | None) -> str:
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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from cloth_gym.utils import atomic_open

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


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    import torch

    torch.set_num_threads(1)
    n_extra = max([0, *(n - args.train for n in args.scaling)])
    scale_R = 90.0 if 90.0 in args.ranges else args.ranges[0]
    results, scale_rows = [], []
    if args.scaling_only:
        return scaling_only(scale_R, n_extra, args, argv)
    for R in args.ranges:
        n_total = args.train + args.val + args.test + (n_extra if R == scale_R else 0)
        Ys, Us = collect(R, n_total, args)
        if not results:
            warm_up(Ys, Us)
        res = bench_range(R, Ys, Us, args)
        results.append(res)
        print(f"R = {R:g}°: selected {res.selected_label}: {res.scores['selected'].error:.4f} m "
              f"(best PCA + linear {best_pca(res)[1]:.4f} m)", file=sys.stderr, flush=True)
        if R == scale_R:
            scale_data = (Ys, Us, res.scores["cgpdm3_held_edge"])
        write_outputs(results, scale_rows, scale_R, args, argv)  # after every range: a crash keeps what is done
    if args.scaling:  # last: the largest fits
        Ys, Us, reference = scale_data
        scale_rows = scaling(scale_R, Ys, Us, args, reference.fit_cpu_s, reference.fit_iterations)
    print(write_outputs(results, scale_rows, scale_R, args, argv))
    print(f"\nWrote {args.out}/bench_models.md, .csv, _selection.csv, .png", file=sys.stderr)


def scaling_only(R: float, n_extra: int, args: argparse.Namespace, argv: list[str] | None) -> None:
    """--scaling-only: the full reference fit at P = train, then the capped scaling fits; prints and
    writes ``bench_models_scaling.md``."""
    from agents import ClothModel
    from cgpdm import CGPDM
    from cloth_gym.utils import atomic_open

    Ys, Us = collect(R, args.train + args.val + args.test + n_extra, args)
    warm_up(Ys, Us)
    fit_kw = {"progress": not args.no_progress} | ({"max_iter": args.max_iter} if args.max_iter is not None else {})
    model = ClothModel(CGPDM(3, "advanced", seed=args.seed), frame="held_edge")
    wall, cpu = timed_fit(model, Ys[:args.train], Us[:args.train], **fit_kw)
    rows = scaling(R, Ys, Us, args, cpu, len(model.model.loss_history) - 1)
    lines = [f"Fit cost vs P (ClothModel(CGPDM d=3 advanced, defaults), held_edge, R = {R:g}°, one core; "
             f"the P = {args.train} fit ran {len(model.model.loss_history) - 1} iterations in {cpu:.1f} CPU s, "
             f"{wall:.0f} s wall)", "",
             "| P | N | CPU s per L-BFGS iteration | iterations timed | projected fit [CPU s] | wall [s] |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['P']} | {r['N']} | {r['s_per_iteration']:.2f} | {r['iterations']} | "
              f"{r['projected_fit_s']:.0f} | {r['wall_s']:.0f} |" for r in rows]
    text = "\n".join(lines)
    print(text)
    command = "python scripts/bench_models.py " + " ".join(argv if argv is not None else sys.argv[1:])
    with atomic_open(args.out / "bench_models_scaling.md", "w") as handle:
        handle.write(f"`OMP_NUM_THREADS=1 {command.strip()}`\n\n{text}\n")


def write_outputs(results: list[RangeResult], scale_rows: list[dict], scale_R: float, args: argparse.Namespace,
                  argv: list[str] | None) -> str:
    """Write the Markdown, CSV and PNG files for the ranges done so far; returns the table."""
    from cloth_gym.utils import atomic_open

    table = markdown_table(results, scale_rows, scale_R)
    args.out.mkdir(parents=True, exist_ok=True)
    command = "python scripts/bench_models.py " + " ".join(argv if argv is not None else sys.argv[1:])
    with atomic_open(args.out / "bench_models.md", "w") as handle:
        handle.write(f"`OMP_NUM_THREADS=1 {command.strip()}`\n\n{table}\n")
        for r in results:
            handle.write(f"\n### select_model, R = {r.R:g}° (validation: {args.val} trajectories)\n\n"
                         f"{r.selection_markdown}\n")
    with atomic_open(args.out / "bench_models.csv", "w") as handle:
        handle.write(results_csv(results))
    with atomic_open(args.out / "bench_models_selection.csv", "w") as handle:
        for i, r in enumerate(results):
            lines = r.selection_csv.splitlines()
            handle.write("\n".join((["R_deg," + lines[0]] if i == 0 else []) + [f"{r.R:g},{ln}" for ln in lines[1:]]) + "\n")
    plot(results, args.out / "bench_models.png")
    return table


if __name__ == "__main__":
    main()
