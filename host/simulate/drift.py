"""The drift study (``prc-host simulate drift``): re-convergence after a plant change.

The pneumatic experiment's loop (``closed_loop.run_pneumatic_drift``, the edge's kernel
against the compiled actuator and reservoir) tracks a reference; at ``change_s`` one
parameter changes (``edge.plants.drift``: angle gain, pressure lag, reservoir leak). The
pre-change RMSE is that of the ``PRE_S`` before the change; the re-convergence time is the
time from the change to the end of the first moving window (``WINDOW_S``, wholly after the
change) whose RMSE is within ``TOLERANCE`` of it. Options: the controller's ``drift``
responses against a fixed lambda; with no change the steady RMSE (after ``SKIP_S``) is
compared with lambda = 1 - 1e-6's. Every figure is given per seed (the experiment's seeds:
the ESN weights and the plants' noise) and summarised over them.
"""

from __future__ import annotations

import os

import numpy as np

from prc_control.edge.control.controller import allocate_arena
from prc_control.edge.control.kernel import CNT_DRIFT
from prc_control.edge.plants import BendingActuator, DualPamReservoir
from prc_control.edge.plants.drift import DRIFT_KINDS, factor
from prc_control.host.progress import Progress, run_parallel
from prc_control.host.simulate import experiment as ex
from prc_control.host.simulate.closed_loop import run_pneumatic_drift
from prc_control.shared import methods as M
from prc_control.shared import references as refs

PERIOD_S = ex.PERIOD_S
WINDOW_S, PRE_S, SKIP_S, TOLERANCE = 5.0, 10.0, 10.0, 0.20
TARGET_S = 20.0  #: the re-convergence time the issue asks for
REFERENCE = "sine:freq=0.2,min=10,max=50"
CHANGES = ("none", *DRIFT_KINDS)
#: The options compared: name -> ControllerConfig changes.
OPTIONS = {
    "fixed": {"drift": "off"},  # the paper's lambda = 1 - 1e-6
    "fixed_0.9995": {"drift": "off", "forgetting": 0.9995},
    "forget": {"drift": "forget"},
    "reset": {"drift": "reset"},
}


def run_one(method: str, option: dict, change: str, value_pct: float | None, change_s: float,
            duration_s: float, seed: int = 0, reference: str = REFERENCE) -> dict:
    """One run; the measured angle, the reference and the figures."""
    n = int(round(duration_s / PERIOD_S))
    ref = refs.make(refs.parse_spec(reference), n, PERIOD_S)
    config = ex.controller_config(method, seed, **option)
    a_seed, r_seed = ex.plant_seeds(seed)
    actuator, reservoir = BendingActuator(None, seed=a_seed), DualPamReservoir(None, seed=r_seed)
    a_args, r_args = actuator.kernel_args(), reservoir.kernel_args()
    at, plant, index, fac = [], [], [], []
    if change != "none":
        kind = DRIFT_KINDS[change]
        pct = kind.default_pct if value_pct is None else value_pct
        for i in kind.indices:
            at.append(int(round(change_s / PERIOD_S)))
            plant.append(kind.plant)
            index.append(i)
            fac.append(factor(pct))
    out = {k: np.empty(n) for k in ("meas", "angle", "u", "p_out")}
    arena, ints, _ = allocate_arena(config)
    run_pneumatic_drift(arena, ints, *a_args, *r_args, M.get(method).physical,
                        refs.windowed(ref, config.lookahead), np.array(at, dtype=np.int64),
                        np.array(plant, dtype=np.int64), np.array(index, dtype=np.int64),
                        np.array(fac, dtype=np.float64), out["meas"], out["angle"], out["u"],
                        out["p_out"])
    result = figures(out["angle"], ref, change_s if change != "none" else None)
    result["detections"] = int(ints[CNT_DRIFT])
    return result


def figures(angle_deg: np.ndarray, ref: np.ndarray, change_s: float | None) -> dict:
    """Steady RMSE after SKIP_S; with a change, pre-change RMSE and re-convergence time."""
    err2 = (angle_deg - ref) ** 2
    steady = float(np.sqrt(np.mean(err2[int(round(SKIP_S / PERIOD_S)):])))
    if change_s is None:
        return {"steady_rmse_deg": steady}
    c, w = int(round(change_s / PERIOD_S)), int(round(WINDOW_S / PERIOD_S))
    pre = float(np.sqrt(np.mean(err2[c - int(round(PRE_S / PERIOD_S)):c])))
    csum = np.concatenate(([0.0], np.cumsum(err2[c:])))
    moving = np.sqrt((csum[w:] - csum[:-w]) / w)  # window ending at c + w + i
    ok = np.nonzero(moving <= (1.0 + TOLERANCE) * pre)[0]
    recovered = float((ok[0] + w) * PERIOD_S) if ok.size else None
    return {"pre_rmse_deg": pre, "peak_window_rmse_deg": float(moving.max()),
            "reconverged_s": recovered, "final_window_rmse_deg": float(moving[-1])}


def study(method: str, options: list[str], changes: list[str], change_s: float,
          duration_s: float, seeds: int = 1, workers: int = 1, progress: bool = False,
          reference: str = REFERENCE) -> dict:
    """Every (change, option) for seeds ``0 .. seeds - 1``; per seed and summarised.

    A summary gives the re-convergence time's worst seed (``reconverged_s_max``, None when
    some seed did not re-converge within the run) and how many seeds re-converged within
    ``TARGET_S``; with no change, each seed's steady RMSE relative to ``fixed``'s of the
    same seed and the worst of those ratios.
    """
    if seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds}")
    runs: dict = {c: {o: [None] * seeds for o in options} for c in changes}
    jobs = [(c, o, s) for c in changes for o in options for s in range(seeds)]

    def work(c: str, o: str, s: int) -> None:
        runs[c][o][s] = run_one(method, OPTIONS[o], c, None, change_s, duration_s, s,
                                reference)

    run_parallel(work, jobs, max(1, min(workers, os.cpu_count() or 1)),
                 Progress(len(jobs), "drift") if progress else None)
    out: dict = {"method": method, "change_s": change_s, "duration_s": duration_s,
                 "window_s": WINDOW_S, "tolerance": TOLERANCE, "target_s": TARGET_S,
                 "seeds": seeds, "reference": reference, "runs": {}}
    for c in changes:
        out["runs"][c] = {o: summarise(runs[c][o], runs[c].get("fixed")) for o in options}
    return out


def summarise(per_seed: list[dict], fixed: list[dict] | None) -> dict:
    """One option's figures over the seeds (``fixed``: the same seeds' fixed-lambda runs,
    for the steady ratio with no change)."""
    out: dict = {"seeds": per_seed,
                 "detections_max": max(r["detections"] for r in per_seed)}
    if "reconverged_s" in per_seed[0]:
        times = [r["reconverged_s"] for r in per_seed]
        out["reconverged_s_max"] = None if None in times else max(times)
        out["within_target"] = sum(t is not None and t <= TARGET_S for t in times)
        out["pre_rmse_deg_mean"] = float(np.mean([r["pre_rmse_deg"] for r in per_seed]))
        out["peak_window_rmse_deg_mean"] = float(np.mean([r["peak_window_rmse_deg"]
                                                          for r in per_seed]))
        return out
    out["steady_rmse_deg_mean"] = float(np.mean([r["steady_rmse_deg"] for r in per_seed]))
    if fixed is not None:
        ratios = [r["steady_rmse_deg"] / f["steady_rmse_deg"]
                  for r, f in zip(per_seed, fixed, strict=True)]
        for r, q in zip(per_seed, ratios, strict=True):
            r["steady_vs_fixed"] = q
        out["steady_vs_fixed_max"] = max(ratios)
        out["steady_vs_fixed_mean"] = float(np.mean(ratios))
    return out


def format_table(result: dict) -> str:
    """The study as a Markdown table: one row per (change, option)."""
    n = result["seeds"]
    lines = [f"{result['method']}, {result['reference']}, change at {result['change_s']:g} s of "
             f"{result['duration_s']:g} s, {n} seed(s); re-converged: within "
             f"{100 * result['tolerance']:.0f} % of the pre-change RMSE over a "
             f"{result['window_s']:g} s window",
             "",
             "| change | option | re-converged, s (worst seed) | within "
             f"{result['target_s']:g} s | steady RMSE / fixed (worst) | detections (max) |",
             "|---|---|---|---|---|---|"]
    for c, by_option in result["runs"].items():
        for o, r in by_option.items():
            if "reconverged_s_max" in r:
                t = r["reconverged_s_max"]
                rec = "not within the run" if t is None else f"{t:.1f}"
                each = ", ".join("-" if s["reconverged_s"] is None else f"{s['reconverged_s']:.1f}"
                                 for s in r["seeds"])
                cells = (f"{rec} ({each})", f"{r['within_target']}/{n}", "")
            else:
                q = r.get("steady_vs_fixed_max")
                cells = ("", "", "" if q is None else f"{q:.3f}")
            lines.append(f"| {c} | {o} | {' | '.join(cells)} | {r['detections_max']} |")
    return "\n".join(lines)
