"""Simulated plants: the pneumatic bending actuator and the dual-PAM physical reservoir."""

from prc_control.edge.plants.actuator import BendingActuator, actuator_reset, actuator_step
from prc_control.edge.plants.profile import Profile, ProfileError, load_profile
from prc_control.edge.plants.protocol import ActuatorPlant, ReservoirPlant
from prc_control.edge.plants.reservoir import DualPamReservoir, reservoir_reset, reservoir_step

__all__ = [
    "ActuatorPlant",
    "BendingActuator",
    "DualPamReservoir",
    "Profile",
    "ProfileError",
    "ReservoirPlant",
    "actuator_reset",
    "actuator_step",
    "load_profile",
    "reservoir_reset",
    "reservoir_step",
]
