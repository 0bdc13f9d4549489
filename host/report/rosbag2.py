"""ROS 2 bags from recordings (``prc-host export FILE.mcap --rosbag2 DIR``, and
``prc-host record --rosbag2 DIR``, which converts its MCAP file when it stops; the file is
read in ``host/report/export.py``).

The bag is written by rosbags' rosbag2 writer: a directory with ``metadata.yaml`` (bag
format version 8, read by Jazzy's and newer ``ros2 bag``) and one MCAP storage file holding
CDR messages with their message definitions and RIHS01 type hashes. Per device, the node is
``/<namespace>/<device name with '-' as '_'>`` and its topics are those the edge publishes
live over ROS 2 (docs/rosbag2.md, docs/ros2.md), in SI units (REP 103):

* ``joint_states`` (sensor_msgs/JointState): joint ``bend``, position in rad; one per cycle;
* ``telemetry`` (std_msgs/Float64MultiArray): the whole telemetry row of the cycle, layout
  dim 0 ``cycle`` (size 1), dim 1 ``field`` (the columns of ``shared.telemetry.FIELDS`` in
  that order, in the units of their names; NaN where the recording has none);
* ``reservoir_pressure`` (sensor_msgs/FluidPressure): the measured reservoir pressure in Pa;

A device of several channels (its rows name their ``channel_name``) is one node of a joint
per channel, as live (docs/ros2.md "Several joints"): one JointState per cycle of every
joint in channel order, the cycle's telemetry with a row per channel (dim 0 of size N),
and ``<joint>/reservoir_pressure`` per joint with frame ``<node>/<joint>``. A joint is the
channel's name, or its recorded ``[channels.<name>] joint``.
* ``/diagnostics`` (diagnostic_msgs/DiagnosticArray): one per recorded status, ERROR in FAULT;
* ``/rosout`` (rcl_interfaces/Log): the edge's events (faults ERROR, rejections WARN).

Each message's bag time and header stamp is its time in the recording (for telemetry the
edge's clock on the UNIX epoch). Only this version's JSON channels are converted.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prc_control.shared.telemetry import FIELDS

JOINT = "bend"
WINDOW_CYCLES = 200  #: how far a channel's row may come after its cycle's others
BAG_VERSION = 8  #: rosbag2 metadata version written (Jazzy reads <= 8; Kilted 9)
JOINT_STATES, TELEMETRY, PRESSURE = "joint_states", "telemetry", "reservoir_pressure"
DIAGNOSTICS, ROSOUT = "/diagnostics", "/rosout"
TYPES = {JOINT_STATES: "sensor_msgs/msg/JointState", TELEMETRY: "std_msgs/msg/Float64MultiArray",
         PRESSURE: "sensor_msgs/msg/FluidPressure",
         DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray", ROSOUT: "rcl_interfaces/msg/Log"}
DIAG_OK, DIAG_ERROR = 0, 2
LOG_INFO, LOG_WARN, LOG_ERROR = 20, 30, 40
_TOKEN_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_")


def node_name(device: str) -> str:
    """The device's name made a ROS node name (``edge-1`` -> ``edge_1``); ValueError if
    that is still not one (letters, digits, '_', not starting with a digit)."""
    name = device.replace("-", "_")
    if not name or not set(name) <= _TOKEN_CHARS or name[0].isdigit():
        raise ValueError(f"device {device!r}: {name!r} is not a ROS node name")
    return name


def namespace_of(text: str, where: str) -> str:
    """A ROS namespace as written in a bag's topic names (``"lab"`` -> ``"/lab"``)."""
    tokens = [t for t in text.strip("/").split("/") if t] if text.strip("/") else []
    for tok in tokens:
        if not set(tok) <= _TOKEN_CHARS or tok[0].isdigit():
            raise ValueError(f"{where}: namespace {text!r}: {tok!r} is not a ROS name")
    return "/" + "/".join(tokens)


def _stamp(store, t_ns: int):
    return store.types["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000,
                                                      nanosec=t_ns % 1_000_000_000)


def _num(value) -> float:
    return math.nan if value is None else float(value)


@dataclass
class BagSummary:
    """What went into a bag: messages per topic, cycles per device, skipped messages."""

    path: str
    topics: dict[str, int] = field(default_factory=dict)
    cycles: dict[str, int] = field(default_factory=dict)
    skipped: int = 0
    truncated: str = ""


class BagWriter:
    """A rosbag2 directory (MCAP storage) of the edge's ROS topics, device by device.

    Parameters
    ----------
    path : str
        The bag directory to create (it must not exist).
    namespaces : dict
        The ROS namespace of each device (``"/lab"``).
    distro : str
        The rosbags typestore whose definitions and hashes the bag carries.
    default_namespace : str
        The namespace of a device not in ``namespaces``.
    """

    def __init__(self, path: str, namespaces: dict[str, str] | None = None,
                 distro: str = "jazzy", default_namespace: str = "/") -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        stores = {"jazzy": Stores.ROS2_JAZZY, "kilted": Stores.ROS2_KILTED}
        if distro not in stores:
            raise ValueError(f"ROS 2 distro {distro!r} for a bag: choose jazzy or kilted")
        self.store = get_typestore(stores[distro])
        self.namespaces = dict(namespaces or {})
        self.default_namespace = default_namespace
        self.writer = Writer(path, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.writer.set_custom_data("prc.telemetry_fields", ",".join(FIELDS))
        self.summary = BagSummary(path)
        self._conns: dict[str, object] = {}
        self._t = self.store.types
        self.joints: dict[str, dict[str, str]] = {}  # device -> channel -> its joint
        # Several channels: each device's cycles not written yet, cycle -> (t_ns, rows by
        # channel index); a cycle is written once one WINDOW_CYCLES later has a row (the
        # channels' rows of one cycle come in one batch, their topics' order may differ).
        self._pending: dict[str, dict[int, tuple[int, dict[int, dict]]]] = {}
        self._written_up_to: dict[str, int] = {}

    def topic(self, device: str, name: str) -> str:
        """The fully qualified topic of ``device`` (absolute names are kept)."""
        if name.startswith("/"):
            return name
        ns = self.namespaces.get(device, self.default_namespace)
        return f"{ns.rstrip('/')}/{node_name(device)}/{name}"

    def _write(self, device: str, name: str, t_ns: int, msg) -> None:
        self._write_raw(device, name, t_ns, self.store.serialize_cdr(msg, TYPES[name]))

    def _write_raw(self, device: str, name: str, t_ns: int, data) -> None:
        topic = self.topic(device, name)
        if topic not in self._conns:
            kind = TYPES[PRESSURE] if name.endswith("/" + PRESSURE) else TYPES[name]
            self._conns[topic] = self.writer.add_connection(topic, kind,
                                                            typestore=self.store)
        self.writer.write(self._conns[topic], t_ns, data)
        self.summary.topics[topic] = self.summary.topics.get(topic, 0) + 1

    def telemetry(self, device: str, t_ns: int, row: dict) -> None:
        """One control cycle's row: its joint state, telemetry row and reservoir pressure
        (all three or, if the row does not convert, none: ValueError or TypeError). A row
        of one channel of several waits for the rest of its cycle."""
        if row.get("channel_name") is None:
            self._write_cycle(device, t_ns, [(JOINT, row)])
            return
        cycle, index = int(_num(row.get("cycle"))), int(_num(row.get("channel")))
        if cycle <= self._written_up_to.get(device, -1):
            self.summary.skipped += 1  # its cycle was written already: a row too late
            return
        pending = self._pending.setdefault(device, {})
        t0_ns, rows = pending.setdefault(cycle, (t_ns, {}))
        rows[index] = row
        pending[cycle] = (min(t0_ns, t_ns), rows)
        for old in sorted(c for c in pending if c < cycle - WINDOW_CYCLES):
            self._flush(device, old)

    def _flush(self, device: str, cycle: int) -> None:
        t_ns, rows = self._pending[device].pop(cycle)
        self._written_up_to[device] = cycle
        joints = self.joints.get(device, {})
        try:
            self._write_cycle(device, t_ns, [(joints.get(str(r["channel_name"]),
                                                         str(r["channel_name"])), r)
                                             for _i, r in sorted(rows.items())])
        except (ValueError, TypeError):
            self.summary.skipped += 1

    def _write_cycle(self, device: str, t_ns: int, rows: list[tuple[str, dict]]) -> None:
        t = self._t
        header = t["std_msgs/msg/Header"](stamp=_stamp(self.store, t_ns), frame_id="")
        position = np.array([math.radians(_num(row.get("angle_deg"))) for _j, row in rows])
        empty = np.zeros(0)
        n = len(rows)
        dims = [t["std_msgs/msg/MultiArrayDimension"](label="cycle", size=n,
                                                       stride=n * len(FIELDS)),
                t["std_msgs/msg/MultiArrayDimension"](label="field", size=len(FIELDS),
                                                       stride=len(FIELDS))]
        layout = t["std_msgs/msg/MultiArrayLayout"](dim=dims, data_offset=0)
        msgs = {
            JOINT_STATES: t[TYPES[JOINT_STATES]](header=header, name=[j for j, _r in rows],
                                                 position=position, velocity=empty,
                                                 effort=empty),
            TELEMETRY: t[TYPES[TELEMETRY]](
                layout=layout,
                data=np.array([_num(row.get(f)) for _j, row in rows for f in FIELDS]))}
        node = node_name(device)
        pressures = {PRESSURE if n == 1 else f"{joint}/{PRESSURE}": t[TYPES[PRESSURE]](
            header=t["std_msgs/msg/Header"](stamp=header.stamp,
                                            frame_id=node if n == 1 else f"{node}/{joint}"),
            fluid_pressure=_num(row.get("p_out_kpa")) * 1e3, variance=0.0)
            for joint, row in rows}
        data = {name: self.store.serialize_cdr(msg, TYPES[name]) for name, msg in msgs.items()}
        data.update({topic: self.store.serialize_cdr(msg, TYPES[PRESSURE])
                     for topic, msg in pressures.items()})
        for name, raw in data.items():
            self._write_raw(device, name, t_ns, raw)
        self.summary.cycles[device] = self.summary.cycles.get(device, 0) + 1

    def status(self, device: str, t_ns: int, status: dict) -> None:
        """One status as a DiagnosticArray (ERROR while FAULT, else OK), with the message
        and keys the edge's live /diagnostics has (docs/ros2.md) where the status has them."""
        t = self._t
        state = str(status.get("state", ""))
        fault = state == "FAULT"
        message = state + (f": {status.get('fault')}: {status.get('fault_detail', '')}"
                           if fault else "")
        values = {k: status[k] for k in ("state", "fault", "fault_detail", "cycle",
                                         "ref_index", "overruns", "method",
                                         "references_accepted") if k in status}
        rejections = status.get("rejections")
        if isinstance(rejections, dict):
            values["rejections"] = sum(v for v in rejections.values() if isinstance(v, int))
        diag = t["diagnostic_msgs/msg/DiagnosticStatus"](
            level=DIAG_ERROR if fault else DIAG_OK, name=f"{node_name(device)}: controller",
            message=message, hardware_id=device,
            values=[t["diagnostic_msgs/msg/KeyValue"](key=k, value=str(v))
                    for k, v in values.items()])
        self._write(device, DIAGNOSTICS, t_ns, t[TYPES[DIAGNOSTICS]](
            header=t["std_msgs/msg/Header"](stamp=_stamp(self.store, t_ns), frame_id=""),
            status=[diag]))

    def event(self, device: str, t_ns: int, event: dict) -> None:
        """One event as a /rosout Log line of the device's node's logger."""
        kind = str(event.get("kind", ""))
        level = {"fault": LOG_ERROR, "rejection": LOG_WARN, "drift": LOG_WARN}.get(kind,
                                                                                 LOG_INFO)
        if kind == "command" and not event.get("ok", True):
            level = LOG_WARN
        ns = self.namespaces.get(device, self.default_namespace).strip("/")
        logger = ".".join([*([ns.replace("/", ".")] if ns else []), node_name(device)])
        self._write(device, ROSOUT, t_ns, self._t[TYPES[ROSOUT]](
            stamp=_stamp(self.store, t_ns), level=level, name=logger,
            msg=str(event.get("text", "")), file="", function=kind, line=0))

    def close(self) -> BagSummary:
        for device, pending in self._pending.items():  # every device's last cycles
            for cycle in sorted(pending):
                self._flush(device, cycle)
        self.writer.close()
        return self.summary

    def abort(self) -> None:
        """Drop the bag: a conversion that failed leaves no directory behind."""
        import shutil

        self.writer.abort()
        shutil.rmtree(self.summary.path, ignore_errors=True)


def recorded_namespaces(messages, where: str) -> dict[str, str]:
    """The ROS namespace of each device in the ``[ros2] namespace`` of its last recorded
    configuration, from ``(schema, channel, message)`` of an MCAP file (devices whose
    configuration has none are not listed)."""
    out: dict[str, str] = {}
    for schema, channel, message in messages:
        if schema is None or schema.name != "prc.Config":
            continue
        device = channel.metadata.get("device") or channel.topic.split("/")[1]
        try:
            ns = json.loads(message.data)["config"].get("ros2", {}).get("namespace")
        except (ValueError, KeyError, AttributeError):
            continue
        if isinstance(ns, str):
            out[device] = namespace_of(ns, f"{where}: the recorded [ros2] of {device}")
    return out


def recorded_joints(messages) -> dict[str, dict[str, str]]:
    """Each device's channels' joints (``[channels.<name>] joint``) in its last recorded
    configuration, from ``(schema, channel, message)`` of an MCAP file."""
    from prc_control.shared.ros2.names import joint_names

    out: dict[str, dict[str, str]] = {}
    for schema, channel, message in messages:
        if schema is None or schema.name != "prc.Config":
            continue
        device = channel.metadata.get("device") or channel.topic.split("/")[1]
        try:
            table = json.loads(message.data)["config"].get("channels") or {}
            out[device] = dict(zip(map(str, table), joint_names(table), strict=True))
        except (ValueError, KeyError, AttributeError, TypeError):
            continue
    return out


def convert(messages, bag: BagWriter) -> None:
    """Write every telemetry, status and event message of ``(schema, channel, message)``
    into ``bag``; a device that ROS cannot name stops it (ValueError naming it), a message
    that does not decode is skipped and counted."""
    handlers = {"prc.Telemetry": bag.telemetry, "prc.Status": bag.status,
                "prc.Event": bag.event}
    for schema, channel, message in messages:
        handler = handlers.get(schema.name if schema is not None else "")
        if handler is None or channel.message_encoding != "json":
            continue
        device = channel.metadata.get("device") or channel.topic.split("/")[1]
        node_name(device)
        try:
            handler(device, message.log_time, json.loads(message.data))
        except (ValueError, TypeError, AttributeError):
            bag.summary.skipped += 1


def add_arguments(p, what: str) -> None:
    """``--rosbag2 DIR`` and its options, for ``prc-host export`` and ``record``."""
    p.add_argument("--rosbag2", metavar="DIR",
                   help=f"write {what} as a ROS 2 bag: DIR/metadata.yaml and MCAP storage "
                        f"(CDR, message definitions), for ros2 bag info/play (docs/rosbag2.md)")
    p.add_argument("--ros-namespace", metavar="NS",
                   help="the ROS namespace of every device's node (default: each device's "
                        "recorded [ros2] namespace, else the root)")
    p.add_argument("--ros-distro", choices=("jazzy", "kilted"), default="jazzy",
                   help="message definitions and type hashes of this distro (default jazzy)")


def needs(base: tuple[str, ...]):
    """The modules a command needs: ``base``, plus rosbags with ``--rosbag2``."""
    return lambda args: (*base, "rosbags") if getattr(args, "rosbag2", None) else base


def check_target(args, prog: str) -> None:
    """Refuse an existing ``--rosbag2`` directory before any work."""
    if args.rosbag2 and Path(args.rosbag2).exists():
        raise SystemExit(f"{prog}: --rosbag2 {args.rosbag2}: exists already (a bag is "
                         f"written into a new directory)")
