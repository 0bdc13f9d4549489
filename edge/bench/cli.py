"""``prc-edge bench ...`` sub-commands."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from prc_control.shared import methods as M


def _bench_step(args: argparse.Namespace) -> int:
    from prc_control.edge.bench import step

    if args.batch < 1 or args.batches < 1:
        raise SystemExit(f"prc-edge bench step: --batch {args.batch} and --batches "
                         f"{args.batches} must be >= 1")
    wanted = [m.strip() for m in args.methods.split(",") if m.strip()]
    known = [c[0] for c in step.DEFAULT_CASES]
    bad = [m for m in wanted if m not in known]
    if bad or not wanted:
        raise SystemExit(f"prc-edge bench step: --methods {args.methods!r}: unknown "
                         f"{', '.join(bad) or '(empty)'}; choose from {','.join(known)}")
    cases = [c for c in step.DEFAULT_CASES if c[0] in wanted]
    rows = step.run(cases, args.batch, args.batches)
    print(f"{'method':<8}{'n':>5}{'delta':>7}{'min ns/step':>14}{'median ns/step':>17}")
    for r in rows:
        print(f"{r['method']:<8}{r['n']:>5}{r['delta']:>7}{r['min_ns']:>14.0f}"
              f"{r['median_ns']:>17.0f}")
    print(f"({rows[0]['steps']} closed-loop steps per method, batches of {args.batch})")
    if args.json:
        args.json.write_text(json.dumps({"results": rows}, indent=2))
    return 0


def _bench_cost(args: argparse.Namespace) -> int:
    from prc_control.edge.bench import cost

    return cost.cli_main(args)


def _bench_loop(args: argparse.Namespace) -> int:
    from prc_control.edge.bench.loop import bench_loop

    if not args.seconds > 0:
        raise SystemExit(f"prc-edge bench loop: --seconds {args.seconds}: must be > 0")
    try:
        if args.ros2_compare:
            from prc_control.edge.bench.loop_ros2 import compare

            result = compare(args.seconds, args.ros2_compare, args.config,
                             channels=args.channels)
        else:
            result = bench_loop(args.seconds, args.rate, args.config, args.method,
                                zenoh=args.zenoh, floor=args.floor, valves=args.valves,
                                rate_multiple=args.rate_multiple, channels=args.channels)
    except ValueError as exc:
        raise SystemExit(f"prc-edge bench loop: {exc}") from None
    from prc_control.shared.text import figures_table

    print(figures_table(result, "prc-edge bench loop (units in the names; --json PATH: "
                                "every digit)"))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
    return 0


def add_parsers(bench_sub: argparse._SubParsersAction) -> None:
    """Register the bench sub-commands under ``prc-edge bench``."""
    lp = bench_sub.add_parser(
        "loop", help="the real loop on simulated hardware, real time",
        description="Run the real control loop (SCHED_FIFO etc. when permitted) on the "
                    "simulated actuator and reservoir in real time, tracking a 0.1 Hz "
                    "10-50 deg sine, and print lateness (wake-up minus deadline), compute "
                    "time (read + step + write + telemetry), overruns, RSS and the time "
                    "to READY as JSON. Load the machine (e.g. stress-ng --cpu 2) to see "
                    "the loaded figures.")
    lp.add_argument("--seconds", type=float, default=10.0, help="duration (default 10)")
    lp.add_argument("--rate", type=float, default=None, metavar="HZ",
                    help="loop rate (default: the config's, 200 Hz)")
    lp.add_argument("--config", default=None, metavar="FILE",
                    help="edge configuration to start from (default: built-in defaults)")
    lp.add_argument("--method", default=None, choices=M.NAMES)
    lp.add_argument("--zenoh", action="store_true",
                    help="run the zenoh bridge too (publishes telemetry and status)")
    lp.add_argument("--floor", action="store_true",
                    help="then measure the machine's timing floor for as long: the same "
                         "pacing and scheduling with an empty cycle, in a child process "
                         "(reported under \"floor\"); the loop cannot beat its floor")
    lp.add_argument("--valves", choices=("regulator", "flow_valve"), default=None,
                    help="both outputs' mode (default: the config's); flow_valve: the "
                         "simulated valves take volts and the edge's PI pressure loop runs "
                         "--rate-multiple times per period, its ticks reported under "
                         "\"inner\"")
    lp.add_argument("--rate-multiple", type=int, default=None, metavar="N",
                    help="PI updates per control period with flow valves (default: the "
                         "config's, 5 = 1 kHz at 200 Hz)")
    lp.add_argument("--ros2-compare", type=int, default=0, metavar="ROUNDS",
                    help="instead: ROUNDS x (ROS 2 participant off, then on), alternating "
                         "in this process, each --seconds long, the bridge on in both, the "
                         "ROS side delivered to a router in a child process; medians of "
                         "compute p50 and lateness p99 side by side, and their ratio")
    lp.add_argument("--channels", type=int, default=1, metavar="N",
                    help="N actuator channels in the one loop (each its own simulated "
                         "plant, controller, supervisor); compute is the whole cycle's")
    lp.add_argument("--json", type=Path, help="also write the figures to this file")
    lp.set_defaults(func=_bench_loop)
    from prc_control.edge.bench.scale import add_parser as add_scale

    add_scale(bench_sub)
    p = bench_sub.add_parser(
        "step", help="per-step cost of the compiled controller step",
        description="Time the compiled controller step (state update, RLS learning, "
                    "feed-forward, PD, saturation) closed-loop against the paper's "
                    "nonlinear map, in compiled batches. Prints min and median ns per "
                    "step: esn N=50 delta=5, linear delta=5, pd, prc n_u=5 delta=50 (with "
                    "RLS, and prc-ftf with the ftf readout), esn2.")
    p.add_argument("--methods", default="esn,linear,pd,prc,prc-ftf,esn2",
                   help="comma-separated subset (default: all)")
    p.add_argument("--batch", type=int, default=1000, help="steps per timed batch")
    p.add_argument("--batches", type=int, default=200, help="number of timed batches")
    p.add_argument("--json", type=Path, help="also write the rows as JSON")
    p.set_defaults(func=_bench_step)
    c = bench_sub.add_parser(
        "cost", help="ESN-vs-PRC compute cost of the controller step",
        description="Per-step cost of the full compiled controller step (state update, "
                    "learning, feed-forward, PD, saturation) for every feature x readout "
                    "pair: prc and prc-ftf (n_u 5), esn and esn2 (N = 50..1000), linear, "
                    "linear-ftf and pd, delta 50, and PRC's readouts at --deltas: median "
                    "and p99 ns (every "
                    "step timed inside compiled code), the same step called from Python, "
                    "the numpy reference and the speed-up, analytic flops, state bytes "
                    "and the fraction of a 5 ms period. About 2 minutes with defaults.")
    c.add_argument("--json", type=Path, help="also write the results as JSON")
    c.add_argument("--out", type=Path, metavar="DIR",
                   help="write the log-log figure DIR/cost.png (needs matplotlib)")
    c.add_argument("--quick", action="store_true",
                   help="far fewer steps (seconds, for tests); figures are rough")
    c.add_argument("--sizes", default="50,100,200,500,1000",
                   help="ESN sizes N for esn and esn2 (default 50,100,200,500,1000)")
    c.add_argument("--deltas", default="25,50,100,200",
                   help="lookaheads of the scaling table of PRC's readouts (default "
                        "25,50,100,200)")
    c.add_argument("--steps", type=int, default=100_000, help="timed steps per case")
    c.add_argument("--steps-large", type=int, default=30_000,
                   help="timed steps for N >= 1000 (default 30000, to stay near 2 min)")
    c.set_defaults(func=_bench_cost, needs=lambda a: ("matplotlib",) if a.out else ())
