"""Model selection for the cloth model: fit every candidate, keep the one that predicts held-out
validation sequences best open loop.

A *candidate* is one combination of frame, structure, latent dimension ``d``, inner-model
options (constructor keywords of the inner class, e.g. ``dynamics_noise_floor``) and fit
options (keywords of its ``fit``, e.g. ``optimise_latents``, ``max_iter``). Each is fitted on
the training sequences and scored on the validation sequences by the mean node distance (m)
between the true meshes and the open-loop prediction from the controls alone, started at each
sequence's own initial held edge. The test data is never seen.

>>> result = select_model(Ys, Us, val_Ys, val_Us, latent_dims=(2, 3), progress=False)  # doctest: +SKIP
>>> result.best                     # the fitted ClothModel with the lowest validation error  # doctest: +SKIP
>>> print(result.to_markdown())     # one row per candidate  # doctest: +SKIP
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from agents.model.cloth_model import FRAMES, HELD_NODES, ClothModel, check_sequences
from cgpdm.metrics import mean_node_distance, node_coverage, open_loop_error
from cloth_gym.utils import as_real_array, show_progress

__all__ = ["Candidate", "SelectionResult", "SelectionRow", "predictive_calibration", "select_model", "validation_error"]


@dataclass(frozen=True)
class Candidate:
    """One configuration: frame, structure, ``d``, inner-model and fit keyword options."""

    frame: str
    structure: str
    latent_dim: int
    model_options: Mapping[str, Any] = field(default_factory=dict)
    fit_options: Mapping[str, Any] = field(default_factory=dict)

    def options_label(self) -> str:
        """Compact ``key=value`` list of the non-default options (``"defaults"`` if none)."""
        items = [f"{k}={v}" for k, v in {**self.model_options, **self.fit_options}.items() if k != "progress"]
        return ", ".join(items) or "defaults"


@dataclass(frozen=True)
class SelectionRow:
    """Outcome of one candidate: validation error (m; ``inf`` if the fit failed), fit wall and
    CPU time of this process (s)."""

    candidate: Candidate
    val_error: float
    fit_seconds: float
    status: str = "ok"
    fit_cpu_seconds: float = math.nan

    def as_dict(self) -> dict[str, Any]:
        c = self.candidate
        return {"frame": c.frame, "structure": c.structure, "latent_dim": c.latent_dim,
                "options": c.options_label(), "val_error_m": self.val_error,
                "fit_s": self.fit_seconds, "fit_cpu_s": self.fit_cpu_seconds, "status": self.status}


@dataclass
class SelectionResult:
    """The best fitted model and the table of all candidates (in fitting order)."""

    best: ClothModel
    best_row: SelectionRow
    rows: list[SelectionRow]
    models: list[ClothModel | None] = field(default_factory=list)  # filled with keep_models=True

    @property
    def table(self) -> list[dict[str, Any]]:
        """One dict per candidate (frame, structure, latent_dim, options, val_error_m, fit_s, status)."""
        return [row.as_dict() for row in self.rows]

    def to_markdown(self) -> str:
        """Markdown table, the selected row in bold."""
        lines = ["| frame | structure | d | options | validation error [m] | fit wall [s] | fit CPU [s] | status |",
                 "|---|---|---|---|---|---|---|---|"]
        for row in self.rows:
            r = row.as_dict()
            err = f"{r['val_error_m']:.4f}" if math.isfinite(r["val_error_m"]) else "failed"
            if row is self.best_row:
                err = f"**{err}** (selected)"
            lines.append(f"| {r['frame']} | {r['structure']} | {r['latent_dim']} | {r['options']} | {err} | "
                         f"{r['fit_s']:.1f} | {r['fit_cpu_s']:.1f} | {r['status']} |")
        return "\n".join(lines)

    def to_csv(self) -> str:
        """CSV text with a header row (columns as :attr:`table`)."""
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=list(self.table[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(self.table)
        return buffer.getvalue()


_Options = Mapping[str, Any] | Sequence[Mapping[str, Any]] | None
"""``fit_options`` / ``model_options`` of :func:`select_model`: one mapping, a sequence of them, or None."""


def validation_error(model: ClothModel, Ys: Sequence[np.ndarray], Us: Sequence[np.ndarray]) -> float:
    """Mean over sequences of the mean node distance (m) between ``Y`` [N_p, D] and the open-loop
    prediction from ``U[:N_p − 1]``, started at the sequence's own initial held edge.

    :func:`cgpdm.metrics.open_loop_error` with ``with_start`` (``ee0=held_edge_of(Y[0])``) and
    :func:`cgpdm.metrics.mean_node_distance`, after checking the inputs. Differs from
    :func:`agents.loop.mbrl.open_loop_error` (which predicts from the model's mean start ``ee0``,
    averages per-step node means, returns NaN for no sequences and checks nothing) and from
    :func:`agents.paper.experiments.trajectory_errors` (per-trajectory errors of given
    predictions); see the former's docstring. Their numbers are not bit-identical.
    """
    checked_Ys, checked_Us = [], []
    for p, (Y, U) in enumerate(zip(Ys, Us)):
        Y = as_real_array(Y, f"Ys[{p}]", "a mesh array [N_p, D] in m", finite=False)
        U = as_real_array(U, f"Us[{p}]", "a control array [N_p - 1 or N_p, E] in m", finite=False)
        if U.shape[0] < Y.shape[0] - 1:
            raise ValueError(f"Us[{p}] has {U.shape[0]} rows; Ys[{p}] needs {Y.shape[0] - 1}")
        checked_Ys.append(Y)
        checked_Us.append(U)
    return open_loop_error(lambda U, Y0: model.predict(U, ee0=model.held_edge_of(Y0)), checked_Ys, checked_Us,
                           mean_node_distance, with_start=True)


def predictive_calibration(model: ClothModel, Ys: Sequence[np.ndarray], Us: Sequence[np.ndarray],
                           n_samples: int | None = None,
                           seed: int = 0, k: float = 2.0) -> float:
    """Calibration of a ClothModel's open-loop predictive variance: the fraction of the free nodes' true
    coordinates inside μ ± kσ (:func:`cgpdm.metrics.node_coverage`; nominal 0.954 for k = 2).

    Contract: ``Ys`` are meshes [N, D] of one length N, ``Us`` controls with ≥ N − 1 rows (the first
    N − 1 are used); every sequence is predicted open loop from its own initial held edge
    (``ee0=held_edge_of(Y[0])``), batched; the held nodes (``model.held_nodes``, known exactly) are
    left out. ``n_samples=None``: μ is the mean rollout and σ² the decoder variance along the mean
    latent path (``predict(..., return_var=True)``, per sequence); else μ and σ² come from
    ``n_samples`` sampled latent trajectories (``rollout(..., n_samples, seed)``): μ their mean and
    σ² the variance across them plus the mean decoder variance at the sampled latents. A value well
    below nominal is an overconfident model, well above an underconfident one.
    """
    Y = np.stack(Ys)  # [B, N, D]
    U = np.stack([u[: Y.shape[1] - 1] for u in Us])
    ee0 = model.held_edge_of(Y[:, 0])
    free = np.setdiff1d(np.arange(Y.shape[2] // 3), model.held_nodes)
    if n_samples is None:
        mean = model.rollout(U, ee0=ee0).Y
        var = np.stack([model.predict(u, ee0=e, return_var=True)[1] for u, e in zip(U, ee0)])
        return node_coverage(Y, mean, var, free, k)
    import torch

    sampled = model.rollout(U, ee0=ee0, n_samples=n_samples, seed=seed)  # Y [B, S, N, D]
    B, S, N, _ = sampled.Y.shape
    _, dec_var = model.decode(torch.as_tensor(sampled.X.reshape(B * S * N, -1)), sampled.ee.reshape(-1, 3))
    total_var = sampled.Y.var(axis=1) + dec_var.numpy().reshape(B, S, N, -1).mean(axis=1)
    return node_coverage(Y, sampled.Y.mean(axis=1), total_var, free, k)


def select_model(
    Ys: Sequence[np.ndarray],
    Us: Sequence[np.ndarray],
    val_Ys: Sequence[np.ndarray],
    val_Us: Sequence[np.ndarray],
    latent_dims: Sequence[int] = (2, 3, 4, 6),
    structures: Sequence[str] = ("advanced", "naive"),
    frames: Sequence[str] = ("held_edge",),
    fit_options: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None,
    model_options: Mapping[str, Any] | Sequence[Mapping[str, Any]] | None = None,
    seed: int = 0,
    progress: bool = True,
    model_class: type | None = None,
    held_nodes: Sequence[int] = HELD_NODES,
    keep_models: bool = False,
) -> SelectionResult:
    """Fit every candidate on ``(Ys, Us)`` and select the lowest open-loop validation error.

    Args:
        Ys, Us: training meshes [N_p, D] (world frame, m) and controls [N_p − 1 or N_p, E].
        val_Ys, val_Us: validation sequences, same layout, disjoint from training and test data.
        latent_dims: ``d`` values to try.
        structures: inner-model ``structure`` values (CGPDM: ``"advanced"``, ``"naive"``).
        frames: ClothModel frames to try (``"held_edge"``, ``"world"``).
        fit_options: keywords for the inner ``fit`` (one mapping, or a sequence of mappings, each
            a separate candidate axis value). ``progress`` defaults to ``False`` inside.
        model_options: keywords for the inner constructor besides ``latent_dim``, ``structure``,
            ``seed`` (one mapping or a sequence, as ``fit_options``).
        seed: the inner models' seed.
        progress: a tqdm bar over candidates showing the best error so far.
        model_class: inner class (default :class:`cgpdm.CGPDM`), called as
            ``model_class(latent_dim=d, structure=s, seed=seed, **model_options)``.
        held_nodes: the held mesh nodes (default corners 56, 63).
        keep_models: also keep every fitted model in ``result.models`` (memory: one GP each).

    Returns:
        :class:`SelectionResult` (``best`` model, ``best_row``, ``rows`` table). A candidate whose
        fit raises (e.g. a failed Cholesky) gets error ``inf`` and its message as status.

    Raises:
        ValueError: an empty axis, an unknown frame, or every candidate failed.
    """
    if model_class is None:
        from cgpdm import CGPDM

        model_class = CGPDM
    candidates = _candidates(latent_dims, structures, frames, fit_options, model_options)
    Ys, Us = check_sequences(Ys, Us, "Ys", "Us", held_nodes)  # bad data raises here, not per candidate
    val_Ys, val_Us = check_sequences(val_Ys, val_Us, "val_Ys", "val_Us", held_nodes,
                                     expect=(Ys[0].shape[1], Us[0].shape[1]))
    rows: list[SelectionRow] = []
    models: list[ClothModel | None] = []
    best: tuple[float, ClothModel | None, SelectionRow | None] = (math.inf, None, None)
    bar = tqdm(candidates, desc="select_model", unit="fit", disable=not show_progress(progress))
    for cand in bar:
        bar.set_postfix_str(f"{cand.frame} {cand.structure} d={cand.latent_dim}")
        model, row = _evaluate(cand, model_class, seed, held_nodes, Ys, Us, val_Ys, val_Us)
        rows.append(row)
        models.append(model if keep_models else None)
        if row.val_error < best[0]:
            best = (row.val_error, model, row)
        bar.set_postfix_str(f"best {best[0]:.4f} m")
    bar.close()
    _, best_model, best_row = best
    if best_model is None or best_row is None:  # both are set together, by the first candidate that fits
        raise ValueError("every candidate failed to fit: " + "; ".join(r.status for r in rows))
    return SelectionResult(best=best_model, best_row=best_row, rows=rows, models=models)


def _evaluate(cand: Candidate, model_class: type, seed: int, held_nodes: Sequence[int], Ys: list[np.ndarray],
              Us: list[np.ndarray], val_Ys: list[np.ndarray],
              val_Us: list[np.ndarray]) -> tuple[ClothModel | None, SelectionRow]:
    """Fit one candidate and score it; failures of the fit become a row with error ``inf``."""
    inner = model_class(latent_dim=cand.latent_dim, structure=cand.structure, seed=seed, **cand.model_options)
    model = ClothModel(inner, frame=cand.frame, held_nodes=held_nodes)
    start, cpu = time.perf_counter(), time.process_time()
    try:
        model.fit(Ys, Us, **{"progress": False, **cand.fit_options})
    except (ArithmeticError, RuntimeError, ValueError) as exc:  # e.g. cgpdm.CholeskyError (a ValueError)
        return None, SelectionRow(cand, math.inf, time.perf_counter() - start, f"fit failed: {exc}",
                                  time.process_time() - cpu)
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    error = validation_error(model, val_Ys, val_Us)
    return model, SelectionRow(cand, error if math.isfinite(error) else math.inf, elapsed,
                               "ok" if math.isfinite(error) else "non-finite prediction", cpu)


def _candidates(latent_dims: Sequence[int], structures: Sequence[str], frames: Sequence[str],
                fit_options: _Options, model_options: _Options) -> list[Candidate]:
    fit_axis, model_axis = _option_axis(fit_options, "fit_options"), _option_axis(model_options, "model_options")
    for name, axis in (("latent_dims", latent_dims), ("structures", structures), ("frames", frames)):
        if isinstance(axis, (str, bytes)) or len(axis) == 0:
            raise ValueError(f"{name} must be a non-empty sequence, got {axis!r}")
    bad = [f for f in frames if f not in FRAMES]
    if bad:
        raise ValueError(f"frames must be among {FRAMES}, got {bad}")
    for d in latent_dims:
        if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 1:
            raise ValueError(f"latent_dims must hold positive ints, got {d!r}")
    return [Candidate(f, s, int(d), dict(m), dict(o))
            for f, s, d, m, o in itertools.product(frames, structures, latent_dims, model_axis, fit_axis)]


def _option_axis(options: _Options, name: str) -> list[Mapping[str, Any]]:
    if options is None:
        return [{}]
    if isinstance(options, Mapping):
        return [options]
    if isinstance(options, (str, bytes)) or not isinstance(options, Sequence) or len(options) == 0 \
            or not all(isinstance(o, Mapping) for o in options):
        raise ValueError(f"{name} must be a mapping or a non-empty sequence of mappings, got {options!r}")
    return list(options)
