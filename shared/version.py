"""The installed version of prc-control, for ``--version`` and the stamps of results."""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError
from importlib.metadata import version as _dist_version


def version() -> str:
    """``prc-control``'s version, or ``0+unknown`` when run from a tree not installed."""
    try:
        return _dist_version("prc-control")
    except PackageNotFoundError:
        return "0+unknown"
