"""``prc-host router``: a zenoh router in a Python session (there is no zenohd on PyPI)."""

from __future__ import annotations

import argparse
import json
import sys

from prc_control.host.net import common as C

DEFAULT_LISTEN = "tcp/127.0.0.1:7448"

DESCRIPTION = f"""\
Open a zenoh router: a session in mode "router" that edges and host tools connect to as
clients (deploy/zenoh/edge-client.json5, deploy/zenoh/host-client.json5), so a host sees
every edge of a fleet through one endpoint. Prints its endpoints and zenoh id, one line
per client or peer that connects or leaves, and runs until Ctrl-C or SIGTERM (exit 0).
Without --listen and --config it listens on {DEFAULT_LISTEN}; with --config the file's
settings apply (the mode is forced to router) and --listen endpoints are added."""

EXAMPLES = f"""\
  prc-host router                                       # {DEFAULT_LISTEN}
  prc-host router --config deploy/zenoh/router.json5
  prc-host router --listen tcp/0.0.0.0:7448             # reachable from the network
  # then: prc-edge run --config edge.toml   with [zenoh] config_file = edge-client.json5
  #       prc-host devices --zenoh-config deploy/zenoh/host-client.json5
"""


def make_router_config(config_file: str, listen: list[str] | None):
    """The router's zenoh configuration (mode forced to router)."""
    from prc_control.shared.zenoh_config import make_config

    if not config_file and not listen:
        listen = [DEFAULT_LISTEN]
    cfg = make_config(config_file, "router", listen, None)
    cfg.insert_json5("mode", json.dumps("router"))
    return cfg


def endpoints(cfg) -> list[str]:
    try:
        return list(json.loads(cfg.get_json("listen/endpoints")))
    except (ValueError, TypeError):
        return []


def run(args: argparse.Namespace) -> int:
    import zenoh

    try:
        cfg = make_router_config(args.config, args.listen)
        session = zenoh.open(cfg)
    except (ValueError, zenoh.ZError) as exc:
        print(f"prc-host router: cannot open the router: {exc}", file=sys.stderr)
        return 1
    stop = C.StopFlag()
    events = session.info.declare_transport_events_listener(zenoh.handlers.RingChannel(256))
    try:
        print(f"router: listening on {', '.join(endpoints(cfg)) or '(config)'} "
              f"(zid {session.info.zid()}); Ctrl-C stops", flush=True)
        while not stop.wait(0.2):
            for ev in C.drain(events):
                t = ev.transport
                verb = "joined" if ev.kind == zenoh.SampleKind.PUT else "left"
                if not args.quiet:
                    print(f"router: {str(t.whatami).lower()} {t.zid} {verb}", flush=True)
    finally:
        events.undeclare()
        session.close()
        stop.restore()
    print(f"router: stopped on {stop.signal or 'exit'}", flush=True)
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("router", help="run a zenoh router for a fleet",
                       **C.parser_kwargs(DESCRIPTION, EXAMPLES))
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help=f"endpoint to listen on, repeatable (default {DEFAULT_LISTEN})")
    p.add_argument("--config", metavar="FILE.json5", default="",
                   help="zenoh JSON5 configuration, e.g. deploy/zenoh/router.json5")
    p.add_argument("--quiet", action="store_true", help="no line per joining/leaving session")
    p.set_defaults(func=run)
