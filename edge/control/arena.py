"""A controller's state in memory: the arena of ``kernel.arena_step`` and its views.

``allocate_arena`` turns a ``ControllerConfig`` into the two arrays a loop hands the
compiled step (``arena``: every float64 state array, each aligned; ``ints``: the counters
and the arena's layout) and the named views of both; ``pack_cfg`` packs the read-only
parameters (``state.CFG``); the readout's block starts empty (``reset_readout``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from prc_control.edge.control import kernel as K
from prc_control.edge.control.esn import esn_weights
from prc_control.edge.control.ftf import channel_taps
from prc_control.edge.control.ftf_state import ftf_init
from prc_control.edge.control.ftf_state import state_shape as ftf_state_shape
from prc_control.edge.control.linalg import ALIGN_BYTES, aligned_zeros
from prc_control.edge.control.rls import padded_size, rls_reset
from prc_control.shared import methods as M
from prc_control.shared.seeds import esn_rng

#: ``edge.control.controller.ControllerConfig`` (not imported: controller.py imports this
#: module, and an import back, even for type checking, would tie the two in a cycle).
ControllerConfig = Any


def pack_cfg(config: ControllerConfig) -> np.ndarray:
    """The read-only parameter vector ``cfg`` of the kernel (declared in ``state.CFG``)."""
    cfg = np.zeros(K.N_CFG)
    K.CFG.pack(config, cfg)
    return cfg


def allocate(config: ControllerConfig, w_r_t: np.ndarray | None = None,
             w_in: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Allocate and initialise every state array of one controller.

    ESN weights are drawn from ``shared.seeds.esn_rng(esn_seed)`` unless given.
    The float64 arrays are views into one arena (``allocate_arena``).
    """
    return allocate_arena(config, w_r_t, w_in)[2]


def allocate_arena(config: ControllerConfig, w_r_t: np.ndarray | None = None,
                   w_in: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """``(arena, ints, arrays)``: every state array is a view into one of two arenas.

    The float64 arrays are views into ``arena``, each starting on an ``ALIGN_BYTES``
    boundary of it. ``ints`` (int64) holds ``cnt`` at ``[0, N_CNT)`` and, from
    ``kernel.I_LAYOUT``, the layout of ``arena`` (3 per array in ``kernel.ARENA_ORDER``:
    offset, rows, columns), from which compiled code carves the same views
    (``kernel.arena_step``): a loop hands the whole state over as two arrays, not fourteen.
    """
    r = config.state_size
    delta = config.lookahead
    d = r + delta
    dp = padded_size(d)  # RLS arrays padded (zeros) so that P's rows start 32-byte aligned
    esn_count = M.get(config.method).esn_count
    n = config.esn_size if esn_count else 0
    if n and w_r_t is None:
        rng = esn_rng(config.esn_seed)
        w_r_t, w_in = esn_weights(n, config.esn_spectral_radius, config.esn_input_scaling, rng)
    if not n:
        w_r_t, w_in = np.zeros((0, 0)), np.zeros(0)
    if w_r_t.shape != (n, n) or w_in.shape != (n,):
        raise ValueError(f"ESN weights of shape {w_r_t.shape}/{w_in.shape}, expected ({n}, {n})")
    shapes = {"cfg": (1, K.N_CFG), "fst": (1, K.N_FST), "w": (1, dp),
              "P": readout_shape(config.readout, dp),
              "hp": (1, dp + 1), "work": (3, dp), "xh": (delta + 1, r),
              "x2": (1, r if esn_count == 2 else 0), "yh": (1, delta),
              "uh": (1, delta + 1), "w_r_t": (n, n), "w_in": (1, n), "pre": (1, n)}
    per_line = ALIGN_BYTES // 8
    ints = aligned_zeros(K.I_LAYOUT + 3 * len(K.ARENA_ORDER), dtype=np.int64)
    layout = ints[K.I_LAYOUT:]
    offset = 0
    for i, name in enumerate(K.ARENA_ORDER):
        rows, cols = shapes[name]
        layout[3 * i:3 * i + 3] = offset, rows, cols
        offset += -(-rows * cols // per_line) * per_line
    arena = aligned_zeros(max(offset, 1))
    arrays: dict[str, np.ndarray] = {}
    for i, name in enumerate(K.ARENA_ORDER):
        o, rows, cols = (int(v) for v in layout[3 * i:3 * i + 3])
        view = arena[o:o + rows * cols]
        arrays[name] = view.reshape(rows, cols) if name in K.ARENA_2D else view
    arrays["cfg"][:] = pack_cfg(config)
    arrays["w_r_t"][...] = w_r_t
    arrays["w_in"][:] = w_in
    arrays["cnt"] = ints[:K.N_CNT]
    arrays = {name: arrays[name] for name in K.STATE_ORDER}
    reset_readout(config, arrays)
    return arena, ints, arrays


def readout_shape(readout: str, d: int) -> tuple[int, int]:
    """Rows and columns of the readout's block (the arena's ``P``) for a regressor of
    ``d`` values: RLS's P (d x d), or the ftf's predictors and gains."""
    return ftf_state_shape(d) if readout == "ftf" else (d, d)


def reset_readout(config: ControllerConfig, arrays: dict[str, np.ndarray]) -> None:
    """The readout's initial state: ``w = 0`` and nothing learned."""
    if config.readout == "ftf":
        taps = channel_taps(config.method, config.taps, config.lookahead)
        ftf_init(arrays["P"], arrays["w"], np.array(taps, dtype=np.int64))
    else:
        rls_reset(arrays["w"], arrays["P"], arrays["hp"], config.alpha,
                  config.state_size + config.lookahead)
