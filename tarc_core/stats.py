"""Seed-level statistics used to compare methods (section 4: 5 seeds per method), on ``scipy.stats``.

Every test works on one number per seed (e.g. a seed's mean evaluation return):

* ``bootstrap_ci``: percentile bootstrap confidence interval of the mean over seeds (or of the
  difference of two groups' means), ``scipy.stats.bootstrap``.
* ``permutation_test``: exact two-sided permutation test on the difference of per-seed means,
  ``scipy.stats.permutation_test``; all C(n_a + n_b, n_a) relabelings are enumerated, so with 5 vs 5
  seeds the smallest p is 2/252 = 0.0079.
* ``tost``: two one-sided Welch t-tests (TOST, ``scipy.stats.ttest_ind``) for equivalence within
  +- margin, the margin being 5 % of the baseline mean by default.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
from scipy import stats as _st

__all__ = ["bootstrap_ci", "permutation_test", "permutation_p_floor", "tost", "TOSTResult"]


def _seeds(x, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64).ravel()
    if a.size < 2:
        raise ValueError(f"{name} needs at least 2 per-seed values, got {a.size}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values: {a.tolist()}")
    return a


def _mean(x, axis=-1):
    return np.mean(x, axis=axis)


def _mean_diff(x, y, axis=-1):
    return np.mean(x, axis=axis) - np.mean(y, axis=axis)


def _abs_mean_diff(x, y, axis=-1):
    return np.abs(np.mean(x, axis=axis) - np.mean(y, axis=axis))


def bootstrap_ci(a, b=None, confidence: float = 0.95, n_boot: int = 10_000, seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap CI over seeds of mean(a), or of mean(a) - mean(b) when ``b`` is given
    (each group resampled with replacement on its own, ``a`` first, from ``default_rng(seed)``)."""
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    if n_boot < 1:
        raise ValueError(f"n_boot must be >= 1, got {n_boot}")
    data = (_seeds(a, "a"),) if b is None else (_seeds(a, "a"), _seeds(b, "b"))
    res = _st.bootstrap(data, _mean if b is None else _mean_diff, n_resamples=n_boot, confidence_level=confidence,
                        method="percentile", vectorized=True, rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def permutation_p_floor(n_a: int, n_b: int) -> float:
    """The smallest p :func:`permutation_test` can return for groups of ``n_a`` and ``n_b`` seeds: the observed
    labelling counts itself (1 / C(n_a + n_b, n_a)), and with equal groups its mirror ties it (2 / C)."""
    return (2 if n_a == n_b else 1) / math.comb(n_a + n_b, n_a)


def permutation_test(a, b, max_enumerations: int = 2_000_000) -> float:
    """Exact two-sided permutation p-value for mean(a) != mean(b) over per-seed values.

    p = (number of relabelings whose |mean difference| >= the observed one) / (number of relabelings),
    the observed labeling included; with equal group sizes the mirror labeling always ties, so the
    smallest p is 2 / C(n_a + n_b, n_a) (2/252 for 5 vs 5).
    """
    x, y = _seeds(a, "a"), _seeds(b, "b")
    total = math.comb(x.size + y.size, x.size)
    if total > max_enumerations:
        raise ValueError(f"exact test needs {total} relabelings (> max_enumerations={max_enumerations})")
    res = _st.permutation_test((x, y), _abs_mean_diff, permutation_type="independent", vectorized=True,
                               n_resamples=np.inf, alternative="greater")
    return float(res.pvalue)


@dataclass(frozen=True)
class TOSTResult:
    diff: float          # mean(a) - mean(b)
    margin: float        # equivalence margin (absolute)
    p_lower: float       # H0: diff <= -margin
    p_upper: float       # H0: diff >= +margin
    p: float             # max(p_lower, p_upper)
    ci: tuple[float, float]  # (1 - 2 alpha) Welch CI of diff
    equivalent: bool     # p < alpha


def tost(a, b, margin: float | None = None, margin_frac: float = 0.05, alpha: float = 0.05) -> TOSTResult:
    """TOST equivalence of method ``a`` to baseline ``b`` with Welch's t (unequal variances).

    The margin defaults to ``margin_frac * |mean(b)|`` (5 % of the baseline mean, as in the paper).
    Equivalent when both one-sided nulls are rejected at ``alpha`` (p = max of the two p-values),
    i.e. when the (1 - 2 alpha) CI of the difference lies inside (-margin, margin).
    """
    x, y = _seeds(a, "a"), _seeds(b, "b")
    if not 0.0 < alpha < 0.5:
        raise ValueError(f"alpha must be in (0, 0.5), got {alpha}")
    m = float(margin) if margin is not None else margin_frac * abs(y.mean())
    if not m > 0:
        raise ValueError(f"equivalence margin must be > 0, got {m}")
    diff = float(x.mean() - y.mean())
    if x.var(ddof=1) == 0.0 and y.var(ddof=1) == 0.0:  # no spread: Welch's t is undefined, decide on diff
        inside = abs(diff) < m
        p = 0.0 if inside else 1.0
        return TOSTResult(diff, m, p, p, p, (diff, diff), inside)
    with warnings.catch_warnings():
        # one group may be exactly constant (e.g. every seed succeeds): its variance 0 is exact, yet scipy's
        # nearly-identical-data check warns about it
        warnings.filterwarnings("ignore", "Precision loss occurred in moment calculation", RuntimeWarning)
        p_lower = float(_st.ttest_ind(x + m, y, equal_var=False, alternative="greater").pvalue)
        p_upper = float(_st.ttest_ind(x - m, y, equal_var=False, alternative="less").pvalue)
        ci = _st.ttest_ind(x, y, equal_var=False).confidence_interval(1 - 2 * alpha)
    p = max(p_lower, p_upper)
    return TOSTResult(diff, m, p_lower, p_upper, p, (float(ci.low), float(ci.high)), p < alpha)
