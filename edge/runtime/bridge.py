"""The zenoh bridge: decode, call the commands, encode; serviced by the loop's own thread.

References and commands arrive through two minimal callbacks on zenoh's threads. Each one
checks the payload's size *before* copying it (an oversize payload is counted, and a
command answered, at once), copies the rest into a bounded inbox (by count and by bytes),
rings a doorbell (one byte into a non-blocking pipe) and returns. The loop waits for its
next deadline on that doorbell (``wait``), so a reference chunk is decoded within a few
hundred microseconds of its arrival; commands are taken after each cycle's valve write
(``service``). Decoding happens on the loop's thread but within a budget: every payload is
first walked by the compiled ``shared.msgpack_guard`` (at most ``MAX_OBJECTS`` steps), so
one message costs a bounded time, and a cycle stops taking messages once
``DECODE_BUDGET_S`` is spent; the rest wait in the inbox. A failure in the edge's own
handling of a message is counted under the cause ``internal`` with one rate-limited log
line, never raised.

Telemetry and status go out with ``put()`` under congestion control DROP after the
cycle's outputs are written, so a stalled consumer can never block the loop.
"""

from __future__ import annotations

import collections
import math
import os
import select
import threading
import time

import numpy as np

from prc_control.edge.runtime.commands import CommandError, Commands, Pending
from prc_control.edge.runtime.events import EdgeEvents
from prc_control.edge.runtime.supervisor import Fault, State
from prc_control.edge.runtime.telemetry import FIELDS
from prc_control.edge.runtime.timing import Histogram, finite_or_minus_one, rss_mb
from prc_control.shared import protocol as P
from prc_control.shared.text import brief
from prc_control.shared.version import version
from prc_control.shared.zenoh_config import DEFAULT_EDGE_ENDPOINT, make_config

INBOX_MAX = 4096               #: reference payloads held between two drains, at most
INBOX_MAX_BYTES = 8 * 2 ** 20  #: ... and their bytes, at most
QUERIES_MAX = 64               #: commands waiting for the loop, at most
DRAIN_MARGIN_S = 3e-4          #: an early drain stops this long before the loop's wake-up
DECODE_BUDGET_S = 1e-3         #: decoding per cycle after the valve write, at most
LOG_EVERY_S = 1.0              #: at most one log line per second for internal failures
EDGE_VERSION = version()


def channel_status(ch) -> dict:
    """One channel's part of the status (docs/protocol.md section 4)."""
    sup, cfg = ch.sup, ch.ctrl.config
    return {"name": ch.name, "index": ch.index, "group": ch.group,
            "state": sup.state.name, "fault": sup.fault.name,
            "fault_detail": sup.fault_detail, "method": cfg.method, "readout": cfg.readout,
            "kp": cfg.kp, "kd": cfg.kd, "ref_index": ch.k_ref,
            "buffer_level": ch.ref.level(ch.k_ref), "completed_runs": ch.completed_runs}


class ZenohBridge:
    """References in, telemetry and status out, commands answered, a liveliness token.

    Parameters
    ----------
    cfg : dict
        The edge configuration (``zenoh`` and ``device`` sections are read).
    loop : ControlLoop
        The loop whose buffer takes the references and whose state is reported.
    commands : Commands
        What a decoded command is handed to.
    time_scale : float
        Simulated seconds per wall second, for the status.
    """

    def __init__(self, cfg: dict, loop, commands: Commands, time_scale: float = 1.0) -> None:
        self.cfg = cfg
        self.loop = loop
        self.commands = commands
        self.time_scale = time_scale
        z = cfg["zenoh"]
        self.z = z
        self.keys = P.Keys(z["prefix"], cfg["device"]["name"])
        self.rejections = dict.fromkeys((*P.CAUSES, "buffer"), 0)
        # Written by zenoh's callback threads only (a payload refused before the inbox).
        self.rx_too_large = 0
        self.rx_buffer = 0
        self.references_accepted = 0
        self.commands_handled = 0
        self.seq = 0
        self.published_rows = 0
        self.dropped_puts = 0
        self.decode = Histogram()
        self.decode_max_us = 0.0
        self.decode_max_bytes = 0
        self._waiting: dict[int, tuple] = {}  # id(pending) -> (pending, query, args)
        self.events = EdgeEvents(loop)
        self.session = None
        wall = self.loop.wall_period_s
        self.status_every = max(1, int(round(z["status_period_s"] / wall)))
        self.batch = z["telemetry_batch"]
        self.max_msgs = z["max_messages_per_cycle"]
        self._inbox: collections.deque[bytes] = collections.deque()
        self._inbox_in_bytes = 0   # written by the callback thread only
        self._inbox_out_bytes = 0  # written by the loop's thread only
        self._queries: collections.deque = collections.deque()
        self.early_drains = 0
        self._driver_gone = ""  # session id of a driver whose token vanished (callback)
        self._last_log_s = -math.inf
        self._unlogged = 0
        self._bell_r = self._bell_w = -1
        self._inbox_lock = threading.Lock()  # the two writers: zenoh's and ROS 2's threads
        self.ros = None  # the ROS 2 participant (edge/runtime/ros2.py), when [ros2] is on
        self.ros_driver = None  # the ROS 2 node that started the run (ros2_driver.RosDriver)

    def open(self) -> None:
        import zenoh

        from prc_control.shared.endpoints import check_free

        listen = self.z["listen"] or ([] if self.z["config_file"] else [DEFAULT_EDGE_ENDPOINT])
        for endpoint in listen:
            check_free(endpoint, "zenoh.listen")
        cfg = make_config(self.z["config_file"], "peer", listen, self.z["connect"])
        try:
            self.session = zenoh.open(cfg)
        except zenoh.ZError as exc:
            raise ValueError(f"zenoh: cannot open a session (listen {self.z['listen']}, "
                             f"connect {self.z['connect']}): {exc}") from None
        s = self.session
        drop = zenoh.CongestionControl.DROP
        # Not express: with DROP, an express message takes a whole batch of zenoh's small
        # transmit queue, and a demo at 20x real time lost a telemetry batch that way.
        self.pub_tel = s.declare_publisher(self.keys.telemetry, encoding="application/msgpack",
                                           congestion_control=drop)
        self.pub_status = s.declare_publisher(self.keys.status,
                                              encoding="application/msgpack",
                                              congestion_control=drop)
        self.pub_events = s.declare_publisher(self.keys.events,
                                              encoding="application/msgpack",
                                              congestion_control=drop)
        self.events.start(self.pub_events if self.ros is None
                          else self.ros.tee_events(self.pub_events))
        self._bell_r, self._bell_w = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        self.sub_ref = s.declare_subscriber(self.keys.reference, self._on_reference_sample)
        self.sub_driver = s.liveliness().declare_subscriber(f"{self.keys.driver}/*",
                                                            self._on_driver, history=True)
        self.queryable = s.declare_queryable(self.keys.command, self._on_query_arrival)
        self.token = s.liveliness().declare_token(self.keys.alive)
        self.published_rows = self.loop.tel.written

    def close(self) -> None:
        if self.session is None:
            return
        for pending in self.commands.close():
            self._finish(pending)
        while self._queries:
            query, _ = self._queries.popleft()
            self._answer(query, P.encode_reply(False, error="edge shutting down",
                                               cause="range"))
        self.publish_telemetry()
        self.publish_status()
        self.events.close()
        for entity in (self.token, self.queryable, self.sub_driver, self.sub_ref,
                       self.pub_events, self.pub_status, self.pub_tel):
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001 - best effort at shutdown
                pass
        self.session.close()
        self.session = None
        for fd in (self._bell_r, self._bell_w):
            os.close(fd)
        self._bell_r = self._bell_w = -1

    # ---- zenoh's callback threads: check the size, copy, ring, return --------------------
    def _on_reference_sample(self, sample) -> None:
        payload = sample.payload
        n = len(payload)
        if n > P.MAX_MESSAGE_BYTES:
            self.rx_too_large += 1
            return
        self.offer_reference(payload, n)

    def offer_reference(self, payload, n: int) -> bool:
        """Queue one reference payload (``bytes`` or zenoh's) of ``n`` bytes for the loop,
        as it came from the wire; False (counted under ``buffer``) if the inbox is full."""
        with self._inbox_lock:
            held = self._inbox_in_bytes - self._inbox_out_bytes
            if len(self._inbox) >= INBOX_MAX or held + n > INBOX_MAX_BYTES:
                self.rx_buffer += 1
                return False
            self._inbox_in_bytes += n
            self._inbox.append(payload if isinstance(payload, bytes) else payload.to_bytes())
        try:
            os.write(self._bell_w, b"\0")
        except OSError:  # the pipe is full: the loop is due to wake anyway
            pass
        return True

    def _on_query_arrival(self, query) -> None:
        payload = query.payload
        n = len(payload) if payload is not None else 0
        if n > P.MAX_MESSAGE_BYTES:
            self.rx_too_large += 1
            self._answer(query, P.encode_reply(
                False, error=f"too_large: command: {n} bytes > {P.MAX_MESSAGE_BYTES}",
                cause="too_large"))
            return
        self.offer_query(query, payload.to_bytes() if payload is not None else b"")

    def offer_query(self, query, payload: bytes) -> None:
        """Queue one command for the loop; ``query`` has ``reply(key, bytes)`` and
        ``drop()`` (a zenoh query, or a ROS 2 service call's adapter)."""
        if len(self._queries) >= QUERIES_MAX:
            self.rx_buffer += 1
            self._answer(query, P.encode_reply(
                False, error=f"busy: {QUERIES_MAX} commands already wait for the loop",
                cause="buffer"))
            return
        self._queries.append((query, payload))

    def _on_driver(self, sample) -> None:
        """A driver's liveliness token came or went; the loop acts on a loss (service)."""
        import zenoh

        if sample.kind == zenoh.SampleKind.DELETE:
            self._driver_gone = str(sample.key_expr).rsplit("/", 1)[-1]

    # ---- the loop's wait for its next deadline ----------------------------------------
    def wait(self, until_s: float) -> bool:
        """Sleep until ``perf_counter() >= until_s`` or a reference arrives; on arrival,
        decode what came (stopping ``DRAIN_MARGIN_S`` before ``until_s``) and return True."""
        timeout_s = until_s - time.perf_counter()
        if timeout_s <= 0.0:
            return False
        ready, _, _ = select.select((self._bell_r,), (), (), timeout_s)
        if not ready:
            return False
        try:
            os.read(self._bell_r, 4096)
        except BlockingIOError:
            pass
        self.early_drains += 1
        self.drain_references(until_s - DRAIN_MARGIN_S)
        return True

    def drain_references(self, until_s: float = math.inf) -> None:
        """Decode up to ``max_messages_per_cycle`` inbox payloads, stopping at ``until_s``."""
        inbox = self._inbox
        clock = time.perf_counter
        for _ in range(self.max_msgs):
            if not inbox or clock() >= until_s:
                break
            payload = inbox.popleft()
            self._inbox_out_bytes += len(payload)
            try:
                self._on_reference(payload)
            except Exception as exc:  # noqa: BLE001 - counted and logged, never raised
                self._internal("reference", exc)

    # ---- once per cycle ---------------------------------------------------------------
    def service(self, loop) -> None:
        self.events.watch()
        if self._driver_gone:
            self._on_driver_lost(loop)
        driver = self.ros_driver  # a run started over ROS 2: its node's watch (ros2_driver)
        if driver is not None and (driver.gone or loop.sup.state != State.RUNNING):
            self.ros_driver = None
            driver.ended(loop)
        clock = time.perf_counter
        until_s = clock() + DECODE_BUDGET_S
        for _ in range(self.max_msgs):
            if not self._queries or clock() >= until_s:
                break
            query, payload = self._queries.popleft()
            try:
                self._on_query(query, payload)
            except Exception as exc:  # noqa: BLE001 - counted, answered and logged
                self._internal("command", exc, query)
        self.drain_references(until_s)
        for pending in self.commands.poll():
            self._finish(pending)
        # telemetry_batch cycles, each a row per channel (docs/protocol.md section 7)
        if loop.tel.written - self.published_rows >= self.batch * len(loop.channels):
            self.publish_telemetry()
            if self.ros is not None:
                self.ros.kick()
        if loop.cycles % self.status_every == 0:
            self.publish_status()

    def _on_driver_lost(self, loop) -> None:
        """A driving session vanished: a running device stops (latched, vented next cycle)."""
        zid, self._driver_gone = self._driver_gone, ""
        if loop.sup.state == State.RUNNING:
            loop.sup.trip(Fault.DRIVER_LOST, f"the driving session {zid[:16]} is gone (its "
                                              f"liveliness token ended: killed, or its "
                                              f"network lost for its lease)")
            loop.events.append(f"cycle {loop.cycles}: FAULT DRIVER_LOST: driver {zid[:16]} "
                               f"gone; outputs vented")

    def _timed(self, t0: float, n_bytes: int) -> None:
        """Record the time since ``t0`` spent decoding one message of ``n_bytes``."""
        us = (time.perf_counter() - t0) * 1e6
        self.decode.add(us)
        if us > self.decode_max_us:
            self.decode_max_us, self.decode_max_bytes = us, n_bytes

    def _internal(self, what: str, exc: Exception, query=None) -> None:
        """The edge's own handling failed: count, answer, log at most once a second."""
        self.rejections["internal"] += 1
        text = f"internal: the edge failed handling this {what} " \
               f"({type(exc).__name__}: {brief(str(exc))}); it was dropped, the edge goes on"
        if query is not None:
            try:
                self._answer(query, P.encode_reply(False, error=text, cause="internal"))
            except Exception:  # noqa: BLE001 - the reply is best effort here
                pass
        now = time.monotonic()
        if now - self._last_log_s >= LOG_EVERY_S:
            more = f" ({self._unlogged} more since the last line)" if self._unlogged else ""
            self.loop.events.append(f"cycle {self.loop.cycles}: {text}{more}")
            self._last_log_s, self._unlogged = now, 0
        else:
            self._unlogged += 1

    def _on_reference(self, payload: bytes) -> None:
        sup = self.loop.sup
        t0 = time.perf_counter()
        try:
            chunk = P.decode_reference(payload, sup.angle_min, sup.angle_max)
        except P.ProtocolError as exc:
            self.rejections[exc.cause] += 1
            self.events.rejection("reference", exc.cause, str(exc))
            return
        finally:
            self._timed(t0, len(payload))
        loop = self.loop
        if chunk.channel is None:
            targets = loop.channels  # a chunk without a channel is for every channel
        else:
            try:
                targets = (loop.channel(chunk.channel),)
            except KeyError as exc:
                self.rejections["range"] += 1
                self.events.rejection("reference", "range", f"reference.channel: {exc.args[0]}")
                return
        now = time.monotonic()
        for ch in targets:
            buf = ch.ref
            if buf.put(chunk.start, chunk.samples) == 0 and chunk.samples.shape[0]:
                self.rejections["buffer"] += 1
                where = f" for channel {ch.name}" if loop.body is not None else ""
                self.events.rejection("reference", "buffer", f"chunk at {chunk.start}"
                                      f"{where} refused by the buffer (ref_index {ch.k_ref})")
                return
            if chunk.end is not None:
                buf.set_end(chunk.end)
            ch.ref_rx_index = float(chunk.start)
            ch.ref_rx_wall_s = now
        self.references_accepted += 1

    def publish_telemetry(self) -> None:
        tel = self.loop.tel
        end = tel.written
        start = max(self.published_rows, end - tel.capacity)
        if end <= start:
            return
        idx = np.arange(start, end) % tel.capacity
        payload = P.encode_telemetry(self.seq, FIELDS, tel.rows[idx])
        try:
            self.pub_tel.put(payload)
        except Exception:  # noqa: BLE001 - a transport error must not stop the loop
            self.dropped_puts += 1
        self.seq += 1
        self.published_rows = end

    def status(self) -> dict:
        loop, sup = self.loop, self.loop.sup
        return {"device": self.keys.device, "version": EDGE_VERSION,
                "state": sup.state.name, "fault": sup.fault.name,
                "fault_detail": sup.fault_detail, "fault_cycle": sup.fault_cycle,
                "cycle": loop.cycles, "ref_index": loop.k_ref,
                "buffer_level": loop.ref.level(loop.k_ref),
                "buffer_capacity": loop.ref.capacity, "buffer_highest": loop.ref.highest,
                "method": loop.ctrl.config.method, "kp": loop.ctrl.config.kp,
                "kd": loop.ctrl.config.kd, "overruns": loop.overruns,
                "lateness_p99_us": finite_or_minus_one(loop.lateness.percentile(99.0)),
                "lateness_max_us": loop.lateness.max_us,
                "telemetry_seq": self.seq,
                "rejections": {**self.rejections,
                               "too_large": self.rejections["too_large"] + self.rx_too_large,
                               "buffer": self.rejections["buffer"] + self.rx_buffer},
                "references_accepted": self.references_accepted,
                "early_drains": self.early_drains,
                "completed_runs": loop.completed_runs, "rls_resets": loop.rls_resets,
                "rate_hz": self.cfg["loop"]["rate_hz"], "time_scale": self.time_scale,
                "trace_p": loop.ctrl.trace_p, "rss_mb": rss_mb(),
                "readout": loop.ctrl.config.readout,
                "weights_max_abs": float(np.max(np.abs(loop.ctrl.weights), initial=0.0)),
                "readout_counters": loop.ctrl.counters(),
                "compute_p50_us": finite_or_minus_one(loop.compute.percentile(50.0)),
                "decode_max_us": self.decode_max_us, "decode_max_bytes": self.decode_max_bytes,
                "decode_p99_us": finite_or_minus_one(self.decode.percentile(99.0)),
                "drift": loop.ctrl.config.drift,
                "drift_detections": self.events.drift_detections,
                "drift_last_cycle": self.events.drift_last_cycle,
                "channels": [channel_status(ch) for ch in loop.channels],
                **({} if self.ros is None else {"ros2": self.ros.counters()})}

    def publish_status(self) -> None:
        try:
            self.pub_status.put(P.encode_status(self.status()))
        except Exception:  # noqa: BLE001
            self.dropped_puts += 1

    # ---- commands: decode, call, encode -------------------------------------------------
    def _on_query(self, query, payload: bytes) -> None:
        t0 = time.perf_counter()
        try:
            cmd, args = P.decode_command(payload)
        except P.ProtocolError as exc:
            self._timed(t0, len(payload))
            self.rejections[exc.cause] += 1
            self._answer(query, P.encode_reply(False, error=str(exc), cause=exc.cause))
            self.events.rejection("command", exc.cause, str(exc))
            return
        self._timed(t0, len(payload))
        try:
            result = self.commands.run(cmd, args)
        except CommandError as exc:
            self._answer(query, P.encode_reply(False, error=str(exc), cause="range"))
            self._note(cmd, args, False, str(exc))
            return
        if cmd == "start":  # the run's ROS 2 driver; a start not over ROS 2 has none
            self.ros_driver = getattr(query, "driver", None)
            if self.ros_driver is not None:
                self.ros_driver.check()
        if isinstance(result, Pending):
            self._waiting[id(result)] = (result, query, args)  # answered by _finish
            return
        self.commands_handled += 1
        self._answer(query, P.encode_reply(True, result))
        self._note(cmd, args, True)
        self.publish_status()

    def _note(self, cmd: str, args: dict, ok: bool, error: str = "") -> None:
        """An event for a command that acts (``status`` and ``get_config`` only read)."""
        if cmd not in ("status", "get_config"):
            self.events.command(cmd, args, ok, error, "" if ok else "range")

    def _finish(self, pending: Pending) -> None:
        waiting = self._waiting.pop(id(pending), None)
        if waiting is None:  # nobody waits for it (its query failed before it was kept)
            return
        _, query, args = waiting
        if pending.error:
            self._answer(query, P.encode_reply(False, error=pending.error, cause="range"))
            self._note(pending.cmd, args, False, pending.error)
            return
        self.commands_handled += 1
        self._answer(query, P.encode_reply(True, pending.result))
        self._note(pending.cmd, args, True)
        if pending.cmd != "bench":
            self.publish_status()

    def _answer(self, query, payload: bytes) -> None:
        try:
            query.reply(self.keys.command, payload)
        finally:
            query.drop()

