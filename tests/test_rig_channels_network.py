"""``prc-edge run --config`` the three-finger gripper rig (deploy/rigs/gripper-rig.toml) on
the fakes, as a real process: one Contec board and three Bend Labs sensors shared by three
channels, each finger's loopback plant closing its own loop through the board. The fake
libcaio.so is built by the test."""

from __future__ import annotations

import time

import numpy as np
import pytest

from prc_control.edge.runtime.telemetry import read_record_file
from tests.conftest import run_cli
from tests.edges import running_edge
from tests.fakes.caio import FakeUnavailable, build_fake_caio, fake_gripper_rig

COMMON = """
[loop]
realtime = false
max_consecutive_overruns = 0  # a loaded test machine must not fault the edge
[hardware.sim]
time_scale = 10.0
[zenoh]
enabled = false
"""
REFERENCE = "sine:freq=0.5,min=10,max=35"  # far inside the fingers' 90 deg limit


@pytest.fixture
def gripper(tmp_path):
    try:
        lib = build_fake_caio(tmp_path)
    except FakeUnavailable as exc:
        pytest.skip(str(exc))
    return fake_gripper_rig(tmp_path, lib, COMMON)


@pytest.mark.quiet
def test_prc_edge_runs_the_gripper_rig_with_every_finger_tracking(gripper, tmp_path):
    record = tmp_path / "gripper.rec"
    proc = run_cli("prc-edge", "run", "--config", str(gripper), "--reference", REFERENCE,
                   "--seconds", "8", "--record", str(record), timeout=300)
    assert "3 channels" in proc.stderr and "outputs vented, hardware closed" in proc.stderr
    rows = read_record_file(record)
    angles = []
    for channel in range(3):
        mine = rows[rows["channel"] == channel]
        assert len(mine) >= 1500, (channel, len(mine))
        late = mine[mine["t_s"] >= 2.0]  # past the first second of learning
        rmse = float(np.sqrt(np.mean((late["angle_deg"] - late["ref_deg"]) ** 2)))
        assert rmse < 5.0, (channel, rmse)  # a finger not driven stays 10-35 deg off
        assert np.all(late["state"] == late["state"][0])  # ran on, no fault
        angles.append(late["angle_deg"][:500])
    assert not np.array_equal(angles[0], angles[1])  # each finger its own plant and noise


@pytest.mark.quiet
def test_ctrl_c_stops_every_finger_of_the_gripper_rig(gripper):
    with running_edge(gripper, "--reference", "sine:freq=0.1,min=10,max=30") as edge:
        deadline = time.monotonic() + 180.0
        while "ready in" not in edge.stderr_text() and time.monotonic() < deadline:
            if edge.poll() is not None:
                break
            time.sleep(0.2)
        assert "ready in" in edge.stderr_text(), edge.stderr_tail()
    assert edge.returncode == 0, edge.stderr_tail()
    text = edge.stderr_text()
    assert "stopped on SIGINT" in text and "outputs vented, hardware closed" in text


ZENOH = """
[loop]
realtime = false
max_consecutive_overruns = 0
[hardware.sim]
time_scale = 10.0
[zenoh]
listen = ["tcp/127.0.0.1:{port}"]
"""


@pytest.mark.quiet
def test_prc_host_send_drives_each_finger_of_the_rig_on_its_own_reference(tmp_path):
    from prc_control.host.net.client import EdgeClient, open_session
    from prc_control.host.net.common import by_channel
    from prc_control.host.net.experiment import TelemetryCollector
    from prc_control.shared.endpoints import free_port

    try:
        lib = build_fake_caio(tmp_path)
    except FakeUnavailable as exc:
        pytest.skip(str(exc))
    port = free_port()
    config = fake_gripper_rig(tmp_path, lib, ZENOH.format(port=port))
    centres = {"finger1": 15.0, "finger2": 25.0, "finger3": 35.0}
    specs = [f"--channel={name}=sine:freq=0.5,min={c - 5:g},max={c + 5:g},duration=6"
             for name, c in centres.items()]
    with running_edge(config) as proc:
        proc.wait_ready(60.0)  # a session opened before READY waits for zenoh's retry
        session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        try:
            client = EdgeClient(session, "gripper-rig")
            assert client.wait_alive(90.0), "edge did not come up"
            tel = TelemetryCollector(session, client.keys.telemetry)
            proc = run_cli("prc-host", "send", "--connect", f"tcp/127.0.0.1:{port}",
                           "--device", "gripper-rig", *specs)
            assert "sent 1200 samples to gripper-rig" in proc.stdout, proc.stdout
            chunks, deadline = [], time.monotonic() + 30.0
            while time.monotonic() < deadline:  # until the last steps' rows are in
                chunks.append(tel.take())
                rows = np.concatenate(chunks)
                f = tel.fields
                if f and np.sum(rows[:, f.index("ref_index")] >= 1150) >= 3:
                    break
                time.sleep(0.1)
            tel.close()
        finally:
            session.close()
    per = by_channel(rows[rows[:, f.index("state")] == 2], f)
    assert sorted(per) == [0, 1, 2]
    for index, centre in enumerate(centres.values()):
        mine = per[index]
        late = mine[mine[:, f.index("ref_index")] >= 800]  # the last 2 s: one period
        assert len(late) > 300, len(late)
        mean = float(np.mean(late[:, f.index("angle_deg")]))
        assert abs(mean - centre) < 3.0, (index, mean, centre)
