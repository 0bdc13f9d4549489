"""The real loop on the simulated hardware: every fault vents in its cycle and latches."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from prc_control.edge.control.controller import Controller
from prc_control.edge.runtime.app import EdgeApp
from prc_control.edge.runtime.config import load_config
from prc_control.edge.runtime.supervisor import Fault, State
from prc_control.edge.runtime.telemetry import F

BASE = load_config(None)


def make_app(faults=(), method="prc", reference="sine:freq=0.2,min=10,max=50", **sections):
    cfg = copy.deepcopy(BASE)
    cfg["loop"]["realtime"] = False
    cfg["loop"]["prewarm"] = False
    cfg["zenoh"]["enabled"] = False
    cfg["controller"]["method"] = method
    cfg["hardware"]["sim"]["faults"] = list(faults)
    for name, values in sections.items():
        cfg[name].update(values)
    app = EdgeApp(cfg, reference=reference, log=lambda _m: None)
    app.hw.configure()
    app.hw.activate()
    app.loop.arm()
    app.loop.start()
    return app


def run_cycles(app, n):
    for _ in range(n):
        app.loop.cycle()
        if app.loop.sup.state == State.FAULT:
            break
    return app.loop


def rows(loop):
    return loop.tel.latest(loop.tel.written)


@pytest.mark.parametrize("fault,expected", [
    ("nan_angle@1.0", Fault.SENSOR_NONFINITE),
    ("angle_high@1.0", Fault.SENSOR_RANGE),
    ("nan_pressure@1.0", Fault.SENSOR_NONFINITE),
])
def test_sensor_fault_vents_in_the_same_cycle_and_latches(fault, expected):
    app = make_app([fault])
    loop = run_cycles(app, 400)
    assert loop.sup.state == State.FAULT and loop.sup.fault == expected
    t = rows(loop)
    fault_row = t[-1]
    # Injected at 1.0 s of simulated time = the read of cycle 199 (200 reads done).
    assert loop.sup.fault_cycle == 199
    assert fault_row[F["state"]] == State.FAULT
    assert fault_row[F["command_kpa"]] == 0.0 and fault_row[F["p_in_cmd_kpa"]] == 0.0
    assert t[-2][F["state"]] == State.RUNNING and t[-2][F["command_kpa"]] > 0.0
    assert app.hw.commands_kpa == (0.0, 0.0)
    # Latched: more cycles keep it, with the first cause.
    run_cycles_ignoring_fault(app, 50)
    assert loop.sup.fault == expected and app.hw.commands_kpa == (0.0, 0.0)
    assert loop.start() is not None and loop.arm() is not None
    assert loop.sup.reset() is None and loop.sup.state == State.VENTED


def run_cycles_ignoring_fault(app, n):
    for _ in range(n):
        app.loop.cycle()


def test_stuck_sensor_faults_after_the_configured_cycles():
    app = make_app(["stuck_angle@0.5"], supervisor={"stuck_cycles": 40})
    loop = run_cycles(app, 400)
    assert loop.sup.fault == Fault.SENSOR_STUCK
    # The read of cycle 99 (t = 0.5 s) is the first repeat; the 40th repeat faults.
    assert loop.sup.fault_cycle == 99 + 40 - 1
    assert app.hw.commands_kpa == (0.0, 0.0)


class StoppingSource:
    """Feeds the first ``n`` samples of a sine and then nothing (an open-ended stream)."""

    def __init__(self, n):
        self.samples = 30.0 + 10.0 * np.sin(np.arange(n) * 0.01)
        self.next = 0

    def fill(self, buf, k):
        if self.next == 0:
            buf.put(0, self.samples)
            self.next = len(self.samples)


def test_reference_underrun_holds_then_faults_after_the_timeout():
    app = make_app(reference=None)
    loop = app.loop
    loop.source = StoppingSource(300)
    loop.sup.disarm()
    loop.arm()
    loop.start()
    run_cycles(app, 1000)
    assert loop.sup.fault == Fault.REFERENCE_UNDERRUN
    # Window [k, k+50] is complete up to k = 249; timeout 0.5 s = 100 cycles of hold.
    t = rows(loop)
    held = t[(t[:, F["ref_index"]] == 250) & (t[:, F["state"]] == State.RUNNING)]
    assert len(held) == 101
    assert np.all(held[:, F["command_kpa"]] == held[0, F["command_kpa"]])
    assert loop.sup.fault_cycle == 250 + 100
    assert app.hw.commands_kpa == (0.0, 0.0)


@pytest.mark.parametrize("policy", ["fault", "reset"])
def test_rls_divergence_follows_the_configured_policy(policy):
    app = make_app(supervisor={"rls_policy": policy})
    loop = run_cycles(app, 200)
    assert loop.sup.state == State.RUNNING
    loop.ctrl.arrays["P"][:] = math.nan  # a numerical blow-up of the covariance
    run_cycles(app, 5)
    if policy == "fault":
        assert loop.sup.fault == Fault.RLS_DIVERGED
        assert app.hw.commands_kpa == (0.0, 0.0)
    else:
        assert loop.sup.state == State.RUNNING and loop.rls_resets >= 1
        assert np.all(np.isfinite(loop.ctrl.arrays["P"]))
        assert "readout reset" in " ".join(loop.events)


def test_a_controller_switched_in_after_a_readout_reset_does_not_count_as_diverged():
    app = make_app(supervisor={"rls_policy": "reset"})
    loop = run_cycles(app, 200)
    loop.ctrl.arrays["w"][:] = math.nan  # diverge once: the readout is reset
    run_cycles(app, 5)
    assert loop.rls_resets == 1
    loop.ctrl = Controller(loop.ctrl.config)  # as the bridge's set_controller does
    run_cycles(app, 100)
    assert loop.sup.state == State.RUNNING and loop.rls_resets == 1


def test_a_burst_of_overruns_faults_after_the_threshold():
    app = make_app(["delay@0.25+10:8"], loop={"max_consecutive_overruns": 5, "rate_hz": 200.0})
    loop = app.loop
    loop.run(max_cycles=300)
    assert loop.sup.fault == Fault.OVERRUNS
    assert loop.overruns >= 5
    assert app.hw.commands_kpa == (0.0, 0.0)
    # Faulted shortly after the delays started at cycle 50.
    assert 50 <= loop.sup.fault_cycle <= 60


def test_hardware_refuses_writes_unless_active():
    app = make_app()
    run_cycles(app, 20)
    app.hw.deactivate()
    assert app.hw.commands_kpa == (0.0, 0.0)
    assert app.hw.write(300.0, 300.0) is False
    assert app.hw.refused_writes == 1 and app.hw.commands_kpa == (0.0, 0.0)
    app.hw.close()


def test_a_healthy_run_tracks_and_counts_no_fault():
    app = make_app(reference="sine:freq=0.2,min=10,max=50,duration=15")
    loop = app.loop
    while loop.sup.state == State.RUNNING:
        loop.cycle()
    assert loop.sup.state == State.ARMED and loop.completed_runs == 1
    t = rows(loop)
    late = t[(t[:, F["t_s"]] >= 10.0) & (t[:, F["state"]] == State.RUNNING)]
    rmse = np.sqrt(np.mean((late[:, F["angle_deg"]] - late[:, F["ref_deg"]]) ** 2))
    assert rmse < 3.0
    assert loop.sup.faults_total == 0 and t[-1][F["command_kpa"]] == 0.0
