"""The learned-state file: round trip, refusals (mismatch, corrupt, old version), and
atomic replacement (a kill during a save leaves a usable file)."""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

from prc_control.edge.control import learned_state as LS
from prc_control.edge.control.controller import Controller, ControllerConfig
from prc_control.host.simulate import experiment as ex
from prc_control.shared import references as refs


def _trained(config: ControllerConfig, steps: int = 400) -> Controller:
    ctrl = Controller(config)
    ref = refs.windowed(refs.sine_deg(steps, 0.5, 10.0, 50.0), config.lookahead)
    for k in range(steps):
        ctrl.step(ref[k:k + config.lookahead + 1], 20.0 + 0.01 * k, 150.0 + 0.1 * k)
    return ctrl


def test_round_trip_restores_every_learned_value(tmp_path):
    config = ex.controller_config("prc")
    ctrl = _trained(config)
    path = LS.save(tmp_path, "edge-1", config, ctrl.arena.copy(), ctrl.ints.copy(), "stop")
    fresh = Controller(config)
    assert not np.array_equal(fresh.weights, ctrl.weights)
    header = LS.load_into(fresh, path)
    assert header["reason"] == "stop" and header["steps"] == 400
    np.testing.assert_array_equal(fresh.arena, ctrl.arena)
    np.testing.assert_array_equal(fresh.ints, ctrl.ints)
    # and the two step identically from here
    window = np.full(config.lookahead + 1, 30.0)
    assert fresh.step(window, 25.0, 160.0) == ctrl.step(window, 25.0, 160.0)
    assert LS.find(tmp_path, "edge-1", config) == path
    assert [e["file"] for e in LS.listing(tmp_path, "edge-1")] == [path.name]
    assert LS.clear(tmp_path, "edge-1") == [path.name] and not path.exists()


def test_another_configuration_is_refused_naming_the_file(tmp_path):
    config = ex.controller_config("prc")
    ctrl = _trained(config, 100)
    path = LS.save(tmp_path, "edge-1", config, ctrl.arena.copy(), ctrl.ints.copy())
    other = Controller(config.replace(kp=0.02))
    with pytest.raises(LS.StateRefused, match=f"{path}: belongs to configuration"):
        LS.load_into(other, path)
    assert LS.find(tmp_path, "edge-1", other.config) is None


@pytest.mark.parametrize("damage", ["flip", "truncate", "garbage"])
def test_a_corrupt_file_is_refused(tmp_path, damage):
    config = ex.controller_config("linear")
    ctrl = _trained(config, 100)
    path = LS.save(tmp_path, "edge-1", config, ctrl.arena.copy(), ctrl.ints.copy())
    data = bytearray(path.read_bytes())
    if damage == "flip":
        data[len(data) // 2] ^= 0x40
    elif damage == "truncate":
        data = data[:len(data) - 100]
    else:
        data = bytearray(b"not a state file at all" * 4)
    path.write_bytes(bytes(data))
    reason = "not a learned-state file" if damage == "garbage" else "corrupt"
    before = ctrl.arena.copy()
    with pytest.raises(LS.StateRefused, match=f"{path}: {reason}"):
        LS.load_into(ctrl, path)
    np.testing.assert_array_equal(ctrl.arena, before)  # nothing half-loaded


def test_an_old_format_version_is_refused(tmp_path):
    config = ex.controller_config("linear")
    ctrl = _trained(config, 100)
    data = bytearray(LS.encode(config, ctrl.arena, ctrl.ints, "edge-1"))
    struct.pack_into("<I", data, 8, 0)  # version 0, checksum recomputed: a valid old file
    body = bytes(data[:-32])
    import hashlib
    path = tmp_path / LS.file_name("edge-1", config)
    path.write_bytes(body + hashlib.sha256(body).digest())
    with pytest.raises(LS.StateRefused, match="format version 0, this edge reads version 1"):
        LS.read(path, config)


_SAVER = """
import sys, numpy as np
from prc_control.edge.control import learned_state as LS
from prc_control.edge.control.controller import Controller, ControllerConfig
config = ControllerConfig(method="esn", esn_size=400)
ctrl = Controller(config)
i = 0
while True:
    ctrl.arena[ctrl.arena.shape[0] // 2] = float(i)
    LS.save(sys.argv[1], "edge-1", config, ctrl.arena, ctrl.ints, str(i))
    i += 1
    if i == 1:
        print("saved", flush=True)
"""


def test_a_kill_during_a_save_leaves_a_usable_file(tmp_path):
    config = ControllerConfig(method="esn", esn_size=400)  # a ~1.7 MB file: saves take time
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    seen = set()
    for delay_s in (0.05, 0.13, 0.21, 0.3, 0.42):
        proc = subprocess.Popen([sys.executable, "-c", _SAVER, str(tmp_path)],
                                stdout=subprocess.PIPE, env=env)
        assert proc.stdout.readline().strip() == b"saved"
        time.sleep(delay_s)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        path = LS.find(tmp_path, "edge-1", config)
        header, _, _ = LS.read(path, config)  # never refused: the old or the new file
        seen.add(header["reason"])
    assert len(seen) > 1  # the kills fell on different saves


@pytest.mark.parametrize("fault, kept", [("DRIVER_LOST", True), ("REFERENCE_UNDERRUN", True),
                                         ("SENSOR_STUCK", False), ("RLS_DIVERGED", False)])
def test_a_run_ended_by_a_fault_is_kept_only_when_the_fault_spares_the_readout(
        tmp_path, fault, kept):
    from prc_control.edge.runtime.learned import LearnedStore

    store = LearnedStore({"state_dir": str(tmp_path), "warm_start": True,
                          "save_interval_s": 0.0}, "t1", log=lambda *_: None)
    ctrl = _trained(ex.controller_config("prc"))
    store.tick(ctrl, "RUNNING")
    store.tick(ctrl, "FAULT", fault)
    store.tick(ctrl, "FAULT", fault)  # a latched fault saves once, on entry
    store.close(None)
    files = list(tmp_path.glob("*.prcstate"))
    assert len(files) == (1 if kept else 0)
    if kept:
        fresh = Controller(ctrl.config)
        assert LS.load_into(fresh, files[0])["reason"] == f"fault {fault}"
        np.testing.assert_array_equal(fresh.arena, ctrl.arena)


def test_an_empty_state_dir_means_systemds_state_directory_or_nothing(tmp_path):
    from prc_control.edge.runtime.learned import state_directory

    assert state_directory(str(tmp_path / "x"), {"STATE_DIRECTORY": "/elsewhere"}) \
        == tmp_path / "x"
    assert state_directory("", {"STATE_DIRECTORY": f"{tmp_path}:/second"}) == tmp_path
    assert state_directory("", {}) is None
