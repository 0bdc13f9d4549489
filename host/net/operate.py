"""The operator's commands: every command of the edge protocol from the shell.

``prc-host arm|start|stop|disarm|reset|status DEVICE... | --all``, ``prc-host gains``,
``prc-host method``, ``prc-host config get|set``. One line per device; a refusal prints
the edge's own text and what to do next, and the exit status is 1 if any device refused.
"""

from __future__ import annotations

import argparse
import json
import sys
import tomllib

from prc_control.host.net import common as C
from prc_control.shared import protocol as P

SIMPLE = {"arm": "VENTED -> ARMED: a new controller that continues what the last run of "
                 "its configuration learned (--fresh: from zero), the reference buffer "
                 "cleared",
          "start": "ARMED -> RUNNING: outputs driven from the buffered reference; stays "
                   "while it runs, as its driver (Ctrl-C stops it; --detach leaves it "
                   "running on its buffer)",
          "stop": "RUNNING -> ARMED: outputs vented, the run can resume",
          "disarm": "ARMED or RUNNING -> VENTED: outputs vented",
          "reset": "FAULT -> VENTED: clear a latched fault",
          "status": "the device's state, fault, reference buffer and counters"}


def line(device: str, st: dict) -> str:
    """One line of a device's state."""
    text = (f"{device}: {st['state']}, {st['method']} kp={st['kp']:g} kd={st['kd']:g}, "
            f"ref_index {st['ref_index']}, buffer {st['buffer_level']}/"
            f"{st['buffer_capacity']}, overruns {st['overruns']}")
    if st["state"] == "FAULT":
        text += f", fault {st['fault']} at cycle {st['fault_cycle']}: {st['fault_detail']}"
    return text


#: Words of the edge's refusals that are about the device's state (the others, such as
#: an unknown key or a bad value, are refused in any state and get no state hint).
STATE_REFUSALS = ("state is", "needs state", "not while", "not allowed in state",
                  "no fault latched")


def hint(device: str, cmd: str, st: dict | None, why: str = "") -> str:
    """What the operator can do about a refusal ``why`` (the edge's text), from the
    device's state now; nothing when the refusal is not about the state, or when the
    edge's text already says what to do."""
    if st is None or (why and not any(w in why for w in STATE_REFUSALS)):
        return ""
    state = st["state"]
    if state == "FAULT":
        return (f"state is FAULT ({st['fault']} at cycle {st['fault_cycle']}): clear it "
                f"with `prc-host reset {device}`")
    if cmd == "arm" and state in ("ARMED", "RUNNING"):
        return f"already {state}: `prc-host disarm {device}` first for a fresh run"
    if cmd == "start" and state == "VENTED":
        return f"arm it first: `prc-host arm {device}` and stream a reference"
    if cmd in ("stop", "disarm") and state == "VENTED":
        return "it is already vented"
    if cmd == "config set" and state != "VENTED" and "first" not in why:
        return f"state is {state}: `prc-host disarm {device}` first"
    return ""


def run_on(client, cmd: str, args: dict, label: str) -> tuple[bool, str]:
    """``(ok, line)`` of one command on one device."""
    from prc_control.host.net.client import CommandFailed

    device = client.keys.device
    try:
        result = client.command(cmd, timeout_s=60.0, **args)
    except CommandFailed as exc:
        try:
            st = client.command("status")
        except CommandFailed:
            st = None
        why = str(exc).removeprefix(f"{device} {cmd}: ")
        more = hint(device, label, st, why)
        return False, f"{device}: {label} refused: {why}" + (f"; {more}" if more else "")
    if cmd == "get_config":
        return True, json.dumps({device: result["config"]}, indent=2)
    if cmd == "set_config":  # what changed, as the device now has it
        cfg = result["config"]
        changed = {sec: {k: cfg[sec][k] for k in keys} for sec, keys in args["changes"].items()}
        return True, json.dumps({device: changed}, indent=2)
    if cmd == "learned":
        return True, learned_text(device, args["action"], result)
    return True, line(device, result)


def learned_text(device: str, action: str, result: dict) -> str:
    """What a ``learned`` command did, for the operator."""
    if action == "save":
        return f"{device}: learned state saved to {result['saved']}"
    if action == "clear":
        return f"{device}: removed {len(result['removed'])} learned state(s)"
    if action == "load":
        return f"{device}: {result['learned']}"
    lines = [f"{device}: {len(result['states'])} learned state(s) in {result['directory']} "
             f"(this configuration's file: {result['current']})"]
    for e in result["states"]:
        if "refused" in e:
            lines.append(f"  {e['file']}: {e['refused']}")
        else:
            mark = " (current)" if e["file"] == result["current"] else ""
            lines.append(f"  {e['file']}{mark}: {e['method']}, {e['steps']} steps, saved on "
                         f"{e['reason'] or 'request'}, {e['bytes']} bytes")
    return "\n".join(lines)


def devices_of(args, session) -> list[str]:
    if args.all:
        found = C.live_devices(session, args.prefix)
        if not found:
            raise SystemExit(f"prc-host {args.command}: no live device under "
                             f"{args.prefix}/*/alive")
        return found
    if not args.devices:
        raise SystemExit(f"prc-host {args.command}: name a DEVICE or give --all")
    return args.devices


def parse_changes(pairs: list[str]) -> dict:
    """``section.key=value`` pairs as set_config's ``changes``; values are TOML values
    (``0.02``, ``true``, ``"esn"``; a bare word is taken as a string)."""
    changes: dict = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or not dot or not section or not name:
            raise SystemExit(f"prc-host config set: {pair!r}: expected section.key=value, "
                             f"e.g. controller.kp=0.02")
        try:
            value = tomllib.loads(f"v = {raw.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw.strip()
        changes.setdefault(section, {})[name] = value
    return changes


def _run(args: argparse.Namespace) -> int:
    from prc_control.host.net.client import EdgeClient

    cmd, label, payload = args.edge_cmd, args.command, {}
    if args.command == "arm" and args.fresh:
        payload = {"fresh": True}
    elif args.command == "gains":
        payload = {k: v for k, v in (("kp", args.kp), ("kd", args.kd)) if v is not None}
        if not payload:
            raise SystemExit("prc-host gains: give --kp and/or --kd")
        payload.update({"channel": args.channel} if args.channel else {})
    elif args.command == "method":
        payload = {"method": args.method_name}
        payload.update({k: v for k, v in (("kp", args.kp), ("kd", args.kd)) if v is not None})
        payload.update({"channel": args.channel} if args.channel else {})
    elif args.command == "learned":
        label = f"learned {args.action}"
        payload = {"action": args.action}
    elif args.command == "config":
        label = f"config {args.action}"
        cmd = "get_config" if args.action == "get" else "set_config"
        if args.action == "set":
            payload = {"changes": parse_changes(args.pairs)}
    session = C.open_from_args(args)
    ok_all = True
    try:
        clients = [EdgeClient(session, d, args.prefix) for d in devices_of(args, session)]
        if cmd == "start" and not args.detach:
            return _start_and_drive(clients)
        for client in clients:
            ok, text = run_on(client, cmd, payload, label)
            ok_all &= ok
            print(text, file=sys.stdout if ok else sys.stderr, flush=True)
    finally:
        session.close()
    return 0 if ok_all else 1


def _start_and_drive(clients) -> int:
    """Start the devices and stay while any runs, as their driver: Ctrl-C or SIGTERM stops
    them, and if this host dies or loses its network their edges stop (DRIVER_LOST)."""
    import time

    from prc_control.host.net.motion import stopping

    ok_all = True
    with stopping(clients, "prc-host start"):
        running = []
        for client in clients:
            runs = client.command("status").get("completed_runs", 0)
            ok, text = run_on(client, "start", {}, "start")
            ok_all &= ok
            print(text, file=sys.stdout if ok else sys.stderr, flush=True)
            if ok:
                running.append((client, runs))
        while running:
            time.sleep(0.2)
            for client, runs in list(running):
                st = client.command("status")
                if st["state"] != "RUNNING":
                    running.remove((client, runs))
                    print(line(client.keys.device, st) + why_stopped(client.keys.device, st,
                                                                    runs), flush=True)
    return 0 if ok_all else 1


def why_stopped(device: str, st: dict, runs_before: int) -> str:
    """Why a device that was started is no longer RUNNING, and what to do next."""
    if st["state"] == "ARMED" and st.get("completed_runs", 0) > runs_before:
        return (f"; stopped by itself: its reference ran out at sample {st['ref_index']} "
                f"(`prc-host send --device {device} ...`, or disarm, arm and stream a new "
                f"one)")
    if st["state"] == "ARMED":
        return "; stopped by a stop command"
    return ""


def _targets(p: argparse.ArgumentParser, first: tuple = ()) -> None:
    """Zenoh arguments, the positionals ``first`` (name, kwargs), then DEVICE... / --all."""
    C.add_zenoh_args(p)
    for name, kwargs in first:
        p.add_argument(name, **kwargs)
    p.add_argument("devices", nargs="*", metavar="DEVICE", help="device name(s)")
    p.add_argument("--all", action="store_true", help="every live device under the prefix")


def _channel_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--channel", metavar="NAME",
                   help="only this channel of a multi-channel edge (default: every channel)")


def add_parsers(sub) -> None:
    for name, what in SIMPLE.items():
        p = sub.add_parser(name, help=what, description=f"{name}: {what}.",
                           epilog=f"example: prc-host {name} edge-1")
        _targets(p)
        if name == "arm":
            p.add_argument("--fresh", action="store_true",
                           help="start learning from zero: ignore the last run's learning "
                                "and any learned-state file")
        if name == "start":
            p.add_argument("--detach", action="store_true",
                           help="return at once; the device runs on what is buffered, "
                                "unwatched, and faults by underrun when it runs out")
        p.set_defaults(func=_run, edge_cmd=name, detach=False)
    g = sub.add_parser("gains", help="set the PD gains in place (bumpless)",
                       epilog="example: prc-host gains edge-1 --kp 0.01 --kd 0.0001")
    _targets(g)
    g.add_argument("--kp", type=float, help="K_P, kPa/deg")
    g.add_argument("--kd", type=float, help="K_D, kPa s/deg")
    _channel_arg(g)
    g.set_defaults(func=_run, edge_cmd="set_gains")
    m = sub.add_parser("method", help="a new controller of another method",
                       epilog="example: prc-host method prc edge-1")
    _targets(m, (("method_name", {"choices": P.METHODS, "metavar": "METHOD",
                                  "help": f"one of {', '.join(P.METHODS)}"}),))
    m.add_argument("--kp", type=float, help="K_P, kPa/deg")
    m.add_argument("--kd", type=float, help="K_D, kPa s/deg")
    _channel_arg(m)
    m.set_defaults(func=_run, edge_cmd="set_method")
    ls = sub.add_parser("learned", help="the device's learned states: save, load, list, clear",
                        formatter_class=argparse.RawDescriptionHelpFormatter,
                        description="learned: the readout's learned state on the device "
                                    "(learning.state_dir). save: now (any state); load: into "
                                    "the armed controller (ARMED); list; clear (not "
                                    "RUNNING). On arm the device loads the state of its "
                                    "configuration by itself.",
                        epilog="examples:\n  prc-host learned list edge-1\n"
                               "  prc-host learned save edge-1\n  prc-host learned clear edge-1")
    _targets(ls, (("action", {"choices": P.LEARNED_ACTIONS}),))
    ls.set_defaults(func=_run, edge_cmd="learned")
    c = sub.add_parser("config", help="the device's configuration: get, or set keys",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="config get: the device's whole configuration as JSON.\n"
                                   "config set: change keys of the [controller] section (not "
                                   "while RUNNING)\nor of the [supervisor] section (only "
                                   "while VENTED); prints the keys changed,\nas the device "
                                   "now has them. Other sections change in the file, with a "
                                   "restart.",
                       epilog="examples:\n  prc-host config get edge-1\n"
                              "  prc-host config set edge-1 --key controller.kp=0.02 "
                              "--key supervisor.angle_max_deg=80")
    _targets(c, (("action", {"choices": ("get", "set"),
                             "help": "get: print the configuration; set: change --key values"}),))
    c.add_argument("--key", dest="pairs", action="append", default=[],
                   metavar="SECTION.KEY=VALUE",
                   help="a key to set (repeatable), its value as in TOML: controller.kp=0.02, "
                        "controller.method=esn, supervisor.angle_max_deg=80")
    c.set_defaults(func=_run, edge_cmd="get_config")
