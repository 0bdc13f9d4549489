"""The PI pressure law of a flow-control valve, in volts, with anti-windup.

One statement of the law for the two places it runs: the edge's output stage
(``edge/hardware/pressure_loop.py``, the code a board runs) and the simulated rig's own
loop in regulator mode (``edge/plants/actuator.py``).
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, nogil=True, inline="always")
def pi_volts(err_kpa: float, integ_v: float, kp: float, ki: float, dt_s: float,
             v_neutral: float, v_min: float, v_max: float) -> tuple[float, float]:
    """``u = V_neutral + Kp e + Ki int(e) dt`` clipped to ``[v_min, v_max]``.

    Returns ``(u_v, integral_v)``: the valve voltage and the integral term to keep.
    Conditional integration (anti-windup): at a limit the integral moves only in the
    direction that leaves it.
    """
    integ = integ_v + ki * err_kpa * dt_s
    u_v = v_neutral + kp * err_kpa + integ
    if u_v > v_max:
        return v_max, (integ if err_kpa < 0.0 else integ_v)
    if u_v < v_min:
        return v_min, (integ if err_kpa > 0.0 else integ_v)
    return u_v, integ
