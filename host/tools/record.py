"""``prc-host record``: telemetry of one or every device into a crash-safe MCAP file.

The payloads are stored exactly as they arrived (msgpack, ``docs/protocol.md``), one
schema-less MCAP channel per device topic with message encoding ``msgpack``. Message
``log_time`` is the receive time (ns since the UNIX epoch), ``publish_time`` the ``t_s``
of the batch's last row (the edge's control time, ns since the edge started), ``sequence``
the batch's ``seq`` (mod 2**32). Chunks are closed and flushed to the OS at least every
``--flush`` seconds, so a recorder killed with SIGKILL leaves a file that any MCAP reader
reads up to the last whole chunk (``prc-host export`` does).

Subscribers deliver into a zenoh ``RingChannel`` drained by the main thread: no Python
callback thread, and a stalled recorder drops the oldest samples (counted as loss from
``seq`` gaps) rather than blocking the network for every other subscriber.
"""

from __future__ import annotations

import argparse
import socket
import sys
import time

from prc_control.host.net import common as C
from prc_control.host.net.provenance import metadata
from prc_control.shared import protocol as P

DESCRIPTION = """\
Record telemetry into an MCAP file: every batch of <prefix>/*/telemetry (or of one
device), stored byte for byte as msgpack, one channel per device topic. Lost batches are
counted per device from gaps in 'seq' and printed every --report seconds and at the end;
the end-of-file metadata record 'prc-recording-summary' keeps them too. Stops after
--seconds, or on Ctrl-C / SIGTERM (the file is then finished with its summary and index).
A killed recorder leaves a file readable up to the last chunk (at most --flush seconds
are lost). Convert with `prc-host export FILE.mcap --csv OUT.csv`."""

EXAMPLES = """\
  prc-host record --out run1.mcap                          # every device, until Ctrl-C
  prc-host record --out run1.mcap --device edge-1 --seconds 60
  prc-host record --out fleet.mcap --zenoh-config deploy/zenoh/host-client.json5
  prc-host export run1.mcap --csv run1.csv --npz run1.npz
"""

CHANNEL_ENCODING = "msgpack"


class TelemetryRecorder:
    """Subscribe to telemetry and append every sample to an MCAP file.

    Parameters
    ----------
    session : zenoh.Session
        An open session.
    path : str
        Output file (overwritten).
    prefix : str
        Key prefix.
    device : str or None
        One device, or None / ``"all"`` for ``<prefix>/*/telemetry``.
    flush_s : float
        Close the current chunk and flush the file at least this often.
    chunk_bytes : int
        Close a chunk once it holds this many (uncompressed) bytes.
    queue : int
        Capacity of the zenoh ring channel (samples).
    """

    def __init__(self, session, path: str, prefix: str = P.DEFAULT_PREFIX,
                 device: str | None = None, flush_s: float = 0.5,
                 chunk_bytes: int = 256 * 1024, queue: int = 65536) -> None:
        import zenoh
        from mcap.writer import CompressionType, Writer

        self.prefix = prefix
        self.session = session
        self.key = C.key_for(prefix, device, "telemetry")
        self.flush_s = flush_s
        self.fh = open(path, "wb")  # noqa: SIM115 - closed in close()
        self.writer = Writer(self.fh, chunk_size=chunk_bytes, compression=CompressionType.ZSTD)
        self.writer.start(profile="", library="prc-host record")
        self.writer.add_metadata("prc-recording", {
            "key_expr": self.key, "prefix": prefix, "host": socket.gethostname(),
            "started_unix_ns": str(time.time_ns()), "protocol": f"prc v{P.SCHEMA_VERSION}",
            "payload": "telemetry message of docs/protocol.md, msgpack, as received"})
        self.fh.flush()
        self.channels: dict[str, int] = {}
        self.devices: dict[str, C.SeqTracker] = {}
        self.rows: dict[str, int] = {}
        self.invalid = 0
        self.messages = 0
        self._last_flush = time.monotonic()
        self.sub = session.declare_subscriber(self.key, zenoh.handlers.RingChannel(queue))

    def _channel(self, topic: str, device: str, fields: list[str]) -> int:
        ch = self.channels.get(topic)
        if ch is None:
            ch = self.writer.register_channel(topic, CHANNEL_ENCODING, 0, {
                "device": device, "fields": ",".join(fields),
                "log_time": "receive time, ns since the UNIX epoch",
                "publish_time": "t_s of the batch's last row, ns (edge control time)",
                "sequence": "telemetry seq mod 2**32"})
            self.channels[topic] = ch
            # Where this device's data come from: its configuration, versions, gains.
            self.writer.add_metadata(f"prc-device-{device}",
                                     metadata(self.session, self.prefix, device))
        return ch

    def poll(self, limit: int = 10_000) -> int:
        """Write every queued sample (at most ``limit``); return how many were written."""
        n = 0
        for _ in range(limit):
            sample = self.sub.try_recv()
            if sample is None:
                break
            self._write(sample)
            n += 1
        if time.monotonic() - self._last_flush >= self.flush_s:
            self.flush()
        return n

    def _write(self, sample) -> None:
        log_time = time.time_ns()
        topic = str(sample.key_expr)
        payload = sample.payload.to_bytes()
        device = C.device_of(topic, self.prefix, "telemetry") or topic
        seq, fields, publish_time = 0, [], 0
        try:
            seq, fields, rows = P.decode_telemetry(payload)
        except P.ProtocolError:
            self.invalid += 1  # kept in the file all the same: it is what arrived
        else:
            self.devices.setdefault(device, C.SeqTracker()).add(seq)
            self.rows[device] = self.rows.get(device, 0) + rows.shape[0]
            if rows.shape[0] and "t_s" in fields:
                t = float(rows[-1, fields.index("t_s")])
                publish_time = int(t * 1e9) if 0.0 <= t < 1.8e10 else 0
        ch = self._channel(topic, device, fields)
        self.writer.add_message(ch, log_time=log_time, data=payload,
                                publish_time=publish_time, sequence=seq & 0xFFFFFFFF)
        self.messages += 1

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS."""
        self.writer.flush()
        self._last_flush = time.monotonic()

    def summary(self) -> dict:
        return {dev: {"batches": t.received, "rows": self.rows.get(dev, 0), "lost": t.lost,
                      "restarts": t.restarts, "first_seq": t.first, "last_seq": t.last}
                for dev, t in sorted(self.devices.items())}

    def close(self) -> None:
        """Drain, write the summary metadata, finish the file (index and footer)."""
        self.poll()
        self.sub.undeclare()
        meta = {"messages": str(self.messages), "invalid": str(self.invalid),
                "ended_unix_ns": str(time.time_ns())}
        for dev, s in self.summary().items():
            meta[dev] = ",".join(f"{k}={v}" for k, v in s.items())
        self.writer.add_metadata("prc-recording-summary", meta)
        self.writer.finish()
        self.fh.close()

    def report_line(self, elapsed_s: float) -> str:
        lost = sum(t.lost for t in self.devices.values())
        lossy = [f"{d}:{t.lost}" for d, t in sorted(self.devices.items()) if t.lost]
        text = (f"record: {elapsed_s:6.1f} s, {len(self.devices)} devices, {self.messages} "
                f"batches, {sum(self.rows.values())} rows, lost {lost}")
        if lossy:
            text += " (" + " ".join(lossy[:8]) + (" ..." if len(lossy) > 8 else "") + ")"
        if self.invalid:
            text += f", {self.invalid} invalid"
        return text

    def run(self, seconds: float | None, stop: C.StopFlag, report_s: float = 5.0,
            out=sys.stderr, idle_s: float = 0.002) -> None:
        """Poll until ``seconds`` elapse or ``stop`` is set, reporting every ``report_s``."""
        t0 = time.monotonic()
        next_report = t0 + report_s
        while not stop:
            now = time.monotonic()
            if seconds is not None and now - t0 >= seconds:
                break
            if report_s > 0 and now >= next_report:
                next_report += report_s
                print(self.report_line(now - t0), file=out, flush=True)
            if self.poll() == 0:
                stop.wait(idle_s)


def summary_table(summary: dict) -> str:
    header = ["DEVICE", "BATCHES", "ROWS", "LOST", "LOSS_%", "RESTARTS", "FIRST_SEQ", "LAST_SEQ"]
    rows = []
    for dev, s in summary.items():
        total = s["batches"] + s["lost"]
        rows.append([dev, s["batches"], s["rows"], s["lost"],
                     f"{100.0 * s['lost'] / total if total else 0.0:.2f}", s["restarts"],
                     s["first_seq"], s["last_seq"]])
    return C.table(header, rows)


def run(args: argparse.Namespace) -> int:
    prefix = C.check_prefix(args.prefix)
    if args.seconds is not None and not args.seconds > 0:
        raise SystemExit("prc-host record: --seconds must be > 0")
    if not args.flush > 0:
        raise SystemExit("prc-host record: --flush must be > 0")
    session = C.open_from_args(args)
    stop = C.StopFlag()
    try:
        try:
            rec = TelemetryRecorder(session, args.out, prefix, args.device, flush_s=args.flush)
        except OSError as exc:
            raise SystemExit(f"prc-host record: {args.out}: {exc.strerror}") from None
        print(f"record: {rec.key} -> {args.out}" + (f" for {args.seconds:g} s" if args.seconds
                                                     else " until Ctrl-C"),
              file=sys.stderr, flush=True)
        t0 = time.monotonic()
        try:
            rec.run(args.seconds, stop, args.report)
        finally:
            rec.close()
        print(rec.report_line(time.monotonic() - t0) + (f" (stopped on {stop.signal})"
                                                         if stop.signal else ""),
              file=sys.stderr, flush=True)
        print(summary_table(rec.summary()) if rec.devices else "no telemetry received")
    finally:
        session.close()
        stop.restore()
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("record", help="record telemetry into an MCAP file",
                       **C.parser_kwargs(DESCRIPTION, EXAMPLES))
    p.add_argument("--out", required=True, metavar="FILE.mcap", help="output file")
    p.add_argument("--device", metavar="D", default="all",
                   help="one device, or 'all' (default): <prefix>/*/telemetry")
    p.add_argument("--seconds", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--flush", type=float, default=0.5, metavar="S",
                   help="close a chunk and flush at least every S seconds (default 0.5)")
    p.add_argument("--report", type=float, default=5.0, metavar="S",
                   help="print progress and loss every S seconds (0: never; default 5)")
    C.add_zenoh_args(p)
    p.set_defaults(func=run, needs=("mcap",))
