"""``prc-host bench channels``: N channels on one edge against one channel per edge.

Issue 28's target: each finger of a simulated gripper (N channels, one group) tracks
within 5 % of the RMSE one channel gets on the same plant. This starts a simulated edge
of N channels (``prc-edge run --channels N``), drives it with the real tools, ``prc-host
send`` (telemetry recorded here, split by its ``channel`` column) and ``prc-host
experiment`` (its per-channel RMSE from ``--json``), then does the same on N one-channel
edges whose plants have the seeds of the N channels (``shared.seeds.channel_seed``), one
at a time, and prints each channel's RMSE beside its one-channel twin's and their ratio.
Every edge is simulated faster than real time on a free loopback port, and stopped.

The simulated sensors' noise is drawn cycle by cycle from the plant's seed since the edge
started, so which noise a run gets depends on how long its edge was vented before it (the
wall time of start-up): that, not the channels, sets the spread of the ratios of the
default run. ``--noise-free`` makes every plant's sensors exact (a copy of the profile with
every ``*_noise_std_*`` 0): the channels must then give their one-channel RMSE to within
the settling left before a run.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from prc_control.shared import methods as M
from prc_control.shared.endpoints import free_port

EDGE_CONFIG = """\
[device]
name = "{name}"
[loop]
realtime = false
max_consecutive_overruns = 0
[supervisor]
reference_timeout_s = 5.0
[hardware.sim]
time_scale = {time_scale}
seed = {seed}
profile = "{profile}"
[zenoh]
listen = ["tcp/127.0.0.1:{port}"]
"""
TARGET = 0.05  #: issue 28: each channel within 5 % of its one-channel RMSE


@contextlib.contextmanager
def edge(tmp: Path, name: str, seed: int, time_scale: float, channels: int = 0,
         profile: str = "", config: dict | None = None):
    """A simulated edge process (``channels`` > 0: ``--channels N``; ``profile``: its
    plant profile, "" the built-in; or ``config``, a whole configuration) for the block;
    yields ``(client, session, port)`` and stops the edge (SIGINT, bounded wait, kill)."""
    from prc_control.host.net.client import EdgeClient, open_session, wait_edge_ready

    port = free_port()
    cfg = tmp / f"{name}.toml"
    if config is None:
        cfg.write_text(EDGE_CONFIG.format(name=name, seed=seed, time_scale=time_scale,
                                          port=port, profile=profile))
    else:
        config["device"]["name"] = name
        config["zenoh"].update(listen=[f"tcp/127.0.0.1:{port}"], connect=[])
        cfg.write_text(toml_text(config) + "\n")
    extra = ["--channels", str(channels)] if channels else []
    with open(tmp / f"{name}.log", "w") as log:
        proc = subprocess.Popen([sys.executable, "-m", "prc_control.edge.cli", "run",
                                 "--config", str(cfg), *extra], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=log, env={**os.environ})
    session = None
    try:
        wait_edge_ready(proc, tmp / f"{name}.log", 120.0)
        session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        client = EdgeClient(session, name)
        if not client.wait_alive(120.0):
            raise RuntimeError(f"edge {name} did not come up; its log:\n"
                               f"{(tmp / f'{name}.log').read_text()[-2000:]}")
        yield client, session, port
    finally:
        if session is not None:
            session.close()
        proc.send_signal(2)  # SIGINT: the edge vents and exits
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def noise_free_profile(path: Path, profile: str = "") -> str:
    """Write ``profile`` (default: the built-in one) with every sensor noise 0 to
    ``path``; its path, as text."""
    import re
    from importlib import resources

    text = Path(profile).read_text() if profile else resources.files(
        "prc_control.edge.plants").joinpath("default_profile.toml").read_text()
    path.write_text(re.sub(r"^(\w*noise_std\w*\s*=\s*)[-+0-9.eE]+", r"\g<1>0.0", text,
                           flags=re.M))
    return str(path)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float) and v != v:
        return "nan"
    if isinstance(v, float) and v in (float("inf"), float("-inf")):
        return "inf" if v > 0 else "-inf"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a TOML basic string
    return "[" + ", ".join(_toml_value(x) for x in v) + "]"


def toml_text(cfg: dict, head: str = "") -> str:
    """A configuration of nested tables as TOML (tables after their scalars)."""
    lines = [f"[{head}]"] if head else []
    lines += [f"{k} = {_toml_value(v)}" for k, v in cfg.items() if not isinstance(v, dict)]
    for k, v in cfg.items():
        if isinstance(v, dict):
            lines.append(toml_text(v, f"{head}.{k}" if head else k))
    return "\n".join(lines)


def from_config(path: str, time_scale: float, profile: str) -> tuple[dict, list[tuple]]:
    """The edge of configuration file ``path`` (its channels) made a bench edge (its
    loop not real time, ``time_scale``, every plant of ``profile`` if given), and its
    one-channel twins: ``(config, [(channel, seed, config)])``."""
    from prc_control.edge.runtime.channels import channel_specs
    from prc_control.edge.runtime.config import load_config

    def bench(cfg: dict) -> dict:
        cfg["loop"].update(realtime=False, max_consecutive_overruns=0)
        cfg["supervisor"]["reference_timeout_s"] = 5.0
        cfg["hardware"]["sim"]["time_scale"] = time_scale
        if profile:
            cfg["hardware"]["sim"]["profile"] = profile
        return cfg

    cfg = bench(load_config(path))
    for over in cfg["channels"].values():
        if profile and "sim" in over:
            over["sim"].pop("profile", None)
    twins = [(s.name, s.cfg["hardware"]["sim"]["seed"], bench(s.cfg))
             for s in channel_specs(cfg)]
    return cfg, twins


def _host(*args: str, timeout_s: float = 900.0) -> subprocess.CompletedProcess:
    proc = subprocess.run([sys.executable, "-m", "prc_control.host.cli", *args],
                          capture_output=True, text=True, timeout=timeout_s)
    if proc.returncode != 0:
        raise RuntimeError(f"prc-host {' '.join(args)} exited {proc.returncode}:\n"
                           f"{proc.stderr[-2000:]}")
    return proc


def by_send(client, session, port: int, spec: str) -> list[float]:
    """``prc-host send --reference SPEC`` (every channel); each channel's RMSE after 10 s
    of the telemetry recorded meanwhile (deg, in channel order)."""
    from prc_control.host.net.common import by_channel
    from prc_control.host.net.experiment import TelemetryCollector, score

    tel = TelemetryCollector(session, client.keys.telemetry)
    try:
        time.sleep(0.5)  # the subscription reaches the edge's session
        _host("send", "--connect", f"tcp/127.0.0.1:{port}", "--device", client.keys.device,
              "--reference", spec, "--fresh")
        time.sleep(0.5)  # the last batches arrive
        rows = tel.take()
    finally:
        tel.close()
    f = {name: i for i, name in enumerate(tel.fields)}
    run = rows[rows[:, f["state"]] == 2]  # RUNNING
    return [score(r, f)["rmse"] for r in by_channel(run, tel.fields).values()]


def by_experiment(client, port: int, reference: str, method: str, duration_s: float,
                  out: Path) -> list[float]:
    """``prc-host experiment`` of one reference and method; each channel's RMSE (deg)."""
    path = out / f"{client.keys.device}-experiment.json"
    _host("experiment", "--connect", f"tcp/127.0.0.1:{port}", "--device", client.keys.device,
          "--references", reference, "--methods", method, "--duration", f"{duration_s:g}",
          "--json", str(path))
    cell = json.loads(path.read_text())["references"][reference][method]
    return [c["rmse"] for c in cell["channels"].values()] if "channels" in cell \
        else [cell["rmse_mean"]]


def compare(channels: int, spec: str, reference: str, method: str, duration_s: float,
            time_scale: float = 10.0, seed: int = 0, log=sys.stderr,
            profile: str = "", config: str = "") -> dict:
    """Both drivers on an edge of ``channels`` channels (or of the configuration file
    ``config``) and on its one-channel twins (every plant of ``profile``, "" the
    built-in; a twin has its channel's configuration and seed)."""
    from prc_control.shared.seeds import channel_seed

    out: dict = {"channels": channels, "config": config, "send": spec,
                 "reference": reference, "method": method, "duration_s": duration_s,
                 "time_scale": time_scale, "seed": seed, "profile": profile, "rows": []}
    multi_cfg, twins = from_config(config, time_scale, profile) if config else (None, None)
    with tempfile.TemporaryDirectory(prefix="prc-bench-channels-") as name:
        tmp = Path(name)
        print(f"[channels] an edge of {config or f'{channels} channels'}", file=log,
              flush=True)
        with edge(tmp, "multi", seed, time_scale, 0 if config else channels, profile,
                  multi_cfg) as (client, session, port):
            names = [c["name"] for c in client.command("status")["channels"]]
            multi = {"send": by_send(client, session, port, spec),
                     "experiment": by_experiment(client, port, reference, method,
                                                 duration_s, tmp)}
        out["channels"] = len(names)
        twins = twins or [(ch, channel_seed(seed, i), None) for i, ch in enumerate(names)]
        for i, (ch, s, twin_cfg) in enumerate(twins):
            print(f"[channels] a one-channel edge of {ch}'s plant (seed {s})", file=log,
                  flush=True)
            with edge(tmp, f"single{i}", s, time_scale, 0, profile, twin_cfg) as \
                    (client, session, port):
                single = {"send": by_send(client, session, port, spec)[0],
                          "experiment": by_experiment(client, port, reference, method,
                                                      duration_s, tmp)[0]}
            for driver in ("send", "experiment"):
                out["rows"].append({"driver": driver, "channel": ch, "seed": s,
                                    "rmse_channels": multi[driver][i],
                                    "rmse_one_channel": single[driver],
                                    "ratio": multi[driver][i] / single[driver]})
    out["worst_deviation"] = max(abs(r["ratio"] - 1.0) for r in out["rows"])
    return out


def format_result(result: dict) -> str:
    what = result["config"] or f"{result['channels']} channels"
    lines = [f"{what} on one edge against one channel per edge on "
             f"the same plant: RMSE of the measured angle after 10 s (deg); send "
             f"{result['send']}, experiment {result['reference']}/{result['method']} "
             f"{result['duration_s']:g} s (time scale {result['time_scale']:g})"
             + (f", profile {result['profile']}" if result["profile"] else ""),
             f"{'driver':<11}{'channel':<10}{'seed':>5}{'channels':>11}{'one':>9}{'ratio':>8}"]
    for r in sorted(result["rows"], key=lambda r: r["driver"] != "send"):
        lines.append(f"{r['driver']:<11}{r['channel']:<10}{r['seed']:>5}"
                     f"{r['rmse_channels']:>11.4f}{r['rmse_one_channel']:>9.4f}"
                     f"{r['ratio']:>8.4f}")
    worst = result["worst_deviation"]
    lines.append(f"largest |ratio - 1|: {100 * worst:.2f} % (target <= {100 * TARGET:g} %: "
                 f"{'met' if worst <= TARGET else 'NOT met'})")
    return "\n".join(lines)


def run(args) -> int:
    if args.channels < 2 and not args.config:
        raise SystemExit(f"prc-host bench channels: --channels {args.channels}: at least 2")
    if not args.duration > 10.0:
        raise SystemExit(f"prc-host bench channels: --duration {args.duration:g}: must "
                         f"exceed the 10 s the RMSE skips")
    spec = f"sine:freq=0.2,min=15,max=45,duration={args.duration:g}"
    with tempfile.TemporaryDirectory(prefix="prc-bench-channels-") as tmp:
        profile = args.profile
        if args.noise_free:
            profile = noise_free_profile(Path(tmp) / "noise-free.toml", profile)
        result = compare(args.channels, spec, args.reference, args.method, args.duration,
                         args.time_scale, profile=profile, config=args.config)
    if args.noise_free:
        result["profile"] = f"{args.profile or 'the built-in profile'} without sensor noise"
    print(format_result(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2))
        print(f"wrote {args.json}")
    return 0 if result["worst_deviation"] <= TARGET else 1


def add_parser(sub) -> None:
    from prc_control.host.simulate import experiment as ex

    p = sub.add_parser(
        "channels", help="N channels on one edge against one channel per edge (RMSE)",
        description=__doc__.split("\n\n", 1)[1],
        epilog="examples:\n  prc-host bench channels                       # 3 channels, "
               "60 s runs\n  prc-host bench channels --channels 4 --duration 20 --json "
               "c.json",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--channels", type=int, default=3, metavar="N",
                   help="channels of the edge (default 3: a gripper's fingers)")
    p.add_argument("--duration", type=float, default=60.0, metavar="S",
                   help="seconds of each reference (default 60); the RMSE skips the first 10")
    p.add_argument("--reference", default="sine_0.2hz", choices=list(ex.REFERENCES),
                   help="the experiment's reference (default sine_0.2hz)")
    p.add_argument("--method", default=M.DEFAULT, choices=list(ex.METHODS),
                   help=f"the experiment's method (default {M.DEFAULT})")
    p.add_argument("--time-scale", type=float, default=10.0, metavar="X",
                   help="simulated seconds per wall second (default 10)")
    p.add_argument("--config", default="", metavar="EDGE.toml",
                   help="the edge of this configuration (its [channels.<name>] tables, e.g. "
                        "deploy/gripper.toml) instead of --channels N; each one-channel edge "
                        "has its channel's configuration")
    p.add_argument("--profile", default="", metavar="FILE.toml",
                   help="every plant's profile (default: the built-in one)")
    p.add_argument("--noise-free", action="store_true",
                   help="sensors without noise: channels and one-channel edges then see one "
                        "plant exactly")
    p.add_argument("--json", type=Path, metavar="PATH", help="the figures as JSON")
    p.set_defaults(func=run, needs=("scipy",))
