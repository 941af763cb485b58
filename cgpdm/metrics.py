"""Prediction-error measures for observation trajectories (numpy in, float out)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = ["mean_node_distance", "node_coverage", "open_loop_error", "prediction_error", "rmse"]


def rmse(Y_true: np.ndarray, Y_pred: np.ndarray) -> float:
    """Root-mean-square error over all entries of two equally shaped arrays [..., D]."""
    Y_true, Y_pred = _check_pair(Y_true, Y_pred)
    return float(np.sqrt(np.mean((Y_true - Y_pred) ** 2)))


def mean_node_distance(Y_true: np.ndarray, Y_pred: np.ndarray) -> float:
    """Mean Euclidean distance between corresponding 3-D points (the paper's cloth error).

    ``D`` must be a multiple of 3; each row is read as ``D / 3`` points ``(x, y, z)``
    stored consecutively. Units: those of the observations (e.g. metres).
    """
    Y_true, Y_pred = _check_pair(Y_true, Y_pred)
    if Y_true.shape[-1] % 3 != 0:
        raise ValueError(f"mean_node_distance needs D divisible by 3, got D = {Y_true.shape[-1]}")
    diff = (Y_true - Y_pred).reshape(*Y_true.shape[:-1], -1, 3)
    return float(np.linalg.norm(diff, axis=-1).mean())


def prediction_error(Y_true: np.ndarray, Y_pred: np.ndarray, metric: str = "auto") -> float:
    """Error by name: ``"rmse"``, ``"node_distance"``, or ``"auto"`` (node distance if
    ``D % 3 == 0`` else RMSE)."""
    if metric == "auto":
        metric = "node_distance" if np.shape(Y_true)[-1] % 3 == 0 else "rmse"
    if metric == "rmse":
        return rmse(Y_true, Y_pred)
    if metric == "node_distance":
        return mean_node_distance(Y_true, Y_pred)
    raise ValueError(f"metric must be 'auto', 'rmse' or 'node_distance', got {metric!r}")


def _check_pair(Y_true: np.ndarray, Y_pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    Y_true = np.asarray(Y_true, dtype=np.float64)
    Y_pred = np.asarray(Y_pred, dtype=np.float64)
    if Y_true.shape != Y_pred.shape:
        raise ValueError(f"Y_true and Y_pred shapes differ: {Y_true.shape} vs {Y_pred.shape}")
    return Y_true, Y_pred


def open_loop_error(
    predict: Callable[..., np.ndarray],
    Ys: Sequence[np.ndarray] | np.ndarray,
    Us: Sequence[np.ndarray] | np.ndarray,
    metric: Callable[[np.ndarray, np.ndarray], float] = rmse,
    *,
    with_start: bool = False,
    batched: bool = False,
) -> float:
    """The open-loop error of a model: the mean over sequences of ``metric(Y, predict(U[:len(Y) − 1]))``.

    The one open-loop error of the code base; callers choose how the model predicts (``predict``)
    and how one prediction is scored (``metric``, default :func:`rmse`; the cloth's is
    :func:`mean_node_distance`):

    * ``with_start``: ``predict(U, Y[0])`` gets each sequence's first observation too (a model
      started where the sequence starts, e.g. ``ClothModel.predict(U, ee0=held_edge_of(Y0))``);
    * ``batched``: ``Ys`` [B, N, D] and ``Us`` [B, ≥ N − 1, E] are arrays of equal-length
      sequences, predicted in one call on ``Us[:, :N − 1]`` (``Ys[:, 0]`` with ``with_start``) and
      scored by one ``metric`` call over the whole batch (a vectorised rollout; equal to the
      per-sequence mean only in exact arithmetic).

    Checks nothing itself (``metric`` checks shapes); no sequences give NaN.
    """
    if batched:
        Y, U = np.asarray(Ys), np.asarray(Us)
        U = U[:, : Y.shape[1] - 1]
        return float(metric(Y, predict(U, Y[:, 0]) if with_start else predict(U)))
    errors: list[Any] = [metric(Y, predict(U[: len(Y) - 1], Y[0]) if with_start else predict(U[: len(Y) - 1]))
                         for Y, U in zip(Ys, Us)]
    return float(np.mean(errors)) if errors else float("nan")


def node_coverage(Y_true: np.ndarray, mean: np.ndarray, var: np.ndarray, nodes: Sequence[int] | np.ndarray,
                  k: float = 2.0) -> float:
    """Calibration of a predictive variance: the fraction of the ``nodes``' true coordinates inside μ ± kσ.

    ``Y_true``, ``mean`` and ``var`` are equally shaped [..., 3·n_nodes] node-major arrays (x, y, z per
    node; ``var`` the predictive variance of each coordinate, negative entries read as 0); ``nodes``
    indexes the nodes that count (e.g. the free ones: a held node is known exactly). Returns the
    fraction in [0, 1] of coordinates with |y − μ| ≤ k·σ over every leading index and the selected
    nodes; a calibrated Gaussian gives erf(k / √2) (0.954 for k = 2).
    """
    shape = (*np.shape(Y_true)[:-1], -1, 3)
    err = np.abs(Y_true - mean).reshape(shape)[..., nodes, :]
    sigma = np.sqrt(np.maximum(var, 0.0)).reshape(shape)[..., nodes, :]
    return float((err <= k * sigma).mean())
