"""A numba cache that can never hold stale machine code.

numba keys a cached function by its own file only: after an edit of a callee in another
module (``rls.py`` under ``kernel.py``) it loads machine code compiled from the old callee.
Unless ``NUMBA_CACHE_DIR`` is set (the Makefile keys it by a hash of the sources, the
systemd unit names a directory the installer clears), each process points it at a
directory keyed by the version and a hash of every source file of the project, before
numba is imported.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

PACKAGES = ("edge", "host", "shared")


def source_hash(root: Path) -> str:
    """A short hash of every ``.py`` file of the three packages under ``root``."""
    h = hashlib.sha256()
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            h.update(str(path.relative_to(root)).encode())
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def key_numba_cache() -> str:
    """Set ``NUMBA_CACHE_DIR`` if it is not set; return the directory in use."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return os.environ["NUMBA_CACHE_DIR"]
    from prc_control.shared.version import version

    root = Path(__file__).resolve().parents[1]
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    path = base / "prc-control" / "numba" / f"{version()}-{source_hash(root)}"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:  # no writable home (a service user): a private temporary directory
        path = Path(tempfile.gettempdir()) / f"prc-control-numba-{os.getuid()}" / path.name
        path.mkdir(parents=True, exist_ok=True)
    os.environ["NUMBA_CACHE_DIR"] = str(path)
    return str(path)
