"""Bring-up tools for a new rig: probe, calibrate, identify (docs/hardware.md)."""
