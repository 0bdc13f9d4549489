"""The configuration of a rig of devices (``hardware.backend = "rig"``): schema, checks,
and the devices it builds.

The table ``hardware.rig.devices`` has names the configuration chooses, so its schema is
made from the file: each device's table is ``backend`` plus the keys of that kind of
device (``contec``, ``bendlabs``, ``loopback``); a device that is a whole hardware
backend (``sim``, ``iio`` or a plug-in) has only ``backend``, and its keys are in that
backend's own section ``[hardware.<backend>]``, as in a one-backend configuration.
"""

from __future__ import annotations

import math

import numpy as np

from prc_control.edge.hardware.base import N_READINGS, Hardware, HardwareError
from prc_control.edge.hardware.device import Device, pick_channels

INPUT_UNITS = {"angle": "deg", "p_out": "kPa", "p_act": "kPa", "p_in": "kPa"}
OUTPUT_NAMES = ("actuator", "reservoir")
WRAPPED_BUILTIN = ("sim", "iio")


def device_kinds() -> dict[str, type]:
    """The device kinds that are not whole hardware backends."""
    from prc_control.edge.hardware.bendlabs import BendLabsDevice
    from prc_control.edge.hardware.contec import ContecDevice
    from prc_control.edge.hardware.loopback import LoopbackDevice

    return {c.backend: c for c in (ContecDevice, BendLabsDevice, LoopbackDevice)}


def rig_devices(data: dict) -> dict[str, tuple[str, dict | None]]:
    """Each device a parsed file names: ``(backend, the kind's key specs)``, or
    ``(backend, None)`` for a whole backend (its keys are ``[hardware.<backend>]``'s)."""
    hw = data.get("hardware")
    rig = hw.get("rig") if isinstance(hw, dict) else None
    devices = rig.get("devices") if isinstance(rig, dict) else None
    kinds = device_kinds()
    out: dict[str, tuple[str, dict | None]] = {}
    for name, table in (devices.items() if isinstance(devices, dict) else ()):
        backend = table.get("backend") if isinstance(table, dict) else None
        backend = backend if isinstance(backend, str) else ""
        out[name] = (backend, kinds[backend].schema() if backend in kinds else None)
    return out


def rig_checks(cfg: dict, signals: bool = True) -> list[str]:
    """Constraints of a rig: devices exist, every required signal mapped, units agree,
    no channel used twice (``signals`` false: the devices only; ``check_channels`` then
    checks each actuator channel's map with ``channel_signal_checks``)."""
    hw = cfg["hardware"]
    rig = hw["rig"]
    devices = rig["devices"]
    out = []
    kinds = device_kinds()
    if not devices:
        out.append("hardware.rig.devices: a rig needs at least one device")
    for name, table in devices.items():
        where = f"hardware.rig.devices.{name}"
        if not name or not all(c.isascii() and (c.isalnum() or c in "-_") for c in name):
            out.append(f"{where}: the name must be letters, digits, '-' or '_'")
        if not table["backend"]:
            out.append(f"{where}.backend: missing (contec, bendlabs, loopback, sim, iio or "
                       f"a plug-in)")
        elif table["backend"] in kinds:
            out += kinds[table["backend"]].check_config(table, where)
    if signals:
        out += signal_checks(hw, rig["signals"], "hardware.rig.signals", {})
    return out


def signal_checks(hw: dict, signals: dict, prefix: str,
                  used: dict[tuple[str, bool, int], str], owner: str = "{}") -> list[str]:
    """Problems of one signal map, each named ``<prefix>.<signal>``; ``used`` collects
    each device channel's user (``owner`` formatted with the signal: ``"{}"`` names a
    signal alone, as a one-channel rig does) across the maps checked with it."""
    devices = hw["rig"]["devices"]
    out = []
    for name, s in signals.items():
        where = f"{prefix}.{name}"
        output = name in OUTPUT_NAMES
        if not s["device"]:
            if name in ("angle", "p_out", *OUTPUT_NAMES):
                out.append(f"{where}.device: missing: every rig maps {name}")
            continue
        if s["device"] not in devices:
            out.append(f"{where}.device: {s['device']!r} is not a device of hardware.rig."
                       f"devices ({', '.join(devices) or 'none'})")
        if s["gain"] == 0.0 or not math.isfinite(s["gain"]):
            out.append(f"{where}.gain must be finite and non-zero")
        want = (("V" if hw["outputs"][name]["mode"] == "flow_valve" else "kPa")
                if output else INPUT_UNITS[name])
        if s["unit"] and s["unit"] != want:
            mode = f" (hardware.outputs.{name}.mode = {hw['outputs'][name]['mode']})" \
                if output else ""
            out.append(f"{where}.unit: {s['unit']} but {name} is in {want}{mode}")
        key = (s["device"], output, s["channel"])
        if key in used:
            out.append(f"{where}: {s['device']} {'output' if output else 'input'} "
                       f"{s['channel']} is already {used[key]}'s")
        used[key] = owner.format(name)
    return out


def channel_signal_checks(cfg: dict, channels: dict, mines: dict[str, dict]) -> list[str]:
    """Each actuator channel's signal map on the edge's one rig: complete, units right,
    and no device channel used by two channels or twice in one (the error names both
    users by their key paths). ``mines``: each channel's merged configuration."""
    out: list[str] = []
    if cfg["hardware"]["calibration"]:
        out.append("hardware.calibration: one file calibrates one channel's sensors; a rig "
                   "of several channels takes none yet (correct each signal's gain and "
                   "offset in its channel's signals table)")
    used: dict[tuple[str, bool, int], str] = {}
    shared_by = ""
    for name, table in channels.items():
        own = isinstance(table, dict) and "signals" in table
        prefix = f"channels.{name}.signals" if own else "hardware.rig.signals"
        if not own:
            if shared_by:
                out.append(f"channels.{name}.signals: missing: {shared_by} maps "
                           f"hardware.rig.signals already, and two channels cannot drive "
                           f"the same valves (give each channel its own signals table)")
                continue
            shared_by = f"channels.{name}"
        owner = f"{prefix}.{{}}" if own else f"hardware.rig.signals.{{}} (channels.{name})"
        out += signal_checks(cfg["hardware"], mines[name]["hardware"]["rig"]["signals"],
                             prefix, used, owner)
    mapped = [n for n, s in cfg["hardware"]["rig"]["signals"].items() if s["device"]]
    if not shared_by and mapped:
        out.append(f"hardware.rig.signals.{mapped[0]}: unused: every channel maps its own "
                   f"signals ([channels.<name>.signals]); remove [hardware.rig.signals]")
    return out


class BackendDevice(Device):
    """A whole hardware backend as one device: inputs 0-3 its readings (angle, p_out,
    p_act, p_in, in deg and kPa), outputs 0 and 1 its actuator and reservoir outputs (each
    value as the signal's raw unit; its own output modes are regulators)."""

    IN_UNIT = "deg/kPa"
    OUT_UNIT = "kPa"

    def __init__(self, name: str, hw: Hardware) -> None:
        super().__init__(name, {})
        self.hw = hw
        self.backend = hw.name
        self._both = np.zeros(2)
        self._pick = np.zeros(0, dtype=np.int64)

    def _open(self) -> None:
        for ch in self.inputs:
            if not 0 <= ch < N_READINGS:
                raise self.error(ch, False, "a backend's inputs are 0 angle, 1 p_out, "
                                            "2 p_act, 3 p_in")
        for ch in self.outputs:
            if ch not in (0, 1):
                raise self.error(ch, True, "a backend's outputs are 0 actuator, "
                                           "1 reservoir")
        try:
            self.hw.configure()
        except HardwareError as exc:
            raise self.error(None, False, str(exc)) from None
        self._pick = np.array(self.inputs, dtype=np.int64)
        self._both[:] = self.hw.safe_kpa

    def read(self) -> None:
        try:
            r = self.hw.read()
        except HardwareError as exc:
            raise self.error(self.inputs[0] if self.inputs else None, False, str(exc)) \
                from None
        pick_channels(r, self._pick, self.raw_in)

    def write(self) -> None:
        both = self._both
        for j, ch in enumerate(self.outputs):
            both[ch] = self.raw_out[j]
        try:
            self.hw._write(both[0], both[1])
        except HardwareError as exc:
            raise self.error(self.outputs[0], True, str(exc)) from None

    def advance(self) -> None:
        self.hw.advance()

    def close(self) -> None:
        self.hw.close()

    def channel_id(self, channel: int, output: bool) -> str:
        if output:
            return f"{self.hw.name} {OUTPUT_NAMES[channel]}"
        return self.hw.sensor_ids()[("angle", "p_out", "p_act", "p_in")[channel]]

    def reference_angle_deg(self) -> float:
        return self.hw.reference_angle_deg()


def make_devices(cfg: dict, period_s: float) -> dict[str, Device]:
    """Every device of ``hardware.rig.devices`` (not opened)."""
    from prc_control.edge.hardware import _build

    kinds = device_kinds()
    out: dict[str, Device] = {}
    for name, table in cfg["hardware"]["rig"]["devices"].items():
        backend = table["backend"]
        if backend in kinds:
            out[name] = kinds[backend](name, table)
            continue
        sub = {**cfg, "hardware": {**cfg["hardware"], "backend": backend}}
        try:
            out[name] = BackendDevice(name, _build(sub, period_s))
        except HardwareError as exc:
            raise HardwareError(f"hardware.rig.devices.{name}: {exc}") from None
    return out
