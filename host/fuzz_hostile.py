"""Hostile payloads for ``prc-host bench fuzz --hostile``: trees built to be costly.

Each generator returns raw msgpack bytes built by hand where ``msgpack.packb`` would refuse
or flatten them: thousands of nested containers, containers whose headers claim 2^32
entries, tens of thousands of ext values, long strings, invalid UTF-8, and "worst"
payloads just under the 256 KiB limit that maximise the work of a naive decoder. The
project's own decoder (``host.fuzz.judge``) says which cause each must be counted under.
"""

from __future__ import annotations

import random
import struct

from shared import protocol as P

LIMIT = P.MAX_MESSAGE_BYTES


def _arr_header(n: int) -> bytes:
    return b"\xdd" + struct.pack(">I", n)


def _map_header(n: int) -> bytes:
    return b"\xdf" + struct.pack(">I", n)


def _wrap_command(value: bytes) -> bytes:
    """``{"v": 1, "cmd": "set_config", "args": {"changes": VALUE}}`` with VALUE raw."""
    return b"\x83\xa1v\x01\xa3cmd\xaaset_config\xa4args\x81\xa7changes" + value


def _wrap_reference(value: bytes) -> bytes:
    """``{"v": 1, "start": 0, "samples": VALUE}`` with VALUE raw."""
    return b"\x83\xa1v\x01\xa5start\x00\xa7samples" + value


def worst(rng: random.Random) -> bytes:
    """One payload just under 256 KiB, of a kind chosen by ``rng``."""
    kind = rng.randrange(6)
    room = LIMIT - 64
    if kind == 0:  # ~87,000 fixext1 values
        n = room // 3
        body = _arr_header(n) + b"\xd4\x00\x00" * n
    elif kind == 1:  # ~262,000 nil / fixint values
        n = room
        body = _arr_header(n) + bytes([rng.choice((0xC0, 0x00, 0x7F))]) * n
    elif kind == 2:  # one long chain of one-byte nested arrays and maps
        n = room
        body = bytes(rng.choice((0x91, 0x81)) if i % 2 else 0x91 for i in range(n - 1)) + b"\x90"
    elif kind == 3:  # a map of ~40,000 short string keys
        n = room // 7
        body = _map_header(n) + b"".join(b"\xa4" + struct.pack(">H", i) + b"kk\x00"
                                         for i in range(n))
    elif kind == 4:  # ~130,000 empty maps
        n = room
        body = _arr_header(n) + b"\x80" * n
    else:  # ~26,000 floats
        n = room // 9
        body = _arr_header(n) + (b"\xcb" + struct.pack(">d", 1.5)) * n
    wrap = _wrap_reference if rng.random() < 0.5 else _wrap_command
    return wrap(body)[:LIMIT]


def tree(rng: random.Random) -> bytes:
    """One hostile tree: deep, wide, ext, lying headers, long or invalid strings."""
    kind = rng.randrange(10)
    if kind == 0:  # 990-deep nesting in a field
        body = b"\x91" * rng.randint(9, 990) + b"\x90"
    elif kind == 1:  # deep maps
        body = b"\x81\xa1k" * rng.randint(9, 990) + b"\x80"
    elif kind == 2:  # wide array of small ints
        n = rng.randint(257, 20_000)
        body = _arr_header(n) + b"\x01" * n
    elif kind == 3:  # every ext / fixext / timestamp type code
        code = rng.choice((0xD4, 0xD5, 0xD6, 0xD7, 0xD8))
        size = {0xD4: 1, 0xD5: 2, 0xD6: 4, 0xD7: 8, 0xD8: 16}[code]
        body = bytes([code, rng.randrange(256)]) + bytes(size)
        if rng.random() < 0.5:
            body = b"\xc7\x05" + bytes([rng.randrange(256)]) + bytes(5)
    elif kind == 4:  # an array/map32 header claiming 2^32 - 1 entries
        body = rng.choice((_arr_header, _map_header))(2 ** 32 - 1) + b"\x00" * 16
    elif kind == 5:  # str / bin header claiming more bytes than present
        body = rng.choice((b"\xdb", b"\xc6")) + struct.pack(">I", 10 ** 6) + b"x" * 32
    elif kind == 6:  # many small strings
        n = rng.randint(300, 5000)
        body = _arr_header(n) + b"\xa3abc" * n
    elif kind == 7:  # a string over the limit
        body = b"\xda" + struct.pack(">H", 5000) + b"x" * 5000
    elif kind == 8:  # invalid UTF-8 in a key
        body = b"\x81\xa2\xff\xfe\x01"
    else:  # a non-string key: a nested map as a key
        body = b"\x81\x81\xa1a\x01\x02"
    wrap = _wrap_reference if rng.random() < 0.5 else _wrap_command
    return wrap(body)


def oversize(rng: random.Random) -> bytes:
    """Above the protocol's limit but below zenoh's receive limit: counted ``too_large``."""
    return b"\x00" * rng.randint(LIMIT + 1, 500 * 1024)
