"""The host tools on several channels of one edge: real ``prc-edge run --channels N``
processes, the real ``prc-host`` commands, zenoh on loopback (issue 28; the edge's side,
and a host stopped or killed, are in tests/test_channels_network.py)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from prc_control.host.net.common import by_channel
from prc_control.host.net.experiment import TelemetryCollector
from tests.conftest import run_cli
from tests.test_network import EDGE_CONFIG

# Real edge processes on their real-time schedule (time_scale 10), as tests/test_network.py.
pytestmark = pytest.mark.quiet


@pytest.fixture
def gripper(tmp_path):
    """A simulated edge of three channels; yields (client, session, port)."""
    from prc_control.host.net.client import EdgeClient, open_session
    from prc_control.shared.endpoints import free_port
    from tests.edges import running_edge

    port = free_port()
    cfg = tmp_path / "edge.toml"
    cfg.write_text(EDGE_CONFIG.format(name="g1", port=port, time_scale=10.0, timeout=0.5))
    with running_edge(cfg, "--channels", "3") as edge:
        edge.wait_ready(60)  # a session opened before READY waits for zenoh's retry
        session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        try:
            client = EdgeClient(session, "g1")
            assert client.wait_alive(60), "edge did not come up"
            yield client, session, port
        finally:
            session.close()


def _send(port: int, *args: str, check: bool = True):
    return run_cli("prc-host", "send", "--connect", f"tcp/127.0.0.1:{port}", "--device", "g1",
                   *args, check=check)


def _running_rows(tel: TelemetryCollector) -> dict[int, np.ndarray]:
    time.sleep(0.5)  # the last batches arrive
    rows = tel.take()
    f = tel.fields
    return by_channel(rows[rows[:, f.index("state")] == 2], f)


def test_send_gives_each_channel_its_own_reference(gripper, tmp_path):
    client, session, port = gripper
    names = [c["name"] for c in client.command("status")["channels"]]
    assert len(names) == 3
    csv = tmp_path / "grip.csv"
    n = 600  # 3 s
    csv.write_text(f"{names[2]},{names[0]}\n" + "".join(f"{30 + k / n},{12 + k / n}\n"
                                                         for k in range(n)))
    tel = TelemetryCollector(session, client.keys.telemetry)
    time.sleep(0.5)  # the subscription reaches the edge
    proc = _send(port, "--reference", f"csv:{csv}", "--channel",
                 f"{names[1]}=step:at=0,low=20,high=20,duration=3")
    rows = _running_rows(tel)
    tel.close()
    assert f"sent {n} samples to g1 (to each of {', '.join(names)})" in proc.stdout
    col, at = tel.fields.index("ref_deg"), tel.fields.index("ref_index")
    # the row of step k carries ref_index k + 1; rows at 0 are cycles before the first step
    ref = {i: r[r[:, at] >= 1, col] for i, r in rows.items()}
    assert sorted(ref) == [0, 1, 2] and all(len(r) >= n - 5 for r in ref.values())
    assert 12.0 <= ref[0].min() and ref[0].max() < 13.0  # its CSV column
    assert np.all(ref[1] == 20.0)                          # its --channel spec
    assert 30.0 <= ref[2].min() and ref[2].max() < 31.0


def test_a_channel_the_edge_lacks_is_refused_before_anything_moves(gripper):
    client, _, port = gripper
    names = [c["name"] for c in client.command("status")["channels"]]
    bad = _send(port, "--channel", "thumb=sine:freq=0.2,min=10,max=50", check=False)
    assert bad.returncode != 0
    assert f"the edge has no channel 'thumb' (its channels: {', '.join(names)})" in bad.stderr
    short = _send(port, "--channel", f"{names[0]}=sine:freq=0.2,min=10,max=50", check=False)
    assert short.returncode != 0 and f"no reference for channel(s) {names[1]}, {names[2]}" \
        in short.stderr
    st = client.command("status")
    assert st["state"] == "VENTED" and st["references_accepted"] == 0


def test_three_fingers_track_within_5_percent_of_one_channel_each(tmp_path):
    """Issue 28's target with the fewest steps that check it: the three-finger gripper of
    deploy/gripper.toml (one group; finger3 with its own gain), 12 s runs (the RMSE over
    their last 2 s), one method, plants without sensor noise (so the comparison is of the
    channels, not of noise realizations, which depend on the start-up's wall time);
    ``prc-host bench channels --config deploy/gripper.toml`` prints the full figure."""
    from prc_control.host.bench.channels import TARGET, compare, noise_free_profile
    from tests.conftest import ROOT

    profile = noise_free_profile(tmp_path / "noise-free.toml")
    result = compare(3, "sine:freq=0.5,min=15,max=45,duration=12", "sine_0.5hz", "prc",
                     12.0, time_scale=10.0, profile=profile,
                     config=str(ROOT / "deploy" / "gripper.toml"))
    rows = result["rows"]
    assert sorted({r["driver"] for r in rows}) == ["experiment", "send"] and len(rows) == 6
    assert [r["channel"] for r in rows[::2]] == ["finger1", "finger2", "finger3"]
    assert len({r["seed"] for r in rows}) == 3  # three plants
    finger3 = [r["rmse_channels"] for r in rows if r["channel"] == "finger3"]
    assert finger3 != [r["rmse_channels"] for r in rows if r["channel"] == "finger1"]
    for r in rows:
        assert 0.0 < r["rmse_one_channel"] < 20.0 and np.isfinite(r["rmse_channels"]), r
        assert abs(r["ratio"] - 1.0) <= TARGET, r


def test_the_live_view_has_a_telemetry_topic_and_gains_per_channel(gripper):
    import json
    import signal

    from prc_control.shared.endpoints import free_port
    from tests.test_foxglove import Client, _start_view

    client, _, port = gripper
    names = [c["name"] for c in client.command("status")["channels"]]
    ws_port = free_port()
    view = _start_view(port, ws_port)
    try:
        fx = Client(ws_port)
        fx.pump(lambda: all(f"/g1/{n}/telemetry" in fx.channels for n in names))
        assert "/g1/telemetry" not in fx.channels  # no topic mixing the channels' rows
        tel = fx.channels[f"/g1/{names[1]}/telemetry"]
        fx.ws.send(json.dumps({"op": "subscribe",
                               "subscriptions": [{"id": 3, "channelId": tel["id"]}]}))
        fx.pump(lambda: len(fx.data) >= 10)
        assert {m["channel"] for _s, m in fx.data} == {1.0}
        assert {m["channel_name"] for _s, m in fx.data} == {names[1]}
        fx.ws.send(json.dumps({"op": "setParameters", "id": "g",
                               "parameters": [{"name": f"/g1/{names[1]}/kp", "value": 0.25}]}))
        fx.pump(lambda: fx.params.get(f"/g1/{names[1]}/kp") == 0.25)
        kp = {c["name"]: c["kp"] for c in client.command("status")["channels"]}
        assert kp[names[1]] == 0.25 and kp[names[0]] != 0.25 and kp[names[2]] != 0.25
        fx.ws.close()
    finally:
        view.send_signal(signal.SIGTERM)
        _, err = view.communicate(timeout=30)
    assert view.returncode == 0, err


def test_experiment_reports_and_draws_every_channel(gripper, tmp_path):
    import json

    client, _, port = gripper
    names = [c["name"] for c in client.command("status")["channels"]]
    out = tmp_path / "res"
    proc = run_cli("prc-host", "experiment", "--connect", f"tcp/127.0.0.1:{port}", "--device",
                   "g1", "--references", "sine_0.5hz", "--methods", "prc", "--duration",
                   "11", "--json", str(out / "e.json"), "--out", str(out))
    doc = json.loads((out / "e.json").read_text())
    cell = doc["references"]["sine_0.5hz"]["prc"]
    assert doc["channels"] == names and list(cell["channels"]) == names
    per = [cell["channels"][n]["rmse"] for n in names]
    assert cell["rmse_seeds"] == per and cell["rmse_mean"] == pytest.approx(np.mean(per))
    table = [line.split() for line in proc.stdout.splitlines()]
    assert ["sine_0.5hz", "prc", *(f"{r:.3f}" for r in per)] in table
    traces = [(out / n / "network_sine_0.5hz.csv").read_text() for n in names]
    assert all((out / n / "network_sine_0.5hz.png").read_bytes()[:4] == b"\x89PNG"
               for n in names)
    assert len(set(traces)) == 3  # each channel's own angle


def test_a_reference_past_one_channels_own_limit_is_refused_naming_it(tmp_path):
    from prc_control.host.net.client import EdgeClient, open_session
    from prc_control.shared.endpoints import free_port
    from tests.edges import running_edge

    port = free_port()
    cfg = tmp_path / "edge.toml"
    cfg.write_text(EDGE_CONFIG.format(name="g2", port=port, time_scale=10.0, timeout=0.5)
                   + "[channels.a]\n[channels.b]\n[channels.b.supervisor]\n"
                     "angle_max_deg = 30.0\n")
    with running_edge(cfg) as edge:
        edge.wait_ready(60)
        session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        try:
            client = EdgeClient(session, "g2")
            assert client.wait_alive(60), "edge did not come up"
            args = ("--connect", f"tcp/127.0.0.1:{port}", "--device", "g2")
            bad = run_cli("prc-host", "send", *args, "--reference",
                          "sine:freq=0.2,min=10,max=50,duration=2", check=False)
            assert bad.returncode != 0
            assert "above angle_max_deg 30 of g2 channel b" in bad.stderr
            assert "nothing was sent" in bad.stderr
            # Well within b's limit: a fresh controller's tracking overshoots a sine's peak
            # (30.57 deg on a peak at 30, 30.09 on a peak at 25 under CI load, where
            # skipped periods step the plant further), and the edge rightly faults then.
            ok = run_cli("prc-host", "send", *args, "--channel",
                         "a=sine:freq=0.2,min=10,max=50,duration=2", "--channel",
                         "b=sine:freq=0.2,min=5,max=15,duration=2")
            assert "sent 400 samples to g2 (to each of a, b)" in ok.stdout
        finally:
            session.close()
