"""The strict decoders of shared/protocol.py: fuzzing, round trips, every rejection cause."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from prc_control.shared import protocol as P

DECODERS = (P.decode_reference, P.decode_command, P.decode_telemetry, P.decode_reply,
            P.decode_status)

# Anything msgpack can carry, nested a few levels, with the protocol's own words as
# likely keys so the fuzzer gets past the first checks.
WORDS = st.sampled_from(["v", "cmd", "args", "start", "samples", "end", "seq", "fields", "n",
                         "rows", "ok", "result", "error", "cause", "kp", "kd", "method",
                         "changes", "quick", *P.COMMANDS, *P.METHODS])
SCALARS = (st.none() | st.booleans() | st.integers(-2 ** 63, 2 ** 64 - 1) | st.floats()
           | st.text(max_size=8) | st.binary(max_size=64) | WORDS)
VALUES = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(WORDS | st.text(max_size=4), inner, max_size=5),
                      max_leaves=12)


def pack(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def check_only_protocol_errors(payload: bytes) -> None:
    for decode in DECODERS:
        try:
            decode(payload)
        except P.ProtocolError as exc:
            assert exc.cause in P.CAUSES


@settings(max_examples=400, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=300))
def test_random_bytes_raise_nothing_but_protocol_errors(payload):
    check_only_protocol_errors(payload)


@settings(max_examples=400, suppress_health_check=[HealthCheck.too_slow])
@given(VALUES)
def test_random_msgpack_values_raise_nothing_but_protocol_errors(obj):
    check_only_protocol_errors(pack(obj))


@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(WORDS, VALUES, max_size=5), st.sampled_from(P.COMMANDS),
       st.dictionaries(WORDS, VALUES, max_size=3))
def test_random_maps_with_version_raise_nothing_but_protocol_errors(extra, cmd, args):
    check_only_protocol_errors(pack({"v": 1, **extra}))
    check_only_protocol_errors(pack({"v": 1, "cmd": cmd, "args": args}))


@settings(max_examples=200)
@given(st.integers(0, P.MAX_INDEX - P.MAX_REFERENCE_SAMPLES),
       st.lists(st.floats(-360, 360), min_size=1, max_size=300),
       st.integers(0, 1000) | st.none())
def test_reference_round_trip(start, samples, extra):
    end = None if extra is None else start + len(samples) + extra
    chunk = P.decode_reference(P.encode_reference(start, np.array(samples), end))
    assert chunk.start == start and chunk.end == end
    assert chunk.samples.dtype == np.dtype("<f8")
    np.testing.assert_array_equal(chunk.samples, np.array(samples))


@settings(max_examples=100)
@given(st.integers(0, 2 ** 40), st.integers(0, 50), st.integers(1, 30))
def test_telemetry_round_trip(seq, n, width):
    fields = tuple(f"f{i}" for i in range(width))
    rows = np.arange(n * width, dtype=np.float64).reshape(n, width) * 0.5
    got_seq, got_fields, got_rows = P.decode_telemetry(P.encode_telemetry(seq, fields, rows))
    assert (got_seq, got_fields) == (seq, list(fields))
    np.testing.assert_array_equal(got_rows, rows)


VALID_COMMANDS = [("status", {}), ("arm", {}), ("start", {}), ("stop", {}), ("disarm", {}),
                  ("reset", {}), ("get_config", {}), ("set_gains", {"kp": 0.02}),
                  ("set_gains", {"kp": 0.0, "kd": 1e-4}), ("set_method", {"method": "esn"}),
                  ("set_method", {"method": "pd", "kp": 1, "kd": 0}),
                  ("set_config", {"changes": {"controller": {"kp": 0.02}}}),
                  ("bench", {}), ("bench", {"quick": False})]


@pytest.mark.parametrize("cmd,args", VALID_COMMANDS)
def test_command_round_trip(cmd, args):
    got_cmd, got_args = P.decode_command(P.encode_command(cmd, **args))
    expected = {k: float(v) if k in ("kp", "kd") else v for k, v in args.items()}
    if cmd == "bench":
        expected.setdefault("quick", True)
    assert (got_cmd, got_args) == (cmd, expected)
    # "args" may be left out when empty
    if not args:
        assert P.decode_command(pack({"v": 1, "cmd": cmd}))[0] == cmd


def test_reply_and_status_round_trip():
    assert P.decode_reply(P.encode_reply(True, {"state": "ARMED"})) == {
        "v": 1, "ok": True, "result": {"state": "ARMED"}}
    assert P.decode_reply(P.encode_reply(False, error="no", cause="range")) == {
        "v": 1, "ok": False, "error": "no", "cause": "range"}
    assert P.decode_status(P.encode_status({"state": "VENTED", "cycle": 3})) == {
        "v": 1, "state": "VENTED", "cycle": 3}


def ref(**msg) -> bytes:
    return pack({"v": 1, "start": 0, "samples": np.zeros(4).tobytes(), **msg})


def cmd(name, **args) -> bytes:
    return pack({"v": 1, "cmd": name, "args": args})


TOO_BIG = b"\xc6" + (P.MAX_MESSAGE_BYTES).to_bytes(4, "big") + bytes(P.MAX_MESSAGE_BYTES)

# (decoder, payload, expected cause): one crafted message per way to be rejected.
CRAFTED = [
    (P.decode_command, b"\xc1", "malformed"),                       # reserved byte
    (P.decode_command, b"\x82\xa1v\x01", "malformed"),               # truncated map
    (P.decode_command, pack({"v": 1}) + b"\x00", "malformed"),       # trailing bytes
    (P.decode_reference, TOO_BIG, "too_large"),
    (P.decode_command, pack({"cmd": "status"}), "schema_version"),
    (P.decode_command, pack({"v": 2, "cmd": "status"}), "schema_version"),
    (P.decode_telemetry, pack({"v": "1"}), "schema_version"),
    (P.decode_command, pack([1, "status"]), "type"),                 # not a map
    (P.decode_command, pack({"v": 1, "cmd": 5}), "type"),
    (P.decode_command, pack({"v": 1, "cmd": "stop", "args": []}), "type"),
    (P.decode_command, cmd("set_gains", kp="0.1"), "type"),
    (P.decode_command, cmd("set_gains", kp=True), "type"),
    (P.decode_command, cmd("set_config", changes=[1]), "type"),
    (P.decode_command, cmd("bench", quick=1), "type"),
    (P.decode_reference, ref(start=1.5), "type"),
    (P.decode_reference, ref(samples=[1.0, 2.0]), "type"),
    (P.decode_telemetry, pack({"v": 1, "seq": 0, "fields": "ab", "n": 0, "rows": b""}), "type"),
    (P.decode_command, pack({"v": 1, "cmd": "status", "extra": 1}), "unknown_field"),
    (P.decode_command, cmd("stop", force=True), "unknown_field"),
    (P.decode_reference, ref(stride=2), "unknown_field"),
    (P.decode_command, pack({"v": 1, "args": {}}), "missing_field"),
    (P.decode_command, cmd("set_method"), "missing_field"),
    (P.decode_reference, pack({"v": 1, "start": 0}), "missing_field"),
    (P.decode_telemetry, pack({"v": 1, "seq": 0, "n": 0, "rows": b""}), "missing_field"),
    (P.decode_reply, pack({"v": 1, "result": {}}), "missing_field"),
    (P.decode_reference, ref(start=-1), "range"),
    (P.decode_reference, ref(start=P.MAX_INDEX + 1), "range"),
    (P.decode_reference, ref(end=3), "range"),                       # end < start + n
    (P.decode_reference, ref(end=0), "range"),
    (P.decode_reference, ref(samples=np.array([0.0, 361.0]).tobytes()), "range"),
    (P.decode_command, cmd("set_gains", kp=-0.1), "range"),
    (P.decode_command, cmd("set_gains", kd=2e6), "range"),
    (P.decode_command, cmd("set_method", method="rnn"), "range"),
    (P.decode_telemetry, pack({"v": 1, "seq": -1, "fields": [], "n": 0, "rows": b""}), "range"),
    (P.decode_reference, ref(samples=np.array([0.0, math.nan]).tobytes()), "non_finite"),
    (P.decode_reference, ref(samples=np.array([math.inf]).tobytes()), "non_finite"),
    (P.decode_command, cmd("set_gains", kp=math.inf), "non_finite"),
    (P.decode_command, cmd("set_method", method="pd", kd=math.nan), "non_finite"),
    (P.decode_reference, ref(samples=bytes(7)), "length"),
    (P.decode_reference, ref(samples=b""), "length"),
    (P.decode_reference, ref(samples=np.zeros(P.MAX_REFERENCE_SAMPLES + 1).tobytes()), "length"),
    (P.decode_telemetry, pack({"v": 1, "seq": 0, "fields": ["a", "b"], "n": 2,
                               "rows": bytes(24)}), "length"),
    (P.decode_command, cmd("fly"), "unknown_command"),
    # Found by hostile traffic: each of these once killed or stalled the edge.
    (P.decode_command, cmd("set_gains", v=1), "unknown_field"),      # `v` inside args
    (P.decode_command, cmd("start", v=None), "unknown_field"),
    (P.decode_command, cmd("set_config", changes={"controller": 5}), "type"),
    (P.decode_command, cmd("set_method", method=["prc"]), "type"),
    (P.decode_command, b"\x83\xa1v\x01\xa3cmd\xa6status\xa4args" + b"\x91" * 990 + b"\x90",
     "malformed"),                                                    # 990 levels deep
    (P.decode_reference, b"\xdd" + (87_000).to_bytes(4, "big") + b"\xd4\x00\x00" * 87_000,
     "malformed"),                                                    # 87,000 ext values
    (P.decode_command, pack({"v": 1, "cmd": "status", "args": {"k": list(range(300))}}),
     "malformed"),                                                    # a container too long
    (P.decode_command, pack({"v": 1, "cmd": "x" * 5000}), "malformed"),  # a string too long
]

# Not a decoder's cause: the edge's own failure handling a message (bridge.py).
EDGE_ONLY_CAUSES = {"internal"}


@pytest.mark.parametrize("decode,payload,cause", CRAFTED,
                         ids=[f"{c}-{i}" for i, (_, _, c) in enumerate(CRAFTED)])
def test_each_rejection_cause(decode, payload, cause):
    with pytest.raises(P.ProtocolError) as exc:
        decode(payload)
    assert exc.value.cause == cause
    assert str(exc.value).startswith(f"{cause}: ")


def test_every_cause_is_exercised():
    assert {c for _, _, c in CRAFTED} == set(P.CAUSES) - EDGE_ONLY_CAUSES


def test_reference_range_follows_the_edge_limits():
    payload = P.encode_reference(0, np.array([-5.0, 80.0]))
    P.decode_reference(payload, -10.0, 90.0)
    with pytest.raises(P.ProtocolError, match="range"):
        P.decode_reference(payload, 0.0, 90.0)


def test_limits_are_the_documented_ones():
    assert P.MAX_MESSAGE_BYTES == 262144 and P.MAX_REFERENCE_SAMPLES == 8192
    assert P.MAX_INDEX == 2 ** 53 and P.SCHEMA_VERSION == 1
    # the largest reference chunk fits in one message
    big = P.encode_reference(P.MAX_INDEX - P.MAX_REFERENCE_SAMPLES,
                             np.zeros(P.MAX_REFERENCE_SAMPLES), P.MAX_INDEX)
    assert len(big) < P.MAX_MESSAGE_BYTES
    assert P.decode_reference(big).samples.shape == (P.MAX_REFERENCE_SAMPLES,)


@pytest.mark.parametrize("prefix,device", [("prc", "edge/1"), ("prc", ""), ("prc", "a*"),
                                           ("prc//x", "d"), ("", "d"), ("prc", "dev 1")])
def test_keys_refuse_chunks_that_are_not_names(prefix, device):
    with pytest.raises(ValueError):
        P.Keys(prefix, device)


def test_key_layout():
    k = P.Keys("lab/rig-2", "edge_1")
    assert (k.reference, k.telemetry, k.status, k.command, k.alive) == (
        "lab/rig-2/edge_1/reference", "lab/rig-2/edge_1/telemetry", "lab/rig-2/edge_1/status",
        "lab/rig-2/edge_1/command", "lab/rig-2/edge_1/alive")
    assert P.wildcard("prc", "telemetry") == "prc/*/telemetry"


def test_an_event_of_a_kind_added_later_is_kept_and_a_malformed_one_refused():
    base = {"seq": 3, "cycle": 40, "t_s": 0.2, "t_wall_s": 1.0, "text": "x"}
    newer = P.decode_event(P.encode_event({**base, "kind": "thermal"}))
    assert newer["kind"] == "thermal" and newer["cycle"] == 40
    with pytest.raises(P.ProtocolError, match="event.kind: expected a name"):
        P.decode_event(P.encode_event({**base, "kind": 7}))
    with pytest.raises(P.ProtocolError, match="event.kind"):
        P.decode_event(P.encode_event(base))
