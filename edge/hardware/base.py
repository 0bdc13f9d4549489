"""Hardware lifecycle interface, after ros2_control's hardware components.

States: ``UNCONFIGURED -> configure() -> INACTIVE -> activate() -> ACTIVE``, back with
``deactivate()``, and ``close()`` to ``FINALIZED`` from anywhere. Sensors can be read when
INACTIVE or ACTIVE; outputs are driven only when ACTIVE: ``write()`` in any other state is
refused and counted, never passed to the device. ``safe_state()`` (vent) is allowed in every
state where the device is open, because venting must always be possible.

One cycle is ``read() -> controller -> write()`` on the loop's thread. ``read()`` fills the
preallocated ``readings`` array (indices ``R_*``) and returns it.

Outputs: each valve is a pressure regulator (``_write`` gets its set-point, kPa) or a flow
valve (``_write`` gets volts from the edge's PI loop, :mod:`edge.hardware.pressure_loop`),
configured per output. With a flow valve the loop also calls ``inner_tick()``
``rate_multiple - 1`` times between two periods: chamber pressures in
(``_read_pressures``), PI, volts out. A sensor calibration (``set_calibration``) corrects
every reading before anyone sees it.

Plug-ins: a backend of another package registers its class in the entry-point group
``prc_control.hardware`` (see docs/hardware.md); ``CONFIG_SCHEMA`` and ``check_config``
validate its section ``hardware.<name>`` when the configuration is loaded, and
``from_config`` builds it.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from enum import IntEnum
from typing import Any, ClassVar

import numpy as np
from numba import njit

from prc_control.edge.hardware.pressure_loop import OutputStage, stage_tick

R_ANGLE, R_P_OUT, R_P_ACT, R_P_IN = 0, 1, 2, 3
N_READINGS = 4


class HardwareError(RuntimeError):
    """A device could not be opened, read or written; the message says which and why."""


class Lifecycle(IntEnum):
    UNCONFIGURED = 0
    INACTIVE = 1
    ACTIVE = 2
    FINALIZED = 3


@njit(cache=True, nogil=True)
def apply_calibration(coef: np.ndarray, values: np.ndarray, index: np.ndarray) -> None:
    """``values[j] = coef[index[j], 0] * values[j] + coef[index[j], 1]`` for each j."""
    for j in range(values.shape[0]):
        i = index[j]
        values[j] = coef[i, 0] * values[j] + coef[i, 1]


ALL_READINGS = np.arange(N_READINGS)
PRESSURES = np.array([R_P_ACT, R_P_IN])  # what the inner loop reads, in this order


class Hardware(ABC):
    """Base class; backends implement the ``_configure``, ``_read``, ``_write``, ``_close`` hooks.

    Attributes
    ----------
    readings : (4,) float64
        ``[angle_deg, p_out_kpa, p_act_kpa, p_in_kpa]`` of the last ``read()`` (NaN where a
        backend has no such sensor), calibrated.
    refused_writes : int
        ``write()`` calls refused because the hardware was not ACTIVE.
    safe_kpa : float
        The set-point that vents a pressure regulator.
    stage : OutputStage
        Each output's mode and the flow valves' PI state (``set_output_stage``).
    last_command_kpa : (2,) float64
        The set-points last written ``[actuator, reservoir]``, kPa.
    output_values : (2,) float64
        What ``_write`` last got per output: kPa (regulator) or V (flow valve).
    pressure_sensors : (bool, bool)
        Whether the backend reads the actuator chamber's and the active PAM's pressure
        (``R_P_ACT``, ``R_P_IN``); a flow valve needs its chamber's. Set by ``_configure``.
    """

    name = "base"
    #: Plug-ins: ``{key: prc_control.edge.runtime.config.Key}`` of the section ``hardware.<name>``.
    CONFIG_SCHEMA: ClassVar[dict[str, Any]] = {}
    #: The output modes the backend's ``_write`` understands.
    OUTPUT_MODES: ClassVar[tuple[str, ...]] = ("regulator", "flow_valve")

    def __init__(self, safe_kpa: float = 0.0) -> None:
        self.state = Lifecycle.UNCONFIGURED
        self.readings = np.full(N_READINGS, math.nan)
        self.refused_writes = 0
        self.safe_kpa = float(safe_kpa)
        self.last_command_kpa = np.full(2, math.nan)  # [actuator, reservoir] actually written
        self.output_values = np.full(2, math.nan)
        self.pressure_sensors = (False, False)
        self.stage = OutputStage()
        self.calibration = None
        self._cal = np.array([[1.0, 0.0]] * N_READINGS)
        self._has_cal = False
        self._pm = np.full(2, math.nan)  # chamber pressures of the inner tick, kPa
        self._scratch_readings = np.full(N_READINGS, math.nan)

    # ---- plug-in protocol ------------------------------------------------------------
    @classmethod
    def check_config(cls, section: dict) -> list[str]:
        """Problems between the keys of this backend's (type-checked) section, each
        naming ``hardware.<name>.<key>``; default: none."""
        return []

    @classmethod
    def from_config(cls, cfg: dict, period_s: float) -> Hardware:
        """Build the backend from the whole validated configuration (not yet configured);
        default: ``cls(cfg["hardware"][cls.name], safe_kpa=...)``."""
        return cls(cfg["hardware"][cls.name], safe_kpa=cfg["supervisor"]["safe_pressure_kpa"])

    # ---- set-up before configure() ---------------------------------------------------
    def set_output_stage(self, stage: OutputStage) -> None:
        """Choose each output's mode (and the flow valves' PI) before ``configure()``."""
        self._expect(Lifecycle.UNCONFIGURED, "set_output_stage")
        for name, out in zip(("actuator", "reservoir"), stage.outputs, strict=True):
            if out.mode not in self.OUTPUT_MODES:
                raise HardwareError(f"hardware.outputs.{name}.mode: {out.mode}: the "
                                    f"{self.name} backend drives "
                                    f"{' and '.join(self.OUTPUT_MODES)} outputs only")
        self.stage = stage

    def set_calibration(self, calibration) -> None:
        """Correct every reading with ``calibration`` (``edge.hardware.calibration``)."""
        self.calibration = calibration
        calibration.coefficients(self._cal)
        self._has_cal = True

    def sensor_ids(self) -> dict[str, str]:
        """What each sensor is on this rig (``angle``, ``p_out``, ``p_act``, ``p_in``), as a
        calibration file records it; default: the backend's name (override with the
        channel each is wired to)."""
        return {key: f"{self.name} {key}" for key in ("angle", "p_out", "p_act", "p_in")}

    def reference_angle_deg(self) -> float:
        """The true bend angle by an instrument of the backend's own, for a two-point
        calibration (the simulated backend's noise-free angle); NaN on hardware, where the
        operator reads a protractor."""
        return math.nan

    @property
    def inner_ticks(self) -> int:
        """Inner PI updates per control period (1: none between periods)."""
        return self.stage.multiple

    # ---- lifecycle -------------------------------------------------------------------
    def configure(self) -> None:
        """Open the device; sensors become readable. UNCONFIGURED -> INACTIVE."""
        self._expect(Lifecycle.UNCONFIGURED, "configure")
        self._configure()
        missing = [i for i in range(2) if self.stage.flow[i] and not self.pressure_sensors[i]]
        if missing:
            try:
                self._close()
            finally:
                self.state = Lifecycle.FINALIZED
            what = ("the actuator chamber's", "the reservoir active PAM's")
            out = ("actuator", "reservoir")
            raise HardwareError("; ".join(
                f"hardware.outputs.{out[i]}.mode = flow_valve needs {what[i]} pressure "
                f"sensor, and the {self.name} backend reads none (see docs/hardware.md)"
                for i in missing))
        self.state = Lifecycle.INACTIVE

    def activate(self) -> None:
        """Allow outputs, starting from the safe value. INACTIVE -> ACTIVE."""
        self._expect(Lifecycle.INACTIVE, "activate")
        self._vent()
        self.state = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        """Vent and stop driving outputs. ACTIVE -> INACTIVE."""
        self._expect(Lifecycle.ACTIVE, "deactivate")
        self.safe_state()
        self.state = Lifecycle.INACTIVE

    def close(self) -> None:
        """Vent (if the device is open) and release it. Any state -> FINALIZED."""
        if self.state in (Lifecycle.INACTIVE, Lifecycle.ACTIVE):
            try:
                self.safe_state()
            finally:
                self._close()
        self.state = Lifecycle.FINALIZED

    # ---- cycle -----------------------------------------------------------------------
    def read(self) -> np.ndarray:
        """Read every sensor into ``readings`` (calibrated) and return it."""
        if self.state not in (Lifecycle.INACTIVE, Lifecycle.ACTIVE):
            raise HardwareError(f"{self.name}: read() while {self.state.name}")
        self._read(self.readings)
        if self._has_cal:
            apply_calibration(self._cal, self.readings, ALL_READINGS)
        return self.readings

    def write(self, actuator_kpa: float, reservoir_kpa: float, safe: bool = False) -> bool:
        """Drive both valves toward these set-points (kPa); refused (False, counted) unless
        ACTIVE. ``safe``: the loop is not running a controller, the set-points are the
        vent value and flow valves get their vent voltage."""
        if self.state != Lifecycle.ACTIVE:
            self.refused_writes += 1
            return False
        self.last_command_kpa[0] = actuator_kpa
        self.last_command_kpa[1] = reservoir_kpa
        if not self.stage.any_flow:
            self._write(actuator_kpa, reservoir_kpa)
            self.output_values[0] = actuator_kpa
            self.output_values[1] = reservoir_kpa
            return True
        self.stage.set(actuator_kpa, reservoir_kpa, safe)
        self._pm[0] = self.readings[R_P_ACT]  # the period's read: the same instant
        self._pm[1] = self.readings[R_P_IN]
        self._drive()
        return True

    def inner_tick(self) -> None:
        """One PI update between two periods: chamber pressures in, valve voltages out
        (flow valves only; nothing unless ACTIVE)."""
        if self.state != Lifecycle.ACTIVE or not self.stage.any_flow:
            return
        self._read_pressures(self._pm)
        if self._has_cal:
            apply_calibration(self._cal, self._pm, PRESSURES)
        self._drive()

    def skip_tick(self) -> None:
        """The loop missed an inner tick: the outputs hold over its interval (a simulated
        backend integrates it; hardware has nothing to do)."""
        return None

    def _drive(self) -> None:
        out = self.output_values
        stage_tick(self.stage.prm, self.stage.st, self._pm, out)
        self._write(out[0], out[1])

    def safe_state(self) -> None:
        """Vent both valves now, whatever the lifecycle state (device must be open)."""
        if self.state not in (Lifecycle.INACTIVE, Lifecycle.ACTIVE):
            raise HardwareError(f"{self.name}: safe_state() while {self.state.name}")
        self._vent()

    def _vent(self) -> None:
        self.stage.set(self.safe_kpa, self.safe_kpa, True)
        self.stage.vent_values(self.safe_kpa, self.output_values)
        self._write(self.output_values[0], self.output_values[1])
        self.last_command_kpa[:] = self.safe_kpa

    def advance(self) -> None:
        """Called by the loop after each cycle and each inner tick, off the sensor-to-valve
        path: a simulated backend integrates its plant up to the next tick here; hardware
        has nothing to do."""
        return None

    def prewarm(self) -> None:
        """Exercise the read path on scratch state (no device access); default: nothing."""
        return None

    def _expect(self, state: Lifecycle, action: str) -> None:
        if self.state != state:
            raise HardwareError(f"{self.name}: {action}() needs {state.name}, "
                                f"hardware is {self.state.name}")

    # ---- backend hooks ---------------------------------------------------------------
    @abstractmethod
    def _configure(self) -> None:
        """Open the device and check every channel; set ``pressure_sensors``."""

    @abstractmethod
    def _read(self, out: np.ndarray) -> None:
        """Fill ``out`` (indices ``R_*``) with the current sensor values."""

    @abstractmethod
    def _write(self, actuator: float, reservoir: float) -> None:
        """Drive both valves: each value in its output's unit (``stage.flow[i]``): a
        regulator's set-point in kPa, a flow valve's voltage in V."""

    def _read_pressures(self, out: np.ndarray) -> None:
        """Fill ``out`` with ``[p_act_kpa, p_in_kpa]`` now, for the inner loop; default: a
        whole ``_read`` (override with something cheaper when the device allows)."""
        self._read(self._scratch_readings)
        out[0] = self._scratch_readings[R_P_ACT]
        out[1] = self._scratch_readings[R_P_IN]

    def _close(self) -> None:
        """Release the device (default: nothing to release)."""
        return None
