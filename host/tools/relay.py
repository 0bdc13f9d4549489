"""From zenoh to Foxglove channels: every device's telemetry, status, events, configuration
and run annotations as the JSON channels of ``host/tools/channels.py`` (the telemetry of a
device of several channels on a topic per channel).

``DeviceRelay`` subscribes (zenoh ``RingChannel``s drained by the caller's thread: no
Python callback thread, and a stalled relay drops the oldest samples, counted as loss from
``seq`` gaps, rather than blocking the network for every other subscriber) and logs to
the channels of one Foxglove SDK ``Context``. What listens to that context decides where
the messages go: an MCAP file (``prc-host record``) or the SDK's WebSocket server
(``prc-host foxglove``). The configuration is asked of the edge (``get_config``) when a
device is first seen, after a command that changes it, and after the edge restarts.
"""

from __future__ import annotations

import time

from prc_control.host.net import common as C
from prc_control.host.net.client import CommandFailed, EdgeClient
from prc_control.host.tools import channels as CH
from prc_control.shared import protocol as P

RAW_ENCODING = "msgpack"
SUBSCRIBED = ("telemetry", "status", "events", "annotation")
#: Commands after which the relay asks the edge for its configuration again.
CONFIG_COMMANDS = ("set_config", "set_gains", "set_method")


class DeviceRelay:
    """Subscribe to every device topic and log JSON messages to a Foxglove context.

    Parameters
    ----------
    session : zenoh.Session
        An open session.
    ctx : foxglove.Context
        Where the channels are created (its sinks receive the messages).
    prefix : str
        Key prefix.
    device : str or None
        One device, or None / ``"all"`` for every device.
    queue : int
        Capacity of each zenoh ring channel (samples).
    raw_msgpack : bool
        Also log every telemetry batch as received (``/<device>/telemetry_msgpack``).
    query_timeout_s : float
        Timeout of the relay's ``status`` and ``get_config`` queries.
    """

    def __init__(self, session, ctx, prefix: str = P.DEFAULT_PREFIX,
                 device: str | None = None, queue: int = 65536, raw_msgpack: bool = False,
                 query_timeout_s: float = 2.0) -> None:
        import zenoh

        self.prefix = prefix
        self.session = session
        self.ctx = ctx
        self.key = C.key_for(prefix, device, "telemetry")
        self.raw_msgpack = raw_msgpack
        self.query_timeout_s = query_timeout_s
        self.channels: dict[tuple[str, str, str | None], object] = {}
        self.tracks: dict[str, CH.DeviceTrack] = {}
        self.configs: dict[str, dict] = {}
        self._config_due: dict[str, str] = {}
        self.invalid = 0
        self.messages = 0
        self.subs = [(kind, session.declare_subscriber(C.key_for(prefix, device, kind),
                                                       zenoh.handlers.RingChannel(queue)))
                     for kind in SUBSCRIBED]

    def _new_device(self, device: str) -> None:
        """A device seen for the first time (before its first message is logged)."""

    def _after_poll(self) -> None:
        """Called at the end of every ``poll``."""

    def undeclare(self) -> None:
        for _kind, sub in self.subs:
            sub.undeclare()
        self.subs = []

    @property
    def devices(self) -> dict[str, C.SeqTracker]:
        """Telemetry loss accounting of every device that sent telemetry."""
        return {d: t.tel for d, t in self.tracks.items() if t.tel.received}

    # ---- channels --------------------------------------------------------------------
    def _channel(self, device: str, kind: str, channel: str | None = None):
        """The Foxglove channel of a device's ``kind`` (of one of its channels, for
        telemetry of a device of several)."""
        ch = self.channels.get((device, kind, channel))
        if ch is None:
            import foxglove

            meta = {"device": device, "prefix": self.prefix,
                    **({"channel": channel} if channel is not None else {})}
            if kind == "telemetry_msgpack":
                ch = self.ctx._create_channel(CH.topic(device, kind),
                                              message_encoding=RAW_ENCODING, schema=None,
                                              metadata={**meta, "payload": "telemetry batch "
                                                        "of docs/protocol.md, as received"})
            else:
                ch = foxglove.Channel(CH.topic(device, kind, channel), schema=CH.schema(kind),
                                      context=self.ctx, metadata=meta)
            self.channels[(device, kind, channel)] = ch
        return ch

    def _log(self, device: str, kind: str, log_ns: int, msg: dict,
             channel: str | None = None) -> None:
        self._channel(device, kind, channel).log(CH.json_bytes(msg), log_time=log_ns)

    def _track(self, device: str) -> CH.DeviceTrack:
        track = self.tracks.get(device)
        if track is None:
            track = self.tracks[device] = CH.DeviceTrack(device)
            self._new_device(device)
            self._discover(track)
        return track

    def _discover(self, track: CH.DeviceTrack) -> None:
        client = EdgeClient(self.session, track.device, self.prefix)
        try:
            st = client.command("status", timeout_s=self.query_timeout_s)
        except (CommandFailed, P.ProtocolError):
            return
        track.status(P.encode_status(st), time.time_ns())
        self._config_due[track.device] = "start"

    def _refresh_configs(self) -> None:
        due, self._config_due = self._config_due, {}
        for device, reason in due.items():
            client = EdgeClient(self.session, device, self.prefix)
            try:
                cfg = client.command("get_config", timeout_s=self.query_timeout_s)["config"]
            except (CommandFailed, P.ProtocolError, KeyError):
                continue
            if cfg != self.configs.get(device):
                self.configs[device] = cfg
                self._log(device, "config", time.time_ns(),
                          {"device": device, "reason": reason, "config": cfg})

    # ---- messages --------------------------------------------------------------------
    def poll(self, limit: int = 10_000) -> int:
        """Write every queued sample (at most ``limit`` per topic); return how many."""
        n = 0
        for kind, sub in self.subs:
            for _ in range(limit):
                sample = sub.try_recv()
                if sample is None:
                    break
                self._write(kind, sample)
                n += 1
        if self._config_due:
            self._refresh_configs()
        self._after_poll()
        return n

    def _write(self, kind: str, sample) -> None:
        recv_ns = time.time_ns()
        key = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        device = C.device_of(key, self.prefix, kind) or key.replace("/", "_")
        track = self._track(device)
        if kind == "telemetry":
            self.messages += 1
            if self.raw_msgpack:
                self._channel(device, "telemetry_msgpack").log(payload, log_time=recv_ns)
            restarts = track.tel.restarts
        try:
            if kind == "telemetry":
                for log_ns, msg, channel in track.telemetry(payload, recv_ns):
                    self._log(device, kind, log_ns, msg, channel)
                if track.tel.restarts != restarts:
                    self._config_due[device] = "edge restarted"
                return
            log_ns, msg = getattr(track, {"events": "event"}.get(kind, kind))(payload, recv_ns)
        except P.ProtocolError:
            self.invalid += 1
            return
        self._log(device, kind, log_ns, msg)
        if kind == "events" and msg["kind"] == "command" and msg.get("ok") \
                and msg.get("cmd") in CONFIG_COMMANDS:
            self._config_due[device] = str(msg["cmd"])

    def summary(self) -> dict:
        return {dev: {"batches": t.tel.received, "rows": t.rows, "lost": t.tel.lost,
                      "restarts": t.tel.restarts, "first_seq": t.tel.first,
                      "last_seq": t.tel.last, "events": t.events.received,
                      "events_lost": t.events.lost}
                for dev, t in sorted(self.tracks.items())}

