"""Register ``prc-host simulate STUDY``: paper, characterize, experiment, valves, drift."""

from __future__ import annotations

import argparse

from prc_control.host.simulate import (
    characterize_cli,
    drift_cli,
    experiment_cli,
    paper_cli,
    valves_cli,
)


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Create the ``simulate`` group and add each study to it."""
    sim = sub.add_parser("simulate", help="offline simulations with the edge's kernels",
                         description="Offline simulations that call the same compiled "
                                     "kernels as the edge process.")
    studies = sim.add_subparsers(dest="study", metavar="STUDY", required=True)
    for module in (paper_cli, characterize_cli, experiment_cli, valves_cli, drift_cli):
        module.add_parser(studies)
