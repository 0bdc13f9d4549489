"""Drift: plant changes in the offline loop and the simulated hardware; the controller's
drift option re-converges where the paper's fixed lambda does not, and stays out of the
way when nothing changes."""

from __future__ import annotations

import numpy as np
import pytest

from prc_control.edge.hardware.base import HardwareError
from prc_control.edge.hardware.sim import SimHardware, parse_fault
from prc_control.edge.plants.actuator import PA_SCALE
from prc_control.host.simulate import drift


def test_reset_reconverges_after_an_angle_gain_drop_where_fixed_lambda_does_not():
    fixed = drift.run_one("prc", drift.OPTIONS["fixed"], "angle_gain", -15.0, 40.0, 75.0)
    reset = drift.run_one("prc", drift.OPTIONS["reset"], "angle_gain", -15.0, 40.0, 75.0)
    assert fixed["reconverged_s"] is None  # still > 20 % above the pre-change RMSE at 35 s
    assert reset["reconverged_s"] is not None and reset["reconverged_s"] <= 20.0
    assert reset["peak_window_rmse_deg"] > 1.5 * reset["pre_rmse_deg"]  # the change bit
    assert reset["detections"] == 1 and fixed["detections"] == 0


@pytest.mark.parametrize("option", ["forget", "reset"])
def test_the_detector_does_not_fire_while_the_readout_converges_nor_without_a_change(option):
    # Before the fix, the slow average started at the first (tiny) error and froze while
    # a detection held: the detector fired at 0.5 s and never let go.
    out = drift.run_one("prc", drift.OPTIONS[option], "none", None, 0.0, 40.0)
    base = drift.run_one("prc", drift.OPTIONS["fixed"], "none", None, 0.0, 40.0)
    assert out["detections"] == 0
    assert out["steady_rmse_deg"] == base["steady_rmse_deg"]


def test_reset_catches_a_slower_pressure_from_the_tracking_error_where_fixed_lambda_lags():
    # A slower pressure barely changes the readout's error; only the tracking error's
    # detector sees it (before it, the edge's default did not detect this change at all).
    fixed = drift.run_one("prc", drift.OPTIONS["fixed"], "pressure_lag", -50.0, 50.0, 75.0)
    reset = drift.run_one("prc", drift.OPTIONS["reset"], "pressure_lag", -50.0, 50.0, 75.0)
    no_track = drift.run_one("prc", {"drift": "reset", "drift_track_ratio": 0.0},
                             "pressure_lag", -50.0, 50.0, 75.0)
    assert fixed["reconverged_s"] is None or fixed["reconverged_s"] > 20.0
    assert reset["reconverged_s"] is not None and reset["reconverged_s"] <= 20.0
    assert reset["detections"] == 1 and no_track["detections"] == 0


@pytest.mark.parametrize("reference", ["sine:freq=0.1,min=10,max=50",
                                       "sine:freq=0.2,min=10,max=50"])
def test_the_tracking_detector_does_not_fire_without_a_change(reference):
    # 120 s: the tracking error's detector is armed from 45 s (its slow average starts at
    # 15 s and must have seen 30 s), so a shorter run would not test it.
    out = drift.run_one("prc", drift.OPTIONS["reset"], "none", None, 0.0, 120.0,
                        reference=reference)
    base = drift.run_one("prc", drift.OPTIONS["fixed"], "none", None, 0.0, 120.0,
                         reference=reference)
    assert out["detections"] == 0
    assert out["steady_rmse_deg"] == base["steady_rmse_deg"]


def test_drift_fault_scales_the_plant_parameter_while_active_and_restores_it():
    sim = SimHardware({"time_scale": 1.0, "seed": 0, "profile": "",
                       "faults": ["angle_gain@0.01+0.02:-20"]}, 0.005)
    sim.configure()
    sim.activate()
    base = float(sim._a[0][PA_SCALE])
    gains = []
    for _ in range(8):
        sim.read()
        gains.append(float(sim._a[0][PA_SCALE]))
    assert gains[0] == base and min(gains) == pytest.approx(0.8 * base)
    assert gains[-1] == pytest.approx(base)


@pytest.mark.parametrize("text", ["angle_gain@1:-100", "pressure_lag@1:abc"])
def test_bad_drift_fault_is_refused_naming_it(text):
    with pytest.raises(HardwareError, match="hardware.sim.faults"):
        parse_fault(text)


def test_study_summarises_every_seed_and_the_steady_ratio_against_fixed():
    out = drift.study("prc", ["fixed", "forget"], ["none", "angle_gain"], 20.0, 30.0, seeds=2)
    none, gain = out["runs"]["none"], out["runs"]["angle_gain"]
    assert [r["steady_vs_fixed"] for r in none["fixed"]["seeds"]] == [1.0, 1.0]
    assert np.isfinite(none["forget"]["steady_vs_fixed_max"])
    assert len(gain["forget"]["seeds"]) == 2 and "within_target" in gain["forget"]
    table = drift.format_table(out)
    assert "| angle_gain | forget |" in table and "2 seed(s)" in table


def test_a_new_run_rearms_the_detector_and_keeps_what_was_learned():
    from prc_control.edge.control import kernel as K
    from prc_control.edge.control.controller import Controller
    from prc_control.host.simulate import experiment as ex
    from prc_control.shared import references as refs

    ctrl = Controller(ex.controller_config("prc", drift="reset"))
    ref = refs.windowed(refs.sine_deg(3000, 0.5, 10.0, 50.0), 50)
    for k in range(3000):
        ctrl.step(ref[k:k + 51], 20.0 + 0.005 * k, 150.0)
    fst = ctrl.arrays["fst"]
    assert fst[K.S_DSEEN] > 0 and fst[K.S_DTSEEN] > 0
    weights = ctrl.arrays["w"].copy()
    ctrl.rearm_drift()
    for slot in (K.S_DSEEN, K.S_DHOLD, K.S_DTSEEN, K.S_DTSSEEN, K.S_DTHOLD):
        assert fst[slot] == 0.0
    np.testing.assert_array_equal(ctrl.arrays["w"], weights)
