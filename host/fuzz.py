"""``prc-host bench fuzz``: random and mutated payloads at a running edge, over the wire.

Every payload is first judged by the project's own strict decoder; only payloads it
rejects are sent (so the expected rejection count per cause is known exactly), half as
reference puts and half as command queries. Afterwards the edge's status must show the
same counts by cause, its state and outputs unchanged, and its timing intact.
"""

from __future__ import annotations

import math
import random
import struct
import time

import msgpack

from shared import protocol as P


def _valid_reference(rng: random.Random) -> dict:
    n = rng.randint(1, 64)
    return {"v": 1, "start": rng.randint(0, 10_000),
            "samples": struct.pack(f"<{n}d", *[rng.uniform(10, 50) for _ in range(n)])}


def _valid_command(rng: random.Random) -> dict:
    return {"v": 1, "cmd": rng.choice(P.COMMANDS), "args": {}}


BAD_VALUES = (None, True, -1, 2 ** 70, 1e308, math.nan, math.inf, -math.inf, "x" * 10, b"\x00",
              [], {}, [1.0] * 3, {"a": 1}, 3.5, -0.0)


def mutate(rng: random.Random, msg: dict) -> bytes:
    """One malformed variant of a valid message."""
    kind = rng.randrange(9)
    m = dict(msg)
    if kind == 0:  # random bytes
        return bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 64)))
    if kind == 1:  # truncated msgpack
        raw = msgpack.packb(m, use_bin_type=True)
        return raw[:rng.randint(0, max(0, len(raw) - 1))]
    if kind == 2:  # wrong schema version
        m["v"] = rng.choice([0, 2, 99, "1", None])
    elif kind == 3:  # a field with a wrong type or value
        key = rng.choice(list(m))
        m[key] = rng.choice(BAD_VALUES)
    elif kind == 4:  # unknown field
        m["extra_" + str(rng.randint(0, 99))] = 1
    elif kind == 5:  # missing field
        m.pop(rng.choice([k for k in m if k != "v"]), None)
    elif kind == 6 and "samples" in m:  # NaN / inf / out-of-range samples, ragged length
        n = len(m["samples"]) // 8
        vals = list(struct.unpack(f"<{n}d", m["samples"]))
        vals[rng.randrange(n)] = rng.choice([math.nan, math.inf, -1e6, 1e6])
        raw = struct.pack(f"<{n}d", *vals)
        m["samples"] = raw if rng.random() < 0.8 else raw[:-3]
    elif kind == 7 and "samples" in m:  # huge or empty array
        m["samples"] = b"" if rng.random() < 0.5 else b"\x00" * 8 * (P.MAX_REFERENCE_SAMPLES + 1)
    elif kind == 8 and "cmd" in m:  # unknown command or bad args
        if rng.random() < 0.5:
            m["cmd"] = rng.choice(["fire", "ARM", "", "vent_all"])
        else:
            m["cmd"] = rng.choice(["set_gains", "set_method", "arm"])
            m["args"] = rng.choice([{"kp": math.nan}, {"kp": -1.0}, {"method": "rnn"},
                                    {"bogus": 1}, [], "x"])
    else:
        m = [m]  # not a map
    try:
        return msgpack.packb(m, use_bin_type=True)
    except (OverflowError, TypeError, ValueError):
        return b"\xc1"


def oversized() -> bytes:
    return b"\x00" * (P.MAX_MESSAGE_BYTES + 1)


def judge(payload: bytes, topic: str, lo: float, hi: float) -> str | None:
    """The cause the edge must report for ``payload``, or None if it would be accepted."""
    try:
        if topic == "reference":
            P.decode_reference(payload, lo, hi)
        else:
            P.decode_command(payload)
    except P.ProtocolError as exc:
        return exc.cause
    return None


def run(client, session, count: int, seed: int = 0, lo: float = -10.0, hi: float = 90.0,
        progress=None) -> dict:
    """Send exactly ``count`` rejected payloads (a mutation the decoder accepts is not sent
    and another is drawn); return the expected counts by cause, the number generated and
    the number of command replies that carried the expected specific cause."""
    rng = random.Random(seed)
    expected: dict[str, int] = {}
    replies_ok = replies = sent = 0
    ref_pub = client.ref_pub
    i = -1
    while sent < count:
        i += 1
        topic = "reference" if i % 2 == 0 else "command"
        if i % 1000 == 999:
            payload = oversized()
        else:
            valid = _valid_reference(rng) if topic == "reference" else _valid_command(rng)
            payload = mutate(rng, valid)
        cause = judge(payload, topic, lo, hi)
        if cause is None:
            continue
        sent += 1
        expected[cause] = expected.get(cause, 0) + 1
        if topic == "reference":
            ref_pub.put(payload)
            if i % 64 == 0:
                time.sleep(0.002)  # stay below the edge's reference channel capacity
        else:
            for reply in session.get(client.keys.command, payload=payload, timeout=5.0):
                replies += 1
                if reply.ok is not None:
                    msg = msgpack.unpackb(reply.ok.payload.to_bytes())
                    replies_ok += int(msg.get("ok") is False and msg.get("cause") == cause)
        if progress and sent % 5000 == 0:
            progress(sent, count)
    return {"sent": sent, "generated": i + 1, "expected_by_cause": expected,
            "replies": replies, "replies_with_expected_cause": replies_ok}


def _run_cli(args) -> int:
    import json
    import sys

    from host.client import EdgeClient, open_session

    session = open_session(args.zenoh_config, args.connect)
    try:
        client = EdgeClient(session, args.device, args.prefix)
        before = client.command("status")
        t0 = time.perf_counter()
        result = run(client, session, args.count, args.seed,
                     progress=lambda i, n: print(f"[fuzz] {i}/{n}", file=sys.stderr))
        time.sleep(1.0)
        after = client.command("status")
    finally:
        session.close()
    got = {c: after["rejections"][c] - before["rejections"].get(c, 0)
           for c in after["rejections"]}
    result.update({
        "wall_s": time.perf_counter() - t0,
        "edge_rejections_by_cause": {c: v for c, v in got.items() if v},
        "counts_match": all(got.get(c, 0) == v for c, v in result["expected_by_cause"].items()),
        "state_before": before["state"], "state_after": after["state"],
        "references_accepted_delta": after["references_accepted"]
        - before["references_accepted"],
        "overruns_delta": after["overruns"] - before["overruns"],
        "lateness_p99_us": after["lateness_p99_us"]})
    print(json.dumps(result, indent=2))
    ok = (result["counts_match"] and before["state"] == after["state"]
          and result["references_accepted_delta"] == 0)
    return 0 if ok else 1


def add_parser(bench_sub) -> None:
    from host.net_cli import add_connection_args

    p = bench_sub.add_parser("fuzz", help="malformed payloads at a running edge",
                             description=__doc__)
    add_connection_args(p)
    p.add_argument("--count", type=int, default=100_000,
                   help="rejected payloads to send (default 100000)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_run_cli)
