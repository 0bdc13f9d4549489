"""Characterisation of the simulated plants: hysteresis loops, steps, reservoir memory.

Every figure comes from the packaged plant profile (the one shared by every control
method; nothing here changes it) through the compiled kernels' ``run()`` batch methods.

* Quasi-static loops: a 0-400 kPa triangle of pressure commands (``loop_period_s`` per
  cycle, two cycles, the second is measured) on the bending actuator (noise-free angle vs
  chamber pressure) and on the dual-PAM reservoir (noise-free P_out vs P_in). Loop width =
  falling minus rising branch at equal abscissa (positive: friction, clockwise); dead zone
  = fall of the abscissa from its peak before the output leaves its peak by a threshold.
* Steps from rest: 0->200, 0->400 kPa, then vent 400->0 kPa; first-crossing times of
  63 % / 90 % of each change (resolved to one 5 ms period), P_out overshoot and its
  thermal relaxation.
* Memory and NARMA-2 (the usual characterisation of a reservoir): input
  ``u(t) ~ U(0, 0.5)`` held for ``hold_periods`` control periods and
  sent as ``P_in = 800 u`` kPa; features of hold ``t`` are ``feature_samples`` evenly
  spaced samples of the MEASURED P_out within that hold (the last one at its end), plus a
  bias; ridge readout on standardised features, trained and tested on separate segments.
  ``MC = sum_{k=1..K} r^2(yhat_k(t), u(t-k))`` (``r^2`` at ``k = 0`` is reported apart).
  NARMA-2 target at hold ``t`` is ``y(t)`` with ``y(t) = 0.4 y(t-1) + 0.4 y(t-1) y(t-2)
  + 0.6 u(t-1)^3 + 0.1`` (the recursion of the brief, read at the step it is computed for,
  so the current input does not enter the target and must be remembered);
  ``NMSE = MSE / var(y)`` on the test segment.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np

from prc_control.edge.plants import BendingActuator, DualPamReservoir

TOP_KPA = 400.0
ACTUATOR_THRESHOLDS_DEG = (0.01, 0.05)
RESERVOIR_THRESHOLDS_KPA = (0.05, 0.5)
VOLUME_THRESHOLD_ML = 1e-3


@dataclass(frozen=True)
class Settings:
    """Lengths of every experiment (defaults: the full run; :data:`QUICK` for tests)."""

    loop_period_s: float = 200.0  # one 0-400-0 kPa triangle [s]
    step_hold_s: float = 10.0  # each step command is held this long [s]
    hold_periods: int = 20  # control periods per reservoir input value (0.1 s)
    feature_samples: int = 4  # P_out samples per input hold used as features
    washout_holds: int = 200
    train_holds: int = 10000
    test_holds: int = 5000
    max_delay: int = 20  # K of the memory capacity [holds]
    ridge: float = 1e-6  # ridge penalty per training sample, standardised features


QUICK = Settings(loop_period_s=40.0, step_hold_s=5.0, washout_holds=100, train_holds=1500,
                 test_holds=800)


# ---- signal helpers -----------------------------------------------------------------------
def triangle_kpa(period_s: float, cycles: int, dt_s: float, top_kpa: float = TOP_KPA
                 ) -> np.ndarray:
    """0 -> top -> 0 kPa triangle, ``cycles`` times, one command per period ``dt_s`` [kPa]."""
    n = int(round(period_s / dt_s))
    phase = (np.arange(n * cycles) % n) / n
    return top_kpa * (1.0 - np.abs(2.0 * phase - 1.0))


def loop_width(x: np.ndarray, y: np.ndarray, i_top: int, grid_step: float = 0.5
               ) -> tuple[float, float, float]:
    """Falling minus rising branch of one up-down cycle on a common grid of ``x``.

    Parameters
    ----------
    x, y : numpy.ndarray
        Abscissa (pressure [kPa]) and output over one cycle; rising before ``i_top``.
    i_top : int
        Index of the turning point (the command's peak).
    grid_step : float
        Grid spacing in units of ``x``.

    Returns
    -------
    (max_width, x_at_max, mean_width) in units of ``y``, ``x``, ``y``; the mean is the
    signed loop area over the grid's ``x`` range.
    """
    xr, yr, xf, yf = x[:i_top + 1], y[:i_top + 1], x[i_top:], y[i_top:]
    lo = max(xr.min(), xf.min()) + 1.0
    hi = min(xr.max(), xf.max()) - 1.0
    grid = np.arange(lo, hi, grid_step)
    o_r, o_f = np.argsort(xr, kind="stable"), np.argsort(xf, kind="stable")
    width = np.interp(grid, xf[o_f], yf[o_f]) - np.interp(grid, xr[o_r], yr[o_r])
    k = int(np.argmax(width))
    return float(width[k]), float(grid[k]), float(np.mean(width))


def dead_zone(x: np.ndarray, y: np.ndarray, i_top: int, threshold: float) -> float:
    """Fall of ``x`` from its peak before ``y`` drops more than ``threshold`` below its peak.

    Parameters
    ----------
    x, y : numpy.ndarray
        Abscissa (pressure [kPa]) and output (angle [deg], pressure [kPa], volume [mL]).
    i_top : int
        Index of the command's peak; the output's peak is searched from
        ``i_top - len(x) // 8`` on (it lags the command slightly).
    threshold : float
        Output drop that counts as "moved", unit of ``y``.

    Returns
    -------
    float
        ``max(x)`` from the search start to the crossing minus ``x`` at the crossing, in
        units of ``x``; NaN if ``y`` never drops by ``threshold``.
    """
    start = max(0, i_top - len(x) // 8)
    i_peak = start + int(np.argmax(y[start:]))
    below = np.nonzero(y[i_peak:] < y[i_peak] - threshold)[0]
    if below.size == 0:
        return float("nan")
    j = i_peak + int(below[0])
    return float(np.max(x[start:j + 1]) - x[j])


def crossing_time(t_s: np.ndarray, y: np.ndarray, y0: float, y1: float, frac: float) -> float:
    """First time [s] at which ``y`` has covered ``frac`` of the change ``y0 -> y1``."""
    level = y0 + frac * (y1 - y0)
    hit = np.nonzero((y >= level) if y1 >= y0 else (y <= level))[0]
    return float(t_s[hit[0]]) if hit.size else float("nan")


def _times(t_s: np.ndarray, y: np.ndarray, y0: float, y1: float) -> dict[str, float]:
    return {"t63_s": crossing_time(t_s, y, y0, y1, 0.63),
            "t90_s": crossing_time(t_s, y, y0, y1, 0.90)}


# ---- quasi-static loops ------------------------------------------------------------------
def actuator_loop(s: Settings, seed: int) -> tuple[dict, dict]:
    """Angle vs chamber pressure on the triangle; return (figures, traces of cycle 2)."""
    act = BendingActuator(seed=seed)
    cmd = triangle_kpa(s.loop_period_s, 2, act.period_s)
    _, angle_deg, pressure_kpa = act.run(cmd)
    n = cmd.size // 2
    x, y, i_top = pressure_kpa[n:], angle_deg[n:], n // 2
    w_max, x_at, w_mean = loop_width(x, y, i_top)
    fig = {"loop_period_s": s.loop_period_s, "loop_width_max_deg": w_max,
           "loop_width_at_kpa": x_at, "loop_width_mean_deg": w_mean,
           "angle_max_deg": float(y.max()),
           "dead_zone_top_kpa": {f"{th:g}_deg": dead_zone(x, y, i_top, th)
                                 for th in ACTUATOR_THRESHOLDS_DEG}}
    return fig, {"pressure_kpa": x, "angle_deg": y}


def reservoir_loop(s: Settings, seed: int) -> tuple[dict, dict]:
    """P_out vs P_in on the triangle; the active volume is read around the upper top.

    The bulk runs through ``run()``; a window after the second cycle's top is stepped one
    period at a time to read the active bladder volume (friction hold).
    """
    res = DualPamReservoir(seed=seed)
    cmd = triangle_kpa(s.loop_period_s, 2, res.period_s)
    n = cmd.size // 2
    i_top = n + n // 2
    a, b = i_top - n // 8, i_top + n // 8
    head = res.run(cmd[:a])
    win_kpa = np.empty((2, b - a))  # true P_out, true P_in
    vol_ml = np.empty(b - a)
    for i in range(a, b):
        res.step(cmd[i])
        win_kpa[0, i - a], win_kpa[1, i - a] = res.p_out_kpa, res.p_in_kpa
        vol_ml[i - a] = res.active_volume_ml
    tail = res.run(cmd[b:])
    p_out_kpa = np.concatenate([head[1], win_kpa[0], tail[1]])[n:]
    p_in_kpa = np.concatenate([head[2], win_kpa[1], tail[2]])[n:]
    k = i_top - n
    w_max, x_at, w_mean = loop_width(p_in_kpa, p_out_kpa, k)
    hold = dead_zone(win_kpa[1], vol_ml, i_top - a, VOLUME_THRESHOLD_ML)
    i_vpk = int(np.argmax(vol_ml))
    j_move = i_vpk + int(np.argmax(vol_ml[i_vpk:] < vol_ml[i_vpk] - VOLUME_THRESHOLD_ML))
    fig = {"loop_period_s": s.loop_period_s, "loop_width_max_kpa": w_max,
           "loop_width_at_kpa": x_at, "loop_width_mean_kpa": w_mean,
           "p_out_min_kpa": float(p_out_kpa.min()), "p_out_max_kpa": float(p_out_kpa.max()),
           "dead_zone_top_kpa": {f"{th:g}_kpa": dead_zone(p_in_kpa, p_out_kpa, k, th)
                                 for th in RESERVOIR_THRESHOLDS_KPA},
           "friction_hold_kpa": hold,
           "p_out_drift_during_hold_kpa": float(win_kpa[0, i_vpk] - win_kpa[0, j_move])}
    return fig, {"p_in_kpa": p_in_kpa, "p_out_kpa": p_out_kpa}


# ---- steps -------------------------------------------------------------------------------
def _step_commands(s: Settings, dt_s: float) -> tuple[np.ndarray, np.ndarray, int]:
    """(0->200 kPa hold, 0->400 kPa hold then vent, index of the vent) [kPa]."""
    m = int(round(s.step_hold_s / dt_s))
    return np.full(m, 200.0), np.r_[np.full(m, TOP_KPA), np.zeros(m)], m


def actuator_steps(s: Settings, seed: int) -> tuple[dict, dict]:
    """Pressure and angle responses of the actuator to steps from rest and to venting."""
    act = BendingActuator(seed=seed)
    dt = act.period_s
    c200, c400, m = _step_commands(s, dt)
    t = np.arange(c400.size) * dt + dt  # state after each period [s]
    out: dict = {}
    traces: dict = {"t_s": t}
    for name, cmd in (("0_200", c200), ("0_400", c400)):
        act.reset(seed)
        _, ang, p = act.run(cmd)
        traces[name] = (p, ang)
        up_p, up_a = p[:m], ang[:m]
        out[name] = {"pressure": _times(t, up_p, 0.0, cmd[0]),
                     "angle": _times(t, up_a, 0.0, float(up_a[-1])),
                     "pressure_overshoot_kpa": float(up_p.max() - cmd[0]),
                     "angle_final_deg": float(up_a[-1])}
    p, ang = traces["0_400"]
    tv, dp, da = t[:m], p[m:], ang[m:]
    i1, i5 = int(round(1.0 / dt)) - 1, min(int(round(5.0 / dt)), m) - 1
    out["vent_400_0"] = {"pressure": _times(tv, dp, float(p[m - 1]), 0.0),
                         "angle": _times(tv, da, float(ang[m - 1]), 0.0),
                         "residual_1s_kpa": float(dp[i1]), "residual_1s_deg": float(da[i1]),
                         "residual_5s_kpa": float(dp[i5]), "residual_5s_deg": float(da[i5])}
    return out, traces


def reservoir_steps(s: Settings, seed: int) -> tuple[dict, dict]:
    """P_in and P_out responses of the reservoir: rise, overshoot, relaxation, venting."""
    res = DualPamReservoir(seed=seed)
    dt = res.period_s
    c200, c400, m = _step_commands(s, dt)
    t = np.arange(c400.size) * dt + dt
    p_rest = res.p_out_kpa
    out: dict = {}
    traces: dict = {"t_s": t}
    for name, cmd in (("0_200", c200), ("0_400", c400)):
        res.reset(seed)
        _, pout, pin = res.run(cmd)
        traces[name] = (pin, pout)
        up = pout[:m]
        k_pk = int(np.argmax(up))
        end = float(up[-1])
        relax = up[k_pk:] <= end + np.exp(-1.0) * (up[k_pk] - end)
        out[name] = {"p_in": _times(t, pin[:m], 0.0, cmd[0]),
                     "p_in_overshoot_kpa": float(pin[:m].max() - cmd[0]),
                     "p_out": _times(t, up, p_rest, float(up[k_pk])),
                     "p_out_peak_kpa": float(up[k_pk]), "p_out_peak_t_s": float(t[k_pk]),
                     "p_out_end_kpa": end, "p_out_overshoot_kpa": float(up[k_pk] - end),
                     "p_out_relaxation_1e_s": float(t[int(np.argmax(relax))])}
    pin, pout = traces["0_400"]
    tv, dn_in, dn_out = t[:m], pin[m:], pout[m:]
    k_lo = int(np.argmin(dn_out))
    out["vent_400_0"] = {"p_in": _times(tv, dn_in, float(pin[m - 1]), 0.0),
                         "p_out": _times(tv, dn_out, float(pout[m - 1]), p_rest),
                         "p_out_min_kpa": float(dn_out[k_lo]),
                         "p_out_min_t_s": float(tv[k_lo]), "p_out_end_kpa": float(dn_out[-1])}
    return out, traces


# ---- memory capacity and NARMA-2 ----------------------------------------------------------
def narma2(u: np.ndarray) -> np.ndarray:
    """``y(t) = 0.4 y(t-1) + 0.4 y(t-1) y(t-2) + 0.6 u(t-1)^3 + 0.1``, ``y = 0`` before t=0."""
    y = np.zeros(u.size)
    for t in range(1, u.size):
        y2 = y[t - 2] if t >= 2 else 0.0
        y[t] = 0.4 * y[t - 1] + 0.4 * y[t - 1] * y2 + 0.6 * u[t - 1] ** 3 + 0.1
    return y


def delayed(u: np.ndarray, k: int) -> np.ndarray:
    """``u(t - k)`` with zeros before the start (the washout hides them)."""
    return np.r_[np.zeros(k), u[:u.size - k]] if k else u.copy()


def ridge_predict(x: np.ndarray, target: np.ndarray, s: Settings) -> np.ndarray:
    """Train a ridge readout (standardised features + bias) on the training segment and
    return its predictions on the test segment (same unit as ``target``)."""
    tr = slice(s.washout_holds, s.washout_holds + s.train_holds)
    te = slice(s.washout_holds + s.train_holds, s.washout_holds + s.train_holds + s.test_holds)
    mu, sd = x[tr].mean(axis=0), x[tr].std(axis=0)
    sd[sd == 0.0] = 1.0
    z = np.c_[(x - mu) / sd, np.ones(x.shape[0])]
    pen = s.ridge * s.train_holds * np.eye(z.shape[1])
    pen[-1, -1] = 0.0  # the bias is not penalised
    w = np.linalg.solve(z[tr].T @ z[tr] + pen, z[tr].T @ target[tr])
    return z[te] @ w


def memory_and_narma(x: np.ndarray, u: np.ndarray, y: np.ndarray, s: Settings
                     ) -> dict[str, object]:
    """Memory function ``r^2(k)``, ``k = 0..K``, MC over ``k >= 1`` and NARMA-2 NMSE."""
    te = slice(s.washout_holds + s.train_holds, None)
    r2 = [float(np.corrcoef(ridge_predict(x, delayed(u, k), s), delayed(u, k)[te])[0, 1] ** 2)
          for k in range(s.max_delay + 1)]
    y_hat = ridge_predict(x, y, s)
    nmse = float(np.mean((y_hat - y[te]) ** 2) / np.var(y[te]))
    return {"features": int(x.shape[1]), "mc": float(sum(r2[1:])), "r2_k0": r2[0],
            "r2": r2, "narma2_nmse": nmse, "narma2_test_prediction": y_hat}


def memory_study(s: Settings, seed: int) -> dict:
    """Reservoir (measured and noise-free P_out features) against the two baselines."""
    n = s.washout_holds + s.train_holds + s.test_holds
    u = np.random.default_rng(seed).uniform(0.0, 0.5, n)
    res = DualPamReservoir(seed=seed)
    meas, true, _ = res.run(np.repeat(800.0 * u, s.hold_periods))
    step = s.hold_periods // s.feature_samples
    cols = np.arange(s.hold_periods - 1, -1, -step)[:s.feature_samples][::-1]
    y = narma2(u)
    te = slice(s.washout_holds + s.train_holds, None)
    rows = {"reservoir": meas.reshape(n, s.hold_periods)[:, cols],
            "reservoir_noise_free": true.reshape(n, s.hold_periods)[:, cols],
            "input_only": u[:, None],
            "tap_delay": np.stack([delayed(u, k) for k in range(len(cols))], axis=1)}
    out = {name: memory_and_narma(x, u, y, s) for name, x in rows.items()}
    return {"feature_periods": [int(c) + 1 for c in cols], "methods": out,
            "narma2_test_target": y[te], "p_out_std_kpa": float(np.std(meas))}


# ---- the whole characterisation ------------------------------------------------------------
def characterize(s: Settings = Settings(), seed: int = 0,
                 progress: Callable[[str], None] | None = None) -> dict:
    """Run every experiment; return figures (JSON-able) and ``traces`` (arrays, for plots).

    Seeds: actuator noise ``seed``, reservoir noise ``seed + 1``, the random input
    sequence of the memory study ``numpy.random.default_rng(seed)``.
    """
    t0 = time.perf_counter()
    say = progress or (lambda _msg: None)
    result: dict = {"settings": asdict(s), "seed": seed, "traces": {}}
    jobs = (("actuator_loop", "quasi-static loop, actuator", actuator_loop, seed),
            ("reservoir_loop", "quasi-static loop, reservoir", reservoir_loop, seed + 1),
            ("actuator_steps", "step responses, actuator", actuator_steps, seed),
            ("reservoir_steps", "step responses, reservoir", reservoir_steps, seed + 1))
    for i, (key, label, fn, sd) in enumerate(jobs, 1):
        say(f"[characterize] {i}/5 {label} ({time.perf_counter() - t0:.1f} s)")
        result[key], result["traces"][key] = fn(s, sd)
    n = s.washout_holds + s.train_holds + s.test_holds
    say(f"[characterize] 5/5 memory capacity and NARMA-2, {n} input holds "
        f"({time.perf_counter() - t0:.1f} s)")
    mem = memory_study(s, seed)
    result["traces"]["memory"] = {
        "target": mem.pop("narma2_test_target"),
        **{m: r.pop("narma2_test_prediction") for m, r in mem["methods"].items()}}
    result["memory"] = mem
    result["wall_s"] = time.perf_counter() - t0
    say(f"[characterize] done ({result['wall_s']:.1f} s)")
    return result


def to_json(result: dict) -> dict:
    """The ``--json`` document: every figure, no traces."""
    return {k: v for k, v in result.items() if k != "traces"}


def quick_settings(quick: bool) -> Settings:
    """:data:`QUICK` or the default :class:`Settings`."""
    return QUICK if quick else Settings()
