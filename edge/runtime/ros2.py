"""The edge as a ROS 2 participant through rmw_zenoh's conventions (docs/ros2.md).

A zenoh session of its own (client of the ROS computer's ``rmw_zenohd`` by default: the
router forwards everything to a client, not between peers that cannot reach each other),
liveliness tokens for the node and each publisher, subscription and service, and one
thread, ``edge-ros2``, that does the publishing and the decoding. Nothing here runs on the
loop's thread except, per command, the Trigger reply's encoding (inside the bridge's own
answer). Every ROS input is checked, then handed to the msgpack protocol's own path:

- a JointTrajectory becomes a reference message in the bridge's inbox
  (``ros2_trajectory.place``; one per channel, ``place_joints``, on an edge of several
  joints: ``ros2_joints``), so the reference checks and causes are the same;
- a Trigger call becomes that command's message in the bridge's command queue, answered
  by the bridge like any other (``_ServiceCall`` turns the reply into a Trigger
  response with the request's sequence number and GID); a ``start`` first has its caller
  identified, the node then watched as the run's driver (``ros2_driver``).

Refusals before that (the attachment, CDR, the key's type or hash, the trajectory's
structure) are counted by cause in ``rejections`` (``status["ros2"]``) and noted as
events (so on ``/rosout`` too).
"""

from __future__ import annotations

import collections
import threading
import time

import numpy as np

from prc_control.edge.runtime import ros2_joints as J
from prc_control.edge.runtime import ros2_trajectory as RT
from prc_control.edge.runtime.ros2_driver import DriverWatch
from prc_control.edge.runtime.ros2_params import ParameterServices
from prc_control.edge.runtime.rt import follow_fifo
from prc_control.edge.runtime.supervisor import State
from prc_control.edge.runtime.telemetry import F
from prc_control.edge.runtime.timing import Histogram
from prc_control.shared import commands as CT
from prc_control.shared import protocol as P
from prc_control.shared.ros2 import messages as M
from prc_control.shared.ros2 import names as N
from prc_control.shared.ros2 import wire as W
from prc_control.shared.zenoh_config import make_config

PUBLISH_PERIOD_S = 0.2        #: the thread's wake-up when the loop does not kick it
RETRY_S = 2.0                 #: joining the graph again after this while unreachable
DIAGNOSTICS_PERIOD_S = 1.0    #: /diagnostics at most this often (its usual 1 Hz)
MAX_CYCLES_PER_WAKE = 400     #: cycles published at one wake, at most (2 s at 200 Hz)
TRAJECTORIES_MAX = 8          #: trajectories waiting for the thread (more: counted, dropped)
#: A slice of the thread's work (one message's decoding or encoding and put) starts only
#: while the loop's next wake is at least this far away: a slice holds the interpreter
#: lock, and a loop waking meanwhile would wait for it (up to the switch interval).
SLICE_MARGIN_S = 1e-3
LOOP_CYCLE_S = 5e-4           #: slept past the loop's wake, for its cycle to end
GATE_WAIT_MAX_S = 0.05        #: a slice waits no longer (the loop overruns, or has ended)
#: The Trigger services and the command each sends: the command table's (shared/commands.py;
#: vent = disarm: ARMED or RUNNING -> VENTED).
COMMAND_OF = CT.TRIGGERS
SERVICES = tuple(COMMAND_OF)
QOS_DEFAULT = W.Qos()         #: reliable, volatile, keep last 10 (rmw's default profile)
QOS_ROSOUT = W.Qos(depth=1000)
EVENT_LEVEL = {"fault": M.LOG_ERROR, "rejection": M.LOG_WARN, "drift": M.LOG_WARN}


class _ServiceCall:
    """A Trigger call in the bridge's command queue: answers as a Trigger response.
    ``driver``: for ``start``, the calling node (``ros2_driver``), the run's driver."""

    def __init__(self, query, key: str, seq: int, gid: bytes, cmd: str) -> None:
        self.query, self.key, self.seq, self.gid, self.cmd = query, key, seq, gid, cmd
        self.driver = None

    def reply(self, _key: str, payload: bytes) -> None:
        msg = P.decode_reply(payload)
        if msg["ok"]:
            result = msg.get("result") or {}
            text = result.get("message") or f"{self.cmd}: ok, state {result.get('state')}"
        else:
            text = msg.get("error", "")
        attachment = W.encode_attachment(self.seq, time.time_ns(), self.gid)
        self.query.reply(self.key, M.trigger_response(bool(msg["ok"]), text),
                         attachment=attachment)

    def refuse(self, text: str) -> None:
        """Answer ``success`` false with ``text`` without the command path."""
        try:
            self.query.reply(self.key, M.trigger_response(False, text), attachment=
                             W.encode_attachment(self.seq, time.time_ns(), self.gid))
        finally:
            self.query.drop()

    def drop(self) -> None:
        self.query.drop()


class Ros2Participant:
    """One node ``/<namespace>/<node>`` on a ROS 2 graph.

    ``QOS`` is the QoS of its services and of its topics unless said (rmw's default).

    Parameters
    ----------
    cfg : dict
        The edge configuration (``ros2``, ``device`` sections).
    bridge : ZenohBridge
        Whose inbox, command queue and events the participant shares.
    """

    QOS = QOS_DEFAULT

    def __init__(self, cfg: dict, bridge) -> None:
        ros = cfg["ros2"]
        self.cfg, self.bridge, self.loop = ros, bridge, bridge.loop
        self.domain, self.distro = ros["domain_id"], ros["distro"]
        self.namespace = N.check_namespace(ros["namespace"])
        self.device = cfg["device"]["name"]
        self.node = N.node_name(self.device)
        self.joints = N.joint_names(cfg.get("channels") or {})  #: one per channel, in order
        self._pressure = tuple(zip(J.pressure_topics(self.joints),
                                   J.pressure_frames(self.node, self.joints), strict=True))
        self.logger = ".".join([*self.namespace.strip("/").split("/"), self.node]).strip(".")
        self.rejections: dict[str, int] = dict.fromkeys((*P.CAUSES, "buffer"), 0)
        self.published = collections.Counter()
        self.failed_puts = 0
        self._events: collections.deque[bytes] = collections.deque(maxlen=1024)
        self._trajectories: collections.deque = collections.deque()
        self._wake = threading.Event()
        self._halt = threading.Event()
        self._thread: threading.Thread | None = None
        self.session = None
        self.tokens: list = []
        self._entities: list = []
        self._rows_sent = 0
        self.rows_skipped = 0  #: cycles never published (the thread fell a second behind)
        self.slices_deferred = 0  #: waits for the loop's idle time before a slice
        self.scheduling = ""  #: this thread's policy, once the loop runs (follow_fifo)
        self.slice_us = Histogram()  #: one message's encoding and put, us
        self._status_sent_s = 0.0
        self._warned = False
        self.driver_watch = DriverWatch(self)  #: who calls start: a run's driver

    def name(self, relative: str) -> str:
        return N.resolve(self.namespace, self.node, relative)

    def key(self, fq_name: str, type_name: str) -> str:
        return W.data_key(self.domain, fq_name, type_name, self.distro)

    # ---- lifecycle ---------------------------------------------------------------------
    def open(self) -> None:
        """Start the participant's thread: it joins the graph (retrying every
        ``RETRY_S`` while the ROS computer's router is unreachable), then serves it."""
        self._thread = threading.Thread(target=self._run, name="edge-ros2", daemon=True)
        self._thread.start()

    def _connect(self) -> bool:
        """Open the session and declare everything; False if the router is unreachable."""
        import zenoh

        try:
            session = zenoh.open(make_config("", self.cfg["mode"], [], self.cfg["connect"]))
        except zenoh.ZError as exc:
            if not self._warned:
                self._warned = True
                self.loop.events.append(f"ros2: cannot reach the ROS 2 router at "
                                        f"{', '.join(self.cfg['connect'])} "
                                        f"({self.cfg['mode']}): {exc}; retrying every "
                                        f"{RETRY_S:g} s")
            return False
        self.session = session
        self.zid = str(session.info.zid())
        self._declare_token(W.node_token(self.domain, self.zid, 0, self.namespace, self.node))
        self.pubs = {
            "joint_states": self._publisher(self.name("joint_states"), M.JOINT_STATE),
            "telemetry": self._publisher(self.name("telemetry"), M.MULTI_ARRAY),
            **{topic: self._publisher(self.name(topic), M.FLUID_PRESSURE)
               for topic, _ in self._pressure},
            "diagnostics": self._publisher("/diagnostics", M.DIAGNOSTIC_ARRAY),
            "rosout": self._publisher("/rosout", M.LOG, QOS_ROSOUT),
        }
        traj = self.name("reference_trajectory")
        self._expected_traj_key = self.key(traj, M.JOINT_TRAJECTORY)
        self._entity("MS", traj, M.JOINT_TRAJECTORY, QOS_DEFAULT)
        # Every type and hash under the name, so a wrong one is counted, not unseen.
        self._entities.append(self.session.declare_subscriber(
            f"{self.domain}/{traj.strip('/')}/*/*", self._on_trajectory))
        self._entities += self.driver_watch.declare(self.session, self.domain,
                                                    self.name("start"))
        for srv in SERVICES:
            fq = self.name(srv)
            self._entity("SS", fq, M.TRIGGER, QOS_DEFAULT)
            key = self.key(fq, M.TRIGGER)
            self._entities.append(self.session.declare_queryable(
                key, lambda q, k=key, s=srv: self._on_call(q, k, s), complete=True))
        ParameterServices(self).declare()
        self._rows_sent = self.loop.tel.written  # from now on: no backlog of old cycles
        node = f"{self.namespace.rstrip('/')}/{self.node}"
        self.loop.events.append(f"ros2: node {node} on domain {self.domain} "
                                f"({self.distro}), {self.cfg['mode']} of "
                                f"{', '.join(self.cfg['connect']) or 'no router'}")
        return True

    def close(self) -> None:
        self._halt.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.driver_watch.join()
        if self.session is None:
            return
        self._publish_rows()
        self._publish_events()
        for entity in [*self.tokens, *self._entities]:
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001 - best effort at shutdown
                pass
        self.session.close()
        self.session = None

    def _declare_token(self, key: str) -> str:
        self.tokens.append(self.session.liveliness().declare_token(key))
        return key

    def _entity(self, kind: str, fq: str, type_name: str, qos: W.Qos) -> bytes:
        """Declare the token of one entity; its GID (a hash of the token)."""
        eid = len(self.tokens)
        token = W.entity_token(self.domain, self.zid, 0, eid, kind, self.namespace, self.node,
                               fq, type_name, self.distro, qos)
        return W.gid_of(self._declare_token(token))

    def _publisher(self, fq: str, type_name: str, qos: W.Qos = QOS_DEFAULT) -> list:
        import zenoh

        gid = self._entity("MP", fq, type_name, qos)
        pub = self.session.declare_publisher(self.key(fq, type_name),
                                             congestion_control=zenoh.CongestionControl.DROP)
        self._entities.append(pub)
        return [pub, gid, 0]  # publisher, GID, next sequence number

    def kick(self) -> None:
        """Called by the bridge right after a cycle that published a telemetry batch: the
        thread then does its work in the idle part of the period, not across a deadline."""
        self._wake.set()

    def counters(self) -> dict:
        """For the edge's status: refusals by cause, messages published by topic."""
        driver = self.bridge.ros_driver
        return {"rejections": {k: v for k, v in self.rejections.items() if v},
                "driver": "" if driver is None else driver.node,
                "graph_nodes": len(self.driver_watch.nodes), "joints": list(self.joints),
                "starts_refused": self.driver_watch.refused,
                "driver_heartbeats": self.driver_watch.beats,
                "published": dict(self.published), "failed_puts": self.failed_puts,
                "rows_skipped": self.rows_skipped, "connected": self.session is not None,
                "slices_deferred": self.slices_deferred, "scheduling": self.scheduling,
                "slice_us": {k: v for k, v in self.slice_us.summary().items()
                             if k in ("p50", "p99", "max")}}

    def _reject(self, what: str, cause: str, error: str) -> None:
        self.rejections[cause] += 1
        self.bridge.events.rejection(f"ros2 {what}", cause, error)

    # ---- zenoh's threads -----------------------------------------------------------------
    def _attachment(self, what: str, raw) -> tuple[int, int, bytes] | None:
        try:
            return W.decode_attachment(None if raw is None else raw.to_bytes())
        except W.AttachmentError as exc:
            self._reject(what, exc.cause, f"{what}: {exc}")
            return None

    def _on_trajectory(self, sample) -> None:
        key = str(sample.key_expr)
        if key != self._expected_traj_key:
            self._reject("reference_trajectory", "type",
                         f"reference_trajectory: key {key[-90:]} has another type or "
                         f"hash than {self._expected_traj_key.rsplit('/', 2)[-2]} "
                         f"({self.distro})")
            return
        if self._attachment("reference_trajectory", sample.attachment) is None:
            return
        n = len(sample.payload)
        if n > M.MAX_TRAJECTORY_BYTES:
            self._reject("reference_trajectory", "too_large", f"JointTrajectory: {n} bytes")
            return
        if len(self._trajectories) >= TRAJECTORIES_MAX:
            self._reject("reference_trajectory", "buffer", f"JointTrajectory: "
                         f"{TRAJECTORIES_MAX} already wait for the participant's thread")
            return
        self._trajectories.append(sample.payload.to_bytes())
        self._wake.set()

    def _on_call(self, query, key: str, service: str) -> None:
        try:
            att = self._attachment(service, query.attachment)
            payload = b"" if query.payload is None else query.payload.to_bytes()
            if att is not None:
                M.check_trigger_request(payload)
        except M.MessageError as exc:
            self._reject(service, exc.cause, str(exc))
            att = None
        if att is None:
            try:
                query.reply_err(f"{service}: refused (see the edge's /rosout)")
            finally:
                query.drop()
            return
        cmd = COMMAND_OF[service]
        call = _ServiceCall(query, key, att[0], att[2], service)
        if service == "start":  # to the command path once its caller is known
            self.driver_watch.offer(call, P.encode_command(cmd))
            return
        self.bridge.offer_query(call, P.encode_command(cmd))

    # ---- the participant's thread ------------------------------------------------------
    def _run(self) -> None:
        while not self._connect():
            if self._halt.wait(RETRY_S):
                return
        status_every_s = max(DIAGNOSTICS_PERIOD_S, self.bridge.z["status_period_s"])
        while not self._halt.is_set():
            self._wake.wait(PUBLISH_PERIOD_S)
            self._wake.clear()
            if not self.scheduling and self.loop.thread_id:
                # One level under a SCHED_FIFO loop: a slice holding the interpreter lock
                # is then never descheduled for an ordinary process while the loop waits.
                self.scheduling = follow_fifo(self.loop.thread_id)
            try:
                self.driver_watch.take_waiting()
                self._take_trajectories()
                self._publish_rows()
                self._publish_events()
                now = time.monotonic()
                if now - self._status_sent_s >= status_every_s:
                    self._status_sent_s = now
                    self._publish_status()
            except Exception as exc:  # noqa: BLE001 - counted and noted, the thread goes on
                self._reject("participant", "internal", f"{type(exc).__name__}: {exc}")

    def _take_trajectories(self) -> None:
        while self._trajectories:
            payload = self._trajectories.popleft()
            self._yield_to_loop()
            try:
                traj = M.decode_trajectory(payload)
                if len(self.joints) == 1:
                    messages = [RT.place(traj, self.loop, self.loop.ctrl.config.lookahead,
                                         self.joints)]
                else:  # a message per channel, each with its channel's name
                    messages = RT.place_joints(traj, self.loop, self.joints)
            except M.MessageError as exc:
                self._reject("reference_trajectory", exc.cause, str(exc))
                continue
            for message in messages:
                self.bridge.offer_reference(message, len(message))

    def _yield_to_loop(self) -> None:
        """Return once the loop is idle for at least ``SLICE_MARGIN_S`` (its cycle done,
        its next wake ahead), or after ``GATE_WAIT_MAX_S``: the GIL is then free when the
        loop wants it. Sleeps past the loop's wake otherwise (the lock released)."""
        clock = time.perf_counter
        now = clock()
        give_up_s = now + GATE_WAIT_MAX_S
        while now < give_up_s:
            wake_s = self.loop.next_wake_s
            if now < wake_s - SLICE_MARGIN_S:
                return
            self.slices_deferred += 1
            ahead_s = wake_s - now if wake_s > now else 0.0
            time.sleep(min(ahead_s + self.loop.spin_s + LOOP_CYCLE_S, give_up_s - now))
            now = clock()

    def _put(self, topic: str, encode, stamp_ns: int | None = None) -> None:
        """One slice: wait for the loop's idle time, ``encode()`` the payload, put it."""
        self._yield_to_loop()
        t0 = time.perf_counter()
        payload = encode()
        entry = self.pubs[topic]
        pub, gid, seq = entry
        entry[2] = seq + 1
        try:
            pub.put(payload, attachment=W.encode_attachment(
                seq, time.time_ns() if stamp_ns is None else stamp_ns, gid))
            self.published[topic] += 1
        except Exception:  # noqa: BLE001 - a transport error must not stop the edge
            self.failed_puts += 1
        self.slice_us.add((time.perf_counter() - t0) * 1e6)
        time.sleep(0)  # the interpreter lock to a waiting loop: one message's Python at most

    def _publish_rows(self) -> None:
        """The rows as one telemetry message; one JointState (every joint, from the rows
        of one cycle) per cycle, or for the batch's last cycle (``ros2.joint_states``)."""
        tel, n_ch = self.loop.tel, len(self.joints)
        end = tel.written  # whole cycles: the loop commits a cycle's rows together
        start = max(self._rows_sent, end - MAX_CYCLES_PER_WAKE * n_ch)
        self.rows_skipped += (start - self._rows_sent) // n_ch
        if end <= start:
            return
        rows = tel.rows[np.arange(start, end) % tel.capacity]
        self._rows_sent = end
        epoch_minus_mono = time.time() - time.monotonic()
        cycles = J.cycles_of(rows, n_ch)
        for cycle in cycles if self.cfg["joint_states"] == "cycle" else cycles[-1:]:
            t_s = cycle[0, F["t_wall_s"]] + epoch_minus_mono
            angles_rad = np.radians(cycle[:, F["angle_deg"]])
            self._put("joint_states", lambda t=t_s, a=angles_rad: M.joint_state(
                t, self.joints, a), int(t_s * 1e9))
        self._put("telemetry", lambda: M.telemetry_rows(rows))
        last = cycles[-1]
        t_last_s = last[0, F["t_wall_s"]] + epoch_minus_mono
        for (topic, frame), row in zip(self._pressure, last, strict=True):
            self._put(topic, lambda f=frame, p=row[F["p_out_kpa"]] * 1e3: M.fluid_pressure(
                t_last_s, f, p))

    def _publish_status(self) -> None:
        sup, loop = self.loop.sup, self.loop
        fault = sup.state == State.FAULT
        message = sup.state.name + (f": {sup.fault.name}: {sup.fault_detail}" if fault else "")
        values = {"state": sup.state.name, "fault": sup.fault.name,
                  "fault_detail": sup.fault_detail, "cycle": loop.cycles,
                  "ref_index": loop.k_ref, "overruns": loop.overruns,
                  "method": loop.ctrl.config.method,
                  "references_accepted": self.bridge.references_accepted,
                  "rejections": sum(self.bridge.rejections.values()),
                  "ros2_rejections": sum(self.rejections.values())}
        statuses = [M.diagnostic_status(M.DIAG_ERROR if fault else M.DIAG_OK,
                                        f"{self.node}: controller", message, self.device,
                                        values)]
        if len(loop.channels) > 1:  # then one per joint
            statuses += J.joint_statuses(loop, self.node, self.device, self.joints)
        self._put("diagnostics", lambda: M.diagnostic_array(time.time(), statuses))

    # ---- events to /rosout (the events thread tees each one here) -----------------------
    def tee_events(self, publisher):
        participant = self

        class Tee:
            def put(self, payload: bytes) -> None:
                publisher.put(payload)
                participant._events.append(payload)

        return Tee()

    def _publish_events(self) -> None:
        while self._events:
            raw = self._events.popleft()
            self._put("rosout", lambda raw=raw: self._log(raw))

    def _log(self, raw: bytes) -> bytes:
        event = P.decode_event(raw)
        kind = event["kind"]
        level = EVENT_LEVEL.get(kind, M.LOG_INFO)
        if kind == "command" and not event.get("ok", True):
            level = M.LOG_WARN
        return M.log(time.time(), level, self.logger, _event_text(event), kind)


def _event_text(event: dict) -> str:
    kind = event["kind"]
    if kind == "state":
        return f"state {event.get('previous')} -> {event.get('state')}"
    if kind == "fault":
        return f"FAULT {event.get('fault')}: {event.get('detail')}"
    if kind == "command":
        return (f"command {event.get('cmd')}: " + ("ok" if event.get("ok") else
                                                   f"refused: {event.get('error')}"))
    if kind == "rejection":
        return f"rejected {event.get('what')} ({event.get('cause')}): {event.get('error')}"
    return f"{kind}: {event.get('detail', '')}"
