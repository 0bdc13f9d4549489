"""CLOCK_MONOTONIC from compiled code, and a busy-wait that does not hold the GIL.

``clock_ns`` reads ``clock_gettime(CLOCK_MONOTONIC)`` inside numba code (an LLVM call to
the C library, 64-bit Linux): the same clock as ``time.perf_counter()`` and
``time.monotonic()`` in CPython on Linux.

``spin_until`` is the loop's spin tail. It is compiled with ``nogil=True``, so while the
control thread busy-waits for its deadline another Python thread (zenoh's callback
thread handing over an arriving reference chunk) can take the interpreter at once,
instead of forcing a GIL switch on the control thread after the switch interval, which
could land in the middle of the next cycle.
"""

from __future__ import annotations

from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def clock_ns(typingctx):
    """``clock_gettime(CLOCK_MONOTONIC)`` in ns from compiled code (64-bit Linux)."""

    def codegen(context, builder, signature, args):
        i32, i64 = ir.IntType(32), ir.IntType(64)
        ts_t = ir.LiteralStructType([i64, i64])  # struct timespec {tv_sec, tv_nsec}
        fn = builder.module.globals.get("clock_gettime")
        if fn is None:
            fn = ir.Function(builder.module, ir.FunctionType(i32, [i32, ts_t.as_pointer()]),
                             "clock_gettime")
        ts = cgutils.alloca_once(builder, ts_t)  # in the entry block: once per call frame
        builder.call(fn, [ir.Constant(i32, 1), ts])  # 1 = CLOCK_MONOTONIC on Linux
        zero = ir.Constant(i32, 0)
        sec = builder.load(builder.gep(ts, [zero, zero]))
        nsec = builder.load(builder.gep(ts, [zero, ir.Constant(i32, 1)]))
        return builder.add(builder.mul(sec, ir.Constant(i64, 1_000_000_000)), nsec)

    return types.int64(), codegen


@njit(cache=True, nogil=True)
def spin_until(deadline_ns: int) -> int:
    """Busy-wait, without the GIL, until CLOCK_MONOTONIC reaches ``deadline_ns``; return
    the time read last (ns)."""
    now = clock_ns()
    while now < deadline_ns:
        now = clock_ns()
    return now
