"""Echo state network: weight construction (numpy, once) and the state update (numba).

State update of the paper (Section 2), leak rate ``gamma``::

    x_k = (1 - gamma) x_{k-1} + gamma * tanh(W_r x_{k-1} + w_in u_k)

The update kernel takes ``W_r`` *transposed* (``w_r_t[j, i] = W_r[i, j]``, C-contiguous) so
that its inner loop runs over contiguous memory and vectorises without reassociating sums:
``pre_i = w_in_i u + sum_j W_r[i, j] x_j`` is summed in the order ``j = 0, 1, ...``, eight
rows of ``w_r_t`` per pass over ``pre``. ``esn_update2`` advances two reservoirs with the
same weights (the two-reservoir design) in one pass over ``w_r_t``: at large N the update
is bound by the memory traffic of ``W_r``, which it halves.

``tanh`` is evaluated by ``tanh_vec``, a branch-free tanh that the compiler vectorises
(within 2 ulp of the C library's; ``tests/test_fast_paths.py``): at N = 50 it takes a
quarter of a microsecond instead of half, a twelfth of the whole controller step.

The kernels are ``inline="always"``: an array view passed across a compiled call costs
~30 ns of reference counting, a few per step, which is several percent of a small step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from prc_control.edge.control.linalg import accumulate_rows


def esn_weights(size: int, spectral_radius: float, input_scaling: float,
                rng: np.random.RandomState) -> tuple[np.ndarray, np.ndarray]:
    """Draw ESN weights the way the paper's simulation code does.

    ``w_in ~ U(-1, 1) * input_scaling`` is drawn first, then ``W_r ~ U(-0.5, 0.5)``,
    rescaled to the requested spectral radius (largest absolute eigenvalue).

    Parameters
    ----------
    size : int
        Number of reservoir units N (>= 1).
    spectral_radius : float
        Target spectral radius of ``W_r`` (> 0).
    input_scaling : float
        Factor on the input weights.
    rng : numpy.random.RandomState
        Generator; the paper seeds the legacy generator with ``1234567 * (seed + 1)``.

    Returns
    -------
    w_r_t : (N, N) float64
        ``W_r`` transposed, C-contiguous.
    w_in : (N,) float64
        Input weights.
    """
    if size < 1:
        raise ValueError(f"ESN size must be >= 1, got {size}")
    if not spectral_radius > 0:
        raise ValueError(f"ESN spectral_radius must be > 0, got {spectral_radius}")
    w_in = (rng.rand(size, 1) * 2.0 - 1.0)[:, 0] * input_scaling
    w_r = rng.rand(size, size) - 0.5
    rho = float(np.max(np.abs(np.linalg.eigvals(w_r))))
    w_r *= spectral_radius / rho
    return np.ascontiguousarray(w_r.T), np.ascontiguousarray(w_in)


# tanh: Cephes' rational form for |x| < 0.625, (1 - e) / (1 + e) with e = exp(-2|x|) above.
_TP0, _TP1, _TP2 = -9.64399179425052238628e-1, -9.92877231001918586564e1, \
    -1.61468768441708447952e3
_TQ0, _TQ1, _TQ2 = 1.12811678491632931402e2, 2.23548839060100448583e3, \
    4.84406305325125486048e3
_LOG2E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # ln 2 split so that k * _LN2_HI is exact
_LN2_LO = 1.90821492927058770002e-10


@njit(cache=True, nogil=True, inline="always")
def _exp_nonpos(y: float) -> float:
    """``exp(y)`` for ``-45 <= y <= 0``, branch-free (vectorisable), within 1 ulp."""
    k = math.floor(y * _LOG2E + 0.5)
    r = (y - k * _LN2_HI) - k * _LN2_LO  # |r| <= ln(2)/2
    p = 1.0 / 6227020800.0  # Taylor series of exp(r) to degree 13 (error < 1e-17)
    p = p * r + 1.0 / 479001600.0
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    p = p * r + 1.0
    p = p * r + 1.0
    m = int(-k)  # 0 .. 65: 2^-m from its bits, exactly
    s = 1.0
    s *= 0.5 if m & 1 else 1.0
    s *= 0.25 if m & 2 else 1.0
    s *= 0.0625 if m & 4 else 1.0
    s *= 0.00390625 if m & 8 else 1.0
    s *= 1.52587890625e-05 if m & 16 else 1.0
    s *= 2.3283064365386963e-10 if m & 32 else 1.0
    s *= 5.421010862427522e-20 if m & 64 else 1.0
    return p * s


@njit(cache=True, nogil=True, inline="always")
def tanh_vec(x: float) -> float:
    """``tanh(x)`` without branches or library calls, so loops over it vectorise.

    Within 2 ulp of ``math.tanh``; exact at 0 (keeps the sign of -0.0), +-1 for
    |x| >= 22 and for +-inf, NaN for NaN.
    """
    a = min(abs(x), 22.0)  # tanh(22) rounds to 1; NaN stays NaN
    z = a * a
    # np.true_divide: IEEE division without Python's zero check, so the loop vectorises.
    small = a + a * z * np.true_divide((_TP0 * z + _TP1) * z + _TP2,
                                       ((z + _TQ0) * z + _TQ1) * z + _TQ2)
    e = _exp_nonpos(-2.0 * a)
    big = np.true_divide(1.0 - e, 1.0 + e)
    return math.copysign(small if a < 0.625 else big, x)


@njit(cache=True, nogil=True, inline="always")
def _recurrent2(pre: np.ndarray, pre2: np.ndarray, w_r_t: np.ndarray, x: np.ndarray,
                x2: np.ndarray) -> None:
    """``pre += W_r x`` and ``pre2 += W_r x2`` in one pass over ``w_r_t``, four rows at a
    time, in the same summation order as ``linalg.accumulate_rows``."""
    n = x.shape[0]
    n4 = n - n % 4
    for j in range(0, n4, 4):
        x0, x1, x2_, x3 = x[j], x[j + 1], x[j + 2], x[j + 3]
        y0, y1, y2, y3 = x2[j], x2[j + 1], x2[j + 2], x2[j + 3]
        r0, r1, r2, r3 = w_r_t[j], w_r_t[j + 1], w_r_t[j + 2], w_r_t[j + 3]
        for i in range(n):
            a0, a1, a2, a3 = r0[i], r1[i], r2[i], r3[i]
            pre[i] = (((pre[i] + a0 * x0) + a1 * x1) + a2 * x2_) + a3 * x3
            pre2[i] = (((pre2[i] + a0 * y0) + a1 * y1) + a2 * y2) + a3 * y3
    for j in range(n4, n):
        xj = x[j]
        yj = x2[j]
        r0 = w_r_t[j]
        for i in range(n):
            pre[i] += r0[i] * xj
            pre2[i] += r0[i] * yj


@njit(cache=True, nogil=True, inline="always")
def esn_update(x_new: np.ndarray, x_old: np.ndarray, w_r_t: np.ndarray, w_in: np.ndarray,
               leak: float, u: float, pre: np.ndarray) -> None:
    """Write the next state into ``x_new`` (may alias ``x_old``).

    Parameters
    ----------
    x_new, x_old : (N,) float64
        Next and current state.
    w_r_t : (N, N) float64
        Transposed recurrent weights.
    w_in : (N,) float64
        Input weights.
    leak : float
        Leak rate gamma in (0, 1].
    u : float
        Input sample.
    pre : (N,) float64
        Scratch for the pre-activation.
    """
    n = x_old.shape[0]
    for i in range(n):
        pre[i] = w_in[i] * u
    accumulate_rows(pre, w_r_t, x_old)  # pre += W_r x_old
    _leaky_tanh(x_new, x_old, pre, leak)


@njit(cache=True, nogil=True, inline="always")
def esn_update2(x_new: np.ndarray, x_old: np.ndarray, u: float, x2: np.ndarray, u2: float,
                w_r_t: np.ndarray, w_in: np.ndarray, leak: float, pre: np.ndarray,
                pre2: np.ndarray) -> None:
    """Advance two reservoirs with the same weights in one pass over ``w_r_t``.

    The same as ``esn_update(x_new, x_old, ..., u, pre)`` followed by
    ``esn_update(x2, x2, ..., u2, pre2)``, bit for bit.

    Parameters
    ----------
    x_new, x_old : (N,) float64
        Next and current state of the first reservoir (may alias).
    u : float
        Input sample of the first reservoir.
    x2 : (N,) float64
        State of the second reservoir, advanced in place.
    u2 : float
        Input sample of the second reservoir.
    w_r_t, w_in, leak
        As for ``esn_update``.
    pre, pre2 : (N,) float64
        Scratch for the two pre-activations (distinct arrays).
    """
    n = x_old.shape[0]
    for i in range(n):
        pre[i] = w_in[i] * u
        pre2[i] = w_in[i] * u2
    _recurrent2(pre, pre2, w_r_t, x_old, x2)
    _leaky_tanh(x_new, x_old, pre, leak)
    _leaky_tanh(x2, x2, pre2, leak)


@njit(cache=True, nogil=True, inline="always")
def _leaky_tanh(x_new: np.ndarray, x_old: np.ndarray, pre: np.ndarray, leak: float) -> None:
    """``x_new = (1 - leak) x_old + leak tanh(pre)`` (``x_new`` may alias ``x_old``)."""
    keep = 1.0 - leak
    for i in range(x_old.shape[0]):
        x_new[i] = keep * x_old[i] + leak * tanh_vec(pre[i])
