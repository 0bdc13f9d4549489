"""The fast cycle computes what the plain parts compute: arena views, the plant run ahead."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from prc_control.edge.control import kernel as K
from prc_control.edge.control.controller import Controller, ControllerConfig
from prc_control.edge.control.linalg import aligned_copy
from prc_control.edge.hardware.sim import SimHardware
from prc_control.edge.runtime.app import EdgeApp
from prc_control.edge.runtime.config import load_config
from prc_control.edge.runtime.supervisor import State
from prc_control.edge.runtime.telemetry import F

BASE = load_config(None)
TIMING = [F[name] for name in ("lateness_us", "compute_us", "t_wall_s")]


@pytest.mark.parametrize("method", ["prc", "esn", "esn2", "linear"])
def test_arena_step_is_bitwise_the_step_on_separate_arrays(method):
    config = ControllerConfig(method=method, lookahead=20, esn_size=30)
    c = Controller(config)
    separate = {name: aligned_copy(a, a.dtype) for name, a in c.arrays.items()}
    args = tuple(separate[name] for name in K.STATE_ORDER)
    rng = np.random.default_rng(3)
    for k in range(300):
        window = 30.0 + 10.0 * np.sin(0.01 * (k + np.arange(21)))
        y, p = 28.0 + rng.normal(), 150.0 + 5.0 * rng.normal()
        u_arena = K.arena_step(c.arena, c.ints, window, y, p)
        u_sep = K.controller_step(*args, window, y, p)
        assert u_arena == u_sep, f"step {k}"
    for name, a in c.arrays.items():
        assert np.array_equal(a, separate[name]), name
        assert np.shares_memory(a, c.ints if name == "cnt" else c.arena) or a.size == 0, name


def make_sim(seed=4):
    sim = dict(BASE["hardware"]["sim"], seed=seed, faults=[])
    hw = SimHardware(sim, 1.0 / BASE["loop"]["rate_hz"])
    hw.configure()
    hw.activate()
    return hw


def test_plant_run_ahead_reads_bitwise_what_the_read_would_integrate():
    ahead, lazy = make_sim(), make_sim()
    for k in range(600):
        cmd = (120.0 + 100.0 * np.sin(0.02 * k), 200.0 + 150.0 * np.cos(0.013 * k))
        for hw in (ahead, lazy):
            hw.write(*cmd)
        ahead.advance()
        ahead.advance()  # idempotent until the next read
        a, b = ahead.read(), lazy.read()
        assert np.array_equal(a, b), f"period {k}: {a} != {b}"
    assert ahead.t_s == lazy.t_s and ahead.cycles == lazy.cycles == 600


def make_loop(skip_advance: bool):
    cfg = copy.deepcopy(BASE)
    cfg["loop"]["realtime"] = False
    cfg["loop"]["prewarm"] = False
    cfg["zenoh"]["enabled"] = False
    app = EdgeApp(cfg, reference="sine:freq=0.5,min=10,max=50", log=lambda _m: None)
    app.hw.configure()
    app.hw.activate()
    if skip_advance:
        app.hw.advance = lambda: None
    app.loop.arm()
    app.loop.start()
    return app.loop


def test_loop_telemetry_does_not_depend_on_where_the_plant_is_integrated():
    runs = []
    for skip in (False, True):
        loop = make_loop(skip)
        for _ in range(800):
            loop.cycle()
        assert loop.sup.state == State.RUNNING
        t = loop.tel.latest(loop.tel.written)
        t[:, TIMING] = 0.0
        runs.append(t)
    assert runs[0].shape == (800, len(F))
    assert np.array_equal(runs[0], runs[1], equal_nan=True)  # ref_rx_wall_s is NaN (local)
    # and the controller did something: the command follows the reference
    assert np.ptp(runs[0][:, F["command_kpa"]]) > 50.0
