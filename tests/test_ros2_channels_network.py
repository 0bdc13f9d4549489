"""A real ``prc-edge run --channels 3`` with ``[ros2]`` on, a router of the test's own and
the independent participant of tests/ros2_peer.py (CDR and hashes from rosbags): a joint
per channel on the graph (docs/ros2.md, "Several joints")."""

from __future__ import annotations

import contextlib
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest
import zenoh

from prc_control.host.net.client import EdgeClient, open_session
from prc_control.shared import protocol as P
from prc_control.shared.endpoints import free_port
from prc_control.shared.telemetry import F
from tests.conftest import ROOT
from tests.edges import wait_ready
from tests.ros2_peer import Ros2Peer
from tests.test_ros2_network import EDGE, JS, TRAJ, _call, _router, _stop, _trajectory, _wait

JOINTS = ("ch1", "ch2", "ch3")
MULTI, PRESSURE, DIAG, LOG = ("std_msgs/msg/Float64MultiArray", "sensor_msgs/msg/FluidPressure",
                              "diagnostic_msgs/msg/DiagnosticArray", "rcl_interfaces/msg/Log")
#: Each channel's reference, deg: 15 deg apart, 35 deg or more inside the limits
#: (-10, 90): an untrained controller overshoots.
CENTRE_DEG = {"ch1": 20.0, "ch2": 35.0, "ch3": 50.0}


@pytest.fixture(scope="module")
def grip(tmp_path_factory):
    """The router, the three-channel edge (a client of it), the edge's own client and
    the peer: everything stopped whatever happens."""
    router_port, edge_port = free_port(), free_port()
    work = tmp_path_factory.mktemp("ros2_channels")
    cfg = work / "edge.toml"
    cfg.write_text(EDGE.format(edge_port=edge_port, router_port=router_port))
    log = (work / "edge.log").open("w")
    router = _router(router_port)
    edge = session = peer = None
    try:
        edge = subprocess.Popen([sys.executable, "-m", "prc_control.edge.cli", "run",
                                 "--config", str(cfg), "--channels", "3"], stdout=log,
                                stderr=subprocess.STDOUT, text=True, cwd=ROOT)
        wait_ready(edge, work / "edge.log", 60.0)  # a session before READY waits a retry
        session = open_session(connect=[f"tcp/127.0.0.1:{edge_port}"])
        client = EdgeClient(session, "edge-1")
        assert client.wait_alive(240.0), "edge did not come up"
        for _ in range(150):  # the router is up once a client can open
            try:
                peer = Ros2Peer([f"tcp/127.0.0.1:{router_port}"], namespace="lab")
                break
            except zenoh.ZError:
                time.sleep(0.2)
        assert peer is not None, "the router did not come up"
        peer.wait_for_token(lambda t: t.name == "/lab/edge_1/describe_parameters", 60.0)
        yield SimpleNamespace(peer=peer, client=client, edge=edge)
    finally:
        for closeable in (peer, session):
            with contextlib.suppress(Exception):
                if closeable is not None:
                    closeable.close()
        if edge is not None:
            _stop(edge, 30)
        log.close()
        _stop(router, 10)


def _rows(q) -> np.ndarray:
    out = []
    while not q.empty():
        m = q.get_nowait().msg
        out.append(m.data.reshape(m.layout.dim[0].size, m.layout.dim[1].size))
    return np.concatenate(out) if out else np.empty((0, len(F)))


def test_joint_states_carry_the_three_joints_each_from_its_channel_s_row_of_one_cycle(grip):
    peer = grip.peer
    tel = peer.subscribe("/lab/edge_1/telemetry", MULTI)
    js = peer.subscribe("/lab/edge_1/joint_states", JS)
    got = [js.get(timeout=30.0) for _ in range(20)]
    assert all(not g.error for g in got), got[0].error
    assert all(g.msg.name == list(JOINTS) for g in got)
    rows: list = []

    def first_rows() -> np.ndarray:  # channel 0's rows whose angle is the joint's first
        r = np.concatenate(rows)
        return np.flatnonzero((r[:, F["channel"]] == 0) & (
            np.radians(r[:, F["angle_deg"]]) == got[-1].msg.position[0]))

    def found_in_rows() -> bool:  # the rows of the last JointState's cycle have arrived
        rows.append(_rows(tel))
        return first_rows().shape[0] > 0

    assert _wait(found_in_rows)
    r = np.concatenate(rows)
    assert r.shape[0] % 3 == 0 and np.all(r[:, F["channel"]] == np.tile([0, 1, 2],
                                                                           r.shape[0] // 3))
    first = int(first_rows()[-1])
    cycle = r[first:first + 3]
    assert np.all(cycle[:, F["cycle"]] == cycle[0, F["cycle"]])
    assert np.array_equal(np.radians(cycle[:, F["angle_deg"]]), got[-1].msg.position)


def test_each_joint_has_its_reservoir_pressure_and_its_diagnostic_status(grip):
    peer = grip.peer
    diag = peer.subscribe("/diagnostics", DIAG)
    pressure = peer.subscribe("/lab/edge_1/ch2/reservoir_pressure", PRESSURE)
    got = pressure.get(timeout=30.0)
    assert not got.error and got.msg.header.frame_id == "edge_1/ch2", got.error
    names = {t.name for t in peer.tokens() if t.kind == "MP"}
    assert {f"/lab/edge_1/{j}/reservoir_pressure" for j in JOINTS} <= names
    assert "/lab/edge_1/reservoir_pressure" not in names
    status = diag.get(timeout=30.0).msg.status
    assert [s.name for s in status] == ["edge_1: controller",
                                        *(f"edge_1: joint {j}" for j in JOINTS)]
    assert {v.key: v.value for v in status[3].values}["channel"] == "ch3"
    assert grip.client.command("status")["ros2"]["joints"] == list(JOINTS)


def test_a_three_joint_trajectory_makes_each_channel_track_its_own_reference(grip):
    peer, client = grip.peer, grip.client
    tel = peer.subscribe("/lab/edge_1/telemetry", MULTI)
    resp, _ = _call(peer, "arm")
    assert resp.success, resp.message
    assert [c["state"] for c in client.command("status")["channels"]] == ["ARMED"] * 3
    times = np.linspace(0.0, 20.0, 41)
    rad = {j: np.radians(CENTRE_DEG[j] + 5.0 * np.sin(2 * np.pi * 0.1 * times)) for j in JOINTS}
    order = ("ch3", "ch1", "ch2")  # by name, not by position in the message
    accepted = client.command("status")["references_accepted"]
    peer.publish("/lab/edge_1/reference_trajectory", TRAJ, _trajectory(
        peer, order, times, np.stack([rad[j] for j in order], axis=1)))
    assert _wait(lambda: client.command("status")["references_accepted"] >= accepted + 3)
    resp, _ = _call(peer, "start")  # this peer is the run's driver: it stays on the graph
    assert resp.success, resp.message
    assert _wait(lambda: client.command("status")["ref_index"] >= 2400)  # 12 s simulated
    resp, _ = _call(peer, "stop")
    assert resp.success and "ARMED" in resp.message, resp.message
    rows: list = []
    assert _wait(lambda: rows.append(_rows(tel)) or np.sum(
        np.concatenate(rows)[:, F["state"]] == 1) >= 30)  # rows after the stop arrived
    r = np.concatenate(rows)
    for index, joint in enumerate(JOINTS):
        mine = r[(r[:, F["channel"]] == index) & (r[:, F["state"]] == 2)]
        assert mine.shape[0] > 1000, (joint, mine.shape)  # of 2400: a loaded machine may skip
        k = mine[:, F["ref_index"]] - 1
        assert np.allclose(mine[:, F["ref_deg"]], np.degrees(np.interp(k / 200.0, times,
                                                                       rad[joint])), atol=1e-9)
        late = mine[mine.shape[0] // 2:]
        error_deg = np.abs(late[:, F["angle_deg"]] - late[:, F["ref_deg"]]).mean()
        assert error_deg < 5.0, (joint, error_deg)  # the others' are 15 deg away
    assert _call(peer, "disarm")[0].success


def test_a_trajectory_with_an_unknown_or_a_missing_joint_is_refused_and_counted(grip):
    peer, client = grip.peer, grip.client
    log = peer.subscribe("/rosout", LOG)
    assert _call(peer, "arm")[0].success
    before = client.command("status")
    peer.publish("/lab/edge_1/reference_trajectory", TRAJ, _trajectory(
        peer, (*JOINTS, "elbow"), [0.0], [[0.3, 0.4, 0.5, 0.6]]))
    peer.publish("/lab/edge_1/reference_trajectory", TRAJ, _trajectory(
        peer, ("ch1", "ch3"), [0.0], [[0.3, 0.5]]))
    was = before["ros2"]["rejections"]

    def counted() -> bool:
        now = client.command("status")["ros2"]["rejections"]
        return (now.get("unknown_field", 0) > was.get("unknown_field", 0)
                and now.get("missing_field", 0) > was.get("missing_field", 0))

    assert _wait(counted)
    texts: list = []

    def logged() -> bool:
        while not log.empty():
            texts.append(log.get_nowait().msg.msg)
        return (any("['elbow'] not joints of this edge" in t for t in texts)
                and any("no ['ch2']" in t for t in texts))

    assert _wait(logged), texts
    st = client.command("status")
    assert st["references_accepted"] == before["references_accepted"]  # nothing went
    assert st["state"] == "ARMED" and [c["buffer_level"] for c in st["channels"]] == [0] * 3
    assert _call(peer, "disarm")[0].success


def test_each_joint_s_gains_are_parameters_set_through_its_channel_s_command(grip):
    peer, client = grip.peer, grip.client
    t, srv = peer.store.types, "rcl_interfaces/srv"
    listed, _ = peer.call("/lab/edge_1/list_parameters", f"{srv}/ListParameters",
                          t[f"{srv}/ListParameters_Request"]([], 0), timeout_s=30.0)
    assert listed.result.names == [f"{j}.{g}" for j in JOINTS for g in ("kp", "kd")]
    under, _ = peer.call("/lab/edge_1/list_parameters", f"{srv}/ListParameters",
                         t[f"{srv}/ListParameters_Request"](["ch2"], 0), timeout_s=30.0)
    assert under.result.names == ["ch2.kp", "ch2.kd"] and under.result.prefixes == ["ch2"]
    Value, Param = t["rcl_interfaces/msg/ParameterValue"], t["rcl_interfaces/msg/Parameter"]

    def double(d):
        return Value(3, False, 0, d, "", np.empty(0, dtype=np.uint8), np.empty(0, dtype=bool),
                     np.empty(0, dtype=np.int64), np.empty(0), [])

    before = {c["name"]: c for c in client.command("status")["channels"]}
    req = t[f"{srv}/SetParameters_Request"]([Param("ch2.kp", double(0.031)),
                                             Param("kp", double(0.5)),
                                             Param("ch3.kd", double(0.0042))])
    res, _ = peer.call("/lab/edge_1/set_parameters", f"{srv}/SetParameters", req,
                       timeout_s=30.0)
    assert [r.successful for r in res.results] == [True, False, True], res.results
    assert "'kp' is not declared" in res.results[1].reason
    now = {c["name"]: c for c in client.command("status")["channels"]}
    assert (now["ch2"]["kp"], now["ch3"]["kd"]) == (0.031, 0.0042)
    assert now["ch1"] == before["ch1"] and now["ch2"]["kd"] == before["ch2"]["kd"]
    got, _ = peer.call("/lab/edge_1/get_parameters", f"{srv}/GetParameters",
                       t[f"{srv}/GetParameters_Request"](["ch2.kp", "ch1.kp"]), timeout_s=30.0)
    assert [v.double_value for v in got.values] == [0.031, before["ch1"]["kp"]]
    atomic = t[f"{srv}/SetParametersAtomically_Request"]([Param("ch1.kp", double(0.07)),
                                                         Param("ch2.kp", double(0.07))])
    res, _ = peer.call("/lab/edge_1/set_parameters_atomically",
                       f"{srv}/SetParametersAtomically", atomic, timeout_s=30.0)
    assert not res.result.successful and "one joint at a time" in res.result.reason
    assert client.command("status")["channels"][0]["kp"] == before["ch1"]["kp"]


def test_a_trajectory_sent_while_running_replaces_each_channel_s_future_and_ends_the_run(grip):
    peer, client = grip.peer, grip.client
    # The edge's own telemetry (every batch): the ROS topic may skip cycles by design when
    # the participant falls behind (MAX_CYCLES_PER_WAKE), which a loaded machine makes.
    got: list = []

    def on_telemetry(sample) -> None:
        _seq, fields, batch = P.decode_telemetry(sample.payload.to_bytes())
        got.append(batch[:, [fields.index(n) for n in ("channel", "state", "ref_deg")]])
    sub = client.session.declare_subscriber(client.keys.telemetry, on_telemetry)
    assert _call(peer, "arm")[0].success
    accepted = client.command("status")["references_accepted"]
    first = {j: np.radians(CENTRE_DEG[j]) for j in JOINTS}
    peer.publish("/lab/edge_1/reference_trajectory", TRAJ, _trajectory(
        peer, JOINTS, [0.0, 40.0], [[first[j] for j in JOINTS]] * 2))
    assert _wait(lambda: client.command("status")["references_accepted"] >= accepted + 3)
    completed = client.command("status")["completed_runs"]
    assert _call(peer, "start")[0].success
    assert _wait(lambda: client.command("status")["ref_index"] >= 400)
    then = {j: first[j] + np.radians(5.0) for j in JOINTS}  # 5 deg up, for 2 s
    peer.publish("/lab/edge_1/reference_trajectory", TRAJ, _trajectory(
        peer, JOINTS, [0.0, 2.0], [[then[j] for j in JOINTS]] * 2))
    assert _wait(lambda: client.command("status")["completed_runs"] > completed)
    st = client.command("status")
    assert st["state"] == "ARMED" and st["fault"] == "NONE", st
    ends = [c["ref_index"] for c in st["channels"]]
    assert len(set(ends)) == 1 and 400 + 401 < ends[0] < 8001, ends  # not the first's end
    assert _wait(lambda: got and np.sum(np.concatenate(list(got))[:, 1] == 1) >= 30)
    sub.undeclare()
    r = np.concatenate(list(got))
    for index, joint in enumerate(JOINTS):
        ref = r[(r[:, 0] == index) & (r[:, 1] == 2)][:, 2]
        assert set(np.round(ref, 9)) == {round(float(np.degrees(first[joint])), 9),
                                         round(float(np.degrees(then[joint])), 9)}, joint
        assert ref[-1] == pytest.approx(np.degrees(then[joint]))  # the run ends on it
    assert _call(peer, "disarm")[0].success
