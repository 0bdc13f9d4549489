"""One device of a rig: numbered input and output channels, each in the device's unit.

A rig (``edge/hardware/rig.py``) is made of devices: a DAQ board, a digital sensor, a
valve driver, or any whole hardware backend. A device knows nothing of the controller's
signals; the rig maps each signal to a device and a channel and scales it. The rig calls,
on the loop's thread:

* ``open(inputs, outputs)`` once (``Hardware.configure``): open the device, check that
  every mapped channel exists, allocate ``raw_in`` (one value per mapped input, in the
  order given) and ``raw_out`` (one per mapped output);
* ``read()`` each cycle: fill ``raw_in`` in the device's unit (V, deg, kPa), without
  allocating; ``write()``: send ``raw_out``;
* ``close()`` at the end (the rig has vented before).

Every failure raises ``HardwareError`` whose message names the device
(``hardware.rig.devices.<name>``), the channel and the reason; the rig then vents the
outputs of every device.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np
from numba import njit

from prc_control.edge.hardware.base import R_ANGLE, R_P_ACT, R_P_IN, R_P_OUT, HardwareError

#: A rig's signals: each input's slot of the readings, each output's index.
INPUTS = {"angle": R_ANGLE, "p_out": R_P_OUT, "p_act": R_P_ACT, "p_in": R_P_IN}
OUTPUTS = {"actuator": 0, "reservoir": 1}


def spec(kind: type, default: Any, lo: float | None = None, hi: float | None = None,
         choices: tuple | None = None, doc: str = "") -> tuple:
    """One key of a device's table, as ``edge/runtime/config.py``'s ``Key`` takes it."""
    return (kind, default, lo, hi, choices, doc)


@njit(cache=True, nogil=True)
def pick_channels(src: np.ndarray, channels: np.ndarray, out: np.ndarray) -> None:
    """``out[j] = src[channels[j]]`` (any float dtype in, float64 out; no allocation)."""
    for j in range(out.shape[0]):
        out[j] = src[channels[j]]


def close_devices(opened: list) -> None:
    """Close every opened device, last opened first, each whatever another raised; then
    forget them (a rig's close, for one channel or shared by several)."""
    for dev in reversed(opened):
        try:
            dev.close()
        except HardwareError:
            pass
    opened.clear()


class Device(ABC):
    """Base class of a rig's device (see the module docstring).

    Attributes
    ----------
    name : str
        The device's name in ``hardware.rig.devices``.
    where : str
        ``hardware.rig.devices.<name>``: the prefix of every message.
    raw_in, raw_out : (n,) float64
        The mapped inputs and outputs, device unit, in the order ``open`` got them.
    """

    backend: ClassVar[str] = "device"
    #: A device that feeds the others (a loopback plant): read first, and in inner ticks.
    FEEDS: ClassVar[bool] = False
    IN_UNIT: ClassVar[str] = "V"
    OUT_UNIT: ClassVar[str] = "V"

    def __init__(self, name: str, cfg: dict) -> None:
        self.name = name
        self.cfg = cfg
        self.where = f"hardware.rig.devices.{name}"
        self.inputs: tuple[int, ...] = ()
        self.outputs: tuple[int, ...] = ()
        self.raw_in = np.zeros(0)
        self.raw_out = np.zeros(0)

    @classmethod
    def schema(cls) -> dict[str, tuple]:
        """The keys of the device's table besides ``backend``: ``{key: spec(...)}``."""
        return {}

    @classmethod
    def check_config(cls, section: dict, where: str) -> list[str]:
        """Problems between the keys of the (type-checked) table, each naming its key."""
        return []

    def open(self, inputs: list[int], outputs: list[int]) -> None:
        """Open the device for these input and output channels."""
        self.inputs, self.outputs = tuple(inputs), tuple(outputs)
        self.raw_in = np.full(len(inputs), np.nan)
        self.raw_out = np.zeros(len(outputs))
        self._open()

    def error(self, channel: int | None, output: bool, reason: str) -> HardwareError:
        """A ``HardwareError`` naming this device and channel."""
        what = "" if channel is None else f" {'output' if output else 'input'} {channel}"
        return HardwareError(f"{self.where} ({self.backend}){what}: {reason}")

    def describe(self) -> list[str]:
        """Lines for ``prc-edge probe``: what the device is and its channels."""
        return [f"{self.where}: {self.backend}, inputs {list(self.inputs)} "
                f"({self.IN_UNIT}), outputs {list(self.outputs)} ({self.OUT_UNIT})"]

    def channel_id(self, channel: int, output: bool) -> str:
        """What a channel is, as a calibration file records it."""
        return f"{self.backend} {self.name} {'out' if output else 'in'}{channel}"

    def read_pressures(self) -> None:
        """Fill ``raw_in`` for the inner pressure loop (default: ``read``)."""
        self.read()

    def advance(self) -> None:
        """After each cycle and inner tick, off the sensor-to-valve path: nothing."""
        return None

    @abstractmethod
    def _open(self) -> None:
        """Open the device and check ``inputs`` and ``outputs``."""

    @abstractmethod
    def read(self) -> None:
        """Fill ``raw_in``."""

    @abstractmethod
    def write(self) -> None:
        """Send ``raw_out``."""

    def close(self) -> None:
        """Release the device (default: nothing)."""
        return None
