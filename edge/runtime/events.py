"""Events of the edge, published on ``<prefix>/<device>/events`` off the loop's thread.

The loop's thread only notes what happened (a state change or a fault seen after a cycle,
a command and its result, a rejected message, a plant change the controller detected, a
report of overruns) as
one small dict appended to a bounded deque, and only when something happens: a cycle
where nothing changes costs a few integer comparisons. A publisher thread encodes and
puts them every ``PUBLISH_PERIOD_S``. Every event has a ``seq`` (+1 per event noted), so
an event pushed out of the full deque, or a put that failed, shows as a gap, like
telemetry. Rejections are noted at most once per ``REJECTION_EVERY_S`` per cause; the
next one counts how many were ``suppressed``.
"""

from __future__ import annotations

import collections
import threading
import time

from prc_control.edge.control.kernel import CNT_DRIFT
from prc_control.edge.runtime.supervisor import Fault, State
from prc_control.shared import protocol as P

QUEUE_MAX = 1024             #: events waiting for the publisher, at most (oldest dropped)
PUBLISH_PERIOD_S = 0.05      #: the publisher wakes this often
REJECTION_EVERY_S = 0.1      #: at most one rejection event per cause in this interval


class EdgeEvents:
    """Note events on the loop's thread; publish them from a thread of their own.

    Parameters
    ----------
    loop : ControlLoop
        The loop whose state, fault and cycle the events report.
    """

    def __init__(self, loop) -> None:
        self.loop = loop
        self.queue: collections.deque[dict] = collections.deque(maxlen=QUEUE_MAX)
        self.seq = 0
        self.published = 0
        self.failed_puts = 0
        self._state = int(loop.sup.state)
        self._fault = int(loop.sup.fault)
        self._fault_cycle = loop.sup.fault_cycle
        self._ctrl = loop.ctrl
        self._drift = int(loop.ctrl.ints[CNT_DRIFT])
        self.drift_detections = 0  #: plant changes detected since the edge started
        self.drift_last_cycle = -1  #: the cycle the latest one was seen in (-1: none)
        self._overrun_reports = loop.overrun_reports
        self._last_rejection: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self._halt = threading.Event()
        self._thread: threading.Thread | None = None
        self._publisher = None
        self._seq_lock = threading.Lock()

    # ---- the loop's thread ---------------------------------------------------------
    def _note(self, kind: str, **fields) -> None:
        loop = self.loop
        with self._seq_lock:  # the ROS 2 participant's threads note rejections too
            self.queue.append({"seq": self.seq, "kind": kind, "cycle": loop.cycles,
                               "t_s": loop.cycles * loop.period_s,
                               "t_wall_s": time.monotonic(), **fields})
            self.seq += 1

    def watch(self) -> None:
        """After a cycle: note a state change, a newly latched fault, a plant change the
        controller detected and the loop's report of overruns."""
        loop = self.loop
        if loop.overrun_reports != self._overrun_reports:
            self._overrun_reports = loop.overrun_reports
            self._note("overruns", **loop.last_overrun_report)
        if loop.ctrl.ints[CNT_DRIFT] != self._drift or loop.ctrl is not self._ctrl:
            self._watch_drift()
        sup = loop.sup
        state, fault = int(sup.state), int(sup.fault)
        if state == self._state and fault == self._fault \
                and sup.fault_cycle == self._fault_cycle:
            return
        if state != self._state:
            self._note("state", previous=State(self._state).name, state=State(state).name,
                       fault=Fault(fault).name)
        if fault != Fault.NONE and (fault != self._fault or sup.fault_cycle != self._fault_cycle):
            where = {}
            if loop.body is not None:  # several channels: the one whose check tripped
                where = {"channel": loop.body.fault_channel, "group": loop.body.fault_group}
            self._note("fault", fault=Fault(fault).name, detail=sup.fault_detail,
                       fault_cycle=sup.fault_cycle, **where)
        self._state, self._fault, self._fault_cycle = state, fault, sup.fault_cycle

    def _watch_drift(self) -> None:
        ctrl = self.loop.ctrl
        n = int(ctrl.ints[CNT_DRIFT])
        if ctrl is not self._ctrl:  # a new controller (arm, a swap, a warm start) counts
            self._ctrl, self._drift = ctrl, n  # from what it brings
            return
        if n > self._drift:
            self.drift_detections += n - self._drift
            self.drift_last_cycle = self.loop.cycles - 1
            self._note("drift", response=ctrl.config.drift, detections=n,
                       detail=f"plant change detected at cycle {self.loop.cycles - 1} "
                              f"(response {ctrl.config.drift}, detection {n} of this run)")
        self._drift = n

    def command(self, cmd: str, args: dict, ok: bool, error: str = "",
                cause: str = "") -> None:
        """A command and its result (after its reply was sent)."""
        self.watch()  # a state change the command made comes first
        self._note("command", cmd=cmd, args=args, ok=ok, error=error, cause=cause,
                   state=self.loop.sup.state.name)

    def rejection(self, what: str, cause: str, error: str) -> None:
        """A refused reference chunk or command payload (rate-limited per cause)."""
        now = time.monotonic()
        key = f"{what}/{cause}"
        if now - self._last_rejection.get(key, -1e9) < REJECTION_EVERY_S:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return
        self._last_rejection[key] = now
        self._note("rejection", what=what, cause=cause, error=error,
                   suppressed=self._suppressed.pop(key, 0))

    # ---- the publisher thread ------------------------------------------------------
    def start(self, publisher) -> None:
        """Publish with ``publisher.put(bytes)`` from a daemon thread until ``close``."""
        self._publisher = publisher
        self._thread = threading.Thread(target=self._run, name="edge-events", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._halt.wait(PUBLISH_PERIOD_S):
            self.flush()

    def flush(self) -> None:
        """Publish every queued event (the publisher thread, or ``close``)."""
        if self._publisher is None:
            return
        while self.queue:
            try:
                event = self.queue.popleft()
            except IndexError:
                return
            try:
                self._publisher.put(P.encode_event(event))
                self.published += 1
            except Exception:  # noqa: BLE001 - a lost event shows as a seq gap
                self.failed_puts += 1

    def close(self) -> None:
        """Stop the thread and publish what is left (the loop has stopped)."""
        self._halt.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.watch()
        self.flush()
