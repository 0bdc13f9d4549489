"""The channels a robotics viewer reads: JSON Schemas, and the wire's messages turned into them.

Shared by the recorder (``prc-host record``), the live view (``prc-host foxglove``) and
``prc-host export``. Per device there are five channels, each JSON with a JSON Schema (the
encodings Foxglove, Lichtblick and PlotJuggler decode):

* ``/<device>/telemetry`` (``prc.Telemetry``): one message per control cycle, every column
  of docs/protocol.md 7.1 under its own name (units in the names), plus ``state_name``,
  ``fault_name``, the controller ``method`` and the ``run_id`` that cycle belongs to;
  ``log_time`` is the edge's ``t_wall_s`` moved onto the UNIX epoch by one offset per edge
  (fixed at its first batch), so the edge's own spacing of cycles is kept.
  A device of several channels (docs/protocol.md 7) has this channel per channel,
  ``/<device>/<channel>/telemetry``, its messages also naming the channel
  (``channel_name``); a device of one channel keeps ``/<device>/telemetry``.
* ``/<device>/status`` (``prc.Status``), ``/<device>/events`` (``prc.Event``),
  ``/<device>/config`` (``prc.Config``: the whole configuration, at start and at every
  change) and ``/<device>/annotation`` (``prc.Annotation``: a run begins).

JSON has no NaN: a non-finite number is written as ``null``.
"""

from __future__ import annotations

import bisect
import json
import math

from prc_control.host.net.common import SeqTracker
from prc_control.shared import protocol as P
from prc_control.shared.telemetry import FAULT_NAMES, FIELDS, STATE_NAMES, UNITS, code_name

KINDS = ("telemetry", "status", "events", "config", "annotation")
TITLES = {"telemetry": "prc.Telemetry", "status": "prc.Status", "events": "prc.Event",
          "config": "prc.Config", "annotation": "prc.Annotation"}
TELEMETRY_EXTRA = {"device": "device name", "seq": "telemetry batch seq",
                   "state_name": "state (name of the state code)",
                   "fault_name": "latched fault (name of the fault code)",
                   "method": "controller method of this cycle",
                   "run_id": "run this cycle belongs to ('' before the first arm seen)"}
NUMBER = {"type": ["number", "null"]}
TEXT = {"type": "string"}
INT = {"type": "integer"}


def _obj(title: str, props: dict, required: list[str], more: bool = True) -> dict:
    return {"title": title, "type": "object", "properties": props, "required": required,
            "additionalProperties": more}


def schema(kind: str) -> dict:
    """The JSON Schema of one channel kind (``KINDS``)."""
    if kind == "telemetry":
        props = {f: {**NUMBER, "description": f"unit: {UNITS.get(f, '?')}"} for f in FIELDS}
        props.update({k: {**(INT if k == "seq" else TEXT), "description": d}
                      for k, d in TELEMETRY_EXTRA.items()})
        props["channel_name"] = {**TEXT, "description": "name of the channel (a device of "
                                                        "several channels)"}
        return _obj(TITLES[kind], props, [*FIELDS, *TELEMETRY_EXTRA])
    if kind == "status":
        props = {"device": TEXT, "state": TEXT, "fault": TEXT, "cycle": INT, "method": TEXT,
                 "kp": NUMBER, "kd": NUMBER, "rejections": {"type": "object"}}
        return _obj(TITLES[kind], props, ["device", "state", "fault", "cycle"])
    if kind == "events":
        props = {"device": TEXT, "seq": INT, "kind": {**TEXT, "examples": list(P.EVENT_KINDS)},
                 "cycle": INT, "t_s": NUMBER, "t_wall_s": NUMBER, "text": TEXT}
        return _obj(TITLES[kind], props, ["device", "seq", "kind", "cycle", "text"])
    if kind == "config":
        props = {"device": TEXT, "reason": TEXT, "config": {"type": "object"}}
        return _obj(TITLES[kind], props, ["device", "reason", "config"], more=False)
    if kind == "annotation":
        props = {"device": TEXT, "run_id": TEXT, "method": TEXT, "reference": TEXT,
                 "cycle": INT}
        return _obj(TITLES[kind], props, ["device", "run_id", "method", "reference"])
    raise ValueError(f"channel kind {kind!r}: choose from {', '.join(KINDS)}")


def topic(device: str, kind: str, channel: str | None = None) -> str:
    """``/<device>/<kind>``, or ``/<device>/<channel>/<kind>`` for one channel's."""
    return f"/{device}/{kind}" if channel is None else f"/{device}/{channel}/{kind}"


def _clean(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, bytes):
        return value.hex()
    return value


def json_bytes(msg: dict) -> bytes:
    """``msg`` as strict JSON (non-finite numbers as null, bytes as hex)."""
    return json.dumps(_clean(msg), allow_nan=False, separators=(",", ":")).encode()


def event_text(event: dict) -> str:
    """One line for a human (the viewer's log or raw-message panel)."""
    kind, cycle = event.get("kind"), event.get("cycle")
    if kind == "state":
        return f"cycle {cycle}: {event.get('previous')} -> {event.get('state')}"
    if kind == "fault":
        where = f" on channel {event['channel']} (group {event.get('group', '')})" \
            if event.get("channel") else ""
        return f"cycle {cycle}: FAULT {event.get('fault')}{where}: {event.get('detail', '')}"
    if kind == "command":
        result = "ok" if event.get("ok") else f"refused: {event.get('error', '')}"
        return f"cycle {cycle}: command {event.get('cmd')} {event.get('args') or ''}: {result}"
    if kind == "drift":
        return f"cycle {cycle}: {event.get('detail', 'plant change detected')}"
    more = f" (+{event['suppressed']} suppressed)" if event.get("suppressed") else ""
    return f"cycle {cycle}: rejected {event.get('what')}: {event.get('error', '')}{more}"


class DeviceTrack:
    """What one device's messages say so far: loss, clock offset, methods and runs by cycle.

    Parameters
    ----------
    device : str
        The device's name.
    """

    def __init__(self, device: str) -> None:
        self.device = device
        self.tel = SeqTracker()
        self.events = SeqTracker()
        self.rows = 0
        self.offset_ns: int | None = None
        self._method_at: list[int] = []  # from_cycle of each method segment, ascending
        self._methods: list[str] = []
        self._run_at: list[int] = []
        self._runs: list[str] = []
        self.arms = 0
        self._arm_cycles: list[int] = []
        self.last_status: dict = {}
        self.channel_names: list[str] = []  # in index order, from the status (several)
        self._channel_methods: dict[str, tuple[list[int], list[str]]] = {}

    # ---- segments by cycle -----------------------------------------------------------
    @staticmethod
    def _set(at: list[int], values: list[str], cycle: int, value: str) -> None:
        i = bisect.bisect_right(at, cycle)
        if i and values[i - 1] == value:
            return
        del at[i:], values[i:]  # a restarted edge counts cycles from 0 again
        at.append(cycle)
        values.append(value)

    @staticmethod
    def _get(at: list[int], values: list[str], cycle: float) -> str:
        i = bisect.bisect_right(at, cycle)
        return values[i - 1] if i else (values[0] if values else "")

    def set_method(self, cycle: int, method: str) -> None:
        self._set(self._method_at, self._methods, cycle, method)

    def set_run(self, cycle: int, run_id: str) -> None:
        self._set(self._run_at, self._runs, cycle, run_id)

    def channel_of(self, index: float) -> str | None:
        """The name of the channel of a row's ``channel`` column; None for a device of one
        channel. A channel the status has not named yet is called by its index."""
        if len(self.channel_names) < 2 and index == 0:
            return None
        i = int(index) if index == index else -1
        return self.channel_names[i] if 0 <= i < len(self.channel_names) else f"channel{i}"

    def method_of(self, channel: str | None, cycle: float) -> str:
        """The method of ``channel`` (None: the device's) at ``cycle``."""
        at, values = self._channel_methods.get(channel, (self._method_at, self._methods))
        return self._get(at, values, cycle)

    # ---- messages --------------------------------------------------------------------
    def telemetry(self, payload: bytes, recv_ns: int) -> list[tuple[int, dict, str | None]]:
        """``(log_time_ns, message, channel)`` per row of one batch; ``channel`` is the
        row's channel name on a device of several, else None (``ProtocolError`` if the
        batch is invalid)."""
        seq, fields, rows = P.decode_telemetry(payload)
        restarts = self.tel.restarts
        self.tel.add(seq)
        self.rows += rows.shape[0]
        values = rows.tolist()
        wall = fields.index("t_wall_s") if "t_wall_s" in fields else -1
        if rows.shape[0] and wall >= 0 and (self.offset_ns is None
                                            or self.tel.restarts != restarts):
            self.offset_ns = recv_ns - int(values[-1][wall] * 1e9)
        out = []
        col = {f: i for i, f in enumerate(fields)}
        for row in values:
            msg = dict(zip(fields, row, strict=True))
            cycle = row[col["cycle"]] if "cycle" in col else 0.0
            channel = self.channel_of(row[col["channel"]]) if "channel" in col else None
            msg.update(device=self.device, seq=seq,
                       state_name=code_name(STATE_NAMES, msg.get("state", math.nan)),
                       fault_name=code_name(FAULT_NAMES, msg.get("fault", math.nan)),
                       method=self.method_of(channel, cycle),
                       run_id=self._get(self._run_at, self._runs, cycle))
            if channel is not None:
                msg["channel_name"] = channel
            out.append((self.edge_time_ns(row[wall] if wall >= 0 else math.nan, recv_ns), msg,
                        channel))
        return out

    def edge_time_ns(self, t_wall_s: float, recv_ns: int) -> int:
        """The edge's monotonic time on the UNIX epoch (the receive time without one)."""
        if self.offset_ns is None or not math.isfinite(t_wall_s):
            return recv_ns
        return max(0, self.offset_ns + int(t_wall_s * 1e9))

    def status(self, payload: bytes, recv_ns: int) -> tuple[int, dict]:
        msg = {k: v for k, v in P.decode_status(payload).items() if k != "v"}
        msg["device"] = self.device
        if isinstance(msg.get("cycle"), int) and isinstance(msg.get("method"), str):
            self.set_method(msg["cycle"], msg["method"])
        self._channels(msg)
        prev = self.last_status.get("state")
        if prev == "VENTED" and msg.get("state") == "ARMED":
            self._armed(msg.get("cycle", 0))
        self.last_status = msg
        return recv_ns, msg

    def _channels(self, status: dict) -> None:
        """Channel names and methods from a status's ``channels`` (a device of several)."""
        channels = status.get("channels")
        if not isinstance(channels, list) or not all(isinstance(c, dict) for c in channels):
            return
        ordered = sorted(channels, key=lambda c: c.get("index", 0))
        self.channel_names = [str(c.get("name")) for c in ordered]
        cycle = status.get("cycle")
        for c in ordered if isinstance(cycle, int) and len(ordered) > 1 else ():
            if isinstance(c.get("method"), str):
                at, values = self._channel_methods.setdefault(str(c["name"]), ([], []))
                self._set(at, values, cycle, c["method"])

    def _armed(self, cycle: int) -> None:
        """A new run at ``cycle`` (its status and its event both report it: once)."""
        if self._arm_cycles and abs(self._arm_cycles[-1] - cycle) <= 2:
            return
        self._arm_cycles.append(cycle)
        self.arms += 1
        self.set_run(cycle, f"{self.device}/arm-{self.arms}")

    def event(self, payload: bytes, recv_ns: int) -> tuple[int, dict]:
        msg = {k: v for k, v in P.decode_event(payload).items() if k != "v"}
        self.events.add(msg["seq"])
        msg["device"] = self.device
        msg["text"] = event_text(msg)
        if msg["kind"] == "state" and msg.get("previous") == "VENTED" \
                and msg.get("state") == "ARMED":
            self._armed(msg["cycle"])
        t_wall = msg.get("t_wall_s")
        return self.edge_time_ns(t_wall if isinstance(t_wall, float) else math.nan,
                                 recv_ns), msg

    def annotation(self, payload: bytes, recv_ns: int) -> tuple[int, dict]:
        msg = {k: v for k, v in P.decode_annotation(payload).items() if k != "v"}
        msg["device"] = self.device
        cycle = msg.get("cycle")
        if isinstance(cycle, int) and not isinstance(cycle, bool):
            self.set_run(cycle, msg["run_id"])
            if msg["method"]:
                self.set_method(cycle, msg["method"])
        return recv_ns, msg
