"""The periodic control loop: read -> supervise -> control -> write -> telemetry.

``ControlLoop.cycle()`` is one period and can be driven directly by tests; ``run()`` adds
the pacing: absolute deadlines (never "work then sleep a period", which drifts), a sleep
to ``deadline - spin`` and a short busy-wait to the deadline, skipping (and counting)
missed cycles after an overrun as ros2_control's controller manager does. Nothing in a
cycle logs or blocks; events go to a bounded deque that another thread prints.
"""

from __future__ import annotations

import collections
import math
import time

import numpy as np
from numba import njit

from edge.control.controller import Controller
from edge.control.kernel import S_UFB, S_UFF
from edge.control.rls import CNT_REJECT_DEN, CNT_REJECT_NONFINITE
from edge.hardware.base import R_ANGLE, R_P_OUT, Hardware, HardwareError
from edge.runtime.clock import spin_until
from edge.runtime.reference_buffer import ReferenceBuffer
from edge.runtime.supervisor import Fault, State, Supervisor
from edge.runtime.telemetry import FIELDS, TelemetryRing
from edge.runtime.timing import Histogram

MIN_SLEEP_S = 1e-4


@njit(cache=True, nogil=True)
def fill_row(row, cycle, t_s, k_ref, ref_deg, angle_deg, u_ff, u_fb, cmd, p_in, p_out, state,
             fault, cnt, lateness_us, compute_us, overruns, level, t_wall_s, rx_index,
             rx_wall_s) -> None:
    """One telemetry row (field order of ``edge.runtime.telemetry.FIELDS``)."""
    row[0] = cycle
    row[1] = t_s
    row[2] = k_ref
    row[3] = ref_deg
    row[4] = angle_deg
    row[5] = u_ff
    row[6] = u_fb
    row[7] = cmd
    row[8] = p_in
    row[9] = p_out
    row[10] = state
    row[11] = fault
    row[12] = cnt[0]
    row[13] = cnt[1] + cnt[2]
    row[14] = cnt[3] + cnt[4]
    row[15] = cnt[5]
    row[16] = lateness_us
    row[17] = compute_us
    row[18] = overruns
    row[19] = level
    row[20] = t_wall_s
    row[21] = rx_index
    row[22] = rx_wall_s


@njit(cache=True, nogil=True)
def max_abs(w: np.ndarray) -> float:
    m = 0.0
    for i in range(w.shape[0]):
        a = abs(w[i])
        if not a <= m:  # also catches NaN
            m = a
    return m


def first_deadline(now_s: float, period_s: float, phase_s: float) -> float:
    """One period from ``now_s``; with ``phase_s >= 0``, the next instant after that of
    the grid ``k * period_s + phase_s`` (CLOCK_MONOTONIC): loops sharing a machine can
    take turns instead of colliding (``loop.phase_us``)."""
    t = now_s + period_s
    if phase_s < 0.0:
        return t
    return math.ceil((t - phase_s) / period_s) * period_s + phase_s


class ControlLoop:
    """One device's loop. ``make_controller()`` builds a fresh controller for each run."""

    def __init__(self, cfg: dict, hardware: Hardware, make_controller, supervisor: Supervisor,
                 reference: ReferenceBuffer, telemetry: TelemetryRing,
                 time_scale: float = 1.0) -> None:
        self.cfg = cfg
        self.hw = hardware
        self.make_controller = make_controller
        self.ctrl: Controller = make_controller()
        self.sup = supervisor
        self.ref = reference
        self.tel = telemetry
        self.source = None                  # optional local reference source with fill()
        self.period_s = 1.0 / cfg["loop"]["rate_hz"]
        self.wall_period_s = self.period_s / time_scale
        self.spin_s = cfg["loop"]["spin_us"] * 1e-6
        self.phase_s = cfg["loop"]["phase_us"] * 1e-6  # < 0: free-running
        self.safe_kpa = cfg["supervisor"]["safe_pressure_kpa"]
        self.rls_policy = cfg["supervisor"]["rls_policy"]
        self.weight_limit = cfg["supervisor"]["rls_weight_limit"]
        self.window = np.zeros(cfg["controller"]["lookahead"] + 1)
        self.lateness = Histogram()
        self.compute = Histogram()
        self.events: collections.deque = collections.deque(maxlen=256)
        self.cycles = 0
        self.k_ref = 0
        self.overruns = 0
        self.consecutive_overruns = 0
        self.rls_resets = 0
        self.completed_runs = 0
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
        self._rls_bad = 0
        assert len(FIELDS) == 23, "fill_row writes 23 fields"
        self.ref_rx_index = -1.0     # start index of the last reference chunk received
        self.ref_rx_wall_s = math.nan  # CLOCK_MONOTONIC time it was received (bridge)
        self._t_wall_s = 0.0
        self.t_start = time.perf_counter()

    # ---- run control (called between cycles, on the loop's thread) -------------------
    def arm(self) -> str | None:
        err = self.sup.arm()
        if err is None:
            self.ctrl = self.make_controller()
            self.ref.clear()
            self.k_ref = 0
            self._rls_bad = 0
            if self.source is not None:
                self.source.next = 0
        return err

    def start(self) -> str | None:
        return self.sup.start()

    def _event(self, text: str) -> None:
        self.events.append(f"cycle {self.cycles}: {text}")

    # ---- one period -----------------------------------------------------------------
    def cycle(self, lateness_us: float = 0.0) -> None:
        t0 = time.perf_counter()
        self._t_wall_s = time.monotonic()
        sup = self.sup
        sup.cycle = self.cycles
        was = sup.state
        try:
            r = self.hw.read()
        except HardwareError as exc:
            sup.trip(Fault.HARDWARE, str(exc))
            r = self.hw.readings
        if sup.watching:
            sup.check_sensors(r, self.ctrl.config.method == "prc")
        if self.source is not None:
            self.source.fill(self.ref, self.k_ref)
        self.ref.consumed = self.k_ref
        cmd = p_in = self.safe_kpa
        if sup.state == State.RUNNING:
            cmd, p_in = self._control(r)
        if sup.state != State.RUNNING:
            cmd = p_in = self.safe_kpa
        try:
            self.hw.write(cmd, p_in)
        except HardwareError as exc:
            sup.trip(Fault.HARDWARE, str(exc))
            try:
                self.hw.safe_state()
            except HardwareError:
                pass
        if sup.state != was and sup.state == State.FAULT:
            self._event(f"FAULT {sup.fault.name}: {sup.fault_detail}; outputs vented")
        self._record(r, cmd, p_in, lateness_us, (time.perf_counter() - t0) * 1e6)
        self.cycles += 1
        if self.on_tick is not None:
            self.on_tick(self)

    def _control(self, r: np.ndarray) -> tuple[float, float]:
        ctrl, sup = self.ctrl, self.sup
        if self.ref.finished(self.k_ref):
            sup.stop()
            self.completed_runs += 1
            self._event(f"reference finished after {self.k_ref} samples; outputs vented")
            if self.exit_when_done:
                self.stop_requested = True
            return self.safe_kpa, self.safe_kpa
        if not self.ref.window(self.k_ref, self.window):
            if not sup.note_reference(False):
                return self.safe_kpa, self.safe_kpa
            return ctrl.command_kpa, ctrl.reservoir_command_kpa  # hold
        sup.note_reference(True)
        u = ctrl.step(self.window, r[R_ANGLE], r[R_P_OUT])
        self.k_ref += 1
        cnt = ctrl.arrays["cnt"]
        bad = int(cnt[CNT_REJECT_DEN] + cnt[CNT_REJECT_NONFINITE])
        if bad != self._rls_bad or not max_abs(ctrl.arrays["w"]) <= self.weight_limit:
            self._rls_bad = bad
            if self.rls_policy == "reset":
                ctrl.reset_readout()
                self.rls_resets += 1
                self._event("RLS diverged: readout reset (policy reset)")
            else:
                sup.trip(Fault.RLS_DIVERGED, f"RLS diverged: {bad} rejected updates, "
                                             f"max |w| {max_abs(ctrl.arrays['w']):.3g}")
                return self.safe_kpa, self.safe_kpa
        p_in = ctrl.reservoir_command_kpa if ctrl.config.method == "prc" else self.safe_kpa
        return u, p_in

    def _record(self, r, cmd, p_in, lateness_us, compute_us) -> None:
        ctrl = self.ctrl
        fst = ctrl.arrays["fst"]
        fill_row(self.tel.next_row(), self.cycles, self.cycles * self.period_s, self.k_ref,
                 self.window[0], r[R_ANGLE], fst[S_UFF], fst[S_UFB], cmd, p_in, r[R_P_OUT],
                 int(self.sup.state), int(self.sup.fault), ctrl.arrays["cnt"], lateness_us,
                 compute_us, self.overruns, self.ref.level(self.k_ref), self._t_wall_s,
                 self.ref_rx_index, self.ref_rx_wall_s)
        self.tel.commit()
        self.compute.add(compute_us)

    # ---- cache warming ---------------------------------------------------------------
    def enable_prewarm(self, shadow: ControlLoop) -> None:
        """Run one cycle of a *shadow* loop just before each deadline.

        After the thread sleeps, the first call of each compiled kernel and each Python
        code path finds cold caches and branch predictors (measured on this VM: a 2.9 us
        controller step takes ~40 us after a 5 ms sleep, even after spinning). The shadow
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
        period, spin = self.wall_period_s, self.spin_s
        clock, sleep = time.perf_counter, time.sleep
        prewarm = self.prewarm
        deadline = first_deadline(clock(), period, self.phase_s)
        limit = math.inf if max_cycles is None else max_cycles
        lead = 0.0  # how early the shadow cycle starts, from its measured duration
        while not self.stop_requested and self.cycles < limit:
            wake_s = deadline - spin - lead
            waiter = self.waiter
            while wake_s - clock() > MIN_SLEEP_S:  # shorter waits are spun (a sleep costs
                if waiter is None:                 # ~60-150 us)
                    sleep(wake_s - clock())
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
            end = clock()
            deadline += period
            if end > deadline:
                missed = int((end - deadline) / period) + 1
                deadline += missed * period
                self.overruns += missed
                self.consecutive_overruns += 1
                self.sup.note_overruns(self.consecutive_overruns)
            else:
                self.consecutive_overruns = 0
