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

from prc_control.shared import references as R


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


# ``ReferenceBuffer.meta`` (int64): what the compiled cycle reads of the ring.
RM_END, RM_HIGHEST, RM_CONSUMED = 0, 1, 2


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
        self.meta = np.array([-1, -1, 0], dtype=np.int64)  # RM_*: end, highest, consumed
        self.rejected = 0       # samples refused (non-finite, or beyond the ring's reach)

    @property
    def end(self) -> int:
        """One past the last sample; -1 while open-ended."""
        return int(self.meta[RM_END])

    @property
    def highest(self) -> int:
        """The highest index received; -1 before any."""
        return int(self.meta[RM_HIGHEST])

    @property
    def consumed(self) -> int:
        """The loop's current index: lower samples are no longer needed."""
        return int(self.meta[RM_CONSUMED])

    @consumed.setter
    def consumed(self, k: int) -> None:
        self.meta[RM_CONSUMED] = k

    def clear(self) -> None:
        self.index[:] = -1
        self.meta[RM_END] = self.meta[RM_HIGHEST] = -1
        self.meta[RM_CONSUMED] = 0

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
        if n and start + n - 1 > self.meta[RM_HIGHEST]:
            self.meta[RM_HIGHEST] = start + n - 1
        return written

    def set_end(self, end: int) -> None:
        """The reference has ``end`` samples (indices ``0 .. end-1``)."""
        self.meta[RM_END] = int(end)

    def window(self, k: int, out: np.ndarray) -> bool:
        """Fill ``out`` with samples ``k .. k+len(out)-1``; False if any is missing."""
        return _window(self.values, self.index, k, out.shape[0], self.end, out)

    def level(self, k: int) -> int:
        """Samples available from index k on (contiguous), capped at the ring size."""
        return available(self.highest, k)

    def finished(self, k: int) -> bool:
        """True once step k is past the end of a finite reference."""
        return finished(self.end, k)


def parse_local_source(spec: str, period_s: float, where: str = "--reference"):
    """A local reference source from a spec of ``shared.references`` (the host's
    ``--reference`` grammar): a sine without ``duration`` runs forever; any other kind
    needs ``duration=S`` (a csv file is as long as it is).

    Returns an object with ``fill(buffer, k)`` that keeps the buffer topped up without
    allocating per call after construction.
    """
    parsed = R.parse_spec(spec, where)
    p = parsed.params
    if parsed.kind == "sine":
        end = -1 if parsed.duration_s is None else int(round(parsed.duration_s / period_s))
        return SineSource(p["freq"], p["min"], p["max"], period_s, end)
    if parsed.kind != "csv" and parsed.duration_s is None:
        raise ValueError(f"{where} {spec!r}: a {parsed.kind} reference needs duration=S")
    n = 0 if parsed.duration_s is None else int(round(parsed.duration_s / period_s))
    return ArraySource(R.make(parsed, n, period_s))


class SineSource:
    """An endless (or ``end``-long) ``shared.references.sine_deg``, made chunk by chunk:
    the same samples as the host would send."""

    def __init__(self, freq_hz: float, lo: float, hi: float, period_s: float, end: int,
                 chunk: int = 256) -> None:
        self.period_steps = 1.0 / (freq_hz * period_s)
        self.lo, self.hi = lo, hi
        self.end = end
        self.next = 0
        self._k = np.arange(chunk, dtype=np.float64)
        self._chunk = np.empty(chunk)

    def fill(self, buf: ReferenceBuffer, k: int) -> None:
        if self.end >= 0:
            buf.set_end(self.end)
        while self.next - k < buf.capacity // 2 and (self.end < 0 or self.next < self.end):
            R.cosine_into(self._chunk, self._k, self.next, self.period_steps, self.lo, self.hi)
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
