"""Several actuator channels in one loop: configuration, one cycle's phases, group faults."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from prc_control.edge.runtime.app import EdgeApp
from prc_control.edge.runtime.channels import DEFAULT_NAME, apply_shorthand, channel_specs
from prc_control.edge.runtime.config import ConfigError, load_config
from prc_control.edge.runtime.supervisor import Fault, State
from prc_control.edge.runtime.telemetry import F
from prc_control.shared import seeds

BASE = load_config(None)
SINE = "sine:freq=0.2,min=10,max=40"


def make_app(channels: dict, reference: str = SINE, **sections) -> EdgeApp:
    """An edge of ``channels`` (a [channels] table) on the sim backend, armed and
    started on a local reference, the loop driven by the test."""
    cfg = copy.deepcopy(BASE)
    cfg["loop"]["realtime"] = False
    cfg["loop"]["prewarm"] = False
    cfg["zenoh"]["enabled"] = False
    for name, values in sections.items():
        cfg[name].update(values)
    cfg["channels"] = channels
    app = EdgeApp(cfg, reference=reference, log=lambda _m: None)
    for hw in app.hardware:
        hw.configure()
        hw.activate()
    assert app.loop.arm() is None and app.loop.start() is None
    return app


def run(app: EdgeApp, cycles: int) -> np.ndarray:
    for _ in range(cycles):
        app.loop.cycle()
    tel = app.loop.tel
    return tel.latest(tel.written)


def write(tmp_path, text: str):
    path = tmp_path / "edge.toml"
    path.write_text(text)
    return path


# ---- configuration -----------------------------------------------------------------------
def test_no_channels_table_is_one_channel_edge_unchanged():
    specs = channel_specs(BASE)
    assert [(s.name, s.index) for s in specs] == [(DEFAULT_NAME, 0)]
    assert specs[0].cfg is BASE  # the edge's own configuration, not a copy


def test_channel_overrides_apply_to_that_channel_only(tmp_path):
    cfg = load_config(write(tmp_path, """
[channels.finger1]
group = "hand"
[channels.finger2.controller]
kp = 0.03
[channels.finger2.supervisor]
angle_max_deg = 70.0
[channels.finger3.sim]
seed = 42
"""))
    specs = channel_specs(cfg)
    assert [s.name for s in specs] == ["finger1", "finger2", "finger3"]
    assert [s.group for s in specs] == ["hand", "body", "body"]
    assert specs[1].cfg["controller"]["kp"] == 0.03
    assert specs[0].cfg["controller"]["kp"] == specs[2].cfg["controller"]["kp"] == 0.01
    assert specs[1].cfg["supervisor"]["angle_max_deg"] == 70.0
    assert specs[0].cfg["supervisor"]["angle_max_deg"] == BASE["supervisor"]["angle_max_deg"]
    base_seed = cfg["hardware"]["sim"]["seed"]
    assert specs[0].cfg["hardware"]["sim"]["seed"] == base_seed  # channel 0 keeps it
    assert specs[1].cfg["hardware"]["sim"]["seed"] == seeds.channel_seed(base_seed, 1)
    assert specs[1].cfg["hardware"]["sim"]["seed"] != base_seed
    assert specs[2].cfg["hardware"]["sim"]["seed"] == 42


@pytest.mark.parametrize("text,expected", [
    ('[channels.f1]\ngroup = "a b"\n', "channels.f1.group: 'a b'"),
    ("[channels.f1.controller]\nkpp = 1.0\n", "channels.f1.controller.kpp: unknown key"),
    ("[channels.f1.supervisor]\nangle_min_deg = 100.0\n",
     "channels.f1: supervisor.angle_min_deg must be < supervisor.angle_max_deg"),
    ("[channels.f1]\nvalves = 1\n", "channels.f1.valves: unknown key"),
    ('[channels."f 1"]\n', "channels.f 1: channel name 'f 1'"),
    ('[hardware]\nbackend = "iio"\n[channels.f1]\n', 'need hardware.backend = "sim"'),
    ("[channels.f1.controller]\nkp = -1.0\n", "channels.f1.controller.kp: -1.0 is out of range"),
])
def test_bad_channel_tables_are_named_in_the_error(tmp_path, text, expected):
    with pytest.raises(ConfigError) as err:
        load_config(write(tmp_path, text))
    assert expected in str(err.value)


def test_channels_shorthand_names_channels_and_refuses_a_file_that_has_some():
    cfg = copy.deepcopy(BASE)
    apply_shorthand(cfg, 3)
    assert [s.name for s in channel_specs(cfg)] == ["ch1", "ch2", "ch3"]
    with pytest.raises(ValueError, match="declares its channels already"):
        apply_shorthand(cfg, 2)
    with pytest.raises(ValueError, match=r"--channels 0: must be in \[1, 64\]"):
        apply_shorthand(copy.deepcopy(BASE), 0)


# ---- one loop ---------------------------------------------------------------------------
def test_every_channel_learns_on_its_own_plant_in_one_loop():
    app = make_app({"f1": {}, "f2": {}, "f3": {}})
    t = run(app, 1500)
    assert t.shape[0] == 3 * 1500  # a row per channel per cycle
    ch = t[:, F["channel"]]
    assert np.array_equal(ch[:6], [0, 1, 2, 0, 1, 2])
    errors = []
    for i in range(3):
        mine = t[ch == i]
        assert np.array_equal(mine[:, F["cycle"]], np.arange(1500))
        assert mine[-1, F["rls_updates"]] > 1000  # each readout learned
        late = mine[750:]
        errors.append(np.sqrt(np.mean((late[:, F["ref_deg"]] - late[:, F["angle_deg"]]) ** 2)))
    assert all(e < 5.0 for e in errors), errors
    # Each channel's plant has its own noise: the angles differ between channels.
    angles = [t[ch == i][:, F["angle_deg"]] for i in range(3)]
    assert not np.array_equal(angles[0], angles[1])


def test_first_channel_of_many_runs_as_the_one_channel_edge_does():
    one = run(make_app({}), 600)
    many = run(make_app({"a": {}, "b": {}}), 600)
    first = many[many[:, F["channel"]] == 0]
    same = [F[n] for n in ("angle_deg", "u_ff_kpa", "u_fb_kpa", "command_kpa", "p_out_kpa",
                           "rls_updates")]
    assert np.array_equal(one[:, same], first[:, same])


def test_a_coupled_channel_senses_its_body_and_still_learns_to_track():
    app = make_app({"a": {"sim": {"coupling": 0.3}}, "b": {}, "c": {"group": "other"}})
    t = run(app, 1500)
    a, b, c = app.hardware
    assert a.body == (b,)  # its group's other plant, not another group's
    assert b.body == () and c.body == ()
    # One more reading, outside the loop: every plant holds the same instant's state.
    angle_a, angle_b = a.read()[0], b.read()[0]
    assert abs(b.true_angle_deg) > 10.0  # the body is bent: the coupling can show
    assert angle_a - a.true_angle_deg == pytest.approx(0.3 * b.true_angle_deg, abs=0.5)
    assert angle_b - b.true_angle_deg == pytest.approx(0.0, abs=0.5)  # b is not coupled
    ch = t[:, F["channel"]]
    late = t[(ch == 0) & (t[:, F["cycle"]] >= 750)]
    rmse = np.sqrt(np.mean((late[:, F["ref_deg"]] - late[:, F["angle_deg"]]) ** 2))
    assert rmse < 5.0, rmse  # the learner took the body's share into its model


@pytest.mark.parametrize("text,expected", [
    ("[hardware.sim]\ncoupling = 0.2\n", "this edge has one channel"),
    ('[channels.a]\ngroup = "x"\n[channels.a.sim]\ncoupling = 0.2\n[channels.b]\n',
     "channels.a: hardware.sim.coupling: group 'x' has no other channel"),
    ("[channels.a.sim]\ncoupling = 0.7\n[channels.b]\n",
     "channels.a.sim.coupling: 0.7 is out of range"),
])
def test_a_coupling_without_a_body_to_couple_to_is_refused(tmp_path, text, expected):
    with pytest.raises(ConfigError) as err:
        load_config(write(tmp_path, text))
    assert expected in str(err.value)


def test_a_fault_on_one_channel_vents_its_whole_group_in_the_same_cycle():
    app = make_app({"finger1": {"group": "hand"},
                    "finger2": {"group": "hand", "sim": {"faults": ["angle_high@1.0"]}},
                    "finger3": {"group": "hand"}})
    t = run(app, 400)
    loop = app.loop
    assert loop.sup.state == State.FAULT and loop.sup.fault == Fault.SENSOR_RANGE
    assert loop.body.fault_channel == "finger2" and loop.body.fault_group == "hand"
    assert loop.sup.fault_detail.startswith("channel finger2: bend angle")
    for ch in loop.channels:
        assert ch.sup.state == State.FAULT
    assert "channel finger2 faulted (SENSOR_RANGE" in loop.channels[0].sup.fault_detail
    ch = t[:, F["channel"]]
    cycles = [t[(ch == i) & (t[:, F["state"]] == State.FAULT)][0, F["cycle"]]
              for i in range(3)]
    assert cycles[0] == cycles[1] == cycles[2]  # every finger faulted in one cycle
    first = t[t[:, F["cycle"]] == cycles[0]]
    assert np.all(first[:, F["command_kpa"]] == 0.0)  # ... and was vented in it
    assert np.all(first[:, F["p_in_cmd_kpa"]] == 0.0)
    assert loop.sup.faults_total == 1  # one fault, that the group followed
    assert any("channel finger2: FAULT SENSOR_RANGE" in e for e in loop.events)


def test_a_fault_in_one_group_leaves_another_group_running():
    app = make_app({"left": {"group": "left", "sim": {"faults": ["angle_high@1.0"]}},
                    "right": {"group": "right"}})
    run(app, 400)
    left, right = app.loop.channels
    assert left.sup.state == State.FAULT
    assert right.sup.state == State.RUNNING
    assert app.loop.sup.state == State.FAULT  # the body reports the fault
    assert app.loop.sup.reset() is None  # reset clears it and vents the running group
    assert [ch.sup.state for ch in app.loop.channels] == [State.VENTED, State.VENTED]


def test_body_commands_act_on_every_channel():
    app = make_app({"a": {}, "b": {}})
    run(app, 50)
    sup = app.loop.sup
    assert sup.stop() is None
    assert [ch.sup.state for ch in app.loop.channels] == [State.ARMED, State.ARMED]
    assert sup.start() is None and sup.disarm() is None
    assert [ch.sup.state for ch in app.loop.channels] == [State.VENTED, State.VENTED]
    app.loop.channels[1].sup.arm()
    assert "channel a is VENTED" in app.loop.start()  # all or none
    sup.trip(Fault.DRIVER_LOST, "the driving session is gone")
    assert [ch.sup.fault for ch in app.loop.channels] == [Fault.DRIVER_LOST] * 2
    assert sup.faults_total == 1 and sup.fault_channel == ""
    run(app, 1)
    assert all(ch.out[0] == 0.0 for ch in app.loop.channels)


def test_a_finished_reference_ends_the_run_when_every_channel_has_finished():
    app = make_app({"a": {}, "b": {}}, reference="step:at=0.5,low=10,high=20,duration=1.0")
    app.loop.exit_when_done = True
    run(app, 300)
    assert app.loop.stop_requested and app.loop.completed_runs == 1
    assert [ch.completed_runs for ch in app.loop.channels] == [1, 1]
