"""The interference detector's statistics (docs/behaviour.md 5.3): scipy's one-sample t-test, sliding windows."""

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from deepcq.detector import p_value, push, significant, t_statistic, t_threshold

T20 = t_threshold(20, 0.01)


def scipy_p(window, mu):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(stats.ttest_1samp(np.asarray(window, float), mu).pvalue)


def test_threshold_is_the_two_sided_critical_value():
    assert T20 == pytest.approx(2.860934606, abs=1e-8)  # t_{0.995, 19}
    assert stats.t.sf(T20, 19) * 2 == pytest.approx(0.01, rel=1e-12)
    assert t_threshold(5, 0.05) == pytest.approx(2.776445105, abs=1e-8)


@pytest.mark.parametrize("window, p_th", [(1, 0.01), (2.5, 0.01), (20, 0.0), (20, 1.0), (20, -0.1)])
def test_threshold_rejects_bad_arguments(window, p_th):
    with pytest.raises(ValueError):
        t_threshold(window, p_th)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.floats(-20, 20, allow_nan=False), min_size=2, max_size=40),
    st.floats(-20, 20, allow_nan=False),
)
def test_p_value_equals_scipy_on_float_windows(window, mu):
    w = np.asarray(window)
    if np.ptp(w) < 1e-6 * (1 + abs(w).max()):
        return  # (near-)constant windows: the zero-variance rule, tested below
    assert p_value(w, mu) == pytest.approx(scipy_p(w, mu), rel=1e-7, abs=1e-300)


def test_p_value_and_decision_equal_scipy_on_integer_reward_windows():
    rng = np.random.default_rng(0)
    n_checked = n_sig = 0
    for _ in range(3000):
        w = rng.choice([-1.0, -10.0, 0.0], size=20, p=rng.dirichlet([1, 1, 1]))
        mu = float(rng.choice([-1.0, -10.0, 0.0, -1.45, -5.5, float(np.round(w.mean(), 1))]))
        if np.ptp(w) == 0:
            continue
        p_ref = scipy_p(w, mu)
        assert p_value(w, mu) == pytest.approx(p_ref, rel=1e-7, abs=1e-300)
        assert significant(w, mu, T20) == (p_ref < 0.01)
        n_checked += 1
        n_sig += p_ref < 0.01
    assert n_checked > 2000 and 0.1 < n_sig / n_checked < 0.9  # both decisions occur often


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(-10, 10, allow_nan=False), min_size=20, max_size=20), st.floats(-10, 10))
def test_decision_equals_scipy_pvalue_below_threshold(window, mu):
    w = np.asarray(window)
    if np.ptp(w) < 1e-6 * (1 + abs(w).max()):
        return
    p_ref = scipy_p(w, mu)
    if abs(p_ref - 0.01) < 1e-9:
        return  # on the boundary itself rounding decides
    assert significant(w, mu, T20) == (p_ref < 0.01)


@pytest.mark.parametrize("value", [-1.0, -10.0, 0.0, 0.1, 3.7])
def test_constant_window_equal_to_mu_is_not_significant(value):
    w = np.full(20, value)
    assert not significant(w, value, T20)
    assert math.isnan(t_statistic(w, value)) and math.isnan(p_value(w, value))


@pytest.mark.parametrize("value, mu", [(-1.0, 0.0), (-1.0, -1.05), (-10.0, -1.0), (0.0, -1.0)])
def test_constant_window_different_from_mu_is_significant_with_p_zero(value, mu):
    w = np.full(20, value)
    assert significant(w, mu, T20)
    assert p_value(w, mu) == 0.0
    assert t_statistic(w, mu) == (math.inf if value > mu else -math.inf)


def test_one_differing_reward_in_a_window_is_not_enough():
    w = np.full(20, -1.0)
    w[3] = -10.0  # mean -1.45, t = -1
    assert t_statistic(w, -1.0) == pytest.approx(-1.0)
    assert not significant(w, -1.0, T20)
    w[4] = w[5] = w[6] = -10.0
    assert significant(w, -1.0, T20) == (scipy_p(w, -1.0) < 0.01)


def test_push_keeps_the_last_values_of_each_row_and_reports_full():
    buf = np.zeros((2, 20))
    count = np.zeros(2, np.int64)
    values = [-1.0] * 25 + [-10.0] * 5
    fulls = [push(buf, count, 1, v) for v in values]
    assert fulls == [False] * 19 + [True] * 11
    assert count.tolist() == [0, 30]
    assert sorted(buf[1]) == sorted(values[-20:]) and buf[0].tolist() == [0.0] * 20
