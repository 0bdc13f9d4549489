"""The contract between edge and host."""

from prc_control.shared.numba_cache import key_numba_cache

key_numba_cache()  # before any module imports numba
