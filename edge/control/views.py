"""The step's arrays carved from the arena, in compiled code, without reference counting.

``kernel.arena_step`` takes the whole controller state as two arrays (``arena``, float64,
and ``ints``, int64; laid out by ``arena.allocate_arena``) and carves from them the
fourteen arrays of ``controller_step`` (``kernel.state_views``); the step takes further
views of those (a history's row, the readout's scalars). Each view of an array numba makes holds
a reference to the array's memory: an atomic increment when made, an atomic decrement
when dropped, a pair of calls that numba's reference-count pruning cannot remove across
the step's branches. ``unowned`` makes a view that holds none, so that every view derived
from it costs no atomic operation; ``as_rows`` makes a 2-D view of a 1-D array with no call
(``reshape`` calls numba's C helper, which handles any layout).

An unowned view is valid while the array it was made from is: only within a call that was
handed that array, and never returned from it.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic
from numba.np.arrayobj import make_array, populate_array


@intrinsic
def unowned(typingctx, arr):
    """``arr`` itself, as a view that holds no reference to its memory (no meminfo, no
    parent): views made from it are not reference counted. Valid only while ``arr`` is,
    within the call that was handed it."""
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, signature, args):
        view = cgutils.create_struct_proxy(signature.return_type)(context, builder,
                                                                  value=args[0])
        view.meminfo = cgutils.get_null_value(view.meminfo.type)
        view.parent = cgutils.get_null_value(view.parent.type)
        return view._getvalue()

    return arr(arr), codegen


@intrinsic
def as_rows(typingctx, flat, rows, cols):
    """The 1-D C-contiguous ``flat`` as a ``(rows, cols)`` C-contiguous view, made inline
    (no call). The caller guarantees ``rows * cols == flat.shape[0]``."""
    if not (isinstance(flat, types.Array) and flat.ndim == 1 and flat.layout == "C"
            and isinstance(rows, types.Integer) and isinstance(cols, types.Integer)):
        return None
    out_t = flat.copy(ndim=2, layout="C")

    def codegen(context, builder, signature, args):
        src = make_array(signature.args[0])(context, builder, value=args[0])
        out = make_array(out_t)(context, builder)
        intp = context.get_value_type(types.intp)
        n_rows = context.cast(builder, args[1], signature.args[1], types.intp)
        n_cols = context.cast(builder, args[2], signature.args[2], types.intp)
        itemsize = context.get_abi_sizeof(context.get_data_type(flat.dtype))
        row_bytes = builder.mul(n_cols, ir.Constant(intp, itemsize))
        populate_array(out, data=src.data, shape=[n_rows, n_cols],
                       strides=[row_bytes, ir.Constant(intp, itemsize)],
                       itemsize=src.itemsize, meminfo=src.meminfo, parent=None)
        # The view holds a reference to ``flat``'s memory, as any view does (none when
        # ``flat`` is unowned).
        context.nrt.incref(builder, signature.args[0], args[0])
        return out._getvalue()

    return out_t(flat, rows, cols), codegen
