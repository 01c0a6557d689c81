"""Bootstrap confidence intervals: known cases and properties."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from nkbench.report.aggregate import NAV_METRICS, aggregate_values, bootstrap_ci


def test_constant_sample_has_a_zero_width_interval():
    assert bootstrap_ci(np.full(50, 3.5), 0) == (3.5, 3.5)


def test_bernoulli_half_matches_the_normal_approximation():
    # n = 400, p = 0.5: the 95% interval of the mean is 0.5 +- 1.96 * 0.025 = [0.451, 0.549].
    x = np.r_[np.ones(200), np.zeros(200)]
    lo, hi = bootstrap_ci(x, 0, n_boot=4000)
    assert lo == pytest.approx(0.451, abs=0.006)
    assert hi == pytest.approx(0.549, abs=0.006)


def test_seeded_and_reproducible():
    x = np.random.default_rng(1).normal(size=30)
    assert bootstrap_ci(x, [0, 7]) == bootstrap_ci(x, [0, 7])
    assert bootstrap_ci(x, [0, 7]) != bootstrap_ci(x, [1, 7])


def test_percent_metrics_scale_their_interval():
    sr = next(m for m in NAV_METRICS if m.name == "SR")
    c = aggregate_values(np.array([1.0, 0.0, 1.0, 1.0]), sr, True, 0, "k")
    assert c.value == 75.0 and 0.0 <= c.ci_low <= 75.0 <= c.ci_high <= 100.0 and c.n == 4
    nan = aggregate_values(np.array([np.nan, np.nan]), sr, True, 0, "k")
    assert nan.missing


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(0, 500, allow_nan=False), min_size=1, max_size=40))
def test_interval_lies_within_the_sample_range(values):
    x = np.asarray(values)
    lo, hi = bootstrap_ci(x, 0, n_boot=200)
    assert x.min() - 1e-9 <= lo <= hi <= x.max() + 1e-9
