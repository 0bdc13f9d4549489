"""The zenoh bridge, serviced by the control loop's own thread.

Commands arrive in a zenoh ``RingChannel`` (filled by zenoh's Rust threads without the
GIL) and are drained with ``try_recv()`` after each valve write. References arrive
through a minimal callback on zenoh's callback thread: it copies the payload into an
inbox (a deque) and rings a doorbell (one byte into a non-blocking pipe), nothing else.
The loop waits for its next deadline on that doorbell (``wait``) instead of sleeping
blind, so a reference chunk is decoded into the buffer within a few hundred microseconds
of its arrival rather than up to a period later; the wait never runs into the spin tail.
Telemetry and status go out with ``put()`` under congestion control DROP after the
cycle's outputs are written, so a stalled consumer can never block the loop (see the
README for the measurements behind this design).
"""

from __future__ import annotations

import collections
import copy
import math
import os
import select
import subprocess
import sys
import tempfile
import time

import numpy as np

from edge.control.controller import Controller
from edge.control.kernel import C_KD, C_KP, S_EPREV, S_K, S_PRIME, S_UBAR
from edge.runtime.supervisor import State
from edge.runtime.telemetry import FIELDS
from shared import protocol as P
from shared.config import cross_checks, merge
from shared.zenoh_config import DEFAULT_EDGE_ENDPOINT, make_config

RUNTIME_SECTIONS = ("controller", "supervisor")
INBOX_MAX = 4096          #: reference payloads held between two drains, at most
DRAIN_MARGIN_S = 1e-4     #: an early drain stops this long before the loop's wake-up time


class ZenohBridge:
    """References in, telemetry and status out, commands answered, a liveliness token."""

    def __init__(self, app) -> None:
        self.app = app
        self.loop = app.loop
        z = app.cfg["zenoh"]
        self.z = z
        self.keys = P.Keys(z["prefix"], app.cfg["device"]["name"])
        self.rejections = dict.fromkeys((*P.CAUSES, "buffer"), 0)
        self.references_accepted = 0
        self.commands_handled = 0
        self.seq = 0
        self.published_rows = 0
        self.dropped_puts = 0
        self._pending_bench = None
        self.session = None
        wall = self.loop.wall_period_s
        self.status_every = max(1, int(round(z["status_period_s"] / wall)))
        self.batch = z["telemetry_batch"]
        self.max_msgs = z["max_messages_per_cycle"]
        self._inbox: collections.deque[bytes] = collections.deque()
        self.inbox_overflow = 0  # written by the callback thread only
        self.early_drains = 0
        self._bell_r = self._bell_w = -1

    def open(self) -> None:
        import zenoh

        listen = self.z["listen"] or ([] if self.z["config_file"] else [DEFAULT_EDGE_ENDPOINT])
        cfg = make_config(self.z["config_file"], "peer", listen, self.z["connect"])
        try:
            self.session = zenoh.open(cfg)
        except zenoh.ZError as exc:
            raise ValueError(f"zenoh: cannot open a session (listen {self.z['listen']}, "
                             f"connect {self.z['connect']}): {exc}") from None
        s = self.session
        drop = zenoh.CongestionControl.DROP
        # Not express: with DROP, an express message takes a whole batch of zenoh's small
        # transmit queue, and a demo at 20x real time lost a telemetry batch that way
        # (README, "Over the network").
        self.pub_tel = s.declare_publisher(self.keys.telemetry, encoding="application/msgpack",
                                           congestion_control=drop)
        self.pub_status = s.declare_publisher(self.keys.status,
                                              encoding="application/msgpack",
                                              congestion_control=drop)
        self._bell_r, self._bell_w = os.pipe2(os.O_NONBLOCK | os.O_CLOEXEC)
        self.sub_ref = s.declare_subscriber(self.keys.reference, self._on_reference_sample)
        self.queryable = s.declare_queryable(self.keys.command, zenoh.handlers.RingChannel(64))
        self.token = s.liveliness().declare_token(self.keys.alive)
        self.published_rows = self.loop.tel.written

    def close(self) -> None:
        if self.session is None:
            return
        if self._pending_bench is not None:  # answer it: the process is going away
            query, proc, path, _ = self._pending_bench
            proc.kill()
            proc.wait()
            self._pending_bench = None
            self._answer(query, P.encode_reply(False, error="bench: edge shutting down",
                                               cause="range"))
            os.unlink(path)
        self.publish_telemetry()
        self.publish_status()
        for entity in (self.token, self.queryable, self.sub_ref, self.pub_status, self.pub_tel):
            try:
                entity.undeclare()
            except Exception:  # noqa: BLE001 - best effort at shutdown
                pass
        self.session.close()
        self.session = None
        for fd in (self._bell_r, self._bell_w):
            os.close(fd)
        self._bell_r = self._bell_w = -1

    # ---- zenoh's callback thread: copy, ring, return -------------------------------------
    def _on_reference_sample(self, sample) -> None:
        if len(self._inbox) >= INBOX_MAX:
            self.inbox_overflow += 1
            return
        self._inbox.append(sample.payload.to_bytes())
        try:
            os.write(self._bell_w, b"\0")
        except OSError:  # the pipe is full: the loop is due to wake anyway
            pass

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
        for _ in range(self.max_msgs):
            if not inbox or time.perf_counter() >= until_s:
                break
            self._on_reference(inbox.popleft())

    # ---- once per cycle ---------------------------------------------------------------
    def service(self, loop) -> None:
        self.drain_references()
        for _ in range(self.max_msgs):
            query = self.queryable.try_recv()
            if query is None:
                break
            self._on_query(query)
        if self._pending_bench is not None:
            self._poll_bench()
        if loop.tel.written - self.published_rows >= self.batch:
            self.publish_telemetry()
        if loop.cycles % self.status_every == 0:
            self.publish_status()

    def _on_reference(self, payload: bytes) -> None:
        sup = self.loop.sup
        try:
            chunk = P.decode_reference(payload, sup.angle_min, sup.angle_max)
        except P.ProtocolError as exc:
            self.rejections[exc.cause] += 1
            return
        buf = self.loop.ref
        if buf.put(chunk.start, chunk.samples) == 0 and chunk.samples.shape[0]:
            self.rejections["buffer"] += 1
            return
        if chunk.end is not None:
            buf.set_end(chunk.end)
        self.references_accepted += 1
        self.loop.ref_rx_index = float(chunk.start)
        self.loop.ref_rx_wall_s = time.monotonic()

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
        return {"device": self.keys.device, "state": sup.state.name, "fault": sup.fault.name,
                "fault_detail": sup.fault_detail, "fault_cycle": sup.fault_cycle,
                "cycle": loop.cycles, "ref_index": loop.k_ref,
                "buffer_level": loop.ref.level(loop.k_ref),
                "buffer_capacity": loop.ref.capacity, "buffer_highest": loop.ref.highest,
                "method": loop.ctrl.config.method, "kp": loop.ctrl.config.kp,
                "kd": loop.ctrl.config.kd, "overruns": loop.overruns,
                "lateness_p99_us": _finite(loop.lateness.percentile(99.0)),
                "lateness_max_us": loop.lateness.max_us,
                "telemetry_seq": self.seq,
                "rejections": {**self.rejections,
                               "buffer": self.rejections["buffer"] + self.inbox_overflow},
                "references_accepted": self.references_accepted,
                "early_drains": self.early_drains,
                "completed_runs": loop.completed_runs, "rls_resets": loop.rls_resets,
                "rate_hz": self.app.cfg["loop"]["rate_hz"], "time_scale": self.app.time_scale,
                "trace_p": loop.ctrl.trace_p, "rss_mb": _rss_mb(),
                "compute_p50_us": _finite(loop.compute.percentile(50.0))}

    def publish_status(self) -> None:
        try:
            self.pub_status.put(P.encode_status(self.status()))
        except Exception:  # noqa: BLE001
            self.dropped_puts += 1

    # ---- commands -----------------------------------------------------------------------
    def _on_query(self, query) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        try:
            cmd, args = P.decode_command(payload)
        except P.ProtocolError as exc:
            self.rejections[exc.cause] += 1
            self._answer(query, P.encode_reply(False, error=str(exc), cause=exc.cause))
            return
        if cmd == "bench":
            self._start_bench(query, args)  # answered (and dropped) when the child ends
            return
        try:
            result = self._run(cmd, args)
        except CommandError as exc:
            self._answer(query, P.encode_reply(False, error=str(exc), cause="range"))
            return
        self.commands_handled += 1
        self._answer(query, P.encode_reply(True, result))
        self.publish_status()

    def _answer(self, query, payload: bytes) -> None:
        try:
            query.reply(self.keys.command, payload)
        finally:
            query.drop()

    def _run(self, cmd: str, args: dict) -> dict:
        loop, sup = self.loop, self.loop.sup
        simple = {"arm": loop.arm, "start": loop.start, "stop": sup.stop,
                  "disarm": sup.disarm, "reset": sup.reset}
        if cmd in simple:
            err = simple[cmd]()
            if err:
                raise CommandError(err)
            return self.status()
        if cmd == "status":
            return self.status()
        if cmd == "get_config":
            return {"config": _jsonable(self.app.cfg)}
        if cmd == "set_gains":
            return self._set_gains(args)
        if cmd == "set_method":
            return self._set_method(args)
        if cmd == "set_config":
            return self._set_config(args["changes"])
        raise CommandError(f"{cmd}: not handled")

    def _set_gains(self, args: dict) -> dict:
        """Gains change in place: the incremental law makes it bumpless."""
        app, ctrl = self.app, self.loop.ctrl
        app.ctrl_config = app.ctrl_config.replace(**args)
        app.cfg["controller"].update(args)
        cfg = ctrl.arrays["cfg"]
        if "kp" in args:
            cfg[C_KP] = args["kp"]
        if "kd" in args:
            cfg[C_KD] = args["kd"]
        ctrl.config = ctrl.config.replace(**args)
        return self.status()

    def _set_method(self, args: dict) -> dict:
        """A new controller; while running, it starts from the command being applied."""
        app, loop = self.app, self.loop
        try:
            app.ctrl_config = app.ctrl_config.replace(**args)
        except ValueError as exc:
            raise CommandError(str(exc)) from None
        app.cfg["controller"].update(args)
        old = loop.ctrl
        new = Controller(app.ctrl_config)
        if loop.sup.state == State.RUNNING:
            # Bumpless: ubar_{k-1} and e~_{k-1} carry over, and the new readout's first
            # feed-forward value counts as already applied: only its changes act.
            fst = new.arrays["fst"]
            fst[S_UBAR] = old.command_kpa
            fst[S_EPREV] = old.arrays["fst"][S_EPREV]
            fst[S_K] = 0.0
            fst[S_PRIME] = 1.0
        loop.ctrl = new
        return self.status()

    def _set_config(self, changes: dict) -> dict:
        if self.loop.sup.state == State.RUNNING:
            raise CommandError("set_config: not while RUNNING (stop first)")
        if "lookahead" in changes.get("controller", {}) and \
                changes["controller"]["lookahead"] != self.app.cfg["controller"]["lookahead"]:
            raise CommandError("set_config: controller.lookahead sizes the loop's buffers; "
                               "change it in the file and restart")
        bad = [k for k in changes if k not in RUNTIME_SECTIONS]
        if bad:
            raise CommandError(f"set_config: section(s) {', '.join(map(str, bad))} cannot "
                               f"change at run time (only {', '.join(RUNTIME_SECTIONS)}); "
                               f"edit the file and restart")
        trial = copy.deepcopy(self.app.cfg)
        problems = merge(trial, changes) or cross_checks(trial)
        if problems:
            raise CommandError("set_config: " + "; ".join(problems))
        from edge.runtime.app import controller_config
        from edge.runtime.supervisor import Supervisor

        try:
            ctrl_config = controller_config(trial)
        except ValueError as exc:
            raise CommandError(f"set_config: {exc}") from None
        self.app.cfg.update(trial)
        self.app.ctrl_config = ctrl_config
        old = self.loop.sup
        sup = Supervisor(trial["supervisor"], self.app.period_s,
                         trial["loop"]["max_consecutive_overruns"])
        sup.state, sup.fault, sup.fault_detail = old.state, old.fault, old.fault_detail
        sup.fault_cycle, sup.faults_total = old.fault_cycle, old.faults_total
        self.loop.sup = sup
        self.loop.rls_policy = trial["supervisor"]["rls_policy"]
        self.loop.weight_limit = float(trial["supervisor"]["rls_weight_limit"])
        self.loop.ctrl = Controller(ctrl_config)
        return {"config": _jsonable(self.app.cfg)}

    # ---- benchmark in a child process (the loop keeps running) -------------------------
    def _start_bench(self, query, args: dict) -> None:
        if self._pending_bench is not None:
            self._answer(query, P.encode_reply(False, error="bench: already running",
                                               cause="range"))
            return
        out = tempfile.NamedTemporaryFile(suffix=".json", delete=False)
        out.close()
        cmd = [sys.executable, "-m", "edge.cli", "bench", "cost", "--json", out.name]
        if args.get("quick", True):
            cmd.append("--quick")
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                env={**os.environ, "PRC_BENCH_CHILD": "1"})
        # The query must outlive this call: keep it; zenoh answers when we reply.
        self._pending_bench = (query, proc, out.name, time.monotonic())

    def _poll_bench(self) -> None:
        query, proc, path, t0 = self._pending_bench
        if proc.poll() is None:
            return
        import json

        self._pending_bench = None
        try:
            if proc.returncode == 0:
                with open(path) as fh:
                    result = json.load(fh)
                result["wall_s"] = time.monotonic() - t0
                self._answer(query, P.encode_reply(True, result))
            else:
                err = proc.stderr.read().decode(errors="replace")[-500:] if proc.stderr else ""
                self._answer(query, P.encode_reply(
                    False, error=f"bench failed ({proc.returncode}): {err}", cause="range"))
        finally:
            os.unlink(path)


class CommandError(Exception):
    """A command that is valid but not allowed now; the message says why."""


def _rss_mb() -> float:
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20
    except (OSError, ValueError):
        return -1.0


def _finite(x: float) -> float:
    return float(x) if math.isfinite(x) else -1.0


def _jsonable(cfg: dict) -> dict:
    out = {}
    for k, v in cfg.items():
        if isinstance(v, dict):
            out[k] = _jsonable(v)
        elif isinstance(v, float) and not math.isfinite(v):
            out[k] = str(v)
        else:
            out[k] = v
    return out
