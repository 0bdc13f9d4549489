"""Simulated pneumatic soft bending actuator (paper Section 2.1), compiled.

One :func:`actuator_step` call is one control period (5 ms by default) of the chain::

    pressure command [kPa] -> PI pressure loop (200 Hz, volts) -> proportional valve
    (5 ms spool lag, ISO 6358 orifice flow) -> chamber (energy balance)
    -> generalized play-operator Prandtl-Ishlinskii hysteresis -> saturating angle map
    -> first-order mechanical lag -> bending sensor (+ white noise)

The valve, chamber and PI helpers (``pneu_*``), the play operator and the per-instance
PRNG are shared with :mod:`edge.plants.reservoir`, whose active PAM uses the same
pressure loop. The equations and parameter sources are in ``README-plants.md``.

Array layout: ``prm`` is read-only float64, ``st`` mutable float64, ``rng`` a uint64
array of length 1 (the splitmix64 state). The pneumatic part of ``prm``/``st`` uses the
same indices in both plants. Nothing is allocated per step.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from prc_control.edge.control.pi import pi_volts
from prc_control.edge.plants.profile import Profile, load_profile

# ---- prm: pneumatic parameters (shared with the reservoir) ------------------------------
PN_H, PN_NSUB, PN_PERIOD, PN_PATM, PN_PSUP, PN_RT, PN_CRHO, PN_B = 0, 1, 2, 3, 4, 5, 6, 7
PN_SPOOL_A, PN_AIN, PN_AOUT, PN_AVOL, PN_KP, PN_KI, PN_VNEU, PN_VSPAN = (
    8, 9, 10, 11, 12, 13, 14, 15)
PN_VMIN, PN_VMAX, PN_PNOISE, PN_CMDMAX = 16, 17, 18, 19
N_PN = 20
MAX_PLAYS = 8

# ---- st: pneumatic state (shared) ---------------------------------------------------------
SP_PABS, SP_SPOOL, SP_SPOOL_CMD, SP_INTEG, SP_VALVE_V = 0, 1, 2, 3, 4
SP_NONFINITE, SP_GSPARE, SP_GHAS, SP_CMD, SP_STEPS = 5, 6, 7, 8, 9
N_SP = 10

# ---- actuator-specific prm / st -----------------------------------------------------------
PA_VOL, PA_NPLAY, PA_KNEE, PA_SCALE, PA_PSAT, PA_MECH_A, PA_ANOISE = (
    N_PN, N_PN + 1, N_PN + 2, N_PN + 3, N_PN + 4, N_PN + 5, N_PN + 6)
PA_R = N_PN + 7  # MAX_PLAYS thresholds [kPa]
PA_W = PA_R + MAX_PLAYS  # MAX_PLAYS weights [-]
N_PA = PA_W + MAX_PLAYS
SA_THETA, SA_THETA_STATIC, SA_HYST, SA_MEAS = N_SP, N_SP + 1, N_SP + 2, N_SP + 3
SA_F = N_SP + 4  # MAX_PLAYS play states [kPa]
N_SA = SA_F + MAX_PLAYS

_STREAM_ACTUATOR = 0x5A17_B3E1_0C0F_FEE1
_U64 = np.uint64


# ---- per-instance PRNG: splitmix64 + Box-Muller -------------------------------------------
@njit(cache=True, nogil=True)
def rng_seed(rng: np.ndarray, seed: int, stream: int) -> None:
    """Seed a splitmix64 state from a non-negative ``seed`` and a per-plant ``stream``."""
    rng[0] = _U64(seed) ^ _U64(stream)
    rng_next(rng)  # decorrelate neighbouring seeds


@njit(cache=True, nogil=True)
def rng_next(rng: np.ndarray) -> np.uint64:
    """Return the next 64-bit splitmix64 output and advance ``rng[0]``."""
    z = rng[0] + _U64(0x9E3779B97F4A7C15)
    rng[0] = z
    z = (z ^ (z >> _U64(30))) * _U64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> _U64(27))) * _U64(0x94D049BB133111EB)
    return z ^ (z >> _U64(31))


@njit(cache=True, nogil=True)
def rng_normal(rng: np.ndarray, st: np.ndarray) -> float:
    """Standard normal deviate (Box-Muller; the spare deviate is kept in ``st``)."""
    if st[SP_GHAS] != 0.0:
        st[SP_GHAS] = 0.0
        return st[SP_GSPARE]
    u1 = (float(rng_next(rng) >> _U64(11)) + 1.0) * (1.0 / 9007199254740992.0)  # (0, 1]
    u2 = float(rng_next(rng) >> _U64(11)) * (1.0 / 9007199254740992.0)  # [0, 1)
    rad = math.sqrt(-2.0 * math.log(u1))
    st[SP_GSPARE] = rad * math.sin(2.0 * math.pi * u2)
    st[SP_GHAS] = 1.0
    return rad * math.cos(2.0 * math.pi * u2)


# ---- valve, chamber, PI pressure loop -----------------------------------------------------
@njit(cache=True, nogil=True)
def iso6358_flow(c_rho0: float, b: float, p_up_kpa: float, p_down_kpa: float) -> float:
    """ISO 6358 mass flow [kg/s] of a fully open orifice (m = 0.5, T = T0), >= 0."""
    if p_up_kpa <= p_down_kpa:
        return 0.0
    r = p_down_kpa / p_up_kpa
    phi = 1.0
    if r > b:
        x = (r - b) / (1.0 - b)
        phi = math.sqrt(max(0.0, 1.0 - x * x))
    return c_rho0 * p_up_kpa * 1e3 * phi


@njit(cache=True, nogil=True)
def pneu_command(prm: np.ndarray, st: np.ndarray, cmd_kpa: float) -> float:
    """Sanitise a pressure command: non-finite -> 0 (vent, counted), clip to [0, max]."""
    if not math.isfinite(cmd_kpa):
        st[SP_NONFINITE] += 1.0
        cmd_kpa = 0.0
    cmd_kpa = min(max(cmd_kpa, 0.0), prm[PN_CMDMAX])
    st[SP_CMD] = cmd_kpa
    return cmd_kpa


@njit(cache=True, nogil=True)
def pneu_pi(prm: np.ndarray, st: np.ndarray, rng: np.ndarray, cmd_kpa: float) -> None:
    """One PI update per control period from the (noisy) pressure sensor; sets the valve.

    ``u = V_neutral + Kp e + Ki int(e) dt`` in volts, clipped to the valve range, with
    conditional integration (anti-windup). The spool target is ``(u - V_neutral) / span``.
    """
    meas_kpa = st[SP_PABS] - prm[PN_PATM] + prm[PN_PNOISE] * rng_normal(rng, st)
    u_v, st[SP_INTEG] = pi_volts(cmd_kpa - meas_kpa, st[SP_INTEG], prm[PN_KP], prm[PN_KI],
                                 prm[PN_PERIOD], prm[PN_VNEU], prm[PN_VMIN], prm[PN_VMAX])
    st[SP_VALVE_V] = u_v
    st[SP_SPOOL_CMD] = min(max((u_v - prm[PN_VNEU]) / prm[PN_VSPAN], -1.0), 1.0)


@njit(cache=True, nogil=True)
def pneu_valve_volts(prm: np.ndarray, st: np.ndarray, valve_v: float) -> None:
    """Drive the valve with a voltage from outside (a flow valve under the edge's own PI
    loop, instead of ``pneu_pi``): clipped to the valve range; non-finite -> the lowest
    voltage (spool open to exhaust), counted."""
    if not math.isfinite(valve_v):
        st[SP_NONFINITE] += 1.0
        valve_v = prm[PN_VMIN]
    u_v = min(max(valve_v, prm[PN_VMIN]), prm[PN_VMAX])
    st[SP_VALVE_V] = u_v
    st[SP_SPOOL_CMD] = min(max((u_v - prm[PN_VNEU]) / prm[PN_VSPAN], -1.0), 1.0)


@njit(cache=True, nogil=True)
def pneu_pressure_measured(prm: np.ndarray, st: np.ndarray, rng: np.ndarray) -> float:
    """The chamber's pressure sensor [kPa gauge]: true pressure plus its noise."""
    return st[SP_PABS] - prm[PN_PATM] + prm[PN_PNOISE] * rng_normal(rng, st)


@njit(cache=True, nogil=True)
def pneu_substep(prm: np.ndarray, st: np.ndarray, vol_ml: float) -> None:
    """Advance spool and chamber pressure (valve flow only) by one sub-step ``h``.

    ``dP = (R T / V)(a_in mdot_in - a_out mdot_out) h`` at chamber volume ``vol_ml``;
    clipped so the pressure never crosses the upstream pressure (supply or atmosphere).
    Volume work (``-a_vol P dV / V``) is left to the caller (the reservoir solves it
    implicitly together with its mechanics; the actuator chamber volume is constant).
    """
    st[SP_SPOOL] += prm[PN_SPOOL_A] * (st[SP_SPOOL_CMD] - st[SP_SPOOL])
    s = st[SP_SPOOL]
    p = st[SP_PABS]
    k = prm[PN_RT] / (vol_ml * 1e-6) * prm[PN_H] * 1e-3  # kPa per kg
    if s > 0.0:
        dp = k * prm[PN_AIN] * s * iso6358_flow(prm[PN_CRHO], prm[PN_B], prm[PN_PSUP], p)
        st[SP_PABS] = min(p + dp, max(p, prm[PN_PSUP]))
    elif s < 0.0:
        dp = k * prm[PN_AOUT] * (-s) * iso6358_flow(prm[PN_CRHO], prm[PN_B], p, prm[PN_PATM])
        st[SP_PABS] = max(p - dp, min(p, prm[PN_PATM]))


@njit(cache=True, nogil=True)
def pneu_reset(prm: np.ndarray, st: np.ndarray) -> None:
    """Vented chamber, centred spool, empty integrator, zeroed counters."""
    st[:N_SP] = 0.0
    st[SP_PABS] = prm[PN_PATM]
    st[SP_VALVE_V] = prm[PN_VNEU]


# ---- hysteresis --------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def play_update(prm: np.ndarray, st: np.ndarray, x: float, n: int, r0: int, w0: int,
                f0: int, scale: float) -> float:
    """Update ``n`` play operators (thresholds ``r * scale``) with input ``x``; return PI sum.

    ``F_j = max(x - s r_j, min(x + s r_j, F_j))``, output ``sum_j w_j F_j`` (same unit as x).
    """
    y = 0.0
    for j in range(n):
        r = prm[r0 + j] * scale
        f = max(x - r, min(x + r, st[f0 + j]))
        st[f0 + j] = f
        y += prm[w0 + j] * f
    return y


# ---- the actuator kernel ------------------------------------------------------------------
@njit(cache=True, nogil=True)
def actuator_reset(prm: np.ndarray, st: np.ndarray, rng: np.ndarray, seed: int) -> None:
    """Vent, straighten, relax the play operators and reseed the noise generator."""
    pneu_reset(prm, st)
    st[N_SP:] = 0.0
    if prm[PA_KNEE] <= 0.0:  # constant thresholds: relaxed at the upper edge, F = r
        for j in range(int(prm[PA_NPLAY])):
            st[SA_F + j] = prm[PA_R + j]
    rng_seed(rng, seed, _STREAM_ACTUATOR)


@njit(cache=True, nogil=True)
def actuator_step(prm: np.ndarray, st: np.ndarray, rng: np.ndarray,
                  pressure_cmd_kpa: float) -> float:
    """Advance one control period; return the MEASURED bend angle [deg] (noise included).

    Parameters
    ----------
    prm, st, rng : numpy.ndarray
        Arrays from :meth:`BendingActuator.kernel_args` (float64, float64, uint64[1]).
    pressure_cmd_kpa : float
        Gauge pressure set-point [kPa], clipped to [0, 400]; non-finite -> vent (counted).
    """
    cmd = pneu_command(prm, st, pressure_cmd_kpa)
    pneu_pi(prm, st, rng, cmd)
    actuator_substeps(prm, st, int(prm[PN_NSUB]))
    return actuator_measure(prm, st, rng)


@njit(cache=True, nogil=True)
def actuator_substeps(prm: np.ndarray, st: np.ndarray, n_sub: int) -> None:
    """Advance valve, chamber, hysteresis and mechanics by ``n_sub`` sub-steps, the valve's
    spool target held (set by ``pneu_pi`` or ``pneu_valve_volts``)."""
    n = int(prm[PA_NPLAY])
    knee = prm[PA_KNEE]
    for _ in range(n_sub):
        pneu_substep(prm, st, prm[PA_VOL])
        x = st[SP_PABS] - prm[PN_PATM]
        scale = 1.0 if knee <= 0.0 else min(1.0, max(x, 0.0) / knee)
        y = play_update(prm, st, x, n, PA_R, PA_W, SA_F, scale)
        st[SA_HYST] = y
        st[SA_THETA_STATIC] = prm[PA_SCALE] * math.tanh(y / prm[PA_PSAT])
        st[SA_THETA] += prm[PA_MECH_A] * (st[SA_THETA_STATIC] - st[SA_THETA])


@njit(cache=True, nogil=True)
def actuator_measure(prm: np.ndarray, st: np.ndarray, rng: np.ndarray) -> float:
    """End of one control period: count it, return the MEASURED bend angle [deg]."""
    st[SP_STEPS] += 1.0
    meas = st[SA_THETA] + prm[PA_ANOISE] * rng_normal(rng, st)
    st[SA_MEAS] = meas
    return meas


@njit(cache=True, nogil=True)
def actuator_run(prm: np.ndarray, st: np.ndarray, rng: np.ndarray, cmd_kpa: np.ndarray,
                 meas_deg: np.ndarray, angle_deg: np.ndarray, pressure_kpa: np.ndarray) -> None:
    """Step once per element of ``cmd_kpa``; write measured/true angle and chamber pressure."""
    for i in range(cmd_kpa.shape[0]):
        meas_deg[i] = actuator_step(prm, st, rng, cmd_kpa[i])
        angle_deg[i] = st[SA_THETA]
        pressure_kpa[i] = st[SP_PABS] - prm[PN_PATM]


# ---- parameter packing --------------------------------------------------------------------
def pack_pneumatics(profile: Profile, out: np.ndarray) -> None:
    """Write the shared pneumatic parameters of ``profile`` into ``out[:N_PN]``."""
    t, pn = profile.timing, profile.pneumatics
    h = t.period_s / t.substeps
    out[PN_H] = h
    out[PN_NSUB] = t.substeps
    out[PN_PERIOD] = t.period_s
    out[PN_PATM] = pn.atmosphere_kpa
    out[PN_PSUP] = pn.atmosphere_kpa + pn.supply_kpa
    out[PN_RT] = pn.gas_constant_j_per_kg_k * pn.air_temperature_k
    out[PN_CRHO] = pn.sonic_conductance_m3_per_s_pa * pn.reference_density_kg_per_m3
    out[PN_B] = pn.critical_pressure_ratio
    out[PN_SPOOL_A] = 1.0 - math.exp(-h / pn.spool_time_constant_s)
    out[PN_AIN] = pn.alpha_in
    out[PN_AOUT] = pn.alpha_out
    out[PN_AVOL] = pn.alpha_volume
    out[PN_KP] = pn.pi_kp_v_per_kpa
    out[PN_KI] = pn.pi_ki_v_per_kpa_s
    out[PN_VNEU] = pn.valve_neutral_v
    out[PN_VSPAN] = pn.valve_span_v
    out[PN_VMIN] = pn.valve_min_v
    out[PN_VMAX] = pn.valve_max_v
    out[PN_PNOISE] = pn.pressure_noise_std_kpa
    out[PN_CMDMAX] = pn.command_max_kpa


def actuator_params(profile: Profile) -> np.ndarray:
    """Pack ``profile`` into the read-only float64 parameter array of the actuator."""
    a = profile.actuator
    prm = np.zeros(N_PA)
    pack_pneumatics(profile, prm)
    h = profile.timing.period_s / profile.timing.substeps
    n = len(a.play_thresholds_kpa)
    prm[PA_VOL] = a.chamber_volume_ml
    prm[PA_NPLAY] = n
    prm[PA_KNEE] = a.friction_knee_kpa
    prm[PA_SCALE] = a.angle_at_reference_deg / math.tanh(
        a.reference_pressure_kpa / a.saturation_pressure_kpa)
    prm[PA_PSAT] = a.saturation_pressure_kpa
    prm[PA_MECH_A] = 1.0 - math.exp(-h / a.mechanical_time_constant_s)
    prm[PA_ANOISE] = a.angle_noise_std_deg
    prm[PA_R:PA_R + n] = a.play_thresholds_kpa
    prm[PA_W:PA_W + n] = a.play_weights
    return prm


class BendingActuator:
    """Pneumatic soft bending actuator; implements :class:`edge.plants.ActuatorPlant`.

    Parameters
    ----------
    profile : Profile, optional
        Plant profile; the packaged default profile when omitted.
    seed : int
        Non-negative seed of the sensor-noise generator (per instance).
    """

    def __init__(self, profile: Profile | None = None, seed: int = 0) -> None:
        self.profile = profile if profile is not None else load_profile()
        self.period_s = self.profile.timing.period_s
        self._prm = actuator_params(self.profile)
        self._st = np.zeros(N_SA)
        self._rng = np.zeros(1, dtype=np.uint64)
        self.reset(seed)

    def reset(self, seed: int) -> None:
        """Return to the vented, straight rest state and reseed the sensor noise."""
        if int(seed) < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        actuator_reset(self._prm, self._st, self._rng, int(seed) & 0x7FFF_FFFF_FFFF_FFFF)

    def step(self, pressure_cmd_kpa: float) -> float:
        """Advance one period with a gauge pressure command [kPa]; return measured angle [deg]."""
        return actuator_step(self._prm, self._st, self._rng, float(pressure_cmd_kpa))

    def run(self, pressure_cmd_kpa: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Step through a command sequence; return (measured deg, true deg, pressure kPa)."""
        cmd = np.ascontiguousarray(pressure_cmd_kpa, dtype=np.float64)
        meas, ang, pres = np.empty_like(cmd), np.empty_like(cmd), np.empty_like(cmd)
        actuator_run(self._prm, self._st, self._rng, cmd, meas, ang, pres)
        return meas, ang, pres

    def kernel_args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(prm, st, rng)`` for ``actuator_step(prm, st, rng, cmd)`` inside njit code."""
        return self._prm, self._st, self._rng

    @property
    def angle_deg(self) -> float:
        """Noise-free bend angle after the last step [deg]."""
        return float(self._st[SA_THETA])

    @property
    def pressure_kpa(self) -> float:
        """Noise-free chamber gauge pressure after the last step [kPa]."""
        return float(self._st[SP_PABS] - self._prm[PN_PATM])

    @property
    def valve_v(self) -> float:
        """Valve command voltage of the last PI update [V]."""
        return float(self._st[SP_VALVE_V])

    @property
    def nonfinite_commands(self) -> int:
        """Number of non-finite commands received since the last reset (treated as vent)."""
        return int(self._st[SP_NONFINITE])
