"""The controller's state, declared once: every slot of ``kernel.controller_step``'s arrays.

Each block (``cfg``, the read-only parameters packed from a ``ControllerConfig``; ``fst``,
the mutable scalars; ``cnt``, the counters after the readout's own; the arena's arrays) is
a list of ``slots.Block.slot`` calls, from which its offsets (the ``C_*``, ``S_*``,
``CNT_*``, ``A_*`` integers), its size and the packing (``controller.pack_cfg``) derive.
``kernel`` takes every name here as a global (``from state import *``; ``responses``
imports its own by name), which numba folds into the compiled step as a constant: a named
slot costs what a literal index costs.

Adding a parameter: a ``ControllerConfig`` field (its range and unit there), one
``CFG.slot`` line here naming it (or saying how it derives from the fields), and its use in
the kernel.
"""

from __future__ import annotations

from prc_control.edge.control.rls import N_COUNTERS as N_READOUT_COUNTERS
from prc_control.edge.control.rls import TRACE_RESCALE, TRACE_RESET
from prc_control.edge.control.slots import Block
from prc_control.shared import methods as M

# Methods.
PD, LINEAR, ESN, PRC, ESN2 = (M.get(n).code for n in ("pd", "linear", "esn", "prc", "esn2"))
METHOD_NAMES = M.NAMES

# Readouts.
R_RLS, R_FTF = (M.get_readout(n).code for n in ("rls", "ftf"))

# Guards: how much of the feed-forward acts while the readout is young.
G_OFF, G_ERROR, G_INFO, G_SLEW, G_HOLD = 0, 1, 2, 3, 4
GUARD_NAMES = ("off", "error", "info", "slew", "hold")

# Responses to a detected plant change.
D_OFF, D_FORGET, D_RESET = 0, 1, 2
DRIFT_NAMES = ("off", "forget", "reset")

#: ``ControllerConfig.trace_policy`` -> the RLS kernel's code.
TRACE_POLICIES = {"rescale": TRACE_RESCALE, "reset": TRACE_RESET}


def _rate(seconds: str, scale: float = 1.0):
    """Packs an EMA coefficient: ``scale`` periods over the field ``seconds``, at most 1."""
    return lambda c: min(1.0, scale * c.period_s / getattr(c, seconds))


def _steps(seconds: str):
    """Packs a duration, the field ``seconds``, as whole periods."""
    return lambda c: round(getattr(c, seconds) / c.period_s)


# cfg: read-only float64 parameters, packed from a ``ControllerConfig`` (``pack``: its
# field, or how the value derives from its fields; none: the field of the slot's name).
CFG = Block("cfg")
C_METHOD = CFG.slot("method", pack=lambda c: c.method_code)
C_DELTA = CFG.slot("delta", "steps", pack="lookahead")
C_R = CFG.slot("r", "reservoir part of the regressor", pack="state_size")
C_KP = CFG.slot("kp", "kPa/deg")
C_KD = CFG.slot("kd", "kPa s/deg")
C_TAU = CFG.slot("tau", "s", pack="period_s")
C_UMIN = CFG.slot("u_min_kpa")
C_UMAX = CFG.slot("u_max_kpa")
C_LAM = CFG.slot("lambda", pack="forgetting")
C_ALPHA = CFG.slot("alpha")
C_DENMIN = CFG.slot("den_min")
C_TRMAX = CFG.slot("trace_max")
C_TRPOL = CFG.slot("trace_policy", pack=lambda c: TRACE_POLICIES[c.trace_policy])
C_LEAK = CFG.slot("esn_leak")
C_EPS = CFG.slot("eps")
C_KIN = CFG.slot("k_in_kpa_per_deg")
C_PIN_MIN = CFG.slot("p_in_min_kpa")
C_PIN_MAX = CFG.slot("p_in_max_kpa")
C_LEARN = CFG.slot("learning", "1: the readout learns", pack=lambda c: float(c.learning))
# The guarded start (``responses.guard``): which guard, the EMA coefficient (period / window), the
# ratios at which the gate is fully open and shut, the slew limit per period.
C_GUARD = CFG.slot("guard", pack=lambda c: GUARD_NAMES.index(c.guard))
C_GALPHA = CFG.slot("guard_alpha", pack=_rate("guard_window_s"))
C_GOPEN = CFG.slot("guard_open")
C_GSHUT = CFG.slot("guard_shut")
C_GSLEW = CFG.slot("guard_slew", "kPa per period",
                   pack=lambda c: c.guard_slew_kpa_per_s * c.period_s)
# Drift (``responses.drift``): which response, the EMA coefficients of the fast and the slow
# squared a-priori error, the ratio that detects a change, the forgetting factor while
# one is detected, how many steps a detection holds, the P added on a detection.
C_DRIFT = CFG.slot("drift", pack=lambda c: DRIFT_NAMES.index(c.drift))
C_DFAST = CFG.slot("drift_fast", pack=_rate("drift_fast_s"))
C_DSLOW = CFG.slot("drift_slow", pack=_rate("drift_slow_s"))
C_DRATIO = CFG.slot("drift_ratio")
C_DLAM = CFG.slot("drift_forgetting")
C_DHOLD = CFG.slot("drift_hold", "periods", pack=_steps("drift_hold_s"))
C_DPADD = CFG.slot("drift_p_add")
# Guard ``hold``: how far (output units) the output may be past the reference before u_ff
# may no longer push it further.
C_GBAND = CFG.slot("guard_band_deg")
# Drift from the tracking error (``responses.drift_track``): the ratio that detects (0: never), the
# EMA coefficient of each of the fast average's two stages, the step from which the slow
# average starts.
C_DTRATIO = CFG.slot("drift_track_ratio")
C_DTFAST = CFG.slot("drift_track_fast", pack=_rate("drift_track_fast_s", 2.0))
C_DTSTART = CFG.slot("drift_track_start", "periods", pack=_steps("drift_track_start_s"))
# The readout (``shared.methods.READOUTS``).
C_READOUT = CFG.slot("readout", pack=lambda c: M.get_readout(c.readout).code)
# RLS prewindowed (``_learn``): 1: taps older than the readout's accepted updates are zero.
C_PREWIN = CFG.slot("prewindow", pack=lambda c: float(c.prewindow))
N_CFG = CFG.size

# fst: mutable float64 scalars (also what telemetry reads).
FST = Block("fst")
S_K = FST.slot("k", "steps taken")
S_UBAR = FST.slot("ubar", "ubar_{k-1}, kPa")
S_UFF = FST.slot("u_ff", "u_ff_{k-1}, kPa")
S_EPREV = FST.slot("e_prev", "e~_{k-1}, deg")
S_PBAR = FST.slot("pbar", "prc: the filtered reservoir pressure, kPa")
S_UFB = FST.slot("u_fb", "kPa")
S_U = FST.slot("u", "before saturation, kPa")
S_PIN = FST.slot("p_in", "prc: the reservoir drive, kPa")
# S_PRIME != 0: the first feed-forward value is taken as already applied (u_ff_{k-1} :=
# u_ff_k), so a controller switched in mid-run adds no step to the command (bumpless).
S_PRIME = FST.slot("prime")
# The guard: the gate g in [0, 1] (the share of u_ff that acts), the EMAs of the readout's
# squared a-priori error and of its squared target (guard ``error``).
S_GATE = FST.slot("gate")
S_GERR = FST.slot("guard_err2")
S_GTGT = FST.slot("guard_target2")
# Drift: the fast and slow EMAs of the squared a-priori error, the steps a detection
# still holds; the errors the averages have seen (they are plain means until then).
S_DFAST = FST.slot("drift_fast")
S_DSLOW = FST.slot("drift_slow")
S_DHOLD = FST.slot("drift_hold")
S_DSEEN = FST.slot("drift_seen")
# Drift from the tracking error: the two stages of the fast average of the squared
# tracking error, its slow average, the errors the fast and the slow one have seen,
# the steps the tracking error's own detection still holds.
S_DTF1 = FST.slot("track_fast1")
S_DTF2 = FST.slot("track_fast2")
S_DTSLOW = FST.slot("track_slow")
S_DTSEEN = FST.slot("track_seen")
S_DTSSEEN = FST.slot("track_slow_seen")
S_DTHOLD = FST.slot("track_hold")
N_FST = FST.size

# cnt: int64 counters after the readout's own (``rls``/``ftf`` ``COUNTER_NAMES``).
CNT = Block("cnt", start=N_READOUT_COUNTERS)
CNT_BAD_INPUT = CNT.slot("bad_input", "non-finite measurement or reference: step held")
CNT_DRIFT = CNT.slot("drift_detections", "plant changes detected (starts, ``responses.drift``)")
N_CNT = CNT.size


# The float64 state arrays in arena order (``controller.allocate_arena``); ``rows``: 2-D.
ARENA = Block("arena")
A_CFG = ARENA.slot("cfg")
A_FST = ARENA.slot("fst")
A_W = ARENA.slot("w")
A_P = ARENA.slot("P", rows=True)
A_HP = ARENA.slot("hp")
A_WORK = ARENA.slot("work", rows=True)
A_XH = ARENA.slot("xh", rows=True)
A_X2 = ARENA.slot("x2")
A_YH = ARENA.slot("yh")
A_UH = ARENA.slot("uh")
A_WRT = ARENA.slot("w_r_t", rows=True)
A_WIN = ARENA.slot("w_in")
A_PRE = ARENA.slot("pre")
ARENA_ORDER = tuple(ARENA.names)
ARENA_2D = tuple(n for n, e in zip(ARENA.names, ARENA.extra, strict=True) if e.get("rows"))
I_LAYOUT = 8  # the arena's layout in ``ints``, after ``cnt``
assert N_CNT <= I_LAYOUT, "cnt overlaps the arena's layout in ints"


#: ``controller_step``'s state arguments, in order (the names of ``controller.allocate``).
STATE_ORDER = ("cfg", "fst", "cnt", "w", "P", "hp", "work", "xh", "x2", "yh", "uh", "w_r_t",
               "w_in", "pre")
