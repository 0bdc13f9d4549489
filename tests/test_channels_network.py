"""An edge of three channels as a real process over zenoh: the channel fields of the
protocol, ``prc-host devices``' line per channel, and a host that dies, freezes (SIGSTOP:
as a cut network, zenoh ends its session after the lease) or is interrupted stopping
every channel."""

from __future__ import annotations

import contextlib
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh

from prc_control.host.net.cli import free_port
from prc_control.host.net.client import CommandFailed, EdgeClient, open_session
from prc_control.shared import protocol as P
from tests.conftest import ROOT, run_cli
from tests.edges import running_edge

# No figure here is timed (each wait is a bounded poll for a state or a count), and the
# edges run without overrun faults: these tests share the machine (make test's parallel part).
CONFIG = """
[device]
name = "hand"
[loop]
realtime = false
max_consecutive_overruns = 0  # a loaded test machine must not fault the edge
[hardware.sim]
time_scale = {time_scale}
[zenoh]
listen = ["tcp/127.0.0.1:{port}"]
[channels.finger1]
group = "hand"
[channels.finger2]
group = "hand"
[channels.finger3]
group = "hand"
"""
NAMES = ["finger1", "finger2", "finger3"]


@contextlib.contextmanager
def gripper(tmp_path, time_scale: float = 10.0, extra: str = ""):
    port = free_port()
    cfg = tmp_path / "edge.toml"
    cfg.write_text(CONFIG.format(port=port, time_scale=time_scale) + extra)
    with running_edge(cfg) as proc:
        proc.wait_ready(60.0)  # a session opened before READY waits for zenoh's retry
        session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        try:
            client = EdgeClient(session, "hand")
            assert client.wait_alive(60.0), "edge did not come up"
            yield client, session, port, proc
        finally:
            session.close()


def _wait(cond, timeout_s: float = 10.0):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        value = cond()
        if value:
            return value
        time.sleep(0.02)
    return cond()


def test_channel_fields_of_the_protocol(tmp_path):
    with gripper(tmp_path) as (client, session, _port, _proc):
        st = client.command("status")
        assert [c["name"] for c in st["channels"]] == NAMES
        assert [c["index"] for c in st["channels"]] == [0, 1, 2]
        assert {c["group"] for c in st["channels"]} == {"hand"}
        client.command("arm")
        pub = session.declare_publisher(client.keys.reference)
        pub.put(P.encode_reference(0, np.full(300, 20.0)))               # every channel
        pub.put(P.encode_reference(300, np.full(200, 20.0), channel="finger2"))
        pub.put(P.encode_reference(0, np.full(10, 20.0), channel="finger9"))

        def levels():
            chans = client.command("status")["channels"]
            got = [c["buffer_level"] for c in chans]
            return got if got == [300, 500, 300] else None
        assert _wait(levels), client.command("status")["channels"]
        st = _wait(lambda: (s := client.command("status"))["rejections"]["range"] >= 1 and s)
        assert st["rejections"]["range"] == 1
        st = client.command("set_gains", kp=0.03, channel="finger2")
        assert [c["kp"] for c in st["channels"]] == [0.01, 0.03, 0.01]
        st = client.command("set_gains", kd=0.002)  # no channel: every channel
        assert [c["kd"] for c in st["channels"]] == [0.002] * 3
        with pytest.raises(CommandFailed, match="set_gains: channel 'finger9': this edge "
                                                "has finger1, finger2, finger3"):
            client.command("set_gains", kp=0.02, channel="finger9")
        st = client.command("start")
        assert st["state"] == "RUNNING"
        assert {c["state"] for c in st["channels"]} == {"RUNNING"}
        assert client.command("stop")["state"] == "ARMED"
        assert {c["state"] for c in client.command("status")["channels"]} == {"ARMED"}
        listing = run_cli("prc-host", "devices", "--connect", f"tcp/127.0.0.1:{_port}",
                          "--timeout", "3").stdout.splitlines()
        mine = [line.split() for line in listing if line.lstrip().startswith("hand/")]
        assert [w[0] for w in mine] == [f"hand/{n}" for n in NAMES], listing
        assert all(w[1] == "ARMED" for w in mine), listing
        assert any(line.startswith("hand ") for line in listing), listing  # the edge's own


def test_set_config_get_config_and_learned_name_a_channel_or_act_on_all(tmp_path):
    state = tmp_path / "state"
    state.mkdir()
    with gripper(tmp_path, extra=f'[learning]\nstate_dir = "{state}"\n') as (client, *_):
        st = client.command("set_config", changes={"controller": {"kp": 0.02}},
                            channel="finger2")
        assert list(st["channels"]) == ["finger2"]
        assert st["channels"]["finger2"]["controller"]["kp"] == 0.02
        assert [c["kp"] for c in client.command("status")["channels"]] == [0.01, 0.02, 0.01]
        st = client.command("set_config", changes={"supervisor": {"angle_max_deg": 60.0}})
        assert list(st["channels"]) == NAMES  # no channel: every channel
        assert all(c["supervisor"]["angle_max_deg"] == 60.0 for c in st["channels"].values())
        got = client.command("get_config", channel="finger2")["config"]
        assert got["controller"]["kp"] == 0.02 and got["supervisor"]["angle_max_deg"] == 60.0
        assert client.command("get_config", channel="finger1")["config"]["controller"][
            "kp"] == 0.01
        with pytest.raises(CommandFailed, match="set_config: channel finger1: controller.kp"):
            client.command("set_config", changes={"controller": {"kp": -1.0}})
        assert [c["kp"] for c in client.command("status")["channels"]] == [0.01, 0.02, 0.01]
        with pytest.raises(CommandFailed, match="channel 'finger9': this edge has"):
            client.command("get_config", channel="finger9")
        client.command("arm")
        with pytest.raises(CommandFailed, match="supervisor's safety values change only "
                                                "while VENTED"):
            client.command("set_config", changes={"supervisor": {"angle_max_deg": 50.0}},
                           channel="finger3")
        with pytest.raises(CommandFailed, match="learned save: this edge has 3 channels"):
            client.command("learned", action="save")
        saved = client.command("learned", timeout_s=30.0, action="save", channel="finger2")
        assert saved["saved"].endswith(".prcstate") and "hand-finger2-" in saved["saved"], saved
        listing = client.command("learned", action="list")
        assert sorted(listing["channels"]) == NAMES
        assert len(listing["channels"]["finger2"]["states"]) == 1
        assert listing["channels"]["finger1"]["states"] == []
        one = client.command("learned", action="list", channel="finger2")
        assert one["current"].startswith("hand-finger2") and len(one["states"]) == 1
        client.command("disarm")
        removed = client.command("learned", action="clear")["removed"]
        assert len(removed) == 1 and "hand-finger2" in removed[0]


def _send(port: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "prc_control.host.cli", "send",
                             "--reference", "sine:freq=0.2,min=10,max=40", "--duration",
                             "600", "--connect", f"tcp/127.0.0.1:{port}", "--device", "hand"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)


@pytest.mark.parametrize("sig,state,fault", [(signal.SIGKILL, "FAULT", "DRIVER_LOST"),
                                             (signal.SIGSTOP, "FAULT", "DRIVER_LOST"),
                                             (signal.SIGINT, "ARMED", "NONE")])
def test_a_host_killed_or_interrupted_stops_every_channel(tmp_path, sig, state, fault):
    with gripper(tmp_path, time_scale=1.0) as (client, session, port, _proc):
        rows: list = []

        def on_telemetry(sample: zenoh.Sample) -> None:
            _, fields, batch = P.decode_telemetry(sample.payload.to_bytes())
            i_c, i_s, i_p = (fields.index(n) for n in ("channel", "state", "p_in_cmd_kpa"))
            rows.extend((int(r[i_c]), r[i_s], r[i_p]) for r in batch)

        sub = session.declare_subscriber(client.keys.telemetry, on_telemetry)
        host = _send(port)
        try:
            assert _wait(lambda: client.command("status")["state"] == "RUNNING", 60.0)
            assert _wait(lambda: client.command("status")["ref_index"] > 200, 30.0)
            host.send_signal(sig)
            st = _wait(lambda: (s := client.command("status"))["state"] != "RUNNING" and s,
                       15.0)
            end = len(rows)
            _wait(lambda: len(rows) > end + 30, 5.0)  # the batches after the stop arrive
        finally:
            host.kill()
            host.wait()
            sub.undeclare()
    assert st and st["state"] == state and st["fault"] == fault, st
    assert [c["state"] for c in st["channels"]] == [state] * 3
    if fault != "NONE":
        assert all(c["fault"] == fault for c in st["channels"])
    last = {}
    for ch, s, p_in in rows:
        last[ch] = (s, p_in)
    assert sorted(last) == [0, 1, 2]  # telemetry rows of every channel
    assert all(s != 2 and p_in == 0.0 for s, p_in in last.values()), last  # all vented


def test_a_fault_on_finger2_vents_the_hand_and_its_event_names_finger2(tmp_path):
    port = free_port()
    cfg = tmp_path / "edge.toml"
    # The fault comes 20 s of plant time after the edge starts: well after the run started.
    cfg.write_text(CONFIG.format(port=port, time_scale=2.0)
                   + '[channels.finger2.sim]\nfaults = ["angle_high@20.0"]\n')
    events: list = []
    with running_edge(cfg) as proc:
        proc.wait_ready(60.0)  # a session opened before READY waits for zenoh's retry
        session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        try:
            client = EdgeClient(session, "hand")
            assert client.wait_alive(60.0), "edge did not come up"
            sub = session.declare_subscriber(
                client.keys.events, lambda s: events.append(P.decode_event(s.payload.to_bytes())))
            client.command("arm")
            pub = session.declare_publisher(client.keys.reference)
            pub.put(P.encode_reference(0, np.full(8000, 20.0)))
            assert client.command("start")["state"] == "RUNNING"
            st = _wait(lambda: (s := client.command("status"))["state"] == "FAULT" and s, 60.0)
            faults = _wait(lambda: [e for e in events if e["kind"] == "fault"], 5.0)
            sub.undeclare()
        finally:
            session.close()
    assert st and st["fault"] == "SENSOR_RANGE", st
    assert st["fault_detail"].startswith("channel finger2: bend angle"), st["fault_detail"]
    assert [c["state"] for c in st["channels"]] == ["FAULT"] * 3
    assert "channel finger2 faulted" in st["channels"][0]["fault_detail"]
    assert faults and faults[0]["channel"] == "finger2" and faults[0]["group"] == "hand"
