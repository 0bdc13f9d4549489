"""Bring-up tools: calibrate and identify on a simulated profile whose sensors carry a
known gain and offsets; probe on a fake IIO tree; every tool refuses without consent and
vents on SIGINT/SIGTERM (the DAC files of a fake IIO rig show the vent value)."""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from prc_control.edge.bringup.analysis import step_times
from prc_control.edge.hardware import HardwareError, make_hardware
from prc_control.edge.hardware.calibration import Calibration, CalibrationError, load_calibration
from prc_control.edge.plants.profile import DEFAULT_PROFILE_NAME
from prc_control.edge.runtime.config import load_config
from prc_control.host.simulate import characterize as C
from tests.conftest import BIN, ROOT, run_cli
from tests.test_iio import make_tree

SENSORS = {"angle_gain": 1.08, "angle_offset_deg": -3.0, "actuator_pressure_offset_kpa": 4.0,
           "reservoir_input_pressure_offset_kpa": -2.5,
           "reservoir_output_pressure_offset_kpa": 1.5}
ANGLE_NOISE_DEG, PRESSURE_NOISE_KPA = 0.2, 0.3  # the default profile's sensor noise


def rig(tmp: Path, mode: str, calibration: str = "cal.toml", scale: float = 1000.0) -> Path:
    """A simulated rig whose sensors carry SENSORS; returns its configuration file."""
    profile = tmp / "biased.toml"
    if not profile.exists():
        text = (ROOT / "edge" / "plants" / DEFAULT_PROFILE_NAME).read_text()
        profile.write_text(text + "\n[sensors]\n"
                           + "".join(f"{k} = {v}\n" for k, v in SENSORS.items()))
    cfg = tmp / f"rig-{mode}.toml"
    cfg.write_text(f'[hardware]\ncalibration = "{tmp / calibration}"\n'
                   f'[hardware.outputs.actuator]\nmode = "{mode}"\n'
                   f'[hardware.outputs.reservoir]\nmode = "{mode}"\n'
                   f'[hardware.sim]\nprofile = "{profile}"\ntime_scale = {scale}\n')
    return cfg


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory) -> Path:
    """Calibrate the flow-valve rig (vented through open exhausts: chambers at 0 kPa)."""
    tmp = tmp_path_factory.mktemp("bringup")
    run_cli("prc-edge", "calibrate", "--config", str(rig(tmp, "flow_valve")), "--yes",
            "--p-out-rest-kpa", "100")
    return tmp


def raw_hardware(cfg_path: Path):
    """The rig's hardware without its calibration (what the file is checked against)."""
    cfg = load_config(cfg_path)
    cfg["hardware"]["calibration"] = ""
    return make_hardware(cfg, 0.005)


def test_calibrate_recovers_the_injected_sensor_errors_within_the_noise(calibrated):
    cal = load_calibration(calibrated / "cal.toml", raw_hardware(rig(calibrated,
                                                                     "flow_valve")))
    gain, offset = 1.0 / cal.angle_scale, -cal.angle_offset_deg / cal.angle_scale
    span_deg = 30.0  # point 2 at 200 kPa is about 31 deg
    assert abs(gain - SENSORS["angle_gain"]) < ANGLE_NOISE_DEG / span_deg
    assert abs(offset - SENSORS["angle_offset_deg"]) < ANGLE_NOISE_DEG
    for key, name in (("p_act", "actuator_pressure"), ("p_in", "reservoir_input_pressure"),
                      ("p_out", "reservoir_output_pressure")):
        assert abs(-cal.offsets_kpa[key] - SENSORS[f"{name}_offset_kpa"]) < PRESSURE_NOISE_KPA


def test_the_calibration_is_applied_to_every_reading(calibrated):
    hw = make_hardware(load_config(rig(calibrated, "flow_valve")), 0.005)
    hw.configure()
    rows = np.array([hw.read().copy() for _ in range(200)])
    hw.close()
    # At rest: straight, chambers at atmosphere, the passive PAM at its 100 kPa pre-charge.
    assert abs(rows[:, 0].mean()) < 0.1 and abs(rows[:, 2].mean()) < 0.1
    assert abs(rows[:, 3].mean()) < 0.1 and abs(rows[:, 1].mean() - 100.0) < 0.1


def test_identify_reports_the_profiles_own_characteristics_within_ten_percent(calibrated):
    out = calibrated / "identify.json"
    run_cli("prc-edge", "identify", "--config", str(rig(calibrated, "regulator")), "--yes",
            "--json", str(out))
    got = json.loads(out.read_text())
    q = C.QUICK  # the same triangle (40 s) and steps, on the plants' noise-free states
    act_loop, _ = C.actuator_loop(q, 0)
    res_loop, _ = C.reservoir_loop(q, 1)
    _, act_tr = C.actuator_steps(q, 0)
    _, res_tr = C.reservoir_steps(q, 1)
    t = act_tr["t_s"]
    p200, a200 = act_tr["0_200"]
    p400, a400 = act_tr["0_400"]
    m = p200.size
    pin200, _ = res_tr["0_200"]
    expected = {
        ("loops", "actuator", "loop_width_max_deg"): act_loop["loop_width_max_deg"],
        ("loops", "actuator", "angle_max_deg"): act_loop["angle_max_deg"],
        ("loops", "actuator", "dead_zone_top_kpa"): act_loop["dead_zone_top_kpa"]["0.01_deg"],
        ("loops", "reservoir", "loop_width_max_kpa"): res_loop["loop_width_max_kpa"],
        ("loops", "reservoir", "p_out_min_kpa"): res_loop["p_out_min_kpa"],
        ("loops", "reservoir", "p_out_max_kpa"): res_loop["p_out_max_kpa"],
        ("steps", "step_low", "pressure", "t63_s"): step_times(t, p200, 0, 200)["t63_s"],
        ("steps", "step_low", "pressure", "t90_s"): step_times(t, p200, 0, 200)["t90_s"],
        ("steps", "step_high", "pressure", "t90_s"): step_times(t[:m], p400[:m], 0,
                                                                400)["t90_s"],
        ("steps", "step_low", "angle_final_deg"): float(a200[-1]),
        ("steps", "step_high", "angle_final_deg"): float(a400[m - 1]),
        ("steps", "step_low", "reservoir", "p_in", "t90_s"): step_times(t, pin200, 0,
                                                                        200)["t90_s"],
        ("steps", "vent", "pressure", "t90_s"): step_times(t[:m], p400[m:], p400[m - 1],
                                                           0)["t90_s"],
    }
    for path, want in expected.items():
        value = got
        for key in path:
            value = value[key]
        assert abs(value - want) <= 0.10 * abs(want), f"{'.'.join(path)}: {value} vs {want}"


def test_calibration_files_are_checked_on_load(calibrated, tmp_path):
    text = (calibrated / "cal.toml").read_text()
    hw = raw_hardware(rig(calibrated, "flow_valve"))
    cases = {
        "date = '2999-01-01T00:00:00+00:00'": r"\[calibration\] date: 2999-01-01T00:00:00"
                                               r"\+00:00 is in the future",
        "scale = 7.0": r"\[angle\] scale: 7 is out of range \[0.2, 5\]",
        "colour = 'red'": r"\[sensors\] colour: unknown key",
    }
    for line, message in cases.items():
        bad = tmp_path / "bad.toml"
        key = line.split(" = ")[0]
        lines = [ln for ln in text.splitlines() if not ln.startswith(f"{key} = ")]
        section = {"date": "[calibration]", "scale": "[angle]", "colour": "[sensors]"}[key]
        i = next(i for i, ln in enumerate(lines) if ln.startswith(section))
        bad.write_text("\n".join(lines[:i + 1] + [line] + lines[i + 1:]) + "\n")
        with pytest.raises(CalibrationError, match=rf"{bad}: {message}"):
            load_calibration(bad, hw)
    # Another rig's sensors: the same file against the built-in profile.
    other = tmp_path / "other.toml"
    other.write_text(f'[hardware]\ncalibration = "{calibrated / "cal.toml"}"\n')
    with pytest.raises(HardwareError, match=r"hardware.calibration: .*cal.toml: \[sensors\] "
                                            r"angle: calibrated on 'sim angle \(.*biased.toml"
                                            r"\)', the configuration reads 'sim angle "
                                            r"\(built-in profile\)'"):
        make_hardware(load_config(other), 0.005)
    proc = run_cli("prc-edge", "run", "--config", str(other), "--seconds", "0.1", check=False)
    assert proc.returncode == 1 and "[sensors] angle: calibrated on" in proc.stderr


def test_calibration_round_trips_through_its_file(tmp_path):
    cal = Calibration("sim", "2026-01-02T03:04:05+00:00", {k: f"s {k}" for k in
                                                            ("angle", "p_out", "p_act",
                                                             "p_in")},
                      angle_scale=0.9, angle_offset_deg=2.5,
                      offsets_kpa={"p_out": -1.0, "p_act": 0.5, "p_in": 0.0})
    path = tmp_path / "c.toml"
    path.write_text(cal.to_toml("a comment"))
    import tomllib

    from prc_control.edge.hardware.calibration import parse_calibration

    back = parse_calibration(tomllib.loads(path.read_text()), str(path))
    assert back == Calibration(**{**cal.__dict__, "source": str(path)})
    coef = np.zeros((4, 2))
    back.coefficients(coef)
    assert coef.tolist() == [[0.9, 2.5], [1.0, -1.0], [1.0, 0.5], [1.0, 0.0]]


# ---- consent and venting on a fake IIO rig ---------------------------------------------
def iio_rig(tmp: Path) -> tuple[Path, Path]:
    """A regulator rig on fake sysfs files; returns (config, actuator DAC file)."""
    root = tmp / "iio"
    table = make_tree(root)
    (root / "iio:device0" / "name").write_text("ads1115\n")
    (root / "iio:device0" / "in_voltage_scale").write_text("0.1875\n")
    (root / "iio:device0" / "in_voltage0_raw").write_text("600\n")  # 20 deg at rest
    (root / "iio:device0" / "in_voltage1_raw").write_text("525\n")  # 100 kPa
    lines = ['[hardware]\nbackend = "iio"\n', f'[hardware.iio]\nroot = "{root}"\n']
    for name, t in table.items():
        if isinstance(t, dict):
            lines.append(f"[hardware.iio.{name}]\n" + "".join(
                f"{k} = {v!r}\n".replace("'", '"') for k, v in t.items()))
    lines.append("[supervisor]\nangle_max_deg = 90.0\n")
    cfg = tmp / "iio.toml"
    cfg.write_text("".join(lines))
    return cfg, root / "iio:device1" / "out_voltage0_raw"


def test_probe_lists_channels_and_the_mapping(tmp_path):
    cfg, dac = iio_rig(tmp_path)
    proc = run_cli("prc-edge", "probe", "--config", str(cfg), "--samples", "3")
    assert "iio:device0: ads1115" in proc.stdout
    assert "in_voltage0_raw        scale 0.1875" in proc.stdout
    assert "raw 600 600 600   <- hardware.iio.bend_angle" in proc.stdout
    assert "angle_deg  min    20.000" in proc.stdout and "p_act_kpa  no sensor" in proc.stdout
    assert "outputs vented" in proc.stderr and dac.read_text() == "0\n"
    (tmp_path / "iio" / "iio:device0" / "in_voltage1_raw").unlink()
    proc = run_cli("prc-edge", "probe", "--config", str(cfg), check=False)
    assert proc.returncode == 1


@pytest.mark.parametrize("tool", ["calibrate", "identify"])
def test_a_tool_that_moves_refuses_without_consent(tmp_path, tool):
    cfg, dac = iio_rig(tmp_path)
    dac.write_text("1234\n")
    extra = ["--out", str(tmp_path / "c.toml")] if tool == "calibrate" else []
    proc = subprocess.run([str(BIN / "prc-edge"), tool, "--config", str(cfg), *extra],
                          capture_output=True, text=True, stdin=subprocess.DEVNULL,
                          timeout=120)
    assert proc.returncode == 2 and "refusing to move anything without confirmation" \
        in proc.stderr
    assert dac.read_text() == "1234\n"  # the hardware was not even opened
    proc = run_cli("prc-edge", tool, "--config", str(cfg), "--yes", "--max-kpa"
                   if tool == "identify" else "--pressure-kpa", "900", *extra, check=False)
    assert proc.returncode == 2 and "900 is outside [" in proc.stderr


@pytest.mark.parametrize("tool,sig", [("probe", signal.SIGINT), ("calibrate", signal.SIGINT),
                                      ("identify", signal.SIGINT),
                                      ("identify", signal.SIGTERM)])
def test_every_bringup_tool_vents_on_a_signal(tmp_path, tool, sig):
    cfg, dac = iio_rig(tmp_path)
    args = {"probe": ["--samples", "2000"],
            "calibrate": ["--yes", "--out", str(tmp_path / "c.toml"), "--settle-s", "1",
                          "--average-s", "3"],
            "identify": ["--yes", "--step-kpa", "50"]}[tool]
    dac.write_text("7777\n")
    proc = subprocess.Popen([str(BIN / "prc-edge"), tool, "--config", str(cfg), *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        if tool == "probe":  # it reads only: wait for it to say so
            while "reading 2000 periods" not in proc.stderr.readline():
                assert proc.poll() is None
        else:  # driving: the actuator DAC at 200 kPa (calibrate) or 50 kPa (identify)
            want = "2000\n" if tool == "calibrate" else "500\n"
            deadline = time.monotonic() + 60
            while dac.read_text() != want and time.monotonic() < deadline:
                assert proc.poll() is None
                time.sleep(0.01)
            assert dac.read_text() == want
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "outputs vented, hardware closed" in err
    assert dac.read_text() == "0\n"  # the vent command, written on the way out
