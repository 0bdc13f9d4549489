"""The hardware layer: a lifecycle interface, its output stage and its backends.

Built in: ``sim`` (the simulated actuator and reservoir), ``iio`` (Linux IIO) and ``rig`` (a
rig of devices: Contec boards, a Bend Labs sensor, any backend; ``edge/hardware/rig.py``). Any other
``hardware.backend`` is a plug-in of the entry-point group ``prc_control.hardware``
(``prc_control.shared.backends``; docs/hardware.md shows how to write one).
"""

from prc_control.edge.hardware.base import (
    R_ANGLE,
    R_P_ACT,
    R_P_IN,
    R_P_OUT,
    Hardware,
    HardwareError,
    Lifecycle,
)
from prc_control.edge.hardware.pressure_loop import OutputStage

__all__ = ["R_ANGLE", "R_P_ACT", "R_P_IN", "R_P_OUT", "Hardware", "HardwareError",
           "Lifecycle", "OutputStage", "make_channel_hardware", "make_hardware"]


def _build(cfg: dict, period_s: float) -> Hardware:
    backend = cfg["hardware"]["backend"]
    safe_kpa = cfg["supervisor"]["safe_pressure_kpa"]
    if backend == "sim":
        from prc_control.edge.hardware.sim import SimHardware

        return SimHardware(cfg["hardware"]["sim"], period_s, safe_kpa=safe_kpa)
    if backend == "iio":
        from prc_control.edge.hardware.iio import IioHardware

        return IioHardware(cfg["hardware"]["iio"], safe_kpa=safe_kpa)
    if backend == "rig":
        from prc_control.edge.hardware.rig import RigHardware

        return RigHardware.from_config(cfg, period_s)
    from prc_control.shared.backends import BackendError, find_backend

    try:
        cls = find_backend(backend)
    except BackendError as exc:
        raise HardwareError(str(exc)) from None
    if cfg["hardware"].get(backend) is None:
        raise HardwareError(f"hardware.{backend}: the configuration has no section for the "
                            f"plug-in (load it with prc_control.edge.runtime.config.load_config)")
    try:
        hw = cls.from_config(cfg, period_s)
    except HardwareError:
        raise
    except Exception as exc:  # the plug-in's code
        raise HardwareError(f"hardware.{backend}: the plug-in's from_config raised "
                            f"{type(exc).__name__}: {exc}") from None
    if not isinstance(hw, Hardware):
        raise HardwareError(f"hardware.{backend}: the plug-in's from_config returned "
                            f"{type(hw).__name__}, not a prc_control.edge.hardware.Hardware")
    return hw


def make_hardware(cfg: dict, period_s: float) -> Hardware:
    """Build the backend named by ``cfg['hardware']['backend']`` (not yet configured),
    with its output stage (each output's mode, the flow valves' PI) and the sensor
    calibration the configuration names. An edge configuration whose rig maps its
    signals per channel is refused: its channels share the rig (``make_channel_hardware``)."""
    own = [name for name, table in (cfg.get("channels") or {}).items()
           if isinstance(table, dict) and "signals" in table]
    if own and cfg["hardware"]["backend"] == "rig":
        raise HardwareError(f"channels.{own[0]}.signals: the channels share one rig; this "
                            f"tool drives one actuator's hardware and takes no rig of "
                            f"several channels yet (prc-edge run, vent and bench do)")
    hw = _build(cfg, period_s)
    hw.set_output_stage(OutputStage.from_config(cfg["hardware"], period_s))
    path = cfg["hardware"]["calibration"]
    if path:
        from prc_control.edge.hardware.calibration import CalibrationError, load_calibration

        try:
            hw.set_calibration(load_calibration(path, hw))
        except CalibrationError as exc:
            raise HardwareError(f"hardware.calibration: {exc}") from None
    return hw


def make_channel_hardware(cfg: dict, channels: list[tuple[str, dict]],
                          period_s: float) -> list[Hardware]:
    """Each actuator channel's hardware (not yet configured), from the edge configuration
    ``cfg`` and each channel's ``(name, configuration)``: its own backend each, except on a
    rig of several channels, where every channel is a view of the one rig's devices
    (``edge/hardware/rig_channels.py``)."""
    if len(channels) == 1 or cfg["hardware"]["backend"] != "rig":
        return [make_hardware(c, period_s) for _, c in channels]
    from prc_control.edge.hardware.rig_channels import make_rig_channels

    if cfg["hardware"]["calibration"]:
        raise HardwareError("hardware.calibration: one file calibrates one channel's "
                            "sensors; a rig of several channels takes none yet (correct "
                            "each signal's gain and offset in its channel's signals table)")
    views = make_rig_channels(cfg, channels, period_s)
    for hw, (_, c) in zip(views, channels, strict=True):
        hw.set_output_stage(OutputStage.from_config(c["hardware"], period_s))
    return views
