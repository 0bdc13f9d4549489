"""The periodic control loop: read -> supervise -> control -> write -> telemetry.

``ControlLoop.cycle()`` is one period and can be driven directly by tests; ``run()`` adds
the pacing: absolute deadlines (never "work then sleep a period", which drifts), a sleep
to ``deadline - spin`` and a short busy-wait to the deadline, skipping (and counting)
missed cycles after an overrun as ros2_control's controller manager does. Nothing in a
cycle logs or blocks; events go to a bounded deque that another thread prints.

With flow valves the hardware's PI pressure loop runs ``rate_multiple`` times per period:
once in the cycle's write, then ``hw.inner_tick()`` at the deadlines
``deadline + i * period / rate_multiple`` in between (slept to, then spun). An inner tick
whose slot has passed by a whole inner period is skipped (``inner_missed``); the valve
holds its voltage over it.
"""

from __future__ import annotations

import collections
import math
import threading
import time

from prc_control.edge.control.controller import Controller
from prc_control.edge.hardware.base import Hardware, HardwareError
from prc_control.edge.runtime.body import Body
from prc_control.edge.runtime.channel import Channel
from prc_control.edge.runtime.clock import spin_until
from prc_control.edge.runtime.control_cycle import FINISHED
from prc_control.edge.runtime.reference_buffer import ReferenceBuffer
from prc_control.edge.runtime.supervisor import L_SAFE_KPA, Fault, State, Supervisor
from prc_control.edge.runtime.telemetry import FIELDS, F, TelemetryRing
from prc_control.edge.runtime.timing import Histogram

F_COMPUTE = F["compute_us"]

MIN_SLEEP_S = 1e-4
#: Overruns are reported (a log line and an ``overruns`` event) at most once per this
#: many seconds: the first at once, those that follow within it together.
OVERRUN_REPORT_S = 1.0


def first_deadline(now_s: float, period_s: float, phase_s: float) -> float:
    """One period from ``now_s``; with ``phase_s >= 0``, the next instant after that of
    the grid ``k * period_s + phase_s`` (CLOCK_MONOTONIC): loops sharing a machine can
    take turns instead of colliding (``loop.phase_us``)."""
    t = now_s + period_s
    if phase_s < 0.0:
        return t
    return math.ceil((t - phase_s) / period_s) * period_s + phase_s


class ControlLoop:
    """One edge's loop over its channels (one, unless the configuration declares more).

    ``make_controller()`` builds a fresh controller for each run of the first channel;
    ``add_channel`` adds the others. With one channel, ``sup``, ``ctrl``, ``ref``, ``hw``
    and the rest are that channel's, as they always were; with several, ``sup`` is the
    ``Body`` of their supervisors and the others stay the first channel's.
    """

    def __init__(self, cfg: dict, hardware: Hardware, make_controller, supervisor: Supervisor,
                 reference: ReferenceBuffer, telemetry: TelemetryRing,
                 time_scale: float = 1.0, name: str | None = None, group: str | None = None
                 ) -> None:
        self.cfg = cfg
        self.tel = telemetry
        self.period_s = 1.0 / cfg["loop"]["rate_hz"]
        self.wall_period_s = self.period_s / time_scale
        self.spin_s = cfg["loop"]["spin_us"] * 1e-6
        self.phase_s = cfg["loop"]["phase_us"] * 1e-6  # < 0: free-running
        first = Channel(cfg, hardware, make_controller, supervisor, reference,
                        **({"name": name} if name else {}), **({"group": group} if group
                                                              else {}))
        self.channels: list[Channel] = [first]
        self.body: Body | None = None
        self.lateness = Histogram()
        self.compute = Histogram()
        self.plant = Histogram()  # hw.advance(): a simulated plant's period, after compute
        self.inner_lateness = Histogram()  # inner PI ticks: wake-up minus their deadline
        self.inner_compute = Histogram()   # inner PI ticks: read, PI, write
        self.inner_ticks = 0
        self.inner_missed = 0
        self.events: collections.deque = collections.deque(maxlen=256)
        self.cycles = 0
        self.overruns = 0
        #: The skipped periods of overruns the machine made, not the cycle's work: its wake-up
        #: was more than half a period late, or it took over 4x a typical cycle (the thread
        #: was not scheduled: a busy or virtualised machine; ``_descheduled``).
        self.overruns_descheduled = 0
        self.consecutive_overruns = 0
        # The overruns since the last report: cycles, skipped periods, worst end past the
        # next deadline and worst lateness (us), since the perf_counter time _burst_t0.
        self._burst = [0, 0, 0.0, 0.0]
        self._burst_t0 = 0.0
        self._report_t = -math.inf
        self.overrun_reports = 0            #: reports made (each an event and a log line)
        self.last_overrun_report: dict = {}
        self._completed_runs = 0
        self.stop_requested = False
        self.exit_when_done = False
        self.on_tick = None                 # optional callable(loop), once per cycle
        self.prewarm = None                 # optional callable, in the spin tail
        # Optional callable(until_s) -> bool replacing the sleep before each deadline: wait
        # until perf_counter() reaches until_s, or return True early after handling input
        # (the bridge's doorbell wait); the loop then waits again for what is left.
        self.waiter = None
        self._warm_ewma = 0.0
        self.prewarm_lead_s = 0.0
        # When the loop next wants the interpreter (perf_counter s), written after each
        # cycle: another Python thread works only while this is comfortably ahead (the
        # ROS 2 participant), so it never holds the interpreter lock when the loop wakes.
        # +inf while the loop is not running (nothing to keep clear).
        self.next_wake_s = math.inf
        self.thread_id = 0  #: the native id of the thread in ``run`` (0: not yet)
        assert len(FIELDS) == 24, "control_cycle writes 24 fields"
        self.t_start = time.perf_counter()

    def add_channel(self, cfg: dict, hardware: Hardware, make_controller,
                    supervisor: Supervisor, reference: ReferenceBuffer, name: str,
                    group: str) -> Channel:
        """One more channel (before the loop runs); the loop's ``sup`` becomes a Body."""
        names = [ch.name for ch in self.channels]
        if name in names:
            raise ValueError(f"channel {name!r}: named twice")
        ch = Channel(cfg, hardware, make_controller, supervisor, reference, name,
                     len(self.channels), group)
        self.channels.append(ch)
        self.body = Body(self.channels)
        self._was_faulted = [False] * len(self.channels)
        return ch

    def channel(self, name: str) -> Channel:
        """The channel called ``name`` (``KeyError`` naming the known ones)."""
        for ch in self.channels:
            if ch.name == name:
                return ch
        raise KeyError(f"channel {name!r}: this edge has "
                       f"{', '.join(c.name for c in self.channels)}")

    # The first channel's parts, as a one-channel loop always offered them.
    @property
    def sup(self):
        """The supervisor: the channel's, or the Body of several channels'."""
        return self.body if self.body is not None else self.channels[0].sup

    @sup.setter
    def sup(self, supervisor: Supervisor) -> None:
        if self.body is not None:
            raise RuntimeError("a loop of several channels replaces each channel's sup")
        self.channels[0].sup = supervisor

    def _first(name: str, doc: str):  # noqa: N805 - a property factory used in the body
        return property(lambda self: getattr(self.channels[0], name),
                        lambda self, v: setattr(self.channels[0], name, v), doc=doc)

    hw = _first("hw", "the first channel's hardware")
    ref = _first("ref", "the first channel's reference buffer")
    source = _first("source", "the first channel's local reference source")
    k_ref = _first("k_ref", "the first channel's next reference index")
    make_controller = _first("make_controller", "the first channel's controller factory")
    rls_policy = _first("rls_policy", "the first channel's divergence policy")
    weight_limit = _first("weight_limit", "largest |w| before the readout counts as diverged")
    ref_rx_index = _first("ref_rx_index", "start index of the last reference chunk received")
    ref_rx_wall_s = _first("ref_rx_wall_s", "CLOCK_MONOTONIC time the bridge received it")
    window = _first("window", "the first channel's reference window")
    _lv = _first("lv", "the first channel's compiled-cycle values")
    _out = _first("out", "the first channel's outputs [actuator, reservoir]")
    del _first

    @property
    def ctrl(self) -> Controller:
        """The first channel's controller (replace it only between cycles)."""
        return self.channels[0].ctrl

    @ctrl.setter
    def ctrl(self, controller: Controller) -> None:
        self.channels[0].ctrl = controller

    @property
    def rls_resets(self) -> int:
        return sum(ch.rls_resets for ch in self.channels)

    @property
    def completed_runs(self) -> int:
        """Runs whose reference ended (with several channels: when the last one did)."""
        if self.body is None:
            return self.channels[0].completed_runs
        return self._completed_runs

    @property
    def safe_kpa(self) -> float:
        """The vent command written outside RUNNING: the supervisor's, as configured now."""
        return float(self.sup.checks[L_SAFE_KPA])

    # ---- run control (called between cycles, on the loop's thread) -------------------
    def arm(self) -> str | None:
        """Arm with controllers built here, on the caller's thread (tests, local runs)."""
        if self.sup.state != State.VENTED:
            return self.sup.arm()
        return self.arm_with([ch.make_controller() for ch in self.channels])

    def arm_with(self, controllers: Controller | list[Controller]) -> str | None:
        """VENTED -> ARMED with fresh controllers (built off the loop's thread): one, or
        one per channel."""
        if isinstance(controllers, Controller):
            controllers = [controllers]
        if len(controllers) != len(self.channels):
            raise ValueError(f"arm: {len(controllers)} controllers for "
                             f"{len(self.channels)} channels")
        err = self.sup.arm()
        if err is None:
            for ch, ctrl in zip(self.channels, controllers, strict=True):
                ch.arm_with(ctrl)
        return err

    def start(self) -> str | None:
        err = self.sup.start()
        if err is None:
            for ch in self.channels:
                ch.ctrl.rearm_drift()  # between cycles, on the loop's thread
        return err

    def _event(self, text: str, channel: Channel | None = None) -> None:
        where = f" channel {channel.name}" if channel is not None and self.body else ""
        self.events.append(f"cycle {self.cycles}{where}: {text}")

    # ---- one period -----------------------------------------------------------------
    def cycle(self, lateness_us: float = 0.0) -> None:
        """Every channel read, then decided, then (after the group rule) written."""
        t0 = time.perf_counter()
        t_wall_s = time.monotonic()
        chans, tel, cycle = self.channels, self.tel, self.cycles
        body = self.body
        if body is not None:
            was_faulted = self._was_faulted
            for ch in chans:
                was_faulted[ch.index] = ch.sup.state == State.FAULT
        for ch in chans:
            ch.sense(cycle)
        t_s = cycle * self.period_s
        base = tel.written
        for ch in chans:
            said = ch.decide(cycle, t_s, lateness_us, self.overruns, t_wall_s,
                             tel.row_at(base + ch.index))
            if said is not None:
                self._event(said, ch)
                if ch.code == FINISHED and not self.sup.driving:  # no channel runs on
                    self._completed_runs += 1
                    if self.exit_when_done:
                        self.stop_requested = True
        if body is not None:
            body.couple(was_faulted)
        for ch in chans:
            said = ch.actuate()
            if said is not None:
                self._event(said, ch)
        t1 = time.perf_counter()
        compute_us = (t1 - t0) * 1e6
        for ch in chans:
            ch.row[F_COMPUTE] = compute_us
        tel.commit(len(chans))
        self.compute.add(compute_us)
        self.cycles += 1
        for ch in chans:
            ch.hw.advance()  # a simulated plant integrates the coming period now
        self.plant.add((time.perf_counter() - t1) * 1e6)
        if self.on_tick is not None:
            self.on_tick(self)

    # ---- inner pressure loop (flow valves) --------------------------------------------
    def inner_tick(self) -> None:
        """One PI update of every channel's flow valves between two cycles; a hardware
        error faults and vents as in the cycle."""
        t0 = time.perf_counter()
        for ch in self.channels:
            try:
                ch.hw.inner_tick()
            except HardwareError as exc:
                ch.sup.trip(Fault.HARDWARE, str(exc))
                self._event(f"FAULT HARDWARE in the inner loop: {exc}; outputs vented", ch)
                try:
                    ch.hw.safe_state()
                except HardwareError:
                    pass
        self.inner_compute.add((time.perf_counter() - t0) * 1e6)
        self.inner_ticks += 1
        for ch in self.channels:
            ch.hw.advance()

    def _inner_ticks(self, deadline: float) -> None:
        """The ``rate_multiple - 1`` inner ticks after the cycle of ``deadline``."""
        n = self.hw.inner_ticks
        step = self.wall_period_s / n
        clock, sleep = time.perf_counter, time.sleep
        for i in range(1, n):
            t = deadline + i * step
            now = clock()
            if now > t + step:  # its slot is gone: the valve holds over it
                self.inner_missed += 1
                for ch in self.channels:
                    ch.hw.skip_tick()
                continue
            wake = t - self.spin_s
            if wake - now > MIN_SLEEP_S:
                sleep(wake - now)
            if clock() < t:
                spin_until(int(t * 1e9))
            self.inner_lateness.add((clock() - t) * 1e6)
            self.inner_tick()

    # ---- cache warming ---------------------------------------------------------------
    def enable_prewarm(self, shadow: ControlLoop) -> None:
        """Run one cycle of a *shadow* loop just before each deadline.

        After the thread sleeps, the first call of each compiled kernel and each Python
        code path finds cold caches and branch predictors, and takes many times its
        back-to-back time even after spinning (`prc-edge bench loop` with
        `loop.prewarm` false and true shows it on a given machine). The shadow
        is a second, independent loop (its own simulated plant, controller, supervisor,
        buffers) running the same code on a constant reference: running its cycle in the
        spin tail warms exactly the paths the real cycle takes, off the sensor-to-valve
        path. Nothing of the real loop is touched.
        """
        self._shadow = shadow
        self.prewarm = self._prewarm

    def _prewarm(self) -> None:
        sh = self._shadow
        if sh.sup.state != State.RUNNING or sh.ctrl.steps > 1_000_000:
            sh.sup.reset()
            sh.sup.disarm()
            sh.arm()
            sh.start()
        sh.cycle()

    # ---- pacing ---------------------------------------------------------------------
    def run(self, max_cycles: int | None = None) -> None:
        """Run cycles on absolute deadlines until ``stop_requested`` or ``max_cycles``."""
        self.thread_id = threading.get_native_id()
        period, spin = self.wall_period_s, self.spin_s
        clock, sleep = time.perf_counter, time.sleep
        prewarm = self.prewarm
        deadline = first_deadline(clock(), period, self.phase_s)
        self.next_wake_s = deadline - spin
        limit = math.inf if max_cycles is None else max_cycles
        lead = 0.0  # how early the shadow cycle starts, from its measured duration
        inner = self.hw.inner_ticks > 1
        while not self.stop_requested and self.cycles < limit:
            wake_s = deadline - spin - lead
            waiter = self.waiter
            while (left_s := wake_s - clock()) > MIN_SLEEP_S:  # shorter waits are spun
                if waiter is None:                               # (a sleep costs ~60-150 us)
                    sleep(left_s)  # the one reading: a second could be past the wake
                    break
                if not waiter(wake_s):
                    break
            if prewarm is not None:
                t_warm = clock()
                if t_warm < deadline - 0.5 * spin:
                    prewarm()
                took = clock() - t_warm
                # 2x an exponential average of the shadow's duration, at most period / 3.
                self._warm_ewma += 0.05 * (took - self._warm_ewma)
                lead = min(max(2.0 * self._warm_ewma, self.prewarm_lead_s), period / 3.0)
            now = clock()
            if now < deadline:  # the spin tail, compiled and without the GIL
                spin_until(int(deadline * 1e9))
                now = clock()
            lateness_us = (now - deadline) * 1e6
            self.lateness.add(lateness_us)
            self.cycle(lateness_us)
            if inner:
                self._inner_ticks(deadline)
            end = clock()
            deadline += period
            if end > deadline:
                missed = int((end - deadline) / period) + 1
                self._note_overrun(missed, (end - deadline) * 1e6, lateness_us, end)
                if self._descheduled(lateness_us, end - now, period):
                    self.overruns_descheduled += missed
                deadline += missed * period
                self.overruns += missed
                self.consecutive_overruns += 1
                self.sup.note_overruns(self.consecutive_overruns)
            else:
                self.consecutive_overruns = 0
            self.next_wake_s = deadline - spin - lead
            if self._burst[0] and end - self._report_t >= OVERRUN_REPORT_S:
                self._report_overruns(end)
        self.next_wake_s = math.inf
        if self._burst[0]:
            self._report_overruns(clock())

    def _descheduled(self, lateness_us: float, took_s: float, period_s: float) -> bool:
        """Whether an overrun was the machine's: a wake-up half a period late, or a cycle
        over 4x the typical one (p50 compute + plant: the work itself fits the period)."""
        if lateness_us > 0.5e6 * period_s:
            return True
        typical_us = self.compute.percentile(50.0) + self.plant.percentile(50.0)
        return typical_us == typical_us and took_s * 1e6 > 4.0 * typical_us

    def _note_overrun(self, missed: int, past_us: float, lateness_us: float,
                      now_s: float) -> None:
        b = self._burst
        if not b[0]:
            self._burst_t0 = now_s
        b[0] += 1
        b[1] += missed
        b[2] = max(b[2], past_us)
        b[3] = max(b[3], lateness_us)

    def _report_overruns(self, now_s: float) -> None:
        """One line and one event for the overruns since the last report (at most one per
        ``OVERRUN_REPORT_S``; a burst below the fault threshold is reported too)."""
        n, missed, past_us, late_us = self._burst
        self.last_overrun_report = {
            "overrun_cycles": n, "skipped_periods": missed,
            "overruns_total": self.overruns, "past_deadline_max_us": round(past_us, 1),
            "lateness_max_us": round(late_us, 1),
            "window_s": round(now_s - self._burst_t0, 3)}
        self.overrun_reports += 1
        self._event(f"{n} overrun cycle(s) in {now_s - self._burst_t0:.2f} s, {missed} "
                    f"period(s) skipped ({self.overruns} since the start): a cycle ended up "
                    f"to {past_us / 1e3:.3g} ms past its next deadline, lateness up to "
                    f"{late_us / 1e3:.3g} ms")
        self._burst[:] = [0, 0, 0.0, 0.0]
        self._report_t = now_s
