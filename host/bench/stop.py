"""``prc-host bench stop``: how fast a device stops when its driving host is stopped or lost.

Starts a simulated edge of its own (real time, 200 Hz, on a free loopback port), then for
each try starts ``prc-host send`` with a long reference, waits until the device runs with
seconds of samples buffered, and ends the host one way: SIGINT (Ctrl-C: the host sends
``stop``), SIGKILL (the host's socket closes: the edge sees its driver token end) or
SIGSTOP (a frozen host, as a cut network: zenoh ends its session after the lease). The
time is taken from the edge's telemetry: the first row not RUNNING, on the edge's
CLOCK_MONOTONIC, minus the moment of the signal on the same clock. With ``--channels N``
the edge drives N simulated actuators in one loop: a try's time is the last channel's,
and ``same_cycle`` says whether every channel left RUNNING in one control cycle.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from prc_control.shared import protocol as P

EDGE_CONFIG = """\
[device]
name = "stopbench"
[loop]
max_consecutive_overruns = 0
[zenoh]
listen = ["tcp/127.0.0.1:{port}"]
"""
WAYS = {"sigint": signal.SIGINT, "sigkill": signal.SIGKILL, "sigstop": signal.SIGSTOP}


def stop_time(rows: list, t_signal: float, n_channels: int) -> tuple[float | None, bool]:
    """Seconds from ``t_signal`` to the first row not RUNNING of the last channel to stop
    (None unless every channel stopped), and whether they all stopped in one cycle;
    ``rows`` are ``(t_wall_s, state, channel, cycle)``."""
    first: dict[int, tuple[float, float]] = {}
    for t, state, channel, cycle in rows:
        if t >= t_signal and state != 2 and int(channel) not in first:
            first[int(channel)] = (t, cycle)
    if len(first) < n_channels:
        return None, False
    return (max(t for t, _c in first.values()) - t_signal,
            len({c for _t, c in first.values()}) == 1)


def one_try(client, session, port: int, sig: int, rows: list, n_channels: int = 1) -> dict:
    """One host started, run, signalled; the stop time and how the device ended."""
    host = subprocess.Popen([sys.executable, "-m", "prc_control.host.cli", "send", "--reference",
                             "sine:freq=0.2,min=10,max=50", "--duration", "600", "--connect",
                             f"tcp/127.0.0.1:{port}", "--device", client.keys.device],
                            stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 60
        while client.command("status")["state"] != "RUNNING":
            if time.monotonic() > end or host.poll() is not None:
                raise RuntimeError(f"the device did not start (host exit {host.poll()})")
            time.sleep(0.02)
        time.sleep(1.0)
        buffered = client.command("status")["buffer_level"]
        rows.clear()
        t_signal = time.monotonic()
        host.send_signal(sig)
        while client.command("status")["state"] == "RUNNING" and \
                time.monotonic() < t_signal + 20:
            time.sleep(0.01)
        time.sleep(0.2)
        st = client.command("status")
    finally:
        host.kill()
        host.wait()
    stopped, same_cycle = stop_time(list(rows), t_signal, n_channels)
    for cmd in ("reset", "disarm"):  # back to VENTED for the next try
        try:
            client.command(cmd)
        except Exception:  # noqa: BLE001 - not every state needs both
            pass
    return {"stopped_s": stopped, "same_cycle": same_cycle, "state": st["state"],
            "fault": st["fault"], "buffered_samples": buffered}


def run(tries: int, ways, progress=None, n_channels: int = 1) -> dict:
    from prc_control.host.net.cli import free_port
    from prc_control.host.net.client import EdgeClient, open_session, wait_edge_ready

    port = free_port()
    tmp = Path(tempfile.mkdtemp(prefix="prc-bench-stop-"))
    (tmp / "edge.toml").write_text(EDGE_CONFIG.format(port=port) + "".join(
        f"[channels.ch{k + 1}]\n" for k in range(n_channels) if n_channels > 1))
    edge = subprocess.Popen([sys.executable, "-m", "prc_control.edge.cli", "run", "--config",
                             str(tmp / "edge.toml")], stdout=subprocess.DEVNULL,
                            stderr=open(tmp / "edge.log", "w"), start_new_session=True)
    wait_edge_ready(edge, tmp / "edge.log", 120.0)
    session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    rows: list = []

    def on_telemetry(sample) -> None:
        _, fields, batch = P.decode_telemetry(sample.payload.to_bytes())
        i_t, i_s, i_c, i_k = (fields.index(n) for n in ("t_wall_s", "state", "channel",
                                                           "cycle"))
        rows.extend((r[i_t], r[i_s], r[i_c], r[i_k]) for r in batch)

    out: dict = {"tries": tries, "rate_hz": 200.0, "channels": n_channels, "ways": {},
                 "load_avg_1min": [os.getloadavg()[0]], "cpus": os.cpu_count()}
    try:
        client = EdgeClient(session, "stopbench")
        if not client.wait_alive(120.0):
            raise SystemExit("prc-host bench stop: the edge did not come up")
        sub = session.declare_subscriber(client.keys.telemetry, on_telemetry)
        for way in ways:
            results = []
            for i in range(tries):
                results.append(one_try(client, session, port, WAYS[way], rows, n_channels))
                if progress:
                    progress(f"{way} {i + 1}/{tries}: {results[-1]}")
            times = np.array([r["stopped_s"] for r in results if r["stopped_s"] is not None])
            out["ways"][way] = {
                "p50_ms": float(np.median(times) * 1e3) if times.size else None,
                "max_ms": float(times.max() * 1e3) if times.size else None,
                "stopped": int(times.size), "faults": sorted({r["fault"] for r in results}),
                "same_cycle": sum(bool(r["same_cycle"]) for r in results),
                "states": sorted({r["state"] for r in results}),
                "buffered_min": min(r["buffered_samples"] for r in results)}
        sub.undeclare()
        out["load_avg_1min"].append(os.getloadavg()[0])
    finally:
        session.close()
        edge.send_signal(signal.SIGTERM)
        edge.wait(timeout=30)
    return out


def _run_cli(args) -> int:
    ways = [w.strip() for w in args.ways.split(",") if w.strip()]
    bad = [w for w in ways if w not in WAYS]
    if bad or not ways:
        raise SystemExit(f"prc-host bench stop: --ways {args.ways!r}: choose from "
                         f"{', '.join(WAYS)}")
    if args.tries < 1:
        raise SystemExit(f"prc-host bench stop: --tries {args.tries}: at least 1")
    if not 1 <= args.channels <= 64:
        raise SystemExit(f"prc-host bench stop: --channels {args.channels}: 1 to 64")
    result = run(args.tries, ways, progress=lambda m: print(f"[stop] {m}", file=sys.stderr,
                                                            flush=True),
                 n_channels=args.channels)
    text = json.dumps(result, indent=2)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return 0 if all(w["stopped"] == args.tries for w in result["ways"].values()) else 1


def add_parser(bench_sub) -> None:
    import argparse

    p = bench_sub.add_parser("stop", help="time from a host's end to the device stopped",
                             description=__doc__,
                             formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tries", type=int, default=20, help="tries per way (default 20)")
    p.add_argument("--ways", default=",".join(WAYS),
                   help=f"comma list of {', '.join(WAYS)} (default all)")
    p.add_argument("--channels", type=int, default=1, metavar="N",
                   help="simulated actuators of the edge's one loop (default 1): a try's "
                        "time is the last channel's to stop")
    p.add_argument("--json", default="", metavar="PATH", help="also write the result here")
    p.set_defaults(func=_run_cli)
