"""Edge configuration: schema, defaults and strict validation of a TOML file.

The edge's own (the host sees it through ``get_config``); its ``[controller]`` section is
derived from ``ControllerConfig``.

Every key has a type, a default and a range (or a set of choices). ``load_config`` rejects
unknown keys, wrong types and out-of-range values with one message per problem naming the
file, the dotted key and the reason, and returns a plain nested dict with every default
filled in. The schema is also the contract of the bridge's get/set configuration command.
"""

from __future__ import annotations

import copy
import difflib
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from prc_control.edge.control.controller import ControllerConfig
from prc_control.shared import seeds
from prc_control.shared.protocol import DEFAULT_PREFIX, check_chunk
from prc_control.shared.text import MAX_SHOWN, brief

MAX_PROBLEMS = 10  #: problems listed in one error; the rest are counted


class ConfigError(ValueError):
    """One or more problems in a configuration; ``problems`` lists them."""

    def __init__(self, source: str, problems: list[str]) -> None:
        self.source = source
        self.problems = problems
        super().__init__(f"{source}: invalid configuration:\n  " + "\n  ".join(problems))


@dataclass(frozen=True)
class Key:
    """One configuration key: type, default, bounds or choices, and what it means."""

    kind: type
    default: Any
    lo: float | None = None
    hi: float | None = None
    choices: tuple | None = None
    doc: str = ""


INF = math.inf
_KINDS = {"int": int, "float": float, "str": str, "bool": bool}


def controller_section() -> dict[str, Key]:
    """The ``[controller]`` keys: the fields of ``ControllerConfig`` that a configuration
    may set, with their names, defaults and ranges (defined there, once)."""
    return {f.name: Key(_KINDS[f.type], f.default, f.metadata["lo"], f.metadata["hi"],
                        f.metadata["choices"], f.metadata["doc"])
            for f in fields(ControllerConfig) if f.metadata["config"]}


CHANNEL = {
    "device": Key(str, "", doc="IIO device directory name, e.g. iio:device0"),
    "channel": Key(str, "", doc="sysfs attribute, e.g. in_voltage0_raw or out_voltage0_raw"),
    "gain": Key(float, 1.0, -1e9, 1e9, doc="physical = gain * raw + offset (ADC); "
                                          "raw = (physical - offset) / gain (DAC)"),
    "offset": Key(float, 0.0, -1e9, 1e9),
    "raw_min": Key(int, 0, -(2 ** 31), 2 ** 31 - 1, doc="DAC raw clamp"),
    "raw_max": Key(int, 4095, -(2 ** 31), 2 ** 31 - 1, doc="DAC raw clamp"),
}

#: One output valve (hardware.outputs.actuator / .reservoir): its mode and its PI loop.
OUTPUT = {
    "mode": Key(str, "regulator", choices=("regulator", "flow_valve"),
                doc="regulator: the output is the pressure set-point (kPa); flow_valve: the "
                    "edge's PI loop drives the valve in volts from the chamber's pressure"),
    "kp_v_per_kpa": Key(float, 5e-2, 0.0, 10.0, doc="PI P gain, V/kPa (paper Sec. 5)"),
    "ki_v_per_kpa_s": Key(float, 5e-4, 0.0, 1000.0, doc="PI I gain, V/(kPa s) (paper Sec. 5)"),
    "neutral_v": Key(float, 5.0, -10.0, 10.0, doc="valve closed (Festo MPYE: 5 V)"),
    "min_v": Key(float, 0.0, -10.0, 10.0, doc="lowest voltage written"),
    "max_v": Key(float, 10.0, -10.0, 10.0, doc="highest voltage written"),
    "vent_v": Key(float, 0.0, -10.0, 10.0, doc="vent: spool open to exhaust (MPYE: 0 V)"),
    "preset": Key(str, "", doc="a valve preset filling the keys not given "
                               "(edge/hardware/presets.py: festo_mpye5)"),
}
#: One signal of a rig of devices (hardware.rig.signals.<signal>, edge/hardware/rig.py).
RIG_SIGNAL = {
    "device": Key(str, "", doc="device name in hardware.rig.devices; empty: no such sensor "
                               "(p_act, p_in only)"),
    "channel": Key(int, 0, 0, 255, doc="the device's channel number"),
    "preset": Key(str, "", doc="datasheet preset filling gain, offset and unit "
                               "(edge/hardware/presets.py)"),
    "gain": Key(float, 1.0, -1e9, 1e9, doc="physical = gain * raw + offset"),
    "offset": Key(float, 0.0, -1e9, 1e9),
    "unit": Key(str, "", choices=("", "deg", "kPa", "V"),
                doc="the physical unit, checked against the signal and output mode"),
}
RIG_SIGNALS = ("angle", "p_out", "p_act", "p_in", "actuator", "reservoir")
#: IIO triggered-buffer capture of the ADC inputs (hardware.iio.buffer).
IIO_BUFFER = {
    "enabled": Key(bool, False, doc="read the inputs from the triggered buffer "
                                    "(/dev/iio:deviceN), not one sysfs conversion per read"),
    "device": Key(str, "", doc="IIO device of the buffer; empty: the bend sensor's device"),
    "dev_dir": Key(str, "/dev", doc="directory of the character device iio:deviceN"),
    "trigger": Key(str, "", doc="written to trigger/current_trigger; empty: left as it is"),
    "length": Key(int, 64, 2, 1_000_000, doc="buffer/length, scans"),
    "max_stale_reads": Key(int, 3, 0, 1_000_000,
                           doc="reads in a row without a new scan before the inputs read NaN"),
}

SCHEMA: dict[str, Any] = {
    "device": {
        "name": Key(str, "edge-1", doc="device name, one key chunk: letters, digits, - and _"),
    },
    "loop": {
        "rate_hz": Key(float, 200.0, 1.0, 1000.0, doc="control rate"),
        "spin_us": Key(float, 200.0, 0.0, 2000.0, doc="busy-wait before each deadline"),
        "phase_us": Key(float, -1.0, -1.0, 1_000_000.0,
                        doc="deadlines at CLOCK_MONOTONIC multiples of the period plus this "
                            "offset; -1: one period after start"),
        "realtime": Key(bool, True, doc="try SCHED_FIFO, affinity, mlockall, gc.freeze"),
        "prewarm": Key(bool, True, doc="run a shadow cycle before each deadline (warm caches)"),
        "prewarm_lead_us": Key(float, 300.0, 0.0, 5000.0,
                               doc="start the shadow cycle at least this long before the spin"),
        "priority": Key(int, 80, 1, 99, doc="SCHED_FIFO priority"),
        "cpu": Key(int, -1, -1, 1023, doc="pin the control thread to this CPU; -1: no pinning"),
        "lock_memory": Key(bool, True, doc="mlockall(MCL_CURRENT|MCL_FUTURE|MCL_ONFAULT)"),
        "cpu_latency_us": Key(int, 0, -1, 1_000_000,
                              doc="PM QoS wake-up latency request (/dev/cpu_dma_latency); -1 off"),
        "max_consecutive_overruns": Key(int, 20, 0, 1_000_000,
                                        doc="fault after this many overrun cycles in a row; 0 off"),
    },
    "controller": controller_section(),
    "learning": {
        "state_dir": Key(str, "", doc="directory of the learned-state files (warm start); "
                                      "empty: systemd's $STATE_DIRECTORY if set, else "
                                      "nothing saved or loaded"),
        "warm_start": Key(bool, True, doc="load the state of the same configuration on arm"),
        "save_interval_s": Key(float, 60.0, 0.0, 1e6,
                               doc="save while running every this many seconds; 0: only "
                                   "on stop, disarm, shutdown and a fault of the host, "
                                   "network or timing"),
    },
    "supervisor": {
        "reference_timeout_s": Key(float, 0.5, 0.0, 60.0, doc="underrun longer than this faults"),
        "angle_min_deg": Key(float, -10.0, -360.0, 360.0),
        "angle_max_deg": Key(float, 90.0, -360.0, 360.0),
        "pressure_min_kpa": Key(float, -20.0, -200.0, 2000.0, doc="reservoir P_out range"),
        "pressure_max_kpa": Key(float, 450.0, -200.0, 2000.0),
        "stuck_cycles": Key(int, 400, 0, 10_000_000,
                            doc="identical sensor readings for this many cycles fault; 0 off"),
        "rls_policy": Key(str, "fault", choices=("fault", "reset"),
                          doc="on RLS divergence: latch a fault, or reset the readout"),
        "rls_weight_limit": Key(float, 1e6, 1e-9, INF, doc="max |w| before divergence"),
        "safe_pressure_kpa": Key(float, 0.0, -100.0, 1000.0, doc="vent command"),
    },
    "reference": {
        "buffer_samples": Key(int, 8192, 64, 10_000_000, doc="ring of reference samples"),
        "source": Key(str, "", doc="local source, the host's --reference grammar: "
                                   "sine:freq=..,min=..,max=.., step:.., csv:PATH, ..."),
    },
    "telemetry": {
        "ring_records": Key(int, 65536, 256, 100_000_000),
        "record": Key(str, "", doc="file that stores every telemetry record"),
    },
    "zenoh": {
        "enabled": Key(bool, True, doc="run the zenoh bridge (references, telemetry, commands)"),
        "config_file": Key(str, "", doc="zenoh JSON5 configuration; empty: a loopback peer"),
        "listen": Key(list, [], doc="endpoints to listen on; empty with no file: "
                                    "tcp/127.0.0.1:7447; empty with a file: the file's"),
        "connect": Key(list, [], doc="endpoints to connect to"),
        "prefix": Key(str, DEFAULT_PREFIX, doc="key prefix: <prefix>/<device>/..."),
        "telemetry_batch": Key(int, 10, 1, 1000, doc="cycles per telemetry message"),
        "status_period_s": Key(float, 0.2, 0.01, 60.0, doc="status publication period (wall)"),
        "wake_on_reference": Key(bool, True,
                                 doc="wake the loop when a reference chunk arrives"),
        "max_messages_per_cycle": Key(int, 8, 1, 1000,
                                      doc="reference messages and commands handled per cycle"),
    },
    "ros2": {
        "enabled": Key(bool, False, doc="be a ROS 2 participant through rmw_zenoh's "
                                        "conventions (docs/ros2.md); needs zenoh.enabled"),
        "domain_id": Key(int, 0, 0, 232, doc="ROS_DOMAIN_ID: the first chunk of every key"),
        "namespace": Key(str, "", doc="node namespace, e.g. lab (or /lab); empty: the root"),
        "distro": Key(str, "jazzy", choices=("humble", "jazzy", "kilted", "rolling"),
                      doc="type-hash rules: humble writes TypeHashNotSupported, the "
                          "others RIHS01 hashes"),
        "mode": Key(str, "client", choices=("client", "peer"),
                    doc="zenoh mode of the ROS session: client (rmw_zenohd forwards "
                        "everything to a client) or peer"),
        "connect": Key(list, ["tcp/127.0.0.1:7447"],
                       doc="the ROS computer's router (ros2 run rmw_zenoh_cpp rmw_zenohd)"),
        "joint_states": Key(str, "batch", choices=("batch", "cycle"),
                            doc="batch: one JointState per telemetry batch (its last "
                                "cycle); cycle: one per control cycle"),
    },
    "hardware": {
        "backend": Key(str, "sim", doc="sim, iio, rig (a rig of devices: hardware.rig), or a "
                                       "plug-in of the entry-point group "
                                       "prc_control.hardware (its section: hardware.<name>)"),
        "calibration": Key(str, "", doc="sensor calibration file (prc-edge calibrate "
                                        "writes it); empty: readings as the backend gives"),
        "outputs": {"actuator": OUTPUT, "reservoir": OUTPUT},
        "pressure_loop": {
            "rate_multiple": Key(int, 5, 1, 50,
                                 doc="flow valves: PI updates per control period (5: 1 kHz "
                                     "inside 200 Hz)"),
        },
        "sim": {
            "time_scale": Key(float, 1.0, 0.01, 1000.0, doc="simulated seconds per wall second"),
            "seed": Key(int, 0, 0, 2 ** 31 - 1),
            "profile": Key(str, "", doc="plant profile TOML; empty: built-in"),
            "faults": Key(list, [], doc="injected faults KIND@START_S[+DURATION_S][:VALUE]"),
            "coupling": Key(float, 0.0, -0.5, 0.5,
                            doc="a shared body (channels of one group): this channel's bend "
                                "sensor sees this fraction of the mean true bend of the "
                                "group's other channels, deg/deg (0: independent)"),
        },
        "iio": {
            "root": Key(str, "/sys/bus/iio/devices"),
            "bend_angle": CHANNEL,
            "reservoir_pressure": CHANNEL,
            "actuator_valve": CHANNEL,
            "reservoir_valve": CHANNEL,
            "actuator_pressure": CHANNEL,
            "reservoir_input_pressure": CHANNEL,
            "buffer": IIO_BUFFER,
        },
        "rig": {  # the devices' tables come from the file (edge/hardware/rig_config.py)
            "signals": {name: RIG_SIGNAL for name in RIG_SIGNALS},
            "devices": {},
        },
    },
}
BUILTIN_SECTIONS = ("sim", "iio", "rig")


def defaults(schema: dict | None = None) -> dict:
    """A nested dict of every default."""
    schema = SCHEMA if schema is None else schema
    return {k: defaults(v) if isinstance(v, dict) else _copy(v.default) for k, v in schema.items()}


def _copy(value: Any) -> Any:
    return list(value) if isinstance(value, list) else value


def _check_value(key: Key, value: Any, path: str) -> str | None:
    if key.kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    if key.kind is not float and key.kind is not bool and isinstance(value, bool):
        return f"{path}: expected {key.kind.__name__}, got bool {value!r}"
    if not isinstance(value, key.kind):
        return f"{path}: expected {key.kind.__name__}, got {type(value).__name__} {brief(value)}"
    if key.kind is float and math.isnan(value):
        return f"{path}: nan is not allowed"
    if key.choices is not None and value not in key.choices:
        return f"{path}: {brief(value)} is not one of {', '.join(map(str, key.choices))}"
    if key.lo is not None and value < key.lo or key.hi is not None and value > key.hi:
        return f"{path}: {brief(value)} is out of range [{key.lo:g}, {key.hi:g}]"
    if key.kind is list and not all(isinstance(v, str) for v in value):
        return f"{path}: expected a list of strings"
    return None


def _known_hint(name: object, section: dict) -> str:
    """The keys of ``section`` an unknown ``name`` may have meant: all of a small section,
    else the closest few and how many there are (an error stays one readable line)."""
    keys = sorted(section)
    if len(keys) <= 8:
        return f"known here: {', '.join(keys)}"
    close = difflib.get_close_matches(str(name)[:MAX_SHOWN], keys, n=3, cutoff=0.5)
    near = f"closest: {', '.join(close)}; " if close else ""
    return f"{near}{len(keys)} keys known here, each in deploy/edge.toml"


def merge(base: dict, data: dict, schema: dict | None = None, prefix: str = "") -> list[str]:
    """Validate ``data`` against ``schema`` and merge it into ``base`` in place.

    Returns the list of problems (empty when everything was accepted). Nothing of a
    section with a problem is merged partially: ``base`` changes only when all is valid.
    """
    schema = SCHEMA if schema is None else schema
    problems: list[str] = []
    staged: list[tuple[dict, str, Any]] = []

    def walk(sch: dict, dat: dict, dst: dict, pre: str) -> None:
        for name, value in dat.items():
            path = f"{pre}{name[:MAX_SHOWN] if isinstance(name, str) else brief(name)}"
            if name not in sch:
                problems.append(f"{path}: unknown key ({_known_hint(name, sch)})")
                continue
            spec = sch[name]
            if isinstance(spec, dict):
                if not isinstance(value, dict):
                    problems.append(f"{path}: expected a table, got {type(value).__name__}")
                    continue
                walk(spec, value, dst[name], path + ".")
                continue
            msg = _check_value(spec, value, path)
            if msg:
                problems.append(msg)
            else:
                staged.append((dst, name, float(value) if spec.kind is float else value))

    walk(schema, data, base, prefix)
    if len(problems) > MAX_PROBLEMS:
        problems[MAX_PROBLEMS:] = [f"(+{len(problems) - MAX_PROBLEMS} more problems)"]
    if not problems:
        for dst, name, value in staged:
            dst[name] = value
    return problems


def cross_checks(cfg: dict, rig_signals: bool = True) -> list[str]:
    """Constraints between keys; ``rig_signals`` false leaves a rig's signal map to
    ``check_channels`` (an edge of several channels checks each channel's map)."""
    out = []
    c, s = cfg["controller"], cfg["supervisor"]
    if not c["u_min_kpa"] < c["u_max_kpa"]:
        out.append("controller.u_min_kpa must be < controller.u_max_kpa")
    if not s["angle_min_deg"] < s["angle_max_deg"]:
        out.append("supervisor.angle_min_deg must be < supervisor.angle_max_deg")
    if not s["pressure_min_kpa"] < s["pressure_max_kpa"]:
        out.append("supervisor.pressure_min_kpa must be < supervisor.pressure_max_kpa")
    if cfg["reference"]["buffer_samples"] < 2 * (c["lookahead"] + 1):
        out.append("reference.buffer_samples must hold at least twice lookahead + 1 samples")
    if cfg["zenoh"]["telemetry_batch"] * 2 > cfg["telemetry"]["ring_records"]:
        out.append("zenoh.telemetry_batch must be at most half of telemetry.ring_records")
    phase_us, period_us = cfg["loop"]["phase_us"], 1e6 / cfg["loop"]["rate_hz"]
    if phase_us >= period_us:
        out.append(f"loop.phase_us: {phase_us:g} must be below the period, {period_us:g} us "
                   f"(or -1)")
    from prc_control.shared.endpoints import check_endpoint

    for key in ("listen", "connect"):
        for i, endpoint in enumerate(cfg["zenoh"][key]):
            try:
                check_endpoint(endpoint, f"zenoh.{key}[{i}]")
            except ValueError as exc:
                out.append(str(exc))
    out += ros2_checks(cfg)
    name = cfg["device"]["name"]
    if not name or not all(ch.isascii() and (ch.isalnum() or ch in "-_") for ch in name):
        out.append(f"device.name: {name!r} must be non-empty letters, digits, '-' or '_'")
    out += hardware_checks(cfg["hardware"], cfg["loop"]["rate_hz"])
    if cfg["hardware"]["backend"] == "rig":
        from prc_control.edge.hardware.rig_config import rig_checks

        out += rig_checks(cfg, signals=rig_signals)
    return out


def ros2_checks(cfg: dict) -> list[str]:
    """The ``[ros2]`` section: a legal namespace, its endpoints, and zenoh to carry it."""
    ros = cfg["ros2"]
    if not ros["enabled"]:
        return []
    from prc_control.shared.endpoints import check_endpoint
    from prc_control.shared.ros2.names import RosNameError, check_namespace, node_name

    out = []
    try:
        check_namespace(ros["namespace"])
    except RosNameError as exc:
        out.append(f"ros2.namespace: {exc}")
    try:
        node_name(cfg["device"]["name"])
    except RosNameError as exc:
        out.append(f"device.name: {exc} (with ros2.enabled)")
    if not cfg["zenoh"]["enabled"]:
        out.append("ros2.enabled: needs zenoh.enabled = true (commands share its path)")
    if ros["mode"] == "client" and not ros["connect"]:
        out.append("ros2.connect: a client needs a router to connect to (rmw_zenohd)")
    for i, endpoint in enumerate(ros["connect"]):
        try:
            check_endpoint(endpoint, f"ros2.connect[{i}]")
        except ValueError as exc:
            out.append(str(exc))
    return out


def hardware_checks(hw: dict, rate_hz: float) -> list[str]:
    """Constraints between the keys of the output stage (hardware.outputs, pressure_loop)."""
    out = []
    for name, o in hw["outputs"].items():
        key = f"hardware.outputs.{name}"
        if not o["min_v"] < o["neutral_v"] < o["max_v"]:
            out.append(f"{key}.neutral_v: {o['neutral_v']:g} V must lie strictly between "
                       f"min_v {o['min_v']:g} V and max_v {o['max_v']:g} V")
        if not o["min_v"] <= o["vent_v"] <= o["max_v"]:
            out.append(f"{key}.vent_v: {o['vent_v']:g} V is outside [min_v, max_v]")
        elif o["vent_v"] == o["neutral_v"]:
            out.append(f"{key}.vent_v: {o['vent_v']:g} V is the neutral voltage: it closes "
                       f"the valve and holds the pressure instead of venting")
    multiple = hw["pressure_loop"]["rate_multiple"]
    flow = any(o["mode"] == "flow_valve" for o in hw["outputs"].values())
    if flow and multiple * rate_hz > 10_000.0:
        out.append(f"hardware.pressure_loop.rate_multiple: {multiple} x loop.rate_hz "
                   f"{rate_hz:g} = {multiple * rate_hz:g} Hz is above 10 kHz")
    return out


def schema_for(data: dict) -> tuple[dict, type | None]:
    """The schema that validates ``data``: with a plug-in backend, ``SCHEMA`` plus the
    plug-in's own section ``hardware.<name>``, and the plug-in's class (else None).

    Raises
    ------
    prc_control.shared.backends.BackendError
        The named backend is not installed or not usable.
    """
    hw = data.get("hardware")
    name = hw.get("backend") if isinstance(hw, dict) else None
    if name == "rig":
        return rig_schema(data), None
    if not isinstance(name, str) or name in BUILTIN_SECTIONS:
        return SCHEMA, None  # a wrong type is merge's to report
    from prc_control.shared.backends import BackendError, find_backend

    if name in SCHEMA["hardware"]:
        raise BackendError(f"hardware.backend: {name!r} names a section of the hardware "
                           f"table, not a backend")
    cls = find_backend(name)
    bad = _not_keys(cls.CONFIG_SCHEMA, f"hardware.{name}.")
    if bad:
        raise BackendError(f"hardware.backend: plug-in {name!r}: CONFIG_SCHEMA entries "
                           f"{', '.join(bad)} are not prc_control.edge.runtime.config.Key")
    schema = dict(SCHEMA)
    schema["hardware"] = {**SCHEMA["hardware"], name: cls.CONFIG_SCHEMA}
    return schema, cls


def rig_schema(data: dict) -> dict:
    """``SCHEMA`` with the devices of a rig's file: each ``backend`` plus its kind's keys
    (``edge/hardware/rig_config.py``), and the sections of the plug-ins it names."""
    from prc_control.edge.hardware.rig_config import WRAPPED_BUILTIN, rig_devices
    from prc_control.shared.backends import BackendError, find_backend

    hw = {**SCHEMA["hardware"], "rig": {**SCHEMA["hardware"]["rig"], "devices": {}}}
    for name, (backend, specs) in rig_devices(data).items():
        where = f"hardware.rig.devices.{name}"
        entry = {"backend": Key(str, "", doc="contec, bendlabs, loopback, sim, iio or a "
                                             "plug-in backend")}
        if specs is not None:
            entry.update({k: Key(*v) for k, v in specs.items()})
        elif backend and backend not in WRAPPED_BUILTIN:
            if backend in SCHEMA["hardware"]:
                raise BackendError(f"{where}.backend: {backend!r} cannot be a device")
            hw[backend] = find_backend(backend, f"{where}.backend").CONFIG_SCHEMA
        hw["rig"]["devices"][name] = entry
    return {**SCHEMA, "hardware": hw}


def rig_plugin_checks(cfg: dict) -> list[str]:
    """The own checks of each plug-in backend that is a device of the rig."""
    from prc_control.edge.hardware.rig_config import WRAPPED_BUILTIN, device_kinds
    from prc_control.shared.backends import find_backend

    out: list[str] = []
    for table in cfg["hardware"]["rig"]["devices"].values():
        name = table["backend"]
        if name and name not in WRAPPED_BUILTIN and name not in device_kinds():
            out += plugin_checks(find_backend(name), name, cfg["hardware"][name])
    return out


def _not_keys(schema: dict, prefix: str) -> list[str]:
    bad = []
    for key, spec in schema.items():
        if isinstance(spec, dict):
            bad += _not_keys(spec, f"{prefix}{key}.")
        elif not isinstance(spec, Key):
            bad.append(f"{prefix}{key}")
    return bad


def plugin_checks(cls: type, name: str, section: dict) -> list[str]:
    """The plug-in's own checks of its (type-checked) section, each naming its key."""
    try:
        found = list(cls.check_config(section))
    except Exception as exc:  # the plug-in's code: report, never crash the loader
        return [f"hardware.{name}: the backend's check_config raised "
                f"{type(exc).__name__}: {exc}"]
    where = f"hardware.{name}"
    return [p if str(p).startswith(where) else f"{where}: {p}" for p in map(str, found)]


# ---- actuator channels ([channels.<name>]; edge/runtime/channels.py builds them) --------
DEFAULT_GROUP = "body"   #: the group of a channel that names none: the whole robot
MAX_CHANNELS = 64        #: one loop's channels (each costs a cycle's compute and memory)
#: The tables a channel may override, and where each lives in the edge configuration.
CHANNEL_OVERRIDES = {"controller": ("controller",), "supervisor": ("supervisor",),
                     "sim": ("hardware", "sim"), "signals": ("hardware", "rig", "signals")}
#: Overrides whose table replaces the edge's (from the defaults) instead of amending it: a
#: channel's own signal map inherits nothing of [hardware.rig.signals].
REPLACING = ("signals",)
MULTI_CHANNEL_BACKENDS = ("sim", "rig")


def shorthand(n: int) -> dict:
    """``[channels]`` for ``--channels N``: ``ch1`` .. ``chN`` in the default group."""
    if not 1 <= n <= MAX_CHANNELS:
        raise ValueError(f"--channels {n}: must be in [1, {MAX_CHANNELS}]")
    return {} if n == 1 else {f"ch{i + 1}": {} for i in range(n)}


def apply_shorthand(cfg: dict, n: int) -> None:
    """``--channels N`` into ``cfg`` (``ValueError`` naming the problem; ``cfg`` is left
    as it was then)."""
    if cfg.get("channels"):
        raise ValueError(f"--channels {n}: the configuration declares its channels "
                         f"already ({', '.join(cfg['channels'])})")
    table = shorthand(n)
    problems = check_channels(table, cfg, SCHEMA)
    if problems:
        raise ValueError(f"--channels {n}: {'; '.join(problems)}")
    cfg["channels"] = table


def check_channels(data: object, cfg: dict, schema: dict) -> list[str]:
    """Problems of a ``[channels]`` table against the edge configuration ``cfg`` (already
    merged) and its ``schema``; empty when each channel's configuration is valid."""
    if not isinstance(data, dict):
        return [f"channels: expected a table of [channels.<name>], got "
                f"{type(data).__name__}"]
    if len(data) > MAX_CHANNELS:
        return [f"channels: {len(data)} channels, at most {MAX_CHANNELS}"]
    problems: list[str] = []
    backend = cfg["hardware"]["backend"]
    if data and backend not in MULTI_CHANNEL_BACKENDS:
        problems.append(f"channels: {len(data)} channels need hardware.backend = \"sim\" "
                        f"or \"rig\" (got {backend!r}): a backend of one actuator; map "
                        f"each channel's signals on a rig of devices (hardware.rig)")
    if data:  # one ROS 2 joint per channel (docs/ros2.md)
        from prc_control.shared.ros2.names import joint_problems

        problems += joint_problems(data, cfg["ros2"]["enabled"])
    mines: dict[str, dict] = {}
    coupled: dict[str, list[str]] = {}  # group -> its channels; * marks a coupled one
    for index, (name, table) in enumerate(data.items()):
        where = f"channels.{name}"
        try:
            check_chunk(str(name), "channel name")
        except ValueError as exc:
            problems.append(f"{where}: {exc}")
            continue
        if not isinstance(table, dict):
            problems.append(f"{where}: expected a table, got {type(table).__name__}")
            continue
        mine_problems = _key_problems(where, table)
        if "signals" in table and backend != "rig":
            mine_problems.append(f"{where}.signals: a channel's signal map is for "
                                 f"hardware.backend = \"rig\" (got {backend!r})")
        if not mine_problems:
            mine = channel_cfg(cfg, index)
            mine_problems = apply_channel_overrides(mine, table, schema, f"{where}.")
            if not mine_problems:
                mine_problems = [f"{where}: {p}" for p in cross_checks(mine, False)]
            mines[str(name)] = mine
            group = table.get("group", DEFAULT_GROUP)
            coupled.setdefault(group, []).append(
                ("*" if mine["hardware"]["sim"]["coupling"] else "") + str(name))
        problems += mine_problems
    if data and backend == "rig" and not problems:
        from prc_control.edge.hardware.rig_config import channel_signal_checks

        problems = channel_signal_checks(cfg, data, mines)
    return problems + coupling_problems(coupled, cfg)


def coupling_problems(groups: dict[str, list[str]], cfg: dict) -> list[str]:
    """A coupled channel (``hardware.sim.coupling``, marked ``*`` in ``groups``) needs a
    simulated body: the sim backend and another channel in its group."""
    out = []
    if not groups and cfg["hardware"]["sim"]["coupling"]:
        out.append("hardware.sim.coupling: couples the channels of a group; this edge has "
                   "one channel (declare [channels.<name>] tables, or set it to 0)")
    for group, names in groups.items():
        for name in (n[1:] for n in names if n.startswith("*")):
            if len(names) < 2:
                out.append(f"channels.{name}: hardware.sim.coupling: group {group!r} has no "
                           f"other channel to couple to")
            elif cfg["hardware"]["backend"] != "sim":
                out.append(f"channels.{name}: hardware.sim.coupling: a simulated body needs "
                           f"hardware.backend = \"sim\"")
    return out


def apply_channel_overrides(mine: dict, table: dict, schema: dict,
                            prefix: str = "") -> list[str]:
    """Merge one ``[channels.<name>]`` table's overrides into ``mine`` (the channel's
    copy of the edge configuration); problems, each key named from ``prefix``. A
    ``signals`` table is the channel's whole signal map: its presets are filled and it
    starts from the defaults, not from ``[hardware.rig.signals]``."""
    from prc_control.edge.hardware.presets import apply_signal_presets

    out: list[str] = []
    for key, path in CHANNEL_OVERRIDES.items():
        if key not in table:
            continue
        if not isinstance(table[key], dict):
            out.append(f"{prefix}{key}: expected a table, got {type(table[key]).__name__}")
            continue
        sch = tree_at(schema, path)
        if key in REPLACING:
            parent = tree_at(mine, path[:-1])
            parent[path[-1]] = defaults(sch)
            out += apply_signal_presets(table[key], f"{prefix}{key}")
        if not out:
            out += merge(tree_at(mine, path), table[key], sch, f"{prefix}{key}.")
    return out


def _key_problems(where: str, table: dict) -> list[str]:
    out = []
    for key, value in table.items():
        if key == "group":
            try:
                check_chunk(value if isinstance(value, str) else "", "group")
            except ValueError:
                out.append(f"{where}.group: {value!r}: a name of letters, digits, '-' and "
                           f"'_'")
        elif key not in CHANNEL_OVERRIDES and key != "joint":  # joint: joint_problems
            out.append(f"{where}.{key}: unknown key (known here: group, joint, "
                       f"{', '.join(CHANNEL_OVERRIDES)})")
    return out


def channel_cfg(cfg: dict, index: int) -> dict:
    """The edge configuration as channel ``index`` starts from (before its overrides): a
    copy without ``channels``, its simulated plant seeded apart (``seeds.channel_seed``)."""
    mine = copy.deepcopy({k: v for k, v in cfg.items() if k != "channels"})
    mine["hardware"]["sim"]["seed"] = seeds.channel_seed(cfg["hardware"]["sim"]["seed"],
                                                         index)
    return mine


def tree_at(tree: dict, path: tuple[str, ...]) -> dict:
    for part in path:
        tree = tree[part]
    return tree


def load_config(path: str | Path | None) -> dict:
    """Read and validate a TOML file; ``None`` gives the defaults."""
    cfg = defaults()
    if path is None:
        cfg["channels"] = {}  # as a file without [channels] gives
        return cfg
    source = str(path)
    try:
        data = tomllib.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ConfigError(source, ["file not found"]) from None
    except OSError as exc:
        raise ConfigError(source, [f"cannot read: {exc.strerror}"]) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(source, [f"not valid TOML: {exc}"]) from None
    from prc_control.edge.hardware.presets import apply_presets
    from prc_control.shared.backends import BackendError

    try:
        schema, plugin = schema_for(data)
    except BackendError as exc:
        raise ConfigError(source, [str(exc)]) from None
    if schema is not SCHEMA:
        cfg = defaults(schema)
    channels = data.pop("channels", {})  # a table of names: checked against the merged file
    problems = apply_presets(data) or merge(cfg, data, schema)
    if not problems:
        problems = cross_checks(cfg, rig_signals=not channels)
    if not problems:
        problems = check_channels(channels, cfg, schema)
        cfg["channels"] = channels
    if not problems and plugin is not None:
        name = cfg["hardware"]["backend"]
        problems = plugin_checks(plugin, name, cfg["hardware"][name])
    if not problems and cfg["hardware"]["backend"] == "rig":
        problems = rig_plugin_checks(cfg)
    if problems:
        raise ConfigError(source, problems)
    return cfg
