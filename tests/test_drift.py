"""Drift: plant changes in the offline loop and the simulated hardware; the controller's
drift option re-converges where the paper's fixed lambda does not."""

from __future__ import annotations

import numpy as np
import pytest

from prc_control.edge.hardware.base import HardwareError
from prc_control.edge.hardware.sim import SimHardware, parse_fault
from prc_control.edge.plants.actuator import PA_SCALE
from prc_control.host.simulate import drift


def test_forget_reconverges_after_an_angle_gain_drop_where_fixed_lambda_does_not():
    fixed = drift.run_one("prc", drift.OPTIONS["fixed"], "angle_gain", -15.0, 40.0, 75.0)
    forget = drift.run_one("prc", drift.OPTIONS["forget"], "angle_gain", -15.0, 40.0, 75.0)
    assert fixed["reconverged_s"] is None  # still > 20 % above the pre-change RMSE at 35 s
    assert forget["reconverged_s"] is not None and forget["reconverged_s"] <= 20.0
    assert forget["peak_window_rmse_deg"] > 1.5 * forget["pre_rmse_deg"]  # the change bit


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


def test_study_reports_steady_ratio_against_fixed():
    out = drift.study("prc", ["fixed", "forget"], ["none"], 30.0, 30.0)
    r = out["runs"]["none"]
    assert r["fixed"]["steady_vs_fixed"] == 1.0
    assert np.isfinite(r["forget"]["steady_vs_fixed"])
