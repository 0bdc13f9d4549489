"""ROS 2 for an edge of several channels: the joint names, the messages of several joints
(against rosbags, an independent CDR implementation) and a trajectory made a reference
per channel."""

from __future__ import annotations

import types

import numpy as np
import pytest

from prc_control.edge.runtime import ros2_joints as J
from prc_control.edge.runtime import ros2_trajectory as RT
from prc_control.edge.runtime.config import ConfigError, load_config
from prc_control.edge.runtime.supervisor import State
from prc_control.shared import protocol as P
from prc_control.shared.ros2 import messages as M
from prc_control.shared.ros2 import names as N
from tests.ros2_types import make_typestore

ROS2 = '[ros2]\nenabled = true\n'


def _same_bytes(ts, ours: bytes, type_name: str):
    msg = ts.deserialize_cdr(ours, type_name)
    assert bytes(ts.serialize_cdr(msg, type_name, little_endian=True)) == ours
    return msg


def test_a_joint_per_channel_its_name_or_its_joint_key_and_bend_without_channels():
    assert N.joint_names({}) == ("bend",)
    assert N.joint_names({"finger1": {}, "finger2": {"joint": "thumb"}, "f3": {}}) == \
        ("finger1", "thumb", "f3")


def test_a_config_of_three_channels_with_ros2_loads_and_joint_keys_are_checked(tmp_path):
    path = tmp_path / "edge.toml"
    path.write_text(ROS2 + '[channels.a]\n[channels.b]\njoint = "b_bend"\n[channels.c]\n')
    cfg = load_config(path)
    assert N.joint_names(cfg["channels"]) == ("a", "b_bend", "c")
    cases = {
        '[channels.a]\njoint = "b"\n[channels.b]\n':
            "channels.b: joint 'b' is channel a's already",
        '[channels.a]\njoint = "2nd"\n[channels.b]\n':
            "channels.a.joint: joint '2nd' is not a ROS name",
        '[channels.finger-1]\n[channels.b]\n':
            "channels.finger-1: joint 'finger-1' is not a ROS name (letters, digits and '_', "
            "not starting with a digit) (set channels.finger-1.joint to one)",
        '[channels.a]\njoint = 3\n[channels.b]\n': "channels.a.joint: joint 3 is not a ROS",
    }
    for text, problem in cases.items():
        path.write_text(ROS2 + text)
        with pytest.raises(ConfigError) as exc:
            load_config(path)
        assert problem in str(exc.value), str(exc.value)
    path.write_text('[channels.finger-1]\n[channels.b]\n')  # no ROS 2: no joint to name
    assert list(load_config(path)["channels"]) == ["finger-1", "b"]


def test_a_joint_state_of_three_joints_is_what_rosbags_reads_and_writes():
    ts = make_typestore("jazzy")
    joints = ("finger1", "finger2", "finger3")
    rows = np.zeros((6, 24))
    rows[:, 4] = [10.0, 20.0, 30.0, 11.0, 21.0, 31.0]  # angle_deg of two cycles
    cycles = J.cycles_of(rows, 3)
    payload = M.joint_state(7.5, joints, np.radians(cycles[-1][:, 4]))
    msg = _same_bytes(ts, payload, M.JOINT_STATE)
    assert msg.name == list(joints)
    assert msg.position.tolist() == np.radians([11.0, 21.0, 31.0]).tolist()
    assert msg.velocity.shape == (0,) and msg.effort.shape == (0,)
    one = M.joint_state(7.5, ("bend",), np.radians(cycles[-1][:1, 4]))
    assert one == M.joint_state(7.5, ("bend",), [float(np.radians(11.0))])  # as before
    with pytest.raises(ValueError, match="not whole cycles of 3 channels"):
        J.cycles_of(rows[:5], 3)


def _channel(name: str, state=State.RUNNING, k_ref=100, lookahead=5, lo=-10.0, hi=90.0):
    sup = types.SimpleNamespace(state=state, fault=types.SimpleNamespace(name="NONE"),
                                fault_detail="", angle_min=lo, angle_max=hi)
    config = types.SimpleNamespace(lookahead=lookahead, method="prc", kp=0.1, kd=0.01)
    return types.SimpleNamespace(name=name, group="hand", sup=sup, k_ref=k_ref,
                                 ctrl=types.SimpleNamespace(config=config))


def _loop(state=State.ARMED, channels=None):
    chans = channels or [_channel("ch1"), _channel("ch2", k_ref=101), _channel("ch3")]
    return types.SimpleNamespace(sup=types.SimpleNamespace(state=state), channels=chans,
                                 period_s=0.005, k_ref=chans[0].k_ref)


def test_diagnostics_carry_the_body_then_one_status_per_joint_as_rosbags_reads_them():
    ts = make_typestore("jazzy")
    loop = _loop()
    loop.channels[1].sup.state = State.FAULT
    loop.channels[1].sup.fault = types.SimpleNamespace(name="SENSOR_RANGE")
    statuses = J.joint_statuses(loop, "edge_1", "edge-1", ("a", "b", "c"))
    body = M.diagnostic_status(M.DIAG_ERROR, "edge_1: controller", "FAULT", "edge-1", {})
    msg = _same_bytes(ts, M.diagnostic_array(1.0, [body, *statuses]), M.DIAGNOSTIC_ARRAY)
    assert [s.name for s in msg.status] == ["edge_1: controller", "edge_1: joint a",
                                            "edge_1: joint b", "edge_1: joint c"]
    assert [s.level for s in msg.status] == [2, 0, 2, 0]
    values = {v.key: v.value for v in msg.status[2].values}
    assert values["channel"] == "ch2" and values["fault"] == "SENSOR_RANGE"
    assert values["ref_index"] == "101"


JOINTS = ("a", "b", "c")


def _traj(names=("c", "a", "b"), points=((0.0, [0.3, 0.1, 0.2]), (1.0, [0.6, 0.4, 0.5]))):
    return M.decode_trajectory(M.joint_trajectory(list(names), list(points)))


def test_each_joint_becomes_its_channel_s_reference_whatever_the_order_of_the_names():
    chunks = [P.decode_reference(m) for m in RT.place_joints(_traj(), _loop(), JOINTS)]
    assert [c.channel for c in chunks] == ["ch1", "ch2", "ch3"]
    grid = np.arange(201) * 0.005
    for chunk, (p0, p1) in zip(chunks, ((0.1, 0.4), (0.2, 0.5), (0.3, 0.6)), strict=True):
        assert chunk.start == 0 and chunk.end == 201
        assert np.allclose(chunk.samples, np.degrees(np.interp(grid, [0, 1], [p0, p1])))


def test_while_running_each_channel_s_reference_goes_after_its_own_lookahead():
    loop = _loop(State.RUNNING, [_channel("ch1", k_ref=100, lookahead=5),
                                 _channel("ch2", k_ref=101, lookahead=5),
                                 _channel("ch3", k_ref=100, lookahead=20)])
    starts = [P.decode_reference(m).start for m in RT.place_joints(_traj(), loop, JOINTS)]
    assert starts == [106, 107, 121]


@pytest.mark.parametrize(("names", "points", "cause", "text"), [
    (("a", "b", "c", "elbow"), ((0.0, [0.1, 0.2, 0.3, 0.4]),), "unknown_field",
     "['elbow'] not joints of this edge (a, b, c)"),
    (("a", "c"), ((0.0, [0.1, 0.3]),), "missing_field",
     "no ['b']: every joint of this edge is required"),
    (("a", "b", "c"), ((0.0, [0.1, 0.2, 0.3]), (1.0, [0.1, float("nan"), 0.3])),
     "non_finite", "joint 'b' has a position that is not finite"),
    (("a", "b", "c"), ((0.0, [0.1, 0.2, 0.3]), (1.0, [0.1, 0.2, 1.0])), "range",
     "joint 'c' reaches 17.1887..57.2958 deg, outside channel ch3's [-10, 50]"),
])
def test_a_bad_trajectory_is_refused_whole_naming_the_joint(names, points, cause, text):
    loop = _loop(channels=[_channel("ch1"), _channel("ch2"), _channel("ch3", hi=50.0)])
    with pytest.raises(M.MessageError) as exc:
        RT.place_joints(_traj(names, points), loop, JOINTS)
    assert exc.value.cause == cause and text in str(exc.value), str(exc.value)


def test_a_trajectory_is_refused_outside_armed_and_running_on_several_channels_too():
    for state in (State.VENTED, State.FAULT):
        with pytest.raises(M.MessageError) as exc:
            RT.place_joints(_traj(), _loop(state), JOINTS)
        assert exc.value.cause == "range" and "arm first" in str(exc.value)


def test_one_declared_channel_keeps_one_message_without_a_channel_field():
    traj = _traj(("finger1",), ((0.0, [0.1]), (1.0, [0.2])))
    chunk = P.decode_reference(RT.place(traj, _loop(), 50, ("finger1",)))
    assert chunk.channel is None and chunk.samples.shape == (201,)
    with pytest.raises(M.MessageError) as exc:
        RT.place(_traj(("bend",), ((0.0, [0.1]),)), _loop(), 50, ("finger1",))
    assert exc.value.cause == "unknown_field"


class _Pub:
    def __init__(self) -> None:
        self.payloads: list[bytes] = []

    def put(self, payload: bytes, attachment: bytes) -> None:
        self.payloads.append(payload)


def _participant(n_channels: int, joint_states: str):
    """The real participant's publishing over a real telemetry ring, its puts captured
    (no session: ``pubs`` are stand-ins)."""
    from prc_control.edge.runtime.config import defaults
    from prc_control.edge.runtime.ros2 import Ros2Participant
    from prc_control.edge.runtime.telemetry import TelemetryRing

    cfg = defaults()
    cfg["ros2"]["joint_states"] = joint_states
    cfg["channels"] = {f"ch{i + 1}": {} for i in range(n_channels)} if n_channels > 1 else {}
    loop = types.SimpleNamespace(tel=TelemetryRing(4096), next_wake_s=float("inf"),
                                 spin_s=0.0, channels=[None] * n_channels)
    p = Ros2Participant(cfg, types.SimpleNamespace(loop=loop))
    p.pubs = {topic: [_Pub(), bytes(16), 0] for topic in
              ("joint_states", "telemetry", *J.pressure_topics(p.joints))}
    return p, loop.tel


def _write_cycles(tel, n_cycles: int, n_channels: int) -> None:
    for _ in range(n_cycles):
        cycle = tel.written // n_channels
        for ch in range(n_channels):
            row = tel.row_at(tel.written + ch)
            row[:] = 0.0
            row[0], row[4], row[9], row[23] = cycle, cycle + 0.1 * ch, 100.0 + ch, ch
        tel.commit(n_channels)


def test_the_participant_publishes_a_joint_state_per_cycle_of_every_joint_from_its_rows():
    ts = make_typestore("jazzy")
    p, tel = _participant(3, "cycle")
    _write_cycles(tel, 5, 3)
    p._publish_rows()
    states = [ts.deserialize_cdr(b, M.JOINT_STATE) for b in p.pubs["joint_states"][0].payloads]
    assert [s.name for s in states] == [["ch1", "ch2", "ch3"]] * 5
    for cycle, s in enumerate(states):
        assert s.position.tolist() == np.radians([cycle, cycle + 0.1, cycle + 0.2]).tolist()
    pressures = [ts.deserialize_cdr(p.pubs[f"ch{i}/reservoir_pressure"][0].payloads[0],
                                    M.FLUID_PRESSURE) for i in (1, 2, 3)]
    assert [(f.header.frame_id, f.fluid_pressure) for f in pressures] == [
        ("edge_1/ch1", 100e3), ("edge_1/ch2", 101e3), ("edge_1/ch3", 102e3)]
    tel_msg = ts.deserialize_cdr(p.pubs["telemetry"][0].payloads[0], M.MULTI_ARRAY)
    assert tel_msg.layout.dim[0].size == 15  # every channel's rows


def test_a_participant_far_behind_skips_whole_cycles_and_counts_them():
    from prc_control.edge.runtime.ros2 import MAX_CYCLES_PER_WAKE

    p, tel = _participant(3, "batch")
    _write_cycles(tel, MAX_CYCLES_PER_WAKE + 7, 3)
    p._publish_rows()
    assert p.rows_skipped == 7
    ts = make_typestore("jazzy")
    (state,) = [ts.deserialize_cdr(b, M.JOINT_STATE) for b in p.pubs["joint_states"][0].payloads]
    last = MAX_CYCLES_PER_WAKE + 6
    assert state.position.tolist() == np.radians([last, last + 0.1, last + 0.2]).tolist()
    tel_msg = ts.deserialize_cdr(p.pubs["telemetry"][0].payloads[0], M.MULTI_ARRAY)
    rows = tel_msg.data.reshape(tel_msg.layout.dim[0].size, -1)
    assert rows.shape[0] == 3 * MAX_CYCLES_PER_WAKE and rows[0, 0] == 7 and rows[0, 23] == 0


def test_one_channel_publishes_what_it_always_did():
    p, tel = _participant(1, "batch")
    assert p.joints == ("bend",) and p._pressure == (("reservoir_pressure", "edge_1"),)
    _write_cycles(tel, 10, 1)
    p._publish_rows()
    ts = make_typestore("jazzy")
    (js,) = [ts.deserialize_cdr(b, M.JOINT_STATE) for b in p.pubs["joint_states"][0].payloads]
    assert js.name == ["bend"] and js.position.tolist() == [float(np.radians(9.0))]
    (fp,) = [ts.deserialize_cdr(b, M.FLUID_PRESSURE)
             for b in p.pubs["reservoir_pressure"][0].payloads]
    assert (fp.header.frame_id, fp.fluid_pressure) == ("edge_1", 100e3)
