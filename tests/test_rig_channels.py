"""Several actuator channels on one rig of devices (edge/hardware/rig_channels.py): the
configuration of each channel's signals, one read and one write per device per cycle,
each finger's own plant through the one board, faults and venting; on the fake
libcaio.so and the loopback plants (deploy/rigs/gripper-rig.toml)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from prc_control.edge.hardware.base import R_ANGLE, HardwareError
from prc_control.edge.hardware.rig import RigHardware
from prc_control.edge.hardware.rig_channels import RigChannel
from prc_control.edge.runtime.app import EdgeApp
from prc_control.edge.runtime.config import ConfigError, load_config
from prc_control.edge.runtime.reference_buffer import parse_local_source
from prc_control.edge.runtime.supervisor import State
from tests.conftest import ROOT, run_cli
from tests.fakes.caio import FakeCaio, FakeUnavailable, build_fake_caio, fake_gripper_rig

GRIPPER = ROOT / "deploy" / "rigs" / "gripper-rig.toml"
BOARD = 0  # the fake's id of AIO000, the gripper's one board
FAST = """
[loop]
realtime = false
max_consecutive_overruns = 0
[zenoh]
enabled = false
"""
#: Each finger's own reference, 10 deg apart and far inside the 90 deg limit.
REFERENCES = ("sine:freq=0.5,min=10,max=20", "sine:freq=0.5,min=20,max=30",
              "sine:freq=0.5,min=30,max=40")


@pytest.fixture(scope="module")
def lib(tmp_path_factory) -> Path:
    try:
        return build_fake_caio(tmp_path_factory.mktemp("gripper"))
    except FakeUnavailable as exc:
        pytest.skip(str(exc))


@pytest.fixture
def fake(lib) -> FakeCaio:
    f = FakeCaio(lib)
    f.reset()
    return f


def gripper_app(tmp_path: Path, lib: Path, extra: str = "",
                source: Path = GRIPPER) -> EdgeApp:
    """The gripper on the fakes, configured and activated, every finger on its own
    reference, armed and started (not yet cycled)."""
    cfg = load_config(fake_gripper_rig(tmp_path, lib, FAST + extra, source))
    app = EdgeApp(cfg, log=lambda _m: None)
    for hw in app.hardware:
        hw.configure()
    for hw in app.hardware:
        hw.activate()
    for ch, spec in zip(app.loop.channels, REFERENCES, strict=True):
        ch.source = parse_local_source(spec, app.period_s)
    app.loop.arm()
    app.loop.start()
    return app


def run(app: EdgeApp, n: int, after_cycle=None) -> None:
    loop = app.loop
    for k in range(n):
        loop.cycle()
        if after_cycle is not None and after_cycle(k, app) is False:
            return
        for _ in range(app.hw.inner_ticks - 1):
            loop.inner_tick()


def board_ao(fake: FakeCaio) -> list[float]:
    return [fake.ao(BOARD, ch) for ch in range(6)]


def outputs(app: EdgeApp) -> list[float]:
    return [float(v) for hw in app.hardware for v in hw.output_values]


def gripper_text(*changes: tuple[str, str]) -> str:
    text = GRIPPER.read_text()
    for old, new in changes:
        assert old in text, old
        text = text.replace(old, new, 1)
    return text


# ---- configuration ----------------------------------------------------------------------
def test_the_gripper_rig_passes_check_config() -> None:
    proc = run_cli("prc-edge", "check-config", str(GRIPPER))
    assert "OK (rig hardware, prc, 200 Hz, 3 channels: finger1, finger2, finger3)" \
        in proc.stdout
    cfg = load_config(GRIPPER)
    assert list(cfg["channels"]) == ["finger1", "finger2", "finger3"]
    # each finger's presets are filled in its own table
    assert cfg["channels"]["finger2"]["signals"]["p_act"]["gain"] == 250.0


@pytest.mark.parametrize(("changes", "problem"), [
    ((('device = "bend2"\n', ""),),
     "channels.finger2.signals.angle.device: missing: every rig maps angle"),
    ((('device = "bend2"', 'device = "bent"'),),
     "channels.finger2.signals.angle.device: 'bent' is not a device of hardware.rig.devices"),
    ((("[channels.finger2.signals.actuator]\ndevice = \"board\"\nchannel = 2",
       "[channels.finger2.signals.actuator]\ndevice = \"board\"\nchannel = 0"),),
     "channels.finger2.signals.actuator: board output 0 is already "
     "channels.finger1.signals.actuator's"),
    ((("[channels.finger3.signals.reservoir]\ndevice = \"board\"\nchannel = 5",
       "[channels.finger3.signals.reservoir]\ndevice = \"board\"\nchannel = 4"),),
     "channels.finger3.signals.reservoir: board output 4 is already "
     "channels.finger3.signals.actuator's"),
    ((("[channels.finger3.signals.p_out]   # its reservoir's sealed passive PAM\n"
       "device = \"board\"\nchannel = 8",
       "[channels.finger3.signals.p_out]\ndevice = \"board\"\nchannel = 1"),),
     "channels.finger3.signals.p_out: board input 1 is already "
     "channels.finger1.signals.p_in's"),
    ((('unit = "deg"', 'unit = "kPa"'),),
     "channels.finger1.signals.angle.unit: kPa but angle is in deg"),
    ((('preset = "smc_pse540a_r06"', 'preset = "smc_x"'),),
     "channels.finger1.signals.p_act.preset: 'smc_x' is not a preset here"),
    ((('device = "bend1"\nchannel = 0', 'device = "bend1"\nchanel = 0'),),
     "channels.finger1.signals.angle.chanel: unknown key"),
    ((('[supervisor]', '[hardware.rig.signals.angle]\ndevice = "bend1"\n[supervisor]'),),
     "hardware.rig.signals.angle: unused: every channel maps its own signals"),
    ((('backend = "rig"', 'calibration = "cal.json"\nbackend = "rig"'),),
     "hardware.calibration: one file calibrates one channel's sensors"),
])
def test_a_bad_channel_signal_map_is_refused_naming_the_key(tmp_path, changes,
                                                            problem) -> None:
    path = tmp_path / "gripper.toml"
    path.write_text(gripper_text(*changes))
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert problem in str(err.value)
    proc = run_cli("prc-edge", "check-config", str(path), check=False)
    assert proc.returncode != 0 and problem in proc.stderr + proc.stdout


def test_a_channel_without_signals_uses_the_rig_table_and_only_one_may(tmp_path) -> None:
    paper = (ROOT / "deploy" / "rigs" / "paper-rig.toml").read_text()
    one = tmp_path / "one.toml"
    one.write_text(paper + "\n[channels.finger1]\n")
    cfg = load_config(one)  # the paper rig's own signals, as one named channel
    assert cfg["hardware"]["rig"]["signals"]["angle"]["device"] == "bend"
    two = tmp_path / "two.toml"
    two.write_text(paper + "\n[channels.finger1]\n[channels.finger2]\n")
    with pytest.raises(ConfigError) as err:
        load_config(two)
    assert ("channels.finger2.signals: missing: channels.finger1 maps hardware.rig.signals "
            "already") in str(err.value)


@pytest.mark.parametrize(("table", "problem"), [
    ("signals = 3", "channels.f1.signals: expected a table, got int"),
    ("controller = 3", "channels.f1.controller: expected a table, got int"),
    ('signals = {bogus = {device = "b"}}', "channels.f1.signals.bogus: unknown key"),
    ("signals = {angle = 5}", "channels.f1.signals.angle: expected a table, got int"),
])
def test_a_malformed_channel_table_is_refused_not_a_crash(tmp_path, table, problem) -> None:
    path = tmp_path / "odd.toml"
    path.write_text(f'[hardware]\nbackend = "rig"\n[hardware.rig.devices.b]\n'
                    f'backend = "contec"\n[channels.f1]\n{table}\n[channels.f2]\n')
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert problem in str(err.value)


def test_a_channel_signal_map_needs_a_rig(tmp_path) -> None:
    path = tmp_path / "sim.toml"
    path.write_text("[channels.f1.signals.angle]\ndevice = \"bend\"\n[channels.f2]\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert ("channels.f1.signals: a channel's signal map is for hardware.backend = \"rig\" "
            "(got 'sim')") in str(err.value)


def test_a_one_channel_rig_is_still_the_one_rig_hardware(tmp_path, lib) -> None:
    paper = (ROOT / "deploy" / "rigs" / "paper-rig.toml").read_text()
    path = tmp_path / "paper.toml"
    path.write_text(paper)
    cfg = load_config(path)
    assert cfg["channels"] == {}
    cfg["hardware"]["rig"]["devices"]["ai"]["library"] = str(lib)
    cfg["hardware"]["rig"]["devices"]["ao"]["library"] = str(lib)
    cfg["hardware"]["rig"]["devices"]["bend"]["bus"] = "loopback"
    from prc_control.edge.hardware import make_channel_hardware

    [hw] = make_channel_hardware(cfg, [("main", cfg)], 0.005)
    assert type(hw) is RigHardware


# ---- the shared devices in the cycle ----------------------------------------------------
def test_each_finger_tracks_its_own_reference_through_the_one_board(tmp_path, lib,
                                                                    fake) -> None:
    app = gripper_app(tmp_path, lib)
    assert all(isinstance(hw, RigChannel) for hw in app.hardware)
    angles: list[list[float]] = [[], [], []]
    mismatch: list[tuple[int, list, list]] = []

    def check(k: int, app: EdgeApp) -> None:
        if board_ao(fake) != pytest.approx(outputs(app), abs=1e-5):  # this cycle's, all
            mismatch.append((k, board_ao(fake), outputs(app)))
        for i, hw in enumerate(app.hardware):
            angles[i].append(float(hw.readings[R_ANGLE]))

    run(app, 800, check)
    assert [ch.sup.state for ch in app.loop.channels] == [State.RUNNING] * 3
    assert mismatch == []
    means = [float(np.mean(a[-400:])) for a in angles]  # the last 2 s: 1 period of 0.5 Hz
    for mean, centre in zip(means, (15.0, 25.0, 35.0), strict=True):
        assert abs(mean - centre) < 3.0, means
    # the fingers' plants draw their own noise: no two read the same angles
    assert len({round(a[-1], 6) for a in angles}) == 3
    app._vent_all()


def test_every_device_is_read_once_and_written_once_per_cycle(tmp_path, lib, fake) -> None:
    app = gripper_app(tmp_path, lib)
    run(app, 20)  # past the start
    bends = [app.hw.devices[f"bend{k}"] for k in (1, 2, 3)]
    bus_reads = [0, 0, 0]
    for i, dev in enumerate(bends):
        read = dev.bus.read

        def counted(n, i=i, read=read):
            bus_reads[i] += 1
            return read(n)
        dev.bus.read = counted
    fake.reset_log()
    cycles, ticks = 50, app.hw.inner_ticks
    run(app, cycles)
    log = fake.log()
    reads = [line for line in log if line.startswith("AioMultiAiEx")]
    writes = [line.split() for line in log if line.startswith("AioSingleAoEx")]
    # one board read and one write of all six outputs per cycle and per inner PI tick
    assert len(reads) == cycles * ticks and set(reads) == {"AioMultiAiEx 0 9"}
    assert len(writes) == 6 * cycles * ticks
    rounds = [[int(w[2]) for w in writes[i:i + 6]] for i in range(0, len(writes), 6)]
    assert all(r == [0, 1, 2, 3, 4, 5] for r in rounds)
    assert bus_reads == [cycles] * 3  # each finger's sensor: once per cycle
    app._vent_all()


def test_a_fault_on_one_finger_vents_every_valve_of_the_hand_in_that_cycle(
        tmp_path, lib, fake) -> None:
    app = gripper_app(tmp_path, lib)
    seen: dict = {}

    def fault_finger2(k: int, app: EdgeApp) -> bool:
        if k == 100:
            app.hw.devices["bend2"].bus.stopped = True
        if app.loop.channels[1].sup.state == State.FAULT:
            seen["states"] = [ch.sup.state for ch in app.loop.channels]
            seen["ao"] = board_ao(fake)
            return False
        return True

    run(app, 200, fault_finger2)
    assert seen["states"] == [State.FAULT] * 3
    assert seen["ao"] == [0.0] * 6  # every valve at the MPYE's vent voltage, this cycle
    events = list(app.loop.events)
    assert any("finger2" in e and "hardware.rig.devices.bend2 (bendlabs) input 0: no new "
               "sample" in e for e in events), events
    app._vent_all()


def test_a_device_error_faults_only_its_users_across_groups(tmp_path, lib, fake) -> None:
    # finger3 is a group of its own: finger2's sensor stops, finger3 runs on
    source = tmp_path / "thumb.toml"
    source.write_text(gripper_text(('[channels.finger3]\ngroup = "hand"',
                                    '[channels.finger3]\ngroup = "thumb"')))
    app = gripper_app(tmp_path, lib, source=source)

    def stop(k: int, app: EdgeApp) -> None:
        if k == 100:
            app.hw.devices["bend2"].bus.stopped = True

    run(app, 150, stop)
    states = [ch.sup.state for ch in app.loop.channels]
    assert states == [State.FAULT, State.FAULT, State.RUNNING]
    ao = board_ao(fake)
    assert ao[:4] == [0.0] * 4 and ao[4] > 0.0  # the thumb's valves still commanded
    # the shared board fails: every channel uses it, so every one faults, each group
    fake.fail("AioMultiAiEx", 7, 0, -1)
    run(app, 2)
    assert [ch.sup.state for ch in app.loop.channels] == [State.FAULT] * 3
    assert "AioMultiAiEx(9) failed: error 7" in app.loop.channels[2].sup.fault_detail
    fake.fail("AioMultiAiEx", 0, 0, 0)
    assert board_ao(fake) == [0.0] * 6
    app._vent_all()


def test_a_failed_board_write_faults_every_finger_and_the_board_vents(tmp_path, lib,
                                                                      fake) -> None:
    app = gripper_app(tmp_path, lib)
    run(app, 100)
    fake.fail("AioSingleAoEx", 10002, 0, 1)  # the next write of one output fails, once
    run(app, 2)
    chans = app.loop.channels
    assert [ch.sup.state for ch in chans] == [State.FAULT] * 3
    for ch in chans:  # each finger's own fault names the board: all three use it
        assert ch.sup.fault_detail.startswith("hardware.rig.devices.board (contec) output 0: "
                                              "AioSingleAoEx(0, "), ch.sup.fault_detail
    assert board_ao(fake) == [0.0] * 6
    app._vent_all()


def test_stop_and_close_vent_every_output_and_close_the_board_once(tmp_path, lib,
                                                                   fake) -> None:
    app = gripper_app(tmp_path, lib)
    run(app, 200)
    assert all(v != 0.0 for v in board_ao(fake))  # the PI drives every valve
    fake.reset_log()
    app.stop_signal = ""  # as run() sets it
    app.shutdown()
    assert board_ao(fake) == [0.0] * 6
    assert not fake.is_open(BOARD)
    log = fake.log()
    assert [line for line in log if line.startswith("AioExit")] == ["AioExit 0"]
    closing = log[log.index("AioExit 0") - 6:log.index("AioExit 0")]
    assert closing == [f"AioSingleAoEx 0 {ch} 0.0000" for ch in range(6)]  # set_safe
    assert all(hw.state.name == "FINALIZED" for hw in app.hardware)


def test_a_non_finite_command_is_refused_naming_the_channel_and_moves_nothing(
        tmp_path, lib, fake) -> None:
    app = gripper_app(tmp_path, lib)
    run(app, 50)
    before = board_ao(fake)
    view = app.hardware[0]
    with pytest.raises(HardwareError) as err:
        view._write(math.nan, 1.0)
    assert str(err.value).startswith("channels.finger1.signals.actuator: refusing "
                                     "non-finite command nan for board output 0")
    assert board_ao(fake) == before
    app._vent_all()


def test_prc_edge_vent_vents_every_finger_on_the_board(tmp_path, lib, fake) -> None:
    import argparse
    import ctypes

    from prc_control.edge.runtime.cli import _vent

    ident = ctypes.c_short(-1)
    fake.lib.AioInit(b"AIO000", ctypes.byref(ident))
    fake.lib.AioSingleAoEx.argtypes = [ctypes.c_short, ctypes.c_short, ctypes.c_float]
    for ch in range(6):
        fake.lib.AioSingleAoEx(ident, ch, 3.0)  # every valve open, as a crashed run left it
    fake.lib.AioExit(ident)
    assert board_ao(fake) == [3.0] * 6
    path = fake_gripper_rig(tmp_path, lib, FAST)
    assert _vent(argparse.Namespace(config=str(path))) == 0
    assert board_ao(fake) == [0.0] * 6
    assert not fake.is_open(BOARD)


def test_a_one_actuator_tool_refuses_the_shared_rig_naming_why(tmp_path, lib) -> None:
    from prc_control.edge.hardware import make_hardware

    cfg = load_config(fake_gripper_rig(tmp_path, lib, FAST))
    with pytest.raises(HardwareError) as err:
        make_hardware(cfg, 0.005)
    assert str(err.value).startswith("channels.finger1.signals: the channels share one rig")
