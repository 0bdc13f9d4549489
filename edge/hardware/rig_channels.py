"""One rig of devices shared by several actuator channels (issue 28 on ``hardware.rig``).

A three-finger gripper is wired like the paper's rig: one Contec board (each finger's
valves on its analog outputs, its pressure sensors on its inputs) and one Bend Labs
sensor per finger. The devices are the edge's (``[hardware.rig.devices]``); each channel
maps its own signals (``[channels.<name>.signals]``, the keys of
``[hardware.rig.signals]``, which a channel without its own table uses).

Design: one ``SharedRig`` owns the devices and, per device, the arrays of every
channel's signals on it, in channel-major slots (``4 * channel + R_*`` of the shared
readings, ``2 * channel + output`` of the shared commands), so a device is still one
read, one compiled scatter, one compiled gather and one write. Each channel's
``Hardware`` is a ``RigChannel`` view over it; the loop drives the views as it drives
any hardware (``ControlLoop.cycle``: every channel's read, then every channel's write):

* the **first** channel's read reads every device, once for the cycle; every view's
  read then copies its 4 readings from the shared array (compiled ``pick_channels``);
* each view's write stores its 2 commands; the **last** channel's write writes every
  device, once, with every channel's commands of this cycle (a board's outputs are
  never written with some channels' values of the cycle before);
* the inner pressure loop (flow valves) does the same per inner tick, and the last
  channel's ``advance`` advances the devices (a loopback plant integrates then).

Why views and not one Hardware of 2N outputs: the loop, the supervisor, the output stage
(each channel's PI of its flow valves), the lifecycle and the refusal of writes when not
ACTIVE stay per channel and unchanged; the devices only see one read and one write a
cycle. Nothing is allocated on the cycle's path: every array is built here.

Safety: venting (``safe_state``, ``deactivate``, ``close``) writes the devices at once
with the channel's vent values and every other channel's last commands; a device is
opened once with the union of every channel's channels, told every channel's vent values
(a Contec board writes them at close) and closed after its last user. A device that fails
a read or a write raises in every channel that maps a signal on it: at once in the view
whose call met it, at the next read in the others (so each faults, and its group rule
vents the rest).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from prc_control.edge.hardware.base import N_READINGS, R_P_ACT, R_P_IN, Hardware, HardwareError
from prc_control.edge.hardware.device import Device, close_devices, pick_channels
from prc_control.edge.hardware.rig import (
    INPUT_UNITS,
    INPUTS,
    OUTPUTS,
    gather_outputs,
    prewarm,
    scatter_inputs,
)


@dataclass
class SharedMapped:
    """One device with every channel's share of the signal maps, as arrays."""

    device: Device
    ins: tuple[tuple[int, str], ...]      # (channel, signal) of each raw input
    in_slots: np.ndarray                  # 4 * channel + R_*
    in_gain: np.ndarray
    in_offset: np.ndarray
    outs: tuple[tuple[int, str], ...]     # (channel, signal) of each raw output
    out_index: np.ndarray                 # 2 * channel + output
    out_gain: np.ndarray
    out_offset: np.ndarray
    users: tuple[int, ...]                # the channels that map a signal on it

    @property
    def pressures(self) -> bool:
        return self.device.FEEDS or any(n in ("p_act", "p_in") for _, n in self.ins)


def _arrays(signals: list[dict], pairs: list[tuple[int, str]], table: dict, width: int):
    idx = np.array([width * k + table[n] for k, n in pairs], dtype=np.int64)
    gain = np.array([signals[k][n]["gain"] for k, n in pairs], dtype=np.float64)
    offset = np.array([signals[k][n]["offset"] for k, n in pairs], dtype=np.float64)
    return idx, gain, offset


class SharedRig:
    """The devices of ``hardware.rig`` and every channel's signal map on them.

    Parameters
    ----------
    devices : dict
        The rig's devices by name (not opened).
    signals : list of dict
        Each channel's signal map (``hardware.rig.signals`` layout), in channel order.
    wheres : list of str
        Each map's key path, for messages (``channels.<name>.signals``).
    """

    def __init__(self, devices: dict[str, Device], signals: list[dict],
                 wheres: list[str]) -> None:
        self.n = len(signals)
        self.signals, self.wheres = signals, wheres
        ordered = sorted(devices.values(), key=lambda d: not d.FEEDS)  # stable: feeders first
        self.devices = {d.name: d for d in ordered}
        self.mapped: list[SharedMapped] = []
        for dev in ordered:
            ins = [(k, n) for k in range(self.n) for n in INPUTS
                   if signals[k][n]["device"] == dev.name]
            outs = [(k, n) for k in range(self.n) for n in OUTPUTS
                    if signals[k][n]["device"] == dev.name]
            users = tuple(sorted({k for k, _ in ins + outs}))
            self.mapped.append(SharedMapped(
                dev, tuple(ins), *_arrays(signals, ins, INPUTS, N_READINGS),
                tuple(outs), *_arrays(signals, outs, OUTPUTS, 2), users))
        self._pressure_maps = [m for m in self.mapped if m.pressures]
        self._out_maps = [m for m in self.mapped if m.outs]
        self.readings = np.full(N_READINGS * self.n, math.nan)
        self.pressures = np.full(N_READINGS * self.n, math.nan)
        self.values = np.zeros(2 * self.n)     # each channel's commands, output units
        self.errors: list[HardwareError | None] = [None] * self.n
        self.views: list[RigChannel] = []
        self._users = 0
        self._opened: list[Device] = []

    @property
    def simulated(self) -> bool:
        """A loopback plant feeds the devices: the loop may run at ``time_scale``."""
        return any(d.backend == "loopback" for d in self.devices.values())

    def signal_map(self) -> list[tuple[int, str, Device, dict]]:
        """``(channel, signal, device, signal table)`` of every mapped signal."""
        return [(k, name, self.devices[s["device"]], s) for k in range(self.n)
                for name, s in self.signals[k].items() if s["device"] in self.devices]

    # ---- lifecycle (the views' configure and close) ---------------------------------
    def acquire(self) -> None:
        """A view's configure: the devices are opened by the first."""
        if self._users == 0:
            self._open()
        self._users += 1

    def release(self) -> None:
        """A view's close: the devices are closed after the last."""
        self._users -= 1
        if self._users <= 0:
            self._users = 0
            self._close()

    def _open(self) -> None:
        try:
            for m in self.mapped:
                m.device.open([self.signals[k][n]["channel"] for k, n in m.ins],
                              [self.signals[k][n]["channel"] for k, n in m.outs])
                self._opened.append(m.device)
        except BaseException:
            self._close()
            raise
        for view in self.views:  # every output starts at its channel's vent value
            view.stage.vent_values(view.safe_kpa, self.values[2 * view.index:
                                                              2 * view.index + 2])
        for m in self._out_maps:
            set_safe = getattr(m.device, "set_safe", None)
            if set_safe is not None:
                raw = np.zeros(len(m.outs))
                gather_outputs(self.values, m.out_index, m.out_gain, m.out_offset, raw)
                set_safe(raw)
        prewarm()

    def _close(self) -> None:
        close_devices(self._opened)

    # ---- the cycle ------------------------------------------------------------------
    def _failed(self, m: SharedMapped, exc: HardwareError) -> None:
        for k in m.users:
            self.errors[k] = exc

    def read_all(self) -> None:
        """Every device read once, each scattered into the channels' readings."""
        out = self.readings
        for m in self.mapped:
            try:
                m.device.read()
            except HardwareError as exc:
                self._failed(m, exc)
                continue
            scatter_inputs(m.device.raw_in, m.in_slots, m.in_gain, m.in_offset, out)

    def read_pressures_all(self) -> None:
        """The inner loop's pressures of every channel, each device read once."""
        out = self.pressures
        for m in self._pressure_maps:
            try:
                m.device.read_pressures()
            except HardwareError as exc:
                self._failed(m, exc)
                continue
            scatter_inputs(m.device.raw_in, m.in_slots, m.in_gain, m.in_offset, out)

    def write_all(self, writer: int) -> None:
        """Every output device written once with every channel's commands; raises the
        first failure of a device that channel ``writer`` uses."""
        v, first = self.values, None
        for m in self._out_maps:  # the commands are finite (RigChannel._write checks)
            gather_outputs(v, m.out_index, m.out_gain, m.out_offset, m.device.raw_out)
        for m in self._out_maps:  # every device, even after one failed
            try:
                m.device.write()
            except HardwareError as exc:
                self._failed(m, exc)
                if writer in m.users:
                    first = first or exc
        if first is not None:
            self.errors[writer] = None
            raise first

    def advance(self) -> None:
        for m in self.mapped:
            m.device.advance()


class RigChannel(Hardware):
    """One actuator channel's hardware: a view of a ``SharedRig`` (module docstring)."""

    name = "rig"

    def __init__(self, rig: SharedRig, index: int, safe_kpa: float = 0.0) -> None:
        super().__init__(safe_kpa=safe_kpa)
        self.rig, self.index = rig, index
        self.signals = rig.signals[index]
        self.where = rig.wheres[index]
        self._slots = np.arange(N_READINGS * index, N_READINGS * (index + 1), dtype=np.int64)
        self._first, self._last = index == 0, index == rig.n - 1
        rig.views.append(self)

    @property
    def simulated(self) -> bool:
        return self.rig.simulated

    @property
    def devices(self) -> dict[str, Device]:
        return self.rig.devices

    # ---- lifecycle -------------------------------------------------------------------
    def _configure(self) -> None:
        self.rig.acquire()
        self.pressure_sensors = (bool(self.signals["p_act"]["device"]),
                                 bool(self.signals["p_in"]["device"]))
        self.readings[:] = math.nan

    def prewarm(self) -> None:
        prewarm()

    def _close(self) -> None:
        self.rig.release()

    def _vent(self) -> None:
        super()._vent()
        if not self._last:  # the last view's write has written the devices already
            self.rig.write_all(self.index)

    # ---- cycle -----------------------------------------------------------------------
    def _raise_pending(self) -> None:
        exc = self.rig.errors[self.index]
        if exc is not None:
            self.rig.errors[self.index] = None
            raise exc

    def _read(self, out: np.ndarray) -> None:
        rig = self.rig
        if self._first:
            rig.read_all()
        self._raise_pending()
        pick_channels(rig.readings, self._slots, out)

    def _read_pressures(self, out: np.ndarray) -> None:
        rig = self.rig
        if self._first:
            rig.read_pressures_all()
        self._raise_pending()
        base = N_READINGS * self.index
        out[0] = rig.pressures[base + R_P_ACT]
        out[1] = rig.pressures[base + R_P_IN]

    def _write(self, actuator: float, reservoir: float) -> None:
        if not (math.isfinite(actuator) and math.isfinite(reservoir)):
            name = "actuator" if not math.isfinite(actuator) else "reservoir"
            value = actuator if name == "actuator" else reservoir
            raise HardwareError(f"{self.where}.{name}: refusing non-finite command "
                                f"{value!r} for {self.signals[name]['device']} output "
                                f"{self.signals[name]['channel']}")
        v, i = self.rig.values, 2 * self.index
        v[i] = actuator
        v[i + 1] = reservoir
        if self._last:
            self.rig.write_all(self.index)

    def advance(self) -> None:
        if self._last:
            self.rig.advance()

    # ---- bring-up --------------------------------------------------------------------
    def sensor_ids(self) -> dict[str, str]:
        """Each sensor's device and channel (``none`` where absent)."""
        out = {}
        for name in INPUTS:
            s = self.signals[name]
            dev = self.rig.devices.get(s["device"])
            out[name] = "none" if dev is None else dev.channel_id(s["channel"], False)
        return out

    def describe(self) -> list[str]:
        """For ``prc-edge probe``: this channel's signals, each device and channel."""
        lines = [f"{self.where}:"]
        for name in (*INPUTS, *OUTPUTS):
            s = self.signals[name]
            if s["device"]:
                unit = s["unit"] or (INPUT_UNITS[name] if name in INPUTS else
                                     "V" if self.stage.flow[OUTPUTS[name]] else "kPa")
                lines.append(f"  {name:9s} <- {s['device']} channel {s['channel']}: "
                             f"{unit} = {s['gain']:g} * raw + {s['offset']:g}")
        return lines

    def reference_angle_deg(self) -> float:
        for dev in self.rig.devices.values():
            ref = getattr(dev, "reference_angle_deg", None)
            if ref is not None and dev.backend == "loopback":
                return ref(self.index)
        return math.nan


def make_rig_channels(cfg: dict, channels: list[tuple[str, dict]],
                      period_s: float) -> list[RigChannel]:
    """Each channel's view of the edge's one rig (not configured).

    Parameters
    ----------
    cfg : dict
        The edge configuration (its ``hardware.rig.devices`` and ``[channels]``).
    channels : list of (str, dict)
        Each channel's name and its configuration (``channels.ChannelSpec.cfg``).
    period_s : float
        The control period, s.
    """
    from prc_control.edge.hardware.rig_config import make_devices

    table = cfg.get("channels") or {}
    wheres = [f"channels.{name}.signals" if "signals" in (table.get(name) or {})
              else "hardware.rig.signals" for name, _ in channels]
    rig = SharedRig(make_devices(cfg, period_s),
                    [c["hardware"]["rig"]["signals"] for _, c in channels], wheres)
    for dev in rig.devices.values():
        attach = getattr(dev, "attach", None)
        if attach is not None:
            attach(rig, [c for _, c in channels], period_s)
    return [RigChannel(rig, k, c["supervisor"]["safe_pressure_kpa"])
            for k, (_, c) in enumerate(channels)]
