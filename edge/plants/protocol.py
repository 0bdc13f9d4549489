"""What "your own plant" must provide to replace a built-in simulated plant.

Both built-in models (:class:`edge.plants.BendingActuator`,
:class:`edge.plants.DualPamReservoir`) implement these protocols, and anything that does
can be used in their place by Python-level code (the simulated hardware backend,
experiment runners). Compiled closed-loop runners additionally use the raw njit kernels
(``actuator_step(prm, st, rng, cmd)`` / ``reservoir_step(...)``) with the arrays from
``kernel_args()``; a custom plant that wants that path must offer the same signature.

Timing contract: one ``step`` call is one control period (``period_s``, 5 ms by
default). The command is held over the period (zero-order hold); the returned value is
the sensor reading at the end of the period, noise included. Commands are gauge pressure
set-points in kPa; a plant clips them to its admissible range (``[0, 400]`` kPa for the
built-in ones) and must treat a non-finite command as "vent" (0 kPa), never as an error.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable


@runtime_checkable
class ActuatorPlant(Protocol):
    """A pressure-driven bending actuator sampled once per control period."""

    period_s: float
    """Control period [s] that one ``step`` call advances."""

    def reset(self, seed: int) -> None:
        """Return to the vented, straight rest state; reseed the sensor noise with ``seed``.

        The same seed must reproduce the same sequence of outputs for the same commands.
        """
        ...

    def step(self, pressure_cmd_kpa: float) -> float:
        """Apply a gauge pressure set-point [kPa] for one period.

        Returns
        -------
        float
            The MEASURED bend angle [deg] at the end of the period (sensor noise included).
        """
        ...

    @property
    def angle_deg(self) -> float:
        """The noise-free bend angle [deg] after the last ``step``."""
        ...


@runtime_checkable
class ReservoirPlant(Protocol):
    """A physical reservoir driven by an input pressure, read out as a pressure."""

    period_s: float
    """Control period [s] that one ``step`` call advances."""

    def reset(self, seed: int) -> None:
        """Return to the rest state; reseed the sensor noise with ``seed``."""
        ...

    def step(self, p_in_cmd_kpa: float) -> float:
        """Apply an input pressure set-point ``P_in`` [kPa gauge] for one period.

        Returns
        -------
        float
            The MEASURED readout pressure ``P_out`` [kPa gauge] (sensor noise included).
        """
        ...

    @property
    def p_out_kpa(self) -> float:
        """The noise-free readout pressure [kPa gauge] after the last ``step``."""
        ...
