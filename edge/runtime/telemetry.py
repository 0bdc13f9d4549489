"""Telemetry: one fixed-size record per cycle in a preallocated ring, and a recorder.

The loop writes one row per cycle into ``TelemetryRing.rows`` (float64, one column per
field), which allocates nothing. ``Recorder`` is a thread started *before* the loop raises
its priority: every 0.2 s it copies the new rows and appends them to a file, spending its
time in ``write()`` (which releases the GIL); if it ever falls more than a ring behind,
the lost rows are counted, never silently dropped.

Record file: a 4096-byte header (``PRCTEL1\\n`` + JSON with the field names, padded with
spaces) followed by raw little-endian float64 rows, so a file cut short by a crash is still
readable up to its last whole row.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import numpy as np

from prc_control.shared.telemetry import FIELDS, N_FIELDS, F  # noqa: F401 - the wire's columns

MAGIC = b"PRCTEL1\n"
HEADER_BYTES = 4096


class TelemetryRing:
    """``capacity`` rows of ``N_FIELDS`` float64; ``written`` counts every row ever written."""

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        # Written once now so every page is resident from the start: a lazily zeroed ring
        # would grow the process by its size (12 MB by default) during the first minutes.
        self.rows = np.empty((self.capacity, N_FIELDS))
        self.rows.fill(0.0)
        self.written = 0

    def next_row(self) -> np.ndarray:
        """The row to fill for this cycle (a view; call ``commit()`` after filling it)."""
        return self.rows[self.written % self.capacity]

    def row_at(self, i: int) -> np.ndarray:
        """Row ``i`` of all ever written (a view), for a cycle filling several rows."""
        return self.rows[i % self.capacity]

    def commit(self, n: int = 1) -> None:
        """The next ``n`` rows are filled: readers may take them."""
        self.written += n

    def latest(self, n: int) -> np.ndarray:
        """A copy of the last ``n`` rows in order (for tests and the bridge)."""
        n = min(n, self.written, self.capacity)
        idx = (np.arange(self.written - n, self.written)) % self.capacity
        return self.rows[idx].copy()


class Recorder(threading.Thread):
    """Append every telemetry row to ``path`` from a background thread."""

    def __init__(self, ring: TelemetryRing, path: str | Path, period_s: float = 0.2) -> None:
        super().__init__(name="telemetry-recorder", daemon=True)
        self.ring = ring
        self.path = Path(path)
        self.period_s = period_s
        self.saved = 0
        self.lost = 0
        self._halt = threading.Event()
        header = MAGIC + json.dumps({"fields": FIELDS, "dtype": "<f8"}).encode()
        if len(header) >= HEADER_BYTES:
            raise ValueError("telemetry header too long")
        self._fh = open(self.path, "wb")  # noqa: SIM115 - closed in run()
        self._fh.write(header.ljust(HEADER_BYTES, b" "))
        self._fh.flush()

    def run(self) -> None:
        try:
            while not self._halt.wait(self.period_s):
                self._drain()
            self._drain()
        finally:
            self._fh.close()

    def _drain(self) -> None:
        end = self.ring.written
        if end - self.saved > self.ring.capacity:
            self.lost += end - self.saved - self.ring.capacity
            self.saved = end - self.ring.capacity
        while self.saved < end:
            start = self.saved % self.ring.capacity
            stop = min(start + (end - self.saved), self.ring.capacity)
            self._fh.write(self.ring.rows[start:stop].astype("<f8").tobytes())
            self.saved += stop - start
        self._fh.flush()

    def close(self) -> None:
        """Write what is left and close the file (call after the loop has stopped)."""
        self._halt.set()
        self.join(timeout=10.0)


def read_record_file(path: str | Path) -> np.ndarray:
    """Load a record file as a structured array with one named float64 field per column."""
    raw = Path(path).read_bytes()
    if not raw.startswith(MAGIC) or len(raw) < HEADER_BYTES:
        raise ValueError(f"{path}: not a telemetry record file (bad header)")
    meta = json.loads(raw[len(MAGIC):HEADER_BYTES].decode().strip())
    fields = meta["fields"]
    body = raw[HEADER_BYTES:]
    n = len(body) // (8 * len(fields))
    data = np.frombuffer(body[:n * 8 * len(fields)], dtype="<f8").reshape(n, len(fields))
    out = np.zeros(n, dtype=[(f, "<f8") for f in fields])
    for i, f in enumerate(fields):
        out[f] = data[:, i]
    return out
