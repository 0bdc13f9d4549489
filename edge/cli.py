"""``prc-edge``: the process that runs on the board next to the actuator."""

from __future__ import annotations

import os

# One BLAS thread before numpy loads: idle OpenBLAS threads spin on the cores that the
# compiled loops need (measured: 30 % slower study), and a control process must not share
# its cores with a BLAS pool.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json
import sys
from pathlib import Path

DESCRIPTION = """\
Edge process of the online-learning reservoir-computing controller.

  bench step     per-step cost of the compiled controller step for each method
"""


def _bench_step(args: argparse.Namespace) -> int:
    from edge.bench import step

    if args.batch < 1 or args.batches < 1:
        raise SystemExit(f"prc-edge bench step: --batch {args.batch} and --batches "
                         f"{args.batches} must be >= 1")
    cases = [c for c in step.DEFAULT_CASES if c[0] in args.methods.split(",")]
    if not cases:
        raise SystemExit(f"prc-edge bench step: --methods {args.methods!r}: choose from "
                         f"{','.join(c[0] for c in step.DEFAULT_CASES)}")
    rows = step.run(cases, args.batch, args.batches)
    print(f"{'method':<8}{'n':>5}{'delta':>7}{'min ns/step':>14}{'median ns/step':>17}")
    for r in rows:
        print(f"{r['method']:<8}{r['n']:>5}{r['delta']:>7}{r['min_ns']:>14.0f}"
              f"{r['median_ns']:>17.0f}")
    print(f"({rows[0]['steps']} closed-loop steps per method, batches of {args.batch})")
    if args.json:
        args.json.write_text(json.dumps({"results": rows}, indent=2))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="prc-edge", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    bench = sub.add_parser("bench", help="benchmarks to run on the board")
    bsub = bench.add_subparsers(dest="bench", metavar="BENCH", required=True)
    p = bsub.add_parser(
        "step", help="per-step cost of the compiled controller step",
        description="Time the compiled controller step (state update, RLS learning, "
                    "feed-forward, PD, saturation) closed-loop against the paper's "
                    "nonlinear map, in compiled batches. Prints min and median ns per "
                    "step: esn N=50 delta=5, linear delta=5, pd, prc n_u=5 delta=50, esn2.")
    p.add_argument("--methods", default="esn,linear,pd,prc,esn2",
                   help="comma-separated subset (default: all)")
    p.add_argument("--batch", type=int, default=1000, help="steps per timed batch")
    p.add_argument("--batches", type=int, default=200, help="number of timed batches")
    p.add_argument("--json", type=Path, help="also write the rows as JSON")
    p.set_defaults(func=_bench_step)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
