"""Plant profile: a TOML file of every physical parameter, validated into frozen dataclasses.

The packaged ``default_profile.toml`` is the one profile every control method runs
against. A custom profile must be complete (same sections and keys; only ``[sensors]``,
the simulated sensors' errors, may be left out or partial); every error names the file,
the ``[section] key`` and the reason.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any

DEFAULT_PROFILE_NAME = "default_profile.toml"


class ProfileError(ValueError):
    """Invalid plant profile; the message names the file, the key and the reason."""


def _f(lo: float, hi: float, *, lo_open: bool = False, default: float | None = None) -> Any:
    meta = {"kind": "float", "lo": lo, "hi": hi, "lo_open": lo_open}
    if default is None:
        return field(metadata=meta)
    return field(default=default, metadata=meta)


def _i(lo: int, hi: int) -> Any:
    return field(metadata={"kind": "int", "lo": lo, "hi": hi, "lo_open": False})


def _fl(lo: float, hi: float, n_min: int, n_max: int, *, lo_open: bool = False) -> Any:
    return field(metadata={"kind": "floats", "lo": lo, "hi": hi, "lo_open": lo_open,
                           "n_min": n_min, "n_max": n_max})


@dataclass(frozen=True)
class TimingParams:
    """Control period [s] and number of internal integration sub-steps per period."""

    period_s: float = _f(1e-4, 0.1, lo_open=True)
    substeps: int = _i(1, 200)


@dataclass(frozen=True)
class PneumaticParams:
    """Proportional valve, chamber thermodynamics and PI pressure loop (both plants)."""

    supply_kpa: float = _f(50.0, 1000.0)
    atmosphere_kpa: float = _f(50.0, 120.0)
    air_temperature_k: float = _f(250.0, 350.0)
    gas_constant_j_per_kg_k: float = _f(280.0, 295.0)
    reference_density_kg_per_m3: float = _f(1.0, 1.4)
    sonic_conductance_m3_per_s_pa: float = _f(1e-11, 1e-7)
    critical_pressure_ratio: float = _f(0.0, 0.99)
    spool_time_constant_s: float = _f(0.0, 0.1, lo_open=True)
    alpha_in: float = _f(1.0, 1.4)
    alpha_out: float = _f(1.0, 1.4)
    alpha_volume: float = _f(1.0, 1.4)
    pi_kp_v_per_kpa: float = _f(0.0, 1.0, lo_open=True)
    pi_ki_v_per_kpa_s: float = _f(0.0, 10.0)
    valve_neutral_v: float = _f(0.0, 10.0)
    valve_span_v: float = _f(0.0, 10.0, lo_open=True)
    valve_min_v: float = _f(0.0, 10.0)
    valve_max_v: float = _f(0.0, 10.0)
    pressure_noise_std_kpa: float = _f(0.0, 10.0)
    command_max_kpa: float = _f(0.0, 1000.0, lo_open=True)


@dataclass(frozen=True)
class ActuatorParams:
    """Bending actuator: chamber, hysteresis, angle map, mechanics, bending sensor."""

    chamber_volume_ml: float = _f(1.0, 1000.0)
    play_thresholds_kpa: tuple[float, ...] = _fl(0.0, 200.0, 1, 8, lo_open=True)
    play_weights: tuple[float, ...] = _fl(0.0, 1.0, 1, 8, lo_open=True)
    friction_knee_kpa: float = _f(0.0, 400.0)
    angle_at_reference_deg: float = _f(1.0, 180.0)
    reference_pressure_kpa: float = _f(1.0, 1000.0)
    saturation_pressure_kpa: float = _f(1.0, 1e6)
    mechanical_time_constant_s: float = _f(0.0, 1.0, lo_open=True)
    angle_noise_std_deg: float = _f(0.0, 5.0)


@dataclass(frozen=True)
class ReservoirParams:
    """Dual-PAM reservoir: shared enclosed volume, friction, sealed passive chamber."""

    total_volume_ml: float = _f(1.0, 1000.0)
    active_min_volume_ml: float = _f(0.0, 1000.0, lo_open=True)
    active_compliance_ml_per_kpa: float = _f(0.0, 1.0, lo_open=True)
    active_line_volume_ml: float = _f(0.0, 1000.0)
    precharge_kpa: float = _f(0.0, 500.0)
    play_thresholds_kpa: tuple[float, ...] = _fl(0.0, 200.0, 1, 8, lo_open=True)
    play_weights: tuple[float, ...] = _fl(0.0, 1.0, 1, 8, lo_open=True)
    heat_capacity_ratio: float = _f(1.0, 1.67)
    thermal_time_constant_s: float = _f(0.0, 1e6)
    fixed_point_iterations: int = _i(1, 20)
    pressure_noise_std_kpa: float = _f(0.0, 10.0)


@dataclass(frozen=True)
class SensorParams:
    """Sensor errors of the simulated backend (optional section ``[sensors]``; default: none).

    What the simulated hardware reports is ``angle_gain * angle + angle_offset_deg`` for the
    bend sensor and ``pressure + offset`` for each pressure sensor: a rig's uncalibrated
    sensors, for ``prc-edge calibrate`` to find. The plants themselves do not see them.
    """

    angle_gain: float = _f(0.1, 10.0, lo_open=True, default=1.0)
    angle_offset_deg: float = _f(-90.0, 90.0, default=0.0)
    actuator_pressure_offset_kpa: float = _f(-100.0, 100.0, default=0.0)
    reservoir_input_pressure_offset_kpa: float = _f(-100.0, 100.0, default=0.0)
    reservoir_output_pressure_offset_kpa: float = _f(-100.0, 100.0, default=0.0)

    @property
    def identity(self) -> bool:
        return self == SensorParams()


@dataclass(frozen=True)
class Profile:
    """A complete, validated plant profile (``source`` is the file it came from)."""

    timing: TimingParams
    pneumatics: PneumaticParams
    actuator: ActuatorParams
    reservoir: ReservoirParams
    source: str = "<defaults>"
    sensors: SensorParams = SensorParams()


_SECTIONS: dict[str, type] = {
    "timing": TimingParams,
    "pneumatics": PneumaticParams,
    "actuator": ActuatorParams,
    "reservoir": ReservoirParams,
    "sensors": SensorParams,
}
OPTIONAL_SECTIONS = ("sensors",)  # missing: the dataclass's defaults


def _is_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _check_range(src: str, where: str, v: float, meta: dict[str, Any]) -> None:
    lo, hi = meta["lo"], meta["hi"]
    if not math.isfinite(v):
        raise ProfileError(f"{src}: {where}: value {v!r} is not finite")
    below = v <= lo if meta["lo_open"] else v < lo
    if below or v > hi:
        bracket = "(" if meta["lo_open"] else "["
        raise ProfileError(f"{src}: {where}: value {v!r} out of range {bracket}{lo}, {hi}]")


def _convert(src: str, where: str, raw: object, meta: dict[str, Any]) -> object:
    kind = meta["kind"]
    if kind == "int":
        if not isinstance(raw, int) or isinstance(raw, bool):
            raise ProfileError(f"{src}: {where}: expected an integer, got {type(raw).__name__}"
                               f" {raw!r}")
        _check_range(src, where, raw, meta)
        return raw
    if kind == "float":
        if not _is_number(raw):
            raise ProfileError(f"{src}: {where}: expected a number, got {type(raw).__name__}"
                               f" {raw!r}")
        _check_range(src, where, float(raw), meta)
        return float(raw)
    if not isinstance(raw, list) or not all(_is_number(x) for x in raw):
        raise ProfileError(f"{src}: {where}: expected a list of numbers, got {raw!r}")
    if not meta["n_min"] <= len(raw) <= meta["n_max"]:
        raise ProfileError(f"{src}: {where}: expected {meta['n_min']}..{meta['n_max']} "
                           f"values, got {len(raw)}")
    for i, x in enumerate(raw):
        _check_range(src, f"{where}[{i}]", float(x), meta)
    return tuple(float(x) for x in raw)


def _build(src: str, name: str, cls: type, table: object) -> Any:
    if not isinstance(table, dict):
        raise ProfileError(f"{src}: [{name}]: expected a table, got {type(table).__name__}")
    known = {f.name: f for f in fields(cls)}
    for key in table:
        if key not in known:
            raise ProfileError(f"{src}: [{name}] {key}: unknown key (known keys: "
                               f"{', '.join(known)})")
    values = {}
    for key, fld in known.items():
        if key not in table and name in OPTIONAL_SECTIONS:
            continue
        if key not in table:
            raise ProfileError(f"{src}: [{name}] {key}: missing key")
        values[key] = _convert(src, f"[{name}] {key}", table[key], dict(fld.metadata))
    return cls(**values)


def _cross_checks(src: str, p: Profile) -> None:
    def fail(where: str, reason: str) -> None:
        raise ProfileError(f"{src}: {where}: {reason}")

    pn = p.pneumatics
    if not pn.valve_min_v < pn.valve_neutral_v < pn.valve_max_v:
        fail("[pneumatics] valve_neutral_v", "must lie strictly between valve_min_v and "
             "valve_max_v")
    if pn.command_max_kpa >= pn.supply_kpa:
        fail("[pneumatics] command_max_kpa", "must be below supply_kpa (the loop cannot "
             "reach the supply pressure)")
    for sec in ("actuator", "reservoir"):
        s = getattr(p, sec)
        r, w = s.play_thresholds_kpa, s.play_weights
        if len(r) != len(w):
            fail(f"[{sec}] play_weights", f"needs one weight per threshold ({len(r)}), got "
                 f"{len(w)}")
        if any(b <= a for a, b in zip(r, r[1:], strict=False)):
            fail(f"[{sec}] play_thresholds_kpa", "must be strictly increasing")
        if abs(sum(w) - 1.0) > 1e-6:
            fail(f"[{sec}] play_weights", f"must sum to 1 (got {sum(w):.6g})")
    a = p.actuator
    if a.reference_pressure_kpa > pn.command_max_kpa:
        fail("[actuator] reference_pressure_kpa", "must not exceed [pneumatics] "
             "command_max_kpa")
    res = p.reservoir
    if res.active_min_volume_ml >= res.total_volume_ml:
        fail("[reservoir] active_min_volume_ml", "must be below total_volume_ml")
    v_max = res.active_min_volume_ml + res.active_compliance_ml_per_kpa * pn.command_max_kpa
    if v_max >= 0.9 * res.total_volume_ml:
        fail("[reservoir] active_compliance_ml_per_kpa", f"active volume could reach "
             f"{v_max:.3g} mL, leaving under 10 % of total_volume_ml to the passive PAM")
    if p.timing.period_s / p.timing.substeps > 0.002:
        fail("[timing] substeps", "sub-step period_s / substeps must be <= 2 ms for the "
             "pneumatics to integrate stably")


def parse_profile(data: dict[str, Any], source: str = "<dict>") -> Profile:
    """Validate an already-parsed TOML document; raise :class:`ProfileError` if invalid."""
    for key in data:
        if key not in _SECTIONS:
            raise ProfileError(f"{source}: [{key}]: unknown section (known sections: "
                               f"{', '.join(_SECTIONS)})")
    parts = {}
    for name, cls in _SECTIONS.items():
        if name not in data and name in OPTIONAL_SECTIONS:
            continue
        if name not in data:
            raise ProfileError(f"{source}: [{name}]: missing section")
        parts[name] = _build(source, name, cls, data[name])
    profile = Profile(**parts, source=source)
    _cross_checks(source, profile)
    return profile


def load_profile(path: str | Path | None = None) -> Profile:
    """Load and validate a plant profile.

    Parameters
    ----------
    path : str or Path, optional
        A TOML profile; the packaged ``edge/plants/default_profile.toml`` when omitted.

    Returns
    -------
    Profile
        Frozen dataclasses; ``Profile.source`` names the file.

    Raises
    ------
    ProfileError
        Unreadable file, TOML syntax error, unknown/missing section or key, wrong type,
        value out of range or inconsistent values; the message names file and key.
    """
    if path is None:
        res = resources.files("prc_control.edge.plants").joinpath(DEFAULT_PROFILE_NAME)
        source = f"prc_control.edge.plants/{DEFAULT_PROFILE_NAME}"
        text = res.read_text(encoding="utf-8")
    else:
        source = str(path)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as exc:
            raise ProfileError(f"{source}: cannot read: {exc.strerror or exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{source}: TOML syntax error: {exc}") from exc
    return parse_profile(data, source)


def profile_for_rate(rate_hz: float) -> str:
    """A copy of the default plant profile with ``timing.period_s = 1 / rate_hz`` (and as
    many integration sub-steps as keep each at <= 0.5 ms)."""
    import math
    import re
    import tempfile

    text = resources.files("prc_control.edge.plants").joinpath(DEFAULT_PROFILE_NAME).read_text()
    text = re.sub(r"(?m)^period_s\s*=\s*[0-9.eE+-]+", f"period_s = {1.0 / rate_hz!r}", text)
    # At least the profile's 10 sub-steps, and none longer than its 0.5 ms.
    substeps = max(10, math.ceil(1.0 / rate_hz / 5e-4 - 1e-9))
    text = re.sub(r"(?m)^substeps\s*=\s*[0-9]+", f"substeps = {substeps}", text)
    fh = tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False)
    fh.write(text)
    fh.close()
    return fh.name
