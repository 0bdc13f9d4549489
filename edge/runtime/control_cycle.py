"""The compiled middle of a cycle: supervise the reading, fetch the reference, step.

``ControlLoop.cycle()`` is read -> ``control_cycle`` -> write. Everything between the
sensor read and the valve write that runs every period, and the telemetry row, is one
compiled call here, so
that the common cycle costs one dispatch instead of some hundred interpreted operations
(which also find cold caches after each sleep: a 5 ms sleep made the interpreted cycle
take 3-4x its back-to-back time on this VM). The rare outcomes (a fault, the end of the
reference, a diverged readout) come back as a code for the loop to handle in Python, where
the messages are written; the numbers they need are already in the state arrays.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from prc_control.edge.control.kernel import (
    A_FST,
    A_W,
    N_CNT,
    S_PIN,
    S_UBAR,
    S_UFB,
    S_UFF,
    _view1,
    arena_step,
)
from prc_control.edge.control.rls import CNT_REJECT_DEN, CNT_REJECT_NONFINITE
from prc_control.edge.hardware.base import R_ANGLE, R_P_OUT
from prc_control.edge.runtime.reference_buffer import _window, available, finished
from prc_control.edge.runtime.supervisor import (
    L_SAFE_KPA,
    L_UNDERRUN,
    SENSOR_OK,
    T_UNDERRUN,
    State,
    sensor_check,
)
from prc_control.edge.runtime.telemetry import fill_row

# control_cycle results (a sensor_check BAD_* code is returned as SENSOR_BASE + code).
IDLE = 0        # not RUNNING: outputs safe
STEPPED = 1     # the controller stepped: out = [u_kpa, p_in_kpa]
HOLD = 2        # reference sample missing, within the timeout: last commands held
FINISHED = 3    # past the end of a finite reference
UNDERRUN = 4    # reference missing for longer than the timeout
DIVERGED = 5    # stepped (out set), but the readout is non-finite, too large or an update rejected
SENSOR_BASE = 16

# lv (float64), the loop's own values: the outputs to write, what the divergence check
# carries between cycles, then the reference window [y^d_k .. y^d_{k+delta}].
LV_OUT_ACT, LV_OUT_RES, LV_RLS_BAD, LV_WINDOW = 0, 1, 2, 3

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
def control_cycle(checks, state, fault, uses_pressure, readings, ref_values, ref_index,
                  ref_end, ref_highest, k_ref, lv, weight_limit, arena, ints, row, cycle,
                  t_s, lateness_us, overruns, t_wall_s, rx_index, rx_wall_s) -> int:
    """Sensor checks (ARMED, RUNNING), then, RUNNING, one controller step on the window
    ``[k_ref, k_ref + delta]`` of the reference ring (controller state as
    ``controller.allocate_arena`` lays it out); ``lv[:2]`` = the actuator and reservoir
    commands to write (kPa); the cycle's telemetry ``row`` filled (its compute time is
    left for the loop). Returns one of the codes above.

    Runs with the GIL held: the bridge thread puts reference chunks into the same ring.
    """
    angle, p_out = readings[R_ANGLE], readings[R_P_OUT]
    window = lv[LV_WINDOW:]
    code = _decide(checks, state, uses_pressure, angle, p_out, ref_values, ref_index, ref_end,
                   k_ref, lv, window, weight_limit, arena, ints)
    if code == STEPPED or code == DIVERGED:
        k_ref += 1
    level = available(ref_highest, k_ref)
    fst = _view1(arena, ints, A_FST)
    fill_row(row, cycle, t_s, k_ref, window[0], angle, fst[S_UFF], fst[S_UFB],
             lv[LV_OUT_ACT], lv[LV_OUT_RES], p_out, state, fault, ints[:N_CNT], lateness_us,
             math.nan, overruns, level, t_wall_s, rx_index, rx_wall_s)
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
        checks[T_UNDERRUN] += 1.0
        if checks[T_UNDERRUN] > checks[L_UNDERRUN]:
            return UNDERRUN
        fst = _view1(arena, ints, A_FST)
        lv[LV_OUT_ACT] = fst[S_UBAR]
        if uses_pressure:
            lv[LV_OUT_RES] = fst[S_PIN]
        return HOLD
    checks[T_UNDERRUN] = 0.0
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
