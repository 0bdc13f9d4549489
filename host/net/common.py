"""Options, session opening, signal handling and sequence tracking shared by the tools."""

from __future__ import annotations

import argparse
import signal
import threading
import time
from dataclasses import dataclass

from prc_control.host.net.client import device_of, live_devices  # noqa: F401 - C.device_of
from prc_control.shared import protocol as P
from prc_control.shared.zenoh_config import DEFAULT_EDGE_ENDPOINT

DEFAULT_CONNECT = DEFAULT_EDGE_ENDPOINT


def add_zenoh_args(p: argparse.ArgumentParser) -> None:
    """``--connect`` (repeatable), ``--zenoh-config`` and ``--prefix``."""
    g = p.add_argument_group("zenoh")
    g.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help=f"endpoint of an edge or a router, repeatable (default {DEFAULT_CONNECT}"
                        f" unless --zenoh-config is given)")
    g.add_argument("--zenoh-config", metavar="FILE.json5", default="",
                   help="zenoh JSON5 configuration, e.g. deploy/zenoh/host-client.json5 "
                        "(--connect endpoints replace the file's endpoints)")
    g.add_argument("--prefix", default=P.DEFAULT_PREFIX,
                   help=f"key prefix: <prefix>/<device>/... (default {P.DEFAULT_PREFIX})")


def parser_kwargs(description: str, examples: str) -> dict:
    """Keyword arguments of ``add_parser`` for a teaching ``--help`` with examples."""
    return {"description": description, "epilog": "examples:\n" + examples,
            "formatter_class": argparse.RawDescriptionHelpFormatter}


def open_from_args(args: argparse.Namespace, mode: str = "peer"):
    """A zenoh session from ``--connect`` / ``--zenoh-config`` (SystemExit when it fails)."""
    from prc_control.host.net.client import open_session

    try:
        return open_session(args.zenoh_config, args.connect, mode=mode)
    except ValueError as exc:  # a missing or invalid config file
        raise SystemExit(f"prc-host {args.command}: {exc}") from None


def check_prefix(prefix: str) -> str:
    """The prefix, validated like the edge validates it (SystemExit otherwise)."""
    try:
        P.Keys(prefix, "x")
    except ValueError as exc:
        raise SystemExit(f"--prefix: {exc}") from None
    return prefix


def key_for(prefix: str, device: str | None, topic: str) -> str:
    """One device's key, or ``<prefix>/*/<topic>`` when ``device`` is None or ``all``."""
    if device is None or device == "all":
        return P.wildcard(prefix, topic)
    try:
        return getattr(P.Keys(prefix, device), topic)
    except ValueError as exc:
        raise SystemExit(f"--device: {exc}") from None


class StopFlag:
    """Set by SIGINT or SIGTERM; the previous handlers are restored by ``restore()``."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal = ""
        self._old = {s: signal.signal(s, self._on) for s in (signal.SIGINT, signal.SIGTERM)}

    def _on(self, signum, _frame) -> None:
        self.signal = signal.Signals(signum).name
        self.event.set()

    def __bool__(self) -> bool:
        return self.event.is_set()

    def wait(self, seconds: float) -> bool:
        return self.event.wait(seconds)

    def restore(self) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)


@dataclass
class SeqTracker:
    """Loss accounting of one device's telemetry from its ``seq`` numbers.

    The first batch seen sets the baseline (batches before the subscription are not loss).
    A gap ``seq > last + 1`` counts ``seq - last - 1`` lost batches; ``seq <= last`` means
    the edge restarted (its ``seq`` starts again at 0): counted in ``restarts``, new baseline.
    """

    received: int = 0
    lost: int = 0
    restarts: int = 0
    first: int = -1
    last: int = -1

    def add(self, seq: int) -> int:
        """Account for batch ``seq``; return how many batches were lost just before it."""
        self.received += 1
        gap = 0
        if self.last < 0:
            self.first = seq
        elif seq > self.last + 1:
            gap = seq - self.last - 1
            self.lost += gap
        elif seq <= self.last:
            self.restarts += 1
        self.last = seq
        return gap

    @property
    def loss_fraction(self) -> float:
        total = self.received + self.lost
        return self.lost / total if total else 0.0


def drain(handler, limit: int = 100_000) -> list:
    """Everything queued in a zenoh handler right now (at most ``limit`` items)."""
    out = []
    for _ in range(limit):
        item = handler.try_recv()
        if item is None:
            break
        out.append(item)
    return out


def status_queries(session, prefix: str, devices, timeout_s: float) -> dict[str, dict | str]:
    """``status`` of several devices at once: device -> status dict, or an error text.

    All queries are sent before any reply is awaited, so N devices take one timeout at most.
    """
    payload = P.encode_command("status")
    pending = {d: session.get(P.Keys(prefix, d).command, payload=payload, timeout=timeout_s)
               for d in devices}
    out: dict[str, dict | str] = {}
    for dev, replies in pending.items():
        out[dev] = "no answer"
        for reply in replies:
            if reply.ok is None:
                out[dev] = f"error reply: {reply.err.payload.to_bytes()[:80]!r}"
                continue
            try:
                msg = P.decode_reply(reply.ok.payload.to_bytes())
            except P.ProtocolError as exc:
                out[dev] = f"bad reply: {exc}"
                continue
            out[dev] = msg["result"] if msg["ok"] else f"refused: {msg.get('error', '')}"
    return out


def table(header: list[str], rows: list[list]) -> str:
    """A plain text table, columns padded to their widest cell."""
    cells = [header] + [[str(c) for c in r] for r in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(header))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip()
                     for r in cells)


def now_s() -> float:
    return time.monotonic()


def by_channel(rows, fields: list[str]) -> dict[int, object]:
    """Telemetry rows split by their ``channel`` column (the channel's index),
    ascending; every row under 0 when there is no such column (an edge older than
    channels). Rows whose column is not a whole number are in none."""
    if "channel" not in fields:
        return {0: rows}
    col = rows[:, fields.index("channel")]
    return {int(c): rows[col == c] for c in sorted(set(col.tolist()))
            if c == c and c == int(c)}
