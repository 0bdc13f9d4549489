"""Reference-signal generators shared by the host and the edge.

Every generator returns a float64 array with one sample per control step. Sample ``k`` is
the reference at ``t = k * period_s``. Depends on numpy only (the Lorenz reference imports
scipy lazily: it is a host-side signal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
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
    return cosine_into(k, k, 0, period_steps, low, high)


def cosine_into(out: np.ndarray, k_base: np.ndarray, k0: int, period_steps: float,
                low: float, high: float) -> np.ndarray:
    """Samples ``k0 + k_base`` of ``cosine_from_min`` written into ``out``, allocating
    nothing (the edge's local sine source calls it every chunk). ``out`` may be
    ``k_base`` itself."""
    mid, amp = 0.5 * (low + high), 0.5 * (high - low)
    np.add(k_base, float(k0), out=out)
    np.multiply(out, 2.0 * np.pi, out=out)
    np.divide(out, period_steps, out=out)
    np.cos(out, out=out)
    np.multiply(out, amp, out=out)
    np.subtract(mid, out, out=out)
    return out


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


def load_csv(path: str) -> np.ndarray:
    """A reference in deg from a file, one sample per control period: one value per line,
    or the first column; a header line is skipped. Errors name the file and line."""
    try:
        with open(path) as fh:
            lines = fh.read().splitlines()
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


# ---- reference specs: one grammar for the host's --reference and the edge's source -----
#: Kinds of ``KIND:key=value,...``, their keys and defaults (deg, Hz, s). Every kind also
#: takes ``duration=S``; ``csv:PATH`` (or a bare ``PATH.csv``) reads a file.
SPEC_KEYS: dict[str, dict[str, float | str]] = {
    "sine": {"freq": 0.1, "min": 10.0, "max": 50.0},
    "step": {"at": 5.0, "low": 10.0, "high": 40.0},
    "lorenz": {"component": "z", "min": 10.0, "max": 50.0},
    "complex": {"min": 10.0, "max": 50.0},
}
SPEC_HELP = ("sine:freq=HZ,min=DEG,max=DEG | step:at=S,low=DEG,high=DEG | "
             "lorenz:component=x|y|z,min=DEG,max=DEG | complex:min=DEG,max=DEG | csv:PATH; "
             "each also takes duration=S")


@dataclass(frozen=True)
class Spec:
    """A parsed reference spec: ``kind``, every key of the kind (defaults filled in), the
    file of a csv spec, and ``duration_s`` if the spec gave one."""

    kind: str
    params: dict = field(default_factory=dict)
    path: str = ""
    duration_s: float | None = None


def parse_spec(spec: str, where: str = "--reference") -> Spec:
    """Parse and check ``spec``; errors are one line naming ``where`` and the spec."""
    kind, _, rest = spec.partition(":")
    if kind == "csv" or (not rest and spec.endswith(".csv")):
        path = rest if kind == "csv" else spec
        if not path:
            raise ValueError(f"{where} {spec!r}: csv needs a file, csv:PATH")
        return Spec("csv", path=path)
    if kind not in SPEC_KEYS:
        raise ValueError(f"{where} {spec!r}: unknown kind {kind!r}; expected {SPEC_HELP}")
    known = SPEC_KEYS[kind]
    params = dict(known)
    duration = None
    for item in filter(None, (i.strip() for i in rest.split(","))):
        key, eq, value = (x.strip() for x in item.partition("="))
        if not eq:
            raise ValueError(f"{where} {spec!r}: {item!r} is not KEY=VALUE")
        if key != "duration" and key not in known:
            raise ValueError(f"{where} {spec!r}: unknown key {key!r}; {kind} takes "
                             f"{', '.join([*known, 'duration'])}")
        if key == "component":
            if value not in ("x", "y", "z"):
                raise ValueError(f"{where} {spec!r}: component={value!r} must be x, y or z")
            params[key] = value
            continue
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not math.isfinite(number):
            raise ValueError(f"{where} {spec!r}: {key}={value!r} is not a finite number")
        if key == "duration":
            duration = number
        else:
            params[key] = number
    _check_spec(kind, params, duration, f"{where} {spec!r}")
    return Spec(kind, params, duration_s=duration)


def _check_spec(kind: str, p: dict, duration: float | None, where: str) -> None:
    if duration is not None and not duration > 0:
        raise ValueError(f"{where}: duration={duration:g} must be > 0 s")
    if kind == "sine" and not p["freq"] > 0:
        raise ValueError(f"{where}: freq={p['freq']:g} must be > 0 Hz")
    lo, hi = ("low", "high") if kind == "step" else ("min", "max")
    if kind != "step" and not p[lo] < p[hi]:
        raise ValueError(f"{where}: need {lo} < {hi}, got {p[lo]:g} and {p[hi]:g}")
    if kind == "step" and not p["at"] >= 0:
        raise ValueError(f"{where}: at={p['at']:g} must be >= 0 s")


def make(spec: Spec, n_steps: int, period_s: float) -> np.ndarray:
    """``n_steps`` samples (one per ``period_s``) of a parsed spec; a csv spec gives its
    file whatever ``n_steps``. The Lorenz reference needs scipy."""
    p = spec.params
    if spec.kind == "csv":
        return load_csv(spec.path)
    if spec.kind == "sine":
        return sine_deg(n_steps, p["freq"], p["min"], p["max"], period_s)
    if spec.kind == "step":
        return step(n_steps, int(round(p["at"] / period_s)), p["low"], p["high"])
    if spec.kind == "lorenz":
        from prc_control.shared.extras import require

        require("a lorenz reference", ("scipy",))
        return lorenz63(n_steps, period_s, p["component"], p["min"], p["max"])
    return complex_deg(n_steps, p["min"], p["max"], period_s)


def windowed(ref: np.ndarray, lookahead: int) -> np.ndarray:
    """``ref`` extended by ``lookahead`` copies of its last sample.

    The controller at step k reads ``[ref_k, ..., ref_{k+lookahead}]``; past the end of a
    finite reference the last value is held.
    """
    return np.concatenate((ref, np.full(lookahead, ref[-1])))
