"""Recursive least squares with forgetting, exactly symmetric, with safeguards.

The paper's learning rule (Section 3, after Waegeman et al. 2012)::

    e_k = w_{k-1} . phi - target
    P_k = (P_{k-1} - P_{k-1} phi phi^T P_{k-1} / (lambda + phi^T P_{k-1} phi)) / lambda
    w_k = w_{k-1} - e_k P_k phi,        P_0 = I / alpha

``P_k phi`` equals ``g / (lambda + phi^T g)`` with ``g = P_{k-1} phi``, so one product with P
per step is enough. The covariance update is written as ``P -= h h^T`` with
``h = g / sqrt(lambda + phi^T g)``: ``h_i * h_j == h_j * h_i`` in IEEE arithmetic, so P stays
*exactly* symmetric step after step.

Safeguards (``../shared/notes/rls-and-kernels.md``):

- the denominator ``lambda + phi^T P phi`` must be finite and above ``den_min``;
- the prediction error, the gain and the new weights must be finite;
- on any failure the last good weights and P are kept and a counter says why;
- trace(P) is bounded: above ``trace_max`` it is rescaled to ``trace_max`` (policy
  ``TRACE_RESCALE``) or P is reset to ``I / alpha`` (policy ``TRACE_RESET``).

Speed (``prc-edge bench cost``; ``docs/cost.md``). One step is two passes over P: the
gain ``g = P phi`` and the rank-1 update. Both are memory-bound for large regressors.

- ``g`` for ``d < SYMV_MIN_SIZE``: column form ``g += P[j] * phi[j]``, eight rows per pass
  over ``g`` (the summation order of every ``g_i`` is still ``j = 0, 1, ...``).
- ``g`` for ``d >= SYMV_MIN_SIZE``: symmetric product from the upper triangle only (half the
  memory traffic; exact because P is exactly symmetric); the row sums use re-associated
  (vectorised) additions, so ``g`` differs from the column form in the last bits.
- the update for ``d < DEFER_MIN_SIZE`` (P in L1) rewrites the whole of P (both
  triangles, the same products) at once.
- the update for ``d >= DEFER_MIN_SIZE`` is *deferred* to the next step's gain: the step
  keeps ``h`` and the factor ``1 / lambda`` in ``hp`` ("pending"), and the next gain pass
  applies ``P[i, j] = (P[i, j] - h_i h_j) / lambda`` to each value just before it
  multiplies it: one pass over P per step instead of two. Below ``SYMV_MIN_SIZE`` the pass
  is the column form over the whole of P (``gain_deferred_full``; P's values and ``g``
  bitwise those of the immediate update); from ``SYMV_MIN_SIZE`` it covers the upper
  triangle only (``gain_deferred``): one read and one write of one triangle per step
  instead of a read for the gain plus a read and a write of both triangles, about a third
  of the memory traffic (``docs/cost.md``), and P's strict lower triangle is stale.
  ``rls_flush`` applies what is pending and makes P whole, so a reader gets the exactly
  symmetric P (``Controller.covariance``); ``rls_trace`` and the trace bound account for
  the pending term in O(d).

``hp`` (length ``d + 1``): ``hp[:d]`` the pending ``h``, ``hp[d]`` its factor (0: nothing
pending). All kernels work in place on preallocated arrays and allocate nothing.

Padding: the arrays may be longer than the regressor (``padded_size``: rows of P a whole
number of 32-byte vectors, so that every row of an aligned P starts aligned). Entries
``n .. d-1`` of ``w``, ``phi`` and ``hp`` and rows and columns ``n .. d-1`` of P are zero and
stay zero: they add exact zeros to every sum, so the first ``n`` entries are bitwise those
of unpadded arrays. ``rls_reset`` and the reset policy take the regressor size ``n``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from edge.control.linalg import accumulate_rows

# Indices into the int64 counter array a caller can read.
CNT_UPDATES = 0  # accepted updates
CNT_REJECT_DEN = 1  # denominator not finite or <= den_min
CNT_REJECT_NONFINITE = 2  # non-finite regressor, target, error, gain or weights
CNT_TRACE_RESCALE = 3  # trace(P) bound hit, P rescaled
CNT_TRACE_RESET = 4  # trace(P) bound hit, P reset to I/alpha
N_COUNTERS = 5
COUNTER_NAMES = ("updates", "rejected_denominator", "rejected_nonfinite",
                 "trace_rescales", "trace_resets")

TRACE_RESCALE = 0
TRACE_RESET = 1

#: Regressor size from which ``g = P phi`` reads one triangle of P (chosen by measurement:
#: ``docs/cost.md``; below it the column form is faster).
SYMV_MIN_SIZE = 450

#: Regressor size from which the rank-1 update is deferred into the next gain pass (chosen
#: by measurement, ``docs/cost.md``: below it P fits in L1 and two passes are as fast).
DEFER_MIN_SIZE = 80

#: Arrays of the RLS are padded to a multiple of this many doubles (32 bytes).
PAD_DOUBLES = 4


def padded_size(n: int) -> int:
    """Length of the RLS arrays for a regressor of ``n`` values (``n`` rounded up to a
    multiple of ``PAD_DOUBLES``): a 55-value regressor's P rows of 440 bytes would start
    off a 32-byte boundary, which made the step slower (``docs/cost.md``)."""
    return -(-n // PAD_DOUBLES) * PAD_DOUBLES

# Fast-math subset for sums only: re-association (vector reductions) and fused multiply-add.
# No ``nnan``/``ninf``: the finiteness checks below must keep working.
_REDUCE = {"reassoc", "contract"}


@njit(cache=True, nogil=True, inline="always")
def _reset_p(P: np.ndarray, hp: np.ndarray, alpha: float, n: int) -> None:
    """``P = I / alpha`` on the first ``n`` rows and columns, zero in any padding beyond;
    nothing pending."""
    d = P.shape[0]
    inv_alpha = 1.0 / alpha
    for i in range(d):
        for j in range(d):
            P[i, j] = 0.0
    for i in range(min(n, d)):
        P[i, i] = inv_alpha
    hp[d] = 0.0


@njit(cache=True, nogil=True)
def rls_reset(w: np.ndarray, P: np.ndarray, hp: np.ndarray, alpha: float, n: int) -> None:
    """Set ``w = 0`` and ``P = I / alpha`` on the first ``n`` rows and columns (zero in any
    padding beyond), in place, with nothing pending in ``hp``."""
    for i in range(w.shape[0]):
        w[i] = 0.0
        hp[i] = 0.0
    _reset_p(P, hp, alpha, n)


@njit(cache=True, nogil=True)
def rls_trace(P: np.ndarray, hp: np.ndarray) -> float:
    """Return trace(P), including the pending update held in ``hp``."""
    d = P.shape[0]
    f = hp[d]
    tr = 0.0
    for i in range(d):
        tr += P[i, i] if f == 0.0 else (P[i, i] - hp[i] * hp[i]) * f
    return tr


@njit(cache=True, nogil=True)
def rls_flush(P: np.ndarray, hp: np.ndarray) -> None:
    """Apply the pending update to P and make P whole (both triangles, exactly symmetric).

    Idempotent; the values are those the next step's gain pass would have used.
    """
    d = P.shape[0]
    f = hp[d]
    mirror = f != 0.0 or d >= SYMV_MIN_SIZE  # only the upper triangle is current
    if f != 0.0:
        for i in range(d):
            hi = hp[i]
            for j in range(i, d):
                P[i, j] = (P[i, j] - hi * hp[j]) * f
        hp[d] = 0.0
    if mirror:
        for i in range(d):
            for j in range(i):
                P[i, j] = P[j, i]


@njit(cache=True, nogil=True, inline="always")
def matvec_columns(P: np.ndarray, phi: np.ndarray, g: np.ndarray) -> None:
    """``g = P phi`` for symmetric P, summed column by column (``g_i = sum_j P[j, i] phi_j``,
    see ``edge.control.linalg.accumulate_rows``)."""
    for i in range(phi.shape[0]):
        g[i] = 0.0
    accumulate_rows(g, P, phi)


@njit(cache=True, nogil=True, fastmath=_REDUCE)
def matvec_upper(P: np.ndarray, phi: np.ndarray, g: np.ndarray) -> None:
    """``g = P phi`` for exactly symmetric P, reading only its upper triangle.

    Row ``i`` of the triangle gives ``P[i, i:] . phi[i:]`` to ``g_i`` and ``P[i, j] phi_i``
    to every ``g_j``, ``j > i`` (the symmetric BLAS ``dsymv`` scheme): d^2/2 loads of P
    instead of d^2. Compiled with re-associated sums (``_REDUCE``): it only adds products.
    """
    d = phi.shape[0]
    for i in range(d):
        g[i] = 0.0
    for i in range(d):
        row = P[i, i + 1:]
        ph = phi[i + 1:]
        gg = g[i + 1:]
        pi = phi[i]
        acc = 0.0
        for j in range(row.shape[0]):
            p = row[j]
            acc += p * ph[j]
            gg[j] += p * pi
        g[i] += P[i, i] * pi + acc


@njit(cache=True, nogil=True, fastmath={"reassoc"})
def gain_deferred(P: np.ndarray, hp: np.ndarray, phi: np.ndarray, g: np.ndarray) -> None:
    """Apply the pending ``P = (P - h h^T) f`` to the upper triangle and, in the same pass,
    ``g = P phi`` from the new values (the ``matvec_upper`` scheme).

    Each value of the triangle is read once and written once; the values written are those
    the immediate update would have stored in that triangle (no fused multiply-add here, so
    ``rls_flush`` computes them bit for bit alike). Re-associated sums only.
    """
    d = phi.shape[0]
    f = hp[d]
    for i in range(d):
        g[i] = 0.0
    for i in range(d):
        row = P[i, i + 1:]
        hh = hp[i + 1:]
        ph = phi[i + 1:]
        gg = g[i + 1:]
        pi = phi[i]
        hi = hp[i]
        acc = 0.0
        for j in range(row.shape[0]):
            p = (row[j] - hi * hh[j]) * f
            row[j] = p
            acc += p * ph[j]
            gg[j] += p * pi
        p_ii = (P[i, i] - hi * hi) * f
        P[i, i] = p_ii
        g[i] += p_ii * pi + acc
    hp[d] = 0.0


@njit(cache=True, nogil=True, inline="always")
def gain_deferred_full(P: np.ndarray, hp: np.ndarray, phi: np.ndarray, g: np.ndarray) -> None:
    """Apply the pending ``P = (P - h h^T) f`` to the whole of P and, in the same pass,
    ``g = P phi`` from the new values in the column form (row ``j`` of P weighted by
    ``phi_j``, added in ``j`` order).

    The values written are bitwise those of the immediate update (no fused multiply-add),
    and ``g`` is bitwise that of ``matvec_columns`` on them. One row per pass: several rows
    at once stop the inner loop from vectorising (measured, ``docs/cost.md``).
    """
    d = phi.shape[0]
    f = hp[d]
    for i in range(d):
        g[i] = 0.0
    for j in range(d):
        row = P[j]
        hj = hp[j]
        pj = phi[j]
        for i in range(d):
            q = (row[i] - hj * hp[i]) * f
            row[i] = q
            g[i] += q * pj
    hp[d] = 0.0


@njit(cache=True, nogil=True, inline="always")
def rls_gain(P: np.ndarray, hp: np.ndarray, phi: np.ndarray, g: np.ndarray) -> None:
    """``g = P phi`` by the faster scheme for the size (see ``SYMV_MIN_SIZE``), applying
    any pending update first."""
    d = phi.shape[0]
    if hp[d] == 0.0:
        if d < SYMV_MIN_SIZE:
            matvec_columns(P, phi, g)
        else:
            matvec_upper(P, phi, g)
    elif d < SYMV_MIN_SIZE:
        gain_deferred_full(P, hp, phi, g)
    else:
        gain_deferred(P, hp, phi, g)


@njit(cache=True, nogil=True, inline="always")
def rls_update(w: np.ndarray, P: np.ndarray, hp: np.ndarray, phi: np.ndarray, target: float,
               lam: float, alpha: float, den_min: float, trace_max: float,
               trace_policy: int, g: np.ndarray, counters: np.ndarray, n: int) -> bool:
    """One RLS step in place; return True when the update was accepted.

    Parameters
    ----------
    w : (d,) float64
        Readout weights, updated in place.
    P : (d, d) float64
        Symmetric inverse-correlation estimate, updated in place (for
        ``d >= DEFER_MIN_SIZE`` with the last update pending in ``hp``; from
        ``SYMV_MIN_SIZE`` only its upper triangle is kept).
    hp : (d + 1,) float64
        Pending update ``h`` and its factor (see the module docstring).
    phi : (d,) float64
        Regressor.
    target : float
        Desired readout output for ``phi`` (kPa for the controller).
    lam : float
        Forgetting factor, 0 < lam <= 1.
    alpha : float
        Regularisation; a reset sets ``P = I / alpha``.
    den_min : float
        Smallest accepted ``lam + phi^T P phi``.
    trace_max : float
        Bound on trace(P); ``inf`` disables it.
    trace_policy : int
        ``TRACE_RESCALE`` or ``TRACE_RESET``.
    g : (d,) float64
        Scratch vector.
    counters : (N_COUNTERS,) int64
        Incremented in place (see the ``CNT_*`` indices).
    n : int
        Regressor size: the arrays' entries from ``n`` on are padding (zero in ``phi``; the
        reset policy leaves them zero in P).
    """
    d = w.shape[0]
    rls_gain(P, hp, phi, g)
    s = 0.0
    e = -target
    for i in range(d):
        s += phi[i] * g[i]
        e += w[i] * phi[i]
    den = lam + s
    if not math.isfinite(den) or not den > den_min:
        counters[CNT_REJECT_DEN] += 1
        return False
    if not math.isfinite(e):
        counters[CNT_REJECT_NONFINITE] += 1
        return False
    inv_den = 1.0 / den
    step = e * inv_den
    for i in range(d):
        if not math.isfinite(w[i] - step * g[i]):
            counters[CNT_REJECT_NONFINITE] += 1
            return False
    for i in range(d):
        w[i] -= step * g[i]
    # P <- (P - h h^T) / lam with h = g / sqrt(den); exactly symmetric.
    root = math.sqrt(inv_den)
    for i in range(d):
        g[i] *= root
    inv_lam = 1.0 / lam
    tr = 0.0
    if d >= DEFER_MIN_SIZE:  # deferred to the next gain pass
        for i in range(d):
            hp[i] = g[i]
            tr += (P[i, i] - g[i] * g[i]) * inv_lam
        hp[d] = inv_lam
    else:
        for i in range(d):
            hi = g[i]
            for j in range(d):
                P[i, j] = (P[i, j] - hi * g[j]) * inv_lam
            tr += P[i, i]
    counters[CNT_UPDATES] += 1
    if tr > trace_max or not math.isfinite(tr):
        if trace_policy == TRACE_RESET or not math.isfinite(tr):
            _reset_p(P, hp, alpha, n)
            counters[CNT_TRACE_RESET] += 1
        else:
            scale = trace_max / tr
            if hp[d] != 0.0:
                hp[d] *= scale
            else:
                for i in range(d):
                    for j in range(d):
                        P[i, j] *= scale
            counters[CNT_TRACE_RESCALE] += 1
    return True


@njit(cache=True, nogil=True)
def rls_predict(w: np.ndarray, z: np.ndarray) -> float:
    """Return ``w . z``."""
    acc = 0.0
    for i in range(w.shape[0]):
        acc += w[i] * z[i]
    return acc
