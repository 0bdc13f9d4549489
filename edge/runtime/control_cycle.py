"""The compiled middle of a cycle: supervise the reading, fetch the reference, step.

``ControlLoop.cycle()`` is read -> ``control_cycle`` -> write. Everything between the
sensor read and the valve write that runs every period, and the telemetry row, is one
compiled call here, so
that the common cycle costs one dispatch instead of some hundred interpreted operations
(each of which also finds cold caches after the loop's sleep). Its arguments are a few
arrays whose slots are named (``LV_*``, ``RM_*``, the telemetry columns): one argument
more to a compiled call is one more object to unbox every cycle. The rare outcomes (a
fault, the end of the reference, a diverged readout) come back as a code for the loop to
handle in Python, where the messages are written; the numbers they need are already in
the state arrays.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from prc_control.edge.control.kernel import (
    A_FST,
    A_W,
    CNT_BAD_INPUT,
    N_CNT,
    S_PIN,
    S_UBAR,
    S_UFB,
    S_UFF,
    _view1,
    arena_step,
)
from prc_control.edge.control.rls import (
    CNT_REJECT_DEN,
    CNT_REJECT_NONFINITE,
    CNT_TRACE_RESCALE,
    CNT_TRACE_RESET,
    CNT_UPDATES,
)
from prc_control.edge.control.slots import Block
from prc_control.edge.hardware.base import R_ANGLE, R_P_OUT
from prc_control.edge.runtime.reference_buffer import (
    RM_CONSUMED,
    RM_END,
    RM_HIGHEST,
    _window,
    available,
    finished,
)
from prc_control.edge.runtime.supervisor import (
    H_UNDERRUN,
    L_SAFE_KPA,
    L_UNDERRUN,
    SENSOR_OK,
    State,
    sensor_check,
)
from prc_control.shared.telemetry import F

# control_cycle results (a sensor_check BAD_* code is returned as SENSOR_BASE + code).
IDLE = 0        # not RUNNING: outputs safe
STEPPED = 1     # the controller stepped: out = [u_kpa, p_in_kpa]
HOLD = 2        # reference sample missing, within the timeout: last commands held
FINISHED = 3    # past the end of a finite reference
UNDERRUN = 4    # reference missing for longer than the timeout
DIVERGED = 5    # stepped (out set), but the readout is non-finite, too large or an update rejected
SENSOR_BASE = 16

# lv (float64), the loop's values by name. Written by the cycle: the outputs to write and
# what the divergence check carries between cycles. Set by the loop: the state machine,
# the method's use of P_out, the weight bound (when they change), the cycle's clock values
# (every cycle) and the last reference chunk received (by the bridge). Then the reference
# window [y^d_k .. y^d_{k+delta}].
LV = Block("lv")
LV_OUT_ACT = LV.slot("out_actuator", "kPa, or V for a flow valve")
LV_OUT_RES = LV.slot("out_reservoir", "kPa, or V for a flow valve")
LV_RLS_BAD = LV.slot("readout_rejected", "the readout's rejections at the last check")
LV_STATE = LV.slot("state", "supervisor.State")
LV_FAULT = LV.slot("fault", "supervisor.Fault")
LV_USES_PRESSURE = LV.slot("uses_pressure", "1: the method reads P_out")
LV_WEIGHT_LIMIT = LV.slot("weight_limit", "largest |w| before the readout diverged")
LV_CYCLE = LV.slot("cycle")
LV_T_S = LV.slot("t_s", "the cycle's plant time, s")
LV_LATENESS_US = LV.slot("lateness_us")
LV_OVERRUNS = LV.slot("overruns")
LV_T_WALL_S = LV.slot("t_wall_s")
LV_RX_INDEX = LV.slot("rx_index", "the last reference chunk received: its start")
LV_RX_WALL_S = LV.slot("rx_wall_s", "... and its arrival, wall clock s")
LV_CHANNEL = LV.slot("channel", "the channel's index (edge/runtime/channels.py)")
LV_WINDOW = LV.size  # the reference window starts after the named values

# Telemetry columns the cycle fills (the wire contract's names, shared/telemetry.py).
T_CYCLE, T_T, T_REF_INDEX, T_REF, T_ANGLE = (F[n] for n in (
    "cycle", "t_s", "ref_index", "ref_deg", "angle_deg"))
T_UFF, T_UFB, T_CMD, T_P_IN, T_P_OUT = (F[n] for n in (
    "u_ff_kpa", "u_fb_kpa", "command_kpa", "p_in_cmd_kpa", "p_out_kpa"))
T_STATE, T_FAULT, T_UPDATES, T_REJECTED, T_TRACE, T_BAD = (F[n] for n in (
    "state", "fault", "rls_updates", "rls_rejected", "rls_trace_events", "bad_input"))
T_LATENESS, T_COMPUTE, T_OVERRUNS, T_LEVEL = (F[n] for n in (
    "lateness_us", "compute_us", "overruns", "ref_level"))
T_WALL, T_RX_INDEX, T_RX_WALL, T_CHANNEL = (F[n] for n in (
    "t_wall_s", "ref_rx_index", "ref_rx_wall_s", "channel"))

RUNNING, ARMED = int(State.RUNNING), int(State.ARMED)


@njit(cache=True, nogil=True)
def max_abs(w: np.ndarray) -> float:
    """Largest ``|w_i|``; NaN if any is NaN."""
    m = 0.0
    for i in range(w.shape[0]):
        a = abs(w[i])
        if not a <= m:  # also catches NaN
            m = a
    return m


@njit(cache=True)
def control_cycle(checks, lv, ref_meta, readings, ref_values, ref_index, arena, ints,
                  row) -> int:
    """Sensor checks (ARMED, RUNNING), then, RUNNING, one controller step on the window
    ``[k, k + delta]`` of the reference ring, ``k = ref_meta[RM_CONSUMED]`` (controller
    state as ``controller.allocate_arena`` lays it out); ``lv[:2]`` = the actuator and
    reservoir commands to write (kPa); the cycle's telemetry ``row`` filled (its compute
    time is left for the loop). Returns one of the codes above.

    Runs with the GIL held: the bridge thread puts reference chunks into the same ring.
    """
    angle, p_out = readings[R_ANGLE], readings[R_P_OUT]
    window = lv[LV_WINDOW:]
    k_ref = ref_meta[RM_CONSUMED]
    code = _decide(checks, int(lv[LV_STATE]), lv[LV_USES_PRESSURE] != 0.0, angle, p_out,
                   ref_values, ref_index, ref_meta[RM_END], k_ref, lv, window,
                   lv[LV_WEIGHT_LIMIT], arena, ints)
    if code == STEPPED or code == DIVERGED:
        k_ref += 1
    fst = _view1(arena, ints, A_FST)
    cnt = ints[:N_CNT]
    row[T_CYCLE] = lv[LV_CYCLE]
    row[T_T] = lv[LV_T_S]
    row[T_REF_INDEX] = k_ref
    row[T_REF] = window[0]
    row[T_ANGLE] = angle
    row[T_UFF] = fst[S_UFF]
    row[T_UFB] = fst[S_UFB]
    row[T_CMD] = lv[LV_OUT_ACT]
    row[T_P_IN] = lv[LV_OUT_RES]
    row[T_P_OUT] = p_out
    row[T_STATE] = lv[LV_STATE]
    row[T_FAULT] = lv[LV_FAULT]
    row[T_UPDATES] = cnt[CNT_UPDATES]
    row[T_REJECTED] = cnt[CNT_REJECT_DEN] + cnt[CNT_REJECT_NONFINITE]
    row[T_TRACE] = cnt[CNT_TRACE_RESCALE] + cnt[CNT_TRACE_RESET]
    row[T_BAD] = cnt[CNT_BAD_INPUT]
    row[T_LATENESS] = lv[LV_LATENESS_US]
    row[T_COMPUTE] = math.nan
    row[T_OVERRUNS] = lv[LV_OVERRUNS]
    row[T_LEVEL] = available(ref_meta[RM_HIGHEST], k_ref)
    row[T_WALL] = lv[LV_T_WALL_S]
    row[T_RX_INDEX] = lv[LV_RX_INDEX]
    row[T_RX_WALL] = lv[LV_RX_WALL_S]
    row[T_CHANNEL] = lv[LV_CHANNEL]
    return code


@njit(cache=True, inline="always")
def _decide(checks, state, uses_pressure, angle_deg, p_out_kpa, ref_values, ref_index,
            ref_end, k_ref, lv, window, weight_limit, arena, ints) -> int:
    safe = checks[L_SAFE_KPA]
    lv[LV_OUT_ACT] = safe
    lv[LV_OUT_RES] = safe
    if state != RUNNING and state != ARMED:  # sensors are checked whenever the actuator
        return IDLE                          # may be pressurised
    code = sensor_check(checks, angle_deg, p_out_kpa, uses_pressure)
    if code != SENSOR_OK:
        return SENSOR_BASE + code
    if state != RUNNING:
        return IDLE
    if finished(ref_end, k_ref):
        return FINISHED
    if not _window(ref_values, ref_index, k_ref, window.shape[0], ref_end, window):
        checks[H_UNDERRUN] += 1.0
        if checks[H_UNDERRUN] > checks[L_UNDERRUN]:
            return UNDERRUN
        fst = _view1(arena, ints, A_FST)
        lv[LV_OUT_ACT] = fst[S_UBAR]
        if uses_pressure:
            lv[LV_OUT_RES] = fst[S_PIN]
        return HOLD
    checks[H_UNDERRUN] = 0.0
    u = arena_step(arena, ints, window, angle_deg, p_out_kpa)
    fst = _view1(arena, ints, A_FST)
    lv[LV_OUT_ACT] = u
    if uses_pressure:
        lv[LV_OUT_RES] = fst[S_PIN]
    cnt = ints[:N_CNT]
    bad = cnt[CNT_REJECT_DEN] + cnt[CNT_REJECT_NONFINITE]
    if bad != lv[LV_RLS_BAD] or not max_abs(_view1(arena, ints, A_W)) <= weight_limit:
        lv[LV_RLS_BAD] = bad
        return DIVERGED
    return STEPPED
