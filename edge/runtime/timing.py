"""Fixed-size log-binned histograms for lateness and compute time (no allocation per add)."""

from __future__ import annotations

import math
import os

import numpy as np

BINS_PER_DECADE = 40
MIN_US = 0.1        # first bin edge
DECADES = 8         # 0.1 us .. 10 s


class Histogram:
    """Counts of values in microseconds, log-spaced bins, exact maximum."""

    def __init__(self) -> None:
        self.counts = np.zeros(BINS_PER_DECADE * DECADES + 1, dtype=np.int64)
        self.n = 0
        self.max_us = 0.0
        self._last = self.counts.shape[0] - 1

    def add(self, value_us: float) -> None:
        if value_us > self.max_us:
            self.max_us = value_us
        if value_us <= MIN_US:
            b = 0
        else:
            b = int(math.log10(value_us / MIN_US) * BINS_PER_DECADE) + 1
            if b > self._last:
                b = self._last
        self.counts[b] += 1
        self.n += 1

    def percentile(self, q: float) -> float:
        """Upper edge of the bin holding quantile ``q`` (0..100), capped at the max."""
        if self.n == 0:
            return math.nan
        rank = q / 100.0 * self.n
        cum = np.cumsum(self.counts)
        b = int(np.searchsorted(cum, rank, side="left"))
        edge = MIN_US * 10.0 ** (b / BINS_PER_DECADE)
        return float(min(edge, self.max_us))

    def summary(self, qs=(50.0, 99.0, 99.9)) -> dict[str, float]:
        out = {f"p{q:g}".replace(".", ""): self.percentile(q) for q in qs}
        out["max"] = self.max_us
        return out

    def reset(self) -> None:
        self.counts[:] = 0
        self.n = 0
        self.max_us = 0.0


def rss_mb() -> float:
    """Resident memory of this process, MiB (-1: unknown)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20
    except (OSError, ValueError):
        return -1.0


def finite_or_minus_one(x: float) -> float:
    """``x``, or -1.0 when it is not finite (a statistic without data)."""
    return float(x) if math.isfinite(x) else -1.0
