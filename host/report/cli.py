"""Register the report commands: export, results."""

from __future__ import annotations

import argparse

from prc_control.host.report import export, results


def add_parsers(sub: argparse._SubParsersAction) -> None:
    """Add ``prc-host export`` and ``prc-host results`` to ``prc-host``."""
    export.add_parser(sub)
    results.add_parser(sub)
