"""Plain numpy reference of the controller step, written for clarity, not speed.

Used by the tests (kernel == reference) and by the cost benchmark (the speed-up of the
compiled step). It follows the equations of the paper, Section 3, line by line, with
whole-vector numpy operations and Python lists as history, independently of the kernel's
ring buffers and loops.
"""

from __future__ import annotations

import math

import numpy as np

from prc_control.edge.control.controller import ControllerConfig


def c_drift(config: ControllerConfig) -> bool:
    """Whether the controller responds to plant changes (``ControllerConfig.drift``)."""
    return config.drift != "off"


class ReferenceRLS:
    """RLS with forgetting: the paper's equations (no safeguards except the trace bound)."""

    def __init__(self, size: int, alpha: float, forgetting: float, trace_max: float,
                 trace_policy: str) -> None:
        self.alpha = alpha
        self.lam = forgetting
        self.trace_max = trace_max
        self.trace_policy = trace_policy
        self.P = np.eye(size) / alpha
        self.w = np.zeros(size)

    def update(self, phi: np.ndarray, target: float, lam: float | None = None) -> None:
        lam = self.lam if lam is None else lam
        Pphi = self.P @ phi
        err = self.w @ phi - target
        denom = lam + phi @ Pphi
        self.P = (self.P - np.outer(Pphi, Pphi) / denom) / lam
        self.w = self.w - err * (self.P @ phi)
        tr = np.trace(self.P)
        if tr > self.trace_max:
            if self.trace_policy == "reset":
                self.P = np.eye(len(self.w)) / self.alpha
            else:
                self.P = self.P * (self.trace_max / tr)

    def predict(self, z: np.ndarray) -> float:
        return float(self.w @ z)


class ReferenceController:
    """The same controller as ``edge.control.Controller``, in plain numpy."""

    def __init__(self, config: ControllerConfig, w_r: np.ndarray | None = None,
                 w_in: np.ndarray | None = None) -> None:
        self.c = config
        self.method = config.method
        self.W = w_r          # recurrent weights, NOT transposed
        self.w_in = w_in
        r = config.state_size
        self.rls = ReferenceRLS(r + config.lookahead, config.alpha, config.forgetting,
                                config.trace_max, config.trace_policy)
        self.x = np.zeros(r)        # current reservoir state x_k
        self.x_learn = np.zeros(r)  # esn2's learning reservoir
        self.pbar = 0.0
        self.states: list[np.ndarray] = []   # x_0, x_1, ...
        self.y_meas: list[float] = []        # y~_0, y~_1, ...
        self.u_bar: list[float] = []         # ubar_0, ubar_1, ...
        self.u_ff_prev = 0.0
        self.e_prev = 0.0
        self.k = 0
        self.p_in_kpa = 0.0
        self.updates = 0      # accepted RLS updates (every one, in the oracle)
        self.err2 = 0.0       # guard error: EMA of the squared a-priori error
        self.tgt2 = 0.0       # guard error: EMA of the squared target
        self.gate = 0.0
        self.d_fast = self.d_slow = 0.0  # drift: EMAs of the squared a-priori error
        self.d_hold = 0  # drift: steps the readout's error's detection still holds
        self.t_hold = 0  # drift: steps the tracking error's detection still holds
        self.d_seen = 0  # drift: errors the averages have seen
        self.detections = 0  # drift: starts of detections
        self.t_fast1 = self.t_fast2 = 0.0  # drift: the tracking error's fast average
        self.t_slow = 0.0  # drift: the tracking error's slow average
        self.t_seen = self.t_slow_seen = 0  # drift: tracking errors the averages have seen

    def _learn(self, phi: np.ndarray, target: float) -> None:
        if self.c.guard == "error":
            e = float(self.rls.w @ phi) - target
            if self.tgt2 == 0.0:
                self.err2, self.tgt2 = e * e, target * target
            else:
                a = min(1.0, self.c.period_s / self.c.guard_window_s)
                self.err2 += a * (e * e - self.err2)
                self.tgt2 += a * (target * target - self.tgt2)
        lam = self._drift(float(self.rls.w @ phi) - target) if c_drift(self.c) else None
        self.rls.update(phi, target, lam)
        self.updates += 1

    def _drift(self, e: float) -> float:
        """This step's lambda under ``ControllerConfig.drift``, as the kernel's."""
        c, e2 = self.c, e * e
        if not math.isfinite(e2):
            return c.forgetting
        self.d_seen += 1
        a_fast = min(1.0, c.period_s / c.drift_fast_s)
        a_slow = min(1.0, c.period_s / c.drift_slow_s)
        self.d_fast += max(a_fast, 1.0 / self.d_seen) * (e2 - self.d_fast)
        self.d_slow += max(a_slow, 1.0 / self.d_seen) * (e2 - self.d_slow)
        apriori = self.d_seen * a_slow >= 1.0 and self.d_fast > c.drift_ratio * self.d_slow
        tracking = (c.drift_track_ratio > 0.0 and self.t_slow_seen * a_slow >= 1.0
                    and self.t_fast2 > c.drift_track_ratio * self.t_slow)
        hold = round(c.drift_hold_s / c.period_s)
        if (apriori and self.d_hold <= 0) or (tracking and self.d_hold <= 0
                                              and self.t_hold <= 0):
            self.detections += 1
            if c.drift == "reset":
                n = len(self.rls.w)
                room = max(0.0, (c.trace_max - float(np.trace(self.rls.P))) / n)
                self.rls.P = self.rls.P + min(c.drift_p_add, room) * np.eye(n)
        self.d_hold = hold if apriori else max(0, self.d_hold - 1)
        self.t_hold = hold if tracking else max(0, self.t_hold - 1)
        held = self.d_hold > 0 or self.t_hold > 0
        return c.drift_forgetting if held and c.drift == "forget" else c.forgetting

    def _drift_track(self, e: float) -> None:
        """The tracking error's averages for ``_drift``, as the kernel's."""
        c, e2 = self.c, e * e
        if not math.isfinite(e2):
            return
        self.t_seen += 1
        a = max(min(1.0, 2.0 * c.period_s / c.drift_track_fast_s), 1.0 / self.t_seen)
        self.t_fast1 += a * (e2 - self.t_fast1)
        self.t_fast2 += a * (self.t_fast1 - self.t_fast2)
        if self.t_seen > round(c.drift_track_start_s / c.period_s):
            self.t_slow_seen += 1
            a_slow = max(min(1.0, c.period_s / c.drift_slow_s), 1.0 / self.t_slow_seen)
            self.t_slow += a_slow * (e2 - self.t_slow)

    def _guard(self, u_ff: float, e: float) -> float:
        """The share of u_ff that acts (``ControllerConfig.guard``), as the kernel's;
        ``e`` is this step's tracking error ``y^d_k - y~_k``."""
        c = self.c
        if c.guard in ("slew", "hold"):
            a = math.sqrt(max(1.0, self.updates * min(1.0, c.period_s / c.guard_window_s)))
            lim = c.guard_slew_kpa_per_s * c.period_s * a
            lo, hi = self.u_ff_prev - lim, self.u_ff_prev + lim
            if c.guard == "hold" and abs(e) > c.guard_band_deg * a:
                # no move that widens the error (output above: no rise; below: no fall)
                lo, hi = (lo, self.u_ff_prev) if e < 0 else (self.u_ff_prev, hi)
            return float(np.clip(u_ff, lo, hi))
        if c.guard == "error":
            ratio = math.sqrt(self.err2 / self.tgt2) if self.tgt2 > 0 else 1.0
        else:
            ratio = float(np.trace(self.rls.P)) * c.alpha / len(self.rls.w)
        g = float(np.clip((c.guard_shut - ratio) / (c.guard_shut - c.guard_open), 0.0, 1.0))
        self.gate = g if math.isfinite(g) else 0.0
        return self.gate * u_ff

    def _esn(self, x: np.ndarray, u: float) -> np.ndarray:
        g = self.c.esn_leak
        return (1 - g) * x + g * np.tanh(self.W @ x + self.w_in * u)

    def step(self, ref_window: np.ndarray, y_meas: float, p_out_kpa: float = math.nan) -> float:
        c, k, delta = self.c, self.k, self.c.lookahead
        if self.method in ("esn", "esn2"):
            self.x = self._esn(self.x, ref_window[delta])
            if self.method == "esn2":
                self.x_learn = self._esn(self.x_learn, y_meas)
        elif self.method == "prc":
            if k == 0:
                self.pbar = p_out_kpa
                self.x = np.full(c.taps, p_out_kpa)
            else:
                self.pbar = c.eps * p_out_kpa + (1 - c.eps) * self.pbar
                self.x = np.concatenate(([self.pbar], self.x[:-1]))
            self.p_in_kpa = float(np.clip(c.k_in_kpa_per_deg * ref_window[delta],
                                          c.p_in_min_kpa, c.p_in_max_kpa))
        self.states.append(self.x.copy())
        self.y_meas.append(y_meas)

        e = ref_window[0] - y_meas
        u_ff = 0.0
        if self.method != "pd" and k >= delta:
            past_y = np.array(self.y_meas[k - delta + 1:k + 1])
            if self.method == "esn2":
                x_learn = self.x_learn
            elif self.method == "linear":
                x_learn = np.zeros(0)
            else:
                x_learn = self.states[k - delta]
            if c.learning:
                self._learn(np.concatenate((x_learn, past_y)), self.u_bar[k - delta])
            x_now = self.x if self.method != "linear" else np.zeros(0)
            u_ff = self.rls.predict(np.concatenate((x_now, ref_window[1:delta + 1])))
            if c.guard != "off":
                u_ff = self._guard(u_ff, e)

        if c_drift(c) and c.drift_track_ratio > 0.0:
            self._drift_track(e)
        e_prev = e if k == 0 else self.e_prev
        u_fb = c.kp * e + c.kd * (e - e_prev) / c.period_s
        u_prev = self.u_bar[-1] if self.u_bar else 0.0
        u = u_prev + u_ff - self.u_ff_prev + u_fb
        u_bar = float(np.clip(u, c.u_min_kpa, c.u_max_kpa))
        self.u_bar.append(u_bar)
        self.u_ff_prev = u_ff
        self.e_prev = e
        self.k += 1
        return u_bar
