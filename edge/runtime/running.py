"""The one owner of the edge's running controller.

A controller's configuration lives in one place, the ``ControllerConfig`` of the
controller the loop runs (``loop.ctrl.config``); the edge configuration's
``[controller]`` section is derived from it on every change (``Controller.section``), so
``get_config`` reports what runs and the next ``arm`` builds what was configured. Commands
change the controller and the supervisor through this object only: they name no kernel
slot (``kernel.C_*``, ``S_*``), and nothing is copied field by field here.
"""

from __future__ import annotations

from prc_control.edge.control.controller import Controller, ControllerConfig
from prc_control.edge.runtime.supervisor import L_SAFE_KPA, State


class RunningController:
    """The loop's controller and supervisor, and the edge configuration that describes
    them.

    Parameters
    ----------
    cfg : dict
        The edge configuration; its ``controller`` and ``supervisor`` sections follow
        every change made here.
    loop : ControlLoop
        The loop whose ``ctrl`` and ``sup`` this owns (called between its cycles).
    hardware : Hardware
        The outputs, whose vent value follows the supervisor's ``safe_pressure_kpa``.
    """

    def __init__(self, cfg: dict, loop, hardware) -> None:
        self.cfg = cfg
        self.loop = loop
        self.hw = hardware
        self._report()

    @property
    def controller(self) -> Controller:
        return self.loop.ctrl

    @property
    def config(self) -> ControllerConfig:
        """The running controller's configuration: the one copy."""
        return self.loop.ctrl.config

    def set_gains(self, **gains: float) -> None:
        """``kp``/``kd`` in place (``ValueError`` names a bad one; nothing changes)."""
        self.loop.ctrl.set_gains(**gains)
        self._report()

    def take_over(self, new: Controller) -> None:
        """Run ``new`` from the next cycle; while RUNNING, bumplessly from the old one."""
        if self.loop.sup.state == State.RUNNING:
            new.take_over(self.loop.ctrl)
        self.replace(new)

    def replace(self, new: Controller) -> None:
        """Run ``new`` from the next cycle as it is (not RUNNING, or an armed start)."""
        self.loop.ctrl = new
        self._report()

    def reconfigure_supervisor(self, section: dict) -> None:
        """New supervisor limits (while VENTED): its run state carries over, and the loop's
        divergence policy and the hardware's vent value follow."""
        loop = self.loop
        loop.sup = loop.sup.reconfigured(section, loop.period_s,
                                         self.cfg["loop"]["max_consecutive_overruns"])
        loop.rls_policy = section["rls_policy"]
        loop.weight_limit = float(section["rls_weight_limit"])
        self.hw.safe_kpa = float(loop.sup.checks[L_SAFE_KPA])
        self.cfg["supervisor"] = section

    def reconfigure_channel(self, ch, section: dict) -> None:
        """New supervisor limits for channel ``ch`` of a loop of several (while VENTED),
        as ``reconfigure_supervisor`` does for a loop of one."""
        ch.sup = ch.sup.reconfigured(section, self.loop.period_s,
                                     self.cfg["loop"]["max_consecutive_overruns"])
        ch.rls_policy = section["rls_policy"]
        ch.weight_limit = float(section["rls_weight_limit"])
        ch.hw.safe_kpa = float(ch.sup.checks[L_SAFE_KPA])
        ch.cfg["supervisor"] = section

    def report(self) -> dict:
        """The running controller's configuration as the ``[controller]`` section."""
        return self.loop.ctrl.section()

    def _report(self) -> None:
        self.cfg["controller"] = self.report()
