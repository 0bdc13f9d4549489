"""The edge on a ROS 2 graph: a router of the test's own, a real ``prc-edge run`` with
``[ros2]`` on (a zenoh client of the router, as behind rmw_zenohd), and the independent
participant of tests/ros2_peer.py (CDR and hashes from rosbags)."""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest
import zenoh

from prc_control.host.net.client import EdgeClient, open_session
from prc_control.shared.endpoints import free_port
from prc_control.shared.telemetry import F
from tests.conftest import ROOT
from tests.edges import wait_ready
from tests.ros2_peer import Attachment, Ros2Peer

EDGE = """
[device]
name = "edge-1"
[loop]
realtime = false
max_consecutive_overruns = 0  # a loaded test machine must not fault the edge
[hardware.sim]
time_scale = 5.0
[zenoh]
listen = ["tcp/127.0.0.1:{edge_port}"]
[ros2]
enabled = true
namespace = "lab"
connect = ["tcp/127.0.0.1:{router_port}"]
"""
JS, TRAJ, TRIGGER = ("sensor_msgs/msg/JointState", "trajectory_msgs/msg/JointTrajectory",
                     "std_srvs/srv/Trigger")
SERVICES = ("arm", "start", "stop", "disarm", "reset", "vent")
PARAMETER_SERVICES = ("get_parameters", "get_parameter_types", "set_parameters",
                      "set_parameters_atomically", "list_parameters", "describe_parameters")


def _stop(proc: subprocess.Popen, grace_s: float) -> None:
    proc.send_signal(signal.SIGTERM)
    try:
        proc.communicate(timeout=grace_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()


def _router(port: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "prc_control.host.cli", "router",
                             "--listen", f"tcp/127.0.0.1:{port}", "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)


@pytest.fixture(scope="module")
def ros_graph(tmp_path_factory):
    """The peer, the edge's client, the edge and the router processes: everything stopped
    whatever happens. The edge starts before the router (a ROS computer booting later):
    it runs, and joins the graph once the router is up. Its log goes to a file (a pipe
    nobody reads would fill up over a long module)."""
    router_port, edge_port = free_port(), free_port()
    work = tmp_path_factory.mktemp("ros2")
    cfg = work / "edge.toml"
    cfg.write_text(EDGE.format(edge_port=edge_port, router_port=router_port))
    log = (work / "edge.log").open("w")
    edge = subprocess.Popen([sys.executable, "-m", "prc_control.edge.cli", "run",
                             "--config", str(cfg)], stdout=log, stderr=subprocess.STDOUT,
                            text=True, cwd=ROOT)
    router = session = peer = None
    try:
        wait_ready(edge, work / "edge.log", 240.0)  # a session opened before READY waits
        session = open_session(connect=[f"tcp/127.0.0.1:{edge_port}"])
        client = EdgeClient(session, "edge-1")
        assert client.wait_alive(240.0), "edge did not come up"
        assert client.command("status")["ros2"]["connected"] is False
        router = _router(router_port)
        for _ in range(150):  # the router is up once a client can open
            try:
                peer = Ros2Peer([f"tcp/127.0.0.1:{router_port}"], namespace="lab")
                break
            except zenoh.ZError:
                time.sleep(0.2)
        assert peer is not None, "the router did not come up"
        yield SimpleNamespace(peer=peer, client=client, edge=edge, router=router)
    finally:
        for closeable in (peer, session):
            with contextlib.suppress(Exception):
                if closeable is not None:
                    closeable.close()
        _stop(edge, 30)
        log.close()
        if router is not None:
            router.send_signal(signal.SIGCONT)  # if a test stopped it and failed
            _stop(router, 10)


@pytest.fixture(scope="module")
def graph(ros_graph):
    """(peer, edge client, edge process)."""
    return ros_graph.peer, ros_graph.client, ros_graph.edge


def _call(peer: Ros2Peer, service: str):
    req = peer.store.types[f"{TRIGGER}_Request"]()
    return peer.call(f"/lab/edge_1/{service}", TRIGGER, req, timeout_s=30.0)


def _trajectory(peer: Ros2Peer, names, times_s, positions_rad, stamp=(0, 0)):
    t = peer.store.types
    Point, Duration = t["trajectory_msgs/msg/JointTrajectoryPoint"], \
        t["builtin_interfaces/msg/Duration"]
    empty = np.empty(0)
    points = [Point(np.atleast_1d(np.asarray(p, dtype=float)), empty, empty, empty,
                    Duration(int(ts), int(round((ts % 1) * 1e9))))
              for ts, p in zip(times_s, positions_rad, strict=True)]
    header = t["std_msgs/msg/Header"](t["builtin_interfaces/msg/Time"](*stamp), "")
    return t[TRAJ](header, list(names), points)


def _rejections(client: EdgeClient) -> dict:
    return client.command("status")["ros2"]["rejections"]


def _wait(predicate, timeout_s: float = 30.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.1)
    return False


def test_the_peer_finds_node_publisher_subscription_and_service_tokens_with_hashes(graph):
    peer, _, _ = graph
    peer.wait_for_token(lambda t: t.name == "/lab/edge_1/describe_parameters", 30.0)  # last
    node = peer.wait_for_token(lambda t: t.kind == "NN" and t.node == "edge_1", 1.0)
    assert node.namespace == "/lab"
    mine = [t for t in peer.tokens() if t.zid == node.zid]
    by_name = {(t.kind, t.name): t for t in mine}
    js = by_name[("MP", "/lab/edge_1/joint_states")]
    assert js.type_name == "sensor_msgs::msg::dds_::JointState_"
    assert js.type_hash == peer.type_hash(JS)
    assert js.qos_fields()["reliability"] == "1" and js.qos_fields()["depth"] == "10"
    assert by_name[("MS", "/lab/edge_1/reference_trajectory")].type_hash == \
        peer.type_hash(TRAJ)
    for srv in SERVICES:
        assert by_name[("SS", f"/lab/edge_1/{srv}")].type_hash == peer.type_hash(TRIGGER)
    for srv in PARAMETER_SERVICES:
        kind = "".join(w.capitalize() for w in srv.split("_"))
        assert by_name[("SS", f"/lab/edge_1/{srv}")].type_hash == \
            peer.type_hash(f"rcl_interfaces/srv/{kind}")
    for topic in ("/diagnostics", "/rosout", "/lab/edge_1/telemetry",
                  "/lab/edge_1/reservoir_pressure"):
        assert ("MP", topic) in by_name, topic


def test_joint_states_arrive_with_increasing_sequence_numbers_and_the_bend_joint(graph):
    peer, _, _ = graph
    q = peer.subscribe("/lab/edge_1/joint_states", JS)
    got = [q.get(timeout=30.0) for _ in range(50)]
    assert all(not g.error for g in got), got[0].error
    seqs = [g.attachment.sequence_number for g in got]
    assert all(b > a for a, b in zip(seqs, seqs[1:], strict=False))
    assert got[-1].msg.name == ["bend"] and got[-1].msg.position.shape == (1,)


def test_a_trajectory_and_trigger_calls_drive_a_run_and_a_trigger_stops_it(graph):
    peer, client, _ = graph
    tel = peer.subscribe("/lab/edge_1/telemetry", "std_msgs/msg/Float64MultiArray")
    resp, att = _call(peer, "arm")
    assert resp.success, resp.message
    assert "ARMED" in resp.message
    assert att.gid == peer.gids[("SC", "/lab/edge_1/arm")]  # the request's GID, echoed
    times = np.linspace(0.0, 20.0, 41)
    rad = np.radians(30.0 + 20.0 * np.sin(2 * np.pi * 0.1 * times))
    peer.publish("/lab/edge_1/reference_trajectory", TRAJ,
                 _trajectory(peer, ["bend"], times, rad))
    assert _wait(lambda: client.command("status")["references_accepted"] >= 1)
    resp, _ = _call(peer, "start")
    assert resp.success, resp.message
    time.sleep(2.0)  # 10 s of the simulated plant at time_scale 5
    resp, _ = _call(peer, "stop")
    assert resp.success and "ARMED" in resp.message, resp.message
    assert client.command("status")["state"] == "ARMED"
    rows = []
    while not tel.empty():
        msg = tel.get_nowait().msg
        rows.append(msg.data.reshape(msg.layout.dim[0].size, msg.layout.dim[1].size))
    rows = np.concatenate(rows)
    running = rows[rows[:, F["state"]] == 2]
    assert running.shape[0] > 500
    k = running[:, F["ref_index"]] - 1  # ref_index is the index after the cycle's step
    expected = np.degrees(np.interp(k / 200.0, times, rad))
    assert np.allclose(running[:, F["ref_deg"]], expected, atol=1e-9)
    assert np.ptp(running[:, F["angle_deg"]]) > 5.0  # the actuator moved
    resp, _ = _call(peer, "vent")
    assert resp.success and "VENTED" in resp.message, resp.message


def test_the_gains_are_ros_parameters_and_a_set_takes_the_gains_command_path(graph):
    peer, client, _ = graph
    t = peer.store.types
    srv = "rcl_interfaces/srv"
    listed, _ = peer.call("/lab/edge_1/list_parameters", f"{srv}/ListParameters",
                          t[f"{srv}/ListParameters_Request"]([], 0), timeout_s=30.0)
    assert sorted(listed.result.names) == ["kd", "kp"]
    got, _ = peer.call("/lab/edge_1/get_parameters", f"{srv}/GetParameters",
                       t[f"{srv}/GetParameters_Request"](["kp", "kd", "nope"]), timeout_s=30.0)
    status = client.command("status")
    assert [v.type for v in got.values] == [3, 3, 0]  # DOUBLE, DOUBLE, NOT_SET
    assert got.values[0].double_value == status["kp"] and \
        got.values[1].double_value == status["kd"]
    Value, Param = t["rcl_interfaces/msg/ParameterValue"], t["rcl_interfaces/msg/Parameter"]
    empty_b, empty_i = np.empty(0, dtype=np.uint8), np.empty(0, dtype=np.int64)

    def value(kind, d=0.0, text=""):
        return Value(kind, False, 0, d, text, empty_b, np.empty(0, dtype=bool), empty_i,
                     np.empty(0), [])

    req = t[f"{srv}/SetParameters_Request"]([Param("kp", value(3, 0.02)),
                                             Param("nope", value(3, 1.0)),
                                             Param("kd", value(4, text="x"))])
    res, _ = peer.call("/lab/edge_1/set_parameters", f"{srv}/SetParameters", req,
                       timeout_s=30.0)
    assert [r.successful for r in res.results] == [True, False, False]
    assert "not declared" in res.results[1].reason
    assert client.command("status")["kp"] == 0.02
    desc, _ = peer.call("/lab/edge_1/describe_parameters", f"{srv}/DescribeParameters",
                        t[f"{srv}/DescribeParameters_Request"](["kd"]), timeout_s=30.0)
    assert desc.descriptors[0].floating_point_range[0].to_value == 1e6


def test_bad_ros_input_is_counted_by_cause_and_never_stops_the_edge(graph):
    peer, client, edge = graph
    key = peer.key("/lab/edge_1/reference_trajectory", TRAJ)
    gid = bytes(16)
    att = Attachment(1, time.time_ns(), gid).encode()
    good = bytes(peer.store.serialize_cdr(
        _trajectory(peer, ["bend"], [0.0, 1.0], [0.1, 0.2]), TRAJ))
    before = _rejections(client)
    peer.put_raw(key.rsplit("/", 1)[0] + "/RIHS01_" + "0" * 64, good, att)  # wrong hash
    peer.put_raw(key, b"\x00\x01\x00\x00garbage", att)
    peer.put_raw(key, good, None)
    peer.put_raw(key, good, att[:20])
    peer.publish("/lab/edge_1/reference_trajectory", TRAJ,
                 _trajectory(peer, ["elbow"], [0.0], [0.1]))
    peer.publish("/lab/edge_1/reference_trajectory", TRAJ,
                 _trajectory(peer, ["bend"], [0.0], [0.1], stamp=(5, 0)))
    peer.put_raw(key, good, att)  # a good one, but the edge is VENTED
    want = {"type": 1, "malformed": 1, "missing_field": 1, "length": 1,
            "unknown_field": 1, "range": 2}  # range: the stamp, and VENTED (not armed)

    def counted():
        now = _rejections(client)
        return all(now.get(c, 0) - before.get(c, 0) >= n for c, n in want.items())

    assert _wait(counted), (before, _rejections(client))
    # NaN positions reach the reference checks of the msgpack protocol: same cause there.
    assert _call(peer, "arm")[0].success
    nan_before = client.command("status")["rejections"]["non_finite"]
    peer.publish("/lab/edge_1/reference_trajectory", TRAJ,
                 _trajectory(peer, ["bend"], [0.0, 1.0], [0.1, np.nan]))
    assert _wait(lambda: client.command("status")["rejections"]["non_finite"] > nan_before)
    # A call without an attachment is refused with an error reply, and counted.
    replies = peer.query_raw(peer.key("/lab/edge_1/stop", TRIGGER), b"\x00\x01\x00\x00\x00",
                             None, 10.0)
    assert replies and "refused" in replies[0].error
    # A flood of calls: every one answered (refused: stop while ARMED), the edge lives on.
    pending = [peer.session.get(peer.key("/lab/edge_1/stop", TRIGGER),
                                payload=b"\x00\x01\x00\x00\x00",
                                attachment=Attachment(i, time.time_ns(), gid).encode(),
                                target=zenoh.QueryTarget.ALL_COMPLETE, timeout=60.0)
                 for i in range(300)]
    answered = sum(1 for handler in pending for reply in handler if reply.ok is not None)
    assert answered == 300
    assert edge.poll() is None and client.command("status")["state"] == "ARMED"
    assert _call(peer, "disarm")[0].success


def test_the_fuzzer_s_ros2_phase_counts_match_the_edge_s_own_checks(graph):
    from prc_control.host.bench import fuzz_ros2

    _, client, edge = graph
    assert client.command("status")["state"] == "VENTED"
    cfg = client.command("get_config")["config"]
    # 150 samples of seed 3 hold all 12 recipes and each of the six causes 12 times or more
    # (400 before: the same coverage; `prc-host bench fuzz` sends 2000 by default).
    report = fuzz_ros2.phase(client, cfg, cfg["ros2"]["connect"], 150, seed=3)
    assert report["sent"] == 150 and len(report["by_recipe"]) >= 10
    assert report["counts_match"], (report["expected_by_cause"], report["edge_by_cause"])
    assert {"type", "malformed", "missing_field", "length", "unknown_field",
            "range"} <= set(report["edge_by_cause"])
    assert report["bad_calls_error_replies"] == report["bad_calls"]
    assert report["flood_answered"] == report["flood_calls"]
    assert edge.poll() is None and report["state_after"] == "VENTED"


# ---- the driver of a run started over ROS 2 (edge/runtime/ros2_driver.py) ---------------
LOG, MULTI = "rcl_interfaces/msg/Log", "std_msgs/msg/Float64MultiArray"


def _vented(peer: Ros2Peer, client: EdgeClient) -> None:
    """The edge on the graph (its last service token seen: it may be the first test) and
    VENTED whatever an earlier test left (over the edge's own protocol)."""
    peer.wait_for_token(lambda t: t.name == "/lab/edge_1/describe_parameters", 30.0)
    state = client.command("status")["state"]
    if state == "RUNNING":
        client.command("stop")
    if state == "FAULT":
        client.command("reset")
    elif state in ("ARMED", "RUNNING"):
        client.command("disarm")


def _armed_with(peer: Ros2Peer, client: EdgeClient, seconds: float) -> int:
    """Arm over ROS 2 and hand over a trajectory of ``seconds``; its samples at 200 Hz."""
    assert _call(peer, "arm")[0].success
    accepted = client.command("status")["references_accepted"]
    times = np.linspace(0.0, seconds, int(seconds) + 1)
    peer.publish("/lab/edge_1/reference_trajectory", TRAJ, _trajectory(
        peer, ["bend"], times, np.radians(30.0 + 15.0 * np.sin(0.5 * times))))
    assert _wait(lambda: client.command("status")["references_accepted"] > accepted)
    return int(seconds * 200) + 1


def _driver(client: EdgeClient, node: str) -> subprocess.Popen:
    """A ROS 2 node in a process of its own that calls ``start`` and stays on the graph
    (tests/ros2_peer.py main) until its stdin closes, or 120 s."""
    connect = client.command("get_config")["config"]["ros2"]["connect"][0]
    return subprocess.Popen([sys.executable, "-m", "tests.ros2_peer", "--connect", connect,
                             "--namespace", "lab", "--node", node,
                             "--call", "/lab/edge_1/start"], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=ROOT)


def _started(driver: subprocess.Popen) -> dict:
    line = driver.stdout.readline()  # bounded: the node's call times out after 30 s
    assert line, driver.communicate()[1]
    reply = json.loads(line)
    assert reply["success"], reply
    return reply


def _drained(q) -> list:
    out = []
    while not q.empty():
        out.append(q.get_nowait())
    return out


def _rows(got: list) -> np.ndarray:
    msgs = [g.msg for g in got]
    return np.concatenate([m.data.reshape(m.layout.dim[0].size, m.layout.dim[1].size)
                           for m in msgs]) if msgs else np.empty((0, len(F)))


@pytest.mark.quiet
def test_a_killed_ros_2_driver_stops_the_run_with_driver_lost_long_before_its_end(graph):
    peer, client, _ = graph
    _vented(peer, client)
    tel, log = peer.subscribe("/lab/edge_1/telemetry", MULTI), peer.subscribe("/rosout", LOG)
    n_samples = _armed_with(peer, client, 40.0)  # 8001 samples: 8 s at time_scale 5
    driver = _driver(client, "planner")
    try:
        reply = _started(driver)
        assert _wait(lambda: client.command("status")["ref_index"] >= 200)
        assert client.command("status")["ros2"]["driver"] == "/lab/planner"
        driver.kill()
        assert _wait(lambda: client.command("status")["state"] != "RUNNING")
    finally:
        driver.kill()
        driver.communicate()
    st = client.command("status")
    assert st["state"] == "FAULT" and st["fault"] == "DRIVER_LOST", st
    assert "ROS 2 node /lab/planner" in st["fault_detail"], st["fault_detail"]
    assert reply["zid"][:16] in st["fault_detail"]
    assert st["ros2"]["driver"] == ""
    rows: list = []

    def faulted_rows_seen() -> bool:
        rows.extend(_drained(tel))
        r = _rows(rows)
        return int(np.sum(r[:, F["state"]] == 3)) >= 10

    assert _wait(faulted_rows_seen)
    r = _rows(rows)
    fault = r[r[:, F["state"]] == 3]
    # From the edge's own counters: the run had consumed under half of its trajectory.
    assert fault[0, F["ref_index"]] < n_samples // 2, fault[0, F["ref_index"]]
    assert np.all(fault[:, F["p_in_cmd_kpa"]] == 0.0)  # vented: the safe pressure, 0 kPa
    texts: list = []

    def logged() -> bool:
        texts.extend(g.msg.msg for g in _drained(log))
        return any("DRIVER_LOST" in t and "/lab/planner" in t for t in texts)

    assert _wait(logged), texts
    assert _call(peer, "reset")[0].success


@pytest.mark.quiet
def test_a_ros_2_driver_s_run_that_ends_normally_finishes_and_its_watch_ends(graph):
    peer, client, _ = graph
    _vented(peer, client)
    log = peer.subscribe("/rosout", LOG)
    n_samples = _armed_with(peer, client, 2.0)
    completed = client.command("status")["completed_runs"]
    driver = _driver(client, "short_planner")
    try:
        _started(driver)
        # completed_runs: the runs whose reference finished (the edge logs "reference
        # finished after N samples; outputs vented"), the end of a run not stopped.
        assert _wait(lambda: client.command("status")["completed_runs"] > completed)
        st = client.command("status")
        assert st["state"] == "ARMED" and st["fault"] == "NONE", st
        assert st["ref_index"] == n_samples
        assert st["ros2"]["driver"] == ""
        # A new run, started over the edge's own protocol: its driver is not that node.
        longer = _trajectory(peer, ["bend"], [0.0, 40.0], [0.5, 0.6])
        accepted = st["references_accepted"]
        peer.publish("/lab/edge_1/reference_trajectory", TRAJ, longer)
        assert _wait(lambda: client.command("status")["references_accepted"] > accepted)
        client.command("start")
        st = client.command("status")
        assert st["state"] == "RUNNING" and st["ros2"]["driver"] == ""  # the watch ended
        nodes = st["ros2"]["graph_nodes"]
        driver.kill()  # the first run's driver goes while the second runs
        assert _wait(lambda: client.command("status")["ros2"]["graph_nodes"] < nodes)
        st = client.command("status")
    finally:
        driver.kill()
        driver.communicate()
    assert st["state"] == "RUNNING" and st["fault"] == "NONE", st  # no stale trip
    client.command("stop")
    texts = [g.msg.msg for g in _drained(log)]
    assert not any("DRIVER_LOST" in t for t in texts), texts
    client.command("disarm")


def test_a_start_whose_caller_has_no_client_token_is_refused_saying_why(graph):
    peer, client, _ = graph
    _vented(peer, client)
    assert _call(peer, "arm")[0].success
    before = client.command("status")["ros2"]["starts_refused"]
    unknown_gid = bytes(range(16))  # the GID of no client on the graph
    replies = peer.query_raw(peer.key("/lab/edge_1/start", TRIGGER), b"\x00\x01\x00\x00\x00",
                             Attachment(1, time.time_ns(), unknown_gid).encode(), 30.0)
    assert replies and not replies[0].error, replies
    resp = peer.store.deserialize_cdr(replies[0].payload, f"{TRIGGER}_Response")
    assert resp.success is False
    assert "could not be identified" in resp.message and unknown_gid.hex() in resp.message
    st = client.command("status")
    assert st["state"] == "ARMED" and st["ros2"]["starts_refused"] == before + 1, st
    assert _call(peer, "disarm")[0].success


@pytest.mark.quiet
def test_a_ros_2_driver_behind_a_frozen_router_is_lost_by_the_heartbeat_not_the_lease(
        ros_graph):
    """SIGSTOP on the router: a cut network or a frozen ROS computer, which ends no token
    before the router's lease (rmw_zenohd's: 60 s); the edge's heartbeat queries go
    unanswered and the run stops with DRIVER_LOST, saying so."""
    peer, client, router = ros_graph.peer, ros_graph.client, ros_graph.router
    _vented(peer, client)
    n_samples = _armed_with(peer, client, 40.0)  # 8 s at time_scale 5
    driver = _driver(client, "far_planner")
    try:
        _started(driver)
        assert _wait(lambda: client.command("status")["ros2"]["driver"] == "/lab/far_planner")
        router.send_signal(signal.SIGSTOP)
        try:
            assert _wait(lambda: client.command("status")["state"] != "RUNNING")
            st = client.command("status")  # the edge's own protocol: not through the router
        finally:
            router.send_signal(signal.SIGCONT)
    finally:
        driver.kill()
        driver.communicate()
    assert st["state"] == "FAULT" and st["fault"] == "DRIVER_LOST", st
    assert "/lab/far_planner" in st["fault_detail"], st["fault_detail"]
    assert "answered none of 2 liveliness queries" in st["fault_detail"], st["fault_detail"]
    assert st["ref_index"] < n_samples and st["ros2"]["driver_heartbeats"] >= 2, st
    assert _call(peer, "reset")[0].success  # the graph works again once the router does
