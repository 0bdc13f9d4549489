"""Reference-signal generators shared by the host and the edge.

Every generator returns a float64 array with one sample per control step. Sample ``k`` is
the reference at ``t = k * period_s``. Depends on numpy only (the Lorenz reference imports
scipy lazily: it is a host-side signal).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

#: Initial state of the paper's Lorenz-63 reference (its public code).
LORENZ_X0 = (17.67715816276679, 12.931379185960404, 23.91404334248268)


def step(n_steps: int, at_step: int = 1000, low: float = 0.0, high: float = 1.0) -> np.ndarray:
    """``low`` before ``at_step``, ``high`` from it on (paper Fig. 5: 0 then 1 at k = 1000)."""
    ref = np.full(n_steps, float(low))
    ref[at_step:] = high
    return ref


def cosine_from_min(n_steps: int, period_steps: float, low: float, high: float) -> np.ndarray:
    """``mid - amp * cos(2 pi k / period)``: starts at ``low`` (paper Fig. 6: 0..20, 400 steps)."""
    k = np.arange(n_steps, dtype=np.float64)
    mid, amp = 0.5 * (low + high), 0.5 * (high - low)
    return mid - amp * np.cos(2.0 * np.pi * k / period_steps)


def sine_deg(n_steps: int, freq_hz: float, min_deg: float, max_deg: float,
             period_s: float = 5e-3) -> np.ndarray:
    """A sine between ``min_deg`` and ``max_deg`` at ``freq_hz``, starting at its minimum."""
    if not freq_hz > 0:
        raise ValueError(f"sine freq_hz={freq_hz}: must be > 0")
    if not max_deg > min_deg:
        raise ValueError(f"sine min={min_deg}, max={max_deg}: need min < max")
    return cosine_from_min(n_steps, 1.0 / (freq_hz * period_s), min_deg, max_deg)


#: The experiment's non-periodic "complex" reference: three cosines at mutually
#: incommensurate frequencies (Hz) with these weights, all below the 0.5 Hz of the paper's
#: fastest sine (the simulated actuator's angle reaches 90 % of a step in ~0.13 s, so all of
#: them lie well inside its bandwidth). The weights sum to 1, so the signal stays in
#: [min, max] and starts at min like the sines.
COMPLEX_FREQS_HZ = (0.0731, 0.1737, 0.3119)
COMPLEX_WEIGHTS = (0.5, 0.3, 0.2)


def complex_deg(n_steps: int, min_deg: float = 10.0, max_deg: float = 50.0,
                period_s: float = 5e-3) -> np.ndarray:
    """The fixed non-periodic reference of the experiment (see ``COMPLEX_FREQS_HZ``).

    ``mid - amp * sum_i w_i cos(2 pi f_i t)``: starts at ``min_deg``, never leaves
    ``[min_deg, max_deg]``, and does not repeat within any practical run (the frequency
    ratios are not ratios of small integers).
    """
    if not max_deg > min_deg:
        raise ValueError(f"complex min={min_deg}, max={max_deg}: need min < max")
    t = np.arange(n_steps, dtype=np.float64) * period_s
    mid, amp = 0.5 * (min_deg + max_deg), 0.5 * (max_deg - min_deg)
    acc = np.zeros(n_steps)
    for f, wgt in zip(COMPLEX_FREQS_HZ, COMPLEX_WEIGHTS, strict=True):
        acc += wgt * np.cos(2.0 * np.pi * f * t)
    return mid - amp * acc


def lorenz63(n_steps: int, dt: float = 5e-3, component: str = "z", low: float = 0.0,
             high: float = 20.0) -> np.ndarray:
    """The paper's complex reference: one Lorenz-63 component, min-max scaled.

    Lorenz-63 (sigma 10, rho 28, beta 8/3) from ``LORENZ_X0``, integrated with scipy's
    ``solve_ivp`` defaults (RK45, rtol 1e-3, atol 1e-6) over ``[0, n_steps * dt]`` and
    sampled every ``dt``; the component is scaled over all samples to ``[low, high]``.
    """
    index = {"x": 0, "y": 1, "z": 2}.get(component)
    if index is None:
        raise ValueError(f"lorenz component={component!r}: must be x, y or z")
    sig = _lorenz_solution(int(n_steps), float(dt))[index]
    return low + (high - low) * (sig - sig.min()) / (sig.max() - sig.min())


@lru_cache(maxsize=4)
def _lorenz_solution(n_steps: int, dt: float) -> np.ndarray:
    """All three components, integrated once per (n_steps, dt) and process."""
    from scipy.integrate import solve_ivp

    def rhs(_t: float, s: np.ndarray) -> list[float]:
        x, y, z = s
        return [10.0 * (y - x), x * (28.0 - z) - y, x * y - (8.0 / 3.0) * z]

    t_eval = np.arange(n_steps) * dt
    sol = solve_ivp(rhs, (0.0, n_steps * dt), LORENZ_X0, t_eval=t_eval)
    sol.y.setflags(write=False)
    return sol.y


def windowed(ref: np.ndarray, lookahead: int) -> np.ndarray:
    """``ref`` extended by ``lookahead`` copies of its last sample.

    The controller at step k reads ``[ref_k, ..., ref_{k+lookahead}]``; past the end of a
    finite reference the last value is held.
    """
    return np.concatenate((ref, np.full(lookahead, ref[-1])))
