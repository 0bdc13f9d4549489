"""Where a controller step's time goes: the same step with its parts switched off.

    python scripts/step_parts.py [--method prc-ftf] [--rounds 20] [--steps 3000]

For a feature x readout pair (``edge.bench.cost.case_config``: delta 50, n_u 5) the step
is timed with ``edge.bench.cost.timed_steps`` (every step timed in compiled code) in
configurations that switch its parts off one by one: the defaults, no guard, no drift
responses, neither, no learning (the feed-forward of a frozen readout), and PD alone
(the step's fixed cost: the input checks, the views of the arena, PD, saturation, one
clock read). The configurations take turns, ``--rounds`` times, in one process; printed:
the median over rounds of each one's per-round median step and its difference to the
previous row. A part's cost is the difference of the rows it separates.
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np

from prc_control.edge.bench import cost
from prc_control.edge.control.controller import allocate_arena
from prc_control.shared import methods as M

PARTS = (
    ("defaults", {}),
    ("guard off", {"guard": "off"}),
    ("guard, drift off", {"guard": "off", "drift": "off"}),
    ("learning off", {"guard": "off", "drift": "off", "learning": False}),
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--method", default="prc-ftf", help="feature x readout pair")
    ap.add_argument("--rounds", type=int, default=20, help="alternating rounds")
    ap.add_argument("--steps", type=int, default=3000, help="timed steps per round")
    args = ap.parse_args(argv)
    if args.method not in M.PAIR_NAMES:
        ap.error(f"--method {args.method!r}: expected one of {', '.join(M.PAIR_NAMES)}")
    if args.rounds < 1 or args.steps < 100:
        ap.error(f"--rounds {args.rounds} must be >= 1 and --steps {args.steps} >= 100")
    base = cost.case_config(args.method, cost.TAPS)
    configs = [(label, dataclasses.replace(base, **kw)) for label, kw in PARTS]
    configs.append(("pd alone", cost.case_config(M.pair_name("pd", "rls"), 0)))
    runs = []
    for label, config in configs:
        arena, ints = allocate_arena(config)[:2]
        ref, noise = cost._loop_inputs()
        plant = np.zeros(4)
        cost.timed_steps(arena, ints, ref, noise, plant, 0, np.zeros(2000, np.int64))
        runs.append((label, arena, ints, ref, noise, plant))
    medians: dict[str, list[float]] = {label: [] for label, *_ in runs}
    t_ns = np.zeros(args.steps, np.int64)
    k0 = 2000
    for _ in range(args.rounds):
        for label, arena, ints, ref, noise, plant in runs:
            cost.timed_steps(arena, ints, ref, noise, plant, k0, t_ns)
            medians[label].append(float(np.median(t_ns)))
        k0 += args.steps
    print(f"{args.method}, delta {cost.DELTA}: median ns per step over {args.rounds} "
          f"rounds of {args.steps} steps")
    prev = None
    for label, values in medians.items():
        ns = float(np.median(values))
        diff = "" if prev is None else f"{prev - ns:6.0f} ns less"
        print(f"  {label:<18}{ns:8.0f} ns  {diff}")
        prev = ns
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
