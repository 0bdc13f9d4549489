"""Lightweight simulated edges: telemetry in the real format, status, liveliness.

One process, one zenoh peer session, N devices ``fake-00 .. fake-NN``. Each device
publishes a telemetry batch of ``--batch`` rows every ``batch / rate`` seconds on
``<prefix>/<device>/telemetry`` (congestion control DROP, like the edge), a status every
0.2 s, holds ``<prefix>/<device>/alive`` and answers the ``status`` command. The rows are
synthetic (a sine reference, an angle that lags it) but have the edge's fields, so
``record``, ``foxglove``, ``devices`` and ``export`` can be exercised, and benchmarked,
without numba or a plant. Run as ``prc-host fake-edges`` or ``python -m
host.tools.fake_edges``; on exit it prints one JSON line with what it published.
"""

from __future__ import annotations

import argparse
import heapq
import json
import math
import sys
import time

import numpy as np

from prc_control.host.net import common as C
from prc_control.shared import protocol as P
from prc_control.shared.telemetry import FIELDS, F

DESCRIPTION = """\
Start N simulated edges in one process: telemetry batches in the edge's real format
(every telemetry field, --batch rows per message, --rate rows per second per device), status
every 0.2 s, liveliness tokens, and answers to the 'status' command. For trying and
benchmarking host tools (record, foxglove, devices) without a real edge.

With --wait-go it waits for a line 'go' on standard input (and for a subscriber on every
telemetry key, at most 5 s) before publishing. On exit (--seconds elapsed, SIGINT or
SIGTERM) it prints one JSON line: batches published per device, failed puts, the
largest publishing lateness."""

EXAMPLES = """\
  prc-host fake-edges --devices 3 --listen tcp/127.0.0.1:7447      # until Ctrl-C
  prc-host fake-edges --devices 16 --rate 200 --batch 10 --seconds 30
  # in another terminal:
  prc-host devices && prc-host foxglove
"""


def device_names(n: int) -> list[str]:
    return [f"fake-{i:02d}" for i in range(n)]


class FakeDevice:
    """One simulated device's keys, publishers and counters."""

    def __init__(self, session, prefix: str, name: str, rate_hz: float, batch: int,
                 phase: float) -> None:
        import zenoh

        self.keys = P.Keys(prefix, name)
        self.name = name
        self.rate_hz, self.batch = rate_hz, batch
        drop = zenoh.CongestionControl.DROP
        self.pub_tel = session.declare_publisher(self.keys.telemetry,
                                                 encoding="application/msgpack",
                                                 congestion_control=drop)
        self.pub_status = session.declare_publisher(self.keys.status,
                                                    encoding="application/msgpack",
                                                    congestion_control=drop)
        self.queryable = session.declare_queryable(self.keys.command,
                                                   zenoh.handlers.RingChannel(16))
        self.token = session.liveliness().declare_token(self.keys.alive)
        self.seq = 0
        self.cycle = 0
        self.failed = 0
        self.phase = phase
        self.rows = np.zeros((batch, len(FIELDS)))

    def telemetry(self) -> bytes:
        k = np.arange(self.cycle, self.cycle + self.batch, dtype=np.float64)
        t = k / self.rate_hz
        rows = self.rows
        ref = 30.0 - 20.0 * np.cos(2 * math.pi * 0.1 * t + self.phase)
        rows[:, F["cycle"]] = k
        rows[:, F["t_s"]] = t
        rows[:, F["ref_index"]] = k + 1
        rows[:, F["ref_deg"]] = ref
        rows[:, F["angle_deg"]] = 30.0 - 20.0 * np.cos(2 * math.pi * 0.1 * (t - 0.2)
                                                       + self.phase)
        rows[:, F["command_kpa"]] = 150.0 + 3.0 * ref
        rows[:, F["state"]] = 2.0
        rows[:, F["rls_updates"]] = k
        rows[:, F["lateness_us"]] = 40.0 + 10.0 * np.sin(k)
        rows[:, F["compute_us"]] = 8.0
        rows[:, F["ref_level"]] = 2000.0
        self.cycle += self.batch
        return P.encode_telemetry(self.seq, FIELDS, rows)

    def publish(self) -> None:
        try:
            self.pub_tel.put(self.telemetry())
        except Exception:  # noqa: BLE001 - count, like the edge does
            self.failed += 1
        self.seq += 1

    def status(self) -> dict:
        return {"device": self.name, "state": "RUNNING", "fault": "NONE", "fault_detail": "",
                "fault_cycle": -1, "cycle": self.cycle, "ref_index": self.cycle,
                "buffer_level": 2000, "buffer_capacity": 8192,
                "buffer_highest": self.cycle + 1999, "method": "fake", "kp": 0.01,
                "kd": 0.0001, "overruns": 0, "lateness_p99_us": 55.0, "lateness_max_us": 80.0,
                "telemetry_seq": self.seq, "rejections": dict.fromkeys(P.CAUSES, 0),
                "references_accepted": 0, "completed_runs": 0, "rls_resets": 0,
                "rate_hz": self.rate_hz, "time_scale": 1.0}

    def publish_status(self) -> None:
        try:
            self.pub_status.put(P.encode_status(self.status()))
        except Exception:  # noqa: BLE001
            self.failed += 1

    def answer_queries(self) -> None:
        for query in C.drain(self.queryable, 16):
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                try:
                    cmd, _ = P.decode_command(payload)
                    reply = (P.encode_reply(True, self.status()) if cmd == "status" else
                             P.encode_reply(False, error=f"{cmd}: a fake edge only answers "
                                                         f"status", cause="range"))
                except P.ProtocolError as exc:
                    reply = P.encode_reply(False, error=str(exc), cause=exc.cause)
                query.reply(self.keys.command, reply)
            finally:
                query.drop()

    def close(self) -> None:
        for entity in (self.token, self.queryable, self.pub_status, self.pub_tel):
            entity.undeclare()


def serve(session, prefix: str, n: int, rate_hz: float, batch: int, seconds: float | None,
          stop: C.StopFlag, wait_go: bool = False, out=sys.stdout) -> dict:
    """Publish until ``seconds`` elapse or ``stop`` is set; return the counts."""
    names = device_names(n)
    devs = [FakeDevice(session, prefix, name, rate_hz, batch, 0.3 * i)
            for i, name in enumerate(names)]
    period = batch / rate_hz
    print(f"fake-edges: {n} devices {names[0]}..{names[-1]} ready, {rate_hz:g} Hz, "
          f"{batch} rows per batch", file=out, flush=True)
    if wait_go:
        line = sys.stdin.readline()
        if line.strip() != "go":
            return {"published": {}, "failed": 0, "late_max_ms": 0.0, "aborted": True}
        end_wait = time.monotonic() + 5.0
        while (time.monotonic() < end_wait
               and not all(d.pub_tel.matching_status.matching for d in devs)):
            time.sleep(0.005)
    t0 = time.monotonic()
    # Staggered deadlines: batch j of device i is due at t0 + (i / n + j) * period; with
    # --seconds each device publishes exactly round(seconds / period) batches.
    limit = math.inf if seconds is None else int(round(seconds / period))
    events = [(t0 + (i / n) * period, i, 0) for i in range(n)] if limit > 0 else []
    heapq.heapify(events)
    status_every, next_status, late_max = 0.2, t0, 0.0
    while events and not stop:
        due, i, j = events[0]
        now = time.monotonic()
        if due > now:
            stop.wait(min(due - now, 0.05))
            continue
        late_max = max(late_max, now - due)
        devs[i].publish()
        devs[i].answer_queries()
        if j + 1 < limit:
            heapq.heapreplace(events, (t0 + (i / n + j + 1) * period, i, j + 1))
        else:
            heapq.heappop(events)
        if now >= next_status:
            next_status += status_every
            for d in devs:
                d.publish_status()
    result = {"published": {d.name: d.seq for d in devs}, "failed": sum(d.failed for d in devs),
              "late_max_ms": round(late_max * 1e3, 3), "seconds": round(time.monotonic() - t0, 3)}
    for d in devs:
        d.close()
    return result


def run(args: argparse.Namespace) -> int:
    import zenoh

    from prc_control.shared.zenoh_config import make_config

    if not 1 <= args.devices <= 1000 or not 0 < args.rate <= 10_000 or args.batch < 1:
        raise SystemExit("fake-edges: need 1 <= --devices <= 1000, 0 < --rate <= 10000, "
                         "--batch >= 1")
    prefix = C.check_prefix(args.prefix)
    # Compile (or load) the command decoder's pre-scan now, not inside the publishing
    # schedule at the first command, which would stall it and then burst.
    P.decode_command(P.encode_command("status"))
    try:
        listen = args.listen or ([] if args.zenoh_config or args.connect
                                 else [C.DEFAULT_CONNECT])
        session = zenoh.open(make_config(args.zenoh_config, "peer", listen, args.connect))
    except (zenoh.ZError, ValueError) as exc:
        raise SystemExit(f"fake-edges: cannot open a zenoh session: {exc}") from None
    stop = C.StopFlag()
    try:
        result = serve(session, prefix, args.devices, args.rate, args.batch, args.seconds,
                       stop, args.wait_go)
    finally:
        session.close()
        stop.restore()
    print(json.dumps(result), flush=True)
    return 0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--devices", type=int, default=3, metavar="N", help="devices (default 3)")
    p.add_argument("--rate", type=float, default=200.0, metavar="HZ",
                   help="telemetry rows per second per device (default 200)")
    p.add_argument("--batch", type=int, default=10, metavar="ROWS",
                   help="rows per telemetry message (default 10, as the edge)")
    p.add_argument("--seconds", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on, repeatable (default {C.DEFAULT_CONNECT} "
                        f"unless --connect or --zenoh-config is given)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="endpoint to connect to (e.g. a router), repeatable")
    p.add_argument("--zenoh-config", metavar="FILE.json5", default="",
                   help="zenoh JSON5 configuration (e.g. deploy/zenoh/edge-client.json5)")
    p.add_argument("--prefix", default=P.DEFAULT_PREFIX, help="key prefix (default prc)")
    p.add_argument("--wait-go", action="store_true",
                   help="wait for 'go' on standard input before publishing")


def add_parser(sub) -> None:
    p = sub.add_parser("fake-edges", help="simulated edges publishing telemetry (for tests)",
                       **C.parser_kwargs(DESCRIPTION, EXAMPLES))
    add_arguments(p)
    p.set_defaults(func=run)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m host.tools.fake_edges",
                                **C.parser_kwargs(DESCRIPTION, EXAMPLES))
    add_arguments(p)
    args = p.parse_args(argv)
    args.command = "fake-edges"
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
