"""The paper's reproduction (Amadio et al., Sec. 3): the simulated sweep and the real-data protocol, from
the datasets to the tables, figures and timing (``scripts/reproduce_paper.py``).

    config = ReproductionConfig(out=Path("outputs/paper"), **QUICK)
    result = run_reproduction(config)                 # datasets, then the cached, parallel sweep
    report = write_reproduction(result, command="python scripts/reproduce_paper.py --quick")
    print(report.markdown, report.timing)

Simulated sweep (Sec. 3.1): for each R in ``ranges``, ``n_test`` of the ``n_trajectories`` trajectories are
held out; the models (:data:`agents.paper.experiments.MODEL_NAMES`) are fitted on ``sizes`` sequences
drawn without replacement from the others (``draws`` seeded draws each) and predict every test trajectory
open loop (:func:`agents.paper.experiments.sim_jobs`). Real-data protocol (Sec. 3.2) on synthesised noisy
mocap (``cloth_gym.data.mocap``): ``mocap_sequences`` sequences of 3 s per R in :data:`MOCAP_RANGES`,
leave-one-out cross-validation (:func:`agents.paper.experiments.loo_jobs`). The grids: :data:`FULL` and
:data:`QUICK`.

:func:`write_reproduction` writes under ``out``: table.md / table.csv
(:mod:`agents.paper.experiment_report`), boxplot_sim.png, boxplot_mocap.png, frames.png, latents.png,
loss_curves.png, prediction.gif and timing.md; the sweep keeps one cache file per finished fit in
``out/cache`` and our datasets in ``out/data`` (or ``datasets``).
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from cloth_gym.utils import check_int, check_seed

if TYPE_CHECKING:
    from agents.paper.experiments import FitResult, FitSpec, SweepRun

FULL: dict[str, Any] = {"sizes": (5, 10, 15, 20), "draws": 5, "max_iter": 200, "n_trajectories": 50,
                        "mocap_sequences": 10}
QUICK: dict[str, Any] = {"sizes": (5, 10), "draws": 2, "max_iter": 100, "n_trajectories": 25, "mocap_sequences": 5}
SIM_RANGES = (30.0, 60.0, 90.0, 120.0)
MOCAP_RANGES = (30.0, 60.0, 90.0)
N_TEST = 10
MODELS = ("advanced", "naive", "best", "pca_linear")  # the sweep columns (agents.paper.experiments.MODEL_NAMES)


class ReproductionInputError(RuntimeError):
    """The data the run needs is missing (``data_dir`` without a range) or may not be made (``report_only``
    with missing or stale datasets). The message names the script's flags."""


@dataclass(frozen=True)
class ReproductionConfig:
    """Settings of :func:`run_reproduction` (the flags of ``scripts/reproduce_paper.py``, grid resolved).

    ``out``: results folder; ``data_dir``: a folder in the authors' CSV layout (None: our datasets, in
    ``datasets`` or ``out/data``); ``quick``: the grid's label (``sizes`` … ``mocap_sequences`` hold its
    values); ``backend``/``workers``/``threads``: where and how the fits run (None: all CPUs, CPUs /
    workers); ``seed``: splits, draws, models and data; ``models``: sweep columns; ``ranges``: R, degrees;
    ``max_iter``: L-BFGS iterations; ``mocap``: run the noisy-mocap protocol; ``paper_objective``: the
    paper's exact objective; ``report_only``: fit nothing, report the cached fits; ``minari_dir``: also
    export the simulated datasets to Minari; ``progress``: progress bars."""

    out: Path = Path("outputs/paper")
    data_dir: Path | None = None
    quick: bool = False
    backend: str = "local"
    workers: int | None = None
    threads: int | None = None
    seed: int = 0
    models: tuple[str, ...] = MODELS
    ranges: tuple[float, ...] = SIM_RANGES
    sizes: tuple[int, ...] = FULL["sizes"]
    draws: int = FULL["draws"]
    max_iter: int = FULL["max_iter"]
    n_trajectories: int = FULL["n_trajectories"]
    n_test: int = N_TEST
    mocap_sequences: int = FULL["mocap_sequences"]
    mocap: bool = True
    paper_objective: bool = False
    datasets: Path | None = None
    report_only: bool = False
    minari_dir: Path | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        for name in ("workers", "threads"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, check_int(getattr(self, name), name, minimum=1))
        object.__setattr__(self, "seed", check_seed(self.seed))
        object.__setattr__(self, "models", tuple(self.models))
        ranges = tuple(float(r) for r in self.ranges)
        if not ranges or not all(0.0 < r <= 360.0 for r in ranges):
            raise ValueError(f"ranges must be a non-empty list of degrees in (0, 360], got {self.ranges!r}")
        object.__setattr__(self, "ranges", ranges)
        sizes = tuple(check_int(n, "sizes", minimum=1) for n in self.sizes)
        if not sizes:
            raise ValueError("sizes must name at least one training size")
        object.__setattr__(self, "sizes", sizes)
        for name, minimum in (("draws", 1), ("max_iter", 0), ("n_trajectories", 2), ("n_test", 1),
                              ("mocap_sequences", 2)):
            object.__setattr__(self, name, check_int(getattr(self, name), name, minimum=minimum))
        if self.data_dir is None and self.n_test + max(self.sizes) > self.n_trajectories:
            raise ValueError(f"n_test {self.n_test} + the largest size {max(self.sizes)} exceed n_trajectories "
                             f"{self.n_trajectories}: the training sets are drawn from the other trajectories")
        for name in ("out", "data_dir", "datasets", "minari_dir"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, Path(getattr(self, name)))

    @property
    def datasets_folder(self) -> Path:
        """Where our datasets live: ``datasets``, else ``out/data``."""
        return self.datasets or self.out / "data"


# --------------------------------------------------------------------------- data


def _current_cloth_json() -> dict[str, Any]:
    from cloth_gym.data import cloth_json
    from cloth_gym.sim import ClothConfig

    return cloth_json(ClothConfig())


def sim_datasets(ranges: Sequence[float], n_trajectories: int, seed: int, *, data_dir: Path | None, folder: Path,
                 report_only: bool, workers: int | None, progress: bool) -> tuple[dict[float, Any], str]:
    """{R: dataset with E = 2 controls} and a description of the source: the authors' CSV layout under
    ``data_dir``, else our datasets in ``folder`` (collected there where missing or stale)."""
    from cloth_gym.data import (
        check_named_range,
        collect_datasets,
        load_csv_ranges,
        load_dataset,
        npz_filename,
        save_dataset,
    )

    if data_dir is not None:
        loaded = load_csv_ranges(data_dir)  # reads only; nothing under --data-dir is written
        missing = [r for r in ranges if r not in loaded]
        if missing:
            raise ReproductionInputError(f"--data-dir {data_dir} has no folder for R = {missing} (has {sorted(loaded)})")
        return {r: loaded[r].with_yz_controls() for r in ranges}, f"authors' CSV layout at {data_dir}"
    cloth = _current_cloth_json()
    datasets: dict[float, Any] = {}
    stale: list[float] = []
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
        raise ReproductionInputError(f"--report-only fits and writes nothing, but the datasets for R = {stale} in "
                                     f"{folder} are missing or were made with other settings; run without "
                                     "--report-only (or point --datasets at the sweep's data)")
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
                   progress: bool) -> dict[float, Any]:
    """{R: synthesised, preprocessed noisy mocap dataset with (ΔY, ΔZ) controls}, cached as .npz in ``folder``."""
    from cloth_gym.data import check_named_range, load_dataset, save_dataset
    from cloth_gym.data.mocap import PREPROCESSING_VERSION, synthesise_mocap_dataset

    cloth = _current_cloth_json()
    out: dict[float, Any] = {}
    for r in MOCAP_RANGES:
        path = folder / f"mocap_8x8_rng_swing_{r:g}_deg.npz"
        ds = check_named_range(load_dataset(path), path) if path.is_file() else None
        sim_cloth = (ds.config.get("simulation", {}).get("cloth", {}) if ds is not None else {})
        same = ds is not None and ds.seed == seed and ds.n_trajectories == sequences and \
            ds.config.get("preprocessing_version") == PREPROCESSING_VERSION and \
            {k: v for k, v in sim_cloth.items() if k != "control_hz"} == {k: v for k, v in cloth.items() if k != "control_hz"}
        if not same and report_only:
            raise ReproductionInputError(f"--report-only fits and writes nothing, but {path} is missing or was made "
                                         "with other settings; run without --report-only (or --no-mocap)")
        if not same or ds is None:  # (same implies a dataset)
            ds = synthesise_mocap_dataset(r, sequences, seed=seed, workers=workers, progress=progress)
            save_dataset(ds, path)
        # the paper's u = (ΔY, ΔZ); ΔX of the smoothed end-effector stream is measurement noise
        out[r] = dataclasses.replace(ds, U=np.ascontiguousarray(ds.U[..., 1:]))
    return out


# --------------------------------------------------------------------------- figures


def showcase(run: SweepRun, model: str, experiment: str = "sim") -> tuple[FitSpec, FitResult]:
    """(spec, result) of the showcase fit: ``model``, first range, largest size, draw 0."""
    pairs = [(s, r) for s, r in run.pairs() if s.model == model and s.experiment == experiment]
    if not pairs:
        pairs = [(s, r) for s, r in run.pairs() if s.experiment == experiment]
    first_range = min(s.range_deg for s, _ in pairs)
    pairs = [(s, r) for s, r in pairs if s.range_deg == first_range]
    largest = max(s.n_train for s, _ in pairs)
    return min(((s, r) for s, r in pairs if s.n_train == largest), key=lambda item: item[0].draw)


def write_figures(run: SweepRun, datasets: dict[float, Any], out: Path,
                  grouped: dict[tuple[str, int, float, str], np.ndarray]) -> list[Path]:
    """The boxplots, the showcase fit's frames, latents and GIF, and the loss curves under ``out``."""
    from agents.paper.experiment_report import plot_boxplots, plot_latents, plot_loss_curves, save_prediction_gif
    from cloth_gym.plotting import plot_mesh_frames

    written = []
    present = tuple(m for m in MODELS if any(k[3] == m for k in grouped))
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


def _fit_seconds(result: FitResult) -> float:
    return result.cpu_s if np.isfinite(result.cpu_s) else result.wall_s


def measured_markdown(pairs: Sequence[tuple[FitSpec, FitResult]]) -> list[str]:
    """Table of the given (spec, result) fits per experiment, model and training size:
    count, mean wall, mean CPU (wall where no CPU time was recorded) and their total."""
    from agents.paper.experiments import MODEL_LABELS

    cells: dict[tuple[str, str, int], list[FitResult]] = {}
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


def full_grid_cpu(pairs: Sequence[tuple[FitSpec, FitResult]]) -> tuple[dict[str, float], dict[str, int]]:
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


def timing_markdown(run: SweepRun, workers: int | None, wall_total: float) -> str:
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
    lines += ["", "| model | full-grid fits (4 R × 4 sizes × 5 draws) | full-grid CPU [s] | sizes measured |",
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


# --------------------------------------------------------------------------- run and report


@dataclass
class ReproductionResult:
    """The sweep (:class:`agents.paper.experiments.SweepRun`), the simulated datasets it ran on and their
    source, the number of jobs (fits of the grid) and when the run started (``time.perf_counter``)."""

    config: ReproductionConfig
    run: SweepRun
    datasets: dict[float, Any]
    source: str
    n_jobs: int
    started: float = field(default_factory=time.perf_counter)

    @property
    def has_sim(self) -> bool:
        """Whether a simulated cell has all its fits (``report_only`` may leave none)."""
        return any(spec.experiment == "sim" for spec in self.run.specs)


@dataclass
class ReproductionReport:
    """What :func:`write_reproduction` wrote: the table (Markdown), the timing, the files and the run's wall
    time (s) before the tables and figures."""

    markdown: str
    timing: str
    written: list[Path]
    wall_s: float


def run_reproduction(config: ReproductionConfig) -> ReproductionResult:
    """The datasets (ours collected where missing or stale; ReproductionInputError where they may not be),
    the Minari export, then the sweep's fits (cached under ``out/cache``; with ``report_only`` only the
    cached fits of complete cells). Progress on stdout."""
    from agents.paper.experiments import loo_jobs, run_fits, sim_jobs

    started = time.perf_counter()
    out = config.out
    out.mkdir(parents=True, exist_ok=True)
    folder = config.datasets_folder
    progress = config.progress
    datasets, source = sim_datasets(list(config.ranges), config.n_trajectories, config.seed, data_dir=config.data_dir,
                                    folder=folder, report_only=config.report_only, workers=config.workers,
                                    progress=progress)
    if config.minari_dir is not None:
        from cloth_gym.data.minari_export import to_minari

        for ds in datasets.values():
            exported = to_minari(ds, root=config.minari_dir)
            print(f"Minari: {exported.spec.dataset_id} ({exported.total_episodes} episodes) in {config.minari_dir}")
    models = list(config.models)
    jobs = sim_jobs(datasets, models, config.sizes, config.draws, config.n_test, config.max_iter, config.seed,
                    config.paper_objective)
    if config.mocap:
        mocap = mocap_datasets(config.mocap_sequences, config.seed, folder=folder, report_only=config.report_only,
                               workers=config.workers, progress=progress)
        jobs += loo_jobs(mocap, models, config.max_iter, config.seed, config.paper_objective)
    print(f"{len(jobs)} fits ({'quick' if config.quick else 'full'} grid: sizes {config.sizes}, {config.draws} draws, "
          f"{config.max_iter} iterations; models {models}); data: {source}")
    run = run_fits(jobs, out / "cache", backend=config.backend, workers=config.workers, threads=config.threads,
                   progress=progress, cached_only=config.report_only)
    if config.report_only:
        print(f"--report-only: {len(jobs) - run.n_missing} of {len(jobs)} fits cached; "
              f"{len(run.specs)} of them in complete cells, the other cells are left out")
    return ReproductionResult(config, run, datasets, source, len(jobs), started)


def report_notes(result: ReproductionResult, command: str) -> str:
    """The table's notes: the data, the grid, a partial report's missing fits and ``Generated by `command`.``"""
    config, run = result.config, result.run
    return (f"Data: {result.source}. Grid: sizes {list(config.sizes)}, {config.draws} draws, {config.n_test} test "
            f"trajectories per range, {config.max_iter} L-BFGS iterations, seed {config.seed}"
            f"{', paper objective' if config.paper_objective else ', library defaults'}. "
            f"Noisy mocap: {config.mocap_sequences} synthesised 3 s recordings per range, leave-one-out. "
            + (f"Partial report: {run.n_missing} of {result.n_jobs} fits not run yet, their cells left out ('—'). "
               if run.n_missing else "") +
            f"Generated by `{command}`.")


def write_reproduction(result: ReproductionResult, command: str) -> ReproductionReport:
    """table.md / table.csv (:func:`agents.paper.experiment_report.summary_markdown` with
    :func:`report_notes`), the figures (:func:`write_figures`) and timing.md (:func:`timing_markdown`)
    under ``out``, atomically."""
    from agents.paper.experiment_report import markdown_to_file, summarise, summary_markdown, write_summary_csv
    from agents.paper.experiments import group_errors

    out, run = result.config.out, result.run
    grouped = group_errors(run)
    records = summarise(grouped)
    wall = time.perf_counter() - result.started
    markdown = summary_markdown(records, notes=report_notes(result, command))
    written = [markdown_to_file(markdown, out / "table.md"), write_summary_csv(records, out / "table.csv")]
    written += write_figures(run, result.datasets, out, grouped)
    timing = timing_markdown(run, result.config.workers, time.perf_counter() - result.started)
    written.append(markdown_to_file(timing, out / "timing.md"))
    return ReproductionReport(markdown, timing, written, wall)
