"""Sensor calibration files: what ``prc-edge calibrate`` writes and the hardware applies.

A calibration corrects the readings of one rig's sensors before anyone sees them
(``Hardware.read``, and the chamber pressures of the inner PI loop):

    angle_deg = scale * reading + offset_deg        (two-point, bend sensor)
    pressure_kpa = reading + offset_kpa             (zero offset, each pressure sensor)

The file (TOML) names the backend and the identity of every sensor it was made on (for
IIO the device and channel), the date, and the values. ``load_calibration`` checks all of
it against the hardware it is to correct: another sensor, a date in the future, a value
out of range or a missing key is an error naming the file, the key and the reason.
"""

from __future__ import annotations

import datetime as dt
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prc_control.edge.hardware.base import R_ANGLE, R_P_ACT, R_P_IN, R_P_OUT

SENSORS = ("angle", "p_out", "p_act", "p_in")
PRESSURES = {"p_out": R_P_OUT, "p_act": R_P_ACT, "p_in": R_P_IN}
SCALE_RANGE = (0.2, 5.0)        # a bend sensor off by more is miswired, not uncalibrated
ANGLE_OFFSET_MAX_DEG = 90.0
PRESSURE_OFFSET_MAX_KPA = 100.0
FUTURE_TOLERANCE_S = 3600.0     # clocks of a board and a laptop may disagree this much


class CalibrationError(ValueError):
    """A calibration file that does not fit; the message names file, key and reason."""


@dataclass(frozen=True)
class Calibration:
    """The corrections of one rig's sensors (see the module docstring)."""

    backend: str
    date: str
    sensors: dict[str, str]
    angle_scale: float = 1.0
    angle_offset_deg: float = 0.0
    offsets_kpa: dict[str, float] = field(default_factory=lambda: dict.fromkeys(PRESSURES,
                                                                                 0.0))
    tool: str = ""
    source: str = "<memory>"

    def coefficients(self, out: np.ndarray) -> None:
        """``out[i] = (gain, offset)`` per reading index: ``value = gain * raw + offset``."""
        out[:, 0], out[:, 1] = 1.0, 0.0
        out[R_ANGLE] = self.angle_scale, self.angle_offset_deg
        for name, i in PRESSURES.items():
            out[i, 1] = self.offsets_kpa[name]

    def to_toml(self, comment: str = "") -> str:
        """The file's text."""
        lines = [f"# {line}" for line in comment.splitlines()]
        lines += ["[calibration]", f"backend = {self.backend!r}", f"date = {self.date!r}",
                  f"tool = {self.tool!r}", "", "[sensors]"]
        lines += [f"{k} = {self.sensors[k]!r}" for k in SENSORS]
        lines += ["", "[angle]  # angle_deg = scale * reading + offset_deg",
                  f"scale = {self.angle_scale!r}", f"offset_deg = {self.angle_offset_deg!r}",
                  "", "[pressure]  # pressure_kpa = reading + offset"]
        lines += [f"{k}_offset_kpa = {self.offsets_kpa[k]!r}" for k in PRESSURES]
        return "\n".join(lines) + "\n"


def now_iso() -> str:
    """The current time, UTC, ISO 8601 to the second."""
    return dt.datetime.now(dt.UTC).replace(microsecond=0).isoformat()


def _get(src: str, data: dict, section: str, key: str, kind: type):
    table = data.get(section)
    if not isinstance(table, dict):
        raise CalibrationError(f"{src}: [{section}]: missing table")
    if key not in table:
        raise CalibrationError(f"{src}: [{section}] {key}: missing key")
    value = table[key]
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if not isinstance(value, kind) or isinstance(value, bool):
        raise CalibrationError(f"{src}: [{section}] {key}: expected {kind.__name__}, got "
                               f"{value!r}")
    if kind is float and not math.isfinite(value):
        raise CalibrationError(f"{src}: [{section}] {key}: {value!r} is not finite")
    return value


def _bounded(src: str, where: str, value: float, lo: float, hi: float) -> float:
    if not lo <= value <= hi:
        raise CalibrationError(f"{src}: {where}: {value:g} is out of range [{lo:g}, {hi:g}]")
    return value


def parse_calibration(data: dict, src: str) -> Calibration:
    """Validate a parsed calibration document (no hardware needed)."""
    known = {"calibration": {"backend", "date", "tool"}, "sensors": set(SENSORS),
             "angle": {"scale", "offset_deg"},
             "pressure": {f"{k}_offset_kpa" for k in PRESSURES}}
    for section, table in data.items():
        if section not in known:
            raise CalibrationError(f"{src}: [{section}]: unknown table (known: "
                                   f"{', '.join(known)})")
        for key in table if isinstance(table, dict) else ():
            if key not in known[section]:
                raise CalibrationError(f"{src}: [{section}] {key}: unknown key")
    date = _get(src, data, "calibration", "date", str)
    try:
        when = dt.datetime.fromisoformat(date)
    except ValueError:
        raise CalibrationError(f"{src}: [calibration] date: {date!r} is not an ISO 8601 "
                               f"date and time") from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=dt.UTC)
    ahead_s = (when - dt.datetime.now(dt.UTC)).total_seconds()
    if ahead_s > FUTURE_TOLERANCE_S:
        raise CalibrationError(f"{src}: [calibration] date: {date} is in the future (is "
                               f"this board's clock set?)")
    scale = _bounded(src, "[angle] scale", _get(src, data, "angle", "scale", float),
                     *SCALE_RANGE)
    offset = _bounded(src, "[angle] offset_deg", _get(src, data, "angle", "offset_deg",
                                                      float),
                      -ANGLE_OFFSET_MAX_DEG, ANGLE_OFFSET_MAX_DEG)
    offsets = {k: _bounded(src, f"[pressure] {k}_offset_kpa",
                           _get(src, data, "pressure", f"{k}_offset_kpa", float),
                           -PRESSURE_OFFSET_MAX_KPA, PRESSURE_OFFSET_MAX_KPA)
               for k in PRESSURES}
    return Calibration(backend=_get(src, data, "calibration", "backend", str), date=date,
                       sensors={k: _get(src, data, "sensors", k, str) for k in SENSORS},
                       angle_scale=scale, angle_offset_deg=offset, offsets_kpa=offsets,
                       tool=str(data["calibration"].get("tool", "")), source=src)


def check_against(cal: Calibration, backend: str, sensors: dict[str, str]) -> None:
    """The calibration was made on these sensors of this backend, or an error says which
    differs."""
    src = cal.source
    if cal.backend != backend:
        raise CalibrationError(f"{src}: [calibration] backend: made on {cal.backend!r}, the "
                               f"configuration runs {backend!r}")
    for key in SENSORS:
        if cal.sensors[key] != sensors.get(key):
            raise CalibrationError(f"{src}: [sensors] {key}: calibrated on "
                                   f"{cal.sensors[key]!r}, the configuration reads "
                                   f"{sensors.get(key)!r}; calibrate again "
                                   f"(prc-edge calibrate)")


def load_calibration(path: str | Path, hw) -> Calibration:
    """Read, validate and check ``path`` against the (unconfigured) hardware ``hw``."""
    src = str(path)
    try:
        data = tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise CalibrationError(f"{src}: file not found (run prc-edge calibrate to make "
                               f"it)") from None
    except OSError as exc:
        raise CalibrationError(f"{src}: cannot read: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"{src}: not valid TOML: {exc}") from None
    cal = parse_calibration(data, src)
    check_against(cal, hw.name, hw.sensor_ids())
    return cal
