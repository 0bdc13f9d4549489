"""``prc-host bench ...``: measurements over the network (each kind in its own module)."""

from __future__ import annotations

import argparse

from prc_control.host.bench import (
    channels,
    cost,
    firstrun,
    fuzz,
    latency,
    recorder,
    ros2,
    soak,
    stop,
    warmstart,
)


def add_parsers(sub: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """Create ``prc-host bench`` and register its kinds; return its sub-parsers."""
    bench = sub.add_parser("bench", help="network, recorder and edge benchmarks",
                           description="Benchmarks that print figures (JSON).")
    bench_sub = bench.add_subparsers(dest="bench", metavar="KIND", required=True)
    latency.add_parser(bench_sub)
    cost.add_parser(bench_sub)
    fuzz.add_parser(bench_sub)
    stop.add_parser(bench_sub)
    soak.add_parsers(bench_sub)
    recorder.add_parser(bench_sub)
    warmstart.add_parser(bench_sub)
    ros2.add_parser(bench_sub)
    firstrun.add_parser(bench_sub)
    channels.add_parser(bench_sub)
    return bench_sub
