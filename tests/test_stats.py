"""Tests of omnirobot.analysis.stats: paired differences against SciPy on known cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from omnirobot.analysis.stats import HIGHER, NOT_SIGNIFICANT, YES, paired_difference


def test_wilcoxon_exact_known_case():
    # ten positive differences 1..10: the exact two-sided p-value is 2 / 2**10
    b = np.zeros(10)
    a = np.arange(1.0, 11.0)
    res = paired_difference(a, b, n_boot=2000)
    assert res.p_value == pytest.approx(2 / 2**10, rel=1e-12)
    assert res.p_value == stats.wilcoxon(a - b).pvalue
    assert res.n == 10
    assert res.mean_diff == pytest.approx(5.5)
    assert res.median_diff == pytest.approx(5.5)
    assert res.mean_a == pytest.approx(5.5) and res.mean_b == 0.0


def test_bootstrap_ci_equals_scipy_percentile_bootstrap():
    rng = np.random.default_rng(1)
    a = rng.normal(1.0, 1.0, 40)
    b = a - rng.normal(0.3, 0.5, 40)
    res = paired_difference(a, b, n_boot=3000, seed=5)
    ref = stats.bootstrap(
        (a - b,),
        np.mean,
        n_resamples=3000,
        method="percentile",
        confidence_level=0.95,
        rng=np.random.default_rng(5),
    )
    # same resamples; the quantile may differ in the last bits (interpolation arithmetic)
    assert res.ci_low == pytest.approx(ref.confidence_interval.low, rel=1e-12)
    assert res.ci_high == pytest.approx(ref.confidence_interval.high, rel=1e-12)
    assert res.p_value == stats.wilcoxon(a - b).pvalue
    # another confidence level
    res90 = paired_difference(a, b, n_boot=3000, seed=5, confidence=0.9)
    ref90 = stats.bootstrap(
        (a - b,), np.mean, n_resamples=3000, method="percentile", confidence_level=0.9,
        rng=np.random.default_rng(5),
    )  # fmt: skip
    assert (res90.ci_low, res90.ci_high) == pytest.approx(
        tuple(ref90.confidence_interval), rel=1e-12
    )
    assert res90.ci_high - res90.ci_low < res.ci_high - res.ci_low


def test_bootstrap_ci_close_to_normal_theory_for_large_n():
    rng = np.random.default_rng(2)
    d = rng.normal(0.2, 1.0, 2000)
    res = paired_difference(d, np.zeros_like(d), n_boot=10000, seed=0)
    half = 1.959964 * d.std(ddof=1) / np.sqrt(d.size)
    assert res.ci_low == pytest.approx(d.mean() - half, abs=0.01)
    assert res.ci_high == pytest.approx(d.mean() + half, abs=0.01)
    assert res.ci_low < res.mean_diff < res.ci_high


def test_same_seed_same_interval_and_seed_matters():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=30), rng.normal(size=30)
    r1 = paired_difference(a, b, seed=7, n_boot=500)
    r2 = paired_difference(a, b, seed=7, n_boot=500)
    r3 = paired_difference(a, b, seed=8, n_boot=500)
    assert (r1.ci_low, r1.ci_high) == (r2.ci_low, r2.ci_high)
    assert (r1.ci_low, r1.ci_high) != (r3.ci_low, r3.ci_high)


def test_verdicts():
    rng = np.random.default_rng(4)
    a = rng.normal(1.0, 0.1, 30)
    assert paired_difference(a, a - 0.5, n_boot=1000).verdict() == YES
    assert paired_difference(a, a + 0.5, n_boot=1000).verdict() == HIGHER
    noise = rng.normal(0, 1.0, 30)
    assert paired_difference(a, a + noise - noise.mean(), n_boot=1000).verdict() == NOT_SIGNIFICANT


def test_degenerate_cases():
    zero = paired_difference([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], n_boot=100)
    assert zero.p_value == 1.0 and zero.ci_low == 0.0 and zero.ci_high == 0.0
    assert zero.verdict() == NOT_SIGNIFICANT
    none = paired_difference([], [], n_boot=100)
    assert none.n == 0 and none.p_value is None and none.ci_low is None
    assert none.verdict() == NOT_SIGNIFICANT
    one = paired_difference([2.0], [1.0], n_boot=100)
    assert one.n == 1 and one.ci_low is None and one.mean_diff == 1.0
    # pairs with a NaN are left out
    nan = paired_difference([1.0, np.nan, 3.0, 4.0], [0.0, 1.0, np.nan, 2.0], n_boot=100)
    assert nan.n == 2 and nan.mean_diff == pytest.approx(1.5)


def test_bad_arguments():
    with pytest.raises(ValueError, match="same length"):
        paired_difference([1.0, 2.0], [1.0])
    with pytest.raises(ValueError, match="n_boot"):
        paired_difference([1.0], [1.0], n_boot=0)
    with pytest.raises(ValueError, match="confidence"):
        paired_difference([1.0], [1.0], confidence=1.5)


def test_sentence_of_a_higher_metric_quotes_a_positive_interval():
    """'higher by X (CI lo to hi)': the interval is of the same signed quantity as X."""
    import re
    from dataclasses import asdict

    from omnirobot.analysis.stats import _sentence

    rng = np.random.default_rng(3)
    a = rng.normal(1.0, 0.1, 50)
    res = paired_difference(a, a + 0.5 + rng.normal(0, 0.01, 50), n_boot=2000)
    row = {**asdict(res), "verdict": res.verdict(), "failed_a": 0, "failed_b": 0}
    assert row["verdict"] == HIGHER
    text = _sentence("B", "A", "t_ss_x", "on the circle", row)
    m = re.search(r"higher by ([\d.e+-]+) s \(95 % CI ([\d.e+-]+) to ([\d.e+-]+) s", text)
    assert m, text
    x, lo, hi = map(float, m.groups())
    assert 0 < lo <= x <= hi


def test_holm_adjustment_by_hand():
    from omnirobot.analysis.stats import holm

    # m = 4 tests: sorted 0.01, 0.02, 0.03, 0.5 -> 4*0.01, max(.04, 3*.02), max(.06, 2*.03),
    # max(.06, 1*.5); the order of the input is kept and None stays out of the family
    got = holm([0.03, 0.5, None, 0.01, 0.02])
    assert got[2] is None
    np.testing.assert_allclose([got[0], got[1], got[3], got[4]], [0.06, 0.5, 0.04, 0.06],
                               rtol=1e-15)  # fmt: skip
    assert holm([0.4, 0.6]) == [0.8, 0.8] and holm([0.9, 0.8]) == [1.0, 1.0]
    assert holm([]) == []


def test_bootstrap_resamples_are_bounded():
    """n_boot above MAX_BOOT is refused before any resample is drawn (1e9 took 8 GB)."""
    from omnirobot.analysis.stats import MAX_BOOT

    a, b = np.arange(5.0), np.zeros(5)
    assert paired_difference(a, b, n_boot=MAX_BOOT // 1000).n_boot == MAX_BOOT // 1000
    with pytest.raises(ValueError, match="n_boot: must be an integer in"):
        paired_difference(a, b, n_boot=MAX_BOOT + 1)
