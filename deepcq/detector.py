"""The two-stage interference detector's statistics: sliding reward windows and a one-sample t-test.

The kernels never compute a p-value: the two-sided threshold ``|t| > t_crit(window, p_th)`` is
computed once from scipy and compared inside compiled code, which is the same decision as
``scipy.stats.ttest_1samp(window, mu).pvalue < p_th``.  Zero variance (docs/behaviour.md 5.3): a window
equal to ``mu`` is not significant, a constant window different from ``mu`` is (p = 0).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def t_threshold(window: int, p_th: float) -> float:
    """Critical |t| of a two-sided one-sample t-test with ``window - 1`` degrees of freedom."""
    if int(window) != window or window < 2:
        raise ValueError(f"window must be an integer >= 2, got {window!r}")
    if not 0.0 < p_th < 1.0:
        raise ValueError(f"p_th must be in (0, 1), got {p_th!r}")
    from scipy import stats  # here, not at import: half a second that a refused command line need not pay

    return float(stats.t.isf(p_th / 2.0, df=int(window) - 1))


@njit(cache=True, inline="always")
def t_statistic(buf, mu):
    """One-sample t statistic of ``buf`` against ``mu``: +-inf for a constant window != mu, nan if == mu."""
    n = buf.shape[0]
    # a constant window is compared by value: summing 20 copies of e.g. 0.1 leaves a rounding
    # residue that would otherwise make "equal to mu" look significant (docs/behaviour.md 5.3)
    constant = True
    for i in range(1, n):
        if buf[i] != buf[0]:
            constant = False
            break
    if constant:
        if buf[0] == mu:
            return np.nan
        return np.inf if buf[0] > mu else -np.inf
    mean = 0.0
    for i in range(n):
        mean += buf[i]
    mean /= n
    var = 0.0
    for i in range(n):
        d = buf[i] - mean
        var += d * d
    var /= n - 1
    if var == 0.0:
        if mean == mu:
            return np.nan
        return np.inf if mean > mu else -np.inf
    return (mean - mu) / math.sqrt(var / n)


@njit(cache=True, inline="always")
def significant(buf, mu, t_crit):
    """The test's decision: ``|t| > t_crit`` (a constant window equal to ``mu`` is never significant)."""
    t = t_statistic(buf, mu)
    return not np.isnan(t) and abs(t) > t_crit


@njit(cache=True, inline="always")
def push(buf, count, row, value):
    """Append ``value`` to ring ``buf[row]`` that has seen ``count[row]`` values; True once it is full."""
    w = buf.shape[1]
    buf[row, count[row] % w] = value
    count[row] += 1
    return count[row] >= w


def p_value(window, mu: float) -> float:
    """The p-value our statistic implies (for checking against ``scipy.stats.ttest_1samp``)."""
    window = np.asarray(window, dtype=np.float64)
    t = float(t_statistic(window, float(mu)))
    if math.isnan(t):
        return float("nan")
    from scipy import stats

    return float(2.0 * stats.t.sf(abs(t), df=len(window) - 1))
