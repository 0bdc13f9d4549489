"""One way for a test to run a ``prc-edge run`` process: stopped whatever happens.

``running_edge(config, ...)`` starts the edge, yields an ``EdgeProcess`` and, when the
block ends (normally, by a failed assertion, by an exception), stops it: SIGINT (the edge
vents and exits 0, as on Ctrl-C), a bounded wait, then SIGKILL. Its stderr goes to a file
(a pipe nobody reads could fill and stall the edge); when the block fails, or the edge had
to be killed, the failure carries the tail of that stderr.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

from tests.conftest import BIN, ROOT

STOP_GRACE_S = 30.0     #: from SIGINT to SIGKILL (a loaded machine stops slowly)
STDERR_TAIL_CHARS = 4000


def wait_ready(proc: subprocess.Popen, log_path: Path, timeout_s: float) -> bool:
    """``host.net.client.wait_edge_ready``: True once the edge ``proc`` has written its
    READY line to ``log_path``; a session opened before then waits for zenoh's retry."""
    from prc_control.host.net.client import wait_edge_ready

    return wait_edge_ready(proc, log_path, timeout_s)


class EdgeProcess:
    """A running ``prc-edge run``: the ``subprocess.Popen`` (its attributes are this
    object's), its stderr as text, and ``stop``."""

    def __init__(self, proc: subprocess.Popen, stderr_path: Path) -> None:
        self.proc = proc
        self.stderr_path = stderr_path
        self.killed = False

    def __getattr__(self, name: str):
        return getattr(self.proc, name)

    def stderr_text(self) -> str:
        """Everything the edge wrote to stderr so far."""
        try:
            return self.stderr_path.read_text(errors="replace")
        except OSError:
            return ""

    def stderr_tail(self) -> str:
        return self.stderr_text()[-STDERR_TAIL_CHARS:]

    def wait_ready(self, timeout_s: float) -> bool:
        """``wait_ready`` on this edge's stderr."""
        return wait_ready(self.proc, self.stderr_path, timeout_s)

    def stop(self, sig: int = signal.SIGINT, grace_s: float = STOP_GRACE_S) -> int:
        """``sig``, then at most ``grace_s`` for the edge to exit, then SIGKILL; the exit
        code (negative: the signal that ended it)."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                self.killed = True
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


@contextlib.contextmanager
def running_edge(config: Path, *extra: str, env: dict | None = None,
                 console_script: bool = False,
                 grace_s: float = STOP_GRACE_S) -> Iterator[EdgeProcess]:
    """``prc-edge run --config CONFIG EXTRA...`` for the block, stopped when it ends.

    Parameters
    ----------
    config : Path
        The edge's configuration file; its stderr is written next to it.
    extra : str
        More arguments of ``prc-edge run``.
    env : dict, optional
        The whole environment of the edge (default: the tests').
    console_script : bool
        Run the installed ``prc-edge`` script (as systemd would) instead of
        ``python -m prc_control.edge.cli``.
    grace_s : float
        Seconds from SIGINT to SIGKILL at the end of the block.
    """
    config = Path(config)
    fd, name = tempfile.mkstemp(prefix="edge-", suffix=".stderr", dir=config.parent)
    argv = ([str(BIN / "prc-edge")] if console_script
            else [sys.executable, "-m", "prc_control.edge.cli"])
    with os.fdopen(fd, "w") as stderr:
        proc = subprocess.Popen([*argv, "run", "--config", str(config), *extra],
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=stderr, cwd=ROOT, env=env)
    edge = EdgeProcess(proc, Path(name))
    try:
        yield edge
    except BaseException as exc:
        edge.stop(grace_s=grace_s)
        exc.add_note(f"prc-edge exit {edge.returncode}{' (killed)' if edge.killed else ''}; "
                     f"its stderr (tail):\n{edge.stderr_tail()}")
        raise
    edge.stop(grace_s=grace_s)
    if edge.killed:
        raise AssertionError(f"prc-edge did not stop within {grace_s:g} s of SIGINT and was "
                             f"killed; its stderr (tail):\n{edge.stderr_tail()}")
