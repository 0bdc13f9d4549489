"""Linux IIO sysfs backend: two ADC inputs and two DAC outputs as sysfs attributes.

Each channel is one attribute file ``<root>/<device>/<channel>``, e.g.
``/sys/bus/iio/devices/iio:device0/in_voltage0_raw``:

============================  ======  =============================================
config key                    kind    meaning
============================  ======  =============================================
``bend_angle``                ADC     bend angle, deg = gain * raw + offset
``reservoir_pressure``        ADC     reservoir output pressure P_out, kPa
``actuator_valve``            DAC     actuator valve set-point, kPa
``reservoir_valve``           DAC     reservoir valve set-point, kPa
============================  ======  =============================================

Optional ADC inputs (a table with an empty ``device`` is absent; a flow-valve output
needs its chamber's):

============================  ======  =============================================
``actuator_pressure``         ADC     actuator chamber pressure, kPa (``R_P_ACT``)
``reservoir_input_pressure``  ADC     reservoir active PAM pressure P_in, kPa (``R_P_IN``)
============================  ======  =============================================

A DAC command is converted with ``raw = round((value - offset) / gain)`` and clamped to
``[raw_min, raw_max]``; the value is a set-point in kPa for a regulator output and a
voltage for a flow valve (``hardware.outputs``), so gain and offset are per kPa or per V.
An absent pressure input reads NaN.

Buffered capture (``[hardware.iio.buffer] enabled = true``): every input is read from the
newest scan of one device's triggered buffer (``edge/hardware/iio_buffer.py``) instead of
one sysfs conversion per read; the inputs must all be channels of that device.

``configure()`` checks the whole configuration and opens every file once; the cycle then
only calls ``os.pread`` / ``os.pwrite`` on the open descriptors (no path lookup, no
allocation beyond a few small bytes/int objects). Reading sysfs at offset 0 makes the
driver sample again, and writing at offset 0 stores a new value.

Failure policy: a read that raises ``OSError`` or returns something that is not an
integer puts NaN into that reading and increments ``read_errors`` (the runtime's
supervisor faults on a non-finite sensor); a failed write raises ``HardwareError`` (the
runtime vents and faults).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from prc_control.edge.hardware.base import (
    R_ANGLE,
    R_P_ACT,
    R_P_IN,
    R_P_OUT,
    Hardware,
    HardwareError,
)

INPUTS = ("bend_angle", "reservoir_pressure")
OPTIONAL = ("actuator_pressure", "reservoir_input_pressure")
OUTPUTS = ("actuator_valve", "reservoir_valve")
SLOTS = {"bend_angle": R_ANGLE, "reservoir_pressure": R_P_OUT,
         "actuator_pressure": R_P_ACT, "reservoir_input_pressure": R_P_IN}
SENSOR_KEYS = {"angle": "bend_angle", "p_out": "reservoir_pressure",
               "p_act": "actuator_pressure", "p_in": "reservoir_input_pressure"}
PREFIX = "hardware.iio"
READ_BYTES = 32  # an IIO raw value is at most 11 digits and a newline


@dataclass
class _Channel:
    """One opened attribute file and its calibration (resolved by ``configure``)."""

    key: str        # e.g. "hardware.iio.bend_angle"
    path: str       # full path of the attribute file
    fd: int
    gain: float     # physical unit per raw count (deg or kPa per count)
    offset: float   # physical unit at raw 0
    raw_min: int
    raw_max: int
    trim: bool      # truncate after a write: a regular file, not a sysfs attribute


def _sysfs_dev() -> int | None:
    """``st_dev`` of the sysfs mount, or None when /sys is absent."""
    try:
        return os.stat("/sys").st_dev
    except OSError:
        return None


class IioHardware(Hardware):
    """Bend sensor and reservoir pressure from IIO ADCs, both valves on IIO DACs.

    Parameters
    ----------
    cfg : dict
        The validated ``hardware.iio`` table: ``root`` (directory of IIO devices, default
        ``/sys/bus/iio/devices``) and one table per channel (``bend_angle``,
        ``reservoir_pressure``, ``actuator_valve``, ``reservoir_valve``) with ``device``,
        ``channel``, ``gain``, ``offset``, ``raw_min``, ``raw_max``.
    safe_kpa : float
        The vent command, kPa, written to both valves by ``activate``, ``safe_state``,
        ``deactivate`` and ``close``.

    Attributes
    ----------
    read_errors : int
        Sensor reads that failed (OSError, empty or non-integer value); each put NaN into
        its reading.
    last_read_error : str
        Description of the most recent failed read ("" if none).
    paths : dict[str, str]
        Config key -> full attribute path, filled by ``configure``.
    last_raw : (2,) int64
        DAC raw values last written ``[actuator, reservoir]``, counts.
    """

    name = "iio"

    def __init__(self, cfg: dict, safe_kpa: float = 0.0) -> None:
        super().__init__(safe_kpa=safe_kpa)
        self.cfg = cfg
        self.read_errors = 0
        self.last_read_error = ""
        self.paths: dict[str, str] = {}
        self.last_raw = np.zeros(2, dtype=np.int64)
        self._in: list[_Channel] = []
        self._out: list[_Channel] = []
        self._slots: list[int] = []   # readings index of each of self._in
        self._pressure_in: list[tuple[int, _Channel]] = []  # (0 act / 1 in, channel)
        self.buffer = None

    # ---- configuration ---------------------------------------------------------------
    def _configure(self) -> None:
        problems = self._check_config()
        if problems:
            raise HardwareError("iio: invalid configuration:\n  " + "\n  ".join(problems))
        root = str(self.cfg.get("root", ""))
        if not os.path.isdir(root):
            raise HardwareError(f"{PREFIX}.root: {root!r} is not a directory "
                                f"(is the IIO driver loaded?)")
        sysfs = _sysfs_dev()
        try:
            for name in (*INPUTS, *(n for n in OPTIONAL if self._present(n))):
                self._in.append(self._open(root, name, output=False, sysfs=sysfs))
                self._slots.append(SLOTS[name])
            for name in OUTPUTS:
                self._out.append(self._open(root, name, output=True, sysfs=sysfs))
            if self.cfg.get("buffer", {}).get("enabled"):
                self._open_buffer(root)
        except BaseException:
            self._close()
            raise
        present = [SLOTS[n] for n in OPTIONAL if self._present(n)]
        self.pressure_sensors = (R_P_ACT in present, R_P_IN in present)
        self._pressure_in = [(0 if slot == R_P_ACT else 1, ch)
                             for slot, ch in zip(self._slots, self._in, strict=True)
                             if slot in (R_P_ACT, R_P_IN)]
        a, b = self._out
        if os.path.samefile(a.path, b.path):
            self._close()
            raise HardwareError(f"{a.key} and {b.key} are the same file {a.path}")
        self.paths = {ch.key: ch.path for ch in (*self._in, *self._out)}

    def _present(self, name: str) -> bool:
        table = self.cfg.get(name)
        return isinstance(table, dict) and bool(table.get("device") or table.get("channel"))

    def _open_buffer(self, root: str) -> None:
        from pathlib import Path

        from prc_control.edge.hardware.iio_buffer import IioBuffer

        b = self.cfg["buffer"]
        device = b["device"] or self.cfg["bend_angle"]["device"]
        names = []
        for ch in self._in:
            table = self.cfg[ch.key.rsplit(".", 1)[1]]
            if table["device"] != device:
                raise HardwareError(f"{ch.key}.device: {table['device']!r} is not the "
                                    f"buffer's device {device!r} (hardware.iio.buffer.device"
                                    f"): a buffered input must be a channel of it")
            if not table["channel"].endswith("_raw"):
                raise HardwareError(f"{ch.key}.channel: {table['channel']!r} does not end "
                                    f"in _raw, so it names no scan element")
            names.append(table["channel"][:-len("_raw")])
        self.buffer = IioBuffer(Path(root) / device, Path(b["dev_dir"]) / device, names,
                                b["trigger"], b["length"], b["max_stale_reads"])
        self.buffer.open()

    def sensor_ids(self) -> dict[str, str]:
        """``device/channel`` of each sensor (``none`` where absent)."""
        out = {}
        for key, name in SENSOR_KEYS.items():
            t = self.cfg.get(name) or {}
            out[key] = (f"iio {t['device']}/{t['channel']}"
                        if name in INPUTS or self._present(name) else "none")
        return out

    def _check_config(self) -> list[str]:
        """Every problem of the channel tables that needs no file system access."""
        problems = []
        for name in (*INPUTS, *OUTPUTS, *(n for n in OPTIONAL if self._present(n))):
            key = f"{PREFIX}.{name}"
            table = self.cfg.get(name)
            if not isinstance(table, dict):
                problems.append(f"{key}: missing table")
                continue
            for field in ("device", "channel"):
                value = str(table.get(field, ""))
                if not value:
                    problems.append(f"{key}.{field} is empty")
                elif "/" in value or value in (".", ".."):
                    problems.append(f"{key}.{field}: {value!r} must be a single file name")
            channel = str(table.get("channel", ""))
            want = "out_" if name in OUTPUTS else "in_"
            if channel and not channel.startswith(want):
                kind = "a DAC output" if name in OUTPUTS else "an ADC input"
                problems.append(f"{key}.channel: {channel!r} is not {kind} "
                                f"(IIO names it {want}...)")
            gain = float(table.get("gain", 1.0))
            if gain == 0.0 or not math.isfinite(gain):
                problems.append(f"{key}.gain must be finite and non-zero, got {gain!r}")
            if not math.isfinite(float(table.get("offset", 0.0))):
                problems.append(f"{key}.offset must be finite")
            if int(table.get("raw_min", 0)) > int(table.get("raw_max", 4095)):
                problems.append(f"{key}.raw_min must be <= {key}.raw_max")
        return problems

    def _open(self, root: str, name: str, output: bool, sysfs: int | None) -> _Channel:
        key = f"{PREFIX}.{name}"
        table = self.cfg[name]
        device_dir = os.path.join(root, table["device"])
        path = os.path.join(device_dir, table["channel"])
        if not os.path.isdir(device_dir):
            raise HardwareError(f"{key}.device: {device_dir} does not exist "
                                f"(no IIO device {table['device']!r})")
        if not os.path.isfile(path):
            raise HardwareError(f"{key}.channel: {path} does not exist "
                                f"(no channel {table['channel']!r} on {table['device']})")
        if output and not os.stat(path).st_mode & 0o222:
            raise HardwareError(f"{key}: {path} is not writable (mode has no write bit)")
        flags = (os.O_WRONLY if output else os.O_RDONLY) | os.O_CLOEXEC
        try:
            fd = os.open(path, flags)
        except OSError as exc:
            what = "writing" if output else "reading"
            raise HardwareError(f"{key}: cannot open {path} for {what}: {exc.strerror} "
                                f"(check the file's group and the service's "
                                f"SupplementaryGroups=)") from None
        trim = sysfs is None or os.fstat(fd).st_dev != sysfs
        return _Channel(key, path, fd, float(table["gain"]), float(table["offset"]),
                        int(table["raw_min"]), int(table["raw_max"]), trim)

    # ---- cycle -----------------------------------------------------------------------
    def _read(self, out: np.ndarray) -> None:
        out[R_P_ACT] = math.nan
        out[R_P_IN] = math.nan
        if self.buffer is not None:
            raw = self._scan()
            for i, (slot, ch) in enumerate(zip(self._slots, self._in, strict=True)):
                out[slot] = ch.gain * raw[i] + ch.offset
            return
        for slot, ch in zip(self._slots, self._in, strict=True):
            out[slot] = self._read_one(ch)

    def _scan(self) -> np.ndarray:
        raw = self.buffer.latest()
        if self.buffer.stale_reads > self.buffer.max_stale:
            self.read_errors += 1
            self.last_read_error = (f"hardware.iio.buffer: no new scan from "
                                    f"{self.buffer.dev_path} in {self.buffer.stale_reads} "
                                    f"reads (is the trigger running?)")
        return raw

    def _read_pressures(self, out: np.ndarray) -> None:
        """The chamber pressures only: the newest scan, or their two sysfs attributes."""
        out[0] = out[1] = math.nan
        if self.buffer is not None:
            raw = self._scan()
            for i, (slot, ch) in enumerate(zip(self._slots, self._in, strict=True)):
                if slot == R_P_ACT or slot == R_P_IN:
                    out[0 if slot == R_P_ACT else 1] = ch.gain * raw[i] + ch.offset
            return
        for j, ch in self._pressure_in:
            out[j] = self._read_one(ch)

    def _read_one(self, ch: _Channel) -> float:
        """Calibrated value of one ADC channel (deg or kPa), NaN if the read failed."""
        try:
            data = os.pread(ch.fd, READ_BYTES, 0)
            return ch.gain * int(data) + ch.offset
        except (OSError, ValueError) as exc:
            self.read_errors += 1
            self.last_read_error = f"{ch.key}: {ch.path}: {exc}"
            return math.nan

    def raw_command(self, index: int, kpa: float) -> int:
        """DAC counts for a set-point of ``kpa`` on output ``index`` (0 actuator, 1 reservoir).

        Parameters
        ----------
        index : int
            0 for ``actuator_valve``, 1 for ``reservoir_valve``.
        kpa : float
            Set-point, kPa; must be finite.

        Returns
        -------
        int
            ``round((kpa - offset) / gain)`` clamped to ``[raw_min, raw_max]``, counts.
        """
        ch = self._out[index]
        if not math.isfinite(kpa):
            raise HardwareError(f"{ch.key}: refusing non-finite command {kpa!r}")
        raw = round((kpa - ch.offset) / ch.gain)
        return min(max(raw, ch.raw_min), ch.raw_max)

    def _write(self, actuator_kpa: float, reservoir_kpa: float) -> None:
        if not self._out:
            raise HardwareError("iio: outputs are not open")
        # Convert both first: a bad command must not leave one valve updated.
        raw_a = self.raw_command(0, actuator_kpa)
        raw_r = self.raw_command(1, reservoir_kpa)
        self._write_one(self._out[0], raw_a)
        self.last_raw[0] = raw_a
        self._write_one(self._out[1], raw_r)
        self.last_raw[1] = raw_r

    @staticmethod
    def _write_one(ch: _Channel, raw: int) -> None:
        data = b"%d\n" % raw
        try:
            n = os.pwrite(ch.fd, data, 0)
            if ch.trim:
                os.ftruncate(ch.fd, n)
        except OSError as exc:
            raise HardwareError(f"{ch.key}: writing {raw} to {ch.path} failed: "
                                f"{exc.strerror or exc}") from None
        if n != len(data):
            raise HardwareError(f"{ch.key}: short write to {ch.path} ({n} of {len(data)} "
                                f"bytes)")

    def _close(self) -> None:
        if self.buffer is not None:
            self.buffer.close()
            self.buffer = None
        for ch in (*self._in, *self._out):
            try:
                os.close(ch.fd)
            except OSError:
                pass
        self._in.clear()
        self._out.clear()
        self._slots.clear()
