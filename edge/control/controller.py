"""Controller configuration and a thin Python wrapper.

``ControllerConfig`` holds the paper's hyperparameters with units; ``arena.allocate_arena``
turns it into the explicit state that ``kernel.controller_step`` works on; ``Controller``
keeps that state and offers ``step()`` for a loop that runs one period at a time (the edge
process) and read-outs for telemetry.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from prc_control.edge.control import arena as A
from prc_control.edge.control import kernel as K

# The state in memory is arena.py's; its functions are still importable from here.
from prc_control.edge.control.arena import allocate as allocate
from prc_control.edge.control.arena import allocate_arena as allocate_arena
from prc_control.edge.control.arena import pack_cfg as pack_cfg
from prc_control.edge.control.arena import readout_shape as readout_shape
from prc_control.edge.control.ftf_state import COUNTER_NAMES as FTF_COUNTER_NAMES
from prc_control.edge.control.rls import COUNTER_NAMES, rls_flush, rls_trace
from prc_control.shared import methods as M

METHODS = K.METHOD_NAMES
TRACE_POLICIES = K.TRACE_POLICIES


def _param(default, lo=None, hi=None, *, choices=None, doc: str = "", config: bool = True,
           in_code: tuple[float, float] | None = None):
    """One controller parameter: its default, the range a configuration file may set
    (``lo``..``hi`` or ``choices``) and its meaning. ``config=False``: not a key of the
    edge's configuration (derived from another section, or fixed by the numerics).
    ``in_code``: the wider range a program may set (the studies' unsaturated loop)."""
    return field(default=default, metadata={"lo": lo, "hi": hi, "choices": choices,
                                            "doc": doc, "config": config,
                                            "in_code": in_code})


def _field_problem(f, value) -> str:
    """Why ``value`` is not in the range or choices that the field ``f`` declares ("" when
    it is, or when the field declares neither)."""
    lo, hi = f.metadata["in_code"] or (f.metadata["lo"], f.metadata["hi"])
    choices = f.metadata["choices"]
    if choices is not None:
        return "" if value in choices else (f"{f.name}={value!r}: must be one of "
                                            f"{', '.join(choices)}")
    if lo is None and hi is None:
        return ""
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        return f"{f.name}={value!r}: must be a number"
    if lo <= value <= hi:
        return ""
    return f"{f.name}={value!r}: must be in [{lo:g}, {hi:g}]"


@dataclass(frozen=True)
class ControllerConfig:
    """Hyperparameters of the online-learning controller: the one definition of each.

    The edge's ``[controller]`` configuration section is derived from these fields (the
    same names, defaults and documented ranges; ``edge/runtime/config.py``). Defaults are
    the paper's experiment settings (Section 5) except the method. Units are those of the
    actuator: angles in deg, pressures in kPa.
    """

    method: str = _param(M.DEFAULT, choices=M.NAMES, doc="controller method")
    lookahead: int = _param(50, 1, 1000, doc="delta, steps of future reference in the regressor")
    taps: int = _param(5, 1, 1000, doc="n_u, filtered reservoir pressures in the PRC state")
    esn_size: int = _param(50, 1, 5000, doc="N, ESN units (esn, esn2)")
    esn_leak: float = _param(0.8, 1e-9, 1.0, doc="gamma, leak rate")
    esn_spectral_radius: float = _param(0.8, 1e-9, 9.99, doc="spectral radius of W_r")
    esn_input_scaling: float = _param(0.02, -1e6, 1e6, doc="w_in scale, per deg of reference")
    esn_seed: int = _param(0, 0, 2 ** 31 - 1,
                           doc="ESN weights from RandomState(1234567 * (seed + 1))")
    kp: float = _param(1e-2, 0.0, 1e6, doc="K_P, kPa/deg")
    kd: float = _param(1e-4, 0.0, 1e6, doc="K_D, kPa s/deg")
    period_s: float = _param(5e-3, 1e-5, 1.0,
                             doc="tau, control period (the edge: 1 / loop.rate_hz)",
                             config=False)
    u_min_kpa: float = _param(0.0, -1e4, 1e4, doc="f_sat lower bound",
                              in_code=(-math.inf, math.inf))
    u_max_kpa: float = _param(400.0, -1e4, 1e4, doc="f_sat upper bound",
                              in_code=(-math.inf, math.inf))
    forgetting: float = _param(1.0 - 1e-6, 1e-9, 1.0, doc="lambda, RLS forgetting factor")
    alpha: float = _param(1.0, 1e-12, 1e12, doc="P_0 = I / alpha")
    den_min: float = _param(1e-12, 0.0, 1.0, doc="smallest accepted RLS denominator", config=False)
    trace_max: float = _param(1e6, 1e-12, math.inf, doc="bound on trace(P); inf disables")
    trace_policy: str = _param("rescale", choices=tuple(TRACE_POLICIES),
                               doc="when trace(P) exceeds trace_max")
    eps: float = _param(0.01, 1e-9, 1.0, doc="PRC pressure low-pass coefficient")
    k_in_kpa_per_deg: float = _param(7.0, -1e4, 1e4,
                                     doc="K_in, reservoir drive P_in = K_in * y^d_{k+delta}")
    p_in_min_kpa: float = _param(0.0, -1e4, 1e4, doc="reservoir drive lower bound", config=False)
    p_in_max_kpa: float = _param(400.0, -1e4, 1e4, doc="reservoir drive upper bound", config=False)
    learning: bool = _param(True, doc="False freezes the readout (no RLS updates)",
                            config=False)
    guard: str = _param("hold", choices=K.GUARD_NAMES,
                        doc="guarded start: hold (slew, and u_ff held while the output is "
                            "further than guard_band_deg past the reference and u_ff would "
                            "push it further; the band widens as the slew bound), slew "
                            "(u_ff's rate bounded, the bound widening with the readout's "
                            "age), error (u_ff gated on the readout's relative a-priori "
                            "error), info (gated on trace(P)/trace(P_0)), off (the paper)")
    guard_window_s: float = _param(0.25, 1e-4, 1e4,
                                   doc="guard: time constant of the error averages (error); "
                                       "age at which the slew bound starts to widen (slew)")
    guard_open: float = _param(0.05, 0.0, 1e6,
                               doc="ratio at or below which all of u_ff acts")
    guard_shut: float = _param(0.25, 1e-9, 1e6,
                               doc="ratio at or above which none of u_ff acts")
    guard_slew_kpa_per_s: float = _param(5000.0, 1e-9, 1e9,
                                         doc="guard slew: largest rate of change of u_ff "
                                             "while the readout is younger than the window")
    drift: str = _param("reset", choices=K.DRIFT_NAMES,
                        doc="response to a plant change, detected when the fast average of "
                            "the readout's squared a-priori error exceeds drift_ratio times "
                            "the slow one: reset (drift_p_add * I added to P once per "
                            "detection; readout ftf restarts from P = drift_p_add * I), "
                            "forget (lambda = drift_forgetting while detected), "
                            "off (the paper)")
    drift_fast_s: float = _param(1.0, 1e-4, 1e4, doc="drift: time constant of the fast average")
    drift_slow_s: float = _param(30.0, 1e-4, 1e5, doc="drift: time constant of the slow average")
    drift_ratio: float = _param(4.0, 1.0, 1e6, doc="drift: fast / slow ratio that detects")
    drift_forgetting: float = _param(0.999, 1e-9, 1.0,
                                     doc="drift forget: lambda while a change is detected")
    drift_hold_s: float = _param(5.0, 0.0, 1e4,
                                 doc="drift: how long a detection holds after its last sign")
    drift_p_add: float = _param(1e-5, 0.0, 1e6, doc="drift reset: c of P += c I on a detection")
    drift_track_ratio: float = _param(1.2, 0.0, 1e6,
                                      doc="drift: also detected when the fast average of "
                                          "the squared tracking error exceeds this times "
                                          "its slow one (0: the readout's error only)")
    drift_track_fast_s: float = _param(5.0, 1e-4, 1e4,
                                       doc="drift: time constant of the tracking error's "
                                           "fast average (two stages of half of it)")
    drift_track_start_s: float = _param(15.0, 0.0, 1e5,
                                        doc="drift: when the tracking error's slow average "
                                            "starts (after the start's transient)")
    guard_band_deg: float = _param(1.0, 0.0, 1e6,
                                   doc="guard hold: how far the output may be past the "
                                       "reference before u_ff may no longer push it "
                                       "further, while the readout is younger than the "
                                       "window (widening as the slew bound)")
    readout: str = _param("rls", choices=M.READOUT_NAMES,
                          doc="learning rule of the feed-forward: rls (the paper's, O(d^2) "
                              "per step) or ftf (the same least squares in O(d) for the "
                              "delay-line features of prc and linear; no guard info, no "
                              "drift forget, forgetting < 1)")
    prewindow: bool = _param(False, doc="rls on delay-line features (prc, linear): a tap "
                                        "whose sample is from before the readout's first "
                                        "update is zero, the least squares that ftf learns "
                                        "(the studies' comparison; off: the paper's)",
                             config=False)

    def __post_init__(self) -> None:
        errors = self.problems()
        if errors:
            raise ValueError("invalid controller configuration: " + "; ".join(errors))

    def problems(self) -> list[str]:
        """Return one message per invalid field (empty when valid): each field against
        the range or choices it declares (``_param``), then what relates two fields."""
        out = [msg for f in fields(self) if (msg := _field_problem(f, getattr(self, f.name)))]
        if out:
            return out  # how fields relate is checked once each is valid
        if not self.u_min_kpa < self.u_max_kpa:
            out.append(f"u_min_kpa={self.u_min_kpa}, u_max_kpa={self.u_max_kpa}: need "
                       f"u_min_kpa < u_max_kpa")
        if not self.p_in_min_kpa < self.p_in_max_kpa:
            out.append("p_in_min_kpa must be < p_in_max_kpa")
        if not self.guard_open < self.guard_shut:
            out.append(f"guard_open={self.guard_open}, guard_shut={self.guard_shut}: need "
                       f"guard_open < guard_shut")
        return out + self._readout_problems()

    def _readout_problems(self) -> list[str]:
        """What the readout does not admit: the method, and the guard and drift responses
        that need what it does not offer (``shared.methods.Readout``)."""
        if self.readout not in M.READOUT_NAMES:
            return []  # the field's own check says so
        r = M.get_readout(self.readout)
        out: list[str] = []
        if self.method in METHODS and self.readout not in M.get(self.method).readouts:
            out.append(f"readout={self.readout!r}: method {self.method!r} admits "
                       f"{', '.join(M.get(self.method).readouts)}")
        if self.guard == "info" and not r.uncertainty:
            out.append(f"guard='info' needs trace(P), which readout={self.readout!r} does "
                       f"not have: choose hold, slew, error or off")
        if self.drift == "forget" and not r.variable_forgetting:
            out.append(f"drift='forget' changes lambda, which readout={self.readout!r} "
                       f"needs constant: choose reset or off")
        if r.constant_forgetting_below_one and not self.forgetting < 1.0:
            out.append(f"forgetting={self.forgetting}: readout={self.readout!r} needs "
                       f"lambda < 1 (its stability theory)")
        delay_lines = "ftf" in M.get(self.method).readouts  # the features ftf admits
        if self.prewindow and (self.readout != "rls" or not delay_lines):
            out.append(f"prewindow=True: for readout 'rls' on the delay lines of prc or "
                       f"linear (ftf is prewindowed by construction), not method="
                       f"{self.method!r} readout={self.readout!r}")
        if self.drift == "reset" and not r.uncertainty and not self.drift_p_add > 0.0:
            out.append(f"drift_p_add={self.drift_p_add}: readout={self.readout!r} restarts "
                       f"from P = drift_p_add I on a detection: must be > 0")
        return out

    @property
    def method_code(self) -> int:
        return METHODS.index(self.method)

    @property
    def state_size(self) -> int:
        """r: size of the reservoir part of the regressor (0 for linear and pd)."""
        m = M.get(self.method)
        if m.esn_count:
            return self.esn_size
        return self.taps if m.physical else 0

    def replace(self, **changes) -> ControllerConfig:
        """Return a copy with some fields changed (validated)."""
        values = asdict(self)
        unknown = set(changes) - {f.name for f in fields(self)}
        if unknown:
            raise ValueError(f"unknown controller field(s): {', '.join(sorted(unknown))}")
        values.update(changes)
        return ControllerConfig(**values)


class Controller:
    """One controller instance stepped once per period.

    Examples
    --------
    >>> c = Controller(ControllerConfig(method="linear", lookahead=5))
    >>> ref = np.zeros(6)
    >>> u_kpa = c.step(ref, y_meas_deg=0.0)
    """

    def __init__(self, config: ControllerConfig, w_r_t: np.ndarray | None = None,
                 w_in: np.ndarray | None = None) -> None:
        self.config = config
        self.arena, self.ints, self.arrays = allocate_arena(config, w_r_t, w_in)
        self._fst = self.arrays["fst"]
        self._cnt = self.arrays["cnt"]

    def step(self, ref_window: np.ndarray, y_meas_deg: float,
             p_out_kpa: float = math.nan) -> float:
        """One period; return the saturated command ``ubar_k`` in kPa.

        ``ref_window`` is ``[y^d_k, ..., y^d_{k+delta}]`` (float64, length delta + 1).
        """
        return K.arena_step(self.arena, self.ints, ref_window, y_meas_deg, p_out_kpa)

    def set_gains(self, **gains: float) -> None:
        """Change ``kp`` and/or ``kd`` in place (validated first; nothing changes on an
        error): the incremental law makes it bumpless, and what was learned stays."""
        unknown = set(gains) - {"kp", "kd"}
        if unknown:
            raise ValueError(f"set_gains: {', '.join(sorted(unknown))}: not a gain "
                             f"(kp, kd)")
        config = self.config.replace(**gains)
        self.arrays["cfg"][:] = pack_cfg(config)
        self.config = config

    def take_over(self, old: Controller) -> None:
        """Start from where the running ``old`` is (bumpless): ubar_{k-1} and e~_{k-1}
        carry over, and this readout's first feed-forward value counts as already
        applied, so only its changes act. Call it before this controller's first step."""
        self._fst[K.S_UBAR] = old.command_kpa
        self._fst[K.S_EPREV] = old._fst[K.S_EPREV]
        self._fst[K.S_K] = 0.0
        self._fst[K.S_PRIME] = 1.0

    def section(self) -> dict:
        """Its configuration as the edge's ``[controller]`` section (the fields a
        configuration file sets; the period is the loop's)."""
        return {f.name: getattr(self.config, f.name) for f in fields(self.config)
                if f.metadata["config"]}

    @property
    def steps(self) -> int:
        return int(self._fst[K.S_K])

    @property
    def u_ff_kpa(self) -> float:
        return float(self._fst[K.S_UFF])

    @property
    def u_fb_kpa(self) -> float:
        return float(self._fst[K.S_UFB])

    @property
    def command_kpa(self) -> float:
        return float(self._fst[K.S_UBAR])

    @property
    def guard_gate(self) -> float:
        """The share of the readout's feed-forward that acts (1 with the guard off)."""
        return 1.0 if self.config.guard == "off" else float(self._fst[K.S_GATE])

    @property
    def drift_detections(self) -> int:
        """Plant changes detected so far (``ControllerConfig.drift``; 0 with it off)."""
        return int(self._cnt[K.CNT_DRIFT])

    def rearm_drift(self) -> None:
        """Re-arm the drift detector for a new run (the edge calls it on every ``start``).

        A run starts from a vented plant, and its first seconds track far worse than the
        steady state; a detector carried over from the last run, or from a warm start,
        would take that for a plant change. Its averages start again as plain means, and
        nothing is detected before they have seen the start out (``drift_track_start_s``)
        and ``drift_slow_s`` of the run, as for a fresh controller. What was learned is
        untouched."""
        for slot in (K.S_DSEEN, K.S_DHOLD, K.S_DTSEEN, K.S_DTSSEEN, K.S_DTHOLD):
            self._fst[slot] = 0.0

    @property
    def reservoir_command_kpa(self) -> float:
        """``P_in`` for the physical reservoir's valve (``prc`` only)."""
        return float(self._fst[K.S_PIN])

    @property
    def regressor_size(self) -> int:
        """``d = r + delta``: values in the regressor (the RLS arrays may be padded beyond)."""
        return self.config.state_size + self.config.lookahead

    @property
    def weights(self) -> np.ndarray:
        """Readout weights ``w`` (a view, length ``regressor_size``)."""
        return self.arrays["w"][:self.regressor_size]

    @property
    def trace_p(self) -> float:
        """trace(P) of an RLS readout; NaN for a readout without P (ftf)."""
        if self.config.readout != "rls":
            return math.nan
        return float(rls_trace(self.arrays["P"], self.arrays["hp"]))

    def covariance(self) -> np.ndarray:
        """The RLS matrix P, whole and exactly symmetric (applies a pending update in place;
        call it between steps, from the thread that steps the controller)."""
        if self.config.readout != "rls":
            raise ValueError(f"readout {self.config.readout!r} keeps no matrix P")
        rls_flush(self.arrays["P"], self.arrays["hp"])
        d = self.regressor_size
        return self.arrays["P"][:d, :d]

    def reset_readout(self) -> None:
        """``w = 0``, nothing learned (RLS: ``P = I / alpha``): the readout starts learning
        again from scratch."""
        A.reset_readout(self.config, self.arrays)

    def counters(self) -> dict[str, int]:
        """The readout's and the input counters by name."""
        own = FTF_COUNTER_NAMES if self.config.readout == "ftf" else COUNTER_NAMES
        names = (*own, *K.CNT.names)
        return {name: int(self._cnt[i]) for i, name in enumerate(names)}
