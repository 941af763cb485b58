"""Issue #29's experiment: the library's default ``CGPDM`` fit against the reference implementation's
training (``fit(preset="reference")``, :data:`cgpdm.presets.REFERENCE`) and ablations that move one
factor at a time, on data in the authors' release layout (world frame, advanced, d = 3).

Factors (each differs between the default fit and the reference preset unless said otherwise):

* ``init``: latents and hyperparameters at the start (default: unit-variance PCA, data-scaled
  hyperparameters; reference: unscaled PCA, every kernel parameter at 1);
* ``floors``: the fixed numerical noise σ_num = 10⁻³ on both GPs (default: none);
* ``balance``: λ = D/d (default) or 1 (reference);
* ``optimiser``: 200 single L-BFGS iterations, lr 1, memory 100, tol 1e-9 (default) vs 26 steps of
  20 iterations, lr 0.01, memory 7, no convergence test (reference);
* ``start``: the rollout start. Both fits start from the mean of the training sequences' first
  latent states (``model.x0``), so this factor does not differ; the ablation ``start=encode``
  starts each test rollout from the latent of its own first mesh (``model.encode``), to show
  how much the start matters;
* the kernel does not differ: both are the advanced kernels (dynamics: SE + linear with bias +
  white noise).

Variants: ``default``, ``reference``, ``default+X`` (the default with factor X of the reference)
and ``reference-X`` (the reference with factor X of the default), plus the ``start=encode``
variants of both. Per (range, data seed, variant): the balance-1 objective ``L_y + L_x`` at the
fitted parameters (comparable across variants), the optimised objective, the open-loop training
error and the held-out open-loop error (mean node distance, m, over ``n_test`` test sequences;
open loop from the controls alone), and the fit time.

Data: :func:`cloth_gym.data.collect_datasets` per seed, exported with
:func:`cloth_gym.data.export_csv` and read back with :func:`cloth_gym.data.load_csv_ranges` (the
release layout ``reproduce_paper.py --data-dir`` reads), or an existing ``data_dir`` (then the
seed only changes the split). Split: :func:`agents.paper.experiments.sim_split` and
:func:`~agents.paper.experiments.draw_training_set`, as in the paper sweep.
"""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from agents.paper.experiments import draw_training_set, sim_split, trajectory_errors
from cgpdm import CGPDM
from cgpdm.presets import PRESETS, REFERENCE, Preset
from cloth_gym.data import ClothDataset, collect_datasets, export_csv, load_csv_ranges

__all__ = ["FACTORS", "GapConfig", "GapRow", "Variant", "report_markdown", "run_reference_gap", "variants"]

FACTORS = ("init", "floors", "balance", "optimiser")


@dataclass(frozen=True)
class Variant:
    """A fit: its :class:`~cgpdm.presets.Preset` and where its test rollouts start
    (``"x0"``: ``model.x0``; ``"encode"``: each test sequence's encoded first mesh)."""

    name: str
    preset: Preset
    start: str = "x0"


def _with_factor(base: Preset, source: Preset, factor: str, name: str) -> Preset:
    """``base`` with ``factor`` taken from ``source``."""
    if factor == "init":
        changed = replace(base, init=source.init)
    elif factor == "floors":
        changed = replace(base, noise_std_floors=source.noise_std_floors)
    elif factor == "balance":
        changed = replace(base, balance=source.balance)
    elif factor == "optimiser":
        changed = replace(base, fit=dict(source.fit))
    else:
        raise ValueError(f"factor must be one of {FACTORS}, got {factor!r}")
    return replace(changed, name=name, structures=("advanced",))


def variants() -> list[Variant]:
    """The default, the reference, the one-factor ablations both ways and the ``start=encode`` pair."""
    default = replace(PRESETS["default"], structures=("advanced",))
    out = [Variant("default", default), Variant("reference", REFERENCE)]
    out += [Variant(f"default+{f}", _with_factor(default, REFERENCE, f, f"default+{f}")) for f in FACTORS]
    out += [Variant(f"reference-{f}", _with_factor(REFERENCE, default, f, f"reference-{f}")) for f in FACTORS]
    out += [Variant("default start=encode", default, "encode"), Variant("reference start=encode", REFERENCE, "encode")]
    return out


@dataclass(frozen=True)
class GapConfig:
    """What :func:`run_reference_gap` runs.

    Attributes:
        ranges: oscillation ranges R, degrees (the paper's four by default).
        seeds: data seeds (collection seed and split seed).
        n_train, n_test: training and held-out sequences per range.
        n_trajectories: trajectories collected per range (≥ n_train + n_test).
        n_steps: control steps per trajectory (the paper: 100).
        data_dir: read this release-layout folder instead of collecting (the seeds then only
            change the split).
        max_iter: the default fit's iteration budget (the reference preset keeps its 26 steps).
        variant_names: run only these variants (``None``: all of :func:`variants`).
        latent_dim: d.
    """

    ranges: tuple[float, ...] = (30.0, 60.0, 90.0, 120.0)
    seeds: tuple[int, ...] = (0, 1, 2)
    n_train: int = 10
    n_test: int = 10
    n_trajectories: int = 30
    n_steps: int = 100
    data_dir: Path | None = None
    max_iter: int = 200
    variant_names: tuple[str, ...] | None = None
    latent_dim: int = 3

    def __post_init__(self) -> None:
        if self.n_train + self.n_test > self.n_trajectories and self.data_dir is None:
            raise ValueError(f"n_train + n_test = {self.n_train + self.n_test} exceeds n_trajectories "
                             f"= {self.n_trajectories}")
        known = [v.name for v in variants()]
        unknown = sorted(set(self.variant_names or ()) - set(known))
        if unknown:
            raise ValueError(f"unknown variant(s) {unknown}; known: {known}")


@dataclass
class GapRow:
    """One fit's numbers."""

    variant: str
    range_deg: float
    seed: int
    objective_balance1: float  # L_y + L_x at the fitted parameters
    objective: float  # the optimised objective L_y + λ L_x
    train_error: float  # open-loop, m
    test_error: float  # held-out open-loop, m
    iterations: int
    lbfgs_iterations: int
    fit_s: float
    extra: dict[str, Any] = field(default_factory=dict)


def _datasets(config: GapConfig, seed: int) -> dict[float, ClothDataset]:
    """The release-layout datasets of one seed (collected and round-tripped, or read)."""
    if config.data_dir is not None:
        loaded = load_csv_ranges(config.data_dir)
        missing = [r for r in config.ranges if r not in loaded]
        if missing:
            raise ValueError(f"{config.data_dir} has no folder for R = {missing} (has {sorted(loaded)})")
        return {r: loaded[r].with_yz_controls() for r in config.ranges}
    collected = collect_datasets(list(config.ranges), config.n_trajectories, seed, n_steps=config.n_steps,
                                 workers=1, progress=False)
    with tempfile.TemporaryDirectory() as tmp:
        for dataset in collected.values():
            export_csv(dataset, tmp)
        loaded = load_csv_ranges(tmp)
    return {r: loaded[r].with_yz_controls() for r in config.ranges}


def _open_loop(model: CGPDM, Y: np.ndarray, U: np.ndarray, start: str) -> np.ndarray:
    """Per-sequence open-loop errors [B] of ``Y`` [B, N, D] under ``U`` [B, N, E] (last row unused)."""
    x0 = None
    if start == "encode":
        x0 = model.encode(Y[:, 0]).detach().cpu().numpy()
    _, Y_hat = model.rollout(U[:, :-1], x0=x0)
    assert Y_hat is not None
    return trajectory_errors(Y, Y_hat)


def fit_variant(variant: Variant, Y_train: np.ndarray, U_train: np.ndarray, max_iter: int, latent_dim: int = 3,
                seed: int = 0) -> tuple[CGPDM, float]:
    """The fitted world-frame ``CGPDM(latent_dim, "advanced")`` of ``variant`` and its fit seconds."""
    options: dict[str, Any] = {"progress": False}
    if "max_iter" not in variant.preset.fit:
        options["max_iter"] = max_iter
    start = time.perf_counter()
    model = CGPDM(latent_dim, "advanced", seed=seed).fit(list(Y_train), list(U_train), preset=variant.preset,
                                                         **options)
    return model, time.perf_counter() - start


def run_reference_gap(config: GapConfig, log: Callable[[str], object] | None = None) -> list[GapRow]:
    """Every (seed, range, variant) fit of ``config``."""
    chosen = [v for v in variants() if config.variant_names is None or v.name in config.variant_names]
    rows: list[GapRow] = []
    for seed in config.seeds:
        datasets = _datasets(config, seed)
        for range_deg in config.ranges:
            dataset = datasets[range_deg]
            test, pool = sim_split(dataset.n_trajectories, range_deg, seed, config.n_test)
            train = draw_training_set(pool, config.n_train, 0, range_deg, seed)
            Y_tr, U_tr = dataset.Y[list(train)], dataset.U[list(train)]
            Y_te, U_te = dataset.Y[list(test)], dataset.U[list(test)]
            for variant in chosen:
                model, fit_s = fit_variant(variant, Y_tr, U_tr, config.max_iter, config.latent_dim, seed)
                with torch.no_grad():
                    L_y, L_x = model.loss_terms()
                    objective = float(model.loss())
                row = GapRow(variant=variant.name, range_deg=float(range_deg), seed=int(seed),
                             objective_balance1=float(L_y + L_x), objective=objective,
                             train_error=float(_open_loop(model, Y_tr, U_tr, variant.start).mean()),
                             test_error=float(_open_loop(model, Y_te, U_te, variant.start).mean()),
                             iterations=model.n_iterations, lbfgs_iterations=model.n_lbfgs_iterations, fit_s=fit_s)
                rows.append(row)
                if log is not None:
                    log(f"seed {seed} R={range_deg:g} {variant.name}: test {row.test_error:.4f} m, "
                        f"train {row.train_error:.4f} m, L_y+L_x {row.objective_balance1:.1f}, {fit_s:.1f} s")
    return rows


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def report_markdown(rows: Sequence[GapRow], config: GapConfig, command: str) -> str:
    """Tables (mean over the data seeds): held-out open-loop error per range and its ratio to the
    reference preset's, training error, ``L_y + L_x`` and fit time."""
    names = list(dict.fromkeys(r.variant for r in rows))
    ranges = list(dict.fromkeys(r.range_deg for r in rows))

    def cell(name: str, range_deg: float, attr: str) -> float:
        return _mean([getattr(r, attr) for r in rows if r.variant == name and r.range_deg == range_deg])

    header = "| variant | " + " | ".join(f"R = {r:g}°" for r in ranges) + " | mean |"
    rule = "|---|" + "---:|" * (len(ranges) + 1)
    lines = [
        "# The default CGPDM fit vs the reference implementation's training (issue #29)",
        "",
        f"World-frame CGPDM, advanced, d = {config.latent_dim}; {config.n_train} training and {config.n_test} "
        f"held-out sequences per range, {config.n_steps} control steps, data seeds {list(config.seeds)}"
        + (f", data from {config.data_dir}" if config.data_dir is not None else
           ", PyBullet cloth collected per seed and round-tripped through the release layout (export_csv → "
           "load_csv_ranges)") + f"; default fit budget {config.max_iter} iterations. Means over the seeds.",
        "",
    ]
    for title, attr, fmt in (("Held-out open-loop error [m]", "test_error", "{:.4f}"),
                             ("Open-loop training error [m]", "train_error", "{:.4f}"),
                             ("L_y + L_x at the fitted parameters (balance 1; lower is a better optimum)",
                              "objective_balance1", "{:.1f}"),
                             ("Fit wall time [s]", "fit_s", "{:.1f}")):
        lines += [f"## {title}", "", header, rule]
        for name in names:
            values = [cell(name, r, attr) for r in ranges]
            lines.append(f"| {name} | " + " | ".join(fmt.format(v) for v in values) + f" | {fmt.format(_mean(values))} |")
        lines.append("")
    if "reference" in names:
        lines += ["## Held-out error / the reference preset's", "", header, rule]
        for name in names:
            ratios = [cell(name, r, "test_error") / cell("reference", r, "test_error") for r in ranges]
            lines.append(f"| {name} | " + " | ".join(f"{v:.2f}×" for v in ratios) + f" | {_mean(ratios):.2f}× |")
        lines.append("")
    lines += [f"<sub>Written by `{command}`.</sub>", ""]
    return "\n".join(lines)
