"""``prc-edge identify``: bounded step and triangle tests through the hardware layer.

The plan, both outputs driven together (they are separate devices): a step to
``step_kpa``, vent, a step to ``max_kpa``, vent (each held ``step_s``), then ``cycles``
triangles 0 -> ``max_kpa`` -> 0 of ``triangle_s`` each (the first one is not measured:
it erases what came before from the hysteresis). Measured, as ``prc-host simulate
characterize`` measures the simulated plants (edge/bringup/analysis.py says how noise
is handled): the chamber pressure's and the angle's step responses and the vent, the
angle-vs-pressure loop width and the dead zone at its top, the reservoir's P_in steps,
its P_out peak, range and loop. Where a chamber has no pressure sensor, the command
stands in for it (the figure says so).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from prc_control.edge.bringup import analysis as A
from prc_control.edge.hardware import R_ANGLE, R_P_ACT, R_P_IN, R_P_OUT

LIMITS = {"step_s": (0.5, 30.0), "triangle_s": (4.0, 600.0), "cycles": (2, 6)}


@dataclass(frozen=True)
class Plan:
    """What identify does (bounded by ``LIMITS`` and the pressure limit)."""

    step_kpa: float = 200.0
    max_kpa: float = 400.0
    step_s: float = 5.0
    triangle_s: float = 40.0
    cycles: int = 3
    dead_zone_window_kpa: float = 25.0
    bin_kpa: float = 2.0

    def segments(self, period_s: float) -> list[tuple[str, np.ndarray]]:
        """``(name, commands (n, 2))`` in order."""
        m = int(round(self.step_s / period_s))
        n = int(round(self.triangle_s / period_s))
        phase = (np.arange(n * self.cycles) % n) / n
        tri = self.max_kpa * (1.0 - np.abs(2.0 * phase - 1.0))
        held = [("step_low", self.step_kpa), ("vent_low", 0.0), ("step_high", self.max_kpa),
                ("vent_high", 0.0)]
        out = [(name, np.full((m, 2), kpa)) for name, kpa in held]
        out.append(("triangle", np.stack([tri, tri], axis=1)))
        return out

    def duration_s(self) -> float:
        return 4 * self.step_s + self.cycles * self.triangle_s

    def describe(self) -> str:
        return (f"  steps 0 -> {self.step_kpa:g} kPa and 0 -> {self.max_kpa:g} kPa on both "
                f"outputs, each held {self.step_s:g} s and vented {self.step_s:g} s;\n"
                f"  {self.cycles} triangles 0 -> {self.max_kpa:g} -> 0 kPa of "
                f"{self.triangle_s:g} s; {self.duration_s():g} s in all, vented at the end")


def _split(readings: np.ndarray, segments: list[tuple[str, np.ndarray]]) -> dict:
    """Per segment: ``(before, after)`` readings, ``after[k]`` after k + 1 periods."""
    out, i = {}, 0
    for name, cmd in segments:
        m = cmd.shape[0]
        out[name] = (readings[i], readings[i + 1:i + m + 1], cmd)
        i += m
    return out


def _pressure(r: np.ndarray, col: int, cmd: np.ndarray) -> tuple[np.ndarray, str]:
    """The chamber pressure readings, or the command where there is no sensor."""
    if np.all(np.isfinite(r[:, col])):
        return r[:, col], "sensor"
    return cmd, "command (no pressure sensor)"


def step_figures(seg: dict, period_s: float) -> dict:
    """Step responses of both chambers, the angle and P_out; the vent after the top."""
    out = {}
    for name in ("step_low", "step_high"):
        before, r, cmd = seg[name]
        t = (np.arange(r.shape[0]) + 1) * period_s
        target = float(cmd[0, 0])
        tail = max(1, r.shape[0] // 10)
        p_act, src = _pressure(r, R_P_ACT, cmd[:, 0])
        angle_end = float(np.mean(r[-tail:, R_ANGLE]))
        fig = {"target_kpa": target, "pressure_from": src,
               "pressure": A.step_times(t, p_act, float(before[R_P_ACT]) if src == "sensor"
                                        else 0.0, target),
               "pressure_overshoot_kpa": float(np.max(p_act) - target),
               "angle": A.step_times(t, r[:, R_ANGLE], float(before[R_ANGLE]), angle_end),
               "angle_final_deg": angle_end}
        p_in, src_in = _pressure(r, R_P_IN, cmd[:, 1])
        if np.all(np.isfinite(r[:, R_P_OUT])):
            k = int(np.argmax(r[:, R_P_OUT]))
            fig["reservoir"] = {
                "p_in": A.step_times(t, p_in, float(before[R_P_IN]) if src_in == "sensor"
                                     else 0.0, target), "p_in_from": src_in,
                "p_out_peak_kpa": float(r[k, R_P_OUT]), "p_out_peak_t_s": float(t[k]),
                "p_out_end_kpa": float(np.mean(r[-tail:, R_P_OUT]))}
        out[name] = fig
    before, r, cmd = seg["vent_high"]
    t = (np.arange(r.shape[0]) + 1) * period_s
    p_act, src = _pressure(r, R_P_ACT, cmd[:, 0])
    i1 = min(r.shape[0], int(round(1.0 / period_s))) - 1
    out["vent"] = {"pressure": A.step_times(t, p_act, float(before[R_P_ACT]), 0.0)
                   if src == "sensor" else None,
                   "angle": A.step_times(t, r[:, R_ANGLE], float(before[R_ANGLE]), 0.0),
                   "residual_1s_deg": float(np.mean(r[max(0, i1 - 10):i1 + 1, R_ANGLE]))}
    return out


def loop_figures(seg: dict, plan: Plan, period_s: float) -> dict:
    """The measured triangles (all but the first): both loops and the dead zones."""
    _, r, cmd = seg["triangle"]
    n = cmd.shape[0] // plan.cycles
    p_act, src_act = _pressure(r, R_P_ACT, cmd[:, 0])
    p_in, src_in = _pressure(r, R_P_IN, cmd[:, 1])
    spans = [slice(c * n, (c + 1) * n) for c in range(1, plan.cycles)]
    act = [(p_act[s], r[s, R_ANGLE], n // 2) for s in spans]
    w = A.loop_width(act, plan.bin_kpa)
    out = {"actuator": {"abscissa": src_act, "loop_width_max_deg": w["width_max"],
                        "loop_width_at_kpa": w["width_at"],
                        "loop_width_mean_deg": w["width_mean"],
                        "angle_max_deg": float(max(np.max(A.smooth(y, 5)) for _, y, _ in act)),
                        "dead_zone_top_kpa": A.dead_zone_top(act, plan.dead_zone_window_kpa,
                                                             smooth_n=5)}}
    if np.all(np.isfinite(r[:, R_P_OUT])):
        res = [(p_in[s], r[s, R_P_OUT], n // 2) for s in spans]
        w = A.loop_width(res, plan.bin_kpa)
        p_out = np.concatenate([A.smooth(y, 5) for _, y, _ in res])
        out["reservoir"] = {"abscissa": src_in, "loop_width_max_kpa": w["width_max"],
                            "loop_width_at_kpa": w["width_at"],
                            "loop_width_mean_kpa": w["width_mean"],
                            "p_out_min_kpa": float(p_out.min()),
                            "p_out_max_kpa": float(p_out.max()),
                            "dead_zone_top_kpa": A.dead_zone_top(
                                res, plan.dead_zone_window_kpa, smooth_n=5)}
    return out


def identify(driver, plan: Plan, progress=None) -> dict:
    """Run ``plan`` through ``driver`` (``edge.bringup.session.Driver``); the figures and
    the raw traces (``"traces"``: readings and commands per segment)."""
    segments = plan.segments(driver.period_s)
    if progress is not None:
        progress(", ".join(f"{name} {c.shape[0] * driver.period_s:g} s" for name, c
                           in segments))
    seg = _split(driver.run(np.concatenate([c for _, c in segments])), segments)
    result = {"plan": asdict(plan), "period_s": driver.period_s,
              "steps": step_figures(seg, driver.period_s),
              "loops": loop_figures(seg, plan, driver.period_s)}
    result["traces"] = {name: {"readings": r, "commands": c} for name, (_, r, c)
                        in seg.items()}
    return result


def jsonable(value):
    """``value`` with NaN as None and numpy numbers as Python numbers."""
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items() if k != "traces"}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, float | np.floating):
        return None if not math.isfinite(value) else float(value)
    return value
