"""Mean ± 95 % CI of a sample: the summary of evaluations, benchmarks and the paper's tables.

* :func:`mean_ci`: the mean of a sample and the half width of its Student-t confidence
  interval, ``t_{1-(1-level)/2, n-1} · s / √n`` with ``s`` the sample standard deviation
  (ddof = 1). For the sweep table (:mod:`agents.paper.experiment_report`) the sample is the
  ``draws × tests`` per-trajectory errors of one cell (the paper's "mean and 95 % confidence
  intervals"), treated as independent; the errors of one training draw are correlated, so this
  interval is narrower than one over the draw means (:func:`mean_ci` of the per-draw means, also
  reported in the CSV).
* :func:`as_sample`: the check every statistic here and in :mod:`agents.paper.stats` applies
  to its samples (real, finite, flattened).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats as _scipy_stats

from cloth_gym.utils import as_real_array

__all__ = ["MeanCI", "as_sample", "mean_ci"]


@dataclass(frozen=True)
class MeanCI:
    """Sample mean, CI half width (same units), sample size and confidence level."""

    mean: float
    half_width: float
    n: int
    level: float

    @property
    def low(self) -> float:
        return self.mean - self.half_width

    @property
    def high(self) -> float:
        return self.mean + self.half_width

    def format(self, digits: int = 2) -> str:
        """``"0.15 ± 0.02"`` (``"nan"`` parts for an empty sample)."""
        return f"{self.mean:.{digits}f} ± {self.half_width:.{digits}f}"


def as_sample(values: Any, name: str) -> np.ndarray:
    """``values`` as a flat float array; ValueError naming ``name`` for non-real or non-finite values."""
    array = as_real_array(values, name, "a sample of real numbers", finite=False).reshape(-1)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains non-finite values")
    return array


def mean_ci(values: Any, level: float = 0.95) -> MeanCI:
    """Mean and Student-t confidence half width of a 1-D sample (any shape is flattened).

    Args:
        values: the sample, e.g. per-trajectory errors in m.
        level: confidence level in (0, 1).

    Returns:
        :class:`MeanCI`; a single value has half width NaN (no spread to estimate).
        Raises ValueError on an empty sample, non-finite values or a bad ``level``.
    """
    if not (isinstance(level, (int, float)) and 0 < level < 1):
        raise ValueError(f"level must be in (0, 1), got {level!r}")
    sample = as_sample(values, "values")
    if sample.size == 0:
        raise ValueError("values must hold at least one number")
    mean = float(sample.mean())
    if sample.size < 2:
        return MeanCI(mean, math.nan, 1, float(level))
    sem = float(sample.std(ddof=1)) / math.sqrt(sample.size)
    t = float(_scipy_stats.t.ppf(0.5 + level / 2, df=sample.size - 1))
    return MeanCI(mean, t * sem, int(sample.size), float(level))
