"""``prc-host simulate experiment``: the paper's Section 5 in simulation."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from prc_control.host.cliutil import StudyOptions, guard_settings
from prc_control.host.simulate import experiment as ex

TOOL = "prc-host simulate experiment"
DESCRIPTION = """\
Run the paper's experiment (Section 5) against the simulated bending actuator and
dual-PAM physical reservoir (edge/plants, profile edge/plants/default_profile.toml, the
same for every method): PD, Linear+PD, PRC+PD, ESN+PD (N = 50) and the two-reservoir
design esn2, on four references of 60 s at 200 Hz, with the paper's hyperparameters
(delta 50, n_u 5, alpha 1, lambda 1-1e-6, eps 0.01, K_in 7 kPa/deg, K_P 1e-2,
K_D 1e-4, saturation 0-400 kPa).

RMSE is taken on the measured angle after the first 10 s, per seed (noise seeds of
the actuator's bend sensor and the reservoir's pressure sensor), then mean and std
over seeds, printed beside the paper's Table I; then the peak |error| between 1 s and
10 s (the start transient), the largest over seeds and the mean, and the seed with the
largest and the time of its peak.

References: sine_0.1hz and sine_0.2hz (10-50 deg), sine_0.5hz (25-35 deg), and
complex: 30 - 20 (0.5 cos 2pi 0.0731 t + 0.3 cos 2pi 0.1737 t + 0.2 cos 2pi 0.3119 t)
deg, non-periodic and inside the actuator's bandwidth.
"""

EPILOG = """\
examples:
  prc-host simulate experiment                      # everything, 10 seeds
  prc-host simulate experiment --methods linear,prc --references complex --seeds 3
  prc-host simulate experiment --methods prc,prc-ftf,linear,linear-ftf --seeds 10
  prc-host simulate experiment --methods prc,prc-ftf --prewindowed --seeds 10
  prc-host simulate experiment --methods linear,prc --guard off,slew,hold,error,info
  prc-host simulate experiment --methods prc --guard slew --guard-set guard_slew_kpa_per_s=100
  prc-host simulate experiment --out results/ --json results/experiment.json
"""


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="the paper's Section 5 experiment on simulated plants",
                       description=DESCRIPTION, epilog=EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    study = StudyOptions(p, TOOL).seeds(10, "noise seeds per reference and method (default 10)")
    study.choices("--references", ex.REFERENCES)
    study.choices("--methods", ex.PAIRS, ex.METHODS,
                  f"comma-separated subset of {','.join(ex.PAIRS)} (default: "
                  f"{','.join(ex.METHODS)}; METHOD-READOUT: that feature map with "
                  f"another readout than RLS)")
    p.add_argument("--duration", type=float, default=ex.DURATION_S, metavar="S",
                   help=f"seconds per run (default {ex.DURATION_S:g}; must exceed "
                        f"{ex.SKIP_S:g})")
    study.choices("--guard", ex.GUARDS, ("off",),
                  f"comma-separated guarded starts to compare, of {','.join(ex.GUARDS)} "
                  f"(default off, as the paper; the edge runs hold): each method with a "
                  f"feed-forward runs once per guard, as METHOD+GUARD")
    p.add_argument("--guard-set", action="append", metavar="NAME=VALUE",
                   help="a guard setting for every guard but off (repeatable), e.g. "
                        "--guard-set guard_slew_kpa_per_s=5000")
    p.add_argument("--prewindowed", action="store_true",
                   help="also run each RLS method of delay-line features (prc, linear) "
                        "prewindowed, as METHOD+prewindow: the least squares its ftf "
                        "readout learns, from the same start")
    study.json()
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="write one PNG per reference (tracking and errors) and CSV traces")
    study.workers()
    p.add_argument("--plant", metavar="MODULE:FUNCTION",
                   help="your own plants: FUNCTION(seed) -> (actuator, reservoir) objects "
                        "following edge/plants/protocol.py, e.g. examples.own_plant:make_plants "
                        "(run in a Python loop, slower than the built-in compiled models)")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=run, study=study,
                   needs=lambda a: ("scipy",) + (("matplotlib",) if a.out else ()))


def load_plant_factory(spec: str):
    """Import ``MODULE:FUNCTION`` and return the function, with a clear error."""
    import importlib
    import os
    import sys

    if os.getcwd() not in sys.path:  # modules of the current directory, as `python -m` does
        sys.path.insert(0, os.getcwd())
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr:
        raise SystemExit(f"prc-host simulate experiment: --plant {spec!r}: expected "
                         f"MODULE:FUNCTION, e.g. examples.own_plant:make_plants")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise SystemExit(f"prc-host simulate experiment: --plant {spec!r}: cannot import "
                         f"{module_name}: {exc}") from None
    factory = getattr(module, attr, None)
    if not callable(factory):
        raise SystemExit(f"prc-host simulate experiment: --plant {spec!r}: {module_name} "
                         f"has no function {attr}")
    return factory


def run(args: argparse.Namespace) -> int:
    lists = args.study.check(args)
    refs, methods = lists["--references"], lists["--methods"]
    guards = tuple(lists["--guard"])
    changes = guard_settings(args.guard_set, TOOL)
    if not args.duration > ex.SKIP_S:
        raise SystemExit(f"prc-host simulate experiment: --duration {args.duration}: must "
                         f"exceed the {ex.SKIP_S:g} s that the RMSE skips")
    plants = load_plant_factory(args.plant) if args.plant else None
    result = ex.run_experiment(refs, methods, args.seeds, workers=args.workers,
                               progress=not args.quiet, duration_s=args.duration,
                               plants=plants, guards=guards, guard_changes=changes,
                               prewindowed=args.prewindowed)
    print(ex.format_table(result))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(ex.to_json(result), indent=2))
        print(f"wrote {args.json}")
    if args.out:
        write_figures(result, args.out, "experiment")
        print(f"wrote figures and traces to {args.out}/")
    return 0


#: Where the paper zooms into the errors: its 0.5 Hz figure, in the steady phase (s).
ZOOM_S = {"sine_0.5hz": (4.0, 8.0)}  # seconds before the end of the run


def write_figures(result: dict, out: Path, prefix: str) -> None:
    """One PNG and one CSV per reference: a panel per method and one of the errors
    (``host/report/paper_figures.py``), the RMSE window marked."""
    from prc_control.host.report.paper_figures import method_panels_figure
    from prc_control.host.report.plots import write_traces_csv

    for name, traces in result["traces"].items():
        ref = result["reference_arrays"][name]
        t_s = np.arange(ref.shape[0]) * ex.PERIOD_S
        end_s = float(t_s[-1]) if t_s.size else 0.0
        zoom = ZOOM_S.get(name)
        method_panels_figure(
            out / f"{prefix}_{name}.png", f"{ex.REFERENCES[name].label}: measured angle",
            t_s, ref, traces, int(result["seeds"]), "Time (s)", "Angle (deg)", "Error (deg)",
            rmse_from=ex.SKIP_S, rmse=result["references"][name],
            zoom=(end_s - zoom[1], end_s - zoom[0]) if zoom else None)
        write_traces_csv(out / f"{prefix}_{name}.csv", "time_s", t_s, ref, traces)
