"""The host tools: references, recording, experiments, benchmarks."""

from prc_control.shared.numba_cache import key_numba_cache

key_numba_cache()  # before any module imports numba
