"""A bounded pre-scan of one msgpack value, before anything is decoded.

``msgpack.unpackb`` builds Python objects for everything it meets, so the cost of a message
grows with the number of values in it, not with its size: an array of 87,000 one-byte ext
values takes tens of milliseconds, and 1,000 nested arrays make error texts recurse. The
edge decodes on its control loop's thread, so every payload is first walked here, in
compiled code, without creating any object: its structure (exactly one value, no reserved
byte, no truncation, no trailing bytes) and its limits (nesting depth, number of values,
entries per container, string and bin lengths, no ext type). The walk stops at the first
limit crossed, so it costs at most ``max_objects`` steps whatever the payload.

Only a payload that passes is handed to ``msgpack.unpackb``, whose work is then bounded by
the same limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

# scan() results: OK, or the first limit crossed / structural fault found.
OK, TRUNCATED, RESERVED, TRAILING, DEPTH, OBJECTS, CONTAINER, STR, BIN, EXT = range(10)
REASONS = ("ok", "truncated", "reserved byte 0xc1", "trailing bytes after the value",
           "nested too deeply", "too many values", "container too long", "string too long",
           "bin too long", "ext types are not used by this protocol")


@dataclass(frozen=True)
class Limits:
    """What one message may contain."""

    max_depth: int = 8            #: containers nested in containers, the top level is 1
    max_objects: int = 1024       #: values in the message, containers and map keys included
    max_container: int = 256      #: entries of one array, or key/value pairs of one map
    max_str_bytes: int = 4096     #: bytes of one str
    max_bin_bytes: int = 65536    #: bytes of one bin


@njit(cache=True, nogil=True)
def _be(buf, i: int, n: int) -> int:
    v = 0
    for j in range(n):
        v = (v << 8) | buf[i + j]
    return v


@njit(cache=True, nogil=True)
def _scan(buf, max_depth: int, max_objects: int, max_container: int, max_str: int,
          max_bin: int) -> tuple:
    """``(code, offset)``: ``OK`` and the length of the value, or the first fault and where."""
    n = buf.shape[0]
    stack = np.empty(max_depth, dtype=np.int64)
    i = 0
    depth = 0          # open containers; stack[depth - 1] = values still expected in it
    objects = 0
    while True:
        if i >= n:
            return TRUNCATED, i
        objects += 1
        if objects > max_objects:
            return OBJECTS, i
        b = buf[i]
        count = -1     # > -1: a container of that many values opens
        skip = 0       # payload bytes after the header
        head = 1
        if b <= 0x7F or b >= 0xE0 or b == 0xC0 or b == 0xC2 or b == 0xC3:
            pass
        elif b <= 0x8F:
            count = 2 * (b & 0x0F)
            if (b & 0x0F) > max_container:
                return CONTAINER, i
        elif b <= 0x9F:
            count = b & 0x0F
            if count > max_container:
                return CONTAINER, i
        elif b <= 0xBF:
            skip = b & 0x1F
            if skip > max_str:
                return STR, i
        elif b == 0xC1:
            return RESERVED, i
        elif b == 0xC4 or b == 0xC5 or b == 0xC6 or b == 0xD9 or b == 0xDA or b == 0xDB:
            w = 1 if (b == 0xC4 or b == 0xD9) else (2 if (b == 0xC5 or b == 0xDA) else 4)
            if i + 1 + w > n:
                return TRUNCATED, i
            skip = _be(buf, i + 1, w)
            head = 1 + w
            if b <= 0xC6 and skip > max_bin:
                return BIN, i
            if b >= 0xD9 and skip > max_str:
                return STR, i
        elif (0xC7 <= b <= 0xC9) or (0xD4 <= b <= 0xD8):
            return EXT, i
        elif b == 0xCA:
            skip = 4
        elif b == 0xCB:
            skip = 8
        elif 0xCC <= b <= 0xCF:
            skip = 1 << (b - 0xCC)
        elif 0xD0 <= b <= 0xD3:
            skip = 1 << (b - 0xD0)
        else:  # 0xDC..0xDF: array16/32, map16/32
            w = 2 if (b == 0xDC or b == 0xDE) else 4
            if i + 1 + w > n:
                return TRUNCATED, i
            entries = _be(buf, i + 1, w)
            head = 1 + w
            if entries > max_container:
                return CONTAINER, i
            count = entries if b <= 0xDD else 2 * entries
        if i + head + skip > n:
            return TRUNCATED, i
        i += head + skip
        if count > 0:
            if depth >= max_depth:
                return DEPTH, i
            stack[depth] = count
            depth += 1
            continue
        if count == 0 and depth >= max_depth:  # an empty container counts as a level
            return DEPTH, i
        # One value finished: close every container it completes.
        while depth > 0:
            stack[depth - 1] -= 1
            if stack[depth - 1] > 0:
                break
            depth -= 1
        if depth == 0:
            return (OK if i == n else TRAILING), i


def scan(payload: bytes | memoryview, limits: Limits) -> tuple[int, int]:
    """Walk one msgpack value: ``(code, offset)``, ``code`` one of ``OK`` .. ``EXT``.

    ``offset`` is where the walk stopped (the byte of the value at fault). The payload is
    read in place, never copied.
    """
    if not payload:
        return TRUNCATED, 0
    buf = np.frombuffer(payload, dtype=np.uint8)
    code, offset = _scan(buf, limits.max_depth, limits.max_objects, limits.max_container,
                         limits.max_str_bytes, limits.max_bin_bytes)
    return int(code), int(offset)
