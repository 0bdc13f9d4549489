"""The RLS kernel: exact symmetry, agreement with independent solutions, safeguards."""

from __future__ import annotations

import math

import numpy as np
import pytest

from prc_control.edge.control.rls import (
    CNT_REJECT_DEN,
    CNT_REJECT_NONFINITE,
    CNT_TRACE_RESCALE,
    CNT_TRACE_RESET,
    CNT_UPDATES,
    N_COUNTERS,
    TRACE_RESCALE,
    TRACE_RESET,
    rls_reset,
    rls_trace,
    rls_update,
)


def _fresh(d: int, alpha: float = 1.0):
    w, P, hp = np.zeros(d), np.zeros((d, d)), np.zeros(d + 1)
    rls_reset(w, P, hp, alpha, len(w))
    return w, P, hp, np.zeros(d), np.zeros(N_COUNTERS, dtype=np.int64)


def _data(n: int, d: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(n, d))
    true_w = rng.normal(size=d)
    y = X @ true_w + 0.05 * rng.normal(size=n)
    return X, y


def _run(X, y, lam, alpha, trace_max=math.inf, policy=TRACE_RESCALE):
    w, P, hp, g, cnt = _fresh(X.shape[1], alpha)
    for x, t in zip(X, y, strict=True):
        rls_update(w, P, hp, x, t, lam, alpha, 1e-12, trace_max, policy, g, cnt, len(w))
    return w, P, cnt


def test_covariance_stays_exactly_symmetric_with_strong_forgetting():
    X, y = _data(3000, 12)
    _, P, cnt = _run(X, y, lam=0.99, alpha=0.5)
    assert cnt[CNT_UPDATES] == 3000
    assert np.array_equal(P, P.T)
    assert np.all(np.linalg.eigvalsh(P) > 0)


@pytest.mark.parametrize("lam", [1.0 - 1e-6, 0.995])
def test_weights_equal_the_closed_form_exponentially_weighted_ridge(lam):
    # RLS with P_0 = I/alpha minimises sum_i lam^(n-1-i) (t_i - w.phi_i)^2 + lam^n alpha |w|^2;
    # the batch solution of that problem is an oracle independent of any recursion.
    X, y = _data(400, 8, seed=3)
    alpha = 2.0
    w, P, _ = _run(X, y, lam, alpha)
    n = len(y)
    weights = lam ** (n - 1 - np.arange(n))
    A = (X * weights[:, None]).T @ X + lam ** n * alpha * np.eye(X.shape[1])
    b = (X * weights[:, None]).T @ y
    np.testing.assert_allclose(w, np.linalg.solve(A, b), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(P, np.linalg.inv(A), rtol=1e-8, atol=1e-13)


def test_weights_equal_reservoirpy_rls_node():
    from reservoirpy.nodes import RLS

    X, y = _data(2000, 10, seed=5)
    lam, alpha = 0.999, 1.0
    w, _, _ = _run(X, y, lam, alpha)
    node = RLS(alpha=alpha, forgetting=lam, fit_bias=False)
    node.partial_fit(X, y[:, None])
    np.testing.assert_allclose(w, np.asarray(node.Wout)[:, 0], rtol=1e-9, atol=1e-12)


def test_non_positive_denominator_keeps_last_good_weights():
    w, P, hp, g, cnt = _fresh(3)
    rls_update(w, P, hp, np.array([1.0, 0.0, 0.0]), 2.0, 1.0, 1.0, 1e-12,
               math.inf, 0, g, cnt, len(w))
    w_good, P_good = w.copy(), P.copy()
    P[:] = -np.eye(3)  # an indefinite P makes lam + phi'P phi negative
    P_bad = P.copy()
    ok = rls_update(w, P, hp, np.array([2.0, 0.0, 0.0]), 1.0, 1.0, 1.0, 1e-12,
                    math.inf, 0, g, cnt, len(w))
    assert not ok
    assert cnt[CNT_REJECT_DEN] == 1
    np.testing.assert_array_equal(w, w_good)
    np.testing.assert_array_equal(P, P_bad)
    assert not np.array_equal(P_good, P_bad)


@pytest.mark.parametrize("phi,target", [([np.nan, 1.0], 1.0), ([1.0, 1.0], np.inf),
                                         ([1e300, 1e300], 1e300)])
def test_non_finite_values_are_rejected_and_counted(phi, target):
    w, P, hp, g, cnt = _fresh(2)
    rls_update(w, P, hp, np.array([1.0, 0.5]), 1.0, 1.0, 1.0, 1e-12, math.inf, 0, g, cnt, len(w))
    w0, P0 = w.copy(), P.copy()
    ok = rls_update(w, P, hp, np.array(phi), target, 1.0, 1.0, 1e-12, math.inf, 0, g, cnt, len(w))
    assert not ok
    assert cnt[CNT_REJECT_DEN] + cnt[CNT_REJECT_NONFINITE] == 1
    np.testing.assert_array_equal(w, w0)
    np.testing.assert_array_equal(P, P0)


def test_trace_bound_rescales_p_to_the_bound():
    # Zero regressors excite nothing: P only grows by 1/lam each step (covariance windup).
    w, P, hp, g, cnt = _fresh(4)
    for _ in range(200):
        rls_update(w, P, hp, np.zeros(4), 0.0, 0.9, 1.0, 1e-12,
                   100.0, TRACE_RESCALE, g, cnt, len(w))
    assert cnt[CNT_TRACE_RESCALE] > 0
    assert rls_trace(P, hp) == pytest.approx(100.0, rel=1e-12)
    assert np.array_equal(P, P.T)


def test_trace_bound_reset_policy_restores_initial_covariance():
    w, P, hp, g, cnt = _fresh(4, alpha=2.0)
    resets = 0
    for _ in range(200):
        rls_update(w, P, hp, np.zeros(4), 0.0, 0.9, 2.0, 1e-12, 100.0, TRACE_RESET, g, cnt, len(w))
        if cnt[CNT_TRACE_RESET] > resets:
            resets = cnt[CNT_TRACE_RESET]
            np.testing.assert_array_equal(P, np.eye(4) / 2.0)
    assert resets >= 2
    assert rls_trace(P, hp) <= 100.0


def test_without_bound_windup_grows_as_one_over_lambda():
    w, P, hp, g, cnt = _fresh(2)
    for _ in range(50):
        rls_update(w, P, hp, np.zeros(2), 0.0, 0.9, 1.0, 1e-12,
                   math.inf, TRACE_RESCALE, g, cnt, len(w))
    assert rls_trace(P, hp) == pytest.approx(2.0 / 0.9 ** 50, rel=1e-12)
