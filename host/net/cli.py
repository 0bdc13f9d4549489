"""``prc-host send | experiment | demo``: driving edges over zenoh."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from prc_control.host.net.client import CommandFailed, EdgeClient, open_session
from prc_control.host.net.motion import (
    check_reference,
    grown_rejections,
    stopping,
)
from prc_control.host.net.references import make_reference  # noqa: F401 - its home before
from prc_control.host.simulate import experiment as ex
from prc_control.shared import references as R
from prc_control.shared.endpoints import free_port
from prc_control.shared.protocol import DEFAULT_PREFIX


def add_connection_args(p: argparse.ArgumentParser, device: bool = True) -> None:
    """The zenoh arguments of every tool (``host.tools.common.add_zenoh_args``), and
    ``--device`` unless ``device`` is false."""
    from prc_control.host.net.common import add_zenoh_args

    add_zenoh_args(p)
    if device:
        p.add_argument("--device", default="edge-1", help="device name (default edge-1)")


# ---- send -------------------------------------------------------------------------------
SEND_HELP = """\
Stream a reference to one edge: arm, send the first chunks, start, keep the edge's
buffer ahead of its consumption (paced by its reported buffer level), and return when
the reference has run out (the edge then vents by itself and stays ARMED).

References (deg, one sample per 5 ms period):
  sine:freq=0.1,min=10,max=50     step:at=5,low=10,high=40     complex:min=10,max=50
  lorenz:component=z,min=10,max=50     csv:PATH (first column)
Each also takes duration=S (instead of --duration). The edge's own source
(reference.source, prc-edge run --reference) reads the same grammar.

An edge with several channels (fingers, segments): --reference goes to every channel;
--channel NAME=SPEC (repeatable) gives a channel its own (--reference is then for the
channels not named); --reference csv:PATH whose header row names channels sends each
column to its channel. Every channel needs a reference, all of one length.
"""


def _send(args: argparse.Namespace) -> int:
    from prc_control.host.net import references as REF

    try:  # the specs are checked before anything connects
        if args.reference is not None:
            R.parse_spec(args.reference, "--reference")
        for name, spec in REF.parse_channel_args(args.channel).items():
            R.parse_spec(spec, f"--channel {name}")
        if args.reference is None and not args.channel:
            raise ValueError("give --reference SPEC (every channel) or --channel NAME=SPEC "
                             "(one per channel)")
    except ValueError as exc:
        raise SystemExit(f"prc-host send: {exc}") from None
    session = open_session(args.zenoh_config, args.connect)
    try:
        client = EdgeClient(session, args.device, args.prefix)
        st = client.command("status")
        try:
            refs = REF.plan(args.reference, args.channel, REF.channel_names(st),
                            args.duration)
        except ValueError as exc:
            raise SystemExit(f"prc-host send: {exc}") from None
        check_reference(client, refs, "prc-host send")  # a refusal leaves the device as it is
        if args.reset:
            client.command("reset")
            st = client.command("status")
        if st["state"] == "RUNNING":
            client.command("stop")
        if st["state"] in ("RUNNING", "ARMED"):
            client.command("disarm")
        with stopping(client, "prc-host send"):
            _drive(client, args, refs, client.command("status"))
    except CommandFailed as exc:
        print(f"prc-host send: {exc}", file=sys.stderr)
        return 1
    finally:
        session.close()
    return 0


def _drive(client, args: argparse.Namespace, refs: dict, before: dict) -> None:
    """Arm, start and stream ``refs`` (``{channel or None: samples}``), showing progress;
    raises CommandFailed on a fault, naming the rejections counted since ``before``."""
    said = client.command("arm", **({"fresh": True} if args.fresh else {})).get("learned", "")
    if said:
        print(f"[send] {args.device}: {said}", file=sys.stderr, flush=True)
    n = next(iter(refs.values())).shape[0]
    for channel, ref in refs.items():
        client.send_reference(0, ref[:2000], end=n, channel=channel)
    client.command("start")

    tty = sys.stderr.isatty()
    last = [-1]

    def show(consumed, n, st):
        pct = 100 * consumed // max(1, n)
        if tty or pct // 10 != last[0]:
            last[0] = pct // 10
            head, tail = ("\r", "   ") if tty else ("", "\n")
            sys.stderr.write(f"{head}[send] {args.device}: {consumed}/{n} samples, "
                             f"buffer {st['buffer_level']}, state {st['state']}{tail}")
            sys.stderr.flush()
        if st["state"] == "FAULT":
            raise CommandFailed(f"edge faulted: {st['fault']}: {st['fault_detail']}"
                                f"{grown_rejections(before, st)}; "
                                f"clear it with `prc-host reset {args.device}`")

    client.stream(refs, on_progress=show)
    sys.stderr.write("\n")
    if args.disarm:
        client.command("disarm")
    per = [c for c in refs if c is not None]
    print(f"sent {n} samples to {args.device}" + (f" (to each of {', '.join(per)})"
                                                  if per else "")
          + f"; state {client.command('status')['state']}")


# ---- experiment -------------------------------------------------------------------------
def _experiment(args: argparse.Namespace) -> int:
    from prc_control.host.cliutil import split_choices
    from prc_control.host.net import experiment as net_experiment
    from prc_control.host.simulate.experiment_cli import write_figures

    refs = split_choices(args.references, "--references", ex.REFERENCES, "prc-host experiment")
    methods = split_choices(args.methods, "--methods", ex.METHODS, "prc-host experiment")
    if args.quick:
        args.duration = QUICK_DURATION_S
    if not args.duration > ex.SKIP_S:
        raise SystemExit(f"prc-host experiment: --duration {args.duration}: must exceed "
                         f"{ex.SKIP_S:g} s")
    session = open_session(args.zenoh_config, args.connect)
    try:
        client = EdgeClient(session, args.device, args.prefix)
        if not client.wait_alive(args.wait):
            print(f"prc-host experiment: no edge {args.device!r} alive under "
                  f"{args.prefix}/ within {args.wait:g} s", file=sys.stderr)
            return 1
        with stopping(client, "prc-host experiment"):
            result = net_experiment.run_experiment(client, session, refs, methods,
                                                   args.duration, kp=args.kp, kd=args.kd)
    except CommandFailed as exc:
        print(f"prc-host experiment: {exc}", file=sys.stderr)
        return 1
    finally:
        session.close()
    table = ex.format_table(result).replace("Experiment in simulation", "Experiment over zenoh")
    if result.get("channels"):
        table = table.replace("one seed", f"mean over {len(result['channels'])} "
                                          f"channels")
    print(table)
    if result.get("channels"):
        print(net_experiment.format_channels(result))
    print(f"telemetry batches lost: {result['telemetry_lost']}")
    if args.json:
        doc = ex.to_json(result)
        if result.get("channels"):
            doc["channels"] = result["channels"]
        doc["telemetry_lost"] = result["telemetry_lost"]
        doc["provenance"] = result["provenance"]
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=2))
        print(f"wrote {args.json}")
    if args.out and result.get("channel_traces"):  # a device of several channels
        for name, traces in result["channel_traces"].items():
            mine = {r: {m: {**cell, "rmse_mean": cell["channels"][name]["rmse"],
                            "rmse_std": 0.0} for m, cell in per.items()}
                    for r, per in result["references"].items()}
            (args.out / name).mkdir(parents=True, exist_ok=True)
            write_figures({**result, "traces": traces, "references": mine}, args.out / name,
                          "network")
        print(f"wrote each channel's figures and traces to {args.out}/<channel>/")
    elif args.out:
        write_figures(result, args.out, "network")
        print(f"wrote figures and traces to {args.out}/")
    return 0


#: ``--quick``: seconds of reference per run, the RMSE then over its last 10 s.
QUICK_DURATION_S = 20.0


def add_experiment_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--references", default=",".join(ex.REFERENCES), metavar="LIST",
                   help=f"comma-separated references to run, of {', '.join(ex.REFERENCES)} "
                        f"(default: all)")
    p.add_argument("--methods", default=",".join(ex.METHODS), metavar="LIST",
                   help=f"comma-separated methods to run on each reference, of "
                        f"{', '.join(ex.METHODS)} (default: all)")
    p.add_argument("--duration", type=float, default=ex.DURATION_S, metavar="S",
                   help="seconds of reference per run (default 60); a real-time edge takes "
                        "about duration + 3 s per run, and the plan is printed at the start")
    p.add_argument("--quick", action="store_true",
                   help=f"runs of {QUICK_DURATION_S:g} s instead of --duration (the RMSE over "
                        f"their last 10 s): the 20 runs take about 8 min at real time")
    p.add_argument("--json", type=Path, metavar="PATH", help="metrics as JSON")
    p.add_argument("--out", type=Path, metavar="DIR", help="figures and CSV traces")
    p.add_argument("--kp", type=float, help="K_P of every run, kPa/deg (default: the "
                                            "device's configured controller.kp)")
    p.add_argument("--kd", type=float, help="K_D of every run, kPa s/deg (default: the "
                                            "device's configured controller.kd)")


# ---- demo ---------------------------------------------------------------------------------
DEMO_CONFIG = """\
[device]
name = "demo"
[loop]
realtime = false
max_consecutive_overruns = 0
[supervisor]
reference_timeout_s = 5.0
[hardware.sim]
time_scale = {time_scale}
seed = 0
[zenoh]
listen = ["tcp/127.0.0.1:{port}"]
"""


def _demo_channels(text: str) -> int:
    """``--channels``: a whole number of channels the edge accepts."""
    from prc_control.edge.runtime.config import MAX_CHANNELS

    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 1 <= n <= MAX_CHANNELS:
        raise argparse.ArgumentTypeError(f"{n}: an edge has 1 to {MAX_CHANNELS} channels")
    return n


def _demo(args: argparse.Namespace) -> int:
    """Start a simulated edge, run the experiment over zenoh against it, stop it."""
    port = free_port()
    tmp = Path(tempfile.mkdtemp(prefix="prc-demo-"))
    cfg = tmp / "edge.toml"
    cfg.write_text(DEMO_CONFIG.format(time_scale=args.time_scale, port=port)
                   + "".join(f"[channels.ch{k + 1}]\n" for k in range(args.channels)
                             if args.channels > 1))
    what = f"{args.channels} channels, " if args.channels > 1 else ""
    print(f"[demo] starting a simulated edge ({what}time_scale {args.time_scale:g}) on "
          f"tcp/127.0.0.1:{port}", file=sys.stderr)
    edge = subprocess.Popen([sys.executable, "-m", "prc_control.edge.cli", "run", "--config",
                             str(cfg)],
                            stdout=subprocess.DEVNULL, stderr=open(tmp / "edge.log", "w"),
                            env={**os.environ}, start_new_session=True)  # stopped by us
    t0 = time.perf_counter()
    rc = 1
    try:
        ns = argparse.Namespace(connect=[f"tcp/127.0.0.1:{port}"], zenoh_config="",
                                prefix=DEFAULT_PREFIX, device="demo", references=args.references,
                                methods=args.methods, duration=args.duration,
                                quick=args.quick,
                                json=args.out / "experiment.json", out=args.out, wait=120.0,
                                kp=args.kp, kd=args.kd)
        rc = _experiment(ns)
    finally:
        edge.terminate()
        try:
            edge.wait(timeout=30)
        except subprocess.TimeoutExpired:
            edge.kill()
        log = (tmp / "edge.log").read_text()
        shutil.rmtree(tmp, ignore_errors=True)  # after a normal or an interrupted run
        print(f"[demo] edge stopped (exit {edge.returncode}); its log:\n" +
              "\n".join("  " + line for line in log.splitlines()[-4:]), file=sys.stderr)
    print(f"demo wall time {time.perf_counter() - t0:.1f} s; outputs in {args.out}/")
    return rc if edge.returncode == 0 else (rc or 1)


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("send", help="stream a reference to an edge", description=SEND_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="example: prc-host send --device edge-1 --reference "
                              "sine:freq=0.2,min=10,max=50 --duration 30")
    add_connection_args(p)
    p.add_argument("--reference", metavar="SPEC",
                   help="the reference of every channel (or, with --channel, of the channels "
                        "not named)")
    p.add_argument("--channel", action="append", default=[], metavar="NAME=SPEC",
                   help="the reference of channel NAME of a multi-channel edge (repeatable)")
    p.add_argument("--duration", type=float, default=60.0, metavar="S")
    p.add_argument("--reset", action="store_true", help="reset a latched fault first")
    p.add_argument("--disarm", action="store_true", help="disarm when the reference ends")
    p.add_argument("--fresh", action="store_true",
                   help="learn from zero (default: continue what the last run of the same "
                        "controller configuration learned)")
    p.set_defaults(func=_send)

    e = sub.add_parser(
        "experiment", help="the paper's experiment over zenoh against a running edge",
        description="For each reference and method: switch the edge's method, arm, stream, "
                    "record the telemetry, disarm; RMSE of the measured angle after 10 s; "
                    "the table beside the paper's Table I; figures; --json of the shape of "
                    "`prc-host simulate experiment`.",
        epilog="example: prc-host experiment --device edge-1 --methods linear,prc "
               "--references sine_0.1hz --out results/")
    add_connection_args(e)
    add_experiment_args(e)
    e.add_argument("--wait", type=float, default=30.0, metavar="S",
                   help="seconds to wait for the edge to appear (default 30)")
    e.set_defaults(func=_experiment,
                   needs=lambda a: ("scipy",) + (("matplotlib",) if a.out else ()))

    d = sub.add_parser(
        "demo", help="the main job: a simulated edge + the experiment over zenoh",
        description="Start a simulated edge process (sim backend, faster than real time), "
                    "run `prc-host experiment` against it over zenoh on loopback, print "
                    "the table beside the paper's Table I, write figures to --out, stop "
                    "the edge cleanly.")
    add_experiment_args(d)
    d.set_defaults(out=Path("demo-output"))
    d.add_argument("--time-scale", type=float, default=20.0, metavar="X",
                   help="simulated seconds per wall second (default 20)")
    d.add_argument("--channels", type=_demo_channels, default=1, metavar="N",
                   help="simulated actuators on the one edge, ch1..chN in one group, each "
                        "plant seeded apart; the experiment runs on every channel at once "
                        "and reports each one's RMSE (default 1; docs/channels.md)")
    d.set_defaults(func=_demo, needs=("scipy", "matplotlib"))
