"""Summary statistics of the paper's tables and boxplots: mean ± 95 % CI and t-test stars.

* :func:`mean_ci`: the mean of a sample and the half width of its Student-t confidence
  interval, ``t_{1-(1-level)/2, n-1} · s / √n`` with ``s`` the sample standard deviation
  (ddof = 1). For the sweep table the sample is the ``draws × tests`` per-trajectory
  errors of one cell (the paper's "mean and 95 % confidence intervals"), treated as
  independent; the errors of one training draw are correlated, so this interval is
  narrower than one over the draw means (:func:`mean_ci` of the per-draw means, also
  reported in the CSV).
* :func:`ttest`: two-sided t-test (scipy), independent samples with equal variances by
  default — what the paper's Statannotations ``t-test_ind`` runs — or Welch / paired.
* :func:`significance_stars`: the paper's notation (Fig. 5): ``ns`` 5e-2 < p ≤ 1,
  ``*`` 1e-2 < p ≤ 5e-2, ``**`` 1e-3 < p ≤ 1e-2, ``***`` 1e-4 < p ≤ 1e-3, ``****`` p ≤ 1e-4.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats as _scipy_stats

from cloth_gym.utils import as_real_array

__all__ = ["STAR_THRESHOLDS", "MeanCI", "TTestResult", "mean_ci", "significance_stars", "ttest"]

# (upper bound of p, label), checked in order: p ≤ bound gives the label.
STAR_THRESHOLDS: tuple[tuple[float, str], ...] = ((1e-4, "****"), (1e-3, "***"), (1e-2, "**"), (5e-2, "*"))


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


@dataclass(frozen=True)
class TTestResult:
    """Two-sided t-test: statistic, p-value, the paper's stars and the variant that ran."""

    statistic: float
    p_value: float
    stars: str
    kind: str


def _sample(values, name: str) -> np.ndarray:
    array = as_real_array(values, name, "a sample of real numbers", finite=False).reshape(-1)
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} contains non-finite values")
    return array


def mean_ci(values, level: float = 0.95) -> MeanCI:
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
    sample = _sample(values, "values")
    if sample.size == 0:
        raise ValueError("values must hold at least one number")
    mean = float(sample.mean())
    if sample.size < 2:
        return MeanCI(mean, math.nan, 1, float(level))
    sem = float(sample.std(ddof=1)) / math.sqrt(sample.size)
    t = float(_scipy_stats.t.ppf(0.5 + level / 2, df=sample.size - 1))
    return MeanCI(mean, t * sem, int(sample.size), float(level))


def significance_stars(p_value: float) -> str:
    """The paper's label of a p-value: ``ns``, ``*``, ``**``, ``***`` or ``****``."""
    if not (isinstance(p_value, (int, float, np.floating)) and 0 <= p_value <= 1):
        raise ValueError(f"p_value must be in [0, 1], got {p_value!r}")
    for bound, label in STAR_THRESHOLDS:
        if p_value <= bound:
            return label
    return "ns"


def ttest(a, b, kind: str = "independent") -> TTestResult:
    """Two-sided t-test of equal means of samples ``a`` and ``b`` (scipy.stats).

    Args:
        a, b: 1-D samples (flattened).
        kind: ``"independent"`` (Student, equal variances: ``scipy.stats.ttest_ind``, the
            paper's Statannotations ``t-test_ind``), ``"welch"`` (unequal variances) or
            ``"paired"`` (``ttest_rel``; ``a``, ``b`` of equal size, matched pairs).

    Returns:
        :class:`TTestResult`. Two identical constant samples give p = 1 (``ns``) rather
        than scipy's NaN; two different constant samples give p = 0 (``****``).
    """
    if kind not in ("independent", "welch", "paired"):
        raise ValueError(f"kind must be 'independent', 'welch' or 'paired', got {kind!r}")
    x, y = _sample(a, "a"), _sample(b, "b")
    if x.size < 2 or y.size < 2:
        raise ValueError(f"a and b need at least 2 values each, got {x.size} and {y.size}")
    if kind == "paired" and x.size != y.size:
        raise ValueError(f"a paired t-test needs equal sizes, got {x.size} and {y.size}")
    spread = np.ptp(x - y) if kind == "paired" else max(np.ptp(x), np.ptp(y))
    if spread == 0:  # zero variance: scipy cannot form the statistic
        gap = float(np.mean(x) - np.mean(y))
        statistic, p_value = (math.copysign(math.inf, gap), 0.0) if gap != 0 else (0.0, 1.0)
    else:
        result = _scipy_stats.ttest_rel(x, y) if kind == "paired" else \
            _scipy_stats.ttest_ind(x, y, equal_var=kind == "independent")
        statistic, p_value = float(result.statistic), float(result.pvalue)
    return TTestResult(statistic, p_value, significance_stars(p_value), kind)
