"""The step's views of the arena (edge/control/views.py): the same memory, no reference held."""

from __future__ import annotations

import numpy as np
import pytest
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from prc_control.edge.control import kernel as K
from prc_control.edge.control.controller import ControllerConfig, allocate_arena
from prc_control.edge.control.views import as_rows, unowned


@intrinsic
def _holds_reference(typingctx, arr):
    """True when the array value carries a meminfo (numba counts references to it)."""

    def codegen(context, builder, signature, args):
        ary = cgutils.create_struct_proxy(signature.args[0])(context, builder, value=args[0])
        return cgutils.is_not_null(builder, ary.meminfo)

    return types.boolean(arr), codegen


@njit
def _references(a, cols):
    """Whether ``a``, ``unowned(a)``, a slice of it and its rows hold a reference."""
    u = unowned(a)
    return (_holds_reference(a), _holds_reference(u), _holds_reference(u[1:]),
            _holds_reference(as_rows(u, a.shape[0] // cols, cols)),
            _holds_reference(as_rows(a, a.shape[0] // cols, cols)))


@njit
def _write_through_unowned(a, i, value):
    u = unowned(a)
    u[i:][0] = value
    return u.shape[0], u[i]


@njit
def _rows_of(flat, rows, cols):
    return as_rows(flat, rows, cols)


@njit
def _write_row(flat, rows, cols, r, value):
    m = as_rows(flat, rows, cols)
    for j in range(cols):
        m[r, j] = value
    return m.shape[0], m.shape[1], m.strides[0], m.strides[1]


def test_views_made_from_an_unowned_array_hold_no_reference_and_others_do():
    owned, bare, sliced, rows_bare, rows_owned = _references(np.zeros(12), 4)
    assert owned and rows_owned
    assert not (bare or sliced or rows_bare)


def test_an_unowned_view_reads_and_writes_the_arrays_memory():
    a = np.arange(6.0)
    assert _write_through_unowned(a, 2, -7.5) == (6, -7.5)
    assert a.tolist() == [0.0, 1.0, -7.5, 3.0, 4.0, 5.0]


@pytest.mark.parametrize("rows, cols", [(3, 4), (1, 5), (5, 1), (4, 0), (0, 3)])
def test_as_rows_is_the_c_order_reshape_of_the_same_memory(rows, cols):
    flat = np.arange(float(rows * cols))
    m = _rows_of(flat, rows, cols)
    assert m.shape == (rows, cols) and m.flags.c_contiguous
    np.testing.assert_array_equal(m, flat.reshape(rows, cols))
    if rows and cols:
        assert _write_row(flat, rows, cols, rows - 1, 9.0) == (rows, cols, 8 * cols, 8)
        assert flat[-cols:].tolist() == [9.0] * cols and flat[0] == (9.0 if rows == 1 else 0.0)


def test_a_layout_past_the_arenas_end_is_refused_by_name():
    arena, ints = allocate_arena(ControllerConfig(method="prc", readout="ftf", taps=5))[:2]
    np.testing.assert_array_equal(K._view2(arena, ints, K.A_XH),
                                  K._view2(arena.copy(), ints, K.A_XH))
    ints[K.I_LAYOUT + 3 * K.A_XH + 1] = arena.shape[0]  # rows enough to pass the arena's end
    with pytest.raises(ValueError, match="arena layout: an array's rows x columns exceed"):
        K._view2(arena, ints, K.A_XH)
