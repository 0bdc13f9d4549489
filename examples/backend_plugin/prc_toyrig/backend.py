"""``toyrig``: a rig behind pressure regulators, modelled in plain Python.

It stands for a lab's own DAQ: ``_configure`` would open the board, ``_read`` sample its
inputs and ``_write`` set its outputs. Here the "board" is a first-order pressure lag per
regulator, a saturating bend angle and a sealed chamber squeezed by the second output, so
the package runs anywhere. Its section of the edge configuration::

    [hardware]
    backend = "toyrig"
    [hardware.toyrig]
    time_constant_s = 0.04
    angle_at_max_deg = 60.0
    max_kpa = 400.0
    precharge_kpa = 100.0
    squeeze_kpa_per_kpa = 0.2
    noise_deg = 0.2
    seed = 0
"""

from __future__ import annotations

import math
import random

import numpy as np

from prc_control.edge.hardware.base import (
    R_ANGLE,
    R_P_ACT,
    R_P_IN,
    R_P_OUT,
    Hardware,
    HardwareError,
)
from prc_control.edge.runtime.config import Key


class ToyRigHardware(Hardware):
    """Two pressure regulators, a bend sensor and the reservoir's output pressure."""

    name = "toyrig"
    OUTPUT_MODES = ("regulator",)  # its DAC outputs are regulator set-points, kPa
    CONFIG_SCHEMA = {
        "time_constant_s": Key(float, 0.04, 1e-3, 10.0, doc="regulator lag, s"),
        "angle_at_max_deg": Key(float, 60.0, 1.0, 180.0, doc="bend angle at max_kpa, deg"),
        "max_kpa": Key(float, 400.0, 1.0, 1000.0, doc="highest set-point, kPa"),
        "precharge_kpa": Key(float, 100.0, 0.0, 500.0, doc="sealed chamber at rest, kPa"),
        "squeeze_kpa_per_kpa": Key(float, 0.2, 0.0, 1.0, doc="P_out rise per kPa of P_in"),
        "noise_deg": Key(float, 0.2, 0.0, 5.0, doc="bend sensor noise (std), deg"),
        "seed": Key(int, 0, 0, 2 ** 31 - 1),
    }

    @classmethod
    def check_config(cls, section: dict) -> list[str]:
        """Keys that are fine alone but not together."""
        problems = []
        if section["precharge_kpa"] >= section["max_kpa"]:
            problems.append(f"hardware.toyrig.precharge_kpa: {section['precharge_kpa']:g} must "
                            f"be below max_kpa {section['max_kpa']:g}")
        return problems

    @classmethod
    def from_config(cls, cfg: dict, period_s: float) -> ToyRigHardware:
        return cls(cfg["hardware"]["toyrig"], period_s,
                   safe_kpa=cfg["supervisor"]["safe_pressure_kpa"])

    def __init__(self, section: dict, period_s: float, safe_kpa: float = 0.0) -> None:
        super().__init__(safe_kpa)
        self.cfg = dict(section)
        self.period_s = float(period_s)
        self._set = np.zeros(2)       # regulator set-points, kPa
        self._p = np.zeros(2)         # regulated pressures, kPa
        self._rng = random.Random(self.cfg["seed"])

    def _configure(self) -> None:
        # A real backend opens its device here and raises HardwareError naming it.
        if self.period_s <= 0.0:
            raise HardwareError(f"toyrig: control period {self.period_s} s must be > 0")
        self._a = 1.0 - math.exp(-self.period_s / self.cfg["time_constant_s"])
        self.pressure_sensors = (True, True)

    def _read(self, out: np.ndarray) -> None:
        c = self.cfg
        self._p += self._a * (self._set - self._p)  # one period of the regulators
        p_act, p_in = float(self._p[0]), float(self._p[1])
        top = math.tanh(1.0)
        out[R_ANGLE] = (c["angle_at_max_deg"] * math.tanh(p_act / c["max_kpa"]) / top
                        + self._rng.gauss(0.0, c["noise_deg"]))
        out[R_P_OUT] = c["precharge_kpa"] + c["squeeze_kpa_per_kpa"] * p_in
        out[R_P_ACT] = p_act
        out[R_P_IN] = p_in

    def _write(self, actuator: float, reservoir: float) -> None:
        if not (math.isfinite(actuator) and math.isfinite(reservoir)):
            raise HardwareError(f"toyrig: refusing non-finite set-points {actuator!r}, "
                                f"{reservoir!r} kPa")
        hi = self.cfg["max_kpa"]
        self._set[0] = min(max(actuator, 0.0), hi)
        self._set[1] = min(max(reservoir, 0.0), hi)
