"""Why the drift detector starts again and again in ``prc-host bench endurance``.

    python scripts/drift_retrigger.py [--minutes 10] [--readout rls] [--out DIR]

The endurance run is one edge, its defaults (prc, guard hold, drift reset with the
tracking-error signal), tracking an endless ``sine:freq=0.1,min=10,max=50`` on the
simulated plants, with no plant change at all. This runs the same controller and plants
(the experiment's seeds 0) step by step in Python and records, every step, both of the
detector's signals (``responses.drift``): the readout's a-priori error (fast / slow average
of e^2, detects above ``drift_ratio``) and the tracking error (two-stage fast / slow
average, detects above ``drift_track_ratio``). Printed: the detections, which signal
started each, the reference's period and the detections per period, where in the period
they start, and each signal's largest ratio in the steady state. ``--out``: a figure of
both ratios against their thresholds over the last two minutes, the starts marked.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from prc_control.edge.control import kernel as K
from prc_control.edge.control.controller import Controller, ControllerConfig
from prc_control.edge.plants import BendingActuator, DualPamReservoir, load_profile
from prc_control.shared import references as refs
from prc_control.shared.seeds import plant_seeds

PERIOD_S = 5e-3
FREQ_HZ = 0.1


def run(minutes: float, readout: str) -> dict[str, np.ndarray]:
    """The closed loop for ``minutes``; per step: both ratios, the detection count and
    which signal holds a detection."""
    config = ControllerConfig(readout=readout, period_s=PERIOD_S)
    n = int(round(minutes * 60.0 / PERIOD_S))
    ref = refs.sine_deg(n, FREQ_HZ, 10.0, 50.0, PERIOD_S)
    padded = refs.windowed(ref, config.lookahead)
    profile = load_profile()
    a_seed, r_seed = plant_seeds(0)
    actuator = BendingActuator(profile, seed=a_seed)
    reservoir = DualPamReservoir(profile, seed=r_seed)
    ctrl = Controller(config)
    fst = ctrl.arrays["fst"]
    out = {k: np.zeros(n) for k in ("apriori", "tracking", "detections", "hold_a", "hold_t")}
    y, p = actuator.step(0.0), reservoir.step(0.0)
    for k in range(n):
        u = ctrl.step(padded[k:k + config.lookahead + 1], y, p)
        y, p = actuator.step(u), reservoir.step(ctrl.reservoir_command_kpa)
        out["apriori"][k] = fst[K.S_DFAST] / fst[K.S_DSLOW] if fst[K.S_DSLOW] > 0 else 0.0
        out["tracking"][k] = (fst[K.S_DTF2] / fst[K.S_DTSLOW] if fst[K.S_DTSLOW] > 0
                              else 0.0)
        out["detections"][k] = ctrl.drift_detections
        out["hold_a"][k] = fst[K.S_DHOLD]
        out["hold_t"][k] = fst[K.S_DTHOLD]
    out["config"] = config
    return out


def summary(rec: dict) -> list[str]:
    config = rec["config"]
    det = rec["detections"]
    starts = np.flatnonzero(np.diff(np.concatenate([[0.0], det])) > 0)
    by_apriori = [k for k in starts if rec["hold_a"][k] == config_hold(config)]
    period = int(round(1.0 / FREQ_HZ / PERIOD_S))
    steady = int(round((config.drift_slow_s + config.drift_track_start_s) / PERIOD_S))
    lines = [f"{len(starts)} detections in {len(det) * PERIOD_S / 60:g} min of a plant that "
             f"does not change; {len(by_apriori)} started by the readout's error, "
             f"{len(starts) - len(by_apriori)} by the tracking error",
             f"reference period {period * PERIOD_S:g} s; after {steady * PERIOD_S:g} s: "
             f"{np.sum(starts >= steady) / ((len(det) - steady) / period):.2f} detections "
             f"per period"]
    late = starts[starts >= steady]
    if late.size:
        phase = (late % period) * PERIOD_S
        gaps = np.diff(late) * PERIOD_S
        lines.append(f"their phase in the period (s): median {np.median(phase):.2f}, "
                     f"spread (p10-p90) {np.percentile(phase, 10):.2f}-"
                     f"{np.percentile(phase, 90):.2f}; time between starts: median "
                     f"{np.median(gaps) if gaps.size else float('nan'):.2f} s")
    for name, thr in (("apriori", config.drift_ratio), ("tracking", config.drift_track_ratio)):
        r = rec[name][steady:]
        lines.append(f"{name}: ratio fast/slow in the steady state max {r.max():.2f}, "
                     f"p50 {np.median(r):.2f} (detects above {thr:g}); above it "
                     f"{100 * np.mean(r > thr):.1f} % of the steps")
    return lines


def config_hold(config: ControllerConfig) -> float:
    """``S_DHOLD`` right after the readout's error detects (``C_DHOLD``)."""
    return float(round(config.drift_hold_s / config.period_s))


def plot(rec: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    config = rec["config"]
    n = len(rec["detections"])
    a = max(0, n - int(round(120.0 / PERIOD_S)))
    t = np.arange(a, n) * PERIOD_S
    starts = np.flatnonzero(np.diff(np.concatenate([[0.0], rec["detections"]])) > 0)
    starts = starts[starts >= a]
    fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    for ax, name, thr in ((axes[0], "apriori", config.drift_ratio),
                          (axes[1], "tracking", config.drift_track_ratio)):
        ax.plot(t, rec[name][a:], lw=0.8, label=f"{name} error: fast / slow")
        ax.axhline(thr, color="k", ls="--", lw=0.8, label=f"threshold {thr:g}")
        for k in starts:
            ax.axvline(k * PERIOD_S, color="r", lw=0.6, alpha=0.6)
        ax.set_ylabel("ratio")
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_title("drift detector, endurance scenario (no plant change); red: starts")
    axes[1].set_xlabel("time (s)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--readout", default="rls", choices=("rls", "ftf"))
    ap.add_argument("--out", type=Path, help="write DIR/drift_retrigger.png")
    args = ap.parse_args(argv)
    if not args.minutes > 1.0:
        ap.error(f"--minutes {args.minutes}: must exceed 1 (the detector waits that long)")
    rec = run(args.minutes, args.readout)
    print("\n".join(summary(rec)))
    if args.out:
        plot(rec, args.out / "drift_retrigger.png")
        print(f"wrote {args.out / 'drift_retrigger.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
