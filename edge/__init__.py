"""The edge process: the real-time loop next to the actuator."""

from shared.numba_cache import key_numba_cache

key_numba_cache()  # before any module imports numba
