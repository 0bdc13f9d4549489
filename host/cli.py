"""``prc-host``: tools for a workstation.

Each sub-command has its own ``--help``.
"""

from __future__ import annotations

import os

# One BLAS thread before numpy loads: idle OpenBLAS threads spin on the cores that the
# compiled loops need (measured: 30 % slower study), and a control process must not share
# its cores with a BLAS pool.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys

from host import bench_cli, net_cli, operate, tools_security  # noqa: E402
from host.simulate import characterize_cli, experiment_cli, paper_cli
from host.tools import bench as tools_bench
from host.tools import devices as tools_devices
from host.tools import export as tools_export
from host.tools import fake_edges as tools_fake_edges
from host.tools import monitor as tools_monitor
from host.tools import record as tools_record
from host.tools import router as tools_router
from shared.extras import check_args
from shared.version import version

DESCRIPTION = """\
Host-side tools of the online-learning reservoir-computing controller
(Shen, Miyazaki, Kawashima, RoboSoft 2025).

  send              stream a reference to an edge over zenoh
  arm, start, stop, disarm, reset, status DEVICE... | --all
                    the device's state machine, one line per device
  gains, method, config get|set
                    PD gains, the controller's method, the configuration
  experiment        the paper's experiment over zenoh against a running edge
  demo              the main job: a simulated edge + the experiment over zenoh
  bench latency     reference-to-effect latency over zenoh on loopback
  devices           live devices (liveliness) and their state
  record            record telemetry into a crash-safe MCAP file
  export            an MCAP recording to CSV and NumPy .npz
  monitor           live terminal view of every device (--once: one snapshot)
  router            a zenoh router for a fleet of edges and host tools
  certs             throwaway CA and certificates for a secured (TLS + ACL) deployment
  fake-edges        simulated edges publishing telemetry (for trying the tools)
  bench recorder    can the recorder keep up with N devices at 200 Hz?
  simulate paper    the paper's Section 4 simulation study (ESN+PD, Linear+PD, PD)
  simulate characterize  loops, steps and memory capacity of the simulated plants
  simulate experiment  the paper's Section 5 experiment on the simulated actuator
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="prc-host", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    sim = sub.add_parser("simulate", help="offline simulations with the edge's kernels",
                         description="Offline simulations that call the same compiled "
                                     "kernels as the edge process.")
    net_cli.add_parsers(sub)
    operate.add_parsers(sub)
    bench_cli.add_parsers(sub)
    tools_devices.add_parser(sub)
    tools_record.add_parser(sub)
    tools_export.add_parser(sub)
    tools_monitor.add_parser(sub)
    tools_router.add_parser(sub)
    tools_security.add_parser(sub)
    tools_fake_edges.add_parser(sub)
    tools_bench.add_parser(sub)
    sim_sub = sim.add_subparsers(dest="study", metavar="STUDY", required=True)
    paper_cli.add_parser(sim_sub)
    characterize_cli.add_parser(sim_sub)
    experiment_cli.add_parser(sim_sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    check_args("prc-host", args)
    return args.func(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
