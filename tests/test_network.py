"""Edge and host as real processes over zenoh on loopback."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time

import numpy as np
import pytest

from prc_control.host.net.cli import free_port
from prc_control.host.net.client import CommandFailed, EdgeClient, open_session
from prc_control.host.net.experiment import TelemetryCollector
from tests.conftest import ROOT, run_cli
from tests.edges import running_edge

# Real edge processes on their real-time schedule (time_scale 10): under a second xdist
# worker's load their deadlines and the tests' waits did not hold, so the tests that
# stream or time a run are marked quiet (make test: quiet part). The state machine, the
# bad queries and the cost benchmark on command (it asserts the table's rows, not their
# figures) wait for nothing timed: they run in the parallel part.

EDGE_CONFIG = """
[device]
name = "{name}"
[loop]
realtime = false
max_consecutive_overruns = 0  # a loaded test machine must not fault the edge
[supervisor]
reference_timeout_s = {timeout}
[hardware.sim]
time_scale = {time_scale}
[zenoh]
listen = ["tcp/127.0.0.1:{port}"]
"""


@contextlib.contextmanager
def _running_edge(tmp_path, name: str = "t1", env: dict | None = None,
                  wait_s: float = 60.0):
    """A simulated edge process, stopped whatever happens; yields (client, session, port,
    process)."""
    port = free_port()
    cfg = tmp_path / "edge.toml"
    cfg.write_text(EDGE_CONFIG.format(name=name, port=port, time_scale=10.0, timeout=0.5))
    with running_edge(cfg, env=env) as proc:
        proc.wait_ready(wait_s)  # a session opened before READY waits for zenoh's retry
        session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        try:
            client = EdgeClient(session, name)
            assert client.wait_alive(wait_s), "edge did not come up"
            yield client, session, port, proc
        finally:
            session.close()


@pytest.fixture
def edge(tmp_path):
    """A simulated edge process; yields (client, session, port, process)."""
    with _running_edge(tmp_path) as running:
        yield running


def test_state_machine_over_commands_with_specific_errors(edge):
    client, *_ = edge
    assert client.command("status")["state"] == "VENTED"
    with pytest.raises(CommandFailed, match="start: needs state ARMED, state is VENTED"):
        client.command("start")
    assert client.command("arm")["state"] == "ARMED"
    with pytest.raises(CommandFailed, match="reset: no fault latched"):
        client.command("reset")
    with pytest.raises(CommandFailed, match="section.s. hardware cannot change"):
        client.command("set_config", changes={"hardware": {"backend": "iio"}})
    with pytest.raises(CommandFailed, match="controller.kp: -1.0 is out of range"):
        client.command("set_config", changes={"controller": {"kp": -1.0}})
    cfg = client.command("set_config", changes={"controller": {"kp": 0.02}})["config"]
    assert cfg["controller"]["kp"] == 0.02
    assert client.command("get_config")["config"]["controller"]["kp"] == 0.02
    assert client.command("disarm")["state"] == "VENTED"


@pytest.mark.quiet
def test_streamed_run_tracks_with_gapless_telemetry(edge):
    client, session, *_ = edge
    tel = TelemetryCollector(session, client.keys.telemetry)
    ref = 30.0 - 20.0 * np.cos(2 * np.pi * 0.2 * np.arange(3000) * 0.005)
    client.command("arm")
    client.send_reference(0, ref[:500], end=ref.shape[0])
    client.command("start")
    client.stream(ref, chunk=250, ahead=1000, on_progress=lambda *a: tel.drain())
    time.sleep(0.5)
    rows = tel.take()
    tel.close()
    assert tel.lost == 0
    assert np.all(np.diff(rows[:, 0]) == 1), "telemetry rows are not consecutive cycles"
    f = {n: i for i, n in enumerate(tel.fields)}
    run = rows[(rows[:, f["state"]] == 2) & (rows[:, f["ref_index"]] > 2000)]
    assert len(run) > 900
    rmse = np.sqrt(np.mean((run[:, f["angle_deg"]] - run[:, f["ref_deg"]]) ** 2))
    assert rmse < 3.0
    np.testing.assert_allclose(run[:, f["ref_deg"]], ref[run[:, f["ref_index"]].astype(int) - 1])
    assert client.command("status")["state"] == "ARMED"  # the reference ended: vented


@pytest.mark.quiet
def test_underrun_faults_then_reset_is_needed(edge):
    client, *_ = edge
    client.command("arm")
    client.send_reference(0, np.full(300, 20.0))  # open-ended, then nothing more
    client.command("start")
    deadline = time.monotonic() + 10
    st = client.command("status")
    while st["state"] != "FAULT" and time.monotonic() < deadline:
        time.sleep(0.05)
        st = client.command("status")
    assert st["fault"] == "REFERENCE_UNDERRUN"
    with pytest.raises(CommandFailed, match="needs state VENTED, state is FAULT"):
        client.command("arm")
    assert client.command("reset")["state"] == "VENTED"


@pytest.mark.quiet
def test_method_switch_while_running_is_bumpless(edge):
    client, session, *_ = edge
    tel = TelemetryCollector(session, client.keys.telemetry)
    ref = np.full(4000, 30.0)
    client.command("arm")
    client.send_reference(0, ref[:2000], end=4000)
    client.command("start")
    # 1200 running steps of this run's own telemetry, past the start's transient, however
    # loaded the machine (a fixed sleep switched inside the transient when another
    # worker's load slowed the edge, and the transient's own steps broke the bound below).
    end = time.monotonic() + 120
    running_before = 0
    while time.monotonic() < end:
        tel.drain()
        if tel.chunks:
            state = np.concatenate(tel.chunks)[:, list(tel.fields).index("state")]
            running_before = int(np.count_nonzero(state == 2))
            if running_before >= 1200:
                break
        time.sleep(0.02)
    assert running_before >= 1200, "the run did not reach 1200 steps"
    client.command("set_method", method="linear", kp=0.01, kd=0.0001)
    client.command("set_gains", kp=0.015)
    client.stream(ref, chunk=250, ahead=1500, on_progress=lambda *a: tel.drain())
    rows = tel.take()
    tel.close()
    f = {n: i for i, n in enumerate(tel.fields)}
    run = rows[rows[:, f["state"]] == 2]
    du = np.abs(np.diff(run[:, f["command_kpa"]]))
    # Steady 30 deg: the command moves by a few kPa per step at most, switch and the new
    # method's learning included. Measured from 200 steps before the switch: the first
    # method's own start transient (its guard letting the feed-forward go, at a step that
    # depends on when the run started) is not what this test is about.
    assert du[running_before - 200:].max() < 10.0
    assert client.command("status")["kp"] == 0.015


def test_bad_queries_get_specific_errors_and_are_counted(edge):
    client, session, *_ = edge
    key = client.keys.command
    for payload, cause in ((b"\xc1garbage", "malformed"),
                           (b"\x81\xa1v\x02", "schema_version"),
                           (b"\x82\xa1v\x01\xa3cmd\xa4jump", "unknown_command")):
        replies = list(session.get(key, payload=payload, timeout=5.0))
        assert len(replies) == 1
        import msgpack

        msg = msgpack.unpackb(replies[0].ok.payload.to_bytes())
        assert msg["ok"] is False and msg["cause"] == cause, msg
    counts = client.command("status")["rejections"]
    assert counts["malformed"] == 1 and counts["schema_version"] == 1
    assert counts["unknown_command"] == 1


@pytest.mark.quiet
def test_experiment_command_against_a_running_edge(edge, tmp_path):
    _, _, port, _ = edge
    out = tmp_path / "net.json"
    proc = run_cli("prc-host", "experiment", "--connect", f"tcp/127.0.0.1:{port}", "--device",
                   "t1", "--references", "sine_0.2hz", "--methods", "linear,prc",
                   "--duration", "15", "--json", str(out))
    doc = json.loads(out.read_text())
    # sine_0.2hz, 15 s: prc 1.18-1.30 against linear 2.62-3.00 over 40 seeds in simulation
    # (sine_0.5hz's margin at 15 s is 1.8 standard deviations: that test failed 1 in ~20).
    r = doc["references"]["sine_0.2hz"]
    assert r["prc"]["rmse_mean"] < r["linear"]["rmse_mean"]
    assert doc["telemetry_lost"] == 0 and "prc_vs_linear_reduction" in doc
    assert "paper Table I" in proc.stdout


@pytest.mark.quiet
def test_send_streams_a_reference(edge):
    _, _, port, _ = edge
    proc = run_cli("prc-host", "send", "--connect", f"tcp/127.0.0.1:{port}", "--device", "t1",
                   "--reference", "step:at=2,low=10,high=30", "--duration", "8")
    assert "sent 1600 samples to t1" in proc.stdout
    bad = run_cli("prc-host", "send", "--reference", "square:freq=1", check=False)
    assert bad.returncode != 0 and "unknown kind 'square'; expected sine:" in bad.stderr


@pytest.mark.quiet
def test_fuzzed_payloads_are_rejected_by_cause_and_change_nothing(edge):
    from prc_control.host.bench import fuzz

    client, session, *_ = edge
    client.command("arm")
    tel = TelemetryCollector(session, client.keys.telemetry)
    before = client.command("status")
    result = fuzz.run(client, session, 3000, seed=1)
    end = time.monotonic() + 30  # the last payloads reach the edge's counters (bounded)
    after = client.command("status")
    while time.monotonic() < end and any(
            after["rejections"][cause] - before["rejections"][cause] < n
            for cause, n in result["expected_by_cause"].items()):
        time.sleep(0.05)
        after = client.command("status")
    rows = tel.take()
    tel.close()
    assert result["sent"] == 3000 < result["generated"]
    assert len(result["expected_by_cause"]) >= 6
    for cause, n in result["expected_by_cause"].items():
        assert after["rejections"][cause] - before["rejections"][cause] == n, cause
    assert result["replies"] == result["replies_with_expected_cause"] > 1000
    assert after["state"] == "ARMED" and after["references_accepted"] == 0
    assert after["buffer_highest"] == -1
    f = {n: i for i, n in enumerate(tel.fields)}
    assert len(rows) > 100 and np.all(rows[:, f["command_kpa"]] == 0.0)


@pytest.mark.quiet
def test_killed_host_mid_run_makes_the_edge_vent(edge):
    client, _, port, _ = edge
    sender = subprocess.Popen([sys.executable, "-m", "prc_control.host.cli", "send", "--connect",
                               f"tcp/127.0.0.1:{port}", "--device", "t1", "--reference",
                               "sine:freq=0.2,min=10,max=50", "--duration", "120"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
    deadline = time.monotonic() + 30
    while client.command("status")["state"] != "RUNNING" and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    sender.kill()
    sender.wait()
    t_kill = time.monotonic()
    st = client.command("status")
    while st["state"] == "RUNNING" and time.monotonic() < t_kill + 20:
        time.sleep(0.02)
        st = client.command("status")
    assert st["fault"] == "DRIVER_LOST"  # the driver token ended, not the samples


def test_edge_runs_the_cost_benchmark_on_command_while_controlling(edge):
    _, _, port, _ = edge
    proc = run_cli("prc-host", "bench", "cost", "--connect", f"tcp/127.0.0.1:{port}",
                   "--device", "t1", timeout=600)
    lines = [ln.split() for ln in proc.stdout.splitlines()[1:] if ln.strip()]
    methods = {ln[0] for ln in lines}
    assert {"prc", "esn", "linear", "pd"} <= methods
    assert all(float(ln[2]) > 0 and float(ln[3]) > 0 for ln in lines)
