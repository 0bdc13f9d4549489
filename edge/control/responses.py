"""The guard and the drift responses: what the readout's error, its age and the tracking
error do to the feed-forward and to the learning, compiled into the step.

``kernel.controller_step`` calls them each period (all ``inline="always"``):

- ``track_error``, ``guard``: the guarded start (``ControllerConfig.guard``), the share
  of the readout's feed-forward that acts while the readout is young;
- ``drift``, ``drift_track``: a plant change detected from the readout's a-priori error
  and from the tracking error (``ControllerConfig.drift``), and the response: a lambda
  for the step (``forget``) or a re-open of the learning (``reset``).

They talk to the readout only through what it offers (``shared.methods.READOUTS``): its
age (``readout_age``), its uncertainty (RLS's ``rls_uncertainty``, guard ``info``) and a
way to re-open learning (``readout_reopen``). The slots they read and write are
declared in ``edge.control.state``. numba's cache does not see an edit here from the
kernel's cached step: clear ``NUMBA_CACHE_DIR`` after editing this module.
"""

from __future__ import annotations

import math

from numba import njit

from prc_control.edge.control.ftf_state import ftf_reopen
from prc_control.edge.control.rls import CNT_UPDATES, rls_reopen, rls_uncertainty
from prc_control.edge.control.state import (
    C_ALPHA,
    C_DFAST,
    C_DHOLD,
    C_DLAM,
    C_DPADD,
    C_DRATIO,
    C_DRIFT,
    C_DSLOW,
    C_DTFAST,
    C_DTRATIO,
    C_DTSTART,
    C_GALPHA,
    C_GBAND,
    C_GOPEN,
    C_GSHUT,
    C_GSLEW,
    C_GUARD,
    C_LAM,
    C_READOUT,
    C_TRMAX,
    CNT_DRIFT,
    D_FORGET,
    D_RESET,
    G_ERROR,
    G_HOLD,
    G_SLEW,
    R_FTF,
    S_DFAST,
    S_DHOLD,
    S_DSEEN,
    S_DSLOW,
    S_DTF1,
    S_DTF2,
    S_DTHOLD,
    S_DTSEEN,
    S_DTSLOW,
    S_DTSSEEN,
    S_GATE,
    S_GERR,
    S_GTGT,
    S_UFF,
)


@njit(cache=True, nogil=True, inline="always")
def readout_reopen(cfg, cnt, P, hp, d):
    """Re-open the readout's learning (drift ``reset``), ``c = C_DPADD``: RLS ``P += c I``
    (bounded by the trace bound), ftf a restart from ``P = c I`` keeping the weights."""
    if int(cfg[C_READOUT]) == R_FTF:
        ftf_reopen(P, 1.0 / cfg[C_DPADD], cfg[C_LAM], cnt)
    else:
        rls_reopen(P, hp, cfg[C_DPADD], cfg[C_TRMAX], d)


@njit(cache=True, nogil=True, inline="always")
def readout_age(cfg, cnt):
    """The readout's age: its accepted updates (both readouts count them in slot 0)."""
    return cnt[CNT_UPDATES]


@njit(cache=True, nogil=True, inline="always")
def drift(cfg, fst, cnt, P, hp, e, d):
    """Detect a plant change from the readout's a-priori error ``e``; return this step's
    lambda.

    Both averages of ``e^2`` are plain means over the errors seen until they have seen
    one time constant's worth (so neither starts from a single sample), exponential
    after. A change is detected while the fast average exceeds ``C_DRATIO`` times the
    slow one, and only once the slow average has seen a whole time constant: before,
    the readout is still converging and its error falls by orders of magnitude. The slow
    average keeps learning during a detection, so that a plant whose error stays higher
    after a change ends the detection instead of latching it. A detection holds
    ``C_DHOLD`` steps after the last step that exceeded; each start counts
    ``CNT_DRIFT``. ``forget``: lambda is ``C_DLAM`` while it holds. ``reset``: at each
    start the readout re-opens its learning (``readout_reopen``); lambda stays
    ``C_LAM``.
    """
    e2 = e * e
    if not math.isfinite(e2):
        return cfg[C_LAM]
    seen = fst[S_DSEEN] + 1.0
    fst[S_DSEEN] = seen
    fst[S_DFAST] += max(cfg[C_DFAST], 1.0 / seen) * (e2 - fst[S_DFAST])
    fst[S_DSLOW] += max(cfg[C_DSLOW], 1.0 / seen) * (e2 - fst[S_DSLOW])
    apriori = seen * cfg[C_DSLOW] >= 1.0 and fst[S_DFAST] > cfg[C_DRATIO] * fst[S_DSLOW]
    tracking = (cfg[C_DTRATIO] > 0.0 and fst[S_DTSSEEN] * cfg[C_DSLOW] >= 1.0
                and fst[S_DTF2] > cfg[C_DTRATIO] * fst[S_DTSLOW])
    # Each signal holds its own detection. One from the readout's error starts even while
    # one from the tracking error holds: a reference's swing detected just before a real
    # change would otherwise swallow that change's response.
    if (apriori and fst[S_DHOLD] <= 0.0) or (tracking and fst[S_DHOLD] <= 0.0
                                              and fst[S_DTHOLD] <= 0.0):
        cnt[CNT_DRIFT] += 1
        if int(cfg[C_DRIFT]) == D_RESET:
            readout_reopen(cfg, cnt, P, hp, d)
    if apriori:
        fst[S_DHOLD] = cfg[C_DHOLD]
    elif fst[S_DHOLD] > 0.0:
        fst[S_DHOLD] -= 1.0
    if tracking:
        fst[S_DTHOLD] = cfg[C_DHOLD]
    elif fst[S_DTHOLD] > 0.0:
        fst[S_DTHOLD] -= 1.0
    if (fst[S_DHOLD] > 0.0 or fst[S_DTHOLD] > 0.0) and int(cfg[C_DRIFT]) == D_FORGET:
        return cfg[C_DLAM]
    return cfg[C_LAM]


@njit(cache=True, nogil=True, inline="always")
def drift_track(cfg, fst, e):
    """Average the squared tracking error ``e`` (deg) for ``drift``.

    The fast average is two EMA stages in series (coefficient ``C_DTFAST`` each, plain
    means until they have seen one time constant): one stage passes too much of the
    swing a periodic reference puts into the error within its period. The slow average
    (``C_DSLOW``) starts at step ``C_DTSTART``, after the start's transient, whose
    error is many times the steady one and would hide a change for several slow time
    constants; it is a plain mean until it has seen one time constant.
    """
    e2 = e * e
    if not math.isfinite(e2):
        return
    seen = fst[S_DTSEEN] + 1.0
    fst[S_DTSEEN] = seen
    a = max(cfg[C_DTFAST], 1.0 / seen)
    fst[S_DTF1] += a * (e2 - fst[S_DTF1])
    fst[S_DTF2] += a * (fst[S_DTF1] - fst[S_DTF2])
    if seen > cfg[C_DTSTART]:
        s = fst[S_DTSSEEN] + 1.0
        fst[S_DTSSEEN] = s
        fst[S_DTSLOW] += max(cfg[C_DSLOW], 1.0 / s) * (e2 - fst[S_DTSLOW])


@njit(cache=True, nogil=True, inline="always")
def track_error(cfg, fst, e, target):
    """EMAs of the readout's squared a-priori error ``e`` and of the squared target (both
    start at the first sample: the gate starts shut)."""
    if fst[S_GTGT] == 0.0:
        fst[S_GERR] = e * e
        fst[S_GTGT] = target * target
    else:
        a = cfg[C_GALPHA]
        fst[S_GERR] += a * (e * e - fst[S_GERR])
        fst[S_GTGT] += a * (target * target - fst[S_GTGT])


@njit(cache=True, nogil=True, inline="always")
def guard(cfg, fst, cnt, P, hp, u_ff, d, e):
    """The share of the readout's ``u_ff`` that acts (see ``ControllerConfig.guard``).

    ``error``/``info``: ``u_ff * g`` with ``g`` falling linearly from 1 at the ratio
    ``C_GOPEN`` to 0 at ``C_GSHUT``; the ratio is the relative RMS a-priori error of the
    readout (``error``) or its uncertainty, trace(P) / trace(P_0) (``info``). ``slew``:
    the applied u_ff moves towards the readout's by at most ``C_GSLEW`` per period times
    ``a``, the square root of the readout's age in windows (``readout_age * C_GALPHA``,
    at least 1): tight while the readout is young, out of the way of a mature one.
    ``hold``: ``slew``, and while the tracking error ``e = y^d_k - y~_k`` is beyond
    ``C_GBAND * a`` the applied u_ff does not move in the direction that widens it (up
    while the output is above the reference, down while below; the plant's gain is taken
    as positive, as the PD's sign already takes it).
    """
    mode = int(cfg[C_GUARD])
    if mode == G_SLEW or mode == G_HOLD:
        age = math.sqrt(max(1.0, readout_age(cfg, cnt) * cfg[C_GALPHA]))
        lim = cfg[C_GSLEW] * age
        prev = fst[S_UFF]
        lo = prev - lim
        hi = prev + lim
        if mode == G_HOLD:
            # The band widens with the slew bound: a young readout that would push the
            # output further off is held, a mature one acts as the paper's.
            band = cfg[C_GBAND] * age
            if e < -band:
                hi = prev
            elif e > band:
                lo = prev
        out = min(max(u_ff, lo), hi)
        fst[S_GATE] = 1.0 if out == u_ff else 0.0
        return out
    if mode == G_ERROR:
        t = fst[S_GTGT]
        ratio = math.sqrt(fst[S_GERR] / t) if t > 0.0 else 1.0
    else:  # info: only readouts that offer an uncertainty (the configuration checks)
        ratio = rls_uncertainty(P, hp, cfg[C_ALPHA], d)
    g = (cfg[C_GSHUT] - ratio) / (cfg[C_GSHUT] - cfg[C_GOPEN])
    g = min(max(g, 0.0), 1.0)
    if not math.isfinite(g):
        g = 0.0
    fst[S_GATE] = g
    return g * u_ff
