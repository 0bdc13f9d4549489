"""Run the controllers against your own plant models (plain Python objects).

An actuator needs ``period_s``, ``reset(seed)``, ``step(pressure_cmd_kpa) -> measured
angle in deg`` and ``angle_deg`` (noise-free); a reservoir needs ``period_s``,
``reset(seed)``, ``step(p_in_cmd_kpa) -> measured P_out in kPa`` and ``p_out_kpa``.
See ``edge/plants/protocol.py``.
"""

import math
import random

from prc_control.edge.plants import ActuatorPlant, ReservoirPlant
from prc_control.host.simulate.experiment import format_table, run_experiment


class LaggyActuator:
    """First-order pressure lag and a saturating angle map, with sensor noise."""

    period_s = 0.005

    def __init__(self, seed: int) -> None:
        self.reset(seed)

    def reset(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self.pressure_kpa = 0.0
        self.angle_deg = 0.0

    def step(self, pressure_cmd_kpa: float) -> float:
        cmd = min(max(pressure_cmd_kpa, 0.0), 400.0) if math.isfinite(pressure_cmd_kpa) else 0.0
        self.pressure_kpa += 0.12 * (cmd - self.pressure_kpa)
        target_deg = 60.0 * math.tanh(self.pressure_kpa / 500.0) / math.tanh(0.8)
        self.angle_deg += 0.15 * (target_deg - self.angle_deg)
        return self.angle_deg + self.rng.gauss(0.0, 0.2)


class SoftReservoir:
    """A passive pressure that follows the drive with lag and saturation."""

    period_s = 0.005

    def __init__(self, seed: int) -> None:
        self.reset(seed)

    def reset(self, seed: int) -> None:
        self.rng = random.Random(seed)
        self.p_in_kpa = 0.0
        self.p_out_kpa = 100.0

    def step(self, p_in_cmd_kpa: float) -> float:
        cmd = min(max(p_in_cmd_kpa, 0.0), 400.0) if math.isfinite(p_in_cmd_kpa) else 0.0
        self.p_in_kpa += 0.08 * (cmd - self.p_in_kpa)
        self.p_out_kpa = 100.0 + 90.0 * math.tanh(self.p_in_kpa / 250.0)
        return self.p_out_kpa + self.rng.gauss(0.0, 0.3)


def make_plants(seed: int) -> tuple[LaggyActuator, SoftReservoir]:
    """Called once per run with the experiment seed."""
    return LaggyActuator(1000 + seed), SoftReservoir(2000 + seed)


if __name__ == "__main__":
    actuator, reservoir = make_plants(0)
    assert isinstance(actuator, ActuatorPlant) and isinstance(reservoir, ReservoirPlant)
    result = run_experiment(["sine_0.2hz"], ["pd", "linear", "prc"], seeds=2,
                            duration_s=20.0, plants=make_plants)
    print(format_table(result))
