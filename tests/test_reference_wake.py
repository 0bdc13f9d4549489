"""The loop takes a reference chunk when it arrives, not after its next cycle (issue 5).

An edge at 10 Hz (100 ms periods) and a host that puts each chunk in the middle of a
period, right after it saw the previous cycle's telemetry. With ``wake_on_reference``
the chunk is in the buffer before the next cycle starts (the telemetry row of that cycle
already names it); with the plain sleep it is taken only after that cycle. Ordering, not
timing: the put comes ~50 ms before the next cycle either way.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from prc_control.edge.plants.profile import profile_for_rate
from prc_control.host.net.cli import free_port
from prc_control.host.net.client import EdgeClient, open_session
from prc_control.host.net.experiment import TelemetryCollector
from tests.edges import running_edge

CONFIG = """
[device]
name = "wake"
[loop]
rate_hz = 10.0
realtime = false
max_consecutive_overruns = 0
[supervisor]
reference_timeout_s = 30.0
[hardware.sim]
profile = "{profile}"
[zenoh]
listen = ["tcp/127.0.0.1:{port}"]
telemetry_batch = 1
wake_on_reference = {wake}
"""


def _next_row_after(tel: TelemetryCollector, t_s: float, f: dict, timeout_s: float = 5.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        tel.drain()
        rows = np.concatenate(tel.chunks) if tel.chunks else np.zeros((0, 1))
        later = rows[rows[:, f["t_wall_s"]] > t_s] if len(rows) else rows
        if len(later):
            return later[0]
        time.sleep(0.01)
    raise AssertionError("no telemetry row after the put")


# Whether a chunk lands before the next cycle is a race against the cycle: a quiet machine.
@pytest.mark.quiet
@pytest.mark.parametrize("wake", [True, False])
def test_a_chunk_is_buffered_before_the_next_cycle_only_when_waking(tmp_path, wake):
    port = free_port()
    cfg = tmp_path / "edge.toml"
    cfg.write_text(CONFIG.format(port=port, profile=profile_for_rate(10.0),
                                 wake=str(wake).lower()))
    with running_edge(cfg) as proc:
        proc.wait_ready(60)  # a session opened before READY waits for zenoh's retry
        session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        try:
            client = EdgeClient(session, "wake")
            assert client.wait_alive(60), "edge did not come up"
            tel = TelemetryCollector(session, client.keys.telemetry)
            client.command("arm")
            before = client.command("status")["early_drains"]
            f = _fields(tel)
            seen = []
            for start in (0, 100, 200):
                row = _next_row_after(tel, time.monotonic(), f)
                time.sleep(max(0.0, row[f["t_wall_s"]] + 0.05 - time.monotonic()))  # mid-period
                t_put = time.monotonic()
                client.send_reference(start, np.full(100, 30.0))
                nxt = _next_row_after(tel, t_put, f)
                seen.append(nxt[f["ref_rx_index"]] == start)
            drains = client.command("status")["early_drains"] - before
            tel.close()
        finally:
            session.close()
        proc.stop()
    assert proc.returncode == 0
    if wake:
        assert seen == [True, True, True] and drains >= 3
    else:
        assert seen == [False, False, False] and drains == 0


def _fields(tel: TelemetryCollector) -> dict:
    end = time.monotonic() + 10.0
    while not tel.fields and time.monotonic() < end:
        tel.drain()
        time.sleep(0.02)
    assert tel.fields, "no telemetry"
    return {n: i for i, n in enumerate(tel.fields)}
