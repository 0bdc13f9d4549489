"""The paper's experiment (Section 5) against the simulated actuator and reservoir.

Four references, 60 s each at 200 Hz, the paper's hyperparameters (delta 50, n_u 5,
alpha 1, lambda 1 - 1e-6, eps 0.01, K_in 7 kPa/deg, K_P 1e-2 kPa/deg, K_D 1e-4 kPa s/deg,
f_sat = [0, 400] kPa), the same plant profile for every method, several noise seeds.
RMSE is taken on the *measured* angle after the first 10 s, as the paper does.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from prc_control.edge.control.controller import Controller, ControllerConfig, allocate_arena
from prc_control.edge.plants import BendingActuator, DualPamReservoir, load_profile
from prc_control.host.progress import Progress, run_parallel
from prc_control.host.simulate.closed_loop import run_pneumatic, run_pneumatic_python
from prc_control.shared import methods as M
from prc_control.shared import references as refs
from prc_control.shared.seeds import plant_seeds

PERIOD_S = 5e-3
DURATION_S = 60.0
SKIP_S = 10.0
#: The start transient's window (s): the peak |error| between these times is reported.
PEAK_WINDOW_S = (1.0, 10.0)
GUARDS = ("off", "error", "info", "slew", "hold")
METHODS = M.DISPLAY
#: What ``--methods`` accepts: every feature x readout pair (``prc``, ``prc-ftf``, ...).
PAIRS = M.PAIR_NAMES
#: ESN input weights are scaled so the 10-50 deg reference gives pre-activations of order 1
#: (chosen: the paper gives no ESN setting for the hardware; with scaling 1 a reference in
#: degrees would saturate every tanh unit).
ESN_INPUT_SCALING = ControllerConfig().esn_input_scaling  # per deg: the edge default


@dataclass(frozen=True)
class Reference:
    """One reference of Section 5 and the paper's Table I RMSE (deg) for it."""

    name: str
    label: str
    make: Callable[[int], np.ndarray]
    table_i: dict[str, float]


REFERENCES: dict[str, Reference] = {
    "sine_0.1hz": Reference("sine_0.1hz", "sine 10-50 deg, 0.1 Hz",
                            lambda n: refs.sine_deg(n, 0.1, 10.0, 50.0, PERIOD_S),
                            {"pd": 14.6, "linear": 2.47, "prc": 1.75}),
    "sine_0.2hz": Reference("sine_0.2hz", "sine 10-50 deg, 0.2 Hz",
                            lambda n: refs.sine_deg(n, 0.2, 10.0, 50.0, PERIOD_S),
                            {"pd": 14.8, "linear": 3.01, "prc": 2.21}),
    "sine_0.5hz": Reference("sine_0.5hz", "sine 25-35 deg, 0.5 Hz",
                            lambda n: refs.sine_deg(n, 0.5, 25.0, 35.0, PERIOD_S),
                            {"pd": 3.68, "linear": 0.955, "prc": 0.385}),
    "complex": Reference("complex", "complex (3 incommensurate cosines), 10-50 deg",
                         lambda n: refs.complex_deg(n, 10.0, 50.0, PERIOD_S),
                         {"pd": 8.97, "linear": 2.42, "prc": 1.59}),
}


def controller_config(method: str, seed: int = 0, **changes) -> ControllerConfig:
    """The paper's experiment hyperparameters (the ``ControllerConfig`` defaults, without
    the edge's drift response unless ``changes`` ask for one: the paper has none).
    ``method`` is a feature x readout pair's name (``prc``, ``prc-ftf``)."""
    feature, readout = M.split_pair(method)
    return ControllerConfig(method=feature, esn_size=50, esn_input_scaling=ESN_INPUT_SCALING,
                            esn_seed=seed, **{"drift": "off", "readout": readout, **changes})


PlantFactory = Callable[[int], tuple[object, object]]


def run_one(method: str, seed: int, ref: np.ndarray, plants: PlantFactory | None = None,
            profile=None, guard: str = "off", **changes) -> dict[str, np.ndarray]:
    """One closed-loop run; return the traces (measured and true angle, command, P_out).

    ``plants(seed) -> (actuator, reservoir)`` supplies your own plant objects (see
    ``edge.plants.protocol``); they run in a Python loop. Without it the built-in models
    run inside one compiled loop.
    """
    config = controller_config(method, seed, guard=guard, **changes)
    n = ref.shape[0]
    padded = refs.windowed(ref, config.lookahead)
    if plants is not None:
        actuator, reservoir = plants(seed)
        return run_pneumatic_python(Controller(config), actuator, reservoir, padded, n)
    a_seed, r_seed = plant_seeds(seed)
    actuator = BendingActuator(profile, seed=a_seed)
    reservoir = DualPamReservoir(profile, seed=r_seed)
    out = {k: np.empty(n) for k in ("angle_meas_deg", "angle_deg", "u_kpa", "p_out_kpa")}
    run_pneumatic(*allocate_arena(config)[:2], *actuator.kernel_args(),
                  *reservoir.kernel_args(), M.get(config.method).physical, padded,
                  out["angle_meas_deg"], out["angle_deg"], out["u_kpa"], out["p_out_kpa"])
    return out


def rmse_after(angle_deg: np.ndarray, ref: np.ndarray, skip_steps: int) -> float:
    """RMSE (deg) of ``angle - ref`` from step ``skip_steps`` on."""
    err = angle_deg[skip_steps:] - ref[skip_steps:]
    with np.errstate(over="ignore", invalid="ignore"):
        return float(np.sqrt(np.mean(err * err)))


def peak_error(angle_deg: np.ndarray, ref: np.ndarray, window_s=PEAK_WINDOW_S) -> float:
    """Largest |angle - ref| (deg) between the times of ``window_s``."""
    a, b = (int(round(t / PERIOD_S)) for t in window_s)
    err = np.abs(angle_deg[a:b] - ref[a:b])
    return float(np.max(err)) if np.all(np.isfinite(err)) else float("inf")


def peak_time_s(angle_deg: np.ndarray, ref: np.ndarray, window_s=PEAK_WINDOW_S) -> float:
    """The time (s) of ``peak_error``'s sample (of the first non-finite one if any)."""
    a, b = (int(round(t / PERIOD_S)) for t in window_s)
    with np.errstate(invalid="ignore"):
        err = np.abs(angle_deg[a:b] - ref[a:b])
    bad = ~np.isfinite(err)
    k = int(np.argmax(bad)) if np.any(bad) else int(np.argmax(err))
    return (a + k) * PERIOD_S


#: The suffix of a prewindowed RLS variant's name (``prc+prewindow``).
PREWINDOW = "prewindow"


def label(method: str, guard: str) -> str:
    """A study's name for a method with a guard: ``prc`` (unguarded) or ``prc+slew``."""
    return method if guard == "off" else f"{method}+{guard}"


def run_experiment(references: list[str], methods: list[str], seeds: int,
                   workers: int | None = None, progress: bool = True,
                   duration_s: float = DURATION_S, plants: PlantFactory | None = None,
                   guards: tuple[str, ...] = ("off",),
                   guard_changes: dict[str, float] | None = None,
                   prewindowed: bool = False) -> dict:
    """Run every (reference, method, seed); return metrics and seed-averaged traces.

    Each guard other than ``off`` adds the methods with a feed-forward as
    ``METHOD+GUARD``; ``guard_changes`` sets guard fields (``guard_band_deg=1.0``) of
    every guard but ``off``. ``prewindowed`` adds each RLS method of delay-line features
    (prc, linear) with ``prewindow`` on as ``METHOD+prewindow``: the least squares that its
    ftf readout learns, started the same way (``docs/controller.md``)."""
    import os

    for g in guards:
        if g not in GUARDS:
            raise ValueError(f"unknown guard {g!r}: choose from {', '.join(GUARDS)}")
    for name in references:
        if name not in REFERENCES:
            raise ValueError(f"unknown reference {name!r}: choose from {', '.join(REFERENCES)}")
    for m in methods:
        if m not in PAIRS:
            raise ValueError(f"unknown method {m!r}: choose from {', '.join(PAIRS)}")
    if seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {seeds}")
    if not duration_s > SKIP_S:
        raise ValueError(f"duration {duration_s} s must exceed the {SKIP_S} s skipped")
    t0 = time.perf_counter()
    n = int(round(duration_s / PERIOD_S))
    skip = int(round(SKIP_S / PERIOD_S))
    profile = load_profile()
    ref_arrays = {r: REFERENCES[r].make(n) for r in references}
    variants = {label(m, g): (m, g, {}) for m in methods for g in guards
                if not (g != "off" and not M.get(M.split_pair(m)[0]).learns)}
    if prewindowed:
        variants.update({label(label(m, g), PREWINDOW): (m, g, {"prewindow": True})
                         for (m, g, _) in list(variants.values())
                         if M.split_pair(m)[1] == "rls"
                         and "ftf" in M.get(M.split_pair(m)[0]).readouts})
    rmse = {r: {v: np.empty(seeds) for v in variants} for r in references}
    peak = {r: {v: np.empty(seeds) for v in variants} for r in references}
    peak_at = {r: {v: np.empty(seeds) for v in variants} for r in references}
    angles = {r: {v: np.empty((seeds, n)) for v in variants} for r in references}
    jobs = [(r, v, s) for r in references for v in variants for s in range(seeds)]
    bar = Progress(len(jobs), "experiment") if progress else None

    def work(r: str, v: str, s: int) -> None:
        m, g, start = variants[v]
        changes = {**((guard_changes or {}) if g != "off" else {}), **start}
        out = run_one(m, s, ref_arrays[r], plants, profile, guard=g, **changes)
        angles[r][v][s] = out["angle_meas_deg"]
        rmse[r][v][s] = rmse_after(out["angle_meas_deg"], ref_arrays[r], skip)
        peak[r][v][s] = peak_error(out["angle_meas_deg"], ref_arrays[r])
        peak_at[r][v][s] = peak_time_s(out["angle_meas_deg"], ref_arrays[r])

    # Python plants hold the GIL: threads would only add contention.
    n_workers = 1 if plants is not None else (workers or os.cpu_count() or 1)
    run_parallel(work, jobs, n_workers, bar)
    table = {r: {m: {"rmse_mean": float(np.mean(rmse[r][m])),
                     "rmse_std": float(np.std(rmse[r][m])),
                     "rmse_seeds": [float(v) for v in rmse[r][m]],
                     "peak_1_10s_max": float(np.max(peak[r][m])),
                     "peak_1_10s_mean": float(np.mean(peak[r][m])),
                     "peak_1_10s_worst_seed": int(np.argmax(peak[r][m])),
                     "peak_1_10s_worst_at_s": float(peak_at[r][m][np.argmax(peak[r][m])])}
                 for m in variants}
             for r in references}
    result = {"references": table, "seeds": seeds, "steps": n, "workers": n_workers,
              "traces": {r: {m: (angles[r][m].mean(axis=0), angles[r][m].std(axis=0))
                             for m in variants} for r in references},
              "reference_arrays": ref_arrays}
    if "prc" in variants and "linear" in variants:  # the unguarded methods (--guard off)
        result["prc_vs_linear_reduction"] = prc_vs_linear_reduction(table)
    result["wall_s"] = time.perf_counter() - t0
    return result


def prc_vs_linear_reduction(table: dict) -> float:
    """Mean over references of ``1 - rmse_prc / rmse_linear`` (the paper's > 37 % claim)."""
    return float(np.mean([1.0 - per["prc"]["rmse_mean"] / per["linear"]["rmse_mean"]
                          for per in table.values()]))


def format_table(result: dict) -> str:
    """Our RMSE (mean +- std over seeds) beside the paper's Table I."""
    methods = list(next(iter(result["references"].values())))
    head = f"{'reference':<12}" + "".join(f"{m:>17}" for m in methods)
    seeds = int(result["seeds"])
    what = f"mean +- std over {seeds} seeds" if seeds > 1 else "one seed"
    lines = [f"Experiment in simulation (Section 5): {what}, {result['steps']} steps, RMSE "
             f"of the measured angle after {SKIP_S:g} s (deg)",
             head + "   | paper Table I: pd / linear / prc"]
    for r, per in result["references"].items():
        cells = "".join((f"{per[m]['rmse_mean']:>9.3f} +-{per[m]['rmse_std']:<6.3f}"
                         if seeds > 1 else f"{per[m]['rmse_mean']:>17.3f}") for m in methods)
        t = REFERENCES[r].table_i
        lines.append(f"{r:<12}{cells}   | {t['pd']:g} / {t['linear']:g} / {t['prc']:g}")
    backend = result.get("provenance", {}).get("config", {}).get("hardware", {}).get("backend")
    if backend in (None, "sim"):  # the simulated plant, offline or on a simulated edge
        lines.append("(the simulated actuator is not the paper's: compare the reduction from "
                     "linear to prc, not the absolute RMSE values)")
    has_peaks = all("peak_1_10s_max" in m for per in result["references"].values()
                    for m in per.values())  # a run over the network reports none
    if has_peaks:
        lines.append(f"peak |error| between {PEAK_WINDOW_S[0]:g} s and {PEAK_WINDOW_S[1]:g} s "
                     f"(deg), largest over seeds (mean over seeds)")
    for r, per in result["references"].items() if has_peaks else ():
        cells = "".join(f"{per[m]['peak_1_10s_max']:>9.3f} ({per[m]['peak_1_10s_mean']:<5.2f})"
                        for m in methods)
        lines.append(f"{r:<12}{cells}")
    if has_peaks and all("peak_1_10s_worst_seed" in m for per in result["references"].values()
                         for m in per.values()):
        lines.append("the worst seed's peak: seed, time (s)")
        for r, per in result["references"].items():
            cells = "".join(f"{per[m]['peak_1_10s_worst_seed']:>8d} @"
                            f"{per[m]['peak_1_10s_worst_at_s']:>7.3f}" for m in methods)
            lines.append(f"{r:<12}{cells}")
    if "prc_vs_linear_reduction" in result:
        lines.append(f"PRC+PD vs Linear+PD: mean RMSE reduction "
                     f"{100 * result['prc_vs_linear_reduction']:.1f} % (paper: > 37 %)")
    n = result["workers"]
    lines.append(f"wall time {result['wall_s']:.2f} s on {n} thread{'s' if n != 1 else ''}")
    return "\n".join(lines)


def to_json(result: dict) -> dict:
    """The ``--json`` document."""
    doc = {"wall_s": result["wall_s"], "seeds": result["seeds"], "steps": result["steps"],
           "references": result["references"]}
    if "prc_vs_linear_reduction" in result:
        doc["prc_vs_linear_reduction"] = result["prc_vs_linear_reduction"]
    return doc
