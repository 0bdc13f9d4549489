"""Echo state network: weight construction (numpy, once) and the state update (numba).

State update of the paper (Section 2), leak rate ``gamma``::

    x_k = (1 - gamma) x_{k-1} + gamma * tanh(W_r x_{k-1} + w_in u_k)

The update kernel takes ``W_r`` *transposed* (``w_r_t[j, i] = W_r[i, j]``, C-contiguous) so
that its inner loop runs over contiguous memory and vectorises without reassociating sums.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def esn_weights(size: int, spectral_radius: float, input_scaling: float,
                rng: np.random.RandomState) -> tuple[np.ndarray, np.ndarray]:
    """Draw ESN weights the way the paper's simulation code does.

    ``w_in ~ U(-1, 1) * input_scaling`` is drawn first, then ``W_r ~ U(-0.5, 0.5)``,
    rescaled to the requested spectral radius (largest absolute eigenvalue).

    Parameters
    ----------
    size : int
        Number of reservoir units N (>= 1).
    spectral_radius : float
        Target spectral radius of ``W_r`` (> 0).
    input_scaling : float
        Factor on the input weights.
    rng : numpy.random.RandomState
        Generator; the paper seeds the legacy generator with ``1234567 * (seed + 1)``.

    Returns
    -------
    w_r_t : (N, N) float64
        ``W_r`` transposed, C-contiguous.
    w_in : (N,) float64
        Input weights.
    """
    if size < 1:
        raise ValueError(f"ESN size must be >= 1, got {size}")
    if not spectral_radius > 0:
        raise ValueError(f"ESN spectral_radius must be > 0, got {spectral_radius}")
    w_in = (rng.rand(size, 1) * 2.0 - 1.0)[:, 0] * input_scaling
    w_r = rng.rand(size, size) - 0.5
    rho = float(np.max(np.abs(np.linalg.eigvals(w_r))))
    w_r *= spectral_radius / rho
    return np.ascontiguousarray(w_r.T), np.ascontiguousarray(w_in)


@njit(cache=True, nogil=True)
def esn_update(x_new: np.ndarray, x_old: np.ndarray, w_r_t: np.ndarray, w_in: np.ndarray,
               leak: float, u: float, pre: np.ndarray) -> None:
    """Write the next state into ``x_new`` (may alias ``x_old``).

    Parameters
    ----------
    x_new, x_old : (N,) float64
        Next and current state.
    w_r_t : (N, N) float64
        Transposed recurrent weights.
    w_in : (N,) float64
        Input weights.
    leak : float
        Leak rate gamma in (0, 1].
    u : float
        Input sample.
    pre : (N,) float64
        Scratch for the pre-activation.
    """
    n = x_old.shape[0]
    for i in range(n):
        pre[i] = w_in[i] * u
    for j in range(n):
        xj = x_old[j]
        for i in range(n):
            pre[i] += w_r_t[j, i] * xj
    keep = 1.0 - leak
    for i in range(n):
        x_new[i] = keep * x_old[i] + leak * math.tanh(pre[i])
