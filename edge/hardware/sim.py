"""Simulated hardware: the compiled bending actuator and dual-PAM reservoir.

Each ``read()`` returns the sensor values at the end of one more control period, during
which both plants ran with the commands last written (zero-order hold, like a DAC).
Simulated time advances ``period_s`` per read whatever the wall clock does; the loop paces
itself by ``time_scale`` (simulated seconds per wall second).

Where the physics runs: on hardware the plant moves between two samples and ``read()`` is
an ADC read. Here the loop calls ``advance()`` after each cycle (once the valves are
written and the cycle's compute time taken), which integrates the coming period then, in
the idle part of the period; ``read()`` integrates it itself when nobody did. The numbers
are the same either way (``tests/test_cycle_paths.py``); only where the ~3-6 us of
integration falls differs, and ``bench loop`` reports it apart (``plant_us``).

Valves: in regulator mode (the default) each output is a pressure set-point and the
plants' own PI loop (200 Hz, the model of a pressure regulator) follows it. An output in
flow-valve mode takes the valve voltage instead, and the edge's PI loop
(``edge/hardware/pressure_loop.py``, the code a board runs) closes it: the period is then
integrated in ``rate_multiple`` chunks, one after the write and one after each
``inner_tick()``, and the chamber pressures are read as sensors (noise included) by every
tick. A tick the loop skipped leaves the voltage held over its chunk, as on a board.

The profile's optional ``[sensors]`` section gives the simulated sensors a gain and
offsets (what ``prc-edge calibrate`` is to find); the plants never see them.

Faults for tests are injected through the configuration
(``hardware.sim.faults = ["KIND@START_S[+DURATION_S][:VALUE]", ...]``, simulated time):

============  ==================================================================
nan_angle     bend sensor reads NaN
angle_high    bend sensor reads VALUE deg (default 1000: out of range)
stuck_angle   bend sensor repeats the last value exactly
nan_pressure  reservoir pressure sensor reads NaN
delay         each read() blocks VALUE ms of wall time (default 20): overruns
stall         one read() blocks VALUE s of wall time (default 5): a stalled loop
angle_gain    the actuator's angle gain changes by VALUE % (default -15): drift
pressure_lag  the valve's orifice areas change by VALUE % (default -50): slower pressure
reservoir_leak  the reservoir's passive chamber loses VALUE % of its air (default -10)
============  ==================================================================

The drift kinds (``edge/plants/drift.py``) change the plant from START_S (from the period
after) until START_S + DURATION_S, when the parameter is restored.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from numba import njit

from prc_control.edge.hardware.base import (
    R_ANGLE,
    R_P_ACT,
    R_P_IN,
    R_P_OUT,
    Hardware,
    HardwareError,
    Lifecycle,
)
from prc_control.edge.plants import BendingActuator, DualPamReservoir, ProfileError, load_profile
from prc_control.edge.plants.actuator import (
    PN_PATM,
    SP_PABS,
    actuator_measure,
    actuator_step,
    actuator_substeps,
    pneu_command,
    pneu_pi,
    pneu_pressure_measured,
    pneu_valve_volts,
)
from prc_control.edge.plants.drift import ACTUATOR, DRIFT_KINDS, factor
from prc_control.edge.plants.reservoir import (
    reservoir_measure,
    reservoir_step,
    reservoir_substeps,
)
from prc_control.shared.seeds import plant_seeds

FAULT_KINDS = {"nan_angle": math.nan, "angle_high": 1000.0, "stuck_angle": math.nan,
               "nan_pressure": math.nan, "delay": 20.0, "stall": 5.0,
               **{k: d.default_pct for k, d in DRIFT_KINDS.items()}}


@dataclass(frozen=True)
class InjectedFault:
    kind: str
    start_s: float
    duration_s: float
    value: float

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.duration_s


def parse_fault(text: str, where: str = "hardware.sim.faults") -> InjectedFault:
    """Parse ``KIND@START_S[+DURATION_S][:VALUE]`` (simulated seconds)."""
    if not isinstance(text, str):
        raise HardwareError(f"{where}: {text!r} must be a string KIND@START_S[+DUR][:VALUE]")
    head, _, value_s = text.partition(":")
    kind, _, when = head.partition("@")
    if kind not in FAULT_KINDS:
        raise HardwareError(f"{where}: {text!r}: unknown fault kind {kind!r}; "
                            f"choose from {', '.join(FAULT_KINDS)}")
    start_s, _, dur_s = when.partition("+")
    try:
        start = float(start_s)
        duration = float(dur_s) if dur_s else math.inf
        value = float(value_s) if value_s else FAULT_KINDS[kind]
    except ValueError:
        raise HardwareError(f"{where}: {text!r}: expected KIND@START_S[+DURATION_S][:VALUE] "
                            f"with numbers") from None
    if kind == "stall" and not dur_s:
        duration = 1e-9  # a stall happens once
    if kind in DRIFT_KINDS and not -100.0 < value <= 1000.0:
        raise HardwareError(f"{where}: {text!r}: a drift of {value:g} % must be in (-100, 1000]")
    if not (start >= 0 and duration > 0):
        raise HardwareError(f"{where}: {text!r}: start must be >= 0 and duration > 0")
    return InjectedFault(kind, start, duration, value)


@njit(cache=True, nogil=True)
def sim_read(a_prm, a_st, a_rng, r_prm, r_st, r_rng, cmd, out) -> None:
    """Advance both plants one period with the held commands; write the readings."""
    out[R_ANGLE] = actuator_step(a_prm, a_st, a_rng, cmd[0])
    out[R_P_OUT] = reservoir_step(r_prm, r_st, r_rng, cmd[1])
    out[R_P_ACT] = a_st[SP_PABS] - a_prm[PN_PATM]
    out[R_P_IN] = r_st[SP_PABS] - r_prm[PN_PATM]


@njit(cache=True, nogil=True)
def sim_chunk(a_prm, a_st, a_rng, r_prm, r_st, r_rng, values, flow, first, n_sub) -> None:
    """One inner interval of ``n_sub`` sub-steps with the held output ``values``: volts for
    a flow valve (``flow[i] != 0``), a set-point for a regulator, whose plant PI runs at
    the period's ``first`` chunk."""
    if flow[0] != 0.0:
        pneu_valve_volts(a_prm, a_st, values[0])
    elif first:
        pneu_pi(a_prm, a_st, a_rng, pneu_command(a_prm, a_st, values[0]))
    actuator_substeps(a_prm, a_st, n_sub)
    if flow[1] != 0.0:
        pneu_valve_volts(r_prm, r_st, values[1])
    elif first:
        pneu_pi(r_prm, r_st, r_rng, pneu_command(r_prm, r_st, values[1]))
    reservoir_substeps(r_prm, r_st, n_sub)


@njit(cache=True, nogil=True)
def sim_pressures(a_prm, a_st, a_rng, r_prm, r_st, r_rng, out) -> None:
    """The two chamber pressure sensors now: ``[p_act_kpa, p_in_kpa]``, noise included."""
    out[0] = pneu_pressure_measured(a_prm, a_st, a_rng)
    out[1] = pneu_pressure_measured(r_prm, r_st, r_rng)


@njit(cache=True, nogil=True)
def sim_measure(a_prm, a_st, a_rng, r_prm, r_st, r_rng, out) -> None:
    """End of a period in flow-valve mode: every sensor, noise included."""
    out[R_ANGLE] = actuator_measure(a_prm, a_st, a_rng)
    out[R_P_OUT] = reservoir_measure(r_prm, r_st, r_rng)
    out[R_P_ACT] = pneu_pressure_measured(a_prm, a_st, a_rng)
    out[R_P_IN] = pneu_pressure_measured(r_prm, r_st, r_rng)


class SimHardware(Hardware):
    """The simulated actuator and reservoir behind the hardware interface."""

    name = "sim"

    def __init__(self, sim_cfg: dict, period_s: float, safe_kpa: float = 0.0) -> None:
        super().__init__(safe_kpa)
        self.period_s = float(period_s)
        self.time_scale = float(sim_cfg["time_scale"])
        self.seed = int(sim_cfg["seed"])
        self.profile_path = sim_cfg["profile"] or None
        self.faults = [parse_fault(f) for f in sim_cfg["faults"]]
        self.t_s = 0.0
        self.cycles = 0
        self._cmd = np.full(2, float(safe_kpa))
        self._stalled: set[int] = set()
        self.pressure_sensors = (True, True)
        self._chunk = 0          # flow path: chunks of the current period integrated
        self._pending = False    # flow path: a write whose chunk is not integrated yet
        self._drifted: set[int] = set()  # drift faults applied to the plant now
        self.coupling = float(sim_cfg.get("coupling", 0.0))
        self.body: tuple[SimHardware, ...] = ()  # the group's other plants (couple_body)

    def _configure(self) -> None:
        try:
            profile = load_profile(self.profile_path)
        except ProfileError as exc:
            raise HardwareError(f"hardware.sim.profile: {exc}") from None
        if abs(profile.timing.period_s - self.period_s) > 1e-12:
            raise HardwareError(f"hardware.sim.profile: plant period {profile.timing.period_s} s "
                                f"differs from the loop period {self.period_s} s "
                                f"(loop.rate_hz)")
        a_seed, r_seed = plant_seeds(self.seed)
        self.actuator = BendingActuator(profile, seed=a_seed)
        self.reservoir = DualPamReservoir(profile, seed=r_seed)
        self._a = self.actuator.kernel_args()
        self._r = self.reservoir.kernel_args()
        sn = profile.sensors
        self._sensor_errors = None if sn.identity else (
            sn.angle_gain, sn.angle_offset_deg, sn.reservoir_output_pressure_offset_kpa,
            sn.actuator_pressure_offset_kpa, sn.reservoir_input_pressure_offset_kpa)
        self._flow_path = self.stage.any_flow
        if self._flow_path:
            n = self.stage.multiple
            if profile.timing.substeps % n:
                raise HardwareError(f"hardware.sim.profile: its {profile.timing.substeps} "
                                    f"sub-steps per period cannot be split into "
                                    f"hardware.pressure_loop.rate_multiple = {n} inner "
                                    f"intervals (choose a divisor)")
            self._n_sub = profile.timing.substeps // n
            self._flow = np.array([1.0 if f else 0.0 for f in self.stage.flow])
            self._p2 = np.zeros(2)
        # Two reading buffers, swapped by read(): advance() fills the one read() hands out
        # next, so the readings of the current cycle stay untouched until then.
        self._next = np.full(4, math.nan)
        self._next_args = (*self._a, *self._r, self._cmd, self._next)  # sim_read into it
        self._spare_args = (*self._a, *self._r, self._cmd, self.readings)
        self._ahead = False
        self._last_angle = 0.0
        # Compile (or load from the cache) the plant kernels now, not in the first cycle.
        self._scratch = (*BendingActuator(profile, seed=0).kernel_args(),
                         *DualPamReservoir(profile, seed=0).kernel_args(), np.zeros(2),
                         np.zeros(4))
        self.prewarm()

    def reference_angle_deg(self) -> float:
        """The simulated protractor: the plant's noise-free angle, no sensor error."""
        return self.actuator.angle_deg

    def sensor_ids(self) -> dict[str, str]:
        where = self.profile_path or "built-in profile"
        return {key: f"sim {key} ({where})" for key in ("angle", "p_out", "p_act", "p_in")}

    def prewarm(self) -> None:
        """One plant period on scratch plants (caches and predictors warm, nothing real)."""
        if self._flow_path:
            plants, cmd, out = self._scratch[:6], self._scratch[6], self._scratch[7]
            sim_chunk(*plants, cmd, self._flow, True, self._n_sub)
            sim_pressures(*plants, self._p2)
            sim_measure(*plants, out)
        else:
            sim_read(*self._scratch)

    def _write(self, actuator: float, reservoir: float) -> None:
        self._cmd[0] = actuator
        self._cmd[1] = reservoir
        self._pending = True

    def advance(self) -> None:
        """Integrate the coming period (flow valves: the coming inner interval) now, with
        the commands just written (idempotent until the next read)."""
        if self.state not in (Lifecycle.INACTIVE, Lifecycle.ACTIVE):
            return
        if self._flow_path:
            if self._pending and self._chunk < self.stage.multiple:
                sim_chunk(*self._a, *self._r, self._cmd, self._flow, self._chunk == 0,
                          self._n_sub)
                self._chunk += 1
            self._pending = False
        elif not self._ahead:
            sim_read(*self._next_args)
            self._ahead = True

    def skip_tick(self) -> None:
        """A missed inner tick: its interval integrates with the voltages held."""
        if self._flow_path:
            self.advance()
            self._pending = True
            self.advance()

    def _read_pressures(self, out: np.ndarray) -> None:
        self.advance()  # the previous tick's interval, if the loop did not integrate it
        sim_pressures(*self._a, *self._r, out)
        if self._sensor_errors is not None:
            out[0] += self._sensor_errors[3]
            out[1] += self._sensor_errors[4]

    def _read(self, out: np.ndarray) -> None:
        if self._flow_path:
            self._read_flow(out)
        else:
            self._read_regulator(out)
        if self._sensor_errors is not None:
            g, o_angle, o_out, o_act, o_in = self._sensor_errors
            new = self.readings
            new[R_ANGLE] = g * new[R_ANGLE] + o_angle
            new[R_P_OUT] += o_out
            new[R_P_ACT] += o_act
            new[R_P_IN] += o_in
        if self.body:
            self.readings[R_ANGLE] += self.coupling * self._body_bend_deg()
        self.t_s += self.period_s
        self.cycles += 1
        if self.faults:
            new = self.readings
            new[R_ANGLE], new[R_P_OUT] = self._inject(new[R_ANGLE], new[R_P_OUT])
            self._last_angle = new[R_ANGLE]

    def _read_flow(self, out: np.ndarray) -> None:
        """Finish the period (the chunks no tick integrated hold the last values), then
        read every sensor at its end."""
        self.advance()
        while self._chunk < self.stage.multiple:
            sim_chunk(*self._a, *self._r, self._cmd, self._flow, self._chunk == 0,
                      self._n_sub)
            self._chunk += 1
        sim_measure(*self._a, *self._r, out)
        self._chunk = 0

    def _read_regulator(self, out: np.ndarray) -> None:
        # ``out`` is ``readings``: it becomes the spare, and the buffer advance() (or this
        # call) integrated into becomes ``readings``, which the base class returns.
        if not self._ahead:
            sim_read(*self._next_args)
        self._ahead = False
        self.readings, self._next = self._next, out
        self._next_args, self._spare_args = self._spare_args, self._next_args

    def _body_bend_deg(self) -> float:
        """The mean true bend of the body's other plants at the end of this period (each
        channel's plant integrated the period in the cycle's actuate phase)."""
        total = 0.0
        for other in self.body:
            total += other.actuator.angle_deg
        return total / len(self.body)

    def _drift(self, i: int, f: InjectedFault) -> None:
        """Apply (active) or undo (ended) drift fault ``i`` on the plant's parameters."""
        on = f.active(self.t_s)
        if on == (i in self._drifted):
            return
        kind = DRIFT_KINDS[f.kind]
        prm = self._a[0] if kind.plant == ACTUATOR else self._r[0]
        scale = factor(f.value) if on else 1.0 / factor(f.value)
        for j in kind.indices:
            prm[j] *= scale
        (self._drifted.add if on else self._drifted.discard)(i)

    def _inject(self, angle: float, p_out: float) -> tuple[float, float]:
        for i, f in enumerate(self.faults):
            if f.kind in DRIFT_KINDS:
                self._drift(i, f)
                continue
            if not f.active(self.t_s) and not (f.kind == "stall" and f.start_s <= self.t_s
                                               and i not in self._stalled):
                continue
            if f.kind == "nan_angle":
                angle = math.nan
            elif f.kind == "angle_high":
                angle = f.value
            elif f.kind == "stuck_angle":
                angle = self._last_angle
            elif f.kind == "nan_pressure":
                p_out = math.nan
            elif f.kind == "delay":
                time.sleep(f.value / 1000.0)
            elif f.kind == "stall" and i not in self._stalled:
                self._stalled.add(i)
                time.sleep(f.value)
        return angle, p_out

    @property
    def true_angle_deg(self) -> float:
        return self.actuator.angle_deg

    @property
    def commands_kpa(self) -> tuple[float, float]:
        """The commands the simulated valves currently hold (actuator, reservoir): kPa for
        a regulator, V for a flow valve."""
        return float(self._cmd[0]), float(self._cmd[1])


def couple_body(channels) -> None:
    """Give each simulated channel whose ``hardware.sim.coupling`` is not 0 the other
    simulated channels of its group: a shared body (``docs/channels.md``).

    The coupling is kinematic and quasi-static: a finger on a compliant palm, whose bend
    sensor reads against the palm the other fingers' bending tilts. ``channels`` are
    ``edge/runtime/channel.Channel`` objects (``hw``, ``group``)."""
    for ch in channels:
        if isinstance(ch.hw, SimHardware) and ch.hw.coupling:
            ch.hw.body = tuple(o.hw for o in channels if o is not ch and o.group == ch.group
                               and isinstance(o.hw, SimHardware))
