"""A driving host that vanishes stops the device within its lease, however many samples are
buffered: SIGKILL (the socket closes) and SIGSTOP (a frozen host, as a cut network: zenoh
ends its session after the lease)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from prc_control.shared import protocol as P
from prc_control.shared.zenoh_config import HOST_LEASE_MS
from tests.conftest import ROOT
from tests.test_network import _running_edge

# Real edge processes on their real-time schedule (time_scale 10): under a second xdist
# worker's load their deadlines and the tests' waits did not hold (make test: quiet part).
pytestmark = pytest.mark.quiet


def _stopped_after(rows: list, t_signal: float) -> float:
    """Seconds from ``t_signal`` (CLOCK_MONOTONIC) to the first row not RUNNING."""
    for t_wall_s, state in rows:
        if t_wall_s >= t_signal and state != 2:
            return t_wall_s - t_signal
    raise AssertionError("the device never left RUNNING")


@pytest.mark.parametrize("sig,bound_s", [(signal.SIGKILL, 1.0),
                                         (signal.SIGSTOP, HOST_LEASE_MS / 1000 + 2.0)])
def test_a_vanished_driver_stops_the_device_with_driver_lost(tmp_path, sig, bound_s):
    with _running_edge(tmp_path) as (client, session, port, _edge):
        rows: list = []

        def on_telemetry(sample) -> None:
            _, fields, batch = P.decode_telemetry(sample.payload.to_bytes())
            i_t, i_s = fields.index("t_wall_s"), fields.index("state")
            rows.extend((r[i_t], r[i_s]) for r in batch)

        sub = session.declare_subscriber(client.keys.telemetry, on_telemetry)
        host = subprocess.Popen([sys.executable, "-m", "prc_control.host.cli", "send",
                                 "--reference",
                                 "sine:freq=0.2,min=10,max=50", "--duration", "600",
                                 "--connect", f"tcp/127.0.0.1:{port}", "--device", "t1"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
        try:
            end = time.monotonic() + 60
            while client.command("status")["state"] != "RUNNING" and time.monotonic() < end:
                time.sleep(0.02)
            buffered = client.command("status")["buffer_level"]
            while buffered <= 1000 and time.monotonic() < end:  # the host streams ahead
                time.sleep(0.02)
                buffered = client.command("status")["buffer_level"]
            t_signal = time.monotonic()
            host.send_signal(sig)
            while client.command("status")["state"] == "RUNNING" and \
                    time.monotonic() < t_signal + 15:
                time.sleep(0.02)
            end = time.monotonic() + 10  # the telemetry batch of the stop arrives (bounded)
            while not any(t >= t_signal and s != 2 for t, s in list(rows)) and \
                    time.monotonic() < end:
                time.sleep(0.02)
            st = client.command("status")
        finally:
            host.kill()
            host.wait()
            sub.undeclare()
    assert st["state"] == "FAULT" and st["fault"] == "DRIVER_LOST", st
    assert buffered > 1000  # seconds of motion were still buffered
    took_s = _stopped_after(rows, t_signal)
    assert took_s < bound_s, f"stopped {took_s:.3f} s after the signal"


def test_bench_stop_measures_each_way_from_the_telemetry():
    import json

    from tests.conftest import run_cli

    proc = run_cli("prc-host", "bench", "stop", "--tries", "1", "--ways", "sigint,sigkill",
                   timeout=300)
    ways = json.loads(proc.stdout)["ways"]
    assert ways["sigint"]["states"] == ["ARMED"] and ways["sigint"]["faults"] == ["NONE"]
    assert ways["sigkill"]["faults"] == ["DRIVER_LOST"]
    assert all(w["stopped"] == 1 and w["max_ms"] > 0 for w in ways.values())


def test_bench_stop_of_three_channels_times_the_last_one_and_sees_one_cycle():
    import json

    from tests.conftest import run_cli

    proc = run_cli("prc-host", "bench", "stop", "--tries", "1", "--ways", "sigkill",
                   "--channels", "3", timeout=300)
    doc = json.loads(proc.stdout)
    way = doc["ways"]["sigkill"]
    assert doc["channels"] == 3 and way["stopped"] == 1 and way["faults"] == ["DRIVER_LOST"]
    assert way["same_cycle"] == 1  # every channel left RUNNING in one cycle


def test_the_stop_time_is_the_last_channels_and_none_until_all_stopped():
    from prc_control.host.bench.stop import stop_time

    rows = [(0.9, 2, 0, 9), (1.0, 2, 0, 10), (1.0, 2, 1, 10), (1.005, 0, 0, 11),
            (1.005, 2, 1, 11), (1.010, 0, 1, 12)]
    assert stop_time(rows, 0.95, 2) == (pytest.approx(0.06), False)
    assert stop_time(rows[:5], 0.95, 2) == (None, False)  # channel 1 still runs
    same = [(1.0, 2, 0, 10), (1.0, 2, 1, 10), (1.005, 0, 0, 11), (1.005, 0, 1, 11)]
    assert stop_time(same, 0.95, 2) == (pytest.approx(0.055), True)
