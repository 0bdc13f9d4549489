"""IIO buffered capture (edge/hardware/iio_buffer.py) against a fake device: a sysfs tree
with scan elements and a FIFO standing in for /dev/iio:device0."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from prc_control.edge.hardware import R_ANGLE, R_P_ACT, R_P_IN, R_P_OUT, HardwareError
from prc_control.edge.hardware.iio import IioHardware
from prc_control.edge.hardware.iio_buffer import ScanElement, decode_scan, layout, parse_type
from prc_control.edge.hardware.pressure_loop import OutputConfig, OutputStage
from prc_control.edge.runtime.config import defaults

# name: (index, type, config key, gain, offset)
ELEMENTS = {
    "in_voltage0": (0, "le:s12/16>>4", "bend_angle", 0.05, 10.0),
    "in_voltage1": (1, "le:u16/16>>0", "reservoir_pressure", 0.01, -2.0),
    "in_voltage2": (2, "be:s24/32>>8", "actuator_pressure", 0.001, 0.0),
    "in_voltage3": (3, "le:u12/16>>0", "reservoir_input_pressure", 0.1, 0.0),
}
OFFSETS = {"in_voltage0": 0, "in_voltage1": 2, "in_voltage2": 4, "in_voltage3": 8}
SCAN_BYTES = 12  # 10 bytes of channels, padded to the 4-byte element


def encode(name: str, value: int) -> bytes:
    """One element as the kernel stores it (independent of the decoder under test)."""
    _, typ, *_ = ELEMENTS[name]
    endian, rest = typ.split(":")
    bits, storage = (int(v) for v in rest[1:].split(">>")[0].split("/"))
    shift = int(rest.split(">>")[1])
    word = (value & ((1 << bits) - 1)) << shift
    return word.to_bytes(storage // 8, "big" if endian == "be" else "little")


def scan(values: dict[str, int]) -> bytes:
    out = bytearray(SCAN_BYTES)
    for name, v in values.items():
        b = encode(name, v)
        out[OFFSETS[name]:OFFSETS[name] + len(b)] = b
    return bytes(out)


def make_device(tmp: Path) -> dict:
    """A fake sysfs device with a buffer, a FIFO as its character device, and a DAC."""
    root, dev_dir = tmp / "sys", tmp / "dev"
    adc, dac = root / "iio:device0", root / "iio:device1"
    for d in (adc / "scan_elements", adc / "buffer", adc / "trigger", dac, dev_dir):
        d.mkdir(parents=True)
    cfg = defaults()["hardware"]["iio"]
    cfg["root"] = str(root)
    for name, (index, typ, key, gain, offset) in ELEMENTS.items():
        (adc / f"{name}_raw").write_text("0\n")
        (adc / "scan_elements" / f"{name}_en").write_text("0\n")
        (adc / "scan_elements" / f"{name}_index").write_text(f"{index}\n")
        (adc / "scan_elements" / f"{name}_type").write_text(f"{typ}\n")
        cfg[key].update(device="iio:device0", channel=f"{name}_raw", gain=gain, offset=offset)
    for f, v in (("in_timestamp_en", "1"), ("in_timestamp_index", "4"),
                 ("in_timestamp_type", "le:s64/64>>0")):
        (adc / "scan_elements" / f).write_text(v + "\n")
    for f in ("buffer/length", "buffer/enable", "trigger/current_trigger"):
        (adc / f).write_text("0\n")
    for i, key in enumerate(("actuator_valve", "reservoir_valve")):
        (dac / f"out_voltage{i}_raw").write_text("0\n")
        cfg[key].update(device="iio:device1", channel=f"out_voltage{i}_raw", gain=0.01,
                        offset=0.0, raw_min=0, raw_max=1000)
    os.mkfifo(dev_dir / "iio:device0")
    cfg["buffer"].update(enabled=True, dev_dir=str(dev_dir), trigger="trigger0", length=32,
                         max_stale_reads=2)
    return cfg


def test_scan_types_and_layout():
    assert parse_type("le:s12/16>>4", "x") == (False, True, 12, 2, 4)
    assert parse_type("be:u24/32>>8\n", "x") == (True, False, 24, 4, 8)
    with pytest.raises(HardwareError, match="x: 'le:s12/12>>0': storage must be"):
        parse_type("le:s12/12>>0", "x")
    with pytest.raises(HardwareError, match="is not an IIO scan type"):
        parse_type("s12/16", "x")
    elems = [ScanElement(n, ELEMENTS[n][0], *parse_type(ELEMENTS[n][1], n)) for n in ELEMENTS]
    placed, size = layout(elems[::-1])
    assert {e.name: e.offset for e in placed} == OFFSETS and size == SCAN_BYTES


@given(st.integers(-2048, 2047), st.integers(0, 65535), st.integers(-(2 ** 23), 2 ** 23 - 1),
       st.integers(0, 4095))
def test_decode_is_the_kernels_format(v0, v1, v2, v3):
    values = {"in_voltage0": v0, "in_voltage1": v1, "in_voltage2": v2, "in_voltage3": v3}
    buf = np.frombuffer(b"\xff" * 5 + scan(values), dtype=np.uint8).copy()
    elems = [ScanElement(n, ELEMENTS[n][0], *parse_type(ELEMENTS[n][1], n)) for n in ELEMENTS]
    placed, _ = layout(elems)
    fmt = np.array([[e.offset, e.storage_bytes, e.big_endian, e.signed, e.bits, e.shift]
                    for e in placed], dtype=np.int64)
    out = np.zeros(4)
    decode_scan(buf, 5, fmt, out)
    assert list(out) == [v0, v1, v2, v3]


@pytest.fixture
def device(tmp_path):
    cfg = make_device(tmp_path)
    hw = IioHardware(cfg)
    hw.configure()
    writer = os.open(Path(cfg["buffer"]["dev_dir"]) / "iio:device0", os.O_WRONLY)
    yield hw, writer, tmp_path / "sys" / "iio:device0"
    os.close(writer)
    hw.close()


def test_configure_sets_up_the_buffer(device):
    hw, _, adc = device
    el = adc / "scan_elements"
    assert [(el / f"in_voltage{i}_en").read_text() for i in range(4)] == ["1\n"] * 4
    assert (el / "in_timestamp_en").read_text() == "0\n"  # not ours: disabled
    assert (adc / "buffer/enable").read_text() == "1\n"
    assert (adc / "buffer/length").read_text() == "32\n"
    assert (adc / "trigger/current_trigger").read_text() == "trigger0\n"
    assert hw.pressure_sensors == (True, True) and hw.buffer.scan_bytes == SCAN_BYTES
    hw.close()
    assert (adc / "buffer/enable").read_text() == "0\n"


def test_read_takes_the_newest_complete_scan(device):
    hw, writer, _ = device
    first = {"in_voltage0": 400, "in_voltage1": 10000, "in_voltage2": -150000,
             "in_voltage3": 2000}
    newest = {"in_voltage0": -200, "in_voltage1": 20000, "in_voltage2": 250000,
              "in_voltage3": 3000}
    data = scan(first) + scan(newest)
    os.write(writer, data + scan(first)[:5])  # two whole scans and the start of a third
    r = hw.read()
    assert r[R_ANGLE] == pytest.approx(0.05 * -200 + 10.0)
    assert r[R_P_OUT] == pytest.approx(0.01 * 20000 - 2.0)
    assert r[R_P_ACT] == pytest.approx(0.001 * 250000)
    assert r[R_P_IN] == pytest.approx(0.1 * 3000)
    os.write(writer, scan(first)[5:])  # the rest of the third: completed, and newest now
    assert hw.read()[R_ANGLE] == pytest.approx(0.05 * 400 + 10.0)
    assert hw.buffer.scans == 3


def test_a_stalled_buffer_reads_nan_after_max_stale_reads(device):
    hw, writer, _ = device
    os.write(writer, scan({"in_voltage0": 100}))
    values = [hw.read()[R_ANGLE] for _ in range(4)]  # 1 new scan, then nothing
    assert values[:3] == [15.0, 15.0, 15.0] and math.isnan(values[3])
    assert hw.read_errors >= 1 and "no new scan" in hw.last_read_error
    os.write(writer, scan({"in_voltage0": 0}))
    assert hw.read()[R_ANGLE] == 10.0  # recovers with the next scan


def test_flow_valve_inner_ticks_read_pressures_from_the_scan(tmp_path):
    cfg = make_device(tmp_path)
    hw = IioHardware(cfg)
    flow = OutputConfig("flow_valve", kp_v_per_kpa=0.05, ki_v_per_kpa_s=0.0)
    hw.set_output_stage(OutputStage((flow, flow), 0.005, 5))
    hw.configure()
    hw.activate()
    dac = tmp_path / "sys" / "iio:device1"
    assert (dac / "out_voltage0_raw").read_text() == "0\n"  # vent: 0 V
    writer = os.open(Path(cfg["buffer"]["dev_dir"]) / "iio:device0", os.O_WRONLY)
    try:
        os.write(writer, scan({"in_voltage2": 100_000, "in_voltage3": 1000}))  # 100 kPa both
        hw.read()
        hw.write(150.0, 80.0)  # PI on the period's read: 5 + 0.05 * (150 - 100) = 7.5 V
        assert (dac / "out_voltage0_raw").read_text() == "750\n"
        assert (dac / "out_voltage1_raw").read_text() == "400\n"  # 5 + 0.05 * -20 = 4 V
        os.write(writer, scan({"in_voltage2": 140_000, "in_voltage3": 800}))
        hw.inner_tick()  # between periods: the new scan's pressures
        assert (dac / "out_voltage0_raw").read_text() == "550\n"
        assert (dac / "out_voltage1_raw").read_text() == "500\n"
    finally:
        os.close(writer)
        hw.close()
    assert (dac / "out_voltage0_raw").read_text() == "0\n"  # closed: vented


def test_a_flow_valve_without_its_pressure_sensor_is_refused(tmp_path):
    cfg = make_device(tmp_path)
    cfg["actuator_pressure"].update(device="", channel="")
    cfg["buffer"]["enabled"] = False
    hw = IioHardware(cfg)
    flow = OutputConfig("flow_valve")
    hw.set_output_stage(OutputStage((flow, OutputConfig()), 0.005, 5))
    with pytest.raises(HardwareError, match="hardware.outputs.actuator.mode = flow_valve "
                                            "needs the actuator chamber's pressure sensor"):
        hw.configure()


def test_a_buffered_input_on_another_device_is_refused(tmp_path):
    cfg = make_device(tmp_path)
    other = tmp_path / "sys" / "iio:device2"
    other.mkdir()
    (other / "in_voltage0_raw").write_text("0\n")
    cfg["reservoir_pressure"]["device"] = "iio:device2"
    cfg["reservoir_pressure"]["channel"] = "in_voltage0_raw"
    with pytest.raises(HardwareError, match="hardware.iio.reservoir_pressure.device: "
                                            "'iio:device2' is not the buffer's device"):
        IioHardware(cfg).configure()
