"""What every bring-up tool shares: the hardware opened with a vent on any exit, the
operator's confirmation before anything moves, bounded commands, a paced driver.

* ``open_hardware`` is a context manager: the hardware of the configuration, configured;
  on leaving, whatever the reason (end, error, Ctrl-C, SIGTERM, SIGHUP), the outputs are
  vented and the device closed, and the tool says so.
* ``confirm`` refuses unless ``--yes`` was given or the operator types ``yes`` at a
  terminal; nothing is activated before.
* ``Driver.run`` plays a table of pressure commands at the control rate (scaled by the
  simulated backend's ``time_scale``), the flow valves' inner PI ticks in between, every
  command clipped to ``[0, max_kpa]``, and stops (vented) if a reading leaves the
  supervisor's ranges.
"""

from __future__ import annotations

import math
import signal
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np

from prc_control.edge.hardware import R_ANGLE, R_P_OUT, Hardware, HardwareError, make_hardware

HARD_MAX_KPA = 400.0  # the actuator's rated pressure (paper Sec. 2.1): never commanded above


class Refused(Exception):
    """The operator did not confirm, or a request is out of bounds; nothing moved."""


class SafetyStop(Exception):
    """A reading left the supervisor's ranges while driving; the outputs were vented."""


class _Terminated(BaseException):
    """SIGTERM or SIGHUP, raised in the main thread like KeyboardInterrupt."""


def _raise_terminated(signum, _frame) -> None:
    raise _Terminated(signal.Signals(signum).name)


@contextmanager
def open_hardware(cfg: dict, tool: str, log: Callable[[str], None]) -> Iterator[Hardware]:
    """The configured hardware (INACTIVE); vented and closed on any exit."""
    period_s = 1.0 / cfg["loop"]["rate_hz"]
    hw = make_hardware(cfg, period_s)
    previous = {s: signal.signal(s, _raise_terminated) for s in (signal.SIGTERM,
                                                                 signal.SIGHUP)}
    # Ctrl-C raises KeyboardInterrupt even where the parent started us with SIGINT ignored.
    previous[signal.SIGINT] = signal.signal(signal.SIGINT, signal.default_int_handler)
    how = "done"
    try:
        hw.configure()
        yield hw
    except KeyboardInterrupt:
        how = "interrupted (SIGINT)"
        raise
    except _Terminated as exc:
        how = f"stopped by {exc}"
        raise KeyboardInterrupt from None
    except BaseException:
        how = "stopped by an error"
        raise
    finally:
        try:
            hw.close()
            log(f"{tool}: {how}: outputs vented, hardware closed")
        except HardwareError as exc:
            log(f"{tool}: {how}: VENTING FAILED: {exc}")
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def confirm(plan: str, yes: bool, tool: str, ask: Callable[[str], str] | None = None) -> None:
    """Go ahead only with ``--yes`` or a typed ``yes``; raise :class:`Refused` otherwise."""
    print(f"{tool}: this will drive the valves:\n{plan}", file=sys.stderr, flush=True)
    if yes:
        return
    if ask is None:
        if not sys.stdin.isatty():
            raise Refused(f"{tool}: refusing to move anything without confirmation: pass "
                          f"--yes, or run it in a terminal and type yes")
        ask = input
    answer = ask("Type yes to go ahead: ").strip().lower()
    if answer != "yes":
        raise Refused(f"{tool}: not confirmed ({answer!r}); nothing moved")


def bounded(value: float, lo: float, hi: float, option: str, tool: str) -> float:
    """``value`` if inside ``[lo, hi]``, else :class:`Refused` naming the option."""
    if not (math.isfinite(value) and lo <= value <= hi):
        raise Refused(f"{tool}: {option} {value:g} is outside [{lo:g}, {hi:g}]")
    return value


def max_pressure_kpa(cfg: dict) -> float:
    """The highest pressure a bring-up tool may command: the controller's own limit,
    never above the actuator's rated 400 kPa."""
    return min(HARD_MAX_KPA, cfg["controller"]["u_max_kpa"])


class Driver:
    """Plays pressure commands through the hardware at the control rate."""

    def __init__(self, hw: Hardware, cfg: dict, max_kpa: float) -> None:
        self.hw = hw
        self.period_s = 1.0 / cfg["loop"]["rate_hz"]
        scale = cfg["hardware"]["sim"]["time_scale"] if hw.name == "sim" else 1.0
        self.wall_period_s = self.period_s / scale
        self.max_kpa = float(max_kpa)
        sup = cfg["supervisor"]
        self.angle_range = (sup["angle_min_deg"], sup["angle_max_deg"])
        self.p_out_range = (sup["pressure_min_kpa"], sup["pressure_max_kpa"])
        if hw.state.name == "INACTIVE":
            hw.activate()

    def _clip(self, kpa: float) -> float:
        return min(max(kpa, 0.0), self.max_kpa) if math.isfinite(kpa) else 0.0

    def run(self, commands_kpa: np.ndarray, check: bool = True) -> np.ndarray:
        """Per row ``[actuator_kpa, reservoir_kpa]`` one period: read, then write the row.

        Returns the readings ``(n + 1, 4)``: row k is read before command k is written,
        so row k + 1 shows the effect of k + 1 periods of commands (the last row is read
        after the last period)."""
        hw, n = self.hw, commands_kpa.shape[0]
        out = np.empty((n + 1, 4))
        ticks = hw.inner_ticks
        step = self.wall_period_s / ticks
        deadline = time.perf_counter()
        for k in range(n + 1):
            self._wait(deadline)
            out[k] = hw.read()
            if check:
                self._check(out[k])
            if k == n:
                break
            a, r = self._clip(commands_kpa[k, 0]), self._clip(commands_kpa[k, 1])
            hw.write(a, r, a == 0.0 and r == 0.0)  # both at 0: vent (flow valves open)
            hw.advance()
            for i in range(1, ticks):
                self._wait(deadline + i * step)
                hw.inner_tick()
                hw.advance()
            deadline += self.wall_period_s
        return out

    def hold(self, actuator_kpa: float, reservoir_kpa: float, seconds: float) -> np.ndarray:
        """Hold one command pair for ``seconds``; the readings as :meth:`run` returns them."""
        n = max(1, int(round(seconds / self.period_s)))
        return self.run(np.tile([actuator_kpa, reservoir_kpa], (n, 1)))

    @staticmethod
    def _wait(t: float) -> None:
        left = t - time.perf_counter()
        if left > 0.0:
            time.sleep(left)

    def _check(self, r: np.ndarray) -> None:
        lo, hi = self.angle_range
        if not lo <= r[R_ANGLE] <= hi:
            self.hw.safe_state()
            raise SafetyStop(f"bend angle {r[R_ANGLE]:.4g} deg outside the supervisor's "
                             f"[{lo:g}, {hi:g}] deg")
        lo, hi = self.p_out_range
        if math.isfinite(r[R_P_OUT]) and not lo <= r[R_P_OUT] <= hi:
            self.hw.safe_state()
            raise SafetyStop(f"reservoir pressure {r[R_P_OUT]:.4g} kPa outside the "
                             f"supervisor's [{lo:g}, {hi:g}] kPa")
