"""Seed-level statistics on cases with known answers."""

import numpy as np
import pytest
from scipy import stats as st

from tarc_core.stats import bootstrap_ci, permutation_test, tost


def test_permutation_smallest_p_for_5_vs_5():
    assert permutation_test([10, 11, 12, 13, 14], [1, 2, 3, 4, 5]) == pytest.approx(2 / 252)
    assert permutation_test([1, 2, 3, 4, 5], [10, 11, 12, 13, 14]) == pytest.approx(2 / 252)


def test_permutation_hand_enumerated_and_identical():
    # {1,2} vs {3,4}: the 6 relabelings have |diff| 2, 1, 0, 0, 1, 2 -> p = 2/6
    assert permutation_test([1, 2], [3, 4]) == pytest.approx(2 / 6)
    assert permutation_test([1, 2, 3], [1, 2, 3]) == 1.0
    # 3 vs 2 seeds, unequal sizes: only the observed labeling is as extreme -> p = 1/10
    assert permutation_test([10, 11, 12], [0, 1]) == pytest.approx(1 / 10)


def test_tost_matches_two_one_sided_welch_tests():
    rng = np.random.default_rng(0)
    a, b = rng.normal(100, 2, 5), rng.normal(101, 3, 5)
    res = tost(a, b)
    m = 0.05 * b.mean()
    assert res.margin == pytest.approx(m)
    p_lower = st.ttest_ind(a + m, b, equal_var=False, alternative="greater").pvalue
    p_upper = st.ttest_ind(a - m, b, equal_var=False, alternative="less").pvalue
    assert res.p_lower == pytest.approx(p_lower, rel=1e-9)
    assert res.p_upper == pytest.approx(p_upper, rel=1e-9)
    assert res.p == pytest.approx(max(p_lower, p_upper))
    assert res.equivalent == (res.ci[0] > -m and res.ci[1] < m)


def test_tost_known_decisions():
    base = np.array([100.0, 101.0, 99.0, 100.5, 99.5])
    assert tost(base + 0.3, base).equivalent  # 0.3 % apart, tight seeds: equivalent within 5 %
    assert not tost(base * 1.10, base).equivalent  # 10 % better: outside the margin
    noisy = base + np.array([-30.0, 25.0, 10.0, -20.0, 15.0])
    assert not tost(noisy, base).equivalent  # same mean but far too noisy to claim equivalence


def test_bootstrap_ci_covers_mean_and_difference():
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    lo, hi = bootstrap_ci(x, seed=1)
    assert 1.0 <= lo < 3.0 < hi <= 5.0
    assert bootstrap_ci(x, seed=1) == (lo, hi)  # seeded
    lo_d, hi_d = bootstrap_ci(x + 10, x, seed=1)
    assert lo_d < 10 < hi_d
    assert bootstrap_ci([2.0, 2.0, 2.0]) == (2.0, 2.0)


def test_bad_input_messages():
    with pytest.raises(ValueError, match="at least 2 per-seed values"):
        permutation_test([1.0], [2.0, 3.0])
    with pytest.raises(ValueError, match="non-finite"):
        tost([1.0, np.nan], [1.0, 2.0])


def test_bootstrap_ci_resamples_each_group_in_order_from_the_seed():
    # the definition: default_rng(seed) draws a's resample indices, then b's; percentile interval of the means
    a, b = np.array([3.0, 1.0, 4.0, 1.0, 5.0]), np.array([9.0, 2.0, 6.0, 5.0])
    rng = np.random.default_rng(7)
    diff = a[rng.integers(0, 5, (2000, 5))].mean(1) - b[rng.integers(0, 4, (2000, 4))].mean(1)
    expected = np.quantile(diff, [0.05, 0.95])
    assert bootstrap_ci(a, b, confidence=0.9, n_boot=2000, seed=7) == pytest.approx(tuple(expected), rel=1e-12)


def test_tost_interval_is_the_welch_interval_at_1_minus_2_alpha():
    a, b = np.array([10.0, 12.0, 11.0, 13.0]), np.array([9.0, 10.5, 11.0, 9.5, 10.0])
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    df = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
    half = st.t.ppf(0.9, df) * np.sqrt(va + vb)
    res = tost(a, b, alpha=0.1)
    d = a.mean() - b.mean()
    assert res.ci == pytest.approx((d - half, d + half), rel=1e-12)
    assert tost([2.0, 2.0], [2.0, 2.0], margin=0.1).equivalent  # no spread at all: decided on the difference


def test_tost_with_one_constant_group_is_plain_welch(recwarn):
    a, b = np.array([0.3, 0.5, 0.4]), np.array([1.0, 1.0, 1.0])  # e.g. the baseline succeeds on every seed
    res = tost(a, b, margin=0.1)
    se = a.std(ddof=1) / np.sqrt(3)  # the constant group adds no variance; Welch df = n_a - 1
    assert res.p_lower == pytest.approx(st.t.sf((a.mean() - 1.0 + 0.1) / se, 2), rel=1e-9)
    assert not res.equivalent and not [w for w in recwarn if "Precision loss" in str(w.message)]
