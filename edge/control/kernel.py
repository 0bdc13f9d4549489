"""The online-learning controller step of the paper (Section 3), compiled.

One call is one control period ``k`` (tau = 5 ms on the hardware)::

    1. reservoir:
       esn, esn2: x_k = (1-gamma) x_{k-1} + gamma tanh(W_r x_{k-1} + w_in y^d_{k+delta})
       prc:       Pbar_k = eps P_out_k + (1-eps) Pbar_{k-1}, x_k = [Pbar_k .. Pbar_{k-n_u+1}]
       esn2 also: x^L_k = (1-gamma) x^L_{k-1} + gamma tanh(W_r x^L_{k-1} + w_in y~_k)
    2. learning (k >= delta): RLS on phi = [x_{k-delta}; y~_{k-delta+1} .. y~_k]
                    (esn2: [x^L_k; y~_{k-delta+1} .. y~_k]), target ubar_{k-delta}
    3. w^C := w^L;  u_ff_k = w^C . [x_k; y^d_{k+1} .. y^d_{k+delta}]   (0 for k < delta)
    4. u_fb_k = K_P e~_k + K_D (e~_k - e~_{k-1}) / tau,  e~ = y^d - y~  (e~_{-1} := e~_0)
    5. u_k = ubar_{k-1} + u_ff_k - u_ff_{k-1} + u_fb_k;  ubar_k = f_sat(u_k)

``linear`` drops x from both regressors; ``pd`` has no feed-forward. ``w^C`` and ``w^L``
are one array: the paper copies ``w^C := w^L`` unconditionally every step, right after the
learning update, so a second array would always hold the same numbers.

All state lives in preallocated arrays passed in explicitly (see ``layout``); the step
allocates nothing. ``ref_win`` holds ``[y^d_k, y^d_{k+1}, ..., y^d_{k+delta}]``.

Between steps 3 and 4 the guard (the share of ``u_ff`` that acts) and, with step 2, the
drift responses run: ``edge.control.responses``.

The helpers, the ESN, the readouts and the responses are inlined into ``controller_step``
(``inline="always"``; array views handed across a compiled call cost reference counting).
numba's cache does not see changes in inlined or called functions of other modules: after
editing ``rls.py``, ``ftf.py``, ``ftf_state.py``, ``esn.py``, ``prc.py``, ``responses.py``
or ``views.py`` clear the cache (``NUMBA_CACHE_DIR``).
"""

from __future__ import annotations

import math

from numba import njit

from prc_control.edge.control.esn import esn_update, esn_update2
from prc_control.edge.control.ftf import ftf_filter, ftf_finish
from prc_control.edge.control.ftf_state import CNT_REOPENS as FTF_CNT_REOPENS
from prc_control.edge.control.prc import prc_update
from prc_control.edge.control.responses import drift, drift_track, guard, track_error
from prc_control.edge.control.rls import CNT_UPDATES, rls_update

# The state's slots (``C_*``, ``S_*``, ``CNT_*``, ``A_*``) and codes, declared once there:
# integer globals, which numba folds into the step as constants.
from prc_control.edge.control.state import *  # noqa: F403
from prc_control.edge.control.views import as_rows, unowned

# prc_update inlined into the step (the same Python function, compiled in place): a call
# that receives array views pays reference counting on each, every step.
_prc_update = njit(nogil=True, inline="always")(prc_update.py_func)

@njit(cache=True, nogil=True, inline="always")
def _regressor(phi, xh, x2, yh, k, delta, r, method):
    """``phi = [x_{k-delta}; y~_{k-delta+1} .. y~_k]`` (esn2: ``[x^L_k; ...]``)."""
    h = delta + 1
    if method == ESN2:
        for i in range(r):
            phi[i] = x2[i]
    else:
        xs = xh[(k - delta) % h]
        for i in range(r):
            phi[i] = xs[i]
    # y~_{k-delta+1} .. y~_k from the ring yh (slot m % delta): two contiguous runs, not a
    # modulo per sample (an integer division each).
    start = (k + 1) % delta
    for j in range(delta - start):
        phi[r + j] = yh[start + j]
    off = r + delta - start
    for j in range(start):
        phi[off + j] = yh[j]


@njit(cache=True, nogil=True, inline="always")
def _apriori(w, phi, target, d):
    """The readout's a-priori error ``w . phi - target``."""
    e = -target
    for i in range(d):
        e += w[i] * phi[i]
    return e


@njit(cache=True, nogil=True, inline="always")
def _prewindow(phi, n, r, delta):
    """Zero the taps of ``phi`` whose sample is from before the readout's first update,
    ``n`` updates ago: each line's taps with a delay above ``n`` (channel 0 newest first,
    the outputs oldest first), as the ftf readout's delay lines hold them."""
    if n >= r + delta:
        return
    for i in range(n + 1, r):
        phi[i] = 0.0
    for j in range(max(0, delta - 1 - n)):
        phi[r + j] = 0.0


@njit(cache=True, nogil=True, inline="always")
def _learn(cfg, fst, cnt, w, P, hp, work, xh, x2, yh, uh, k, delta, r, method):
    """The RLS readout's update on this step's regressor (ftf: ``_learn_ftf``)."""
    phi = work[1]
    _regressor(phi, xh, x2, yh, k, delta, r, method)
    target = uh[(k - delta) % (delta + 1)]
    if int(cfg[C_GUARD]) == G_ERROR:
        track_error(cfg, fst, _apriori(w, phi, target, r + delta), target)
    lam = cfg[C_LAM]
    if int(cfg[C_DRIFT]) != D_OFF:
        lam = drift(cfg, fst, cnt, P, hp, _apriori(w, phi, target, r + delta), r + delta)
    if cfg[C_PREWIN] != 0.0:
        _prewindow(phi, cnt[CNT_UPDATES], r, delta)
    rls_update(w, P, hp, phi, target, lam, cfg[C_ALPHA], cfg[C_DENMIN], cfg[C_TRMAX],
               int(cfg[C_TRPOL]), work[0], cnt, r + delta)


@njit(cache=True, nogil=True, inline="always")
def _learn_ftf(cfg, fst, cnt, w, P, hp, work, xh, yh, uh, ref_win, k, delta, r):
    """``_learn`` for the ftf readout; return the feed-forward it computed (``w_k . [x_k;
    y^d_{k+1} .. y^d_{k+delta}]``; NaN: none, the caller takes ``_feedforward``).

    The readout is handed the new sample of each delay line
    (``Pbar_{k-delta}`` for prc, ``y~_k``). Its first pass gives ``w . phi`` once its
    lines hold the kernel's regressor, the a-priori error of the guard and the drift
    detector (``phi`` is built only before that, or for a sample it refuses), and its
    second the feed-forward. A drift re-open after the first pass (which has shifted the
    new samples in) filters again from the emptied lines: the state is then that of a
    re-open before the step, as the detection precedes the update."""
    h = delta + 1
    target = uh[(k - delta) % h]
    y_new = yh[k % delta]
    v0, v1 = (xh[(k - delta) % h][0], y_new) if r > 0 else (y_new, 0.0)
    lam = cfg[C_LAM]
    alpha = cfg[C_ALPHA]
    ok, full, wphi, filtered = ftf_filter(P, w, v0, v1, target, lam, alpha, k, cnt, True)
    guard_error = int(cfg[C_GUARD]) == G_ERROR
    if guard_error or int(cfg[C_DRIFT]) != D_OFF:
        if ok and full:
            e = wphi - target
        else:
            phi = work[1]
            _regressor(phi, xh, xh[0], yh, k, delta, r, PRC)
            e = _apriori(w, phi, target, r + delta)
        if guard_error:
            track_error(cfg, fst, e, target)
        if int(cfg[C_DRIFT]) != D_OFF:
            reopens = cnt[FTF_CNT_REOPENS]
            lam = drift(cfg, fst, cnt, P, hp, e, r + delta)
            if ok and cnt[FTF_CNT_REOPENS] != reopens:
                ok, full, wphi, filtered = ftf_filter(P, w, v0, v1, target, cfg[C_LAM],
                                                      alpha, k, cnt, False)
    if not ok:
        return math.nan
    accepted, u_ff = ftf_finish(P, w, v0, v1, target, lam, alpha, k, cnt, wphi, filtered,
                                xh[k % h], ref_win[1:])
    return u_ff if accepted else math.nan


@njit(cache=True, nogil=True, inline="always")
def _feedforward(w, work, xh, ref_win, k, delta, r):
    z = work[2]
    xs = xh[k % (delta + 1)]
    acc = 0.0
    for i in range(r):
        acc += w[i] * xs[i]
    for j in range(delta):
        acc += w[r + j] * ref_win[1 + j]
    z[0] = acc
    return acc


@njit(cache=True, nogil=True, inline="always")
def _reservoir(cfg, fst, xh, x2, w_r_t, w_in, pre, work, ref_win, y_meas, p_out_kpa, k,
               delta, method):
    h = delta + 1
    if method == ESN:
        esn_update(xh[k % h], xh[(k - 1) % h], w_r_t, w_in, cfg[C_LEAK], ref_win[delta], pre)
    elif method == ESN2:
        # Both reservoirs in one pass over W_r; work[0] is free scratch until _learn.
        esn_update2(xh[k % h], xh[(k - 1) % h], ref_win[delta], x2, y_meas, w_r_t, w_in,
                    cfg[C_LEAK], pre, work[0][:pre.shape[0]])
    elif method == PRC:
        fst[S_PBAR] = _prc_update(xh[k % h], xh[(k - 1) % h], fst[S_PBAR], p_out_kpa,
                                 cfg[C_EPS], k == 0)
        p_in = cfg[C_KIN] * ref_win[delta]
        fst[S_PIN] = min(max(p_in, cfg[C_PIN_MIN]), cfg[C_PIN_MAX])


@njit(cache=True, nogil=True)
def controller_step(cfg, fst, cnt, w, P, hp, work, xh, x2, yh, uh, w_r_t, w_in, pre,
                    ref_win, y_meas, p_out_kpa):
    """Advance the controller one period; return the saturated command ``ubar_k``.

    Parameters
    ----------
    cfg, fst, cnt, w, P, hp, work, xh, x2, yh, uh, w_r_t, w_in, pre : arrays
        Controller state from ``layout.allocate`` (see that module).
    ref_win : (delta + 1,) float64
        ``[y^d_k, ..., y^d_{k+delta}]`` (deg on the actuator).
    y_meas : float
        Measured output ``y~_k`` (deg).
    p_out_kpa : float
        Measured reservoir pressure ``P_out_k`` (kPa), used by ``prc`` only.

    Returns
    -------
    float
        ``ubar_k`` (kPa). A non-finite ``y_meas``, reference or (for ``prc``) pressure
        changes nothing, returns ``ubar_{k-1}`` and counts ``CNT_BAD_INPUT``.
    """
    method = int(cfg[C_METHOD])
    delta = int(cfg[C_DELTA])
    r = int(cfg[C_R])
    k = int(fst[S_K])
    bad = not math.isfinite(y_meas)
    for j in range(delta + 1):
        if not math.isfinite(ref_win[j]):
            bad = True
    if method == PRC and not math.isfinite(p_out_kpa):
        bad = True
    if bad:
        cnt[CNT_BAD_INPUT] += 1
        return fst[S_UBAR]

    _reservoir(cfg, fst, xh, x2, w_r_t, w_in, pre, work, ref_win, y_meas, p_out_kpa, k,
               delta, method)
    yh[k % delta] = y_meas
    e = ref_win[0] - y_meas
    u_ff = 0.0
    if method != PD and k >= delta:
        if cfg[C_LEARN] != 0.0 and int(cfg[C_READOUT]) == R_FTF:
            u_ff = _learn_ftf(cfg, fst, cnt, w, P, hp, work, xh, yh, uh, ref_win, k, delta,
                              r)
            if math.isnan(u_ff):
                u_ff = _feedforward(w, work, xh, ref_win, k, delta, r)
            else:
                work[2][0] = u_ff
        else:
            if cfg[C_LEARN] != 0.0:
                _learn(cfg, fst, cnt, w, P, hp, work, xh, x2, yh, uh, k, delta, r, method)
            u_ff = _feedforward(w, work, xh, ref_win, k, delta, r)
        if cfg[C_GUARD] != G_OFF:
            if fst[S_PRIME] != 0.0:
                fst[S_UFF] = u_ff  # a slew starts from the new readout's value
            u_ff = guard(cfg, fst, cnt, P, hp, u_ff, r + delta, e)
        if fst[S_PRIME] != 0.0:
            fst[S_UFF] = u_ff
            fst[S_PRIME] = 0.0

    if cfg[C_DRIFT] != D_OFF and cfg[C_DTRATIO] > 0.0:
        drift_track(cfg, fst, e)
    e_prev = e if k == 0 else fst[S_EPREV]
    u_fb = cfg[C_KP] * e + cfg[C_KD] * (e - e_prev) / cfg[C_TAU]
    u = fst[S_UBAR] + u_ff - fst[S_UFF] + u_fb
    ubar = min(max(u, cfg[C_UMIN]), cfg[C_UMAX])
    if not math.isfinite(ubar):
        cnt[CNT_BAD_INPUT] += 1
        ubar = fst[S_UBAR]

    uh[k % (delta + 1)] = ubar
    fst[S_EPREV] = e
    fst[S_UFF] = u_ff
    fst[S_UFB] = u_fb
    fst[S_U] = u
    fst[S_UBAR] = ubar
    fst[S_K] = k + 1
    return ubar


# The step compiled in place into ``arena_step`` alone: array views handed across a
# compiled call cost reference counting on every step. Other compiled loops (simulations,
# benchmarks) call ``arena_step``, the edge cycle's own call, so the step is compiled once.
step_inline = njit(nogil=True, inline="always")(controller_step.py_func)


@njit(cache=True, nogil=True, inline="always")
def _view1(arena, ints, i):
    o = ints[I_LAYOUT + 3 * i]
    return arena[o:o + ints[I_LAYOUT + 3 * i + 1] * ints[I_LAYOUT + 3 * i + 2]]


@njit(cache=True, nogil=True, inline="always")
def _view2(arena, ints, i):
    j = I_LAYOUT + 3 * i
    o, rows, cols = ints[j], ints[j + 1], ints[j + 2]
    flat = arena[o:o + rows * cols]
    if flat.shape[0] != rows * cols:
        raise ValueError("arena layout: an array's rows x columns exceed the arena")
    return as_rows(flat, rows, cols)


@njit(cache=True, nogil=True, inline="always")
def state_views(arena, ints):
    """The state arrays of ``controller_step`` (``STATE_ORDER``), carved from the one form
    of controller state, the ``arena`` and ``ints`` of ``controller.allocate_arena``
    (views, in ``ARENA_ORDER``: nothing is copied)."""
    return (_view1(arena, ints, A_CFG), _view1(arena, ints, A_FST), ints[:N_CNT],
            _view1(arena, ints, A_W), _view2(arena, ints, A_P), _view1(arena, ints, A_HP),
            _view2(arena, ints, A_WORK), _view2(arena, ints, A_XH), _view1(arena, ints, A_X2),
            _view1(arena, ints, A_YH), _view1(arena, ints, A_UH), _view2(arena, ints, A_WRT),
            _view1(arena, ints, A_WIN), _view1(arena, ints, A_PRE))


@njit(cache=True, nogil=True)
def arena_step(arena, ints, ref_win, y_meas, p_out_kpa):
    """``controller_step`` on the one form of controller state everywhere: the ``arena``
    and ``ints`` of ``controller.allocate_arena``. The edge's cycle and ``Controller``
    call it, and so do the compiled loops of the simulations and benchmarks.

    The one place that unpacks ``state_views`` (``STATE_ORDER``). The step is inlined
    here directly, not through a further inlined helper: numba copies a callee's whole
    inlined IR once per level of ``inline="always"``, which costs compile time and no
    step time (``scripts/step_bitwise.py`` checks such a change against a revision).
    The views are carved from ``unowned`` arrays (``edge.control.views``): none of the
    step's views is reference counted (an atomic operation each, made and dropped).
    """
    cfg, fst, cnt, w, P, hp, work, xh, x2, yh, uh, w_r_t, w_in, pre = state_views(
        unowned(arena), unowned(ints))
    return step_inline(cfg, fst, cnt, w, P, hp, work, xh, x2, yh, uh, w_r_t, w_in, pre,
                       unowned(ref_win), y_meas, p_out_kpa)
