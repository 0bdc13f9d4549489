"""Figures of a plant from measured (noisy) samples: step responses, loops, dead zones.

The definitions follow ``prc-host simulate characterize`` (host/simulate/characterize.py),
which measures the noise-free states of the simulated plants, adapted to sensor noise:

* crossing times are interpolated between samples (a 5 ms period would otherwise be a
  coarse ruler for a 25 ms rise);
* a loop's width is taken on bins of the abscissa pooled over every measured cycle
  (falling minus rising branch at equal abscissa), not on single noisy samples;
* the dead zone at the top is fitted: output flat, then falling linearly, over the first
  ``window`` of the abscissa's fall after its peak (a hinge); a threshold on a noisy
  output would fire on the noise.
"""

from __future__ import annotations

import math

import numpy as np


def crossing_time(t_s: np.ndarray, y: np.ndarray, y0: float, y1: float, frac: float) -> float:
    """First time ``y`` has covered ``frac`` of ``y0 -> y1``, interpolated (NaN: never)."""
    level = y0 + frac * (y1 - y0)
    hit = np.nonzero((y >= level) if y1 >= y0 else (y <= level))[0]
    if hit.size == 0:
        return math.nan
    i = int(hit[0])
    if i == 0 or y[i] == y[i - 1]:
        return float(t_s[i])
    return float(t_s[i - 1] + (level - y[i - 1]) / (y[i] - y[i - 1]) * (t_s[i] - t_s[i - 1]))


def step_times(t_s: np.ndarray, y: np.ndarray, y0: float, y1: float) -> dict[str, float]:
    """``t63_s`` and ``t90_s`` of the change ``y0 -> y1``."""
    return {"t63_s": crossing_time(t_s, y, y0, y1, 0.63),
            "t90_s": crossing_time(t_s, y, y0, y1, 0.90)}


def smooth(y: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average over ``n`` samples (shorter at the ends)."""
    if n <= 1:
        return y.copy()
    c = np.concatenate([[0.0], np.cumsum(y)])
    i = np.arange(y.size)
    lo, hi = np.maximum(0, i - n // 2), np.minimum(y.size, i + n - n // 2)
    return (c[hi] - c[lo]) / (hi - lo)


def loop_width(cycles: list[tuple[np.ndarray, np.ndarray, int]], bin_width: float
               ) -> dict[str, float]:
    """Falling minus rising branch of up-down cycles, on bins of the abscissa.

    Parameters
    ----------
    cycles : list of (x, y, i_top)
        One cycle each: abscissa (pressure, kPa), output, and the index of the command's
        peak (rising before it).
    bin_width : float
        Bin size in units of ``x``.

    Returns
    -------
    dict
        ``width_max``, ``width_at``, ``width_mean`` (units of y, x, y).
    """
    xr = np.concatenate([x[:i + 1] for x, _, i in cycles])
    yr = np.concatenate([y[:i + 1] for _, y, i in cycles])
    xf = np.concatenate([x[i:] for x, _, i in cycles])
    yf = np.concatenate([y[i:] for _, y, i in cycles])
    lo = max(xr.min(), xf.min()) + 1.0
    hi = min(xr.max(), xf.max()) - 1.0
    edges = np.arange(lo, hi + bin_width, bin_width)
    if edges.size < 3:
        return {"width_max": math.nan, "width_at": math.nan, "width_mean": math.nan}

    def means(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        idx = np.digitize(x, edges) - 1
        ok = (idx >= 0) & (idx < edges.size - 1)
        total = np.bincount(idx[ok], y[ok], edges.size - 1)
        count = np.bincount(idx[ok], None, edges.size - 1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return total / count

    width = means(xf, yf) - means(xr, yr)
    centres = 0.5 * (edges[:-1] + edges[1:])
    ok = np.isfinite(width)
    k = int(np.argmax(np.where(ok, width, -np.inf)))
    return {"width_max": float(width[k]), "width_at": float(centres[k]),
            "width_mean": float(np.mean(width[ok]))}


def hinge_fit(dx: np.ndarray, y: np.ndarray, window: float, resolution: float = 0.1
              ) -> float:
    """The ``d`` of ``y = a`` for ``dx <= d``, ``y = a - s (dx - d)`` beyond (``s >= 0``),
    least squares over the points with ``0 <= dx <= window``; NaN if too few points."""
    keep = (dx >= 0.0) & (dx <= window) & np.isfinite(y)
    dx, y = dx[keep], y[keep]
    if dx.size < 10:
        return math.nan
    best, best_d = math.inf, math.nan
    for d in np.arange(0.0, window - 1.0, resolution):
        h = np.maximum(dx - d, 0.0)
        a_mat = np.stack([np.ones_like(h), -h], axis=1)
        coef, *_ = np.linalg.lstsq(a_mat, y, rcond=None)
        if coef[1] < 0.0:
            continue
        sse = float(np.sum((a_mat @ coef - y) ** 2))
        if sse < best:
            best, best_d = sse, float(d)
    return best_d


def dead_zone_top(cycles: list[tuple[np.ndarray, np.ndarray, int]], window: float,
                  smooth_n: int = 1) -> float:
    """Fall of the abscissa from its peak before the output starts falling (a hinge fit
    over every cycle's descent, ``x`` smoothed over ``smooth_n`` samples)."""
    dxs, ys = [], []
    for x, y, i_top in cycles:
        xs = smooth(x, smooth_n)
        start = max(0, i_top - x.size // 8)
        i_peak = start + int(np.argmax(xs[start:i_top + x.size // 8]))
        run_max = np.maximum.accumulate(xs[i_peak:])
        dxs.append(run_max - xs[i_peak:])
        ys.append(y[i_peak:])
    return hinge_fit(np.concatenate(dxs), np.concatenate(ys), window)
