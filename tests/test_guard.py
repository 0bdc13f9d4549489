"""The guarded start: the kernel equals the numpy oracle for every guard, and the guard
keeps seeds of the paper's study that exceed |e| = 20 without it below that bound, and a
seed of the experiment whose start transient exceeds Linear+PD's below Linear+PD's."""

from __future__ import annotations

import numpy as np
import pytest

from prc_control.edge.control.controller import Controller, ControllerConfig, allocate_arena
from prc_control.edge.control.esn import esn_weights
from prc_control.edge.control.reference import ReferenceController
from prc_control.edge.plants import load_profile
from prc_control.edge.plants.nonlinear_map import nonlinear_map_step
from prc_control.host.simulate import experiment as ex
from prc_control.host.simulate import paper
from prc_control.host.simulate.closed_loop import run_nonlinear_map_arrays
from prc_control.shared import references as refs


@pytest.mark.parametrize("guard", ["slew", "error", "info", "hold"])
@pytest.mark.parametrize("method", ["esn", "linear"])
def test_kernel_equals_reference_with_each_guard(guard, method):
    c = paper.CASES["sine"]
    n = 1500
    ref = c.make_reference(n)
    config = paper.controller_config(c, method, guard)
    w_r_t = w_in = w_r = None
    if method == "esn":
        w_r_t, w_in = esn_weights(50, 0.8, 1.0, np.random.RandomState(7))
        w_r = np.ascontiguousarray(w_r_t.T)
    noise = np.random.RandomState(99).normal(0.0, 0.1, n - 1)
    padded = refs.windowed(ref, 5)
    _, u_kernel = run_nonlinear_map_arrays(*allocate_arena(config, w_r_t, w_in)[:2], padded,
                                           noise, n)
    rc = ReferenceController(config, w_r, w_in)
    y, u_ref = 0.0, np.empty(n)
    for k in range(n):
        u_ref[k] = rc.step(padded[k:k + 6], y if k == 0 else y + noise[k - 1])
        y = nonlinear_map_step(y, u_ref[k])
    np.testing.assert_allclose(u_kernel, u_ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(u_ref)))
    # The guard acted: the unguarded controller takes other steps.
    _, u_off = run_nonlinear_map_arrays(
        *allocate_arena(paper.controller_config(c, method), w_r_t, w_in)[:2], padded, noise, n)
    assert np.max(np.abs(u_off - u_kernel)) > 1e-3
    if guard == "hold":  # and its hold acted, not only its slew bound
        _, u_slew = run_nonlinear_map_arrays(
            *allocate_arena(paper.controller_config(c, method, "slew"), w_r_t, w_in)[:2],
            padded, noise, n)
        assert np.max(np.abs(u_slew - u_kernel)) > 1e-3


def test_slew_guard_keeps_a_seed_that_exceeds_20_below_it():
    c = paper.CASES["sine"]
    ref = c.make_reference(paper.N_STEPS)
    unguarded = np.max(np.abs(paper.run_one(c, "esn", 0, ref) - ref))
    guarded = paper.run_one(c, "esn", 0, ref, guard="slew")
    assert unguarded > paper.TRANSIENT_LIMIT  # the seed's known early transient
    assert np.max(np.abs(guarded - ref)) < paper.TRANSIENT_LIMIT
    # and the steady state is not given up for it
    _, after_off, _ = paper.seed_metrics(paper.run_one(c, "esn", 0, ref), ref)
    _, after_on, _ = paper.seed_metrics(guarded, ref)
    assert after_on < 1.1 * after_off


def test_hold_keeps_a_linear_lorenz_z_seed_that_slew_lets_past_20_below_it():
    # Linear+PD over-predicts the cube-root inverse where the reference peaks; with slew
    # alone the readout is already free there (step ~1962) and the output overshoots.
    c = paper.CASES["lorenz_z"]
    ref = c.make_reference(paper.N_STEPS)
    runs = {g: paper.run_one(c, "linear", 0, ref, guard=g) for g in ("off", "slew", "hold")}
    peak = {g: np.max(np.abs(y - ref)) for g, y in runs.items()}
    assert peak["off"] > paper.TRANSIENT_LIMIT
    assert peak["slew"] > paper.TRANSIENT_LIMIT
    assert peak["hold"] < paper.TRANSIENT_LIMIT
    _, after_off, _ = paper.seed_metrics(runs["off"], ref)
    _, after_hold, _ = paper.seed_metrics(runs["hold"], ref)
    assert after_hold < 1.1 * after_off


def test_hold_brings_a_prc_start_transient_below_linear_pd():
    # Seed 4 of the experiment at 0.1 Hz: the young PRC readout's feed-forward overshoots
    # before 1 s; unguarded (and with slew, which does not bind there) the tail at 1 s
    # exceeds the unguarded Linear+PD's peak of the same seed.
    n = int(round(12.0 / ex.PERIOD_S))
    ref = ex.REFERENCES["sine_0.1hz"].make(n)
    profile = load_profile()

    def peak(method, guard):
        out = ex.run_one(method, 4, ref, None, profile, guard=guard)
        return ex.peak_error(out["angle_meas_deg"], ref)

    linear = peak("linear", "off")
    assert peak("prc", "off") > linear
    assert peak("prc", "slew") > linear
    assert peak("prc", "hold") < linear


def test_guard_is_on_by_default_and_bad_settings_name_the_field():
    assert ControllerConfig().guard == "hold"
    assert Controller(ControllerConfig(guard="off")).guard_gate == 1.0
    with pytest.raises(ValueError, match="guard='ramp'"):
        ControllerConfig(guard="ramp")
    with pytest.raises(ValueError, match="guard_open=0.5, guard_shut=0.1"):
        ControllerConfig(guard_open=0.5, guard_shut=0.1)
    with pytest.raises(ValueError, match="guard_band_deg=-1.0"):
        ControllerConfig(guard_band_deg=-1.0)
