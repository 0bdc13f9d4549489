"""The ``ftf`` readout: least squares in O(d) per step for delay-line features.

PRC's regressor (and ``linear``'s) is a set of ``p`` tapped delay lines (channels) that
each shift by one sample per step: channel 0 the filtered reservoir pressure delayed by
delta (``n_u`` taps, prc only), the last channel the measured output (delta taps). The
multichannel fast transversal filter (FTF, after Cioffi & Kailath 1984, in the stabilised
form of Slock & Kailath 1991) computes the same exponentially weighted least-squares
solution as RLS on such a regressor with O(p d) operations per step instead of O(d^2):
forward and backward linear predictors of the channels (``A``, ``B``: d x p), their error
energies (``alpha_f``, ``beta_b``: p x p) and the a-priori gain ``c = R_{k-1}^{-1} phi_k /
lambda`` with its conversion factor ``gamma_k = 1 / (1 + phi_k . c)``; the weights take
``w_k = w_{k-1} - gamma_k e_k c`` with the a-priori error ``e_k = w_{k-1} . phi_k - target``.

What it solves, exactly (``ftf_oracle`` is the numpy statement, and the tests hold the
a-priori errors to RLS's within a tolerance):

- ``R_k = sum_i lambda^(k-i) phi_i phi_i^T + lambda^(k+1) R_{-1}``, the RLS of
  ``edge.control.rls`` with ``P_0 = R_{-1}^{-1}``, where ``R_{-1} = alpha diag(lambda^-j)``
  (``j`` = a tap's delay within its channel, 0 for the newest): the one diagonal prior
  that is consistent with the shift structure. For lambda = 1 - 1e-6 and j < 1000 it is
  ``I * alpha`` to 1e-3 relative.
- The regressor is *prewindowed*: samples from before the readout's first update (or its
  last restart) are taken as zero. The readout keeps its own copy of the delay lines
  (``psi``) and is handed only the new sample of each channel. For the first d updates
  its regressor therefore differs from the kernel's ``phi``; from then on it is the same.

Stability. The plain FTF is exponentially unstable in finite precision. The stabilised
FTF computes the backward a-priori error twice, by filtering (``e_b^f = o_k - B^T phi_k``)
and from the extended gain (``e_b^s = lambda beta m``, exact arithmetic makes them equal),
and feeds their difference back with gains ``K_1 = 1.5`` (conversion factor), ``K_2 =
2.5`` (backward energy), ``K_3 = 1`` (backward predictor). Slock & Kailath show the
linearised error propagation of this form is exponentially stable for
``1 - 1/(2 N) <= lambda < 1`` (``N`` the order, here the regressor size ``d``). For the
paper's lambda = 1 - 1e-6 that holds for every ``d < 500000``; the modes decay as about
lambda per step, so rounding errors leak away with a time constant of 1e6 steps and in
between add up as a random walk, not a growth. Outside the theory the readout does not
rely on it: lambda = 1 exactly (no decay at all) is refused by the configuration, and every
update checks that ``gamma`` is in (0, 1] and the energies are finite and positive; when
one is not (finite precision lost, or a windup of ``1 / lambda`` per step in a direction
the data do not excite), the recursions *restart* from the prior, keeping the weights
(``ftf_state.restart``, counted in ``CNT_RESTARTS``). A gap in the sample sequence
(learning paused) restarts too: the shift structure needs consecutive samples.

What the guard and the drift responses get from it (``edge.control.responses``): its age
(``CNT_UPDATES``) and a way to re-open learning (``ftf_reopen``: a restart from the
prior ``P = drift_p_add I``, the weights kept). It has no trace(P) (guard ``info``)
and needs a constant lambda (drift ``forget``): the configuration refuses both.

State (``edge.control.ftf_state``: its layout, counters, empty start and restart): one
row of the controller's readout block, the scalars and one record per tap. The weights
are the kernel's ``w`` itself (its order: channel 0 newest first, the last channel oldest
first), updated in place.

Cost. Each update is two passes over the taps, in the readout's order: ``_filters``
(forward and backward filtering, ``w . phi_k``, and the shift of the delay lines in the
same loop) and ``_update`` (extended gain, ``A``, gain, ``B``, weights); the extended
gain is never stored: its entry ``j`` is the previous tap's ``c - A q``, carried in a
register, and only each channel's last entry (``m_c``) is needed before the pass. Every
term is computed as in the textbook order of the passes (forward filtering and extended
gain, backward filtering, gain), so the results are those of that order bitwise; the
passes no longer copy the delay lines or the weights.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from prc_control.edge.control.ftf_state import (
    CNT_REJECT_GAMMA,
    CNT_REJECT_NONFINITE,
    CNT_RESTARTS,
    CNT_UPDATES,
    N_SCALARS,
    S_AF,
    S_BB,
    S_GAMMA,
    S_GINV,
    S_L0,
    S_L1,
    S_LASTK,
    S_P,
    S_PUSHED,
    S_STARTED,
    T_A,
    T_B,
    T_C,
    T_PSI,
    TAP,
    energies_ok,
    restart,
)

#: Error-feedback gains of the stabilised FTF (Slock & Kailath 1991).
K1, K2, K3 = 1.5, 2.5, 1.0


def channel_taps(method: str, taps: int, lookahead: int) -> tuple[int, ...]:
    """The delay lines of a feature map's regressor: ``(n_u, delta)`` for prc,
    ``(delta,)`` for linear."""
    if method == "prc":
        return (taps, lookahead)
    if method == "linear":
        return (lookahead,)
    raise ValueError(f"method {method!r}: the ftf readout needs delay-line features "
                     f"(prc, linear)")


@njit(cache=True, nogil=True, inline="always")
def _solve(m, off, p, v0, v1):
    """``m^-1 v`` for the symmetric p x p matrix at ``m[off:]`` (p = 1 or 2)."""
    if p == 1:
        return v0 / m[off], 0.0
    a, b, d = m[off], m[off + 1], m[off + 3]
    det = a * d - b * b
    return (d * v0 - b * v1) / det, (a * v1 - b * v0) / det


@njit(cache=True, nogil=True, inline="always")
def _filters(S, w, v0, v1, p):
    """One pass over the delay lines: the forward filtering of ``phi_{k-1}`` (``A_c .
    phi_{k-1}``), the shift to ``phi_k``, the backward filtering ``B_c . phi_k`` and ``w .
    phi_k``; return those five sums and the sample that left each line (``o_c``).

    ``w`` is the kernel's order (the last channel oldest first); every sum runs over the
    channels in order, each newest tap first (the readout's order)."""
    st = S[0]
    f0 = f1 = b0 = b1 = wphi = o0 = o1 = 0.0
    i = 0
    for c in range(p):
        L = int(st[S_L0 + c])
        wb, ws = (i + L - 1, -1) if c == p - 1 else (i, 1)  # w of tap j: w[wb + ws j]
        new = v0 if c == 0 else v1
        r = N_SCALARS + TAP * i
        if p == 2:
            for j in range(L):
                old = st[r + T_PSI]
                f0 += st[r + T_A] * old
                f1 += st[r + T_A + 1] * old
                b0 += st[r + T_B] * new
                b1 += st[r + T_B + 1] * new
                wphi += w[wb + ws * j] * new
                st[r + T_PSI] = new
                new = old
                r += TAP
        else:
            for j in range(L):
                old = st[r + T_PSI]
                f0 += st[r + T_A] * old
                b0 += st[r + T_B] * new
                wphi += w[wb + ws * j] * new
                st[r + T_PSI] = new
                new = old
                r += TAP
        if c == 0:
            o0 = new
        else:
            o1 = new
        i += L
    return f0, f1, b0, b1, wphi, o0, o1


@njit(cache=True, nogil=True, inline="always")
def _last_extended_gain(S, p, q0, q1):
    """``m_c``: the last entry of each channel's extended gain, ``c_{k-1} - A q`` at the
    channel's oldest tap (before ``A`` changes)."""
    st = S[0]
    m0 = m1 = 0.0
    i = 0
    for c in range(p):
        L = int(st[S_L0 + c])
        r = N_SCALARS + TAP * (i + L - 1)
        if p == 2:
            m = st[r + T_C] - (st[r + T_A] * q0 + st[r + T_A + 1] * q1)
        else:
            m = st[r + T_C] - st[r + T_A] * q0
        if c == 0:
            m0 = m
        else:
            m1 = m
        i += L
    return m0, m1


@njit(cache=True, nogil=True, inline="always")
def _backward_scalars(s, p, lam, ginv_x, m0, m1, ebf0, ebf1):
    """The backward a-priori errors both ways (``ebf``: filtered, ``ebs``: from the
    extended gain) fed back (``K1``, ``K2``, ``K3``): set ``1 / gamma_k`` and the
    backward energies; return ``e_b gamma_k`` for the update of ``B``."""
    bb = S_BB
    if p == 1:
        ebs0, ebs1 = lam * s[bb] * m0, 0.0
    else:
        ebs0 = lam * (s[bb] * m0 + s[bb + 1] * m1)
        ebs1 = lam * (s[bb + 2] * m0 + s[bb + 3] * m1)
    # gamma_k^-1 = gamma_x^-1 - e_b . m, with e_b fed back by K1.
    eb0 = ebs0 + K1 * (ebf0 - ebs0)
    eb1 = ebs1 + K1 * (ebf1 - ebs1)
    ginv = ginv_x - (eb0 * m0 + eb1 * m1)
    s[S_GINV] = ginv
    g_new = 1.0 / ginv
    s[S_GAMMA] = g_new
    eb0, eb1 = ebs0 + K2 * (ebf0 - ebs0), ebs1 + K2 * (ebf1 - ebs1)
    s[bb] = lam * s[bb] + eb0 * eb0 * g_new
    if p == 2:
        s[bb + 1] = lam * s[bb + 1] + eb0 * eb1 * g_new
        s[bb + 2] = s[bb + 1]
        s[bb + 3] = lam * s[bb + 3] + eb1 * eb1 * g_new
    eb0, eb1 = ebs0 + K3 * (ebf0 - ebs0), ebs1 + K3 * (ebf1 - ebs1)
    return eb0 * g_new, eb1 * g_new


@njit(cache=True, nogil=True, inline="always")
def _update(S, w, p, q0, q1, e0, e1, m0, m1, g0, g1, step, z0, zl):
    """One pass over the taps: the extended gain ``[q; c_{k-1} - A q]`` (each channel's
    newest entry ``q_c``, its last one ``m_c`` dropped), ``A += c_{k-1} e_f gamma_{k-1}``,
    ``c_k = c_x + B m``, ``B += c_k e_b gamma_k`` and ``w -= step c_k`` (kernel order);
    return ``w_k . z``, the prediction on the regressor ``z`` (kernel order: ``z0`` the
    entries of the channels before the last, ``zl`` those of the last channel, each from
    its own index 0), summed as the pass visits the taps (the readout's order)."""
    st = S[0]
    i = 0
    acc = 0.0
    for c in range(p):
        L = int(st[S_L0 + c])
        last = c == p - 1
        wb, ws = (i + L - 1, -1) if last else (i, 1)  # w of tap j: w[wb + ws j]
        z = zl if last else z0
        zb = wb - i if last else wb  # z of tap j: z[zb + ws j]
        cx = q0 if c == 0 else q1  # the channel's newest extended-gain entry
        r = N_SCALARS + TAP * i
        if p == 2:
            for j in range(L):
                cj, a0, a1 = st[r + T_C], st[r + T_A], st[r + T_A + 1]
                bk0, bk1 = st[r + T_B], st[r + T_B + 1]
                nxt = cj - (a0 * q0 + a1 * q1)
                st[r + T_A] = a0 + cj * e0
                st[r + T_A + 1] = a1 + cj * e1
                cn = cx + (bk0 * m0 + bk1 * m1)
                st[r + T_B] = bk0 + cn * g0
                st[r + T_B + 1] = bk1 + cn * g1
                st[r + T_C] = cn
                wn = w[wb + ws * j] - step * cn
                w[wb + ws * j] = wn
                acc += wn * z[zb + ws * j]
                cx = nxt
                r += TAP
        else:
            for j in range(L):
                cj, a0, bk0 = st[r + T_C], st[r + T_A], st[r + T_B]
                nxt = cj - a0 * q0
                st[r + T_A] = a0 + cj * e0
                cn = cx + bk0 * m0
                st[r + T_B] = bk0 + cn * g0
                st[r + T_C] = cn
                wn = w[wb + ws * j] - step * cn
                w[wb + ws * j] = wn
                acc += wn * z[zb + ws * j]
                cx = nxt
                r += TAP
        i += L
    return acc


@njit(cache=True, nogil=True, inline="always")
def ftf_filter(S: np.ndarray, w: np.ndarray, v0: float, v1: float, target: float,
               lam: float, alpha: float, k: int, counters: np.ndarray, gap_check: bool):
    """The first half of ``ftf_update``: the checks, a restart on a gap (``gap_check``),
    the shift of the new samples into the delay lines and the first pass (``_filters``).

    Returns ``(ok, full, wphi, filtered)``: ``ok`` False when a sample or the target is
    not finite (counted, nothing changed); ``full`` when the delay lines hold the
    kernel's regressor (every tap's sample pushed since the last restart), so that
    ``wphi - target`` is the a-priori error on it (summed in the readout's order);
    ``filtered`` what ``ftf_finish`` takes."""
    s = S[0]
    nothing = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    if not (math.isfinite(v0) and math.isfinite(v1) and math.isfinite(target)):
        counters[CNT_REJECT_NONFINITE] += 1
        return False, False, 0.0, nothing
    if s[S_STARTED] == 0.0 or (gap_check and k != int(s[S_LASTK]) + 1):
        if s[S_STARTED] != 0.0:
            counters[CNT_RESTARTS] += 1
        restart(S, alpha, lam)
    s[S_LASTK] = k
    p = int(s[S_P])
    f0, f1, b0, b1, wphi, o0, o1 = _filters(S, w, v0, v1, p)
    pushed = s[S_PUSHED] + 1.0
    s[S_PUSHED] = pushed
    full = pushed >= s[S_L0] and (p == 1 or pushed >= s[S_L1])
    return True, full, wphi, (f0, f1, b0, b1, o0, o1)


@njit(cache=True, nogil=True, inline="always")
def ftf_finish(S: np.ndarray, w: np.ndarray, v0: float, v1: float, target: float,
               lam: float, alpha: float, k: int, counters: np.ndarray, wphi: float,
               filtered, z0: np.ndarray, zl: np.ndarray):
    """The second half of ``ftf_update`` after ``ftf_filter`` returned ``ok``: the O(1)
    scalars, the checks, the second pass (``_update``). Return ``(accepted, w_k . z)``,
    the prediction on the regressor ``z`` (``_update``; meaningful when accepted)."""
    s = S[0]
    p = int(s[S_P])
    f0, f1, b0, b1, o0, o1 = filtered
    # Forward: prediction errors, the extended gain's newest entries q, 1 / gamma_x.
    ef0, ef1 = v0 - f0, v1 - f1
    q0, q1 = _solve(s, S_AF, p, ef0, ef1)
    q0 /= lam
    q1 /= lam
    ginv_x = s[S_GINV] + ef0 * q0 + ef1 * q1
    g_old = s[S_GAMMA]  # 1 / s[S_GINV]
    e0, e1 = ef0 * g_old, ef1 * g_old
    s[S_AF] = lam * s[S_AF] + ef0 * e0
    if p == 2:
        s[S_AF + 1] = lam * s[S_AF + 1] + ef0 * e1
        s[S_AF + 2] = s[S_AF + 1]
        s[S_AF + 3] = lam * s[S_AF + 3] + ef1 * e1
    # Backward: m (the extended gain's dropped entries), 1 / gamma_k, the energies.
    m0, m1 = _last_extended_gain(S, p, q0, q1)
    g0, g1 = _backward_scalars(s, p, lam, ginv_x, m0, m1, o0 - b0, o1 - b1)
    if not energies_ok(s, p):
        counters[CNT_REJECT_GAMMA] += 1
        counters[CNT_RESTARTS] += 1
        restart(S, alpha, lam)
        s[S_LASTK] = k
        return False, 0.0
    step = (wphi - target) / s[S_GINV]
    if not math.isfinite(step):
        counters[CNT_REJECT_NONFINITE] += 1
        step = 0.0  # the predictors are updated; the weights are kept
    pred = _update(S, w, p, q0, q1, e0, e1, m0, m1, g0, g1, step, z0, zl)
    if step == 0.0 and not math.isfinite(wphi - target):
        return False, pred
    counters[CNT_UPDATES] += 1
    return True, pred


@njit(cache=True, nogil=True, inline="always")
def ftf_update(S: np.ndarray, w: np.ndarray, v0: float, v1: float, target: float,
               lam: float, alpha: float, k: int, counters: np.ndarray) -> bool:
    """One least-squares step on the new samples ``v0`` (channel 0) and ``v1`` (channel 1,
    ignored with one channel) towards ``target``; return True when accepted.

    ``w`` is the kernel's weight vector (``[channel 0 newest first; last channel oldest
    first]``, the order of ``kernel._learn``'s ``phi``); the readout updates it in place.
    ``k`` is the controller's step: a step that does not follow the last update restarts
    the recursions (see the module docstring). ``alpha``: the prior ``R_{-1}`` scale.

    Two passes over the taps (``ftf_filter``, ``ftf_finish``) with O(1) work between
    them: the checks come before anything but the delay lines and the scalars has
    changed. The kernel calls the two halves itself (its a-priori error and its
    feed-forward come from the passes); this is the whole step for other callers.
    """
    ok, full, wphi, filtered = ftf_filter(S, w, v0, v1, target, lam, alpha, k, counters,
                                          True)
    if not ok:
        return False
    return ftf_finish(S, w, v0, v1, target, lam, alpha, k, counters, wphi, filtered, w,
                      w)[0]


def ftf_oracle(samples: np.ndarray, targets: np.ndarray, taps: tuple[int, ...],
               alpha: float, lam: float, reopen: dict[int, float] | None = None
               ) -> np.ndarray:
    """What ``ftf_update`` computes, in plain numpy RLS: the a-priori errors
    ``w_{k-1} . phi_k - target_k`` (readout order) for ``samples`` (steps x channels) on
    the prewindowed delay lines, with ``P_0 = diag(lambda^j) / alpha``; after the update
    of each step in ``reopen`` (step: prior alpha) the delay lines start empty again from
    ``P = diag(lambda^j) / alpha``, the weights kept."""
    d = sum(taps)

    def prior(a: float) -> np.ndarray:
        return np.diag(np.concatenate([lam ** np.arange(L) for L in taps])) / a

    P = prior(alpha)
    w = np.zeros(d)
    lines = [np.zeros(L) for L in taps]
    out = np.empty(len(targets))
    for k in range(len(targets)):
        for c, line in enumerate(lines):
            line[1:] = line[:-1].copy()
            line[0] = samples[k, c]
        phi = np.concatenate(lines)
        e = w @ phi - targets[k]
        g = P @ phi
        den = lam + phi @ g
        P = (P - np.outer(g, g) / den) / lam
        w = w - e * g / den
        out[k] = e
        if reopen and k in reopen:
            P = prior(reopen[k])
            lines = [np.zeros(L) for L in taps]
    return out
