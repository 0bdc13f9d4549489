"""A small non-blocking sd_notify: one datagram per message to ``$NOTIFY_SOCKET``.

The PyPI ``sdnotify`` package uses a blocking socket, which stalls when the receiver's
queue is full; here a full queue drops the message and counts it instead.
"""

from __future__ import annotations

import os
import socket


class Notifier:
    """Send ``READY=1``, ``WATCHDOG=1``, ``STATUS=...`` to systemd, if it is listening.

    ``watchdog_interval_s`` is half of ``$WATCHDOG_USEC`` (0 when there is no watchdog).
    """

    def __init__(self, env: dict | None = None) -> None:
        env = os.environ if env is None else env
        self.address = env.get("NOTIFY_SOCKET", "")
        self.sock: socket.socket | None = None
        self.dropped = 0
        self.sent = 0
        if self.address:
            addr = self.address
            if addr.startswith("@"):
                addr = "\0" + addr[1:]
            self._addr = addr
            self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self.sock.setblocking(False)
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        mine = not pid or pid == str(os.getpid())
        self.watchdog_interval_s = int(usec) / 2e6 if usec.isdigit() and mine else 0.0
        self._ready = b"READY=1"
        self._watchdog = b"WATCHDOG=1"

    @property
    def enabled(self) -> bool:
        return self.sock is not None

    def send(self, message: bytes) -> bool:
        if self.sock is None:
            return False
        try:
            self.sock.sendto(message, self._addr)
        except (BlockingIOError, OSError):
            self.dropped += 1
            return False
        self.sent += 1
        return True

    def ready(self, status: str = "") -> None:
        self.send(self._ready + (b"\nSTATUS=" + status.encode() if status else b""))

    def watchdog(self) -> None:
        self.send(self._watchdog)

    def status(self, text: str) -> None:
        self.send(b"STATUS=" + text.encode())

    def stopping(self) -> None:
        self.send(b"STOPPING=1")

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
