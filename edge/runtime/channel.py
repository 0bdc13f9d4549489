"""One actuator channel of the loop: sense, decide, actuate.

``ControlLoop.cycle`` runs each phase for every channel before the next phase starts:
every channel is read, then every channel's supervisor and controller run (one compiled
``control_cycle`` call each), then a fault spreads to its group (``body.Body.couple``),
then every channel is written. A fault on one finger thus vents the whole hand in the
cycle it was seen. Nothing here allocates: each channel's values live in its own named
array (``control_cycle.LV_*``) and its telemetry row is a view of the ring.
"""

from __future__ import annotations

import numpy as np

from prc_control.edge.control.controller import Controller
from prc_control.edge.hardware.base import R_ANGLE, R_P_OUT, Hardware, HardwareError
from prc_control.edge.runtime.channels import DEFAULT_GROUP, DEFAULT_NAME
from prc_control.edge.runtime.control_cycle import (
    DIVERGED,
    FINISHED,
    HOLD,
    LV_CHANNEL,
    LV_CYCLE,
    LV_FAULT,
    LV_LATENESS_US,
    LV_OUT_ACT,
    LV_OUT_RES,
    LV_OVERRUNS,
    LV_RLS_BAD,
    LV_RX_INDEX,
    LV_RX_WALL_S,
    LV_STATE,
    LV_T_S,
    LV_T_WALL_S,
    LV_USES_PRESSURE,
    LV_WEIGHT_LIMIT,
    LV_WINDOW,
    SENSOR_BASE,
    STEPPED,
    UNDERRUN,
    control_cycle,
    max_abs,
)
from prc_control.edge.runtime.reference_buffer import ReferenceBuffer
from prc_control.edge.runtime.supervisor import L_SAFE_KPA, Fault, State, Supervisor
from prc_control.edge.runtime.telemetry import F
from prc_control.shared import methods as M

F_STATE, F_FAULT, F_CMD, F_P_IN = F["state"], F["fault"], F["command_kpa"], F["p_in_cmd_kpa"]


class Channel:
    """An actuator, its reservoir and what drives them.

    Parameters
    ----------
    cfg : dict
        The edge configuration as this channel sees it (``channels.ChannelSpec.cfg``).
    hardware, make_controller, supervisor, reference
        This channel's hardware, controller factory, supervisor and reference buffer.
    name, index, group : str, int, str
        Its name, its place in the loop (the telemetry's ``channel`` column) and its group.
    """

    def __init__(self, cfg: dict, hardware: Hardware, make_controller,
                 supervisor: Supervisor, reference: ReferenceBuffer,
                 name: str = DEFAULT_NAME, index: int = 0, group: str = DEFAULT_GROUP) -> None:
        self.cfg = cfg
        self.name, self.index, self.group = name, index, group
        self.hw = hardware
        self.make_controller = make_controller
        self.sup = supervisor
        self.ref = reference
        self.source = None  # optional local reference source with fill()
        self.period_s = 1.0 / cfg["loop"]["rate_hz"]
        self.rls_policy = cfg["supervisor"]["rls_policy"]
        self.lv = np.zeros(LV_WINDOW + cfg["controller"]["lookahead"] + 1)
        self.lv[LV_CHANNEL] = index
        self.weight_limit = float(cfg["supervisor"]["rls_weight_limit"])
        self.out = self.lv[LV_OUT_ACT:LV_OUT_RES + 1]  # [actuator, reservoir] kPa
        self.window = self.lv[LV_WINDOW:]
        self.ctrl = make_controller()
        self.k_ref = 0
        self.rls_resets = 0
        self.completed_runs = 0
        self.ref_rx_index = -1.0
        self.ref_rx_wall_s = float("nan")
        # What one cycle carries between its phases.
        self.readings = hardware.readings
        self.was = State.VENTED
        self.code = 0
        self.row: np.ndarray | None = None

    weight_limit = property(lambda self: float(self.lv[LV_WEIGHT_LIMIT]),
                            lambda self, v: self.lv.__setitem__(LV_WEIGHT_LIMIT, v),
                            doc="largest |w| before the readout counts as diverged")
    ref_rx_index = property(lambda self: float(self.lv[LV_RX_INDEX]),
                            lambda self, v: self.lv.__setitem__(LV_RX_INDEX, v),
                            doc="start index of the last reference chunk received")
    ref_rx_wall_s = property(lambda self: float(self.lv[LV_RX_WALL_S]),
                             lambda self, v: self.lv.__setitem__(LV_RX_WALL_S, v),
                             doc="CLOCK_MONOTONIC time the bridge received it")

    @property
    def ctrl(self) -> Controller:
        """The controller this channel steps (replace it only between cycles)."""
        return self._ctrl

    @ctrl.setter
    def ctrl(self, controller: Controller) -> None:
        self._ctrl = controller
        self.uses_pressure = M.get(controller.config.method).physical
        self.lv[LV_USES_PRESSURE] = 1.0 if self.uses_pressure else 0.0
        self.lv[LV_RLS_BAD] = 0.0  # the divergence check counts this readout's rejections

    def arm_with(self, controller: Controller) -> None:
        """A fresh run's controller and an empty reference buffer (state already ARMED)."""
        self.ctrl = controller
        self.ref.clear()
        self.k_ref = 0
        if self.source is not None:
            self.source.next = 0
            # Filled now, between cycles: the first cycle would otherwise fill half the
            # buffer for every channel at once and overrun its period.
            self.source.fill(self.ref, 0)

    # ---- the phases of a cycle -------------------------------------------------------
    def sense(self, cycle: int) -> None:
        """Read the sensors; the local source tops the reference buffer up."""
        sup = self.sup
        sup.cycle = cycle
        self.was = sup.state
        try:
            self.readings = self.hw.read()
        except HardwareError as exc:
            sup.trip(Fault.HARDWARE, str(exc))
            self.readings = self.hw.readings
        if self.source is not None:
            self.source.fill(self.ref, self.k_ref)
        self.ref.consumed = self.k_ref

    def decide(self, cycle: int, t_s: float, lateness_us: float, overruns: int,
               t_wall_s: float, row: np.ndarray) -> str | None:
        """Checks and one controller step into ``self.out`` and ``row``; an event's
        text for the loop to note when something ended or tripped."""
        sup, lv = self.sup, self.lv
        lv[LV_STATE] = sup.state
        lv[LV_FAULT] = sup.fault
        lv[LV_CYCLE] = cycle
        lv[LV_T_S] = t_s
        lv[LV_LATENESS_US] = lateness_us
        lv[LV_OVERRUNS] = overruns
        lv[LV_T_WALL_S] = t_wall_s
        ref, ctrl = self.ref, self._ctrl
        code = control_cycle(sup.checks, lv, ref.meta, self.readings, ref.values, ref.index,
                             ctrl.arena, ctrl.ints, row)
        self.code, self.row = code, row
        if code == STEPPED:
            self.k_ref += 1
        elif code > HOLD:
            return self._exception(code)
        return None

    def actuate(self) -> str | None:
        """Write the outputs (the vent value unless RUNNING); the row follows a state
        change. Returns the fault's event text when the channel faulted this cycle."""
        sup, out, row = self.sup, self.out, self.row
        running = sup.state == State.RUNNING
        if not running:
            out[0] = out[1] = sup.checks[L_SAFE_KPA]
        try:
            self.hw.write(out[0], out[1], not running)
        except HardwareError as exc:
            sup.trip(Fault.HARDWARE, str(exc))
            try:
                self.hw.safe_state()
            except HardwareError:
                pass
        if sup.state != self.was or self.code > HOLD:  # the row has what the kernel saw
            row[F_STATE], row[F_FAULT] = sup.state, sup.fault
            row[F_CMD], row[F_P_IN] = out[0], out[1]
            if sup.state == State.FAULT and self.was != State.FAULT:
                return f"FAULT {sup.fault.name}: {sup.fault_detail}; outputs vented"
        return None

    def _exception(self, code: int) -> str | None:
        """The rare outcomes of ``control_cycle``: latch, stop or reset, with a message."""
        sup, ctrl, r = self.sup, self._ctrl, self.readings
        if code >= SENSOR_BASE:
            sup.trip_sensor(code - SENSOR_BASE, r[R_ANGLE], r[R_P_OUT])
        elif code == FINISHED:
            sup.stop()
            self.completed_runs += 1
            return f"reference finished after {self.k_ref} samples; outputs vented"
        elif code == UNDERRUN:
            sup.trip_underrun()
        elif code == DIVERGED:
            self.k_ref += 1
            if self.rls_policy == "reset":
                ctrl.reset_readout()
                self.rls_resets += 1
                return "RLS diverged: readout reset (policy reset)"
            bad = int(self.lv[LV_RLS_BAD])
            sup.trip(Fault.RLS_DIVERGED, f"RLS diverged: {bad} rejected updates, "
                                         f"max |w| {max_abs(ctrl.arrays['w']):.3g}")
        return None
