"""The wire protocol between host and edge: key layout and msgpack messages.

Every message is a msgpack map with ``"v": SCHEMA_VERSION``. Decoders are strict: a
message with a wrong type, length, range, a non-finite number, an unknown field or command,
an oversize payload or another schema version raises ``ProtocolError`` whose ``cause`` is
one of ``CAUSES`` (the edge counts rejections by cause). ``docs/protocol.md`` documents
every key, field, unit and error.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import msgpack
import numpy as np

from prc_control.shared import commands as C
from prc_control.shared import methods as M
from prc_control.shared import msgpack_guard as G
from prc_control.shared.text import brief, name_list

SCHEMA_VERSION = 1
DEFAULT_PREFIX = "prc"
MAX_MESSAGE_BYTES = 256 * 1024
MAX_REFERENCE_SAMPLES = 8192
MAX_INDEX = 2 ** 53
#: zenoh's receive limit for one (defragmented) message, in every configuration the
#: project ships: larger messages are dropped by the transport before any copy.
TRANSPORT_MAX_MESSAGE_BYTES = 512 * 1024
# What one reference or command may contain (msgpack_guard.Limits): the largest valid
# message, a set_config of every controller and supervisor key, needs about 70 values
# and a nesting of 4. A bin is one copy, cheap at any size a payload can hold, so its
# limit is the payload's and a reference's sample count is checked as `length`.
MAX_DEPTH = 8
MAX_OBJECTS = 1024
MAX_CONTAINER_LEN = 256
MAX_STR_BYTES = 4096
MAX_BIN_BYTES = MAX_MESSAGE_BYTES
EDGE_LIMITS = G.Limits(MAX_DEPTH, MAX_OBJECTS, MAX_CONTAINER_LEN, MAX_STR_BYTES, MAX_BIN_BYTES)
#: What a host accepts from an edge (telemetry batches, configuration and bench replies).
HOST_LIMITS = G.Limits(32, 1_000_000, 1_000_000, MAX_MESSAGE_BYTES, MAX_MESSAGE_BYTES)
# "internal": the edge's own handling of a message failed (a bug, never the sender's
# fault); counted, answered and logged, never raised.
CAUSES = ("malformed", "too_large", "schema_version", "type", "unknown_field",
          "missing_field", "range", "non_finite", "length", "unknown_command", "internal")
#: The commands, in the table's order (shared/commands.py holds their schema).
COMMANDS = C.NAMES
LEARNED_ACTIONS = C.LEARNED_ACTIONS


class ProtocolError(ValueError):
    """A rejected message: ``cause`` (one of CAUSES) and a specific message."""

    def __init__(self, cause: str, message: str) -> None:
        assert cause in CAUSES, cause
        self.cause = cause
        super().__init__(f"{cause}: {message}")


# ---- keys ---------------------------------------------------------------------------------
def check_chunk(name: str, what: str) -> str:
    if not name or not all(c.isascii() and (c.isalnum() or c in "-_") for c in name):
        raise ValueError(f"{what} {name!r}: use letters, digits, '-' and '_' only")
    return name


@dataclass(frozen=True)
class Keys:
    """Key expressions of one device: ``<prefix>/<device>/<topic>``."""

    prefix: str
    device: str

    def __post_init__(self) -> None:
        for part in self.prefix.split("/"):
            check_chunk(part, "prefix chunk")
        check_chunk(self.device, "device name")

    def _k(self, topic: str) -> str:
        return f"{self.prefix}/{self.device}/{topic}"

    @property
    def reference(self) -> str:
        return self._k("reference")

    @property
    def telemetry(self) -> str:
        return self._k("telemetry")

    @property
    def status(self) -> str:
        return self._k("status")

    @property
    def command(self) -> str:
        return self._k("command")

    @property
    def events(self) -> str:
        """What happened on the edge: state changes, faults, commands, rejections."""
        return self._k("events")

    @property
    def annotation(self) -> str:
        """Run annotations published by a driving host (run id, method, reference)."""
        return self._k("annotation")

    @property
    def alive(self) -> str:
        return self._k("alive")

    @property
    def driver(self) -> str:
        """Liveliness tokens of the sessions driving the device: ``driver/<session id>``."""
        return self._k("driver")


def wildcard(prefix: str, topic: str) -> str:
    """``<prefix>/*/<topic>``: the topic of every device."""
    return f"{prefix}/*/{topic}"


# ---- generic decoding -----------------------------------------------------------------------
def check_size(n_bytes: int, what: str) -> None:
    """``too_large`` for a payload over ``MAX_MESSAGE_BYTES`` (check before copying it)."""
    if n_bytes > MAX_MESSAGE_BYTES:
        raise ProtocolError("too_large", f"{what}: {n_bytes} bytes > {MAX_MESSAGE_BYTES}")


def _no_ext(code: int, data: bytes) -> None:
    raise ValueError(f"ext type {code} is not used by this protocol")


def _unpack(payload: bytes, what: str, limits: G.Limits = EDGE_LIMITS,
            prescan: bool = True) -> dict:
    """One msgpack map, its structure and limits checked by ``msgpack_guard`` first.

    Host-side decoders (what an edge sends) skip the compiled pre-scan: a host tool would
    otherwise compile it on its first message, and msgpack's own length limits suffice
    for what a host accepts.
    """
    check_size(len(payload), what)
    if prescan:
        code, offset = G.scan(payload, limits)
        if code != G.OK:
            raise ProtocolError("malformed", f"{what}: not a valid message: "
                                             f"{G.REASONS[code]} at byte {offset}")
    try:
        msg = msgpack.unpackb(payload, raw=False, strict_map_key=True, ext_hook=_no_ext,
                              max_bin_len=limits.max_bin_bytes,
                              max_str_len=limits.max_str_bytes,
                              max_array_len=limits.max_container,
                              max_map_len=limits.max_container)
    except (ValueError, msgpack.ExtraData, msgpack.FormatError, msgpack.StackError,
            TypeError) as exc:
        raise ProtocolError("malformed", f"{what}: not msgpack "
                                         f"({brief(str(exc))})") from None
    if not isinstance(msg, dict):
        raise ProtocolError("type", f"{what}: expected a map, got {type(msg).__name__}")
    v = msg.get("v")
    if type(v) is not int or v != SCHEMA_VERSION:
        raise ProtocolError("schema_version", f"{what}: schema version {brief(v)}, this "
                                              f"edge speaks {SCHEMA_VERSION}")
    return msg


def _fields(msg: dict, what: str, required: set, optional: set, top: bool = True) -> None:
    """Unknown fields, then missing ones; ``v`` is a field of the top level only."""
    unknown = set(msg) - required - optional - ({"v"} if top else set())
    if unknown:
        raise ProtocolError("unknown_field", f"{what}: unknown field(s) {name_list(unknown)}")
    missing = required - set(msg)
    if missing:
        raise ProtocolError("missing_field", f"{what}: missing {', '.join(sorted(missing))}")


def _int(msg: dict, key: str, what: str, lo: int = 0, hi: int = MAX_INDEX) -> int:
    v = msg[key]
    if isinstance(v, bool) or not isinstance(v, int):
        raise ProtocolError("type", f"{what}.{key}: expected an integer, got {type(v).__name__}")
    if not lo <= v <= hi:
        raise ProtocolError("range", f"{what}.{key}: {brief(v)} outside [{lo}, {hi}]")
    return v


def _float(v, what: str, lo: float = -1e9, hi: float = 1e9) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ProtocolError("type", f"{what}: expected a number, got {type(v).__name__}")
    v = float(v)
    if not math.isfinite(v):
        raise ProtocolError("non_finite", f"{what}: {v} is not finite")
    if not lo <= v <= hi:
        raise ProtocolError("range", f"{what}: {v:g} outside [{lo:g}, {hi:g}]")
    return v


def _pack(msg: dict) -> bytes:
    return msgpack.packb({"v": SCHEMA_VERSION, **msg}, use_bin_type=True)


# ---- reference ------------------------------------------------------------------------------
@dataclass(frozen=True)
class ReferenceChunk:
    start: int                 #: index of the first sample (0 = first sample of the run)
    samples: np.ndarray        #: float64 deg
    end: int | None = None     #: total number of samples of the run, when known
    channel: str | None = None  #: the channel it is for; None: every channel of the edge


def encode_reference(start: int, samples_deg: np.ndarray, end: int | None = None,
                     channel: str | None = None) -> bytes:
    """``samples`` go as ``bin``: little-endian IEEE-754 float64, one per control period;
    ``channel`` names the channel they are for (absent: every channel)."""
    msg = {"start": int(start),
           "samples": np.ascontiguousarray(samples_deg, dtype="<f8").tobytes()}
    if end is not None:
        msg["end"] = int(end)
    if channel is not None:
        msg["channel"] = check_chunk(channel, "channel")
    return _pack(msg)


def decode_reference(payload: bytes, lo_deg: float = -360.0,
                     hi_deg: float = 360.0) -> ReferenceChunk:
    what = "reference"
    msg = _unpack(payload, what)
    _fields(msg, what, {"start", "samples"}, {"end", "channel"})
    start = _int(msg, "start", what)
    channel = msg.get("channel")
    if channel is not None and not (isinstance(channel, str) and 0 < len(channel) <= 64):
        raise ProtocolError("type", f"{what}.channel: expected a channel's name, got "
                                    f"{type(channel).__name__}")
    raw = msg["samples"]
    if not isinstance(raw, bytes):
        raise ProtocolError("type", f"{what}.samples: expected bin (float64 LE), "
                                    f"got {type(raw).__name__}")
    if len(raw) % 8:
        raise ProtocolError("length", f"{what}.samples: {len(raw)} bytes is not a whole "
                                      f"number of float64")
    n = len(raw) // 8
    if not 1 <= n <= MAX_REFERENCE_SAMPLES:
        raise ProtocolError("length", f"{what}.samples: {n} samples, expected 1.."
                                      f"{MAX_REFERENCE_SAMPLES}")
    samples = np.frombuffer(raw, dtype="<f8")
    if not np.all(np.isfinite(samples)):
        bad = int(np.flatnonzero(~np.isfinite(samples))[0])
        raise ProtocolError("non_finite", f"{what}.samples[{bad}] = {samples[bad]}")
    if samples.min() < lo_deg or samples.max() > hi_deg:
        raise ProtocolError("range", f"{what}.samples: {samples.min():g}..{samples.max():g} "
                                     f"deg outside [{lo_deg:g}, {hi_deg:g}]")
    end = None
    if "end" in msg:
        end = _int(msg, "end", what, 1)
        if end < start + n:
            raise ProtocolError("range", f"{what}.end {end} < start + samples {start + n}")
    return ReferenceChunk(start, samples, end, channel)


# ---- commands -------------------------------------------------------------------------------
GAIN_MAX = C.GAIN_MAX
METHODS = M.NAMES


def encode_command(cmd: str, **args) -> bytes:
    return _pack({"cmd": cmd, "args": args})


def decode_command(payload: bytes) -> tuple[str, dict]:
    what = "command"
    msg = _unpack(payload, what)
    _fields(msg, what, {"cmd"}, {"args"})
    cmd = msg["cmd"]
    if not isinstance(cmd, str):
        raise ProtocolError("type", f"{what}.cmd: expected a string")
    if cmd not in COMMANDS:
        raise ProtocolError("unknown_command", f"{what}.cmd {brief(cmd)}: choose from "
                                               f"{', '.join(COMMANDS)}")
    args = msg.get("args", {})
    if not isinstance(args, dict):
        raise ProtocolError("type", f"{what}.args: expected a map")
    return cmd, _check_args(cmd, args)


def _check_args(cmd: str, args: dict) -> dict:
    """``args`` checked against ``cmd``'s row of the command table (shared/commands.py)."""
    what = f"command {cmd}"
    row = C.BY_NAME[cmd]
    _fields(args, what, {a.name for a in row.args if a.required},
            {a.name for a in row.args if not a.required}, top=False)
    out = {}  # what differs from the defaults, and the defaults the table fills in
    for a in row.args:
        if a.name in args:
            value = _ARG_CHECKS[a.kind](args[a.name], a, f"{what}.{a.name}")
            if a.fill or a.required or value != a.default:
                out[a.name] = value
        elif a.fill:
            out[a.name] = a.default
    return out


def _bool(v, arg: C.Arg, what: str) -> bool:
    if not isinstance(v, bool):
        raise ProtocolError("type", f"{what}: expected a boolean, got {type(v).__name__}")
    return v


def _number(v, arg: C.Arg, what: str) -> float:
    return _float(v, what, arg.lo, arg.hi)


def _choice(v, arg: C.Arg, what: str) -> str:
    if not isinstance(v, str):
        raise ProtocolError("type", f"{what}: expected a string, got {type(v).__name__}")
    if v not in arg.choices:
        raise ProtocolError("range", f"{what} {brief(v)}: choose from "
                                     f"{', '.join(arg.choices)}")
    return v


def _sections(v, arg: C.Arg, what: str) -> dict:
    if not isinstance(v, dict):
        raise ProtocolError("type", f"{what}: expected a map of sections, got "
                                    f"{type(v).__name__}")
    for section, keys in v.items():
        if not isinstance(keys, dict):
            raise ProtocolError("type", f"{what}.{brief(section)}: expected a map of keys, "
                                        f"got {type(keys).__name__}")
    return v  # each section's keys are validated against the schema by the edge


def _name(v, arg: C.Arg, what: str) -> str:
    if not isinstance(v, str):
        raise ProtocolError("type", f"{what}: expected a string, got {type(v).__name__}")
    try:
        return check_chunk(v[:64], what) if len(v) <= 64 else check_chunk("", what)
    except ValueError as exc:
        raise ProtocolError("range", str(exc)) from None


_ARG_CHECKS = {"bool": _bool, "number": _number, "choice": _choice, "sections": _sections,
               "name": _name}
assert set(_ARG_CHECKS) == set(C.KINDS)


def encode_reply(ok: bool, result: dict | None = None, error: str = "",
                 cause: str = "") -> bytes:
    msg: dict = {"ok": ok}
    if ok:
        msg["result"] = result or {}
    else:
        msg["error"] = error
        msg["cause"] = cause
    return _pack(msg)


def decode_reply(payload: bytes) -> dict:
    msg = _unpack(payload, "reply", HOST_LIMITS, prescan=False)
    _fields(msg, "reply", {"ok"}, {"result", "error", "cause"})
    return msg


# ---- telemetry and status ---------------------------------------------------------------
def encode_telemetry(seq: int, fields: tuple[str, ...], rows: np.ndarray) -> bytes:
    """``rows``: (n, len(fields)) float64, sent as bin, little-endian, row-major."""
    return _pack({"seq": int(seq), "fields": list(fields), "n": int(rows.shape[0]),
                  "rows": np.ascontiguousarray(rows, dtype="<f8").tobytes()})


def decode_telemetry(payload: bytes) -> tuple[int, list[str], np.ndarray]:
    what = "telemetry"
    msg = _unpack(payload, what, HOST_LIMITS, prescan=False)
    _fields(msg, what, {"seq", "fields", "n", "rows"}, set())
    seq = _int(msg, "seq", what)
    n = _int(msg, "n", what, 0, 1_000_000)
    fields = msg["fields"]
    if not isinstance(fields, list) or not all(isinstance(f, str) for f in fields):
        raise ProtocolError("type", f"{what}.fields: expected a list of strings")
    raw = msg["rows"]
    if not isinstance(raw, bytes) or len(raw) != 8 * n * len(fields):
        raise ProtocolError("length", f"{what}.rows: expected {8 * n * len(fields)} bytes")
    rows = np.frombuffer(raw, dtype="<f8").reshape(n, len(fields))
    return seq, fields, rows


def encode_status(status: dict) -> bytes:
    return _pack(status)


def decode_status(payload: bytes) -> dict:
    return _unpack(payload, "status", HOST_LIMITS, prescan=False)


# ---- events and run annotations ---------------------------------------------------------
#: The kinds of event an edge publishes on ``<prefix>/<device>/events`` (docs/protocol.md 6.1).
EVENT_KINDS = ("state", "fault", "command", "rejection", "drift", "overruns")


def encode_event(event: dict) -> bytes:
    return _pack(event)


def decode_event(payload: bytes) -> dict:
    """An event map; ``ProtocolError`` without ``seq``, ``kind`` or ``cycle``. A ``kind``
    not in ``EVENT_KINDS`` (from a newer edge) is kept, not refused."""
    msg = _unpack(payload, "event", HOST_LIMITS, prescan=False)
    for key in ("seq", "cycle"):
        if not isinstance(msg.get(key), int) or isinstance(msg.get(key), bool):
            raise ProtocolError("type" if key in msg else "missing_field",
                                f"event.{key}: expected an integer")
    kind = msg.get("kind")
    # Kinds are only ever added: a host keeps an event of a kind newer than itself.
    if not (isinstance(kind, str) and 0 < len(kind) <= 32):
        raise ProtocolError("type" if "kind" in msg else "missing_field",
                            f"event.kind: expected a name of up to 32 characters "
                            f"({', '.join(EVENT_KINDS)}, or one added since)")
    return msg


def encode_annotation(run_id: str, method: str, reference: str, **extra) -> bytes:
    """A host's note that a run segment begins: ``run_id``, ``method``, ``reference``."""
    return _pack({"run_id": str(run_id), "method": str(method), "reference": str(reference),
                  **extra})


def decode_annotation(payload: bytes) -> dict:
    msg = _unpack(payload, "annotation", HOST_LIMITS, prescan=False)
    for key in ("run_id", "method", "reference"):
        if not isinstance(msg.get(key), str):
            raise ProtocolError("type" if key in msg else "missing_field",
                                f"annotation.{key}: expected a string")
    return msg
