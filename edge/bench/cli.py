"""``prc-edge bench ...`` sub-commands."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _bench_step(args: argparse.Namespace) -> int:
    from edge.bench import step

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


def add_parsers(bench_sub: argparse._SubParsersAction) -> None:
    """Register the bench sub-commands under ``prc-edge bench``."""
    p = bench_sub.add_parser(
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
