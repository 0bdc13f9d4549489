"""The ``ftf`` readout's state: its layout, its counters, its empty start, and the restart
from the prior that rescues it and re-opens its learning.

The recursions themselves (the two passes of an update) are in ``edge.control.ftf``; this
module is what they keep between steps and how that starts again.

State, in the controller's readout block (``state_shape``; all in place, no allocation):
one row, the scalars (``S_*``) and then one record per tap (``TAP`` values: the predictors'
``A`` and ``B`` entries of both channels, the gain, the delay line), the taps in the
readout's order (each channel newest first). The weights are the kernel's ``w`` itself
(its order: channel 0 newest first, the last channel oldest first), updated in place.

Restart (``restart``): the recursions from the prior ``R_{-1} = alpha diag(lambda^-j)``
with empty delay lines, the weights kept. An update restarts when its conversion factor
or its energies leave their range (``energies_ok``: finite precision lost, or a windup of
``1 / lambda`` per step in a direction the data do not excite), and on a gap in the
sample sequence; a drift response re-opens learning the same way (``ftf_reopen``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# The readout's counters share the controller's first five counter slots.
CNT_UPDATES = 0  # accepted updates (the readout's age)
CNT_REJECT_GAMMA = 1  # conversion factor out of (0, 1]: restarted
CNT_REJECT_NONFINITE = 2  # non-finite sample, target, error or weights: update skipped
CNT_RESTARTS = 3  # recursions restarted from the prior (gamma, energies, or a gap)
CNT_REOPENS = 4  # re-opened (P scaled) by a drift response
COUNTER_NAMES = ("updates", "rejected_gamma", "rejected_nonfinite", "restarts", "reopens")

MAX_CHANNELS = 2

# The block is one row: the scalars (``S_*``), then one record of ``TAP`` values per tap
# (readout order: channel 0's taps newest first, then channel 1's), so that the values a
# pass needs for a tap are adjacent (one cache line) instead of in six rows.
# Scalars: channels, each channel's taps, 1 / gamma, the forward and backward energies
# (p x p, row-major), started, the step of the last update, gamma (1 / S_GINV, kept to
# spare a division), the samples pushed into the delay lines since the last restart (the
# lines hold the kernel's regressor once it reaches the longest channel's taps).
S_P, S_L0, S_L1, S_GINV, S_AF, S_BB, S_STARTED, S_LASTK = 0, 1, 2, 3, 4, 8, 12, 13
S_GAMMA, S_PUSHED = 14, 15
N_SCALARS = 16
T_A, T_B, T_C, T_PSI = 0, MAX_CHANNELS, 2 * MAX_CHANNELS, 2 * MAX_CHANNELS + 1
TAP = 8  # values per tap record (A pair, B pair, gain, delay line, 2 unused: 64 bytes)


def state_shape(d: int) -> tuple[int, int]:
    """Rows and columns of the readout's block for a regressor of ``d`` values."""
    return 1, N_SCALARS + TAP * d


@njit(cache=True, nogil=True)
def ftf_init(S: np.ndarray, w: np.ndarray, taps: np.ndarray) -> None:
    """Set up an empty readout: ``w = 0``, the channels' taps, nothing learned."""
    for i in range(S.shape[0]):
        for j in range(S.shape[1]):
            S[i, j] = 0.0
    for i in range(w.shape[0]):
        w[i] = 0.0
    s = S[0]
    s[S_P] = taps.shape[0]
    for c in range(taps.shape[0]):
        s[S_L0 + c] = taps[c]



@njit(cache=True, nogil=True, inline="always")
def restart(S, alpha, lam):
    """The recursions from the prior (``R_{-1} = alpha diag(lambda^-j)``), empty delay
    lines; the weights are kept."""
    s = S[0]
    p = int(s[S_P])
    for j in range(N_SCALARS, S.shape[1]):
        s[j] = 0.0
    for i in range(4):
        s[S_AF + i] = 0.0
        s[S_BB + i] = 0.0
    for c in range(p):
        s[S_AF + 3 * c] = alpha
        s[S_BB + 3 * c] = alpha * lam ** (-s[S_L0 + c])
    s[S_GINV] = 1.0
    s[S_GAMMA] = 1.0
    s[S_STARTED] = 1.0
    s[S_PUSHED] = 0.0


@njit(cache=True, nogil=True, inline="always")
def energies_ok(s, p):
    """The rescue's condition: the forward and backward energies (``p x p``) positive
    definite and finite, ``1 / gamma`` finite and at least 1 (``gamma`` in (0, 1])."""
    for c in range(p):
        if not (s[S_AF + 3 * c] > 0.0 and s[S_BB + 3 * c] > 0.0):
            return False
    if p == 2:
        for off in (S_AF, S_BB):
            det = s[off] * s[off + 3] - s[off + 1] * s[off + 2]
            if not (det > 0.0 and math.isfinite(det)):
                return False
    g = s[S_GINV]
    return math.isfinite(g) and g >= 1.0



@njit(cache=True, nogil=True, inline="always")
def ftf_reopen(S: np.ndarray, alpha: float, lam: float, counters: np.ndarray) -> None:
    """Re-open learning: the recursions restart from the prior ``R_{-1} = alpha
    diag(lambda^-j)`` (``P = I / alpha``) and empty delay lines, the weights kept.

    Scaling or adding to P would be what RLS does, but is not exact here: each regressor
    is in two extended vectors (as the newer half of one and the older half of the next),
    so a change of the past's weight at one step leaves the forward and the backward
    predictors describing two different problems."""
    if S[0, S_STARTED] == 0.0:
        return
    k = S[0, S_LASTK]
    restart(S, alpha, lam)
    S[0, S_LASTK] = k
    counters[CNT_REOPENS] += 1

