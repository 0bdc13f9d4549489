"""Shared test fixtures: run the project's console scripts as real processes."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import settings

# No deadline: the first example of a test may compile (or load) a numba kernel, and these
# machines are shared; timing is measured by benchmarks, never asserted in tests.
settings.register_profile("project", deadline=None)
settings.load_profile("project")

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def run_cli(tool: str, *args: str, timeout: float = 300.0, check: bool = True,
            env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``prc-host`` / ``prc-edge`` from the same environment as the tests."""
    exe = BIN / tool
    full_env = {**os.environ, **(env or {})}
    proc = subprocess.run([str(exe), *args], capture_output=True, text=True,
                          timeout=timeout, env=full_env, cwd=ROOT)
    if check and proc.returncode != 0:
        raise AssertionError(f"{tool} {' '.join(args)} exited {proc.returncode}\n"
                             f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr}")
    return proc


@pytest.fixture
def cli():
    return run_cli
