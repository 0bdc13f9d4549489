"""Is the compiled step bitwise the same in two revisions? Old/new, both in one process.

    python scripts/step_bitwise.py REV REV [--steps 4000] [--size 20]

Each REV is a git revision or ``.`` (the working tree), imported side by side as in
``scripts/ab_step.py``. For every feature x readout pair, guard and drift mode the
configuration accepts, ``bench.cost.timed_steps`` runs ``--steps`` closed-loop steps of
``kernel.arena_step`` from a fresh controller, twice: the default settings, and drift
settings short enough (``drift_*_s``) for detections, re-opens and forgetting to happen
within the run. The whole final state (``arena`` and ``ints``: weights, P, histories,
counters) is compared byte for byte; printed: the count of cases and of those that
differ, and each that does. Exit 1 if any differs.

A kernel change that is meant to change only how the step compiles (inlining, the
structure of the compiled calls) must print 0 differ.
"""

from __future__ import annotations

import argparse
import importlib
import itertools
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ab_step import _export  # noqa: E402

# Drift averages of a few hundred steps (the defaults need tens of seconds of run).
SHORT_DRIFT = {"drift_fast_s": 0.1, "drift_slow_s": 1.0}


def _cases(pkg: str) -> list[tuple[str, dict]]:
    """``(label, ControllerConfig kwargs)`` for every accepted combination."""
    methods = importlib.import_module("prc_control.shared.methods")
    state = importlib.import_module(pkg + ".control.state")
    out = []
    for (feature, readout), guard, drift, extra in itertools.product(
            methods.PAIRS, state.GUARD_NAMES, state.DRIFT_NAMES, ({}, SHORT_DRIFT)):
        if drift == "off" and extra:
            continue
        kw = {"method": feature, "readout": readout, "guard": guard, "drift": drift,
              "esn_size": 20, **extra}
        out.append((f"{feature}-{readout} guard={guard} drift={drift}"
                    + (" short" if extra else ""), kw))
    return out


def final_state(pkg: str, kwargs: dict, steps: int) -> tuple[bytes, bytes] | None:
    """The final ``arena`` and ``ints`` bytes after ``steps`` steps; None if refused."""
    controller = importlib.import_module(pkg + ".control.controller")
    cost = importlib.import_module(pkg + ".bench.cost")
    try:
        config = controller.ControllerConfig(**kwargs)
        arena, ints = controller.allocate_arena(config)[:2]
    except (ValueError, TypeError):
        return None
    ref, noise = cost._loop_inputs(delta=config.lookahead)
    plant = np.zeros(4)
    cost.timed_steps(arena, ints, ref, noise, plant, 0, np.zeros(steps, np.int64))
    return arena.tobytes() + plant.tobytes(), ints.tobytes()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("revs", nargs=2, metavar="REV", help="git revisions, '.' = working tree")
    ap.add_argument("--steps", type=int, default=4000, help="closed-loop steps per case")
    args = ap.parse_args(argv)
    if args.steps < 100:
        ap.error(f"--steps {args.steps} must be >= 100")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["NUMBA_CACHE_DIR"] = str(Path(tmp) / "numba-cache")  # nothing stale
        sys.path.insert(0, tmp)
        pkgs = [_export(rev, Path(tmp)) for rev in args.revs]
        cases = _cases(pkgs[0])
        compared = differ = refused = 0
        for label, kwargs in cases:
            a, b = (final_state(p, kwargs, args.steps) for p in pkgs)
            if a is None or b is None:
                refused += 1
                if (a is None) != (b is None):
                    differ += 1
                    print(f"DIFFERS  {label}: refused by one revision only", flush=True)
                continue
            compared += 1
            if a != b:
                differ += 1
                print(f"DIFFERS  {label}", flush=True)
        print(f"{compared} cases compared ({refused} refused by the configuration), "
              f"{differ} differ; {args.steps} steps each, {' vs '.join(args.revs)}")
    return 1 if differ else 0


if __name__ == "__main__":
    raise SystemExit(main())
