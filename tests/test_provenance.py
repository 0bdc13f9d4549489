"""Every result file the host writes says where it came from: the device's configuration
as its edge reports it, method, gains, versions, time, host and device names."""

from __future__ import annotations

import json

from mcap.reader import make_reader

from prc_control.shared.version import version
from tests.conftest import run_cli
from tests.test_network import _running_edge


def test_an_experiment_json_carries_the_device_configuration_and_versions(tmp_path):
    with _running_edge(tmp_path) as (client, _session, port, _edge):
        out = tmp_path / "exp.json"
        config = client.command("get_config")["config"]  # as the experiment finds it
        run_cli("prc-host", "experiment", "--references", "sine_0.1hz", "--methods", "pd",
                "--duration", "12", "--kp", "0.02", "--json", str(out), "--connect",
                f"tcp/127.0.0.1:{port}", "--device", "t1", timeout=300)
    origin = json.loads(out.read_text())["provenance"]
    assert origin["config"] == config and origin["device"] == "t1"
    assert origin["edge_version"] == origin["host_version"] == version()
    assert origin["kp"] == 0.02 and origin["kd"] == config["controller"]["kd"]
    assert origin["time_utc"].startswith("20") and origin["host"]


def test_a_recording_carries_each_device_provenance_as_metadata(tmp_path):
    with _running_edge(tmp_path) as (client, _session, port, _edge):
        path = tmp_path / "run.mcap"
        run_cli("prc-host", "record", "--out", str(path), "--seconds", "1.5", "--device",
                "t1", "--connect", f"tcp/127.0.0.1:{port}", timeout=120)
        config = client.command("get_config")["config"]
    with open(path, "rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    dev = meta["prc-device-t1"]
    assert json.loads(dev["config"]) == config
    assert dev["edge_version"] == version() and dev["method"] == "prc" and "kp" in dev
