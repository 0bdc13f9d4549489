"""``prc-edge calibrate``: sensor zero offsets with the outputs vented, the bend sensor's
gain and offset from two points, written to the calibration file the configuration names.

1. Vent both outputs, wait ``settle_s``, average every sensor over ``average_s``: the
   chamber pressure sensors (actuator, reservoir's active PAM) read atmosphere, so their
   mean is their zero offset; the sealed passive PAM does not vent, so its offset needs
   its true pressure at rest from a reference gauge (``--p-out-rest-kpa``), or is left
   out. Point 1 of the bend sensor: the vented actuator, straight (``--straight-deg``).
2. Pressurise the actuator alone to ``pressure_kpa``, wait, average: point 2, whose true
   angle the operator reads on a protractor (``--angle-deg``, or asked). On the simulated
   backend its own noise-free angle serves as the protractor.
3. Vent, check that each sensor moved the right way (wiring), write the file.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from prc_control.edge.bringup.session import Driver, Refused
from prc_control.edge.hardware import R_ANGLE, R_P_ACT, R_P_IN, R_P_OUT
from prc_control.edge.hardware.calibration import (
    ANGLE_OFFSET_MAX_DEG,
    SCALE_RANGE,
    Calibration,
    now_iso,
)
from prc_control.shared.version import version

MIN_SPAN_DEG = 5.0  # two points closer than this give a gain dominated by the noise


def average(driver: Driver, actuator_kpa: float, settle_s: float, average_s: float
            ) -> tuple[np.ndarray, ...]:
    """Hold the actuator at ``actuator_kpa`` (reservoir vented) for ``settle_s``, then the
    mean, standard error of the mean and standard deviation of every reading over
    ``average_s``."""
    driver.hold(actuator_kpa, 0.0, settle_s)
    samples = driver.hold(actuator_kpa, 0.0, average_s)[1:]
    n = samples.shape[0]
    return samples.mean(axis=0), samples.std(axis=0) / math.sqrt(n), samples.std(axis=0)


def true_angle(driver: Driver, given: float | None, prompt: str,
               ask: Callable[[str], str] | None, say: Callable[[str], None]) -> float:
    """The true angle now: as given, by the backend's own reference, or asked."""
    if given is not None:
        return float(given)
    reference = driver.hw.reference_angle_deg()
    if math.isfinite(reference):
        say(f"  {driver.hw.name} reference angle (simulated protractor): {reference:.3f} deg")
        return float(reference)
    if ask is None:
        raise Refused(f"{prompt}: no angle given and no terminal to ask (pass --angle-deg "
                      f"or --straight-deg)")
    text = ask(f"{prompt} (deg): ").strip()
    try:
        return float(text)
    except ValueError:
        raise Refused(f"{prompt}: {text!r} is not a number of degrees") from None


def calibrate(driver: Driver, pressure_kpa: float, settle_s: float, average_s: float,
              straight_deg: float | None, angle_deg: float | None,
              p_out_rest_kpa: float | None, ask=None, say=print) -> tuple[Calibration, dict]:
    """Run the procedure; return the calibration and a report (values and their noise)."""
    hw = driver.hw
    hw.safe_state()
    say(f"calibrate: outputs vented; settling {settle_s:g} s, averaging {average_s:g} s")
    vented, se1, sd1 = average(driver, 0.0, settle_s, average_s)
    t1 = true_angle(driver, straight_deg, "angle of the vented, straight actuator", ask, say)
    say(f"calibrate: actuator to {pressure_kpa:g} kPa (reservoir vented)")
    held, se2, _ = average(driver, pressure_kpa, settle_s, average_s)
    t2 = true_angle(driver, angle_deg, f"angle of the actuator at {pressure_kpa:g} kPa",
                    ask, say)
    hw.safe_state()
    driver.hold(0.0, 0.0, min(settle_s, 2.0))
    report = wiring(vented, held, pressure_kpa)
    r1, r2 = vented[R_ANGLE], held[R_ANGLE]
    if abs(t2 - t1) < MIN_SPAN_DEG or abs(r2 - r1) < MIN_SPAN_DEG * SCALE_RANGE[0]:
        raise Refused(f"calibrate: the two points are {t2 - t1:+.2f} deg apart (true) and "
                      f"{r2 - r1:+.2f} deg (sensor); need at least {MIN_SPAN_DEG:g} deg: "
                      f"raise --pressure-kpa or check the bend sensor's wiring")
    scale = (t2 - t1) / (r2 - r1)
    offset = t1 - scale * r1
    if not SCALE_RANGE[0] <= scale <= SCALE_RANGE[1] or abs(offset) > ANGLE_OFFSET_MAX_DEG:
        raise Refused(f"calibrate: bend sensor scale {scale:.4g} / offset {offset:.4g} deg "
                      f"is out of range (scale {SCALE_RANGE[0]:g}-{SCALE_RANGE[1]:g}): a "
                      f"reversed or misconfigured sensor, see the wiring report")
    offsets = {"p_act": _zero(vented[R_P_ACT], 0.0), "p_in": _zero(vented[R_P_IN], 0.0),
               "p_out": _zero(vented[R_P_OUT], p_out_rest_kpa)}
    cal = Calibration(backend=hw.name, date=now_iso(), sensors=hw.sensor_ids(),
                      angle_scale=float(scale), angle_offset_deg=float(offset),
                      offsets_kpa=offsets, tool=f"prc-edge calibrate {version()}")
    report.update({
        "points": {"sensor_deg": [float(r1), float(r2)], "true_deg": [float(t1), float(t2)],
                   "standard_error_deg": [float(se1[R_ANGLE]), float(se2[R_ANGLE])]},
        "sensor_gain": float(1.0 / scale), "sensor_offset_deg": float(-offset / scale),
        "pressure_offsets_kpa": {k: -v for k, v in offsets.items()},
        "pressure_standard_error_kpa": {"p_act": float(se1[R_P_ACT]),
                                        "p_in": float(se1[R_P_IN]),
                                        "p_out": float(se1[R_P_OUT])},
        "noise_std": {"angle_deg": float(sd1[R_ANGLE]), "p_out_kpa": float(sd1[R_P_OUT])},
        "p_out_calibrated": p_out_rest_kpa is not None and math.isfinite(vented[R_P_OUT])})
    return cal, report


def _zero(mean_reading: float, true_kpa: float | None) -> float:
    """The correction that makes ``mean_reading`` read ``true_kpa`` (0 without either)."""
    if true_kpa is None or not math.isfinite(mean_reading):
        return 0.0
    return float(true_kpa - mean_reading)


def wiring(vented: np.ndarray, held: np.ndarray, pressure_kpa: float) -> dict:
    """Did each sensor move the right way when the actuator was pressurised?"""
    checks = {}
    d_angle = held[R_ANGLE] - vented[R_ANGLE]
    checks["bend_sensor"] = ("ok: the angle grew" if d_angle > MIN_SPAN_DEG * 0.2 else
                             "REVERSED: the reading fell as the actuator bent" if
                             d_angle < -MIN_SPAN_DEG * 0.2 else
                             "NO RESPONSE: check the bend sensor and its channel")
    if math.isfinite(held[R_P_ACT]):
        rise = held[R_P_ACT] - vented[R_P_ACT]
        checks["actuator_pressure"] = (
            "ok" if rise > 0.5 * pressure_kpa else
            "NO RISE: the valve vents when driven (swapped ports, vent_v) or the sensor "
            "sits on another chamber")
    else:
        checks["actuator_pressure"] = "no sensor"
    if math.isfinite(held[R_P_IN]):
        checks["reservoir_input_pressure"] = (
            "ok: stayed vented" if abs(held[R_P_IN] - vented[R_P_IN]) < 0.1 * pressure_kpa
            else "MOVED with the actuator: the two outputs or sensors are swapped")
    return {"wiring": checks}
