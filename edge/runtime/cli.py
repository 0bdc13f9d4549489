"""``prc-edge run | check-config | vent``: the daemon's command line."""

from __future__ import annotations

import argparse
import sys

from prc_control.edge.runtime.config import ConfigError, load_config

RUN_HELP = """\
Run the control loop with the configuration FILE (TOML; see deploy/edge.toml, every key
commented), or without --config on the embedded defaults: the values that file lists
(simulated hardware, zenoh listening on tcp/127.0.0.1:7447) but for its example IIO
channel map. Without a network bridge the reference comes from a local source:

  --reference sine:freq=0.1,min=10,max=50[,duration=60]   (deg, Hz, s)
  --reference csv:PATH    one sample per control period (deg), first column
  --reference step:at=5,low=10,high=40,duration=30   (any kind of prc-host send;
                          all but an endless sine need duration=S)

With a local reference the loop arms and starts at once and exits when a finite
reference ends. Faults (sensor NaN / out of range / stuck, reference underrun, RLS
divergence, consecutive overruns) vent the outputs in the same cycle and latch.
SIGTERM or SIGINT vents, deactivates the hardware and exits 0. Under systemd
(Type=notify) READY=1 is sent after warm-up and WATCHDOG=1 from the loop itself.
"""


def _load(path: str, tool: str):
    try:
        return load_config(path)
    except ConfigError as exc:
        print(f"{tool}: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def _run(args: argparse.Namespace) -> int:
    from prc_control.edge.hardware import HardwareError
    from prc_control.edge.runtime.app import EdgeApp

    cfg = _load(args.config, "prc-edge run")
    if args.time_scale is not None:
        if not 0.01 <= args.time_scale <= 1000:
            raise SystemExit(f"prc-edge run: --time-scale {args.time_scale}: must be in "
                             f"[0.01, 1000]")
        cfg["hardware"]["sim"]["time_scale"] = args.time_scale
    if args.seconds is not None and not args.seconds > 0:
        raise SystemExit(f"prc-edge run: --seconds {args.seconds}: must be > 0")
    _endpoints(cfg, args)
    if args.channels is not None:
        from prc_control.edge.runtime.channels import apply_shorthand

        try:
            apply_shorthand(cfg, args.channels)
        except ValueError as exc:
            raise SystemExit(f"prc-edge run: {exc}") from None
    try:
        app = EdgeApp(cfg, reference=args.reference, record=args.record, seconds=args.seconds)
        return app.run()
    except (HardwareError, ValueError) as exc:
        print(f"prc-edge run: {exc}", file=sys.stderr)
        return 1


def _endpoints(cfg: dict, args: argparse.Namespace) -> None:
    """--listen / --connect into the configuration, checked; a listen port in use is one
    line before anything starts."""
    from prc_control.shared.endpoints import check_endpoints, check_free
    from prc_control.shared.zenoh_config import DEFAULT_EDGE_ENDPOINT

    z = cfg["zenoh"]
    try:
        if args.listen:
            z["listen"] = check_endpoints(args.listen, "--listen")
        if args.connect:
            z["connect"] = check_endpoints(args.connect, "--connect")
        if z["enabled"]:
            where = "--listen" if args.listen else "zenoh.listen"
            for endpoint in z["listen"] or ([] if z["config_file"] else
                                            [DEFAULT_EDGE_ENDPOINT]):
                check_free(endpoint, where)
    except ValueError as exc:
        raise SystemExit(f"prc-edge run: {exc}") from None


def _check(args: argparse.Namespace) -> int:
    cfg = _load(args.config, "prc-edge check-config")
    n = len(cfg.get("channels") or {})
    print(f"{args.config}: OK ({cfg['hardware']['backend']} hardware, "
          f"{cfg['controller']['method']}, {cfg['loop']['rate_hz']:g} Hz"
          + (f", {n} channels: {', '.join(cfg['channels'])})" if n > 1 else ")"))
    return 0


def _vent(args: argparse.Namespace) -> int:
    from prc_control.edge.hardware import HardwareError, make_channel_hardware
    from prc_control.edge.runtime.channels import channel_specs

    cfg = _load(args.config, "prc-edge vent")
    try:
        every = make_channel_hardware(cfg, [(s.name, s.cfg) for s in channel_specs(cfg)],
                                      1.0 / cfg["loop"]["rate_hz"])
    except HardwareError as exc:
        print(f"prc-edge vent: {exc}", file=sys.stderr)
        return 1
    hw = every[0]
    try:
        for one in every:  # every channel's outputs (a shared rig's views: all of them)
            one.configure()
        for one in every:
            one.safe_state()
    except HardwareError as exc:
        print(f"prc-edge vent: {exc}", file=sys.stderr)
        return 1
    finally:
        for one in every:
            one.close()
    if hw.stage.any_flow:  # a flow valve vents by its own voltage
        what = ", ".join(f"{name} {v:g} {'V' if flow else 'kPa'}" for name, v, flow in
                         zip(("actuator", "reservoir"), hw.output_values, hw.stage.flow,
                             strict=True))
    else:
        what = f"{hw.safe_kpa:g} kPa"
    print(f"prc-edge vent: outputs at the safe value {what} ({hw.name} hardware)")
    return 0


def add_parsers(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the control loop", description=RUN_HELP,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", metavar="FILE",
                   help="edge configuration (TOML; default: the embedded defaults)")
    p.add_argument("--reference", metavar="SPEC", help="local reference source (see above)")
    p.add_argument("--record", metavar="FILE", help="store every telemetry record in FILE")
    p.add_argument("--seconds", type=float, metavar="S", help="stop after S seconds of control")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to listen on, repeatable, replacing [zenoh] listen "
                        "(e.g. tcp/0.0.0.0:7447 to accept hosts on the LAN)")
    p.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to connect to, repeatable, replacing [zenoh] connect "
                        "(e.g. a router: tcp/192.168.1.10:7448)")
    p.add_argument("--time-scale", type=float, metavar="X",
                   help="sim backend: run X times faster than real time")
    p.add_argument("--channels", type=int, metavar="N",
                   help="sim backend: N actuator channels ch1..chN in one group, each its "
                        "own plant (seeded apart), controller and supervisor, in one loop; "
                        "a file declares named ones with [channels.<name>] tables")
    p.set_defaults(func=_run)
    c = sub.add_parser("check-config", help="validate a configuration without starting",
                       description="Validate FILE: unknown keys, wrong types and out-of-range "
                                   "values are reported with the key and the reason; exit 2.")
    c.add_argument("config", metavar="FILE")
    c.set_defaults(func=_check)
    v = sub.add_parser("vent", help="drive the outputs to the safe value and exit",
                       description="Configure the hardware of FILE, write the safe (vented) "
                                   "command to every valve, close. For systemd's "
                                   "ExecStartPre/ExecStopPost: a DAC keeps its last value "
                                   "when a process dies.")
    v.add_argument("--config", required=True, metavar="FILE")
    v.set_defaults(func=_vent)
