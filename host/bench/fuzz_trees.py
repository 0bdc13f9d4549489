"""Payloads for ``prc-host bench fuzz``: hostile msgpack trees written byte by byte, the
worst 256 KiB structures, oversize payloads and the flood.

Each generator takes a ``random.Random`` (everything is reproducible from the seed) and a
topic (``reference`` or ``command``) and returns ``(payload, intended cause)``: the cause
docs/protocol.md's decoding rules and the decoder limits of ``shared.protocol`` assign.
A hostile value always goes *last* into its envelope (a valid-looking message around it),
so a header that claims more than is there runs off the end of the payload. The fuzzer
still sends what ``host.fuzz.judge`` (the decoder) says; the tests check both agree.
"""

from __future__ import annotations

import math
import random
import struct

from prc_control.shared import protocol as P

MAX_BYTES = P.MAX_MESSAGE_BYTES
DEPTH = getattr(P, "MAX_DEPTH", 8)
OBJECTS = getattr(P, "MAX_OBJECTS", 1024)
LEN = getattr(P, "MAX_CONTAINER_LEN", 256)
STR = getattr(P, "MAX_STR_BYTES", 4096)
BIN = getattr(P, "MAX_BIN_BYTES", 65536)
TOPICS = ("reference", "command")
TRANSPORT_SAFE = 500_000   #: below zenoh's rx max_message_size (524288): always delivered
FLOOD_BYTES = 64 * 2 ** 20

# ---- raw msgpack -------------------------------------------------------------------------
_U16, _U32 = struct.Struct(">H").pack, struct.Struct(">I").pack
NIL = b"\xc0"
_FIXINT = bytes(range(128)) * 2                         # byte -> positive fixint
_LETTER = bytes(97 + b % 26 for b in range(256))        # byte -> a..z


def arr(n: int) -> bytes:
    return bytes([0x90 | n]) if n < 16 else b"\xdc" + _U16(n) if n < 65536 else \
        b"\xdd" + _U32(n)


def fmap(n: int) -> bytes:
    return bytes([0x80 | n]) if n < 16 else b"\xde" + _U16(n) if n < 65536 else \
        b"\xdf" + _U32(n)


def s(text: str | bytes) -> bytes:
    b = text.encode() if isinstance(text, str) else text
    n = len(b)
    head = bytes([0xa0 | n]) if n < 32 else b"\xd9" + bytes([n]) if n < 256 else \
        b"\xda" + _U16(n) if n < 65536 else b"\xdb" + _U32(n)
    return head + b


def bn(b: bytes) -> bytes:
    n = len(b)
    return (b"\xc4" + bytes([n]) if n < 256 else b"\xc5" + _U16(n) if n < 65536 else
            b"\xc6" + _U32(n)) + b


def ext(code: int, data: bytes, width: int = 0) -> bytes:
    """An ext value; ``width`` 8/16/32 forces ext8/16/32 even where a fixext would fit."""
    n, t = len(data), bytes([code & 0xff])
    fix = {1: 0xd4, 2: 0xd5, 4: 0xd6, 8: 0xd7, 16: 0xd8}
    if not width and n in fix:
        return bytes([fix[n]]) + t + data
    width = width or (8 if n < 256 else 16 if n < 65536 else 32)
    head = b"\xc7" + bytes([n]) if width == 8 else b"\xc8" + _U16(n) if width == 16 else \
        b"\xc9" + _U32(n)
    return head + t + data


def _key(i: int, width: int = 4) -> bytes:
    """A distinct short str key per ``i`` (base 36)."""
    digits = "0123456789abcdefghijklmnopqrstuvwxyz"
    out = ""
    for _ in range(width):
        i, r = divmod(i, 36)
        out += digits[r]
    return s(out)


V1 = s("v") + b"\x01"
SAMPLE = bn(struct.pack("<d", 20.0))
#: every envelope ends where the hostile value goes
PREFIX = {
    "reference": {
        "start": fmap(3) + V1 + s("samples") + SAMPLE + s("start"),
        "samples": fmap(3) + V1 + s("start") + b"\x00" + s("samples"),
        "end": fmap(4) + V1 + s("start") + b"\x00" + s("samples") + SAMPLE + s("end"),
    },
    "command": {
        "changes": fmap(3) + V1 + s("cmd") + s("set_config") + s("args") + fmap(1)
        + s("changes") + fmap(1) + s("controller"),
        "kp": fmap(3) + V1 + s("cmd") + s("set_gains") + s("args") + fmap(1) + s("kp"),
        "cmd": fmap(2) + V1 + s("cmd"),
    },
}
#: where a value whose first failure must be its type can go (set_config's changes pass
#: the decoder; a set_method method that is not a name is a range error)
TYPED = {"reference": ("start", "samples", "end"), "command": ("kp", "cmd")}


def wrap(rng: random.Random, topic: str, value: bytes, top: bool = True) -> bytes:
    """``value`` inside a random envelope of ``topic`` (or alone, one time in five)."""
    if top and rng.random() < 0.2:
        return value
    return rng.choice(list(PREFIX[topic].values())) + value


# ---- hostile trees (each violates a limit by a margin: the first failure is msgpack's) --
def h_deep(rng, topic):
    d = 990 if rng.random() < 0.3 else rng.randint(2 * DEPTH, 990)
    unit = rng.choice([b"\x91", b"\x81" + s("a"), None])
    tree = unit * d if unit else b"".join(rng.choice((b"\x91", b"\x81\xa1k")) for _ in range(d))
    return wrap(rng, topic, tree + NIL), "malformed"


def h_wide(rng, topic):
    kind = rng.randrange(4)
    if kind == 0:   # fixints
        n = rng.randint(LEN + 44, 60_000)
        value = arr(n) + rng.randbytes(n).translate(_FIXINT)
    elif kind == 1:  # one-byte ext values
        n = rng.randint(LEN + 44, 60_000)
        value = arr(n) + b"\xd4\x00\x00" * n
    elif kind == 2:  # distinct short keys
        n = rng.randint(LEN + 44, 20_000)
        value = fmap(n) + b"".join(_key(i) + NIL for i in range(n))
    else:            # one key, repeated
        n = rng.randint(LEN + 44, 60_000)
        value = fmap(n) + (s("a") + NIL) * n
    return wrap(rng, topic, value), "malformed"


EXT_KINDS = (  # (name, builder): every fixext, ext8/16/32 and timestamp form
    ("fixext1", lambda r: ext(r.randrange(128), r.randbytes(1))),
    ("fixext2", lambda r: ext(r.randrange(128), r.randbytes(2))),
    ("fixext4", lambda r: ext(r.randrange(-128, 128), r.randbytes(4))),
    ("fixext8", lambda r: ext(r.randrange(-128, 128), r.randbytes(8))),
    ("fixext16", lambda r: ext(r.randrange(-128, 128), r.randbytes(16))),
    ("ext8", lambda r: ext(r.randrange(-128, 128), r.randbytes(r.choice((0, 3, 17, 255))))),
    ("ext16", lambda r: ext(r.randrange(-128, 128), r.randbytes(r.randint(0, 2000)), 16)),
    ("ext32", lambda r: ext(r.randrange(-128, 128), r.randbytes(r.randint(0, 64)), 32)),
    ("timestamp32", lambda r: ext(-1, r.randbytes(4))),
    ("timestamp64", lambda r: ext(-1, r.randbytes(8))),
    ("timestamp96", lambda r: ext(-1, r.randbytes(12))),
    ("timestamp_bad", lambda r: ext(-1, r.randbytes(r.choice((0, 1, 5, 16))), 8)),
)


def h_ext(rng, topic):
    _, build = rng.choice(EXT_KINDS)
    value = build(rng)
    if rng.random() < 0.3:  # inside a container
        value = rng.choice((arr(2) + NIL + value, fmap(1) + s("x") + value))
    return wrap(rng, topic, value), "malformed"


CLAIMS = (b"\xdd\xff\xff\xff\xff", b"\xdf\xff\xff\xff\xff", b"\xdd\x7f\xff\xff\xff",
          b"\xdc\xff\xff", b"\xde\xff\xff", b"\xdb\xff\xff\xff\xff", b"\xda\xff\xff",
          b"\xd9\xff", b"\xc6\xff\xff\xff\xff", b"\xc5\xff\xff", b"\xc4\xff",
          b"\xc9\xff\xff\xff\xff\x01", b"\xc8\xff\xff\x01", b"\xc7\xff\x01")


def h_claim(rng, topic):
    """A header claiming 2^32-1 entries or bytes, followed by a few bytes."""
    value = rng.choice(CLAIMS) + rng.randbytes(rng.randint(0, 16)).translate(_FIXINT)
    return wrap(rng, topic, value), "malformed"


def h_strings(rng, topic):
    kind = rng.randrange(3)
    if kind == 0:    # many small strings in one array
        n = rng.randint(LEN + 44, 5000)
        value = arr(n) + b"".join(s(rng.randbytes(rng.randint(0, 6)).translate(_LETTER))
                                  for _ in range(n))
    elif kind == 1:  # every container within its limit, too many values in all
        per = LEN * 3 // 4
        k = math.ceil(1.5 * OBJECTS / per)
        value = fmap(k) + b"".join(_key(i) + arr(per) + s("ab") * per for i in range(k))
    else:            # one string too long
        value = s(rng.randbytes(rng.randint(STR + 904, 60_000)).translate(_LETTER))
    return wrap(rng, topic, value), "malformed"


BAD_UTF8 = (b"\xff", b"\x80", b"\xc0\x80", b"\xed\xa0\x80", b"\xe2\x82", b"\xf8\x88\x80\x80\x80",
            b"\xf4\x90\x80\x80")


def h_utf8(rng, topic):
    bad = s(b"ab" + rng.choice(BAD_UTF8) + b"cd")
    kind = rng.randrange(3)
    if kind == 0:
        return wrap(rng, topic, bad), "malformed"
    if kind == 1:    # as a key
        return wrap(rng, topic, fmap(1) + bad + NIL), "malformed"
    return fmap(2) + V1 + bad + NIL, "malformed"  # as a top-level key


BAD_KEYS = (b"\x01", b"\xff", NIL, b"\xc3", b"\xcb" + struct.pack(">d", 1.5), arr(1) + NIL,
            fmap(1) + s("a") + NIL, fmap(1) + fmap(1) + s("k") + NIL + NIL, ext(1, b"x"))


def h_keys(rng, topic):
    """Map keys that are not strings: ints, nil, bool, float, arrays, (nested) maps, ext."""
    key = rng.choice(BAD_KEYS)
    if rng.random() < 0.5:
        return fmap(2) + V1 + key + NIL, "malformed"
    return wrap(rng, topic, fmap(1) + key + NIL), "malformed"


def h_long_bin(rng, topic):
    """A bin over its limit (``malformed``); with the limit at the payload's own size, a
    reference of more than 8192 samples (``length``) or a bin gain (``type``)."""
    if BIN + 8 < MAX_BYTES - 64:
        value = bn(rng.randbytes(rng.randint(BIN + 8, min(200_000, MAX_BYTES - 64))))
        return PREFIX[topic]["samples" if topic == "reference" else "kp"] + value, "malformed"
    value = bn(bytes(8 * rng.randint(P.MAX_REFERENCE_SAMPLES + 1, 30_000)))
    if topic == "reference":
        return PREFIX[topic]["samples"] + value, "length"
    return PREFIX[topic]["kp"] + value, "type"


def h_broken(rng, topic):
    kind = rng.randrange(3)
    if kind == 0:    # a reserved byte deep in a small tree
        return wrap(rng, topic, arr(3) + NIL + arr(2) + arr(1) + b"\xc1" + NIL + NIL), "malformed"
    if kind == 1:    # a complete valid message, then more
        msg = P.encode_reference(0, [20.0]) if topic == "reference" else \
            P.encode_command("status")
        return msg + rng.choice((NIL, b"\x00", arr(0), b"\xc1")), "malformed"
    tree = arr(LEN + 44) + b"".join(arr(2) + NIL + s("abc") for _ in range(LEN + 44))
    return wrap(rng, topic, tree[:rng.randrange(len(tree))]), "malformed"


def under_limits(rng, depth: int = 3, budget: list | None = None) -> bytes:
    """A tree within every limit: <= 3 deep, <= 40 wide, <= 300 values, short valid strings."""
    budget = [300] if budget is None else budget
    budget[0] -= 1
    if depth == 0 or budget[0] < 4 or rng.random() < 0.3:
        return rng.choice((NIL, b"\x07", b"\xc3", b"\xcb" + struct.pack(">d", 2.5),
                           s(rng.randbytes(rng.randint(0, 20)).translate(_LETTER)),
                           bn(rng.randbytes(rng.randint(0, 20)))))
    as_map = rng.random() < 0.5
    items = []
    for i in range(rng.randint(0, 40)):
        if budget[0] < 4:
            break
        budget[0] -= as_map
        items.append((_key(i) if as_map else b"") + under_limits(rng, depth - 1, budget))
    return (fmap if as_map else arr)(len(items)) + b"".join(items)


def h_under(rng, topic):
    """Control: a container within every limit where a number or bin belongs -> ``type``."""
    value = (arr(1) if rng.random() < 0.5 else fmap(1) + s("a")) + under_limits(rng)
    return PREFIX[topic][rng.choice(TYPED[topic])] + value, "type"


HOSTILE = {"deep": h_deep, "wide": h_wide, "ext": h_ext, "claim": h_claim,
           "strings": h_strings, "utf8": h_utf8, "keys": h_keys, "long_bin": h_long_bin,
           "broken": h_broken, "under_limits": h_under}


# ---- the worst 256 KiB structures: the most values per byte, each costly to build -------
def _cols(n: int, head: bytes, *cols: bytes) -> bytes:
    """``n`` units of ``len(head) + len(cols)`` bytes: the head, then one byte of each col."""
    w = len(head) + len(cols)
    buf = bytearray(w * n)
    for j, b in enumerate(head):
        buf[j::w] = bytes([b]) * n
    for j, col in enumerate(cols):
        buf[len(head) + j::w] = col
    return bytes(buf)


def _rand_floats(rng, n):
    return b"".join(b"\xcb" + struct.pack(">d", rng.uniform(-1e6, 1e6)) for _ in range(n))


WORST = {  # name: (bytes per value, builder of n values (after the container header))
    "fixext1_array": (3, lambda r, n: _cols(n, b"\xd4", r.randbytes(n).translate(_FIXINT),
                                            r.randbytes(n))),
    "nil_array": (1, lambda r, n: NIL * n),
    "fixint_array": (1, lambda r, n: r.randbytes(n).translate(_FIXINT)),
    "empty_arrays": (1, lambda r, n: b"\x90" * n),
    "empty_maps": (1, lambda r, n: b"\x80" * n),
    "timestamps": (6, lambda r, n: _cols(n, b"\xd6\xff", *(r.randbytes(n) for _ in range(4)))),
    "tiny_strings": (2, lambda r, n: _cols(n, b"\xa1", r.randbytes(n).translate(_LETTER))),
    "tiny_maps": (4, lambda r, n: b"\x81\xa1a\xc0" * n),
    "floats": (9, _rand_floats),
    "late_bad_utf8": (2, lambda r, n: b"\xa1a" * (n - 1) + b"\xa1\xff"),
    "small_trees": (16, lambda r, n: (b"\x9f" + NIL * 15) * n),
    "empty_bins": (2, lambda r, n: b"\xc4\x00" * n),
    "key_map": (6, None),
    "utf8_in_limits": (1, None),
    "bin_in_limits": (1, None),
    "dup_key_map": (3, None),
    "deep_262k": (1, None),
}


_KEYS: list[bytes] = []


def _key_block(n: int) -> bytes:
    """``n`` distinct 4-character keys, each followed by nil (6 bytes a pair), cached."""
    if not _KEYS or len(_KEYS[0]) < 6 * n:
        _KEYS[:] = [b"".join(_key(i) + NIL for i in range(max(n, 50_000)))]
    return _KEYS[0][:6 * n]


def worst(rng: random.Random, topic: str, name: str) -> tuple[bytes, str]:
    """A payload of ``name``'s structure, 0-32 bytes under 256 KiB."""
    top = rng.random() < 0.5
    prefix = b"" if top else PREFIX[topic]["start" if topic == "reference" else
                                           rng.choice(("kp", "changes"))]
    budget = MAX_BYTES - rng.randint(0, 32) - len(prefix)
    unit, build = WORST[name]
    n = (budget - 5) // unit
    if name == "key_map":      # ~43,000 distinct 4-character keys
        value = fmap(n) + _key_block(n)
    elif name == "utf8_in_limits":  # passes the pre-scan: 63 strings of 4095 bytes to decode
        k = (budget - 3) // (3 + 4095)
        value = arr(1) + arr(k) + (s("\u20ac" * 1365)) * k
        prefix = PREFIX[topic][rng.choice(TYPED[topic])]
        return prefix + value, "type"
    elif name == "bin_in_limits":  # passes the pre-scan: one bin of ~256 KiB to copy
        prefix = PREFIX[topic]["samples" if topic == "reference" else "kp"]
        value = bn(bytes((MAX_BYTES - len(prefix) - 5) // 8 * 8))
        return prefix + value, "length" if topic == "reference" else "type"
    elif name == "dup_key_map":
        value = fmap(n) + b"\xa1a\xc0" * n
    elif name == "deep_262k":  # one-byte arrays nested ~262,000 deep
        value = b"\x91" * (budget - 1) + NIL
    else:
        value = arr(n) + build(rng, n)
    return prefix + value, "malformed"


# ---- oversize -----------------------------------------------------------------------------
def padded(topic: str, size: int, claim: bool = True) -> bytes:
    """A valid-looking message of exactly ``size`` bytes: a bin (samples / kp) fills it."""
    prefix = PREFIX[topic]["samples" if topic == "reference" else "kp"]
    data = size - len(prefix) - 5
    return prefix + b"\xc6" + _U32(data if claim else 8) + bytes(data)


def oversize(rng: random.Random, topic: str, i: int) -> tuple[bytes, str, bool]:
    """``(payload, "too_large", certain)``: certain unless above the transport's limit
    (every tenth is ~1 MB: zenoh may deliver it or drop it)."""
    if i % 10 == 9:
        return padded(topic, 2 ** 20 + rng.randint(0, 4096)), "too_large", False
    size = MAX_BYTES + 1 if i % 3 == 0 else rng.randint(MAX_BYTES + 2, TRANSPORT_SAFE)
    kind = rng.randrange(3)
    if kind == 0:
        payload = padded(topic, size, claim=rng.random() < 0.5)
    elif kind == 1:  # a worst structure, too big
        payload = (arr(size // 3) + b"\xd4\x00\x00" * (size // 3) + b"\x00" * 8)[:size]
    else:
        payload = rng.randbytes(size)
    return payload, "too_large", True


# ---- streams: (topic, payload, intended cause or None, recipe, certain) -----------------
def hostile_items(seed: int):
    rng, names = random.Random(seed), list(HOSTILE)
    for i in range(2 ** 62):
        topic, name = TOPICS[i % 2], names[(i // 2) % len(names)]
        payload, cause = HOSTILE[name](rng, topic)
        yield topic, payload, cause, name, True


def worst_items(seed: int):
    rng, names = random.Random(seed), list(WORST)
    for i in range(2 ** 62):
        topic, name = TOPICS[i % 2], names[(i // 2) % len(names)]
        payload, cause = worst(rng, topic, name)
        yield topic, payload, cause, name, True


def oversize_items(seed: int):
    rng = random.Random(seed)
    for i in range(2 ** 62):
        topic = TOPICS[i % 2]
        payload, cause, certain = oversize(rng, topic, i // 2)
        yield topic, payload, cause, "over_1mb" if not certain else "over_256k", certain
