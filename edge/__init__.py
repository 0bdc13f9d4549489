"""The edge process: the real-time loop next to the actuator."""

from prc_control.shared.numba_cache import key_numba_cache

key_numba_cache()  # before any module imports numba
