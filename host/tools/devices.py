"""``prc-host devices``: the live devices (liveliness tokens) and their state."""

from __future__ import annotations

import argparse
import json
import sys

from prc_control.host.net import common as C
from prc_control.shared import methods as M

DESCRIPTION = """\
List the devices that are alive right now and their state.

Every edge holds a zenoh liveliness token <prefix>/<device>/alive while it runs; this
command finds them all (<prefix>/*/alive), then asks each device's command queryable for
its status at the same time, waiting at most --timeout seconds. A device that holds a
token but does not answer in time is listed with state '?' and the reason. An edge of
several actuator channels (docs/channels.md) has a line of its own, then one line per
channel, `<device>/<channel>`, with that channel's state, fault, method, reference index
and buffer level. Exit status 1 when no device is alive."""

EXAMPLES = """\
  prc-host devices                                  # the edge on tcp/127.0.0.1:7447
  prc-host devices --zenoh-config deploy/zenoh/host-client.json5   # a fleet via a router
  prc-host devices --connect tcp/10.0.0.5:7447 --connect tcp/10.0.0.6:7447
  prc-host devices --json | jq '.[] | select(.state == "FAULT")'
"""

COLUMNS = ["DEVICE", "STATE", "FAULT", "METHOD", "REF_INDEX", "BUFFER", "OVERRUNS",
           "LATE_P99_US", "TEL_SEQ", "REJECTED"]


def collect(session, prefix: str, timeout_s: float) -> list[dict]:
    """One dict per live device: ``device`` plus its status, or ``error``."""
    devices = C.live_devices(session, prefix, timeout_s)
    answers = C.status_queries(session, prefix, devices, timeout_s)
    out = []
    for dev in devices:
        st = answers.get(dev, "no answer")
        out.append({"device": dev, **st} if isinstance(st, dict)
                   else {"device": dev, "state": "?", "error": st})
    return out


def row(d: dict) -> list:
    if "error" in d:
        return [d["device"], "?", d["error"], "", "", "", "", "", "", ""]
    fault = d.get("fault", "")
    if d.get("fault_detail"):
        fault += f" ({d['fault_detail'][:40]})"
    rejected = sum(d.get("rejections", {}).values())
    return [d["device"], d.get("state", "?"), fault, d.get("method", ""),
            d.get("ref_index", ""), f"{d.get('buffer_level', 0)}/{d.get('buffer_capacity', 0)}",
            d.get("overruns", ""), f"{d.get('lateness_p99_us', -1):.0f}",
            d.get("telemetry_seq", ""), rejected]


def channel_rows(d: dict) -> list[list]:
    """A line per channel of a multi-channel edge's status (none for one channel)."""
    channels = d.get("channels") or []
    if "error" in d or len(channels) < 2:
        return []
    out = []
    for ch in channels:
        fault = ch.get("fault", "")
        if ch.get("fault_detail"):
            fault += f" ({ch['fault_detail'][:40]})"
        method = ch.get("method", "")
        known = M.BY_NAME.get(method)
        if known is not None and ch.get("readout") not in (None, known.readouts[0]):
            method += f"/{ch['readout']}"  # a readout other than the method's default
        out.append([f"  {d['device']}/{ch.get('name', '?')}", ch.get("state", "?"), fault,
                    method, ch.get("ref_index", ""), ch.get("buffer_level", ""),
                    "", "", "", ""])
    return out


def run(args: argparse.Namespace) -> int:
    prefix = C.check_prefix(args.prefix)
    session = C.open_from_args(args)
    try:
        found = collect(session, prefix, args.timeout)
    finally:
        session.close()
    if args.json:
        json.dump(found, sys.stdout, indent=1)
        print()
        return 0
    if not found:
        print(f"no live device under {prefix}/*/alive (is an edge running and reachable "
              f"through {args.zenoh_config or args.connect or C.DEFAULT_CONNECT}?)")
        return 1
    print(C.table(COLUMNS, [r for d in found for r in (row(d), *channel_rows(d))]))
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("devices", help="list live devices and their state",
                       **C.parser_kwargs(DESCRIPTION, EXAMPLES))
    C.add_zenoh_args(p)
    p.add_argument("--timeout", type=float, default=1.0, metavar="S",
                   help="liveliness and status wait in seconds (default 1.0)")
    p.add_argument("--json", action="store_true", help="print the status dicts as JSON")
    p.set_defaults(func=run)
