"""Compiled closed loops: the controller kernel against a simulated plant.

The loop calls exactly the kernel the edge process calls (``edge.control.kernel``), once
per step, so a result here is a result of the code that runs on the board.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from edge.control.kernel import C_DELTA, controller_step
from edge.plants.nonlinear_map import nonlinear_map_step


@njit(cache=True, nogil=True)
def run_nonlinear_map(cfg, fst, cnt, w, P, work, xh, x2, yh, uh, w_r_t, w_in, pre,
                      ref_padded, noise, y_out, u_out):
    """Run the paper's Section 4 loop for ``y_out.shape[0]`` steps.

    Parameters
    ----------
    cfg ... pre : arrays
        Controller state (``edge.control.controller.allocate``).
    ref_padded : (n + delta,) float64
        Reference, held at its last value past the end (``shared.references.windowed``).
    noise : (n - 1,) float64
        Measurement noise: ``y~_0 = y_0 = 0`` and ``y~_k = y_k + noise[k-1]`` for k >= 1,
        as the paper's code draws it.
    y_out, u_out : (n,) float64
        Written: noise-free output ``y_k`` and applied input ``ubar_k``.
    """
    n = y_out.shape[0]
    delta = int(cfg[C_DELTA])
    y = 0.0
    for k in range(n):
        y_out[k] = y
        y_meas = y if k == 0 else y + noise[k - 1]
        u = controller_step(cfg, fst, cnt, w, P, work, xh, x2, yh, uh, w_r_t, w_in, pre,
                            ref_padded[k:k + delta + 1], y_meas, math.nan)
        u_out[k] = u
        y = nonlinear_map_step(y, u)


def run_nonlinear_map_arrays(arrays: dict[str, np.ndarray], ref_padded: np.ndarray,
                             noise: np.ndarray, n_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Convenience wrapper: allocate outputs, run, return ``(y, ubar)``."""
    from edge.control.kernel import tuple_args

    y = np.empty(n_steps)
    u = np.empty(n_steps)
    run_nonlinear_map(*tuple_args(arrays), ref_padded, noise, y, u)
    return y, u
