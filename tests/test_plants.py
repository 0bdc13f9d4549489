"""Behaviour of the simulated plants (edge/plants): actuator, dual-PAM reservoir, profile."""

from __future__ import annotations

import dataclasses
import math
import re
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from prc_control.edge.plants import (
    ActuatorPlant,
    BendingActuator,
    DualPamReservoir,
    ProfileError,
    ReservoirPlant,
    actuator_step,
    load_profile,
    reservoir_step,
)

PERIOD_S = 0.005


def triangle(lo_kpa: float, hi_kpa: float, period_s: float, cycles: int) -> np.ndarray:
    """Triangle wave of pressure commands starting at ``lo_kpa``, one sample per 5 ms."""
    t = np.arange(int(round(cycles * period_s / PERIOD_S))) * PERIOD_S
    phase = (t / period_s) % 1.0
    return lo_kpa + (hi_kpa - lo_kpa) * np.where(phase < 0.5, 2 * phase, 2 - 2 * phase)


def branches_at(x: np.ndarray, y: np.ndarray, x_query: float) -> tuple[float, float]:
    """Rising- and falling-branch value of ``y`` at ``x_query`` over one up-down cycle."""
    k = int(np.argmax(x))
    up_x, up_y = np.maximum.accumulate(x[: k + 1]), y[: k + 1]
    dn_x, dn_y = np.maximum.accumulate(x[k:][::-1]), y[k:][::-1]
    return float(np.interp(x_query, up_x, up_y)), float(np.interp(x_query, dn_x, dn_y))


@pytest.fixture(scope="module")
def profile():
    return load_profile()


# ---- bending actuator ---------------------------------------------------------------------
def test_steady_angle_at_400_kpa_is_about_60_deg(profile):
    act = BendingActuator(profile, seed=0)
    _, angle, pressure = act.run(np.full(400, 400.0))  # 2 s
    assert abs(pressure[-1] - 400.0) < 1.0
    assert 55.0 <= angle[-1] <= 65.0
    assert act.angle_deg == angle[-1]


def test_angle_stays_flat_after_the_upper_turning_point_while_pressure_falls(profile):
    act = BendingActuator(profile, seed=0)
    _, angle, pressure = act.run(triangle(70.0, 350.0, 20.0, 1))
    k = int(np.argmax(pressure))
    end = k + int(np.argmax(pressure[k:] < pressure[k] - 12.0))  # first 12 kPa of the fall
    seg = np.arange(k, end)
    # skip the 30 ms mechanical-lag settling (~4 kPa of fall), keep the next ~8 kPa
    window = seg[pressure[seg] <= pressure[k] - 4.0]
    assert pressure[window[0]] - pressure[window[-1]] > 7.0  # the pressure really falls
    assert np.ptp(angle[window]) < 0.01  # ... while the noise-free angle does not move
    # the same 8 kPa on the rising branch moves the angle by far more than that
    rise = (pressure[:k] >= 250.0) & (pressure[:k] <= 258.0)
    assert np.ptp(angle[:k][rise]) > 0.3


def test_quasi_static_angle_loop_is_open(profile):
    act = BendingActuator(profile, seed=0)
    _, angle, pressure = act.run(triangle(0.0, 400.0, 40.0, 1))
    rising, falling = branches_at(pressure, angle, 200.0)
    assert falling - rising > 3.0


def test_vented_actuator_returns_straight(profile):
    act = BendingActuator(profile, seed=0)
    act.run(np.full(400, 400.0))
    _, angle, pressure = act.run(np.zeros(600))  # vent 3 s
    assert pressure[-1] < 1.0
    assert 0.0 <= angle[-1] < 0.5


def test_non_finite_command_vents_and_is_counted(profile):
    act = BendingActuator(profile, seed=0)
    act.run(np.full(200, 300.0))
    for bad in (math.nan, math.inf, -math.inf):
        assert math.isfinite(act.step(bad))
    assert act.nonfinite_commands == 3
    _, angle_bad, _ = act.run(np.full(300, math.nan))
    ref = BendingActuator(profile, seed=0)
    ref.run(np.full(200, 300.0))
    ref.run(np.zeros(3))
    _, angle_vent, _ = ref.run(np.zeros(300))
    np.testing.assert_allclose(angle_bad, angle_vent, atol=1e-6)  # same as a vent command
    assert act.nonfinite_commands == 303
    act.reset(0)
    assert act.nonfinite_commands == 0


def test_command_is_clipped_to_0_400_kpa(profile):
    act = BendingActuator(profile, seed=0)
    _, _, pressure = act.run(np.full(400, 1000.0))
    assert pressure.max() < 402.0
    act.reset(0)
    _, angle, pressure = act.run(np.full(400, -50.0))
    # a negative command is a vent: only the PI loop's reaction to sensor noise remains
    assert pressure.max() < 0.5 and np.abs(angle).max() < 0.1


# ---- dual-PAM reservoir -------------------------------------------------------------------
def test_p_out_rises_with_p_in_quasi_statically(profile):
    res = DualPamReservoir(profile, seed=0)
    _, p_out, p_in = res.run(triangle(0.0, 400.0, 200.0, 1))
    grid = np.arange(20.0, 381.0, 20.0)
    mean = np.array([np.mean(branches_at(p_in, p_out, g)) for g in grid])
    assert np.all(np.diff(mean) > -0.5)
    assert mean[-1] - mean[0] > 60.0
    assert 90.0 < p_out.min() <= 101.0
    assert 175.0 < p_out.max() < 212.0


def test_p_out_shows_friction_hysteresis(profile):
    res = DualPamReservoir(profile, seed=0)
    _, p_out, p_in = res.run(triangle(0.0, 400.0, 40.0, 2))
    half = len(p_in) // 2
    rising, falling = branches_at(p_in[half:], p_out[half:], 300.0)
    assert falling - rising > 4.0  # friction: the falling branch lies above the rising one


def test_friction_dominates_the_loop_orientation_at_paper_frequencies(profile):
    res = DualPamReservoir(profile, seed=0)
    for freq_hz, centre, amp in ((0.1, 210.0, 140.0), (0.2, 210.0, 140.0), (0.5, 210.0, 35.0)):
        res.reset(0)
        n = int(round(1.0 / freq_hz / PERIOD_S))
        t = np.arange(3 * n) * PERIOD_S
        _, p_out, p_in = res.run(centre - amp * np.cos(2 * np.pi * freq_hz * t))
        x, y = p_in[-n:], p_out[-n:]
        area = -np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(x))  # > 0: clockwise (friction)
        assert area > 0.5 * amp, (freq_hz, area)


def test_reservoir_solver_converges_and_vents_back_to_precharge(profile):
    res = DualPamReservoir(profile, seed=0)
    res.run(np.full(400, 400.0))
    assert res.active_volume_ml > 10.0
    res.run(np.zeros(4000))  # 20 s: vent, thermal relaxation
    assert abs(res.p_out_kpa - 100.0) < 0.5
    assert res.active_volume_ml == pytest.approx(5.0)
    assert res.fixed_point_residual_ml < 1e-6


def test_reservoir_non_finite_command_vents_and_is_counted(profile):
    res = DualPamReservoir(profile, seed=0)
    res.run(np.full(200, 300.0))
    _, _, p_in = res.run(np.full(400, math.nan))
    assert res.nonfinite_commands == 400
    assert p_in[-1] < 5.0
    assert math.isfinite(res.p_out_kpa)


# ---- determinism, protocol, compiled use -------------------------------------------------
@pytest.mark.parametrize("plant_cls", [BendingActuator, DualPamReservoir])
def test_same_seed_reproduces_different_seed_changes_noise(profile, plant_cls):
    cmd = triangle(0.0, 300.0, 2.0, 1)
    a = plant_cls(profile, seed=7).run(cmd)
    b = plant_cls(profile, seed=7).run(cmd)
    c = plant_cls(profile, seed=8).run(cmd)
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.array_equal(a[0], c[0])
    noise = a[0] - a[1]
    assert 0.1 < np.std(noise) < 0.5  # 0.2 deg / 0.3 kPa sensor noise
    plant = plant_cls(profile, seed=7)
    plant.run(cmd[:100])
    plant.reset(7)
    np.testing.assert_array_equal(plant.run(cmd)[0], a[0])  # reset restores everything


def test_instances_do_not_share_noise_state(profile):
    cmd = np.full(300, 200.0)
    alone = BendingActuator(profile, seed=3).run(cmd)[0]
    a, b = BendingActuator(profile, seed=3), BendingActuator(profile, seed=3)
    interleaved = []
    for c in cmd:
        interleaved.append(a.step(c))
        b.step(c)
        b.step(c)
    np.testing.assert_array_equal(np.array(interleaved), alone)


def test_plants_implement_the_protocols(profile):
    act, res = BendingActuator(profile), DualPamReservoir(profile)
    assert isinstance(act, ActuatorPlant) and isinstance(res, ReservoirPlant)
    assert act.period_s == res.period_s == 0.005


@njit(cache=True, nogil=True)
def _closed_loop(aprm, ast, arng, rprm, rst, rrng, ref_deg):
    """A toy compiled runner: reservoir and actuator stepped from inside njit code."""
    out = np.empty((ref_deg.shape[0], 2))
    for k in range(ref_deg.shape[0]):
        out[k, 1] = reservoir_step(rprm, rst, rrng, 7.0 * ref_deg[k])
        out[k, 0] = actuator_step(aprm, ast, arng, 7.0 * ref_deg[k])
    return out


def test_kernels_are_callable_from_compiled_code(profile):
    ref = np.linspace(0.0, 50.0, 500)
    act, res = BendingActuator(profile, seed=1), DualPamReservoir(profile, seed=2)
    out = _closed_loop(*act.kernel_args(), *res.kernel_args(), ref)
    act2, res2 = BendingActuator(profile, seed=1), DualPamReservoir(profile, seed=2)
    np.testing.assert_array_equal(out[:, 0], [act2.step(7.0 * r) for r in ref])
    np.testing.assert_array_equal(out[:, 1], [res2.step(7.0 * r) for r in ref])


# ---- profile ------------------------------------------------------------------------------
def _default_text() -> str:
    return resources.files("prc_control.edge.plants").joinpath("default_profile.toml").read_text()


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "custom_profile.toml"
    path.write_text(text)
    return path


def test_every_default_profile_value_has_a_source_comment():
    for line in _default_text().splitlines():
        if re.match(r"^\s*[a-z_]+\s*=", line):
            assert "#" in line and line.split("#", 1)[1].strip(), line


def test_default_profile_loads_into_frozen_dataclasses(profile):
    assert profile.timing.period_s == 0.005
    assert profile.actuator.play_thresholds_kpa == (8.0, 14.0, 20.0, 26.0, 32.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        profile.actuator.angle_noise_std_deg = 0.0  # type: ignore[misc]


@pytest.mark.parametrize(
    ("old", "new", "key", "reason"),
    [
        ("substeps = 10", "substeps = 10\nsub_steps = 4", "sub_steps", "unknown key"),
        ("substeps = 10", "substeps = 10.0", "substeps", "expected an integer"),
        ("supply_kpa = 500.0", 'supply_kpa = "500"', "supply_kpa", "expected a number"),
        ("precharge_kpa = 100.0", "precharge_kpa = -5.0", "precharge_kpa", "out of range"),
        ("angle_noise_std_deg = 0.2", "angle_noise_std_deg = nan", "angle_noise_std_deg",
         "not finite"),
        ("play_weights = [0.2, 0.2, 0.2, 0.2, 0.2]  ", "play_weights = [0.5, 0.5]  ",
         "play_weights", "one weight per threshold"),
        ("chamber_volume_ml = 25.0", "", "chamber_volume_ml", "missing key"),
        ("[timing]", "[timings]\nx = 1\n[timing]", "[timings]", "unknown section"),
    ],
)
def test_profile_loader_rejects_bad_values_naming_file_and_key(tmp_path, old, new, key, reason):
    text = _default_text()
    assert old in text
    path = _write(tmp_path, text.replace(old, new, 1))
    with pytest.raises(ProfileError) as exc:
        load_profile(path)
    msg = str(exc.value)
    assert str(path) in msg and key in msg and reason in msg


def test_profile_loader_reports_syntax_errors_and_missing_files(tmp_path):
    with pytest.raises(ProfileError, match="TOML syntax error"):
        load_profile(_write(tmp_path, "[timing\n"))
    with pytest.raises(ProfileError, match="cannot read"):
        load_profile(tmp_path / "absent.toml")


def test_custom_profile_changes_the_plant(tmp_path):
    text = _default_text().replace("angle_at_reference_deg = 60.0", "angle_at_reference_deg = 30.0")
    act = BendingActuator(load_profile(_write(tmp_path, text)), seed=0)
    _, angle, _ = act.run(np.full(400, 400.0))
    assert 27.0 < angle[-1] < 32.0
