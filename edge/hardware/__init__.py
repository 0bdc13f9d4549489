"""The hardware layer: a lifecycle interface and its backends (sim, iio)."""

from prc_control.edge.hardware.base import (
    R_ANGLE,
    R_P_ACT,
    R_P_IN,
    R_P_OUT,
    Hardware,
    HardwareError,
    Lifecycle,
)

__all__ = ["R_ANGLE", "R_P_ACT", "R_P_IN", "R_P_OUT", "Hardware", "HardwareError",
           "Lifecycle", "make_hardware"]


def make_hardware(cfg: dict, period_s: float) -> Hardware:
    """Build the backend named by ``cfg['hardware']['backend']`` (not yet configured)."""
    backend = cfg["hardware"]["backend"]
    if backend == "sim":
        from prc_control.edge.hardware.sim import SimHardware

        return SimHardware(cfg["hardware"]["sim"], period_s,
                           safe_kpa=cfg["supervisor"]["safe_pressure_kpa"])
    if backend == "iio":
        from prc_control.edge.hardware.iio import IioHardware

        return IioHardware(cfg["hardware"]["iio"],
                           safe_kpa=cfg["supervisor"]["safe_pressure_kpa"])
    raise HardwareError(f"hardware.backend: unknown backend {backend!r}")
