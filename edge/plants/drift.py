"""Plant changes during a run (drift): which parameter of which plant each kind scales.

One table for the simulated hardware's fault injection (``hardware.sim.faults``,
``edge/hardware/sim.py``) and the offline drift study (``host/simulate/drift.py``). A
change multiplies the listed parameters of the plant's ``prm`` array by
``1 + VALUE / 100`` (VALUE in percent).
"""

from __future__ import annotations

from dataclasses import dataclass

from prc_control.edge.plants.actuator import PA_SCALE, PN_AIN, PN_AOUT
from prc_control.edge.plants.reservoir import PR_MR

ACTUATOR, RESERVOIR = 0, 1


@dataclass(frozen=True)
class DriftKind:
    plant: int  # ACTUATOR or RESERVOIR
    indices: tuple[int, ...]  # into the plant's prm
    default_pct: float
    doc: str


DRIFT_KINDS = {
    "angle_gain": DriftKind(ACTUATOR, (PA_SCALE,), -15.0,
                            "the actuator's angle gain changes by VALUE % (default -15)"),
    "pressure_lag": DriftKind(ACTUATOR, (PN_AIN, PN_AOUT), -50.0,
                              "the actuator valve's orifice areas change by VALUE % "
                              "(default -50: a slower pressure)"),
    "reservoir_leak": DriftKind(RESERVOIR, (PR_MR,), -10.0,
                                "the reservoir's passive chamber loses VALUE % of its air "
                                "(default -10)"),
}


def factor(value_pct: float) -> float:
    """The multiplier of a change of ``value_pct`` percent."""
    return 1.0 + value_pct / 100.0
