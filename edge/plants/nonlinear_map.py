"""The paper's simulated nonlinear plant (Section 4): ``y_{k+1} = y_k / (1 + y_k^2) + u_k^3``."""

from __future__ import annotations

from numba import njit


@njit(cache=True, nogil=True)
def nonlinear_map_step(y: float, u: float) -> float:
    """Return ``y_{k+1}`` for output ``y_k`` and input ``u_k`` (unitless)."""
    return y / (1.0 + y * y) + u * u * u
