"""The simulated plant behind a rig's fake devices: a fake ``libcaio.so`` and a fake I2C bus.

For tests and demos only (``backend = "loopback"`` in ``hardware.rig.devices``). The rig
runs its real device code (``contec``, ``bendlabs``); this device closes the loop
through them with the simulated plants (``SimHardware`` of ``[hardware.sim]``, in the
output modes of ``[hardware.outputs]``):

* before the Contec device reads, it puts each mapped input's voltage into the fake
  library (``FakeCaioSetAi``: the plant's pressure through the inverse of the signal's
  scaling, quantised to the board's 16 bits over its input range), and the angle into
  the Bend Labs device's bus as a data packet (the sensor's 1/64 deg);
* after the outputs are written (``advance``), it reads the voltages the Contec device
  wrote (``FakeCaioGetAo``), converts them with the outputs' scaling and drives the plant
  with them, then integrates the coming interval, as ``SimHardware.advance`` does.

The plant thus sees exactly what the board wrote, and the edge sees only what the board
and the sensor return. The fake library is the one the test suite builds from
``tests/fakes/fake_caio.c`` (``library`` must be its path: it exports the ``FakeCaio*``
functions; Contec's own library does not, and is refused).
"""

from __future__ import annotations

import ctypes
import math

import numpy as np

from prc_control.edge.hardware.base import R_ANGLE, R_P_ACT, R_P_IN, HardwareError
from prc_control.edge.hardware.bendlabs import (
    ADS_DEV_ID,
    ADS_GET_DEV_ID,
    ADS_TRANSFER_SIZE,
    encode_deg,
)
from prc_control.edge.hardware.device import INPUTS, OUTPUTS, Device, spec

STALE = bytes([0xFF] * ADS_TRANSFER_SIZE)


class LoopbackBus:
    """The Bend Labs sensor's bus, answered from the plant's angle."""

    def __init__(self) -> None:
        self.packet = STALE
        self.answer = b""
        self.stopped = False  # tests: the sensor stops updating

    def open(self, address: int) -> None:
        return None

    def write(self, data: bytes) -> None:
        if data[0] == ADS_GET_DEV_ID:
            self.answer = bytes([ADS_DEV_ID, 12, 0])

    def read(self, n: int) -> bytes:
        if self.answer:
            out, self.answer = self.answer, b""
            return out
        out = self.packet
        self.packet = STALE
        return out

    def set_angle(self, angle_deg: float) -> None:
        if not self.stopped:
            self.packet = encode_deg(angle_deg)

    def close(self) -> None:
        return None



class LoopbackDevice(Device):
    """The plant-in-the-loop device (see the module docstring); it maps no signal.

    On a rig of several actuator channels (``edge/hardware/rig_channels.py``) it holds one
    plant per channel, each built from that channel's ``[hardware.sim]`` (its own seed and
    overrides), fed by that channel's outputs on the board and feeding its inputs; each
    loopback Bend Labs sensor gets its own bus, answered from the angle of the channel that
    maps it.
    """

    backend = "loopback"
    FEEDS = True

    @classmethod
    def schema(cls) -> dict:
        """``{key: (type, default, lo, hi, choices, doc)}`` of the device's table."""
        return {"library": spec(str, "", doc="path of the fake libcaio.so (tests/fakes)")}

    def __init__(self, name: str, cfg: dict) -> None:
        super().__init__(name, cfg)
        self.plants: list = []
        self.bus = LoopbackBus()  # the first loopback sensor's bus
        self._ai: list[list[tuple[int, int, int, float, float, float]]] = []
        self._ao: list[list[tuple[int, int, int, float, float]]] = []
        self._buses: list[tuple[LoopbackBus, int]] = []  # (bus, channel whose angle)
        self._values: list[np.ndarray] = []
        self._p2 = np.zeros(2)

    @property
    def plant(self):
        """The first channel's plant (the one plant of a one-channel rig)."""
        return self.plants[0] if self.plants else None

    def attach(self, rig, cfgs: list[dict], period_s: float) -> None:
        """Find the rig's Contec and Bend Labs devices and build one plant per channel
        (``cfgs``: each channel's configuration; ``rig.signal_map()``: who maps what)."""
        from prc_control.edge.hardware.contec import RANGES
        from prc_control.edge.hardware.pressure_loop import OutputStage
        from prc_control.edge.hardware.sim import SimHardware

        try:
            self.lib = ctypes.CDLL(self.cfg["library"])
            self.lib.FakeCaioSetAi.argtypes = [ctypes.c_short, ctypes.c_short, ctypes.c_float]
            self.lib.FakeCaioGetAo.argtypes = [ctypes.c_short, ctypes.c_short]
            self.lib.FakeCaioGetAo.restype = ctypes.c_float
            self.lib.FakeCaioId.argtypes = [ctypes.c_char_p]
        except (OSError, AttributeError) as exc:
            raise self.error(None, False, f"library: {self.cfg['library']!r} is not the "
                                          f"test suite's fake libcaio.so ({exc})") from None
        n = len(cfgs)
        self._ai, self._ao = [[] for _ in range(n)], [[] for _ in range(n)]
        self._values = [np.zeros(2) for _ in range(n)]
        buses: dict[str, LoopbackBus] = {}
        for dev in rig.devices.values():
            if dev.backend == "bendlabs" and dev.cfg["bus"] == "loopback":
                dev.bus = buses[dev.name] = self.bus if not buses else LoopbackBus()
        for k, name, dev, s in rig.signal_map():
            if dev.backend == "bendlabs" and name == "angle" and dev.name in buses:
                self._buses.append((buses[dev.name], k))
            if dev.backend != "contec":
                continue
            ident = int(self.lib.FakeCaioId(dev.cfg["device_name"].encode()))
            if name in INPUTS:
                _, lo, hi = RANGES[dev.cfg["ai_range"]]
                self._ai[k].append((INPUTS[name], ident, s["channel"], s["gain"],
                                    s["offset"], (hi - lo) / 65536.0))
            else:
                self._ao[k].append((OUTPUTS[name], ident, s["channel"], s["gain"],
                                    s["offset"]))
        for cfg in cfgs:
            plant = SimHardware(cfg["hardware"]["sim"], period_s,
                                safe_kpa=cfg["supervisor"]["safe_pressure_kpa"])
            plant.set_output_stage(OutputStage.from_config(cfg["hardware"], period_s))
            self.plants.append(plant)

    def _open(self) -> None:
        if not self.plants:
            raise self.error(None, False, "not attached to a rig")
        for plant in self.plants:
            plant.configure()
            plant.activate()

    def _feed(self, r: np.ndarray, entries: list, slots: tuple[int, ...] | None) -> None:
        for slot, ident, ch, gain, offset, lsb in entries:
            if slots is None or slot in slots:
                value = float(r[slot])  # a Python float: round() of a numpy one is slow
                if math.isfinite(value):
                    value = round((value - offset) / gain / lsb) * lsb
                self.lib.FakeCaioSetAi(ident, ch, value)

    def read(self) -> None:
        ai = self._ai
        for k, plant in enumerate(self.plants):
            self._feed(plant.read(), ai[k], None)
        for bus, k in self._buses:
            bus.set_angle(float(self.plants[k].readings[R_ANGLE]))

    def read_pressures(self) -> None:
        p, ai = self._p2, self._ai
        for k, plant in enumerate(self.plants):
            plant._read_pressures(p)
            r = plant._scratch_readings
            r[R_P_ACT], r[R_P_IN] = p[0], p[1]
            self._feed(r, ai[k], (R_P_ACT, R_P_IN))

    def write(self) -> None:
        return None

    def advance(self) -> None:
        """Drive each plant with what the board's outputs hold now, then integrate."""
        for k, plant in enumerate(self.plants):
            ao = self._ao[k]
            if not ao:
                continue
            v = self._values[k]
            for index, ident, ch, gain, offset in ao:
                v[index] = gain * float(self.lib.FakeCaioGetAo(ident, ch)) + offset
            if not (math.isfinite(v[0]) and math.isfinite(v[1])):
                raise HardwareError("loopback: the fake board holds a non-finite output")
            plant._write(v[0], v[1])
            plant.advance()

    def reference_angle_deg(self, channel: int = 0) -> float:
        return self.plants[channel].reference_angle_deg()

    def close(self) -> None:
        for plant in self.plants:
            plant.close()
