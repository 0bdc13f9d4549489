"""Safety supervisor: explicit states, latched faults, plausibility checks.

States and transitions (anything else is refused with a reason)::

    VENTED --arm--> ARMED --start--> RUNNING --stop--> ARMED --disarm--> VENTED
      any --fault--> FAULT (latched, vented) --reset--> VENTED (explicit only)

Outputs are driven only in RUNNING; in every other state the loop writes the safe (vented)
command. A fault vents in the same cycle it is detected, keeps its cause and the cycle it
happened in, and is cleared only by an explicit ``reset()``: there is no automatic re-arm.
"""

from __future__ import annotations

import math
from enum import IntEnum

from edge.hardware.base import R_ANGLE, R_P_OUT


class State(IntEnum):
    VENTED = 0
    ARMED = 1
    RUNNING = 2
    FAULT = 3


class Fault(IntEnum):
    NONE = 0
    SENSOR_NONFINITE = 1
    SENSOR_RANGE = 2
    SENSOR_STUCK = 3
    REFERENCE_UNDERRUN = 4
    RLS_DIVERGED = 5
    OVERRUNS = 6
    HARDWARE = 7


class Supervisor:
    """Per-cycle checks and the state machine.

    Parameters
    ----------
    cfg : dict
        The ``supervisor`` section of the edge configuration.
    period_s : float
        Control period (simulated time on the sim backend), for the underrun timeout.
    max_consecutive_overruns : int
        Fault after this many overrun cycles in a row (0: never).
    """

    def __init__(self, cfg: dict, period_s: float, max_consecutive_overruns: int) -> None:
        self.cfg = cfg
        self.angle_min, self.angle_max = cfg["angle_min_deg"], cfg["angle_max_deg"]
        self.p_min, self.p_max = cfg["pressure_min_kpa"], cfg["pressure_max_kpa"]
        self.stuck_limit = int(cfg["stuck_cycles"])
        self.underrun_limit = int(math.ceil(cfg["reference_timeout_s"] / period_s))
        self.max_overruns = int(max_consecutive_overruns)
        self.state = State.VENTED
        self.fault = Fault.NONE
        self.fault_detail = ""
        self.fault_cycle = -1
        self.faults_total = 0
        self.cycle = 0
        self.underrun_cycles = 0
        self._stuck = 0
        self._stuck_p = 0
        self._last_angle = math.nan
        self._last_p = math.nan

    # ---- transitions -----------------------------------------------------------------
    def arm(self) -> str | None:
        """VENTED -> ARMED; returns None, or why it was refused."""
        return self._move(State.VENTED, State.ARMED, "arm")

    def start(self) -> str | None:
        """ARMED -> RUNNING."""
        err = self._move(State.ARMED, State.RUNNING, "start")
        if err is None:
            self.underrun_cycles = 0
        return err

    def stop(self) -> str | None:
        """RUNNING -> ARMED (outputs vented)."""
        return self._move(State.RUNNING, State.ARMED, "stop")

    def disarm(self) -> str | None:
        """ARMED or RUNNING -> VENTED."""
        if self.state in (State.ARMED, State.RUNNING):
            self.state = State.VENTED
            return None
        return f"disarm: not allowed in state {self.state.name}"

    def reset(self) -> str | None:
        """FAULT -> VENTED: the only way out of a latched fault."""
        if self.state != State.FAULT:
            return f"reset: no fault latched (state {self.state.name})"
        self.state = State.VENTED
        self.fault = Fault.NONE
        self.fault_detail = ""
        self._stuck = 0
        self._stuck_p = 0
        self.underrun_cycles = 0
        return None

    def trip(self, fault: Fault, detail: str) -> None:
        """Latch a fault (the first cause is kept until reset)."""
        if self.state == State.FAULT:
            return
        self.state = State.FAULT
        self.fault = fault
        self.fault_detail = detail
        self.fault_cycle = self.cycle
        self.faults_total += 1

    def _move(self, src: State, dst: State, name: str) -> str | None:
        if self.state != src:
            return f"{name}: needs state {src.name}, state is {self.state.name}"
        self.state = dst
        return None

    @property
    def driving(self) -> bool:
        return self.state == State.RUNNING

    @property
    def watching(self) -> bool:
        """Sensor checks run while ARMED or RUNNING (the actuator may be pressurised)."""
        return self.state in (State.ARMED, State.RUNNING)

    # ---- per-cycle checks ------------------------------------------------------------
    def check_sensors(self, readings, uses_pressure: bool) -> bool:
        """Plausibility of the sensors; False (and a latched fault) when implausible."""
        angle = readings[R_ANGLE]
        p_out = readings[R_P_OUT]
        if not math.isfinite(angle):
            self.trip(Fault.SENSOR_NONFINITE, f"bend angle reads {angle}")
            return False
        if uses_pressure and not math.isfinite(p_out):
            self.trip(Fault.SENSOR_NONFINITE, f"reservoir pressure reads {p_out}")
            return False
        if not self.angle_min <= angle <= self.angle_max:
            self.trip(Fault.SENSOR_RANGE, f"bend angle {angle:.6g} deg outside "
                                          f"[{self.angle_min:g}, {self.angle_max:g}]")
            return False
        if uses_pressure and not self.p_min <= p_out <= self.p_max:
            self.trip(Fault.SENSOR_RANGE, f"reservoir pressure {p_out:.6g} kPa outside "
                                          f"[{self.p_min:g}, {self.p_max:g}]")
            return False
        if self.stuck_limit:
            self._stuck = self._stuck + 1 if angle == self._last_angle else 0
            self._stuck_p = self._stuck_p + 1 if uses_pressure and p_out == self._last_p else 0
            if self._stuck >= self.stuck_limit:
                self.trip(Fault.SENSOR_STUCK, f"bend angle unchanged for {self._stuck} "
                                              f"cycles ({angle:.6g} deg)")
                return False
            if self._stuck_p >= self.stuck_limit:
                self.trip(Fault.SENSOR_STUCK, f"reservoir pressure unchanged for "
                                              f"{self._stuck_p} cycles ({p_out:.6g} kPa)")
                return False
        self._last_angle = angle
        self._last_p = p_out
        return True

    def note_reference(self, available: bool) -> bool:
        """Count underrun cycles while RUNNING; False (fault) once past the timeout."""
        if available:
            self.underrun_cycles = 0
            return True
        self.underrun_cycles += 1
        if self.underrun_cycles > self.underrun_limit:
            self.trip(Fault.REFERENCE_UNDERRUN,
                      f"no reference samples for {self.underrun_cycles} cycles "
                      f"(timeout {self.cfg['reference_timeout_s']:g} s)")
            return False
        return True

    def note_overruns(self, consecutive: int) -> None:
        if self.max_overruns and consecutive >= self.max_overruns:
            self.trip(Fault.OVERRUNS, f"{consecutive} consecutive overrun cycles")
