"""Hardware lifecycle interface, after ros2_control's hardware components.

States: ``UNCONFIGURED -> configure() -> INACTIVE -> activate() -> ACTIVE``, back with
``deactivate()``, and ``close()`` to ``FINALIZED`` from anywhere. Sensors can be read when
INACTIVE or ACTIVE; outputs are driven only when ACTIVE: ``write()`` in any other state is
refused and counted, never passed to the device. ``safe_state()`` (vent) is allowed in every
state where the device is open, because venting must always be possible.

One cycle is ``read() -> controller -> write()`` on the loop's thread. ``read()`` fills the
preallocated ``readings`` array (indices ``R_*``) and returns it.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from enum import IntEnum

import numpy as np

R_ANGLE, R_P_OUT, R_P_ACT, R_P_IN = 0, 1, 2, 3
N_READINGS = 4


class HardwareError(RuntimeError):
    """A device could not be opened, read or written; the message says which and why."""


class Lifecycle(IntEnum):
    UNCONFIGURED = 0
    INACTIVE = 1
    ACTIVE = 2
    FINALIZED = 3


class Hardware(ABC):
    """Base class; backends implement the ``_configure``, ``_read``, ``_write``, ``_close`` hooks.

    Attributes
    ----------
    readings : (4,) float64
        ``[angle_deg, p_out_kpa, p_act_kpa, p_in_kpa]`` of the last ``read()`` (NaN where a
        backend has no such sensor).
    refused_writes : int
        ``write()`` calls refused because the hardware was not ACTIVE.
    safe_kpa : float
        The command that vents both valves.
    """

    name = "base"

    def __init__(self, safe_kpa: float = 0.0) -> None:
        self.state = Lifecycle.UNCONFIGURED
        self.readings = np.full(N_READINGS, math.nan)
        self.refused_writes = 0
        self.safe_kpa = float(safe_kpa)
        self.last_command_kpa = np.full(2, math.nan)  # [actuator, reservoir] actually written

    # ---- lifecycle -------------------------------------------------------------------
    def configure(self) -> None:
        """Open the device; sensors become readable. UNCONFIGURED -> INACTIVE."""
        self._expect(Lifecycle.UNCONFIGURED, "configure")
        self._configure()
        self.state = Lifecycle.INACTIVE

    def activate(self) -> None:
        """Allow outputs, starting from the safe value. INACTIVE -> ACTIVE."""
        self._expect(Lifecycle.INACTIVE, "activate")
        self._write(self.safe_kpa, self.safe_kpa)
        self.last_command_kpa[:] = self.safe_kpa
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
        """Read every sensor into ``readings`` and return it."""
        if self.state not in (Lifecycle.INACTIVE, Lifecycle.ACTIVE):
            raise HardwareError(f"{self.name}: read() while {self.state.name}")
        self._read(self.readings)
        return self.readings

    def write(self, actuator_kpa: float, reservoir_kpa: float) -> bool:
        """Drive both valves; refused (False, counted) unless ACTIVE."""
        if self.state != Lifecycle.ACTIVE:
            self.refused_writes += 1
            return False
        self._write(actuator_kpa, reservoir_kpa)
        self.last_command_kpa[0] = actuator_kpa
        self.last_command_kpa[1] = reservoir_kpa
        return True

    def safe_state(self) -> None:
        """Vent both valves now, whatever the lifecycle state (device must be open)."""
        if self.state not in (Lifecycle.INACTIVE, Lifecycle.ACTIVE):
            raise HardwareError(f"{self.name}: safe_state() while {self.state.name}")
        self._write(self.safe_kpa, self.safe_kpa)
        self.last_command_kpa[:] = self.safe_kpa

    def advance(self) -> None:
        """Called by the loop after each cycle, off the sensor-to-valve path: a simulated
        backend integrates its plant's coming period here; hardware has nothing to do."""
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
        """Open the device and check every channel."""

    @abstractmethod
    def _read(self, out: np.ndarray) -> None:
        """Fill ``out`` (indices ``R_*``) with the current sensor values."""

    @abstractmethod
    def _write(self, actuator_kpa: float, reservoir_kpa: float) -> None:
        """Drive both valves with these set-points (kPa)."""

    def _close(self) -> None:
        """Release the device (default: nothing to release)."""
        return None
