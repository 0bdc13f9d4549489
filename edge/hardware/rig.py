"""A rig made of devices: every controller signal mapped to a device, a channel and a scale.

``hardware.backend = "rig"``. The configuration names the devices
(``[hardware.rig.devices.<name>]``, each with its ``backend``: ``contec``, ``bendlabs``,
``loopback``, or any hardware backend, built in or plug-in, whose own section is then
``[hardware.<backend>]``) and maps each signal (``[hardware.rig.signals.<signal>]``) to a
device and channel:

==============  ======  =====================================  =================
signal          kind    meaning                                unit
==============  ======  =====================================  =================
``angle``       input   bend angle (``R_ANGLE``)                deg
``p_out``       input   reservoir output pressure P_out         kPa
``p_act``       input   actuator chamber pressure (optional)    kPa
``p_in``        input   reservoir input pressure P_in (opt.)    kPa
``actuator``    output  actuator valve                          V (flow valve) or kPa
``reservoir``   output  reservoir valve                         V (flow valve) or kPa
==============  ======  =====================================  =================

Scaling, for inputs and outputs alike: ``physical = gain * raw + offset`` (``raw`` in the
device's unit; an output writes ``raw = (command - offset) / gain``). A ``preset``
(``edge/hardware/presets.py``) fills gain, offset and unit; keys given override it.

Order of each cycle: the devices are read in the order they are declared (a ``loopback``
device first: it feeds the others), then written in the same order, every output of
every device converted before any is written (a bad command moves nothing). A failure of
any device raises ``HardwareError`` naming ``hardware.rig.devices.<name>`` and the
channel; venting (``safe_state``) then writes the vent value to every output of every
device, each device tried even if another fails.

The cycle's cost is one loop over the devices, each a read into its preallocated
``raw_in`` and one compiled scatter into the readings (no dict lookup, no allocation
beyond what a device's own I/O call makes).

Several actuator channels on one edge (issue 28) share one rig's devices:
``edge/hardware/rig_channels.py`` resolves each channel's signals
(``[channels.<name>.signals]``) to channel-major slots (``channel * 4 + R_*``,
``channel * 2 + output``) of the same per-device arrays and gives each channel a view;
the scatter, the gather and the order of the devices do not change. This class stays
the one-channel rig.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from prc_control.edge.hardware.base import R_P_ACT, R_P_IN, Hardware, HardwareError
from prc_control.edge.hardware.device import INPUTS, OUTPUTS, Device, close_devices

INPUT_UNITS = {"angle": "deg", "p_out": "kPa", "p_act": "kPa", "p_in": "kPa"}
PREFIX = "hardware.rig"


@njit(cache=True, nogil=True)
def scatter_inputs(raw, slots, gain, offset, out) -> None:
    """``out[slots[j]] = gain[j] * raw[j] + offset[j]``."""
    for j in range(raw.shape[0]):
        out[slots[j]] = gain[j] * raw[j] + offset[j]


@njit(cache=True, nogil=True)
def gather_outputs(values, index, gain, offset, raw) -> int:
    """``raw[j] = (values[index[j]] - offset[j]) / gain[j]``; the first j whose command is
    not finite, or -1."""
    for j in range(raw.shape[0]):
        v = values[index[j]]
        if not math.isfinite(v):
            return j
        raw[j] = (v - offset[j]) / gain[j]
    return -1


def prewarm() -> None:
    """The compiled scatter, gather and pick on scratch arrays, with the argument types
    of a cycle (``prc-edge compile`` calls it too); no device is touched."""
    from prc_control.edge.hardware.device import pick_channels

    one, idx, out = np.ones(1), np.zeros(1, dtype=np.int64), np.zeros(4)
    scatter_inputs(one, idx, one, one, out)
    gather_outputs(one, idx, one, one, out[:1])
    pick_channels(one, idx, out[:1])
    pick_channels(np.ones(1, dtype=np.float32), idx, out[:1])


@dataclass
class Mapped:
    """One device with its share of the signal map, as arrays (built once)."""

    device: Device
    in_names: tuple[str, ...]
    in_slots: np.ndarray
    in_gain: np.ndarray
    in_offset: np.ndarray
    out_names: tuple[str, ...]
    out_index: np.ndarray
    out_gain: np.ndarray
    out_offset: np.ndarray

    @property
    def pressures(self) -> bool:
        return self.device.FEEDS or any(n in ("p_act", "p_in") for n in self.in_names)


def _arrays(signals: dict, names: list[str], table: dict):
    idx = np.array([table[n] for n in names], dtype=np.int64)
    gain = np.array([signals[n]["gain"] for n in names], dtype=np.float64)
    offset = np.array([signals[n]["offset"] for n in names], dtype=np.float64)
    return idx, gain, offset


class RigHardware(Hardware):
    """The devices of ``hardware.rig`` behind the one hardware interface."""

    name = "rig"

    def __init__(self, devices: dict[str, Device], signals: dict, safe_kpa: float = 0.0) -> None:
        super().__init__(safe_kpa=safe_kpa)
        self.signals = signals
        ordered = sorted(devices.values(), key=lambda d: not d.FEEDS)  # stable: feeders first
        self.devices = {d.name: d for d in ordered}
        self.mapped: list[Mapped] = []
        for dev in ordered:
            ins = [n for n in INPUTS if signals[n]["device"] == dev.name]
            outs = [n for n in OUTPUTS if signals[n]["device"] == dev.name]
            self.mapped.append(Mapped(dev, tuple(ins), *_arrays(signals, ins, INPUTS),
                                      tuple(outs), *_arrays(signals, outs, OUTPUTS)))
        self._pressure_maps = [m for m in self.mapped if m.pressures]
        self._out_maps = [m for m in self.mapped if m.out_names]
        self._values = np.zeros(2)
        self._pscratch = np.full(4, math.nan)
        self._opened: list[Device] = []

    @classmethod
    def from_config(cls, cfg: dict, period_s: float) -> RigHardware:
        from prc_control.edge.hardware.rig_config import make_devices

        rig = cls(make_devices(cfg, period_s), cfg["hardware"]["rig"]["signals"],
                  safe_kpa=cfg["supervisor"]["safe_pressure_kpa"])
        for dev in rig.devices.values():
            attach = getattr(dev, "attach", None)
            if attach is not None:
                attach(rig, [cfg], period_s)
        return rig

    def signal_map(self) -> list[tuple[int, str, Device, dict]]:
        """``(channel, signal, device, signal table)`` of every mapped signal (channel 0:
        this rig drives one); a loopback device closes the loop with it."""
        return [(0, name, self.devices[s["device"]], s) for name, s in self.signals.items()
                if s["device"] in self.devices]

    @property
    def simulated(self) -> bool:
        """A loopback plant feeds the devices: the loop may run at ``hardware.sim.time_scale``."""
        return any(d.backend == "loopback" for d in self.devices.values())

    # ---- lifecycle -------------------------------------------------------------------
    def _configure(self) -> None:
        try:
            for m in self.mapped:
                sig = self.signals
                m.device.open([sig[n]["channel"] for n in m.in_names],
                              [sig[n]["channel"] for n in m.out_names])
                self._opened.append(m.device)
        except BaseException:
            self._close()
            raise
        self.pressure_sensors = (bool(self.signals["p_act"]["device"]),
                                 bool(self.signals["p_in"]["device"]))
        self.readings[:] = math.nan
        self._set_safe_voltages()
        self.prewarm()

    def prewarm(self) -> None:
        """The compiled kernels loaded (or compiled) now, not in the first cycle."""
        prewarm()

    def _set_safe_voltages(self) -> None:
        """Tell each device what its outputs vent to (a Contec board writes it at close)."""
        vent = np.zeros(2)
        self.stage.vent_values(self.safe_kpa, vent)
        for m in self._out_maps:
            set_safe = getattr(m.device, "set_safe", None)
            if set_safe is not None:
                raw = np.zeros(len(m.out_names))
                gather_outputs(vent, m.out_index, m.out_gain, m.out_offset, raw)
                set_safe(raw)

    def _close(self) -> None:
        close_devices(self._opened)

    # ---- cycle -----------------------------------------------------------------------
    def _read(self, out: np.ndarray) -> None:
        for m in self.mapped:
            m.device.read()
            scatter_inputs(m.device.raw_in, m.in_slots, m.in_gain, m.in_offset, out)

    def _read_pressures(self, out: np.ndarray) -> None:
        s = self._pscratch
        for m in self._pressure_maps:
            m.device.read_pressures()
            scatter_inputs(m.device.raw_in, m.in_slots, m.in_gain, m.in_offset, s)
        out[0] = s[R_P_ACT]
        out[1] = s[R_P_IN]

    def _write(self, actuator: float, reservoir: float) -> None:
        v = self._values
        v[0] = actuator
        v[1] = reservoir
        for m in self._out_maps:  # convert every output before writing any
            bad = gather_outputs(v, m.out_index, m.out_gain, m.out_offset, m.device.raw_out)
            if bad >= 0:
                name = m.out_names[bad]
                raise HardwareError(f"{PREFIX}.signals.{name}: refusing non-finite command "
                                    f"{v[OUTPUTS[name]]!r} for {m.device.where} output "
                                    f"{m.device.outputs[bad]}")
        first = None
        for m in self._out_maps:  # every device, even after one failed
            try:
                m.device.write()
            except HardwareError as exc:
                first = first or exc
        if first is not None:
            raise first

    def advance(self) -> None:
        for m in self.mapped:
            m.device.advance()

    # ---- bring-up --------------------------------------------------------------------
    def sensor_ids(self) -> dict[str, str]:
        """Each sensor's device and channel (``none`` where absent)."""
        out = {}
        for name in INPUTS:
            s = self.signals[name]
            dev = self.devices.get(s["device"])
            out[name] = "none" if dev is None else dev.channel_id(s["channel"], False)
        return out

    def describe(self) -> list[str]:
        """For ``prc-edge probe``: each device, then each signal's device and channel."""
        lines = []
        for m in self.mapped:
            lines += m.device.describe()
        for name in (*INPUTS, *OUTPUTS):
            s = self.signals[name]
            if s["device"]:
                unit = s["unit"] or (INPUT_UNITS[name] if name in INPUTS else
                                     "V" if self.stage.flow[OUTPUTS[name]] else "kPa")
                lines.append(f"  {name:9s} <- {s['device']} channel {s['channel']}: "
                             f"{unit} = {s['gain']:g} * raw + {s['offset']:g}"
                             f"{'  (' + s['preset'] + ')' if s['preset'] else ''}")
        return lines

    def reference_angle_deg(self) -> float:
        for dev in self.devices.values():
            ref = getattr(dev, "reference_angle_deg", None)
            if ref is not None:
                return ref()
        return math.nan
