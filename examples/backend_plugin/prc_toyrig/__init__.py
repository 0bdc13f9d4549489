"""An example hardware backend for prc-control, installed as its own package."""

from prc_toyrig.backend import ToyRigHardware

__all__ = ["ToyRigHardware"]
