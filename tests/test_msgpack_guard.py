"""The bounded pre-scan of msgpack payloads: it accepts exactly one well-formed value within
the limits, stops at the first limit crossed, and never lets an error text grow."""

from __future__ import annotations

import random

import msgpack
import pytest

from prc_control.shared import msgpack_guard as G
from prc_control.shared import protocol as P
from prc_control.shared.text import brief, name_list

WIDE = G.Limits(max_depth=16, max_objects=10 ** 6, max_container=10 ** 6,
                max_str_bytes=10 ** 6, max_bin_bytes=10 ** 6)


def _tree(rng: random.Random, depth: int = 0):
    kinds = 9 if depth < 6 else 7
    k = rng.randrange(kinds)
    if k == 0:
        return None
    if k == 1:
        return rng.random() < 0.5
    if k == 2:
        return rng.randint(-2 ** 63, 2 ** 64 - 1)
    if k == 3:
        return rng.uniform(-1e300, 1e300)
    if k == 4:
        return "é" * rng.randint(0, 300)
    if k == 5:
        return bytes(rng.randint(0, 70_000) if rng.random() < 0.05 else rng.randint(0, 300))
    if k == 6:
        return rng.randint(-40, 200)
    if k == 7:
        return [_tree(rng, depth + 1) for _ in range(rng.randint(0, 20))]
    return {str(i): _tree(rng, depth + 1) for i in range(rng.randint(0, 20))}


def test_every_well_formed_value_passes_and_every_cut_of_it_fails():
    rng = random.Random(7)
    for _ in range(1500):
        raw = msgpack.packb(_tree(rng), use_bin_type=True)
        assert G.scan(raw, WIDE) == (G.OK, len(raw))
        assert G.scan(raw + b"\x00", WIDE)[0] == G.TRAILING
        if len(raw) > 1:
            assert G.scan(raw[:rng.randrange(1, len(raw))], WIDE)[0] == G.TRUNCATED


@pytest.mark.parametrize("payload,code", [
    (b"", G.TRUNCATED),
    (b"\xc1", G.RESERVED),
    (b"\x91" * 8 + b"\x00", G.OK),           # eight levels: the limit
    (b"\x91" * 9 + b"\x00", G.DEPTH),
    (b"\x91" * 8 + b"\x90", G.DEPTH),         # an empty container is a level too
    (b"\xd4\x00\x00", G.EXT),
    (b"\xc7\x01\x05\x00", G.EXT),
    (b"\xd6\xff" + bytes(4), G.EXT),          # a msgpack timestamp
    (b"\xdd\xff\xff\xff\xff", G.CONTAINER),   # array32 claiming 2^32 - 1 values
    (b"\xdf\x00\x00\x01\x01", G.CONTAINER),   # map32 of 257 pairs
    (b"\xdb\x00\x00\x10\x01" + bytes(4097), G.STR),
    (b"\xc6\x00\x00\x00\x10", G.TRUNCATED),   # bin claiming more bytes than there are
])
def test_limits_and_faults_are_named(payload, code):
    assert G.scan(payload, G.Limits())[0] == code


def test_a_payload_of_many_values_stops_at_the_object_limit():
    flat = b"\xdc" + (200).to_bytes(2, "big") + b"\x90" * 200
    nested = b"\x9f" * 5 + b"\xc0" * 20
    lim = G.Limits(max_objects=100)
    code, offset = G.scan(b"\x95" + flat * 5, lim)
    assert code == G.OBJECTS and offset < 110 * 3
    assert G.scan(nested, G.Limits(max_objects=10))[0] == G.OBJECTS


def test_the_edge_limits_admit_the_largest_valid_messages():
    changes = {"controller": {k: 1.0 for k in [f"k{i}" for i in range(30)]},
               "supervisor": {f"s{i}": 1 for i in range(20)}}
    payload = P.encode_command("set_config", changes=changes)
    assert G.scan(payload, P.EDGE_LIMITS)[0] == G.OK
    big = P.encode_reference(0, [0.0] * P.MAX_REFERENCE_SAMPLES, P.MAX_REFERENCE_SAMPLES)
    assert G.scan(big, P.EDGE_LIMITS)[0] == G.OK


def test_error_texts_stay_short_whatever_the_value():
    deep: list = []
    for _ in range(5000):
        deep = [deep]
    for value in (deep, "x" * 10 ** 6, b"\x00" * 10 ** 6, {str(i): i for i in range(10 ** 5)},
                  10 ** 400, 1.5, None, object()):
        assert len(brief(value)) <= 48
    assert len(name_list(f"key{i}" * 100 for i in range(10 ** 4))) < 300


def test_config_errors_do_not_recurse_or_grow():
    from prc_control.edge.runtime.config import defaults, merge

    deep: list = []
    for _ in range(3000):
        deep = [deep]
    problems = merge(defaults(), {"controller": {"kp": deep, **{f"x{i}": 1 for i in range(500)}}})
    assert len(problems) <= 11 and all(len(p) < 400 for p in problems)
