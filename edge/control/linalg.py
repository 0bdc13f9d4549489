"""Small dense kernels shared by the reservoir and the RLS (numba, inlined, no allocation)."""

from __future__ import annotations

import numpy as np
from numba import njit

#: Byte alignment of controller state arrays: a cache line, and a whole number of AVX-512
#: vectors. numpy's own allocations are only 16-byte aligned, and a P whose rows start off
#: a 32-byte boundary made the whole step slower (the comparison is in ``docs/cost.md``).
ALIGN_BYTES = 64


def aligned_zeros(shape: int | tuple[int, ...], dtype=np.float64) -> np.ndarray:
    """Return a C-contiguous array of zeros whose first element is ``ALIGN_BYTES``-aligned."""
    shape = (shape,) if isinstance(shape, int) else tuple(shape)
    dtype = np.dtype(dtype)
    count = int(np.prod(shape, dtype=np.int64))
    buf = np.zeros(count * dtype.itemsize + ALIGN_BYTES, dtype=np.uint8)
    start = -buf.ctypes.data % ALIGN_BYTES
    return buf[start:start + count * dtype.itemsize].view(dtype).reshape(shape)


def aligned_copy(a: np.ndarray, dtype=np.float64) -> np.ndarray:
    """Return a C-contiguous, ``ALIGN_BYTES``-aligned copy of ``a``."""
    out = aligned_zeros(np.shape(a), dtype)
    out[...] = a
    return out


@njit(cache=True, nogil=True, inline="always")
def accumulate_rows(acc: np.ndarray, M: np.ndarray, v: np.ndarray) -> None:
    """``acc += M^T v``: row ``j`` of ``M`` weighted by ``v[j]``, added in ``j`` order.

    Eight rows (then four, then one) are folded into ``acc`` per pass with the additions in
    the order ``j = 0, 1, ...``, so the result is bitwise that of the one-row-at-a-time loop
    with an eighth of the traffic on ``acc``. Contiguous inner loops; no re-association.
    For a symmetric ``M`` this is ``M v``; for ``M = W^T`` stored C-contiguous it is ``W v``.
    """
    d = v.shape[0]
    n = acc.shape[0]
    d8 = d - d % 8
    for j in range(0, d8, 8):
        p0, p1, p2, p3 = v[j], v[j + 1], v[j + 2], v[j + 3]
        p4, p5, p6, p7 = v[j + 4], v[j + 5], v[j + 6], v[j + 7]
        r0, r1, r2, r3 = M[j], M[j + 1], M[j + 2], M[j + 3]
        r4, r5, r6, r7 = M[j + 4], M[j + 5], M[j + 6], M[j + 7]
        for i in range(n):
            a = ((acc[i] + r0[i] * p0) + r1[i] * p1) + r2[i] * p2
            a = (((a + r3[i] * p3) + r4[i] * p4) + r5[i] * p5) + r6[i] * p6
            acc[i] = a + r7[i] * p7
    j0 = d8
    if d - d8 >= 4:
        p0, p1, p2, p3 = v[d8], v[d8 + 1], v[d8 + 2], v[d8 + 3]
        r0, r1, r2, r3 = M[d8], M[d8 + 1], M[d8 + 2], M[d8 + 3]
        for i in range(n):
            acc[i] = (((acc[i] + r0[i] * p0) + r1[i] * p1) + r2[i] * p2) + r3[i] * p3
        j0 = d8 + 4
    for j in range(j0, d):
        pj = v[j]
        r0 = M[j]
        for i in range(n):
            acc[i] += r0[i] * pj
