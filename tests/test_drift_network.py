"""Drift with real processes: an edge on simulated hardware whose actuator's angle gain
drops during a run (``hardware.sim.faults``), a reference streamed by the host over
zenoh; the edge's telemetry shows the error grow and come back, and the edge reports the
change (a ``drift`` event and the status's counters). Also the events' bookkeeping in
process."""

from __future__ import annotations

import copy
import time

import numpy as np
import pytest

from prc_control.edge.control.kernel import CNT_DRIFT
from prc_control.edge.runtime.app import EdgeApp
from prc_control.edge.runtime.config import load_config
from prc_control.edge.runtime.events import EdgeEvents
from prc_control.host.net.experiment import TelemetryCollector
from prc_control.shared import protocol as P
from tests.test_network import EDGE_CONFIG as NETWORK_EDGE_CONFIG
from tests.test_network import _running_edge

# Real edge processes on their real-time schedule (time_scale 10): under a second xdist
# worker's load their deadlines and the tests' waits did not hold, so the tests that
# stream or time a run are marked quiet (make test: quiet part). The events'
# bookkeeping runs in process, untimed: in the parallel part.

PERIOD_S = 0.005
# Simulated seconds since the edge's hardware started (the fault's clock, and the
# telemetry's t_s). The detector arms once its slow average (drift_slow_s = 30 s, the
# default) has seen a whole time constant of learning, so the run must start at least
# that long before the change.
CHANGE_S, END_S, ARMING_S = 75.0, 100.0, 30.0
# The network tests' edge, with the plant change and a longer underrun timeout.
EDGE_CONFIG = (NETWORK_EDGE_CONFIG
               .replace("reference_timeout_s = {timeout}", "reference_timeout_s = 2.0")
               .replace("time_scale = {time_scale}\n",
                        f'time_scale = {{time_scale}}\nfaults = ["angle_gain@{CHANGE_S:g}:-15"]\n'))


def _rmse(rows: np.ndarray, fields: list[str], t0_s: float, t1_s: float) -> float:
    """RMSE (deg) of angle - reference over the RUNNING rows with t0 <= t_s < t1."""
    f = {name: i for i, name in enumerate(fields)}
    t = rows[:, f["t_s"]]
    sel = (rows[:, f["state"]] == 2) & (t >= t0_s) & (t < t1_s)
    assert sel.sum() > 0.8 * (t1_s - t0_s) / PERIOD_S, f"telemetry missing in {t0_s}..{t1_s} s"
    err = rows[sel, f["angle_deg"]] - rows[sel, f["ref_deg"]]
    return float(np.sqrt(np.mean(err * err)))


@pytest.mark.quiet
def test_an_angle_gain_drop_on_a_real_edge_is_detected_and_tracking_reconverges(
        tmp_path, monkeypatch):
    monkeypatch.setattr("tests.test_network.EDGE_CONFIG", EDGE_CONFIG)
    with _running_edge(tmp_path, name="drift1") as (client, session, _port, _proc):
        import zenoh

        events = session.declare_subscriber(client.keys.events,
                                            zenoh.handlers.FifoChannel(10_000))
        tel = TelemetryCollector(session, client.keys.telemetry)
        client.command("arm")
        start_s = client.command("status")["cycle"] * PERIOD_S
        assert start_s <= CHANGE_S - ARMING_S - 5.0, \
            f"the edge idled {start_s:.1f} s (simulated) before the run: too late to arm"
        n = int((END_S - start_s + 5.0) / PERIOD_S)
        k = np.arange(n)
        ref = 30.0 + 20.0 * np.sin(2 * np.pi * 0.2 * k * PERIOD_S)
        taken = [0]

        def on_progress(consumed, _n, st):
            tel.drain()
            taken[0] = consumed
            assert st["state"] != "FAULT", st["fault_detail"]

        client.send_reference(0, ref[:2000], end=n)
        client.command("start")
        client.stream(ref, chunk=400, ahead=4000, on_progress=on_progress,
                      should_stop=lambda: taken[0] * PERIOD_S + start_s >= END_S)
        client.command("stop")
        status = client.command("status")
        time.sleep(0.3)  # the last telemetry batches and events in flight
        rows, fields = tel.take(), tel.fields
        got = []
        while (sample := events.try_recv()) is not None:
            got.append(P.decode_event(sample.payload.to_bytes()))

    before = _rmse(rows, fields, CHANGE_S - 10.0, CHANGE_S)
    peak = max(_rmse(rows, fields, t, t + 5.0) for t in np.arange(CHANGE_S, CHANGE_S + 10.0, 1.0))
    after = _rmse(rows, fields, CHANGE_S + 15.0, CHANGE_S + 20.0)  # the window ending at 20 s
    assert peak > 1.5 * before  # the change bit
    assert after <= 1.2 * before  # back within 20 % of the pre-change RMSE in 20 s
    drift = [e for e in got if e["kind"] == "drift"]
    assert drift, f"no drift event among {[e['kind'] for e in got]}"
    first = drift[0]
    assert CHANGE_S / PERIOD_S <= first["cycle"] <= (CHANGE_S + 10.0) / PERIOD_S
    assert first["response"] == "reset" and "plant change detected at cycle" in first["detail"]
    assert status["drift"] == "reset" and status["drift_detections"] == len(drift)
    assert status["drift_last_cycle"] == drift[-1]["cycle"] - 1


def test_events_note_a_detection_once_and_not_a_new_controller_bringing_its_own_count():
    cfg = copy.deepcopy(load_config(None))
    cfg["loop"]["realtime"] = False
    cfg["zenoh"]["enabled"] = False
    app = EdgeApp(cfg, reference=None, log=lambda _m: None)
    events = EdgeEvents(app.loop)
    app.loop.cycles = 100
    app.loop.ctrl.ints[CNT_DRIFT] += 1  # what the kernel does at the start of a detection
    events.watch()
    events.watch()
    assert [e["kind"] for e in events.queue] == ["drift"]
    assert events.queue[0]["detail"].startswith("plant change detected at cycle 99")
    assert (events.drift_detections, events.drift_last_cycle) == (1, 99)
    fresh = app.loop.make_controller()
    fresh.ints[CNT_DRIFT] = 5  # e.g. a warm start's saved count
    app.loop.ctrl = fresh
    events.watch()
    assert len(events.queue) == 1 and events.drift_detections == 1
