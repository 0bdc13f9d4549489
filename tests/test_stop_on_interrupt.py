"""Ctrl-C or SIGTERM on a host command that drives a device stops the device: real edge,
real host process, loopback."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import ROOT
from tests.test_network import _running_edge

# Real edge processes on their real-time schedule (time_scale 10): under a second xdist
# worker's load their deadlines and the tests' waits did not hold, so the tests that
# stream or time a run are marked quiet (make test: quiet part). The refused
# reference and the rejection text wait for nothing timed: they run in the parallel part.


def _wait_state(client, want, timeout_s: float = 60.0) -> dict:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        st = client.command("status")
        if st["state"] in want:
            return st
        time.sleep(0.02)
    raise AssertionError(f"state {st['state']}, wanted {want}")


@pytest.mark.quiet
@pytest.mark.parametrize("argv,sig", [
    (["send", "--reference", "sine:freq=0.2,min=10,max=50", "--duration", "300"],
     signal.SIGINT),
    (["send", "--reference", "sine:freq=0.2,min=10,max=50", "--duration", "300"],
     signal.SIGTERM),
    (["experiment", "--references", "sine_0.1hz", "--methods", "pd", "--duration", "300"],
     signal.SIGINT),
])
def test_interrupting_a_driving_command_stops_the_device(tmp_path, argv, sig):
    with _running_edge(tmp_path) as (client, _session, port, _edge):
        host = subprocess.Popen([sys.executable, "-m", "prc_control.host.cli", *argv, "--connect",
                                 f"tcp/127.0.0.1:{port}", "--device", "t1"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                cwd=ROOT)
        try:
            running = _wait_state(client, {"RUNNING"})
            time.sleep(0.3)
            host.send_signal(sig)
            out, err = host.communicate(timeout=30)
        finally:
            if host.poll() is None:
                host.kill()
        after = client.command("status")
    assert host.returncode == 130, err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if "stopped" in ln]
    assert len(lines) == 1 and "t1 stopped (ARMED, outputs vented)" in lines[0], err
    # Stopped by the command: not at the reference's end, not by a fault.
    assert after["state"] == "ARMED" and after["fault"] == "NONE"
    assert after["completed_runs"] == running["completed_runs"]


def test_a_reference_beyond_the_device_limits_is_refused_before_anything_is_sent(tmp_path):
    from tests.conftest import run_cli

    with _running_edge(tmp_path) as (client, _session, port, _edge):
        before = client.command("status")
        proc = run_cli("prc-host", "send", "--reference", "step:at=0.5,low=10,high=100",
                       "--duration", "2", "--connect", f"tcp/127.0.0.1:{port}", "--device",
                       "t1", check=False)
        after = client.command("status")
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert "reference sample 100 is 100 deg, above angle_max_deg 90 of t1" in proc.stderr
    assert "nothing was sent" in proc.stderr
    assert after["state"] == "VENTED" and after["references_accepted"] == \
        before["references_accepted"] and after["rejections"] == before["rejections"]


def test_a_reported_fault_names_the_rejections_that_grew():
    from prc_control.host.net.motion import grown_rejections

    before = {"rejections": {"range": 1, "buffer": 0, "type": 2}}
    now = {"rejections": {"range": 5, "buffer": 0, "type": 2, "internal": 1}}
    assert grown_rejections(before, now) == " (rejections since the start: internal +1, " \
                                            "range +4)"
    assert grown_rejections(now, now) == ""


@pytest.mark.quiet
@pytest.mark.parametrize("sig,want", [(signal.SIGINT, ("ARMED", "NONE", 130)),
                                      (signal.SIGKILL, ("FAULT", "DRIVER_LOST", -9))])
def test_prc_host_start_drives_what_it_starts(tmp_path, sig, want):
    import numpy as np

    with _running_edge(tmp_path) as (client, _session, port, _edge):
        client.command("arm")
        client.send_reference(0, np.full(8000, 30.0), end=8000)  # 4 s of wall time
        host = subprocess.Popen([sys.executable, "-m", "prc_control.host.cli", "start", "t1",
                                 "--connect", f"tcp/127.0.0.1:{port}"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                cwd=ROOT)
        try:
            _wait_state(client, {"RUNNING"})
            time.sleep(0.3)
            host.send_signal(sig)
            _, err = host.communicate(timeout=30)
            after = _wait_state(client, {"ARMED", "FAULT"}, 10.0)
        finally:
            if host.poll() is None:
                host.kill()
    assert (after["state"], after["fault"], host.returncode) == want, err
    assert "Traceback" not in err
    assert after["completed_runs"] == 0  # stopped, not run to its end
