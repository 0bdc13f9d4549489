"""``prc-edge bench loop --ros2-compare N``: the loop with the ROS 2 participant off and
on, alternating in one process (N rounds of off then on), side by side.

Both sides run the zenoh bridge (the participant needs it). With ROS 2 on, the edge is
a client of a router in a child process (``ros2_sink``) that subscribes to every ROS key,
so each JointState, telemetry, diagnostics and /rosout sample is encoded, put and
delivered as on a lab's graph. Rounds alternate so that a change of the machine's load
falls on both sides alike.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys

from prc_control.edge.bench.loop import bench_loop
from prc_control.shared.endpoints import free_port


def _sink(port: int) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "prc_control.edge.bench.ros2_sink",
                             str(port), "0"], stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if line.strip() != "ready":
        proc.kill()
        raise RuntimeError(f"the ROS 2 sink did not start ({line!r})")
    return proc


def _end(proc: subprocess.Popen) -> int:
    proc.terminate()
    out, _ = proc.communicate(timeout=30)
    return json.loads(out.strip().splitlines()[-1])["samples"]


def _figures(r: dict) -> dict:
    out = {"compute_p50_us": r["compute_us"]["p50"], "lateness_p99_us": r["lateness_us"]["p99"],
           "overruns": r["overruns"], "cycles": r["cycles"]}
    if "ros2" in r:  # the participant's slices: their duration, and waits for the loop
        out["ros2_slice_us"] = r["ros2"]["slice_us"]
        out["ros2_slices_deferred"] = r["ros2"]["slices_deferred"]
        out["ros2_scheduling"] = r["ros2"]["scheduling"]
        out["ros2_published"] = sum(r["ros2"]["published"].values())
    return out


def compare(seconds: float, rounds: int, config: str | None = None, channels: int = 1
            ) -> dict:
    """``rounds`` x (ROS 2 off, ROS 2 on) of ``seconds`` each; medians and ratios.
    ``channels``: that many actuator channels (one joint each on the ROS 2 side)."""
    if not 1 <= rounds <= 20:
        raise ValueError(f"--ros2-compare {rounds}: 1 to 20 rounds")
    load_before = os.getloadavg()[0]
    off, on, delivered = [], [], []
    listen = [f"tcp/127.0.0.1:{free_port()}"]
    for _ in range(rounds):
        off.append(_figures(bench_loop(seconds, config=config, zenoh=True, channels=channels,
                                       overrides={"zenoh": {"listen": listen}})))
        port = free_port()
        sink = _sink(port)
        try:
            ros = {"enabled": True, "connect": [f"tcp/127.0.0.1:{port}"]}
            on.append(_figures(bench_loop(seconds, config=config, zenoh=True,
                                          channels=channels,
                                          overrides={"zenoh": {"listen": listen},
                                                     "ros2": ros})))
        finally:
            delivered.append(_end(sink))

    def med(side: list[dict], key: str) -> float:
        return statistics.median(r[key] for r in side)

    summary = {}
    for key in ("compute_p50_us", "lateness_p99_us"):
        a, b = med(off, key), med(on, key)
        summary[key] = {"off": a, "on": b, "on_over_off": b / a if a > 0 else float("nan")}
    summary["overruns"] = {"off": sum(r["overruns"] for r in off),
                           "on": sum(r["overruns"] for r in on)}
    return {"seconds": seconds, "rounds": rounds, "channels": channels, "off": off, "on": on,
            "load_avg_1min": [load_before, os.getloadavg()[0]], "cpus": os.cpu_count(),
            "ros2_samples_delivered": delivered, "summary": summary}
