"""Prediction-error measures for observation trajectories (numpy in, float out)."""

from __future__ import annotations

import numpy as np

__all__ = ["mean_node_distance", "prediction_error", "rmse"]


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
