"""``prc-edge bench loop``: the real loop on the simulated hardware, in real time."""

from __future__ import annotations

from pathlib import Path

from prc_control.edge.plants.profile import profile_for_rate
from prc_control.edge.runtime.config import load_config


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def measure_floor(cfg: dict, seconds: float) -> dict:
    """The machine's timing floor (``edge.bench.floor``) with the loop's settings."""
    import json
    import subprocess
    import sys

    lp = cfg["loop"]
    realtime = bool(lp["realtime"])
    args = [str(seconds), str(lp["rate_hz"]), str(lp["spin_us"]),
            str(lp["priority"] if realtime else 0), str(lp["cpu"] if realtime else -1),
            "1" if realtime and lp["lock_memory"] else "0",
            str(lp["cpu_latency_us"] if realtime else -1)]
    out = subprocess.run([sys.executable, "-m", "prc_control.edge.bench.floor", *args],
                         capture_output=True, text=True, timeout=seconds * 3 + 60)
    if out.returncode != 0:
        raise RuntimeError(f"floor measurement failed: {out.stdout}{out.stderr[-500:]}")
    return json.loads(out.stdout)


def bench_loop(seconds: float, rate_hz: float | None = None, config: str | None = None,
               method: str | None = None, overrides: dict | None = None,
               zenoh: bool = False, floor: bool = False, valves: str | None = None,
               rate_multiple: int | None = None, channels: int = 1) -> dict:
    """Run the loop for ``seconds`` on a 0.1 Hz 10-50 deg sine; return the figures.

    With ``zenoh`` the bridge runs too (telemetry batches and status published, as in
    service), listening where the configuration says. With ``floor`` the machine's timing
    floor (the same pacing with an empty cycle, ``edge.bench.floor``) is measured right
    after, for the same duration, and reported under ``"floor"``. ``valves`` sets both
    outputs' mode (``flow_valve``: the edge's PI runs ``rate_multiple`` times per period,
    its ticks reported under ``"inner"``). ``channels`` runs that many actuator channels
    (``ch1`` .. ``chN``, one loop; compute is the whole cycle's, all channels).
    """
    from prc_control.edge.runtime.app import EdgeApp

    cfg = load_config(config)
    cfg["zenoh"]["enabled"] = bool(zenoh)
    if cfg["hardware"]["backend"] != "rig":  # a rig runs as configured (on its fakes)
        cfg["hardware"]["backend"] = "sim"
    cfg["hardware"]["sim"]["time_scale"] = 1.0
    if rate_hz is not None:
        if not 1.0 <= rate_hz <= 1000.0:
            raise ValueError(f"--rate {rate_hz}: must be in [1, 1000] Hz")
        cfg["loop"]["rate_hz"] = float(rate_hz)
    if method is not None:
        cfg["controller"]["method"] = method
    if valves is not None:
        for out in cfg["hardware"]["outputs"].values():
            out["mode"] = valves
    if rate_multiple is not None:
        if not 1 <= rate_multiple <= 50:
            raise ValueError(f"--rate-multiple {rate_multiple}: must be in [1, 50]")
        cfg["hardware"]["pressure_loop"]["rate_multiple"] = int(rate_multiple)
    for section, values in (overrides or {}).items():
        cfg[section].update(values)
    if cfg["loop"]["rate_hz"] != 200.0:
        # The plant profile is sampled at 200 Hz; other rates use the nonlinear-map-free
        # sim with the profile's period matched to the loop (see edge/plants/profile.py).
        cfg["hardware"]["sim"]["profile"] = profile_for_rate(cfg["loop"]["rate_hz"])
    if channels != 1:
        from prc_control.edge.runtime.channels import apply_shorthand

        apply_shorthand(cfg, channels)
    app = EdgeApp(cfg, reference="sine:freq=0.1,min=10,max=50", seconds=seconds,
                  log=lambda _m: None)
    app.run()
    loop = app.loop
    lat, comp, plant = loop.lateness.summary(), loop.compute.summary(), loop.plant.summary()
    result = {"rate_hz": cfg["loop"]["rate_hz"], "cycles": loop.cycles,
            "overruns": loop.overruns,
            "overrun_fraction": loop.overruns / max(1, loop.cycles),
            "overruns_descheduled": loop.overruns_descheduled,
            "lateness_us": {"p50": lat["p50"], "p99": lat["p99"], "p999": lat["p999"],
                            "max": lat["max"]},
            "compute_us": {"p50": comp["p50"], "p99": comp["p99"]},
            "plant_us": {"p50": plant["p50"], "p99": plant["p99"]},
            "rss_mb": rss_mb(), "ready_s": app.ready_s,
            "method": cfg["controller"]["method"], "faults": loop.sup.faults_total,
            "channels": len(loop.channels), "readout": cfg["controller"]["readout"],
            "esn_size": cfg["controller"]["esn_size"],
            "zenoh": bool(zenoh), "outputs": app.hw.stage.describe(),
            "scheduling": _scheduling(cfg["loop"], app.warnings)}
    if app.bridge is not None and app.bridge.ros is not None:
        result["ros2"] = app.bridge.ros.counters()
    if app.hw.inner_ticks > 1:
        il, ic = loop.inner_lateness.summary(), loop.inner_compute.summary()
        result["inner"] = {"rate_hz": cfg["loop"]["rate_hz"] * app.hw.inner_ticks,
                           "ticks": loop.inner_ticks, "missed": loop.inner_missed,
                           "missed_fraction": loop.inner_missed / max(1, loop.inner_ticks
                                                                      + loop.inner_missed),
                           "lateness_us": {"p50": il["p50"], "p99": il["p99"],
                                           "p999": il["p999"], "max": il["max"]},
                           "compute_us": {"p50": ic["p50"], "p99": ic["p99"]}}
    if floor:  # after the loop, so that ready_s stays the time from process start
        result["floor"] = measure_floor(cfg, seconds)
    return result


def _scheduling(loop_cfg: dict, warnings: list[str]) -> str | list[str]:
    """How the loop was scheduled: the policy it got, or what kept it from it."""
    if warnings:
        return warnings
    if not loop_cfg["realtime"]:
        return "normal scheduling (loop.realtime = false)"
    return (f"SCHED_FIFO priority {loop_cfg['priority']}"
            + (f" on CPU {loop_cfg['cpu']}" if loop_cfg["cpu"] >= 0 else ""))
