"""Physical-reservoir readout state: low-pass filtered pressure and a tap line.

The paper (Section 3) filters the measured passive-chamber pressure::

    Pbar_k = eps * P_out_k + (1 - eps) * Pbar_{k-1}

and uses the last ``n_u`` filtered values ``x_k = [Pbar_k, ..., Pbar_{k-n_u+1}]`` as the
reservoir state. Before the first sample the filter and the taps are taken equal to the
first measurement (the paper does not say; starting from 0 kPa would add a 0.5 s transient
of 100 kPa to the state for nothing).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def prc_update(x_new: np.ndarray, x_old: np.ndarray, pbar_prev_kpa: float,
               p_out_kpa: float, eps: float, first: bool) -> float:
    """Shift the tap line and return the new filtered pressure ``Pbar_k`` (kPa).

    Parameters
    ----------
    x_new, x_old : (n_u,) float64
        Next and current tap line (``x_new`` must not alias ``x_old``).
    pbar_prev_kpa : float
        ``Pbar_{k-1}`` in kPa (ignored when ``first``).
    p_out_kpa : float
        Measured passive-chamber pressure ``P_out_k`` in kPa.
    eps : float
        Filter coefficient in (0, 1].
    first : bool
        True on the first sample: the filter and every tap start at ``p_out_kpa``.
    """
    n_u = x_new.shape[0]
    if first:
        for i in range(n_u):
            x_new[i] = p_out_kpa
        return p_out_kpa
    pbar = eps * p_out_kpa + (1.0 - eps) * pbar_prev_kpa
    for i in range(n_u - 1, 0, -1):
        x_new[i] = x_old[i - 1]
    x_new[0] = pbar
    return pbar
