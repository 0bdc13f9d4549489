"""A host-side client of one or more edges over zenoh (used by every prc-host tool)."""

from __future__ import annotations

import time

import numpy as np

from prc_control.shared import protocol as P
from prc_control.shared.zenoh_config import DEFAULT_EDGE_ENDPOINT, HOST_LEASE_MS, make_config

DEFAULT_CONNECT = [DEFAULT_EDGE_ENDPOINT]


class CommandFailed(RuntimeError):
    """The edge refused a command (the message is the edge's) or did not answer."""


def open_session(config_file: str = "", connect: list[str] | None = None,
                 mode: str = "peer", listen: list[str] | None = None):
    """Open a zenoh session for a host tool (a loopback peer of the edge by default)."""
    import zenoh

    from prc_control.shared.endpoints import check_endpoints

    if not config_file and not connect and not listen:
        connect = DEFAULT_CONNECT
    try:
        check_endpoints(connect, "--connect")
        check_endpoints(listen, "--listen")
    except ValueError as exc:
        raise SystemExit(f"prc-host: {exc}") from None
    try:
        return zenoh.open(make_config(config_file, mode, listen, connect, HOST_LEASE_MS))
    except zenoh.ZError as exc:
        raise SystemExit(f"zenoh: cannot open a session ({config_file or connect}): {exc}") \
            from None


READY_LINE = "ready in "  #: what an edge writes to stderr once it serves (edge/runtime/app.py)


def wait_edge_ready(proc, log_path, timeout_s: float) -> bool:
    """Poll (every 20 ms, at most ``timeout_s``) until the edge process ``proc`` (a
    ``subprocess.Popen``) has written its READY line to ``log_path`` (its stderr), or has
    exited; True once it is ready.

    For a tool that starts an edge and then connects to it: a zenoh session opened before
    the edge listens connects at zenoh's connect-retry backoff (1 s, then 2 s and 4 s
    later), up to 4 s after READY; opened after READY, at once."""
    from pathlib import Path

    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            if READY_LINE in Path(log_path).read_text(errors="replace"):
                return True
        except OSError:
            pass  # not created yet
        if proc.poll() is not None:
            return False
        time.sleep(0.02)
    return False


def device_of(key: str, prefix: str, topic: str) -> str | None:
    """``edge-1`` for ``<prefix>/edge-1/<topic>``; None for any other key."""
    head, tail = f"{prefix}/", f"/{topic}"
    if not (key.startswith(head) and key.endswith(tail)):
        return None
    dev = key[len(head):len(key) - len(tail)]
    return dev if dev and "/" not in dev else None


def live_devices(session, prefix: str, timeout_s: float = 1.0) -> list[str]:
    """Device names with a liveliness token ``<prefix>/<device>/alive``, sorted."""
    found = set()
    for reply in session.liveliness().get(P.wildcard(prefix, "alive"), timeout=timeout_s):
        if reply.ok is not None:
            dev = device_of(str(reply.ok.key_expr), prefix, "alive")
            if dev:
                found.add(dev)
    return sorted(found)


class EdgeClient:
    """Commands, references and status of one device."""

    def __init__(self, session, device: str, prefix: str = P.DEFAULT_PREFIX) -> None:
        self.session = session
        self.keys = P.Keys(prefix, device)
        self._ref_pub = None

    @property
    def ref_pub(self):
        """The reference publisher, declared at first use (a client that only queries,
        such as a recorder's, declares nothing)."""
        if self._ref_pub is None:
            self._ref_pub = self.session.declare_publisher(self.keys.reference,
                                                           encoding="application/msgpack")
        return self._ref_pub

    def command(self, cmd: str, timeout_s: float = 5.0, **args) -> dict:
        """Send a command; return its ``result`` or raise ``CommandFailed``."""
        payload = P.encode_command(cmd, **args)
        t0 = time.monotonic()
        for reply in self.session.get(self.keys.command, payload=payload, timeout=timeout_s):
            if reply.ok is None:
                raise CommandFailed(f"{self.keys.device} {cmd}: {reply.err.payload.to_bytes()!r}")
            msg = P.decode_reply(reply.ok.payload.to_bytes())
            if not msg["ok"]:
                raise CommandFailed(f"{self.keys.device} {cmd}: {msg['error']}")
            return msg["result"]
        waited_s = time.monotonic() - t0
        raise CommandFailed(f"{self.keys.device} {cmd}: {self.no_answer(waited_s, timeout_s)}")

    def no_answer(self, waited_s: float, timeout_s: float) -> str:
        """Why a command got no reply, from the devices' liveliness tokens: no such
        device (and the live ones), or a live one that did not answer in time."""
        device, prefix = self.keys.device, self.keys.prefix
        live = live_devices(self.session, prefix)
        if device not in live:
            where = (f"live: {', '.join(live)}" if live else
                     "no device is live there: is the edge running and reachable?")
            return f"no device {device} under {prefix}/ ({where})"
        if waited_s < 0.9 * timeout_s:
            return (f"{device} is live but nothing answered its command (the query ended "
                    f"after {waited_s:.1f} s)")
        return f"{device} is live but did not answer within {timeout_s:g} s"

    def wait_alive(self, timeout_s: float = 30.0) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for reply in self.session.liveliness().get(self.keys.alive, timeout=0.5):
                if reply.ok is not None:
                    return True
            time.sleep(0.1)
        return False

    def send_reference(self, start: int, samples_deg: np.ndarray, end: int | None = None,
                       channel: str | None = None) -> None:
        """One reference chunk: for ``channel`` alone, or (None) for every channel."""
        if channel is None:  # the chunk of an edge without channels, byte for byte
            self.ref_pub.put(P.encode_reference(start, samples_deg, end))
        else:
            self.ref_pub.put(P.encode_reference(start, samples_deg, end, channel=channel))

    def stream(self, samples_deg, chunk: int = 200, ahead: int = 2000,
               poll_s: float = 0.02, on_progress=None, should_stop=None) -> None:
        """Stream a whole reference, keeping ``ahead`` samples buffered on the edge.

        ``samples_deg`` is one array (sent to every channel) or ``{channel: array}`` of
        one length (``host.net.references.plan``; the key None: every channel). Pacing
        follows the edge's reported consumption (``status``; of the channel furthest
        behind), so the edge's sample clock, not the host's, sets the rate:
        faster-than-real-time simulated edges are fed as fast as they consume.
        """
        refs = samples_deg if isinstance(samples_deg, dict) else {None: samples_deg}
        n = next(iter(refs.values())).shape[0]
        ahead = max(ahead, chunk)
        sent = 0
        while True:
            st = self.command("status")
            consumed = consumed_of(st, refs)
            while sent < n and sent - consumed < ahead:
                m = min(chunk, n - sent)
                for channel, samples in refs.items():
                    self.send_reference(sent, samples[sent:sent + m], end=n, channel=channel)
                sent += m
            if on_progress is not None:
                on_progress(consumed, n, st)
            if st["state"] != "RUNNING" and consumed > 0:
                return
            if should_stop is not None and should_stop():
                return
            time.sleep(poll_s)


def consumed_of(status: dict, refs: dict) -> int:
    """Samples consumed of the streamed channels, the least of them (``ref_index`` of the
    status's ``channels`` entries; of the status itself on an edge without channels)."""
    per = {c["name"]: int(c["ref_index"]) for c in status.get("channels") or ()}
    names = [c for c in refs if c is not None] or list(per)
    if not names:
        return int(status["ref_index"])
    return min(per.get(c, int(status["ref_index"])) for c in names)
