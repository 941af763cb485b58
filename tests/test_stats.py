"""agents.loop.stats / agents.paper.stats: mean ± CI and t-test helpers against scipy, and the paper's star thresholds."""

import math

import numpy as np
import pytest
from scipy import stats

from agents.loop.stats import mean_ci
from agents.paper.stats import significance_stars, ttest


def test_mean_ci_matches_scipy_t_interval():
    sample = np.random.default_rng(0).normal(0.2, 0.05, size=50)
    result = mean_ci(sample)
    low, high = stats.t.interval(0.95, df=49, loc=sample.mean(), scale=stats.sem(sample))
    assert result.mean == pytest.approx(sample.mean())
    assert result.low == pytest.approx(low) and result.high == pytest.approx(high)
    assert result.n == 50 and result.format() == f"{sample.mean():.2f} ± {(high - low) / 2:.2f}"


def test_mean_ci_other_level_and_edge_cases():
    sample = [1.0, 2.0, 4.0]
    low, high = stats.t.interval(0.9, df=2, loc=np.mean(sample), scale=stats.sem(sample))
    assert mean_ci(sample, level=0.9).half_width == pytest.approx((high - low) / 2)
    assert math.isnan(mean_ci([3.0]).half_width)
    with pytest.raises(ValueError, match="values"):
        mean_ci([])
    with pytest.raises(ValueError, match="non-finite"):
        mean_ci([1.0, np.nan])
    with pytest.raises(ValueError, match="level"):
        mean_ci(sample, level=1.5)


@pytest.mark.parametrize("kind", ["independent", "welch", "paired"])
def test_ttest_matches_scipy(kind):
    rng = np.random.default_rng(1)
    a, b = rng.normal(0.10, 0.02, 30), rng.normal(0.12, 0.04, 30)
    expected = stats.ttest_rel(a, b) if kind == "paired" else stats.ttest_ind(a, b, equal_var=kind == "independent")
    result = ttest(a, b, kind=kind)
    assert result.statistic == pytest.approx(expected.statistic)
    assert result.p_value == pytest.approx(expected.pvalue)
    assert result.stars == significance_stars(expected.pvalue)


def test_ttest_degenerate_and_bad_input():
    assert ttest([1.0, 1.0], [1.0, 1.0]).p_value == 1.0
    assert ttest([1.0, 1.0], [2.0, 2.0]).stars == "****"
    with pytest.raises(ValueError, match="kind"):
        ttest([1, 2], [3, 4], kind="mannwhitney")
    with pytest.raises(ValueError, match="at least 2"):
        ttest([1.0], [1.0, 2.0])
    with pytest.raises(ValueError, match="equal sizes"):
        ttest([1.0, 2.0], [1.0, 2.0, 3.0], kind="paired")


@pytest.mark.parametrize(
    ("p", "label"),
    [(1.0, "ns"), (0.0501, "ns"), (0.05, "*"), (0.0101, "*"), (0.01, "**"), (0.00101, "**"),
     (1e-3, "***"), (1.01e-4, "***"), (1e-4, "****"), (0.0, "****")],
)
def test_star_thresholds_are_the_papers(p, label):
    assert significance_stars(p) == label


def test_star_rejects_non_probabilities():
    with pytest.raises(ValueError, match="p_value"):
        significance_stars(1.2)
