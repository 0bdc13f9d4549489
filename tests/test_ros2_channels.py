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
