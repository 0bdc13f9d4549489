"""Simulated dual-PAM physical reservoir (paper Section 2.3), compiled.

The active PAM (A) is pressurised to ``P_in`` by the same valve + PI loop as the bending
actuator; through the inextensible fabric shield it squeezes the sealed passive PAM (B),
pre-charged to 100 kPa. Per sub-step ``h``:

* active chamber (volume ``V_a + V_line``): ISO 6358 valve flow (``pneu_substep``), then
  polytropic volume work ``P_a -> P_a* ((V_a,old + V_line) / (V_a + V_line))^a_vol``;
* shared enclosed volume: ``V_p = V_tot - V_a``;
* bladder-fabric friction as a play-operator PI on the differential pressure:
  ``V_a = V_min + c_a max(0, PI_r[P_a - P_p])``;
* passive chamber with a fixed air mass ``m``: ``P_p,abs = m R T / V_p``, adiabatic
  compression ``T -> T (V_p,old / V_p)^(gamma - 1)`` then thermal relaxation
  ``T -> T_amb + (T - T_amb) exp(-h / tau_th)`` (``tau_th = 0``: isothermal);
* the implicit ``P_a, P_p <-> V_a`` coupling is solved for ``V_a = G(V_a)`` by a few
  Newton-relaxed fixed-point iterations ``V <- V - (V - G(V)) / (1 - G'(V))``; ``G`` is
  non-increasing, so the root is unique; a bracket + false position
  guards against cycling at kinks.

Readout: measured passive pressure ``P_out`` [kPa gauge], sensor noise included.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from prc_control.edge.plants.actuator import (
    MAX_PLAYS,
    N_PN,
    N_SP,
    PN_AVOL,
    PN_NSUB,
    PN_PATM,
    SP_NONFINITE,
    SP_PABS,
    SP_STEPS,
    pack_pneumatics,
    play_update,
    pneu_command,
    pneu_pi,
    pneu_reset,
    pneu_substep,
    rng_normal,
    rng_seed,
)
from prc_control.edge.plants.profile import Profile, load_profile

# ---- prm: reservoir-specific parameters (after the shared pneumatic block) ----------------
PR_VTOT, PR_VMIN, PR_CA, PR_PRE_ABS, PR_NPLAY, PR_GAMMA, PR_THERM_E, PR_MR = (
    N_PN, N_PN + 1, N_PN + 2, N_PN + 3, N_PN + 4, N_PN + 5, N_PN + 6, N_PN + 7)
PR_TAMB, PR_NITER, PR_PNOISE, PR_VLINE = N_PN + 8, N_PN + 9, N_PN + 10, N_PN + 11
PR_R = N_PN + 12  # MAX_PLAYS thresholds [kPa]
PR_W = PR_R + MAX_PLAYS  # MAX_PLAYS weights [-]
N_PR = PR_W + MAX_PLAYS

# ---- st: reservoir-specific state ---------------------------------------------------------
SR_PP_ABS, SR_TEMP, SR_VA, SR_VP, SR_HYST, SR_MEAS, SR_RESID = (
    N_SP, N_SP + 1, N_SP + 2, N_SP + 3, N_SP + 4, N_SP + 5, N_SP + 6)
SR_F = N_SP + 7  # MAX_PLAYS play states [kPa]
N_SR = SR_F + MAX_PLAYS

_STREAM_RESERVOIR = 0x3C6E_F372_FE94_F82B


@njit(cache=True, nogil=True)
def _play_eval(prm: np.ndarray, st: np.ndarray, d: float, n: int) -> tuple[float, float]:
    """PI output for input ``d`` without committing, and the weight of the moving plays."""
    y = 0.0
    k_moving = 0.0
    for j in range(n):
        r = prm[PR_R + j]
        f = st[SR_F + j]
        w = prm[PR_W + j]
        if d - r > f:
            f = d - r
            k_moving += w
        elif d + r < f:
            f = d + r
            k_moving += w
        y += w * f
    return y, k_moving


@njit(cache=True, nogil=True)
def reservoir_reset(prm: np.ndarray, st: np.ndarray, rng: np.ndarray, seed: int) -> None:
    """Vent the active PAM, restore the pre-charged passive PAM, reseed the noise."""
    pneu_reset(prm, st)
    st[N_SP:] = 0.0
    st[SR_PP_ABS] = prm[PR_PRE_ABS]
    st[SR_TEMP] = prm[PR_TAMB]
    st[SR_VA] = prm[PR_VMIN]
    st[SR_VP] = prm[PR_VTOT] - prm[PR_VMIN]
    d0 = -(prm[PR_PRE_ABS] - prm[PN_PATM])  # P_a - P_p at rest
    for j in range(int(prm[PR_NPLAY])):  # relaxed at the upper edge, as after venting
        st[SR_F + j] = d0 + prm[PR_R + j]
    rng_seed(rng, seed, _STREAM_RESERVOIR)


@njit(cache=True, nogil=True)
def _solve_state(prm: np.ndarray, st: np.ndarray, pa_star: float, va0: float, t0: float,
                 vp0: float, va: float) -> tuple[float, float, float, float, float]:
    """Active/passive pressures at trial active volume ``va`` and the fixed-point map.

    Returns ``(pa_abs, pp_abs, t_k, g, g_prime)`` with ``g = V_min + c_a max(0, PI[d])``
    (not committed) and ``g_prime = dg/dva <= 0``.
    """
    vline = prm[PR_VLINE]
    a_vol = prm[PN_AVOL]
    g1 = prm[PR_GAMMA] - 1.0
    pa = pa_star * ((va0 + vline) / (va + vline)) ** a_vol  # polytropic volume work
    vp = prm[PR_VTOT] - va
    t_ad = t0 * (vp0 / vp) ** g1  # adiabatic compression of the sealed air
    t_k = prm[PR_TAMB] + (t_ad - prm[PR_TAMB]) * prm[PR_THERM_E]  # then heat exchange
    pp = prm[PR_MR] * t_k / vp
    y, k_moving = _play_eval(prm, st, pa - pp, int(prm[PR_NPLAY]))
    if y <= 0.0:
        return pa, pp, t_k, prm[PR_VMIN], 0.0
    n_eff = 1.0 + g1 * prm[PR_THERM_E] * t_ad / t_k  # -dln(P_p)/dln(V_p)
    dd_dva = -a_vol * pa / (va + vline) - n_eff * pp / vp  # d(P_a - P_p)/dV_a < 0
    return pa, pp, t_k, prm[PR_VMIN] + prm[PR_CA] * y, prm[PR_CA] * k_moving * dd_dva


@njit(cache=True, nogil=True)
def reservoir_substep(prm: np.ndarray, st: np.ndarray) -> None:
    """Advance active chamber, friction, shared volume and passive gas by one sub-step.

    The valve flow is explicit; the coupled unknowns (active volume, both pressures, gas
    temperature) are solved implicitly for the active volume ``V_a = G(V_a)`` with
    safeguarded Newton iterations (``G' <= 0``: the root is unique and bracketed).
    """
    va0 = st[SR_VA]
    pneu_substep(prm, st, va0 + prm[PR_VLINE])
    pa_star = st[SP_PABS]
    t0, vp0 = st[SR_TEMP], st[SR_VP]
    # Safeguarded Newton on h(V) = V - G(V) (h' >= 1): keep a bracket [lo, hi] with
    # h(lo) <= 0 <= h(hi). A Newton step that leaves it or returns to an evaluated end
    # (it can cycle at the kinks of the play operators and of max(0, .)) is replaced by
    # an Illinois false-position step.
    lo, hi = prm[PR_VMIN], 0.95 * prm[PR_VTOT]
    h_lo, h_hi = 1.0, -1.0  # sign-invalid sentinels: end not evaluated yet
    side = 0
    va = min(max(va0, lo), hi)
    for _ in range(int(prm[PR_NITER])):
        _, _, _, g, gp = _solve_state(prm, st, pa_star, va0, t0, vp0, va)
        h = va - g
        if abs(h) <= 1e-10:
            break
        if h < 0.0:
            lo, h_lo = va, h
            if side == -1 and h_hi > 0.0:
                h_hi *= 0.5
            side = -1
        else:
            hi, h_hi = va, h
            if side == 1 and h_lo < 0.0:
                h_lo *= 0.5
            side = 1
        v_new = va - h / (1.0 - gp)
        fresh_end = (v_new == lo and h_lo > 0.0) or (v_new == hi and h_hi < 0.0)
        if not (lo < v_new < hi or fresh_end):
            if h_lo < 0.0 < h_hi:
                v_new = lo - h_lo * (hi - lo) / (h_hi - h_lo)
            else:
                v_new = 0.5 * (lo + hi)
        va = v_new
    pa, pp, t_k, g, _ = _solve_state(prm, st, pa_star, va0, t0, vp0, va)
    y = play_update(prm, st, pa - pp, int(prm[PR_NPLAY]), PR_R, PR_W, SR_F, 1.0)
    st[SR_RESID] = max(st[SR_RESID], abs(g - va))  # running max since reset [mL]
    st[SR_HYST] = y
    st[SR_VA] = va
    st[SR_VP] = prm[PR_VTOT] - va
    st[SR_TEMP] = t_k
    st[SR_PP_ABS] = pp
    st[SP_PABS] = pa


@njit(cache=True, nogil=True)
def reservoir_step(prm: np.ndarray, st: np.ndarray, rng: np.ndarray,
                   p_in_cmd_kpa: float) -> float:
    """Advance one control period; return the MEASURED passive pressure P_out [kPa gauge].

    Parameters
    ----------
    prm, st, rng : numpy.ndarray
        Arrays from :meth:`DualPamReservoir.kernel_args` (float64, float64, uint64[1]).
    p_in_cmd_kpa : float
        Active-PAM pressure set-point ``P_in`` [kPa gauge], clipped to [0, 400];
        non-finite -> vent (counted).
    """
    cmd = pneu_command(prm, st, p_in_cmd_kpa)
    pneu_pi(prm, st, rng, cmd)
    reservoir_substeps(prm, st, int(prm[PN_NSUB]))
    return reservoir_measure(prm, st, rng)


@njit(cache=True, nogil=True)
def reservoir_substeps(prm: np.ndarray, st: np.ndarray, n_sub: int) -> None:
    """Advance the reservoir by ``n_sub`` sub-steps, the valve's spool target held."""
    for _ in range(n_sub):
        reservoir_substep(prm, st)


@njit(cache=True, nogil=True)
def reservoir_measure(prm: np.ndarray, st: np.ndarray, rng: np.ndarray) -> float:
    """End of one control period: count it, return the MEASURED P_out [kPa gauge]."""
    st[SP_STEPS] += 1.0
    meas = st[SR_PP_ABS] - prm[PN_PATM] + prm[PR_PNOISE] * rng_normal(rng, st)
    st[SR_MEAS] = meas
    return meas


@njit(cache=True, nogil=True)
def reservoir_run(prm: np.ndarray, st: np.ndarray, rng: np.ndarray, cmd_kpa: np.ndarray,
                  p_out_meas_kpa: np.ndarray, p_out_kpa: np.ndarray,
                  p_in_kpa: np.ndarray) -> None:
    """Step once per command; write measured/true P_out and the true active pressure."""
    patm = prm[PN_PATM]
    for i in range(cmd_kpa.shape[0]):
        p_out_meas_kpa[i] = reservoir_step(prm, st, rng, cmd_kpa[i])
        p_out_kpa[i] = st[SR_PP_ABS] - patm
        p_in_kpa[i] = st[SP_PABS] - patm


def reservoir_params(profile: Profile) -> np.ndarray:
    """Pack ``profile`` into the read-only float64 parameter array of the reservoir."""
    r = profile.reservoir
    pn = profile.pneumatics
    prm = np.zeros(N_PR)
    pack_pneumatics(profile, prm)
    h = profile.timing.period_s / profile.timing.substeps
    n = len(r.play_thresholds_kpa)
    pre_abs = pn.atmosphere_kpa + r.precharge_kpa
    prm[PR_VTOT] = r.total_volume_ml
    prm[PR_VMIN] = r.active_min_volume_ml
    prm[PR_CA] = r.active_compliance_ml_per_kpa
    prm[PR_PRE_ABS] = pre_abs
    prm[PR_NPLAY] = n
    prm[PR_GAMMA] = r.heat_capacity_ratio
    tau = r.thermal_time_constant_s
    prm[PR_THERM_E] = math.exp(-h / tau) if tau > 0.0 else 0.0
    prm[PR_TAMB] = pn.air_temperature_k
    prm[PR_MR] = pre_abs * (r.total_volume_ml - r.active_min_volume_ml) / pn.air_temperature_k
    prm[PR_NITER] = r.fixed_point_iterations
    prm[PR_PNOISE] = r.pressure_noise_std_kpa
    prm[PR_VLINE] = r.active_line_volume_ml
    prm[PR_R:PR_R + n] = r.play_thresholds_kpa
    prm[PR_W:PR_W + n] = r.play_weights
    return prm


class DualPamReservoir:
    """Dual-PAM physical reservoir; implements :class:`edge.plants.ReservoirPlant`.

    Parameters
    ----------
    profile : Profile, optional
        Plant profile; the packaged default profile when omitted.
    seed : int
        Non-negative seed of the pressure-sensor noise generator (per instance).
    """

    def __init__(self, profile: Profile | None = None, seed: int = 0) -> None:
        self.profile = profile if profile is not None else load_profile()
        self.period_s = self.profile.timing.period_s
        self._prm = reservoir_params(self.profile)
        self._st = np.zeros(N_SR)
        self._rng = np.zeros(1, dtype=np.uint64)
        self.reset(seed)

    def reset(self, seed: int) -> None:
        """Return to rest (active PAM vented, passive PAM at pre-charge) and reseed."""
        if int(seed) < 0:
            raise ValueError(f"seed must be >= 0, got {seed}")
        reservoir_reset(self._prm, self._st, self._rng, int(seed) & 0x7FFF_FFFF_FFFF_FFFF)

    def step(self, p_in_cmd_kpa: float) -> float:
        """Advance one period with an active-PAM set-point [kPa]; return measured P_out [kPa]."""
        return reservoir_step(self._prm, self._st, self._rng, float(p_in_cmd_kpa))

    def run(self, p_in_cmd_kpa: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Step through commands; return (measured P_out, true P_out, true P_in) [kPa]."""
        cmd = np.ascontiguousarray(p_in_cmd_kpa, dtype=np.float64)
        meas, pout, pin = np.empty_like(cmd), np.empty_like(cmd), np.empty_like(cmd)
        reservoir_run(self._prm, self._st, self._rng, cmd, meas, pout, pin)
        return meas, pout, pin

    def kernel_args(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(prm, st, rng)`` for ``reservoir_step(prm, st, rng, cmd)`` inside njit code."""
        return self._prm, self._st, self._rng

    @property
    def p_out_kpa(self) -> float:
        """Noise-free passive pressure after the last step [kPa gauge]."""
        return float(self._st[SR_PP_ABS] - self._prm[PN_PATM])

    @property
    def p_in_kpa(self) -> float:
        """Noise-free active-PAM pressure after the last step [kPa gauge]."""
        return float(self._st[SP_PABS] - self._prm[PN_PATM])

    @property
    def active_volume_ml(self) -> float:
        """Active bladder volume [mL] (the passive chamber has the rest of V_tot)."""
        return float(self._st[SR_VA])

    @property
    def passive_temperature_k(self) -> float:
        """Gas temperature in the sealed passive chamber [K]."""
        return float(self._st[SR_TEMP])

    @property
    def fixed_point_residual_ml(self) -> float:
        """Largest |G(V_a) - V_a| left by the fixed-point solve since the last reset [mL]."""
        return abs(float(self._st[SR_RESID]))

    @property
    def nonfinite_commands(self) -> int:
        """Number of non-finite commands received since the last reset (treated as vent)."""
        return int(self._st[SP_NONFINITE])
