"""The edge's ROS 2 messages as CDR: what it publishes, and the two it decodes.

Encoders take plain values in SI units (REP 103: radians, pascals, seconds) and return
CDR bytes. Decoders (a JointTrajectory, a Trigger request) check every length against
explicit limits and raise ``MessageError`` with a protocol cause (``docs/ros2.md``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from prc_control.shared import protocol as P
from prc_control.shared.ros2.cdr import CdrError, Reader, Writer
from prc_control.shared.ros2.types import encode

JOINT_STATE = "sensor_msgs/msg/JointState"
FLUID_PRESSURE = "sensor_msgs/msg/FluidPressure"
MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
LOG = "rcl_interfaces/msg/Log"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
TRIGGER = "std_srvs/srv/Trigger"
# diagnostic_msgs/DiagnosticStatus levels; rcl_interfaces/Log levels
DIAG_OK, DIAG_WARN, DIAG_ERROR = 0, 1, 2
LOG_DEBUG, LOG_INFO, LOG_WARN, LOG_ERROR = 10, 20, 30, 40
MAX_JOINTS = 64                 #: joint names in one trajectory, at most (an edge's channels)
MAX_POINTS = 4096               #: points in one trajectory, at most (about 128 KiB)
#: A trajectory's payload, at most: the receive limit of the edge's zenoh sessions, which
#: drop a larger message before the edge sees it.
MAX_TRAJECTORY_BYTES = P.MAX_MESSAGE_BYTES
YIELD_EVERY_POINTS = 64         #: decoding gives up the GIL this often (about 0.3 ms)


class MessageError(ValueError):
    """A refused ROS message; ``cause`` is one of ``shared.protocol.CAUSES``."""

    def __init__(self, cause: str, message: str) -> None:
        self.cause = cause
        super().__init__(f"{cause}: {message}")


def stamp(t_s: float) -> dict:
    """A builtin_interfaces/Time from seconds since the epoch."""
    ns = int(round(t_s * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


# The three messages published at every telemetry batch are written field by field in
# their declared order (the generic ``types.encode`` walks the type descriptions, several
# times slower, and the participant holds the interpreter lock while it encodes). The
# bytes are the same: tests/test_ros2_types.py checks both against rosbags.
def _header(w: Writer, t_s: float, frame: str = "") -> None:
    ns = int(round(t_s * 1e9))
    w.i32(ns // 1_000_000_000)
    w.u32(ns % 1_000_000_000)
    w.string(frame)


def joint_state(t_s: float, names: tuple[str, ...], positions_rad) -> bytes:
    """Position only (rad); ``velocity`` and ``effort`` empty."""
    w = Writer()
    _header(w, t_s)
    w.strings(names)
    w.f64_seq(positions_rad)
    w.u32(0)
    w.u32(0)
    return w.bytes()


def fluid_pressure(t_s: float, frame: str, pressure_pa: float) -> bytes:
    w = Writer()
    _header(w, t_s, frame)
    w.f64(float(pressure_pa))
    w.f64(0.0)  # variance: unknown
    return w.bytes()


def telemetry_rows(rows: np.ndarray) -> bytes:
    """Rows (n, fields) as a 2-D Float64MultiArray: dim 0 ``cycle``, dim 1 ``field``."""
    n, m = rows.shape
    w = Writer()
    w.u32(2)
    for label, size, stride in (("cycle", n, n * m), ("field", m, m)):
        w.string(label)
        w.u32(size)
        w.u32(stride)
    w.u32(0)  # data_offset
    w.f64_seq(rows.reshape(-1))
    return w.bytes()


def diagnostic_status(level: int, name: str, message: str, hardware_id: str,
                      values: dict[str, str]) -> dict:
    """One diagnostic_msgs/DiagnosticStatus, for ``diagnostic_array``."""
    return {"level": level, "name": name, "message": message, "hardware_id": hardware_id,
            "values": [{"key": k, "value": str(v)} for k, v in values.items()]}


def diagnostic_array(t_s: float, statuses: list[dict]) -> bytes:
    return encode(DIAGNOSTIC_ARRAY, {"header": {"stamp": stamp(t_s)}, "status": statuses})


def diagnostics(t_s: float, level: int, name: str, message: str, hardware_id: str,
                values: dict[str, str]) -> bytes:
    """A DiagnosticArray of one status."""
    return diagnostic_array(t_s, [diagnostic_status(level, name, message, hardware_id,
                                                    values)])


def log(t_s: float, level: int, logger: str, text: str, function: str) -> bytes:
    return encode(LOG, {"stamp": stamp(t_s), "level": level, "name": logger, "msg": text,
                        "file": "", "function": function, "line": 0})


def joint_trajectory(names, points, stamp_ns: int = 0) -> bytes:
    """A JointTrajectory from ``points`` = [(time_from_start_s, [positions rad])]."""
    pts = [{"positions": pos, "time_from_start": {"sec": int(t // 1),
                                                  "nanosec": int(round((t % 1) * 1e9))}}
           for t, pos in points]
    return encode(JOINT_TRAJECTORY, {"header": {"stamp": {"sec": stamp_ns // 1_000_000_000,
                                                          "nanosec": stamp_ns % 1_000_000_000}},
                                     "joint_names": list(names), "points": pts})


def trigger_request() -> bytes:
    return encode(f"{TRIGGER}_Request", {})


def decode_trigger_response(payload: bytes) -> tuple[bool, str]:
    try:
        r = Reader(payload)
        ok = r.boolean()
        text = r.string("Trigger response.message")
        r.done("Trigger response")
    except CdrError as exc:
        raise MessageError("malformed", f"Trigger response: {exc}") from None
    return ok, text


def trigger_response(success: bool, message: str) -> bytes:
    return encode(f"{TRIGGER}_Response", {"success": success, "message": message})


def check_trigger_request(payload: bytes) -> None:
    """A Trigger request is an empty struct: the header and rosidl's one dummy byte."""
    try:
        r = Reader(payload)
        r.u8()
        r.done("Trigger request")
    except CdrError as exc:
        raise MessageError("malformed", f"Trigger request: {exc}") from None


@dataclass(frozen=True)
class Trajectory:
    """A decoded JointTrajectory: stamp, joint names, times and positions."""

    stamp_ns: int
    joint_names: list[str]
    times_s: np.ndarray      #: (points,) time_from_start
    positions: np.ndarray    #: (points, joints) rad


def decode_trajectory(payload: bytes) -> Trajectory:
    """Decode and check the structure (lengths, names, times); values are checked by the
    reference path (``shared.protocol.decode_reference``)."""
    what = "JointTrajectory"
    if len(payload) > MAX_TRAJECTORY_BYTES:
        raise MessageError("too_large", f"{what}: {len(payload)} bytes > "
                                        f"{MAX_TRAJECTORY_BYTES}")
    try:
        r = Reader(payload)
        sec, nsec = r.i32(), r.u32()
        r.string(f"{what}.header.frame_id")
        names = r.strings(MAX_JOINTS, f"{what}.joint_names")
        n_points = r.count(24, MAX_POINTS, f"{what}.points")
        times = np.empty(n_points)
        positions = np.empty((n_points, len(names)))
        for i in range(n_points):
            if i % YIELD_EVERY_POINTS == YIELD_EVERY_POINTS - 1:
                time.sleep(0)  # a long decode lets a waiting thread (the loop's) run
            pos = r.f64_seq(MAX_JOINTS, f"{what}.points[{i}].positions")
            for field in ("velocities", "accelerations", "effort"):
                r.f64_seq(MAX_JOINTS, f"{what}.points[{i}].{field}")
            d_sec, d_nsec = r.i32(), r.u32()
            if pos.shape[0] != len(names):
                raise MessageError("length", f"{what}.points[{i}].positions: "
                                             f"{pos.shape[0]} values for {len(names)} joints")
            positions[i] = pos
            times[i] = d_sec + d_nsec * 1e-9
        r.done(what)
    except CdrError as exc:
        cause = "length" if "at most" in str(exc) else "malformed"
        raise MessageError(cause, f"{what}: {exc}") from None
    if len(set(names)) != len(names):
        raise MessageError("range", f"{what}.joint_names {names}: a name twice")
    return Trajectory(sec * 1_000_000_000 + nsec, names, times, positions)
