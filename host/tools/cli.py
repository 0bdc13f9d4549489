"""Register the operator's tools: devices, record, monitor, router, certs, fake-edges."""

from __future__ import annotations

import argparse

from prc_control.host.tools import devices, fake_edges, monitor, record, router, security


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add each tool's sub-command to ``prc-host``."""
    for module in (devices, record, monitor, router, security, fake_edges):
        module.add_parser(sub)
