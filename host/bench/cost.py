"""``prc-host bench cost --device D``: the edge's compute-cost table next to this host's.

The edge runs ``prc-edge bench cost`` in a child process when asked through its command
queryable (its control loop keeps running); this host runs the same benchmark locally;
both tables are printed side by side.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

from prc_control.host.net.cli import add_connection_args
from prc_control.host.net.client import CommandFailed, EdgeClient, open_session


def _local(quick: bool) -> dict:
    out = Path(tempfile.mkdtemp()) / "cost.json"
    cmd = [sys.executable, "-m", "prc_control.edge.cli", "bench", "cost", "--json", str(out)]
    if quick:
        cmd.append("--quick")
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())


def _run(args) -> int:
    quick = not args.full
    session = open_session(args.zenoh_config, args.connect)
    try:
        client = EdgeClient(session, args.device, args.prefix)
        print(f"[bench cost] asking {args.device} (the edge keeps controlling meanwhile)...",
              file=sys.stderr)
        try:
            edge = client.command("bench", timeout_s=args.timeout, quick=quick)
        except CommandFailed as exc:
            print(f"prc-host bench cost: {exc}", file=sys.stderr)
            return 1
    finally:
        session.close()
    print("[bench cost] running the same benchmark on this host...", file=sys.stderr)
    host = _local(quick)
    rows_h = {(r["method"], r["n"]): r for r in host["results"]}
    print(f"{'method':<8}{'n':>6}{'edge median ns':>16}{'host median ns':>16}{'edge/host':>11}")
    for r in edge["results"]:
        h = rows_h.get((r["method"], r["n"]))
        ratio = r["median_ns"] / h["median_ns"] if h else float("nan")
        print(f"{r['method']:<8}{r['n']:>6}{r['median_ns']:>16.0f}"
              f"{(h['median_ns'] if h else float('nan')):>16.0f}{ratio:>11.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"edge": edge, "host": host}, indent=2))
    return 0


def add_parser(bench_sub) -> None:
    p = bench_sub.add_parser("cost", help="the edge's compute-cost table next to this host's",
                             description=__doc__)
    add_connection_args(p)
    p.add_argument("--full", action="store_true",
                   help="the full benchmark (minutes) instead of --quick")
    p.add_argument("--timeout", type=float, default=900.0, metavar="S")
    p.add_argument("--json", metavar="PATH")
    p.set_defaults(func=_run)
