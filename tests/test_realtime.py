"""The control thread's real-time scheduling does not leak into what it starts."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

_PROBE = """
import json, os, subprocess, sys, threading
from prc_control.edge.runtime.rt import scheduling_policy, setup_realtime
warnings = setup_realtime(10, -1, False)
if any("SCHED_FIFO" in w for w in warnings):
    print(json.dumps({"skip": warnings}))
    sys.exit(0)
child = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                       capture_output=True, text=True, check=True).stdout.strip()
seen = []
t = threading.Thread(target=lambda: seen.append(os.sched_getscheduler(0)))
t.start()
t.join()
print(json.dumps({"self": scheduling_policy(), "child": int(child), "thread": seen[0]}))
"""


def test_processes_and_threads_started_by_the_realtime_thread_get_normal_scheduling():
    # The edge's bench child and any thread zenoh starts from the loop's thread must not
    # run SCHED_FIFO at the loop's priority: on one CPU they would keep the loop waiting.
    proc = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True,
                          cwd=ROOT, timeout=60)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout.strip().splitlines()[-1])
    if "skip" in doc:
        pytest.skip(f"SCHED_FIFO not permitted here: {doc['skip']}")
    assert doc["self"] == "SCHED_FIFO"  # the thread itself is real-time, and says so
    assert doc["child"] == os.SCHED_OTHER
    assert doc["thread"] == os.SCHED_OTHER
