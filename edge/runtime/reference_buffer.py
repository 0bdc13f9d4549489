"""A bounded ring of reference samples addressed by absolute sample index.

The host (or a local source) puts chunks of samples ahead of time; the loop asks for the
window ``[k, k + lookahead]`` it needs at step k. Slot ``i % capacity`` holds sample ``i``;
a second array remembers which index each slot holds, so a stale or missing sample is
detected rather than silently used. A reference can be given an end: past its last sample
the last value is held (as in the offline simulations).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _window(values, index, k, n, end, out) -> bool:
    cap = values.shape[0]
    for j in range(n):
        i = k + j
        if end >= 0 and i >= end:
            i = end - 1
        slot = i % cap
        if index[slot] != i:
            return False
        out[j] = values[slot]
    return True


@njit(cache=True, nogil=True)
def _put(values, index, start, samples, lowest) -> int:
    cap = values.shape[0]
    for j in range(samples.shape[0]):
        if not math.isfinite(samples[j]):
            return -1
    written = 0
    for j in range(samples.shape[0]):
        i = start + j
        if i < lowest:
            continue  # already consumed
        slot = i % cap
        values[slot] = samples[j]
        index[slot] = i
        written += 1
    return written


@njit(cache=True, nogil=True)
def available(highest: int, k: int) -> int:
    """Samples available from index ``k`` on, given the highest index received."""
    return highest - k + 1 if highest >= k else 0


@njit(cache=True, nogil=True)
def finished(end: int, k: int) -> bool:
    """Step ``k`` is past the end of a finite reference (``end`` >= 0)."""
    return end >= 0 and k >= end


class ReferenceBuffer:
    """Reference samples by index, bounded to ``capacity`` samples.

    Parameters
    ----------
    capacity : int
        Ring size in samples (at least twice the window).
    """

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self.values = np.empty(self.capacity)
        self.values.fill(0.0)  # resident now, not on first use
        self.index = np.full(self.capacity, -1, dtype=np.int64)
        self.end = -1           # one past the last sample, -1 while open-ended
        self.highest = -1       # highest index received
        self.consumed = 0       # the loop's current index: lower samples are no longer needed
        self.rejected = 0       # samples refused (non-finite, or beyond the ring's reach)

    def clear(self) -> None:
        self.index[:] = -1
        self.end = -1
        self.highest = -1
        self.consumed = 0

    def put(self, start: int, samples: np.ndarray) -> int:
        """Store ``samples`` as indices ``start, start+1, ...``; return how many were stored.

        Refused whole (counted in ``rejected``): any non-finite sample, or a chunk that
        would overwrite samples the loop has not consumed yet.
        """
        n = samples.shape[0]
        if start < 0 or start + n - self.consumed > self.capacity:
            self.rejected += n
            return 0
        written = _put(self.values, self.index, start, samples, self.consumed)
        if written < 0:
            self.rejected += n
            return 0
        if n:
            self.highest = max(self.highest, start + n - 1)
        return written

    def set_end(self, end: int) -> None:
        """The reference has ``end`` samples (indices ``0 .. end-1``)."""
        self.end = int(end)

    def window(self, k: int, out: np.ndarray) -> bool:
        """Fill ``out`` with samples ``k .. k+len(out)-1``; False if any is missing."""
        return _window(self.values, self.index, k, out.shape[0], self.end, out)

    def level(self, k: int) -> int:
        """Samples available from index k on (contiguous), capped at the ring size."""
        return available(self.highest, k)

    def finished(self, k: int) -> bool:
        """True once step k is past the end of a finite reference."""
        return finished(self.end, k)


def parse_local_source(spec: str, period_s: float):
    """A local reference source from ``sine:freq=0.1,min=10,max=50[,duration=60]`` or
    ``csv:PATH`` (one value per line, or the first column; a header line is skipped).

    Returns an object with ``fill(buffer, k)`` that keeps the buffer topped up without
    allocating per call after construction.
    """
    kind, _, rest = spec.partition(":")
    if kind == "sine":
        params = {}
        for item in filter(None, rest.split(",")):
            key, _, value = item.partition("=")
            try:
                params[key.strip()] = float(value)
            except ValueError:
                raise ValueError(f"--reference {spec!r}: {item!r} is not KEY=NUMBER") from None
        unknown = set(params) - {"freq", "min", "max", "duration"}
        if unknown:
            raise ValueError(f"--reference {spec!r}: unknown key(s) {', '.join(sorted(unknown))}"
                             f"; use freq, min, max, duration")
        freq, lo, hi = params.get("freq", 0.1), params.get("min", 10.0), params.get("max", 50.0)
        if not (freq > 0 and math.isfinite(freq)) or not lo < hi:
            raise ValueError(f"--reference {spec!r}: need freq > 0 and min < max")
        duration = params.get("duration")
        end = int(round(duration / period_s)) if duration else -1
        return SineSource(freq, lo, hi, period_s, end)
    if kind == "csv" or spec.endswith(".csv"):
        path = rest if kind == "csv" else spec
        return ArraySource(load_csv_reference(path))
    raise ValueError(f"--reference {spec!r}: expected sine:freq=..,min=..,max=.. or csv:PATH")


def load_csv_reference(path: str) -> np.ndarray:
    """Load a reference in deg, one sample per control period, with clear errors."""
    try:
        lines = open(path).read().splitlines()  # noqa: SIM115 - small file, read once
    except OSError as exc:
        raise ValueError(f"reference file {path}: {exc.strerror}") from None
    values = []
    for n, line in enumerate(lines, 1):
        cell = line.split(",")[0].strip()
        if not cell:
            continue
        try:
            v = float(cell)
        except ValueError:
            if n == 1:
                continue  # header
            raise ValueError(f"reference file {path}, line {n}: {cell!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"reference file {path}, line {n}: {cell!r} is not finite")
        values.append(v)
    if not values:
        raise ValueError(f"reference file {path}: no samples")
    return np.array(values)


class SineSource:
    """``mid - amp cos(2 pi f t)``: starts at its minimum, like the experiment's sines."""

    def __init__(self, freq_hz: float, lo: float, hi: float, period_s: float, end: int,
                 chunk: int = 256) -> None:
        self.omega = 2.0 * math.pi * freq_hz * period_s
        self.mid, self.amp = 0.5 * (lo + hi), 0.5 * (hi - lo)
        self.end = end
        self.next = 0
        self._k = np.arange(chunk, dtype=np.float64)
        self._chunk = np.empty(chunk)

    def fill(self, buf: ReferenceBuffer, k: int) -> None:
        if self.end >= 0:
            buf.set_end(self.end)
        while self.next - k < buf.capacity // 2 and (self.end < 0 or self.next < self.end):
            np.add(self._k, float(self.next), out=self._chunk)
            np.multiply(self._chunk, self.omega, out=self._chunk)
            np.cos(self._chunk, out=self._chunk)
            np.multiply(self._chunk, -self.amp, out=self._chunk)
            np.add(self._chunk, self.mid, out=self._chunk)
            n = self._chunk.shape[0] if self.end < 0 else min(self._chunk.shape[0],
                                                                self.end - self.next)
            buf.put(self.next, self._chunk[:n])
            self.next += n


class ArraySource:
    """A finite reference held in memory (e.g. from a CSV file)."""

    def __init__(self, samples: np.ndarray, chunk: int = 256) -> None:
        self.samples = np.ascontiguousarray(samples, dtype=np.float64)
        self.end = self.samples.shape[0]
        self.next = 0
        self.chunk = chunk

    def fill(self, buf: ReferenceBuffer, k: int) -> None:
        buf.set_end(self.end)
        while self.next - k < buf.capacity // 2 and self.next < self.end:
            n = min(self.chunk, self.end - self.next)
            buf.put(self.next, self.samples[self.next:self.next + n])
            self.next += n
