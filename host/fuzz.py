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


def send_hostile(client, session, payloads: list[bytes], lo: float = -10.0,
                 hi: float = 90.0) -> dict[str, int]:
    """Send each payload as a reference put (even index) or a command (odd), paced so that
    the edge's inbox never overflows; return the expected counts by cause."""
    import zenoh

    pub = session.declare_publisher(client.keys.reference,
                                    congestion_control=zenoh.CongestionControl.BLOCK)
    expected: dict[str, int] = {}
    queued = 0
    try:
        for i, payload in enumerate(payloads):
            topic = "reference" if i % 2 == 0 else "command"
            cause = judge(payload, topic, lo, hi)
            if cause is None:
                continue
            expected[cause] = expected.get(cause, 0) + 1
            if topic == "reference":
                pub.put(payload)
                queued += len(payload)
                if queued > 2 * 2 ** 20 or i % 64 == 0:
                    time.sleep(0.02)  # well below the edge's 8 MiB inbox
                    queued = 0
            else:
                list(session.get(client.keys.command, payload=payload, timeout=5.0))
    finally:
        pub.undeclare()
    return expected


def flood(client, session, count: int, size: int = 64 * 2 ** 20) -> None:
    """``count`` puts of ``size`` bytes: above zenoh's receive limit, dropped unseen."""
    import zenoh

    pub = session.declare_publisher(client.keys.reference,
                                    congestion_control=zenoh.CongestionControl.BLOCK)
    blob = b"\x00" * size
    try:
        for _ in range(count):
            pub.put(blob)
    finally:
        pub.undeclare()


def expensive(client) -> dict:
    """Valid but costly commands against a RUNNING edge; the device is vented at the end."""
    import threading

    import numpy as np

    client.command("arm")
    t_s = np.arange(0.0, 120.0, 0.005)
    ref = 30.0 + 15.0 * np.sin(2 * np.pi * 0.2 * t_s)
    done = threading.Event()
    streamers: list[threading.Thread] = []

    def stream() -> None:  # ends at a stop: each start gets its own
        streamers.append(threading.Thread(target=client.stream, args=(ref,),
                                          kwargs={"should_stop": done.is_set}, daemon=True))
        streamers[-1].start()
    out: dict = {}
    try:
        client.command("start")
        stream()
        time.sleep(1.0)
        before = client.command("status")
        for label, cmd, args in (
                ("set_config esn_size 5000 while RUNNING", "set_config",
                 {"changes": {"controller": {"esn_size": 5000}}}),
                ("set_method esn (N = 50) while RUNNING", "set_method", {"method": "esn"}),
                ("set_method prc while RUNNING", "set_method", {"method": "prc"}),
                ("stop", "stop", {}),
                ("set_config esn_size 2000 (the largest within 64 MiB) while ARMED",
                 "set_config", {"changes": {"controller": {"esn_size": 2000}}}),
                ("start", "start", {}),
                ("set_method esn (N = 2000) while RUNNING", "set_method", {"method": "esn"}),
                ("set_method esn (N = 2000) again while RUNNING", "set_method",
                 {"method": "esn"}),
                ("set_method prc after it", "set_method", {"method": "prc"})):
            try:
                client.command(cmd, timeout_s=120.0, **args)
                out[label] = "accepted"
                if cmd == "start":
                    stream()
                    time.sleep(0.5)
            except Exception as exc:  # noqa: BLE001 - a refusal is a result here
                out[label] = f"refused: {exc}"
        time.sleep(2.0)
        after = client.command("status")
        out["overruns"] = after["overruns"] - before["overruns"]
        out["state_after"] = after["state"]
    finally:
        done.set()
        for t in streamers:
            t.join(timeout=10.0)
        try:
            client.command("disarm")
        except Exception:  # noqa: BLE001
            pass
    return out


def run_hostile(client, session, count: int, worst_count: int, flood_count: int,
                seed: int, progress=None, floor_s: float = 10.0) -> dict:
    """The hostile phases; the edge's status is polled for its peak memory meanwhile."""
    import threading

    from host import fuzz_hostile as H

    rng = random.Random(seed)
    peak = {"rss_mb": -1.0}
    stop = threading.Event()

    def poll() -> None:
        while not stop.wait(0.2):
            try:
                peak["rss_mb"] = max(peak["rss_mb"], client.command("status")["rss_mb"])
            except Exception:  # noqa: BLE001 - a missed poll is not a result
                pass

    status0 = client.command("status")
    window_s = floor_s
    time.sleep(window_s)
    floor = client.command("status")["overruns"] - status0["overruns"]
    poller = threading.Thread(target=poll, daemon=True)
    poller.start()
    phases: dict = {}
    try:
        n_trees = max(0, count - worst_count) // 2
        plan = (("trees", [H.tree(rng) for _ in range(n_trees)]),
                ("worst_256k", [H.worst(rng) for _ in range(worst_count)]),
                ("oversize", [H.oversize(rng) for _ in range(20)]))
        for name, payloads in plan:
            before = client.command("status")
            t0 = time.perf_counter()
            expected = send_hostile(client, session, payloads)
            time.sleep(1.0)
            after = client.command("status")
            phases[name] = _phase(before, after, expected, time.perf_counter() - t0)
            if progress:
                progress(name, len(payloads))
        before = client.command("status")
        t0 = time.perf_counter()
        mutated = run(client, session, max(0, count - worst_count - n_trees), seed)
        time.sleep(1.0)
        phases["mutations"] = _phase(before, client.command("status"),
                                     mutated["expected_by_cause"], time.perf_counter() - t0)
        before = client.command("status")
        t0 = time.perf_counter()
        flood(client, session, flood_count)
        time.sleep(1.0)
        phases["flood_64mb"] = _phase(before, client.command("status"), {},
                                      time.perf_counter() - t0)
        phases["flood_64mb"]["sent"] = flood_count
    finally:
        stop.set()
        poller.join()
    attack = client.command("status")
    attack_s = sum(ph["wall_s"] for ph in phases.values())
    phases["expensive"] = expensive(client)
    final = client.command("status")
    return {"phases": phases, "overruns_floor": floor, "floor_window_s": window_s,
            "overruns_attack": attack["overruns"] - status0["overruns"] - floor,
            "attack_s": attack_s, "decode_max_us": final["decode_max_us"],
            "decode_p99_us": final["decode_p99_us"], "rss_mb_before": status0["rss_mb"],
            "rss_mb_peak": peak["rss_mb"], "rss_mb_after": final["rss_mb"],
            "state_before": status0["state"], "state_after": final["state"],
            "counts_match": all(ph.get("counts_match", True) for ph in phases.values())}


def _phase(before: dict, after: dict, expected: dict, wall_s: float) -> dict:
    got = {c: after["rejections"][c] - before["rejections"].get(c, 0)
           for c in after["rejections"]}
    got = {c: v for c, v in got.items() if v}
    return {"sent": sum(expected.values()), "expected_by_cause": expected,
            "edge_by_cause": got, "counts_match": got == expected,
            "overruns": after["overruns"] - before["overruns"], "wall_s": wall_s}


def _run_cli(args) -> int:
    import json
    import sys

    from host.client import EdgeClient, open_session

    session = open_session(args.zenoh_config, args.connect)
    if args.hostile:
        try:
            client = EdgeClient(session, args.device, args.prefix)
            result = run_hostile(client, session, args.count, args.worst, args.flood,
                                 args.seed, progress=lambda name, n: print(
                                     f"[fuzz] {name}: {n} payloads", file=sys.stderr))
        finally:
            session.close()
        text = json.dumps(result, indent=2)
        print(text)
        if args.json:
            with open(args.json, "w") as fh:
                fh.write(text + "\n")
        grew = result["rss_mb_peak"] - result["rss_mb_before"]
        ok = (result["counts_match"] and result["state_after"] == result["state_before"]
              and grew <= 32.0)
        return 0 if ok else 1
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
    p.add_argument("--hostile", action="store_true",
                   help="the hostile phases: an idle floor, generated trees (deep, wide, "
                        "ext, lying headers), --worst 256 KiB structures, oversize payloads, "
                        "the mutations, a flood of --flood 64 MB puts and valid but costly "
                        "commands while RUNNING; reports decode_max_us, overruns against "
                        "the floor and the edge's memory before, at peak and after")
    p.add_argument("--worst", type=int, default=1000,
                   help="worst-case 256 KiB payloads in --hostile (default 1000)")
    p.add_argument("--flood", type=int, default=20,
                   help="64 MB payloads in --hostile (default 20)")
    p.add_argument("--json", default="", help="also write the --hostile report here")
    p.set_defaults(func=_run_cli)
