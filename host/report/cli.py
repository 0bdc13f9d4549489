"""Register the report commands: export."""

from __future__ import annotations

import argparse

from prc_control.host.report import export


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``prc-host export`` (and any later report command) to ``prc-host``."""
    export.add_parser(sub)
