r"""Balance: evidence for the CGPDM fit defaults, open-loop test error along the L-BFGS iterations.

For the objective balance λ in L_y + λ·L_x (λ = 1: the paper; ``"auto"``: λ = D/d), the dynamics
noise floor r (``CGPDM(dynamics_noise_floor=...)``), joint vs. fixed (PCA) latents
(``fit(optimise_latents=...)``) and validation early stopping, both structures, several training
sets: one fit per structure × λ × floor × latents × training seed.

Each fit uses ``n_train`` sequences drawn (per seed) from a pool, with ``n_val`` other pool sequences
as the validation set of ``fit(validation=...)`` (checked every ``val_every`` iterations, best
parameters kept), and scores open-loop predictions from ``model.x0`` on ``n_test`` fixed test
sequences (mean node distance, m; :func:`cgpdm.metrics.open_loop_error`, batched) every
``eval_every`` iterations via the fit callback. One fit therefore gives the final-iteration error,
the best error along the way (an oracle) and the early-stopped error (the model ``fit`` returns).
Each seed also fits the PCA + linear baseline on its training set.

    result = run_balance(BalanceConfig(seeds=2, max_iter=150))
    print(report_balance(result))
    write_balance(result, "docs", "balance_study")       # <stem>.csv and <stem>.png

The per-seed draw is ``np.random.default_rng(seed).permutation(pool)`` (first ``n_train`` train,
next ``n_val`` validate): not the paper's :func:`agents.paper.experiments.sim_split`, which is seeded
by the oscillation range and would draw other sets (the published numbers use this draw).
"""

from __future__ import annotations

import csv
import functools
import io
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from agents.studies.cache import map_seeds
from cgpdm import CGPDM, PCALinear, mean_node_distance
from cgpdm.benchmarks import benchmark_sequences
from cgpdm.metrics import open_loop_error
from cloth_gym.utils import atomic_open, check_int, show_progress

STRUCTURES = ("advanced", "naive")
LATENTS = {"auto": "auto", "joint": True, "fixed": False}  # latents label -> fit(optimise_latents=...)
CLOTH_RANGE_DEG = 90.0
"""Oscillation range of the PyBullet cloth data (``cloth=True``)."""


def check_floor_label(text: Any, name: str = "floors") -> str:
    """One noise-floor label ('none', 'auto' or a finite number ≥ 0, as text), returned as given; ValueError
    naming ``name`` else."""
    if text not in ("none", "auto"):
        try:
            valid = float(text) >= 0 and math.isfinite(float(text))
        except (TypeError, ValueError):
            valid = False
        if not valid:
            raise ValueError(f"{name} expects 'none', 'auto' or a number ≥ 0, got {text!r}")
    return str(text)


def floor_value(label: str) -> float | str | None:
    """Noise-floor label -> CGPDM(dynamics_noise_floor=...)."""
    return None if label == "none" else "auto" if label == "auto" else float(label)


def balance_value(label: str, D: int, d: int) -> float | str:
    """'auto' stays symbolic (the model resolves it with its active D); 'sqrt' = √(D/d); else a float."""
    if label == "auto":
        return "auto"
    if label == "sqrt":
        return math.sqrt(D / d)
    return float(label)


def _labels(name: str, values: Any, check: Any = None, choices: Any = None) -> tuple[str, ...]:
    labels = tuple(values) if isinstance(values, (tuple, list)) else ()
    if not labels:
        raise ValueError(f"{name} must be a non-empty list, got {values!r}")
    for label in labels:
        if choices is not None and label not in choices:
            raise ValueError(f"{name}: {label!r} is not one of {sorted(choices)}")
        if check is not None:
            check(label)
    return labels


def _check_balance(label: Any) -> None:
    if label not in ("auto", "sqrt"):
        try:
            float(label)
        except (TypeError, ValueError):
            raise ValueError(f"balances: {label!r} is not a number, 'sqrt' or 'auto'") from None


@dataclass(frozen=True)
class BalanceConfig:
    """Settings of :func:`run_balance` (the flags of ``scripts/study_balance.py``).

    ``cloth``: PyBullet cloth at R = 90° instead of the lifted pendulum (D = 192); ``seeds``: training
    sets 0..seeds−1; ``pool``: sequences the training/validation sets are drawn from; ``balances``:
    numbers, 'sqrt' (√(D/d)) or 'auto' (D/d); ``floors``: 'none', 'auto' or numbers ≥ 0 (as text);
    ``latents``: keys of :data:`LATENTS`; ``threads``: torch threads during the run (restored after);
    ``data_cache``: reuse (or create) this ``.npz`` of pool and test sequences."""

    cloth: bool = False
    seeds: int = 3
    n_train: int = 10
    n_val: int = 2
    n_test: int = 10
    pool: int = 30
    max_iter: int = 300
    eval_every: int = 10
    val_every: int = 10
    balances: tuple[str, ...] = ("1", "sqrt", "auto")
    floors: tuple[str, ...] = ("auto",)
    latents: tuple[str, ...] = ("auto",)
    structures: tuple[str, ...] = STRUCTURES
    latent_dim: int = 3
    threads: int = 1
    data_cache: Path | None = None
    progress: bool = True

    def __post_init__(self) -> None:
        for name in ("seeds", "n_train", "n_val", "n_test", "pool", "eval_every", "val_every", "latent_dim",
                     "threads"):
            object.__setattr__(self, name, check_int(getattr(self, name), name, minimum=1))
        object.__setattr__(self, "max_iter", check_int(self.max_iter, "max_iter", minimum=0))
        object.__setattr__(self, "balances", _labels("balances", self.balances, _check_balance))
        object.__setattr__(self, "floors", _labels("floors", self.floors, check_floor_label))
        object.__setattr__(self, "latents", _labels("latents", self.latents, choices=LATENTS))
        object.__setattr__(self, "structures", _labels("structures", self.structures, choices=STRUCTURES))
        if self.data_cache is not None:
            object.__setattr__(self, "data_cache", Path(self.data_cache))

    @property
    def source(self) -> str:
        return f"PyBullet cloth, R = {CLOTH_RANGE_DEG:g}°" if self.cloth else "lifted pendulum (D = 192)"

    def points(self) -> list[SweepPoint]:
        """Every structure × λ × floor × latents combination, in table order."""
        return [SweepPoint(structure, balance, floor, latents) for structure in self.structures
                for balance in self.balances for floor in self.floors for latents in self.latents]


@dataclass(frozen=True)
class SweepPoint:
    """One point of the sweep: structure, λ label, noise-floor label and latents label."""

    structure: str
    balance: str
    floor: str
    latents: str

    @property
    def label(self) -> str:
        return f"λ = {self.balance}, r = {self.floor}, {self.latents} X"


@dataclass
class BalanceRun:
    """One fit: its sweep point, seed, and the error curve along the iterations."""

    point: SweepPoint
    seed: int
    iterations: list[int] = field(default_factory=list)
    losses: list[float] = field(default_factory=list)
    test_errors: list[float] = field(default_factory=list)
    validation: dict[int, float] = field(default_factory=dict)
    early_stopped_error: float = math.nan
    early_stop_iteration: int = 0
    fit_seconds: float = math.nan

    @property
    def final_error(self) -> float:
        return self.test_errors[-1]

    @property
    def best(self) -> tuple[float, int]:
        i = int(np.argmin(self.test_errors))
        return self.test_errors[i], self.iterations[i]


@dataclass
class BalanceResult:
    """Every fit (seed-major, then :meth:`BalanceConfig.points` order) and each seed's PCA + linear error."""

    config: BalanceConfig
    runs: list[BalanceRun]
    baseline: dict[int, float]


Triple = tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]


def load_sequences(config: BalanceConfig) -> tuple[Triple, Triple]:
    """(pool, test) sequence triples (Ys, Us, Ys_clean), generated with fixed seeds 1 and 2."""
    meta = np.array([int(config.cloth), config.pool, config.n_test])
    cache = config.data_cache
    if cache is not None and cache.exists():
        with np.load(cache) as npz:
            if not np.array_equal(npz["meta"], meta):
                raise ValueError(f"--data-cache {cache} holds (cloth, pool, n_test) = {npz['meta'].tolist()}, "
                                 f"not {meta.tolist()}")
            pool, test = (tuple(list(npz[f"{part}_{key}"]) for key in ("Y", "U", "Y_clean"))
                          for part in ("pool", "test"))
            return pool, test  # type: ignore[return-value]
    simulator: Any = None
    if config.cloth:
        from cloth_gym.data import collect_dataset

        simulator = functools.partial(collect_dataset, CLOTH_RANGE_DEG)
    parts = (benchmark_sequences(config.pool, seed=1, simulator=simulator),
             benchmark_sequences(config.n_test, seed=2, simulator=simulator))
    if cache is not None:
        arrays: dict[str, Any] = {f"{part}_{key}": np.stack(seqs) for part, triple in zip(("pool", "test"), parts)
                  for key, seqs in zip(("Y", "U", "Y_clean"), triple)}
        with atomic_open(cache, "wb") as handle:
            np.savez(handle, meta=meta, **arrays)
    return parts


def split(config: BalanceConfig, seed: int, pool: Triple) -> tuple[tuple[list, list], tuple[list, list]]:
    """Training and validation sets for ``seed``: disjoint random draws from the pool."""
    Ys, Us, _ = pool
    order = np.random.default_rng(seed).permutation(len(Ys))
    train_idx, val_idx = order[: config.n_train], order[config.n_train: config.n_train + config.n_val]
    return ([Ys[i] for i in train_idx], [Us[i] for i in train_idx]), \
        ([Ys[i] for i in val_idx], [Us[i] for i in val_idx])


def test_error(model: Any, U_test: np.ndarray, Y_test: np.ndarray) -> float:
    """Mean node distance [m] of one batched open-loop rollout from ``model.x0``: U [B, T, E] against Y [B, T+1, D]."""
    return open_loop_error(lambda U: model.rollout(U)[1], Y_test, U_test, mean_node_distance, batched=True)


def fit_point(point: SweepPoint, seed: int, train: Any, val: Any, test: Any, config: BalanceConfig) -> BalanceRun:
    """One fit of the sweep with its error curve (test errors every ``eval_every`` iterations)."""
    (Ys, Us), (Ys_val, Us_val), (U_test, Y_test) = train, val, test
    run = BalanceRun(point, seed)

    def callback(iteration: int, model: CGPDM) -> None:
        if iteration % config.eval_every == 0:
            run.iterations.append(iteration)
            run.losses.append(model.loss_history[-1])
            run.test_errors.append(test_error(model, U_test, Y_test))

    balance = balance_value(point.balance, Ys[0].shape[1], config.latent_dim)
    model = CGPDM(config.latent_dim, point.structure, balance=balance, dynamics_noise_floor=floor_value(point.floor),
                  seed=seed)
    start = time.perf_counter()
    model.fit(Ys, Us, max_iter=config.max_iter, validation=(Ys_val, Us_val), validation_every=config.val_every,
              callback=callback, progress=False, optimise_latents=LATENTS[point.latents])
    run.fit_seconds = time.perf_counter() - start
    if not run.iterations or run.iterations[-1] != len(model.loss_history) - 1:  # stopped by tol between evals
        run.iterations.append(len(model.loss_history) - 1)
        run.losses.append(model.loss_history[-1])
        run.test_errors.append(run.test_errors[-1] if run.test_errors else math.nan)
    run.validation = dict(model.validation_history)
    run.early_stopped_error = test_error(model, U_test, Y_test)
    run.early_stop_iteration = min(run.validation, key=run.validation.__getitem__) if run.validation else 0
    return run


@dataclass(frozen=True)
class _SeedContext:
    config: BalanceConfig
    pool: Triple
    test: tuple[np.ndarray, np.ndarray]


def seed_runs(seed: int, context: _SeedContext) -> dict[str, Any]:
    """One training seed: the PCA + linear baseline (``"baseline"``) and every sweep point's fit (``"runs"``)."""
    from tqdm.auto import tqdm

    config, test = context.config, context.test
    train, val = split(config, seed, context.pool)
    base = PCALinear(config.latent_dim).fit(*train)
    predict: Any = base.predict  # returns the mean alone unless asked for the variance
    baseline = open_loop_error(predict, list(test[1]), list(test[0]), mean_node_distance)
    points = config.points()
    runs = [fit_point(point, seed, train, val, test, config)
            for point in tqdm(points, desc=f"balance study, seed {seed}", unit="fit",
                              disable=not show_progress(config.progress))]
    return {"baseline": baseline, "runs": runs}


def run_balance(config: BalanceConfig) -> BalanceResult:
    """Every fit of the sweep and each seed's baseline (torch at ``config.threads`` threads, restored after)."""
    import torch

    previous = torch.get_num_threads()
    torch.set_num_threads(config.threads)
    try:
        pool, (_, U_test_list, Y_test_list) = load_sequences(config)
        T = len(Y_test_list[0]) - 1
        test = (np.stack([u[:T] for u in U_test_list]), np.stack(Y_test_list))
        per_seed = map_seeds(seed_runs, list(range(config.seeds)), _SeedContext(config, pool, test))
    finally:
        torch.set_num_threads(previous)
    return BalanceResult(config, [run for seed in per_seed for run in seed["runs"]],
                         {seed: part["baseline"] for seed, part in enumerate(per_seed)})


def mean_std(values: list[float], fmt: str = "{:.4f}") -> str:
    return f"{fmt.format(np.mean(values))} ± {fmt.format(np.std(values))}"


def report_balance(result: BalanceResult) -> str:
    """The Markdown table: per sweep point the mean ± std over seeds of the final, best (oracle) and
    early-stopped errors, the iterations of the latter two and the fit time; the PCA + linear row last."""
    config = result.config
    lines = [
        f"Open-loop test error (mean node distance, m; mean ± std over {config.seeds} training sets of "
        f"{config.n_train} sequences; {config.n_test} test sequences; {config.source}; max_iter = {config.max_iter}, "
        f"validation on {config.n_val} extra sequences every {config.val_every} iterations)",
        "",
        "| structure | λ | noise floor r | latents | final error | best error (oracle) | iteration of best | "
        "early-stopped error | early-stop iteration | fit time [s] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for point in config.points():
        group = [r for r in result.runs if r.point == point]
        if not group:
            continue
        lines.append(
            f"| {point.structure} | {point.balance} | {point.floor} | {point.latents} | "
            f"{mean_std([r.final_error for r in group])} | "
            f"{mean_std([r.best[0] for r in group])} | {np.mean([r.best[1] for r in group]):.0f} | "
            f"{mean_std([r.early_stopped_error for r in group])} | "
            f"{np.mean([r.early_stop_iteration for r in group]):.0f} | {np.mean([r.fit_seconds for r in group]):.1f} |"
        )
    lines.append(f"| PCA + linear baseline | — | — | — | {mean_std(list(result.baseline.values()))} | — | — | — | — | — |")
    return "\n".join(lines)


def balance_csv(result: BalanceResult) -> str:
    """One CSV row per fit and evaluated iteration: loss, test error and (where checked) validation error."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["structure", "balance", "noise_floor", "latents", "seed", "iteration", "loss", "test_error_m",
                     "validation_error_m"])
    for r in result.runs:
        c = r.point
        for it, loss, err in zip(r.iterations, r.losses, r.test_errors):
            writer.writerow([c.structure, c.balance, c.floor, c.latents, r.seed, it, f"{loss:.10g}", f"{err:.6g}",
                             f"{r.validation[it]:.6g}" if it in r.validation else ""])
    return buffer.getvalue()


def plot_balance(result: BalanceResult, path: str | Path) -> None:
    """The error curves per structure (mean line, min–max band over seeds, early stops ▼) as a PNG, atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    config = result.config
    fig, axes = plt.subplots(1, len(config.structures), figsize=(6 * len(config.structures), 4.2), squeeze=False,
                             sharey=True)
    for ax, structure in zip(axes[0], config.structures):
        for point in config.points():
            group = [r for r in result.runs if r.point == point and point.structure == structure]
            if not group:
                continue
            length = min(len(r.test_errors) for r in group)
            its = np.array(group[0].iterations[:length])
            curves = np.array([r.test_errors[:length] for r in group])
            (line,) = ax.plot(its, curves.mean(0), label=point.label)
            ax.fill_between(its, curves.min(0), curves.max(0), color=line.get_color(), alpha=0.2)
            stops = [(r.early_stop_iteration, r.early_stopped_error) for r in group]
            ax.scatter(*zip(*stops), color=line.get_color(), marker="v", s=25, zorder=3)
        ax.axhline(np.mean(list(result.baseline.values())), color="k", ls="--", lw=1, label="PCA + linear")
        ax.set(title=f"{structure} CGPDM", xlabel="L-BFGS iteration", yscale="log")
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylabel("open-loop test error [m]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(f"{config.source}: mean (line), min–max over {config.seeds} training sets (band), early stop (▼)",
                 fontsize=9)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    plt.close(fig)
    with atomic_open(path, "wb") as handle:
        handle.write(buffer.getvalue())


def write_balance(result: BalanceResult, out_dir: str | Path, stem: str = "balance_study") -> tuple[Path, Path]:
    """``out_dir/<stem>.csv`` (:func:`balance_csv`) and ``.png`` (:func:`plot_balance`), atomically."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = out_dir / f"{stem}.csv", out_dir / f"{stem}.png"
    with atomic_open(csv_path, "w") as handle:
        handle.write(balance_csv(result))
    plot_balance(result, png_path)
    return csv_path, png_path
