"""The paper's significance tests: two-sided t-tests and their stars (Fig. 5).

* :func:`ttest`: two-sided t-test (scipy), independent samples with equal variances by
  default — what the paper's Statannotations ``t-test_ind`` runs — or Welch / paired.
* :func:`significance_stars`: the paper's notation (Fig. 5): ``ns`` 5e-2 < p ≤ 1,
  ``*`` 1e-2 < p ≤ 5e-2, ``**`` 1e-3 < p ≤ 1e-2, ``***`` 1e-4 < p ≤ 1e-3, ``****`` p ≤ 1e-4.

The mean ± CI of the tables is :func:`agents.loop.stats.mean_ci` (evaluations use it too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats as _scipy_stats

from agents.loop.stats import as_sample

__all__ = ["STAR_THRESHOLDS", "TTestResult", "significance_stars", "ttest"]

# (upper bound of p, label), checked in order: p ≤ bound gives the label.
STAR_THRESHOLDS: tuple[tuple[float, str], ...] = ((1e-4, "****"), (1e-3, "***"), (1e-2, "**"), (5e-2, "*"))


@dataclass(frozen=True)
class TTestResult:
    """Two-sided t-test: statistic, p-value, the paper's stars and the variant that ran."""

    statistic: float
    p_value: float
    stars: str
    kind: str


def significance_stars(p_value: float) -> str:
    """The paper's label of a p-value: ``ns``, ``*``, ``**``, ``***`` or ``****``."""
    if not (isinstance(p_value, (int, float, np.floating)) and 0 <= p_value <= 1):
        raise ValueError(f"p_value must be in [0, 1], got {p_value!r}")
    for bound, label in STAR_THRESHOLDS:
        if p_value <= bound:
            return label
    return "ns"


def ttest(a: Any, b: Any, kind: str = "independent") -> TTestResult:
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
    x, y = as_sample(a, "a"), as_sample(b, "b")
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
