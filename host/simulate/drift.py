"""The drift study (``prc-host simulate drift``): re-convergence after a plant change.

The pneumatic experiment's loop (``closed_loop.run_pneumatic_drift``, the edge's kernel
against the compiled actuator and reservoir) tracks a reference; at ``change_s`` one
parameter changes (``edge.plants.drift``: angle gain, pressure lag, reservoir leak). The
pre-change RMSE is that of the ``PRE_S`` before the change; the re-convergence time is the
time from the change to the end of the first moving window (``WINDOW_S``, wholly after the
change) whose RMSE is within ``TOLERANCE`` of it. Options: the controller's ``drift``
responses against a fixed lambda; with no change the steady RMSE (after ``SKIP_S``) is
compared with lambda = 1 - 1e-6's.
"""

from __future__ import annotations

import numpy as np

from prc_control.edge.control.controller import allocate_arena
from prc_control.edge.plants import BendingActuator, DualPamReservoir
from prc_control.edge.plants.drift import DRIFT_KINDS, factor
from prc_control.host.simulate import experiment as ex
from prc_control.host.simulate.closed_loop import run_pneumatic_drift
from prc_control.shared import methods as M
from prc_control.shared import references as refs

PERIOD_S = ex.PERIOD_S
WINDOW_S, PRE_S, SKIP_S, TOLERANCE = 5.0, 10.0, 10.0, 0.20
CHANGES = ("none", *DRIFT_KINDS)
#: The options compared: name -> ControllerConfig changes.
OPTIONS = {
    "fixed": {},  # the paper's lambda = 1 - 1e-6
    "fixed_0.9995": {"forgetting": 0.9995},
    "forget": {"drift": "forget"},
    "reset": {"drift": "reset", "drift_p_add": 1.0},
}


def run_one(method: str, option: dict, change: str, value_pct: float | None, change_s: float,
            duration_s: float, seed: int = 0, reference: str = "sine:freq=0.2,min=10,max=50"
            ) -> dict:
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
    run_pneumatic_drift(*allocate_arena(config)[:2], *a_args, *r_args, M.get(method).physical,
                        refs.windowed(ref, config.lookahead), np.array(at, dtype=np.int64),
                        np.array(plant, dtype=np.int64), np.array(index, dtype=np.int64),
                        np.array(fac, dtype=np.float64), out["meas"], out["angle"], out["u"],
                        out["p_out"])
    return figures(out["angle"], ref, change_s if change != "none" else None)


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
          duration_s: float, seed: int = 0) -> dict:
    """Every (change, option); the no-change steady RMSE relative to ``fixed``'s."""
    out: dict = {"method": method, "change_s": change_s, "duration_s": duration_s,
                 "window_s": WINDOW_S, "tolerance": TOLERANCE, "seed": seed, "runs": {}}
    for change in changes:
        out["runs"][change] = {o: run_one(method, OPTIONS[o], change, None, change_s,
                                          duration_s, seed) for o in options}
    if "none" in out["runs"] and "fixed" in out["runs"]["none"]:
        base = out["runs"]["none"]["fixed"]["steady_rmse_deg"]
        for r in out["runs"]["none"].values():
            r["steady_vs_fixed"] = r["steady_rmse_deg"] / base
    return out
