"""Welch's t-test of two sets of trials' final means, as every page and ``deepcq.viewers.plot`` print it."""

from __future__ import annotations

import warnings

import numpy as np


def welch_p(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sided p-value of Welch's t-test of ``b`` against ``a`` (the trial is the independent unit);
    nan with fewer than two trials on a side.  Means that agree to the last digits make scipy warn of
    precision loss: the p-value it returns then is kept and the warning, which would land in the
    middle of a page's progress lines, is not shown."""
    from scipy import stats

    if len(a) < 2 or len(b) < 2:
        return float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(stats.ttest_ind(b, a, equal_var=False).pvalue)
