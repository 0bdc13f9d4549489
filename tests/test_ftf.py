"""The ftf readout: the least squares of RLS on delay-line features, in O(d) per step."""

from __future__ import annotations

import numpy as np
import pytest

from prc_control.edge.control import ftf as F
from prc_control.edge.control import ftf_state as FS
from prc_control.edge.control import kernel as K
from prc_control.edge.control.controller import Controller, ControllerConfig
from prc_control.shared import methods as M

LAM = 1.0 - 1e-6


def _data(taps: tuple[int, ...], n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Samples of a filtered pressure (kPa) and an angle (deg), and a command target (kPa)
    that a readout of the delay lines can learn (up to noise of 0.5 kPa), with the scales
    of the actuator's."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    channels = [100 + 50 * np.sin(0.01 * t) + rng.normal(0, 1, n),
                30 + 20 * np.sin(0.013 * t + 1) + rng.normal(0, 0.3, n)]
    samples = np.stack(channels[2 - len(taps):], axis=1)
    true_w = rng.normal(0, 0.3, sum(taps))
    targets = np.array([true_w @ _kernel_phi(samples, k, taps) for k in range(n)])
    return samples, targets + rng.normal(0, 0.5, n)


def _kernel_phi(samples: np.ndarray, k: int, taps: tuple[int, ...]) -> np.ndarray:
    """The prewindowed regressor at step k in the kernel's order: channel 0 newest first,
    the last channel oldest first."""
    parts = []
    for c, L in enumerate(taps):
        line = np.array([samples[k - j, c] if k - j >= 0 else 0.0 for j in range(L)])
        parts.append(line if c < len(taps) - 1 else line[::-1])
    return np.concatenate(parts)


def _run(taps, samples, targets, gap_at=None, reopen=None, alpha=1.0):
    d = sum(taps)
    S = np.zeros(FS.state_shape(d))
    w = np.zeros(d)
    cnt = np.zeros(5, np.int64)
    FS.ftf_init(S, w, np.array(taps, dtype=np.int64))
    errors = np.empty(len(targets))
    for k in range(len(targets)):
        errors[k] = w @ _kernel_phi(samples, k, taps) - targets[k]
        v1 = samples[k, 1] if len(taps) == 2 else 0.0
        step = k + 1 if gap_at is not None and k >= gap_at else k
        F.ftf_update(S, w, samples[k, 0], v1, targets[k], LAM, alpha, step, cnt)
        if reopen and k in reopen:
            FS.ftf_reopen(S, reopen[k], LAM, cnt)
    return errors, cnt


@pytest.mark.parametrize("taps", [(5, 50), (50,), (3, 7)])
def test_a_priori_errors_are_those_of_rls_on_the_same_data(taps):
    samples, targets = _data(taps, 3000)
    errors, cnt = _run(taps, samples, targets)
    oracle = F.ftf_oracle(samples, targets, taps, 1.0, LAM)
    scale = np.sqrt(np.mean(targets ** 2))
    assert cnt[FS.CNT_UPDATES] == len(targets) and cnt[FS.CNT_RESTARTS] == 0
    # The errors fall by orders of magnitude as the readout learns: compare them late too.
    assert np.max(np.abs(errors - oracle)) < 1e-7 * scale
    late = np.abs(oracle[-500:]).mean()
    assert late < 0.6  # the noise of 0.5 kPa: the readout has learned the target
    assert np.max(np.abs(errors[-500:] - oracle[-500:])) < 1e-4 * late


def test_reopen_is_rls_restarted_from_its_prior_with_the_weights_kept():
    taps = (5, 20)
    samples, targets = _data(taps, 1500, seed=3)
    reopen = {700: 1e3, 1100: 1e5}
    errors, cnt = _run(taps, samples, targets, reopen=reopen)
    oracle = F.ftf_oracle(samples, targets, taps, 1.0, LAM, reopen=reopen)
    assert cnt[FS.CNT_REOPENS] == 2 and cnt[FS.CNT_RESTARTS] == 0
    # For d steps after a re-open the readout's delay lines are filling again: there its
    # regressor is not the kernel's one that ``errors`` uses.
    filling = np.zeros(len(targets), bool)
    for k in reopen:
        filling[k + 1:k + 1 + sum(taps)] = True
    assert np.max(np.abs(errors - oracle)[~filling]) < 1e-7 * np.sqrt(np.mean(targets ** 2))
    assert not np.allclose(oracle, F.ftf_oracle(samples, targets, taps, 1.0, LAM), atol=1e-3)


def test_a_gap_in_the_steps_restarts_the_recursions_keeping_the_weights():
    taps = (4, 6)
    samples, targets = _data(taps, 400, seed=1)
    errors, cnt = _run(taps, samples, targets, gap_at=200)
    assert cnt[FS.CNT_RESTARTS] == 1 and cnt[FS.CNT_UPDATES] == 400
    oracle = F.ftf_oracle(samples, targets, taps, 1.0, LAM)
    assert np.allclose(errors[:200], oracle[:200], atol=1e-6)
    # Kept weights: the first error after the restart is the learned readout's, not -target.
    assert abs(errors[200]) < 0.2 * abs(targets[200])


def test_a_non_finite_sample_is_counted_and_changes_nothing():
    taps = (3, 4)
    d = sum(taps)
    S = np.zeros(FS.state_shape(d))
    w = np.zeros(d)
    cnt = np.zeros(5, np.int64)
    FS.ftf_init(S, w, np.array(taps, dtype=np.int64))
    for k in range(20):
        F.ftf_update(S, w, 1.0 + k, 2.0 - k, 3.0, LAM, 1.0, k, cnt)
    before = S.copy(), w.copy()
    assert not F.ftf_update(S, w, np.nan, 1.0, 3.0, LAM, 1.0, 20, cnt)
    assert cnt[FS.CNT_REJECT_NONFINITE] == 1
    assert np.array_equal(S, before[0]) and np.array_equal(w, before[1])


@pytest.mark.parametrize("changes, words", [
    ({"method": "esn"}, "method 'esn' admits rls"),
    ({"guard": "info"}, "guard='info' needs trace(P)"),
    ({"drift": "forget"}, "drift='forget' changes lambda"),
    ({"forgetting": 1.0}, "needs lambda < 1"),
    ({"drift_p_add": 0.0}, "drift_p_add=0.0"),
])
def test_the_configuration_refuses_what_the_readout_does_not_offer(changes, words):
    with pytest.raises(ValueError, match=words.replace("(", r"\(").replace(")", r"\)")):
        ControllerConfig(readout="ftf", **changes)


def test_every_pair_of_the_table_builds_and_steps():
    for method, readout in M.PAIRS:
        ctrl = Controller(ControllerConfig(method=method, readout=readout, lookahead=5,
                                           esn_size=8, taps=3))
        for k in range(20):
            u = ctrl.step(np.full(6, 20.0 + k), 10.0 + 0.1 * k, 50.0 + k)
        assert np.isfinite(u)
        learns = method != "pd"
        assert ctrl.counters()["updates"] == (15 if learns else 0)
    assert M.split_pair("prc-ftf") == ("prc", "ftf") and M.split_pair("prc") == ("prc", "rls")
    with pytest.raises(ValueError, match="choose from"):
        M.split_pair("esn-ftf")


def test_the_controller_with_ftf_predicts_as_its_readout_learned():
    """In closed loop, the kernel's weights (its own order) give the a-priori errors of
    RLS on the readout's prewindowed regressor, step after step."""
    cfg = ControllerConfig(method="prc", readout="ftf", lookahead=8, taps=3, guard="off",
                           drift="off")
    ctrl = Controller(cfg)
    rng = np.random.default_rng(2)
    ref = 30 + 20 * np.sin(np.arange(3000) * 0.01)
    y, pbar_in = 0.0, 50.0
    for k in range(2000):
        u = ctrl.step(ref[k:k + 9].copy(), y + rng.normal(0, 0.05), pbar_in)
        y += 0.05 * (u / 7.0 - y)
        pbar_in += 0.1 * (u - pbar_in)
    c = ctrl.counters()
    assert c["updates"] == 2000 - 8 and c["restarts"] == 0 and c["rejected_gamma"] == 0
    assert np.all(np.isfinite(ctrl.weights)) and ctrl.weights.shape == (11,)
    assert np.isnan(ctrl.trace_p)
    with pytest.raises(ValueError, match="keeps no matrix P"):
        ctrl.covariance()
    ctrl.reset_readout()
    assert not ctrl.weights.any()


def _closed_loop(cfg: ControllerConfig, steps: int, change_at: int | None = None):
    """A first-order stand-in plant in closed loop with ``cfg``'s controller (its gain
    halved at ``change_at``); return the controller and, per step, the inputs it was
    given and what it did: the reference window, y~, Pbar, ubar, the weights before the
    step, u_ff and the drift detections so far."""
    ctrl = Controller(cfg)
    rng = np.random.default_rng(5)
    delta = cfg.lookahead
    ref = 30 + 20 * np.sin(np.arange(steps + delta + 1) * 0.01)
    y, p = 0.0, 50.0
    rec = {k: [] for k in ("y", "pbar", "u", "w", "u_ff", "win", "detections")}
    for k in range(steps):
        gain = 7.0 if change_at is None or k < change_at else 3.5
        win = ref[k:k + delta + 1].copy()
        y_meas = y + rng.normal(0, 0.05)
        rec["w"].append(ctrl.weights.copy())
        u = ctrl.step(win, y_meas, p)
        rec["win"].append(win)
        rec["y"].append(y_meas)
        rec["pbar"].append(float(ctrl.arrays["fst"][K.S_PBAR]))
        rec["u"].append(u)
        rec["u_ff"].append(ctrl.u_ff_kpa)
        rec["detections"].append(ctrl.drift_detections)
        y += 0.05 * (u / gain - y)
        p += 0.1 * (u - p)
    return ctrl, {k: np.array(v) for k, v in rec.items()}


def test_the_feed_forward_with_ftf_is_the_learned_weights_on_the_next_regressor():
    """The kernel takes the ftf readout's prediction from its update pass: it is
    ``w_k . [x_k; y^d_{k+1} .. y^d_{k+delta}]`` with the weights after the update."""
    cfg = ControllerConfig(method="prc", readout="ftf", lookahead=8, taps=3, guard="off",
                           drift="off")
    ctrl, rec = _closed_loop(cfg, 600)
    delta, taps = cfg.lookahead, cfg.taps
    w_after = np.vstack([rec["w"][1:], ctrl.weights])
    checked = 0
    for k in range(2 * delta + taps, 600):
        x_k = rec["pbar"][k - np.arange(taps)]  # the filtered pressures, newest first
        z = np.concatenate([x_k, rec["win"][k][1:]])
        want = w_after[k] @ z
        assert abs(rec["u_ff"][k] - want) <= 1e-9 * max(1.0, abs(want))
        checked += 1
    assert checked > 500 and np.abs(rec["u_ff"][-100:]).max() > 1.0


def test_a_drift_reopen_with_ftf_learns_as_the_readout_reopened_before_the_update():
    """Drift ``reset`` with ftf: the detection comes from the readout's first pass, and a
    re-open then filters again from emptied lines. The weights are bitwise those of the
    readout's own steps re-opened before each detecting step's update."""
    cfg = ControllerConfig(method="prc", readout="ftf", lookahead=8, taps=3, guard="off",
                           drift="reset", drift_slow_s=2.0, drift_fast_s=0.1,
                           drift_track_ratio=0.0, drift_p_add=1e-2)
    ctrl, rec = _closed_loop(cfg, 3000, change_at=1500)
    assert ctrl.drift_detections >= 1
    detected = set(np.flatnonzero(np.diff(np.concatenate([[0], rec["detections"]])) > 0))
    delta, d = cfg.lookahead, cfg.lookahead + cfg.taps
    S = np.zeros(FS.state_shape(d))
    w = np.zeros(d)
    cnt = np.zeros(5, np.int64)
    FS.ftf_init(S, w, np.array([cfg.taps, delta], dtype=np.int64))
    for k in range(delta, 3000):
        if k in detected:
            FS.ftf_reopen(S, 1.0 / cfg.drift_p_add, cfg.forgetting, cnt)
        F.ftf_update(S, w, rec["pbar"][k - delta], rec["y"][k], rec["u"][k - delta],
                     cfg.forgetting, cfg.alpha, k, cnt)
        assert np.array_equal(w, rec["w"][k + 1] if k + 1 < 3000 else ctrl.weights), k
    assert cnt[FS.CNT_REOPENS] == len(detected) == ctrl.drift_detections
    assert ctrl.counters()["reopens"] == len(detected)



def _open_loop(cfg: ControllerConfig, steps: int) -> np.ndarray:
    """The commands of ``cfg``'s controller fed one fixed sequence of measurements."""
    ctrl = Controller(cfg)
    rng = np.random.default_rng(7)
    t = np.arange(steps + cfg.lookahead + 1)
    ref = 30 + 20 * np.sin(t * 0.01)
    y = 30 + 18 * np.sin(t * 0.01 - 0.2) + rng.normal(0, 0.1, t.shape)
    p = 80 + 40 * np.sin(t * 0.013 + 1) + rng.normal(0, 0.3, t.shape)
    return np.array([ctrl.step(ref[k:k + cfg.lookahead + 1].copy(), y[k], p[k])
                     for k in range(steps)])


@pytest.mark.parametrize("method", ["prc", "linear"])
def test_rls_prewindowed_learns_the_least_squares_of_ftf(method):
    """``prewindow``: RLS on the regressor with the taps from before its first update
    zeroed, the problem ftf solves (its prior differs by lambda^-j, 5e-5 here): the
    commands agree to rounding, while RLS's own start gives other commands."""
    base = dict(method=method, lookahead=8, taps=3, guard="off", drift="off")
    ftf = _open_loop(ControllerConfig(readout="ftf", **base), 1500)
    pre = _open_loop(ControllerConfig(prewindow=True, **base), 1500)
    rls = _open_loop(ControllerConfig(**base), 1500)
    scale = np.abs(rls).max()
    assert np.max(np.abs(pre - ftf)) < 1e-6 * scale
    assert np.max(np.abs(rls - ftf)) > 1e-3 * scale


@pytest.mark.parametrize("changes", [{"readout": "ftf"}, {"method": "esn"}])
def test_prewindow_is_refused_where_it_does_not_apply(changes):
    with pytest.raises(ValueError, match="prewindow=True: for readout 'rls'"):
        ControllerConfig(prewindow=True, **changes)
