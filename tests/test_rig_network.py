"""``prc-edge run --config`` the paper rig on the fakes, as a real process over zenoh on
loopback, runs the paper's Section 5 protocol (``prc-host experiment``, PRC+PD, the four
references) as ``prc-edge run`` on the simulated flow valves of the same plant does. The
fake libcaio.so is built by the test.

Two live edges do not see the same sensor noise: the plants draw noise every cycle, vented
ones too, and how many vented cycles pass between two runs depends on the wall clock.
For the same noise the rig is within 0.5 % of the simulated valves on all four references
(``tests/test_rig.py``, in process). Live, the three slower references are held to
10 %; one run of sine_0.5hz spreads far more than 10 % over noise realisations (seeds 0-3
in process: 0.89-1.33 deg), so live it is only held below 1.5 times the simulated valves'
(a broken rig tracks it several times worse)."""

from __future__ import annotations

import json

import pytest

from prc_control.host.net.cli import free_port
from prc_control.host.net.client import EdgeClient, open_session
from tests.conftest import run_cli
from tests.edges import running_edge
from tests.fakes.caio import FakeUnavailable, build_fake_caio, fake_paper_rig

COMMON = """
[loop]
realtime = false
max_consecutive_overruns = 0  # a loaded test machine must not fault the edge
[hardware.sim]
time_scale = 20.0
[zenoh]
listen = ["tcp/127.0.0.1:{port}"]
[controller]
guard = "off"   # the paper's controller, as prc-host simulate valves runs it
drift = "off"
"""
SIM_EDGE = """
[device]
name = "paper-rig"
[hardware.outputs.actuator]
mode = "flow_valve"
[hardware.outputs.reservoir]
mode = "flow_valve"
"""
REFERENCES = ("sine_0.1hz", "sine_0.2hz", "sine_0.5hz", "complex")


def experiment(config, port: int, out) -> dict:
    with running_edge(config) as proc:
        proc.wait_ready(60.0)  # a session opened before READY waits for zenoh's retry
        session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        try:
            assert EdgeClient(session, "paper-rig").wait_alive(90.0), "edge did not come up"
        finally:
            session.close()
        run_cli("prc-host", "experiment", "--connect", f"tcp/127.0.0.1:{port}", "--device",
                "paper-rig", "--references", ",".join(REFERENCES), "--methods", "prc",
                "--json", str(out), timeout=600)
    return json.loads(out.read_text())


def test_prc_edge_run_on_the_paper_rig_runs_section5_like_the_simulated_valves(tmp_path):
    try:
        lib = build_fake_caio(tmp_path)
    except FakeUnavailable as exc:
        pytest.skip(str(exc))
    port = free_port()
    rig = fake_paper_rig(tmp_path, lib, COMMON.format(port=port))
    sim = tmp_path / "sim.toml"
    sim.write_text(SIM_EDGE + COMMON.format(port=port))
    on_rig = experiment(rig, port, tmp_path / "rig.json")
    on_sim = experiment(sim, port, tmp_path / "sim.json")
    assert on_rig["telemetry_lost"] == 0
    for name in REFERENCES:
        a = on_rig["references"][name]["prc"]["rmse_mean"]
        b = on_sim["references"][name]["prc"]["rmse_mean"]
        if name == "sine_0.5hz":
            assert a < 1.5 * b, (name, a, b)
        else:
            assert abs(a / b - 1.0) <= 0.10, (name, a, b)
