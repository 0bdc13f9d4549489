"""The Linux IIO sysfs backend (edge/hardware/iio.py) against a fake sysfs tree.

The tree mimics ``/sys/bus/iio/devices``: ``iio:device0`` holds two ADC attributes
(``in_voltage0_raw`` bend sensor, ``in_voltage1_raw`` reservoir pressure) and
``iio:device1`` two DAC attributes (``out_voltage0_raw`` actuator valve,
``out_voltage1_raw`` reservoir valve). Regular files stand in for the attributes.
"""

from __future__ import annotations

import copy
import math
import os
from pathlib import Path

import pytest

from prc_control.edge.hardware import (
    R_ANGLE,
    R_P_ACT,
    R_P_IN,
    R_P_OUT,
    HardwareError,
    Lifecycle,
    make_hardware,
)
from prc_control.edge.hardware.iio import IioHardware
from prc_control.edge.runtime.config import defaults

# Calibrations: bend 0.05 deg/count - 10 deg, pressure 0.2 kPa/count - 5 kPa,
# actuator valve 0.1 kPa/count (0..4095), reservoir valve 0.25 kPa/count + 20 kPa (100..4000).
CHANNELS = {
    "bend_angle": ("iio:device0", "in_voltage0_raw", 0.05, -10.0, 0, 4095),
    "reservoir_pressure": ("iio:device0", "in_voltage1_raw", 0.2, -5.0, 0, 4095),
    "actuator_valve": ("iio:device1", "out_voltage0_raw", 0.1, 0.0, 0, 4095),
    "reservoir_valve": ("iio:device1", "out_voltage1_raw", 0.25, 20.0, 100, 4000),
}


def make_tree(root: Path) -> dict:
    """Create the fake sysfs tree under ``root`` and return a ``hardware.iio`` table."""
    cfg = {"root": str(root)}
    for name, (device, channel, gain, offset, lo, hi) in CHANNELS.items():
        (root / device).mkdir(parents=True, exist_ok=True)
        (root / device / channel).write_text("0\n")
        cfg[name] = {"device": device, "channel": channel, "gain": gain, "offset": offset,
                     "raw_min": lo, "raw_max": hi}
    return cfg


@pytest.fixture
def tree(tmp_path: Path) -> tuple[Path, dict]:
    root = tmp_path / "iio"
    return root, make_tree(root)


def attr(root: Path, name: str) -> Path:
    device, channel = CHANNELS[name][:2]
    return root / device / channel


def raw_of(root: Path, name: str) -> int:
    return int(attr(root, name).read_text())


@pytest.fixture
def hw(tree):
    root, cfg = tree
    hardware = IioHardware(cfg, safe_kpa=0.0)
    yield hardware
    if hardware.state != Lifecycle.FINALIZED:
        hardware.close()


def test_make_hardware_builds_the_iio_backend(tree):
    root, iio = tree
    cfg = defaults()
    cfg["hardware"]["backend"] = "iio"
    cfg["hardware"]["iio"] = iio
    cfg["supervisor"]["safe_pressure_kpa"] = 3.0
    hardware = make_hardware(cfg, period_s=0.005)
    assert isinstance(hardware, IioHardware)
    assert hardware.safe_kpa == 3.0
    assert hardware.state == Lifecycle.UNCONFIGURED


def test_calibrated_reads(tree, hw):
    root, _ = tree
    attr(root, "bend_angle").write_text("1000\n")
    attr(root, "reservoir_pressure").write_text("525\n")
    hw.configure()
    r = hw.read()
    assert r[R_ANGLE] == pytest.approx(0.05 * 1000 - 10.0)      # 40 deg
    assert r[R_P_OUT] == pytest.approx(0.2 * 525 - 5.0)         # 100 kPa
    assert math.isnan(r[R_P_ACT]) and math.isnan(r[R_P_IN])
    # Every read samples again (pread at offset 0 on the open descriptor).
    attr(root, "bend_angle").write_text("200")
    assert hw.read()[R_ANGLE] == pytest.approx(0.0)
    assert hw.read_errors == 0
    assert set(hw.paths) == {f"hardware.iio.{n}" for n in CHANNELS}


def test_read_is_allowed_inactive_and_active_only(tree, hw):
    with pytest.raises(HardwareError, match="read\\(\\) while UNCONFIGURED"):
        hw.read()
    hw.configure()
    hw.read()
    hw.activate()
    hw.read()
    hw.close()
    with pytest.raises(HardwareError, match="read\\(\\) while FINALIZED"):
        hw.read()


def test_dac_writes_convert_and_clamp(tree, hw):
    root, _ = tree
    hw.configure()
    hw.activate()
    assert hw.write(123.44, 120.0)
    assert raw_of(root, "actuator_valve") == 1234            # round(123.44 / 0.1)
    assert raw_of(root, "reservoir_valve") == 400            # (120 - 20) / 0.25
    assert list(hw.last_command_kpa) == [123.44, 120.0]
    assert list(hw.last_raw) == [1234, 400]
    # Clamping at both ends, and a shorter value replaces a longer one completely.
    hw.write(1e6, 0.0)
    assert raw_of(root, "actuator_valve") == 4095
    assert raw_of(root, "reservoir_valve") == 100             # (0 - 20) / 0.25 < raw_min
    hw.write(-50.0, 1e6)
    assert attr(root, "actuator_valve").read_text() == "0\n"
    assert raw_of(root, "reservoir_valve") == 4000


def test_non_finite_command_raises_and_writes_nothing(tree, hw):
    root, _ = tree
    hw.configure()
    hw.activate()
    hw.write(10.0, 50.0)
    for bad in (math.nan, math.inf):
        with pytest.raises(HardwareError, match="non-finite"):
            hw.write(20.0, bad)
    assert raw_of(root, "actuator_valve") == 100
    assert raw_of(root, "reservoir_valve") == 120


def test_write_refused_unless_active(tree, hw):
    root, _ = tree
    attr(root, "actuator_valve").write_text("777\n")
    attr(root, "reservoir_valve").write_text("888\n")
    assert not hw.write(100.0, 100.0)                          # UNCONFIGURED
    hw.configure()
    assert not hw.write(100.0, 100.0)                          # INACTIVE
    assert hw.refused_writes == 2
    assert attr(root, "actuator_valve").read_text() == "777\n"
    assert attr(root, "reservoir_valve").read_text() == "888\n"
    hw.activate()
    hw.deactivate()
    assert not hw.write(100.0, 100.0)
    assert hw.refused_writes == 3
    assert raw_of(root, "actuator_valve") == 0                 # the vent value, not 1000


def test_activate_safe_state_and_close_write_the_safe_raw_value(tree):
    root, cfg = tree
    hw = IioHardware(cfg, safe_kpa=30.0)           # 300 counts; 40 -> clamped to 100
    hw.configure()
    attr(root, "actuator_valve").write_text("9\n")
    hw.activate()
    assert (raw_of(root, "actuator_valve"), raw_of(root, "reservoir_valve")) == (300, 100)
    hw.write(200.0, 500.0)
    hw.safe_state()
    assert (raw_of(root, "actuator_valve"), raw_of(root, "reservoir_valve")) == (300, 100)
    hw.write(200.0, 500.0)
    hw.close()
    assert hw.state == Lifecycle.FINALIZED
    assert (raw_of(root, "actuator_valve"), raw_of(root, "reservoir_valve")) == (300, 100)
    with pytest.raises(HardwareError, match="safe_state\\(\\) while FINALIZED"):
        hw.safe_state()


def test_safe_state_allowed_when_inactive(tree, hw):
    root, _ = tree
    attr(root, "actuator_valve").write_text("3000\n")
    hw.configure()
    hw.safe_state()
    assert raw_of(root, "actuator_valve") == 0


def test_close_releases_every_descriptor(tree, hw):
    hw.configure()
    fds = [ch.fd for ch in (*hw._in, *hw._out)]
    assert all(os.fstat(fd) for fd in fds)
    hw.close()
    for fd in fds:
        with pytest.raises(OSError):
            os.fstat(fd)


@pytest.mark.parametrize("content", ["abc\n", "", "12.5\n", "\n"])
def test_unreadable_value_gives_nan_and_counts(tree, hw, content):
    root, _ = tree
    attr(root, "reservoir_pressure").write_text("100\n")
    hw.configure()
    attr(root, "bend_angle").write_text(content)
    r = hw.read()
    assert math.isnan(r[R_ANGLE])
    assert r[R_P_OUT] == pytest.approx(15.0)                   # the other channel is fine
    assert hw.read_errors == 1
    assert "hardware.iio.bend_angle" in hw.last_read_error
    hw.read()
    assert hw.read_errors == 2
    attr(root, "bend_angle").write_text("400\n")               # recovers on the next cycle
    assert hw.read()[R_ANGLE] == pytest.approx(10.0)
    assert hw.read_errors == 2


def test_read_oserror_gives_nan(tree, hw):
    hw.configure()
    angle = hw._in[0]
    os.close(angle.fd)                                         # pread now raises EBADF
    angle.fd = os.open(os.devnull, os.O_WRONLY)
    try:
        r = hw.read()
        assert math.isnan(r[R_ANGLE]) and not math.isnan(r[R_P_OUT])
        assert hw.read_errors == 1
    finally:
        os.close(angle.fd)
        angle.fd = os.open(hw.paths["hardware.iio.bend_angle"], os.O_RDONLY)


def test_failed_write_raises(tree, hw):
    hw.configure()
    hw.activate()
    valve = hw._out[1]
    os.close(valve.fd)
    valve.fd = os.open(os.devnull, os.O_RDONLY)                # pwrite now raises EBADF
    try:
        with pytest.raises(HardwareError, match="hardware.iio.reservoir_valve: writing"):
            hw.write(1.0, 1.0)
        with pytest.raises(HardwareError):                     # venting fails loudly too
            hw.safe_state()
    finally:
        os.close(valve.fd)
        valve.fd = os.open(hw.paths["hardware.iio.reservoir_valve"], os.O_WRONLY)


def test_missing_channel_file(tree):
    root, cfg = tree
    attr(root, "reservoir_valve").unlink()
    hw = IioHardware(cfg)
    with pytest.raises(HardwareError) as err:
        hw.configure()
    msg = str(err.value)
    assert "hardware.iio.reservoir_valve.channel" in msg
    assert str(attr(root, "reservoir_valve")) in msg
    assert hw.state == Lifecycle.UNCONFIGURED
    assert hw._in == [] and hw._out == []                      # nothing left open


def test_missing_device_and_root(tree):
    root, cfg = tree
    bad = copy.deepcopy(cfg)
    bad["bend_angle"]["device"] = "iio:device7"
    with pytest.raises(HardwareError, match="hardware.iio.bend_angle.device: .*iio:device7"):
        IioHardware(bad).configure()
    bad = copy.deepcopy(cfg)
    bad["root"] = str(root / "nowhere")
    with pytest.raises(HardwareError, match="hardware.iio.root: .*nowhere"):
        IioHardware(bad).configure()


@pytest.mark.parametrize("name", list(CHANNELS))
@pytest.mark.parametrize("field", ["device", "channel"])
def test_empty_device_or_channel(tree, name, field):
    _, cfg = tree
    cfg[name][field] = ""
    with pytest.raises(HardwareError, match=f"hardware.iio.{name}.{field} is empty"):
        IioHardware(cfg).configure()


def test_configuration_checks(tree):
    _, cfg = tree
    cfg["bend_angle"]["gain"] = 0.0
    cfg["actuator_valve"]["raw_min"] = 5000
    cfg["reservoir_pressure"]["channel"] = "out_voltage0_raw"
    cfg["reservoir_valve"]["device"] = "../iio:device1"
    with pytest.raises(HardwareError) as err:
        IioHardware(cfg).configure()
    msg = str(err.value)
    assert "hardware.iio.bend_angle.gain must be finite and non-zero" in msg
    assert "hardware.iio.actuator_valve.raw_min must be <=" in msg
    assert "hardware.iio.reservoir_pressure.channel: 'out_voltage0_raw' is not an ADC" in msg
    assert "hardware.iio.reservoir_valve.device: '../iio:device1' must be a single" in msg


def test_output_not_writable(tree):
    root, cfg = tree
    attr(root, "actuator_valve").chmod(0o444)
    with pytest.raises(HardwareError, match="hardware.iio.actuator_valve: .* not writable"):
        IioHardware(cfg).configure()


def test_both_valves_on_one_file_is_refused(tree):
    _, cfg = tree
    cfg["reservoir_valve"]["channel"] = cfg["actuator_valve"]["channel"]
    with pytest.raises(HardwareError, match="same file"):
        IioHardware(cfg).configure()


def test_lifecycle_order_errors(tree, hw):
    with pytest.raises(HardwareError, match="activate\\(\\) needs INACTIVE"):
        hw.activate()
    with pytest.raises(HardwareError, match="deactivate\\(\\) needs ACTIVE"):
        hw.deactivate()
    with pytest.raises(HardwareError, match="safe_state\\(\\) while UNCONFIGURED"):
        hw.safe_state()
    hw.configure()
    with pytest.raises(HardwareError, match="configure\\(\\) needs UNCONFIGURED"):
        hw.configure()
    with pytest.raises(HardwareError, match="deactivate\\(\\) needs ACTIVE"):
        hw.deactivate()
    hw.activate()
    with pytest.raises(HardwareError, match="activate\\(\\) needs INACTIVE"):
        hw.activate()
    hw.close()
    with pytest.raises(HardwareError, match="configure\\(\\) needs UNCONFIGURED"):
        hw.configure()
    hw.close()                                                 # idempotent
    assert hw.state == Lifecycle.FINALIZED


def test_close_without_configure_writes_nothing(tree):
    root, cfg = tree
    attr(root, "actuator_valve").write_text("555\n")
    hw = IioHardware(cfg)
    hw.close()
    assert hw.state == Lifecycle.FINALIZED
    assert attr(root, "actuator_valve").read_text() == "555\n"
