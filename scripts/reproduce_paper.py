"""Reproduce the paper's experiments (Amadio et al., Sec. 3): the simulated sweep and the real-data protocol.

Simulated sweep (Sec. 3.1): for each R in {30, 60, 90, 120}°, 10 of the 50 trajectories are
held out; naive and advanced CGPDMs (d = 3, world-frame meshes) are fitted on 5/10/15/20
sequences drawn without replacement from the other 40 (5 seeded draws each) and predict
every test trajectory open loop from its controls, from the mean training initial latent;
the error is the mean node distance over time and nodes (m). Two extra columns under the
same protocol: the project's best model (``agents.ClothModel``, held-edge frame) and PCA +
linear dynamics. Real-data protocol (Sec. 3.2) on synthesised noisy mocap
(``cloth_gym.data.mocap``): 10 sequences of 3 s per R in {30, 60, 90}°, leave-one-out
cross-validation, the "Noisy mocap [9]" row.

    python scripts/reproduce_paper.py --quick                 # reduced grid, < 10 min on 2 cores
    python scripts/reproduce_paper.py                         # the full grid (cached, resumable)
    python scripts/reproduce_paper.py --report-only           # tables/figures from the cache so far (fits nothing)
    python scripts/reproduce_paper.py --data-dir DIR          # the authors' CSV layout 8x8_rng_swing_{R}_deg/
    python scripts/reproduce_paper.py --backend ray           # on a Ray cluster (RAY_ADDRESS) or a local one
    python scripts/reproduce_paper.py --quick --minari-dir DIR  # also export the datasets to Minari

Quick grid (``--quick``): all four ranges, 25 trajectories per range (10 test, training sets
drawn from the other 15), training sizes 5 and 10, 2 draws, 100 L-BFGS iterations, the four
models; mocap: R in {30, 60, 90}, 5 sequences, leave-one-out, 100 iterations. Full grid: 50
trajectories per range, sizes 5/10/15/20, 5 draws, 200 iterations; mocap 10 sequences.

Writes under ``--out`` (default outputs/paper): table.md / table.csv (our table in the
paper's layout, the paper's Table 1, t-test stars, extra columns), boxplot_sim.png,
boxplot_mocap.png, frames.png, latents.png, loss_curves.png, prediction.gif, timing.md,
cache/ (one file per finished fit; reruns skip them), data/ (collected datasets).
``--docs`` also copies them to docs/paper_*.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np
from cloth_gym import cli

REPO_ROOT = Path(__file__).resolve().parent.parent
FULL = {"sizes": (5, 10, 15, 20), "draws": 5, "max_iter": 200, "n_trajectories": 50, "mocap_sequences": 10}
QUICK = {"sizes": (5, 10), "draws": 2, "max_iter": 100, "n_trajectories": 25, "mocap_sequences": 5}
SIM_RANGES = (30.0, 60.0, 90.0, 120.0)
MOCAP_RANGES = (30.0, 60.0, 90.0)
N_TRAJECTORIES, N_TEST, N_MOCAP = FULL["n_trajectories"], 10, FULL["mocap_sequences"]


MAX_COUNT = 10**9  # largest count a flag takes (cloth_gym.cli.integer)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; every count is checked as it is parsed (``cloth_gym.utils.cli_int``: 0 is refused,
    never replaced by the grid's default), and the grid's consistency before anything runs."""

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data-dir", type=Path, default=None,
                        help="folder in the authors' CSV layout (8x8_rng_swing_{R}_deg/...); default: our own datasets")
    parser.add_argument("--out", type=cli.output_dir(), default=REPO_ROOT / "outputs" / "paper", help="results folder")
    parser.add_argument("--quick", action="store_true", help="the reduced grid (see the module docstring)")
    parser.add_argument("--backend", choices=("local", "ray"), default="local", help="where fits run")
    parser.add_argument("--workers", type=cli.integer(1, MAX_COUNT), default=None, help="parallel fits (default: all CPUs)")
    parser.add_argument("--threads", type=cli.integer(1, MAX_COUNT), default=None, help="torch threads per fit (default: CPUs / workers)")
    parser.add_argument("--seed", type=cli.seed(), default=0, help="seeds splits, draws, models and data")
    parser.add_argument("--models", nargs="+", default=["advanced", "naive", "best", "pca_linear"],
                        choices=["advanced", "naive", "best", "pca_linear"], help="sweep columns")
    parser.add_argument("--ranges", nargs="+", type=cli.real(0.0, 360.0, strict=True, unit="degrees"), default=list(SIM_RANGES), help="R values, degrees")
    parser.add_argument("--sizes", nargs="+", type=cli.integer(1, MAX_COUNT), default=None, help="training sizes (overrides the grid)")
    parser.add_argument("--draws", type=cli.integer(1, MAX_COUNT), default=None, help="draws per size (overrides the grid)")
    parser.add_argument("--max-iter", type=cli.integer(0, MAX_COUNT), default=None, help="L-BFGS iterations (overrides the grid)")
    parser.add_argument("--n-trajectories", type=cli.integer(2, MAX_COUNT), default=None,
                        help=f"trajectories per range (ours; default {N_TRAJECTORIES}, --quick 25)")
    parser.add_argument("--n-test", type=cli.integer(1, MAX_COUNT), default=N_TEST, help="held-out test trajectories per range")
    parser.add_argument("--mocap-sequences", type=cli.integer(2, MAX_COUNT), default=None,
                        help=f"noisy mocap sequences per range (default {N_MOCAP}, --quick 5)")
    parser.add_argument("--no-mocap", action="store_true", help="skip the real-data (noisy mocap) protocol")
    parser.add_argument("--paper-objective", action="store_true",
                        help="fit CGPDMs with the paper's exact objective (balance 1, no noise floor, joint latents)")
    parser.add_argument("--datasets", type=cli.output_dir(), default=None, help="where our datasets live (default OUT/data)")
    parser.add_argument("--docs", action="store_true", help="also copy the table and figures to docs/paper_*")
    parser.add_argument("--report-only", action="store_true",
                        help="fit nothing: tables and figures from the cached fits (e.g. of a sweep still running); "
                             "cells with uncached fits are left out")
    parser.add_argument("--minari-dir", type=cli.output_dir(), default=None,
                        help="also export the simulated datasets to Minari under this folder (extra 'minari')")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = cli.parse(parser, argv)
    grid = QUICK if args.quick else FULL
    for name in ("sizes", "draws", "max_iter", "n_trajectories", "mocap_sequences"):  # None: the grid's value
        if getattr(args, name) is None:
            setattr(args, name, grid[name])
    args.sizes = tuple(args.sizes)
    if args.data_dir is None and args.n_test + max(args.sizes) > args.n_trajectories:
        parser.error(f"--n-test {args.n_test} + the largest --sizes {max(args.sizes)} exceed --n-trajectories "
                     f"{args.n_trajectories}: the training sets are drawn from the other trajectories")
    return args


# --------------------------------------------------------------------------- data


def _current_cloth_json() -> dict:
    from cloth_gym.data.collection import _metadata
    from cloth_gym.sim import ClothConfig

    return _metadata(ClothConfig(), 0, 1, 1.0, (0.0, 1.0))["cloth"]


def sim_datasets(ranges: list[float], n_trajectories: int, seed: int, *, data_dir: Path | None, folder: Path,
                 report_only: bool, workers: int | None, progress: bool) -> tuple[dict, str]:
    """{R: dataset with E = 2 controls} and a description of the source: the authors' CSV layout under
    ``data_dir``, else our datasets in ``folder`` (collected there where missing or stale)."""
    from cloth_gym.data import (check_named_range, collect_datasets, load_csv_ranges, load_dataset, npz_filename,
                                save_dataset)

    if data_dir is not None:
        loaded = load_csv_ranges(data_dir)  # reads only; nothing under --data-dir is written
        missing = [r for r in ranges if r not in loaded]
        if missing:
            raise SystemExit(f"--data-dir {data_dir} has no folder for R = {missing} (has {sorted(loaded)})")
        return {r: loaded[r].with_yz_controls() for r in ranges}, f"authors' CSV layout at {data_dir}"
    cloth, datasets, stale = _current_cloth_json(), {}, []
    for r in ranges:
        path = folder / npz_filename(r)
        if path.is_file():
            ds = check_named_range(load_dataset(path), path)
            fresh = ds.config.get("cloth") == cloth and ds.seed == seed and ds.n_trajectories == n_trajectories
            if fresh:
                datasets[r] = ds
                continue
        stale.append(r)
    if stale and report_only:
        raise SystemExit(f"--report-only fits and writes nothing, but the datasets for R = {stale} in {folder} are "
                         "missing or were made with other settings; run without --report-only (or point --datasets "
                         "at the sweep's data)")
    if stale:
        print(f"collecting {n_trajectories} trajectories for R = {stale} (seed {seed}) into {folder}")
        for r, ds in collect_datasets(stale, n_trajectories, seed, workers=workers, progress=progress).items():
            save_dataset(ds, folder / npz_filename(r))
            datasets[r] = ds
    for r, ds in datasets.items():
        if ds.unstable.any():
            print(f"R = {r:g}: dropping {int(ds.unstable.sum())} trajectories on which the simulator went unstable")
            datasets[r] = ds.stable()
    return {r: datasets[r] for r in ranges}, f"our PyBullet cloth (cloth_gym, default ClothConfig, seed {seed}) in {folder}"


def mocap_datasets(sequences: int, seed: int, *, folder: Path, report_only: bool, workers: int | None,
                   progress: bool) -> dict:
    """{R: synthesised, preprocessed noisy mocap dataset with (ΔY, ΔZ) controls}, cached as .npz in ``folder``."""
    from cloth_gym.data import check_named_range, load_dataset, save_dataset
    from cloth_gym.data.mocap import PREPROCESSING_VERSION, synthesise_mocap_dataset

    cloth, out = _current_cloth_json(), {}
    for r in MOCAP_RANGES:
        path = folder / f"mocap_8x8_rng_swing_{r:g}_deg.npz"
        ds = check_named_range(load_dataset(path), path) if path.is_file() else None
        sim_cloth = (ds.config.get("simulation", {}).get("cloth", {}) if ds is not None else {})
        same = ds is not None and ds.seed == seed and ds.n_trajectories == sequences and \
            ds.config.get("preprocessing_version") == PREPROCESSING_VERSION and \
            {k: v for k, v in sim_cloth.items() if k != "control_hz"} == {k: v for k, v in cloth.items() if k != "control_hz"}
        if not same and report_only:
            raise SystemExit(f"--report-only fits and writes nothing, but {path} is missing or was made with other "
                             "settings; run without --report-only (or --no-mocap)")
        if not same:
            ds = synthesise_mocap_dataset(r, sequences, seed=seed, workers=workers, progress=progress)
            save_dataset(ds, path)
        # the paper's u = (ΔY, ΔZ); ΔX of the smoothed end-effector stream is measurement noise
        out[r] = dataclasses.replace(ds, U=np.ascontiguousarray(ds.U[..., 1:]))
    return out


# --------------------------------------------------------------------------- figures


def showcase(run, model: str, experiment: str = "sim"):
    """(spec, result) of the showcase fit: ``model``, first range, largest size, draw 0."""
    pairs = [(s, r) for s, r in run.pairs() if s.model == model and s.experiment == experiment]
    if not pairs:
        pairs = [(s, r) for s, r in run.pairs() if s.experiment == experiment]
    first_range = min(s.range_deg for s, _ in pairs)
    pairs = [(s, r) for s, r in pairs if s.range_deg == first_range]
    largest = max(s.n_train for s, _ in pairs)
    return min(((s, r) for s, r in pairs if s.n_train == largest), key=lambda item: item[0].draw)


def write_figures(run, datasets: dict, out: Path, grouped: dict) -> list[Path]:
    from agents.paper.experiment_report import (plot_boxplots, plot_latents, plot_loss_curves,
                                          save_prediction_gif)
    from cloth_gym.plotting import plot_mesh_frames

    written = []
    present = tuple(m for m in ("advanced", "naive", "best", "pca_linear") if any(k[3] == m for k in grouped))
    structures = tuple(m for m in ("advanced", "naive") if m in present) or present  # e.g. --models pca_linear
    if any(k[0] == "sim" for k in grouped):
        written.append(plot_boxplots(grouped, "sim", out / "boxplot_sim.png", structures,
                                     title="Simulated cloth: open-loop test errors, advanced vs naive"))
        if len(present) > len(structures):
            written.append(plot_boxplots(grouped, "sim", out / "boxplot_sim_all.png", present,
                                         title="Simulated cloth: all sweep columns"))
    if any(k[0] == "mocap" for k in grouped):
        written.append(plot_boxplots(grouped, "mocap", out / "boxplot_mocap.png", structures,
                                     title="Noisy mocap (leave-one-out): advanced vs naive"))
    spec, result = showcase(run, "advanced")
    test_index = spec.test[0]
    Y_true = datasets[spec.range_deg].Y[test_index]
    Y_pred = result.first_prediction.astype(np.float64)
    label = f"{spec.model}, R = {spec.range_deg:g}°, {spec.n_train} training sequences, test trajectory {test_index}"
    times = np.linspace(0, len(Y_true) - 1, 8).round().astype(int)
    written.append(plot_mesh_frames(Y_true, times, out / "frames.png", predicted=Y_pred,
                                    title=f"True (top) and predicted (bottom) cloth: {label}"))
    written.append(plot_latents(result.train_latents, result.test_latents, out / "latents.png",
                                title=f"Latent trajectories ({label.split(', test')[0]}): training, predicted test"))
    curves = {f"{s.model} [{s.n_train}]": r.loss_history for s, r in run.pairs()
              if s.experiment == "sim" and s.range_deg == spec.range_deg and s.draw == 0 and r.loss_history.size > 1}
    written.append(plot_loss_curves(curves, out / "loss_curves.png",
                                    title=f"Training objective, R = {spec.range_deg:g}°, draw 0"))
    written.append(save_prediction_gif(Y_true, Y_pred, out / "prediction.gif", title=label))
    return written


# --------------------------------------------------------------------------- timing


def _fit_seconds(result) -> float:
    return result.cpu_s if np.isfinite(result.cpu_s) else result.wall_s


def measured_markdown(pairs: list) -> list[str]:
    """Table of the given (spec, result) fits per experiment, model and training size:
    count, mean wall, mean CPU (wall where no CPU time was recorded) and their total."""
    from agents.paper.experiments import MODEL_LABELS

    cells: dict[tuple[str, str, int], list] = {}
    for spec, result in pairs:
        cells.setdefault((spec.experiment, spec.model, spec.n_train), []).append(result)
    lines = ["| experiment | model | n train | fits | mean fit wall [s] | mean fit CPU [s] | total CPU [s] |",
             "|---|---|---|---|---|---|---|"]
    for (experiment, model, n_train), results in sorted(cells.items()):
        cpu = [_fit_seconds(r) for r in results]
        lines.append(f"| {experiment} | {MODEL_LABELS[model]} | {n_train} | {len(results)} | "
                     f"{np.mean([r.wall_s for r in results]):.1f} | {np.mean(cpu):.1f} | {np.sum(cpu):.0f} |")
    total = sum(_fit_seconds(r) for _, r in pairs)
    lines += ["", f"Total over these {len(pairs)} fits: **{total:.0f} CPU-s** "
              f"(≈ {total / 2 / 60:.0f} min wall on 2 free cores, ≈ {total / 60:.0f} min on one)."]
    return lines


def full_grid_cpu(pairs: list) -> tuple[dict[str, float], dict[str, int]]:
    """Per model: the simulated full grid's CPU-s — measured means for the (model, size) cells this
    run has at the full grid's iterations, c·n^k·iterations (c the model's median) for the others —
    and how many of its cells were measured."""
    from agents.paper.experiments import fit_cost_units

    n_cell = FULL["draws"] * len(SIM_RANGES)
    cpu: dict[str, float] = {}
    measured_cells: dict[str, int] = {}
    for model in sorted({s.model for s, _ in pairs}):
        mine = [(s, r) for s, r in pairs if s.model == model]
        c = float(np.median([_fit_seconds(r) / fit_cost_units(model, s.n_train, s.max_iter) for s, r in mine]))
        cpu[model], measured_cells[model] = 0.0, 0
        for n in FULL["sizes"]:
            at_size = [_fit_seconds(r) for s, r in mine if s.n_train == n and s.max_iter == FULL["max_iter"]]
            if at_size:
                cpu[model] += float(np.mean(at_size)) * n_cell
                measured_cells[model] += 1
            else:
                cpu[model] += c * fit_cost_units(model, n, FULL["max_iter"]) * n_cell
    return cpu, measured_cells


def timing_markdown(run, workers: int | None, wall_total: float) -> str:
    """Measured fit times (per model and size) and the full simulated grid's CPU time: measured
    where this run has the full grid's cells, else extrapolated from its fits (``workers``: the
    parallel fits, None: all CPUs)."""
    from agents.paper.experiments import FIT_COST_EXPONENT, MODEL_LABELS

    workers = workers or os.cpu_count() or 1
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    lines = [
        f"Run: {run.n_fitted} fits run, {run.n_cached} from the cache; sweep wall {run.wall_s:.0f} s, "
        f"script wall {wall_total:.0f} s; {workers} workers on {os.cpu_count()} CPUs; load average at the end "
        f"{load:.1f}. CPU time per fit is load-independent (the wall time is not on a shared machine).",
    ]
    pairs = list(run.pairs())
    if not pairs:
        return "\n".join(lines + ["", "(no fits)"]) + "\n"
    lines += ["", "All fits of this grid (run now or cached):", ""] + measured_markdown(pairs)
    sim = [(s, r) for s, r in pairs if s.experiment == "sim"]
    if not sim:
        return "\n".join(lines) + "\n"
    cpu, measured_cells = full_grid_cpu(sim)
    lines += ["", f"| model | full-grid fits (4 R × 4 sizes × 5 draws) | full-grid CPU [s] | sizes measured |",
              "|---|---|---|---|"]
    n_fits = len(FULL["sizes"]) * FULL["draws"] * len(SIM_RANGES)
    for model, seconds in cpu.items():
        lines.append(f"| {MODEL_LABELS[model]} | {n_fits} | {seconds:.0f} | {measured_cells[model]} of {len(FULL['sizes'])} |")
    total = sum(cpu.values())
    lines += ["", f"Full simulated grid ({FULL['max_iter']} iterations, the models above): about {total:.0f} CPU-s, "
              f"i.e. **{total / workers / 60:.0f} min wall on {workers} free cores** (fits are one thread each; the "
              f"wall time is the CPU time over the workers). Sizes not measured at {FULL['max_iter']} iterations are "
              f"extrapolated as c·n^{FIT_COST_EXPONENT}·iterations per GP model and c·n for PCA + linear (c the model's "
              "median over this run's fits)."]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from agents.paper.experiment_report import markdown_to_file, summarise, summary_markdown, write_summary_csv
    from agents.paper.experiments import group_errors, loo_jobs, run_fits, sim_jobs

    start = time.perf_counter()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    folder = args.datasets or out / "data"  # our datasets
    datasets, source = sim_datasets(args.ranges, args.n_trajectories, args.seed, data_dir=args.data_dir, folder=folder,
                                    report_only=args.report_only, workers=args.workers, progress=not args.no_progress)
    if args.minari_dir is not None:
        from cloth_gym.data.minari_export import to_minari

        for ds in datasets.values():
            exported = to_minari(ds, root=args.minari_dir)
            print(f"Minari: {exported.spec.dataset_id} ({exported.total_episodes} episodes) in {args.minari_dir}")
    jobs = sim_jobs(datasets, args.models, args.sizes, args.draws, args.n_test, args.max_iter, args.seed,
                    args.paper_objective)
    mocap = {}
    if not args.no_mocap:
        mocap = mocap_datasets(args.mocap_sequences, args.seed, folder=folder, report_only=args.report_only,
                               workers=args.workers, progress=not args.no_progress)
        jobs += loo_jobs(mocap, args.models, args.max_iter, args.seed, args.paper_objective)
    print(f"{len(jobs)} fits ({'quick' if args.quick else 'full'} grid: sizes {args.sizes}, {args.draws} draws, "
          f"{args.max_iter} iterations; models {args.models}); data: {source}")
    run = run_fits(jobs, out / "cache", backend=args.backend, workers=args.workers, threads=args.threads,
                   progress=not args.no_progress, cached_only=args.report_only)
    if args.report_only:
        print(f"--report-only: {len(jobs) - run.n_missing} of {len(jobs)} fits cached; "
              f"{len(run.specs)} of them in complete cells, the other cells are left out")
        if not any(spec.experiment == "sim" for spec in run.specs):
            print(f"error: no simulated cell has all its fits in {out / 'cache'} yet: nothing to report", file=sys.stderr)
            return 2
    grouped = group_errors(run)
    records = summarise(grouped)
    wall = time.perf_counter() - start
    notes = (f"Data: {source}. Grid: sizes {list(args.sizes)}, {args.draws} draws, {args.n_test} test "
             f"trajectories per range, {args.max_iter} L-BFGS iterations, seed {args.seed}"
             f"{', paper objective' if args.paper_objective else ', library defaults'}. "
             f"Noisy mocap: {args.mocap_sequences} synthesised 3 s recordings per range, leave-one-out. "
             + (f"Partial report: {run.n_missing} of {len(jobs)} fits not run yet, their cells left out ('—'). "
                if run.n_missing else "") +
             f"Generated by `python scripts/reproduce_paper.py {' '.join(argv if argv is not None else sys.argv[1:])}`.")
    markdown = summary_markdown(records, notes=notes)
    written = [markdown_to_file(markdown, out / "table.md"), write_summary_csv(records, out / "table.csv")]
    written += write_figures(run, {**datasets}, out, grouped)
    timing = timing_markdown(run, args.workers, time.perf_counter() - start)
    written.append(markdown_to_file(timing, out / "timing.md"))
    print(markdown)
    print(timing)
    if args.docs:
        docs = REPO_ROOT / "docs"
        docs.mkdir(exist_ok=True)
        for path in written:
            target = docs / ("paper_results.md" if path.name == "table.md" else f"paper_{path.name}")
            shutil.copyfile(path, target)
            print(f"copied {path} -> {target}")
    print(json.dumps({"out": str(out), "files": [p.name for p in written], "wall_s": round(wall, 1)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
