"""The project's seed formulas, in one place (code and tests use these, never the numbers).

- ``esn_rng(seed)``: the paper's generator of an ESN's weights (and of its study's
  reference noise), ``numpy.random.RandomState(1234567 * (seed + 1))``;
- ``channel_seed(seed, index)``: the simulated plant seed of an edge's channel ``index``;
- ``plant_seeds(seed)``: the noise seeds of the simulated actuator and reservoir for
  experiment (or simulated edge) seed ``seed``.
"""

from __future__ import annotations

import numpy as np

#: The paper's multiplier of its legacy generator's seed.
ESN_SEED_FACTOR = 1234567
#: Offsets of the simulated plants' noise seeds: actuator, reservoir.
PLANT_SEED_OFFSETS = (1000, 2000)


def esn_seed_value(seed: int) -> int:
    """``1234567 * (seed + 1)``: the legacy generator's seed for ``seed``."""
    return ESN_SEED_FACTOR * (int(seed) + 1)


def esn_rng(seed: int) -> np.random.RandomState:
    """The generator an ESN of ``esn_seed = seed`` draws its weights from."""
    return np.random.RandomState(esn_seed_value(seed))


def plant_seeds(seed: int) -> tuple[int, int]:
    """Noise seeds of the simulated actuator and reservoir for seed ``seed``."""
    return PLANT_SEED_OFFSETS[0] + seed, PLANT_SEED_OFFSETS[1] + seed


#: Channels of one edge draw their simulated plants' noise this far apart.
CHANNEL_SEED_STRIDE = 7919


def channel_seed(seed: int, index: int) -> int:
    """The simulated plant's seed of channel ``index`` of an edge seeded ``seed``:
    channel 0 keeps ``seed`` (a one-channel edge is unchanged), the others differ."""
    return (int(seed) + CHANNEL_SEED_STRIDE * int(index)) % 2 ** 31
