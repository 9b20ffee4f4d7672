"""The reports' bootstrap interval rule (checkerpose.eval.bootstrap) against values derived here by hand and
from scipy.stats' t and normal distributions, and its use with scipy.stats.bootstrap's percentile method."""

from __future__ import annotations

import inspect
import itertools
import math

import numpy as np
import pytest
from scipy import stats

from checkerpose.eval.bootstrap import FEWEST_ITEMS, expanded_confidence, expanded_percentiles, fewest_items


def _normal_tail(z: float) -> float:
    """Φ(−z), written with math.erfc only."""
    return 0.5 * math.erfc(z / math.sqrt(2.0))


def test_eight_items_at_95_percent_by_hand():
    # t_{7, 0.975} = 2.364624 (any t table: 2.365); √(8/7) = 1.0690450; z = 2.5278897; Φ(−z) = 0.0057375.
    z = math.sqrt(8 / 7) * 2.364624251592784
    tail = _normal_tail(z) * 100
    low, high = expanded_percentiles(8, 0.95)
    assert low == pytest.approx(tail, abs=1e-9)
    assert high == pytest.approx(100 - tail, abs=1e-9)
    assert low == pytest.approx(0.57375, abs=1e-5)
    assert expanded_confidence(8, 0.95) == pytest.approx(1 - 2 * tail / 100, abs=1e-12)


@pytest.mark.parametrize(("n", "confidence"), [(2, 0.95), (5, 0.9), (8, 0.99), (30, 0.95), (300, 0.8)])
def test_matches_scipy_t_and_norm(n, confidence):
    alpha = 1 - confidence
    z = math.sqrt(n / (n - 1)) * stats.t.isf(alpha / 2, df=n - 1)
    tail = stats.norm.cdf(-z)
    low, high = expanded_percentiles(n, confidence)
    assert low == pytest.approx(100 * tail, rel=1e-9, abs=1e-12)
    assert high == pytest.approx(100 * (1 - tail), rel=1e-12)
    assert low + high == pytest.approx(100, abs=1e-12)


def test_many_items_give_the_plain_percentiles():
    assert expanded_percentiles(10**9, 0.95) == pytest.approx((2.5, 97.5), abs=1e-6)
    assert expanded_confidence(10**9, 0.9) == pytest.approx(0.9, abs=1e-8)


def test_wider_at_fewer_items():
    lows = [expanded_percentiles(n, 0.95)[0] for n in (2, 3, 5, 8, 20, 100, 1000)]
    assert all(a < b for a, b in itertools.pairwise(lows))
    assert lows[-1] < 2.5


def test_scipy_percentile_bootstrap_reads_the_expanded_percentiles():
    """scipy.stats.bootstrap's percentile interval at expanded_confidence is numpy's percentiles at
    expanded_percentiles of the same bootstrap distribution."""
    data = np.random.default_rng(3).lognormal(size=8)
    seed_keyword = "rng" if "rng" in inspect.signature(stats.bootstrap).parameters else "random_state"
    result = stats.bootstrap(
        (data,),
        np.mean,
        n_resamples=4000,
        method="percentile",
        confidence_level=expanded_confidence(8, 0.95),
        **{seed_keyword: np.random.default_rng(4)},
    )
    low, high = np.percentile(result.bootstrap_distribution, expanded_percentiles(8, 0.95))
    assert result.confidence_interval.low == pytest.approx(low, rel=1e-12)
    assert result.confidence_interval.high == pytest.approx(high, rel=1e-12)


@pytest.mark.parametrize("n", [0, 1, -3, 2.0, True, "8", None])
def test_bad_item_count_is_named(n):
    with pytest.raises(ValueError, match=r"^n: expected an integer number of items ≥ 2.*found"):
        expanded_percentiles(n, 0.95)


def test_numpy_integer_item_count_is_accepted():
    assert expanded_percentiles(np.int64(8), 0.95) == expanded_percentiles(8, 0.95)


@pytest.mark.parametrize("confidence", [0, 1, 95, -0.5, float("nan"), True, "0.95"])
def test_bad_confidence_is_named(confidence):
    with pytest.raises(ValueError, match=r"^confidence: expected a level strictly between 0 and 1.*found"):
        expanded_confidence(8, confidence)


@pytest.mark.parametrize("confidence", [0.5, 0.75, 0.875, 0.9, 0.95, 0.99])
def test_fewest_items_is_the_smallest_sign_test_that_reaches_the_level(confidence):
    """The fewest n whose n items all of one sign give scipy's exact two-sided binomial p ≤ 1 − confidence
    (0.875 is an exact power of 2: 4 items give p = 0.125 exactly)."""
    alpha = 1 - confidence
    reference = next(n for n in range(1, 30) if stats.binomtest(n, n, 0.5).pvalue <= alpha * (1 + 1e-12))
    assert fewest_items(confidence) == max(2, reference)


def test_the_shared_threshold_is_six_items_at_95_percent():
    assert FEWEST_ITEMS == fewest_items(0.95) == 6
    assert stats.binomtest(5, 5, 0.5).pvalue == pytest.approx(0.0625) and stats.binomtest(6, 6).pvalue < 0.05
    for bad in (0, 1, 1.5, True, "0.95"):
        with pytest.raises(ValueError, match="confidence"):
            fewest_items(bad)
