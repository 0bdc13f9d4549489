"""``prc-edge bench scale``: how many actuator channels one loop keeps on time.

For each case (a controller: PRC with RLS, PRC with the O(d) readout, ESN N = 50 and
N = 200) and each rate, the real loop (``bench_loop``: SCHED_FIFO when permitted, the
simulated plants, a 0.1 Hz sine) runs with N channels; a run *keeps time* when its p99
lateness is at most ``--lateness-us`` and no cycle of its own ran past the next deadline.
An overrun whose cycle *woke* more than half a period late, or took over 4x a typical
cycle, is the machine's (the thread was not scheduled: a virtualised or busy machine, which
the empty-cycle floor of ``bench loop --floor`` shows too); those are counted and reported
apart, not held against the channel count. N doubles from 1 until a run fails, then the
boundary is bisected. Each case reports the largest N that kept time, the first that did
not, and the figures of both runs, so the bound (compute per channel, or the machine's
lateness floor) can be read off.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

from prc_control.edge.bench.cost import cpu_name
from prc_control.shared import methods as M

_RLS, _FTF = M.READOUT_NAMES[:2]
_ESN = M.ESN[0]
#: The cases of issue 28's table: (label, method, controller overrides): the physical
#: reservoir with each of its readouts, and the paper's ESN at two sizes.
CASES = tuple(
    [(M.pair_name(M.DEFAULT, r), M.DEFAULT, {"readout": r}) for r in (_RLS, _FTF)]
    + [(f"{_ESN} N={n}", _ESN, {"esn_size": n, "readout": _RLS}) for n in (50, 200)])


def keeps_time(result: dict, lateness_us: float) -> bool:
    """p99 lateness within the limit and no overrun of the loop's own making."""
    own = result["overruns"] - result.get("overruns_descheduled", 0)
    return own == 0 and result["lateness_us"]["p99"] <= lateness_us


def _row(r: dict) -> dict:
    return {"channels": r["channels"], "overruns": r["overruns"],
            "overruns_descheduled": r.get("overruns_descheduled", 0),
            "lateness_p99_us": r["lateness_us"]["p99"], "compute_p50_us": r["compute_us"]["p50"],
            "compute_p99_us": r["compute_us"]["p99"], "plant_p50_us": r["plant_us"]["p50"]}


def _bench_in_child(method: str, overrides: dict, rate_hz: float, seconds: float,
                    channels: int) -> dict:
    """``bench_loop`` in a process of its own, as an edge runs: each run starts with the
    memory and caches of a fresh process (runs in one process would pile up every earlier
    loop's state, which gc.freeze keeps)."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "loop.json"
        code = ("import json, sys; from prc_control.edge.bench.loop import bench_loop; "
                "a = json.loads(sys.argv[1]); "
                "r = bench_loop(a['seconds'], a['rate_hz'], method=a['method'], "
                "overrides={'controller': a['overrides']}, channels=a['channels']); "
                "open(a['out'], 'w').write(json.dumps(r))")
        args = {"seconds": seconds, "rate_hz": rate_hz, "method": method,
                "overrides": overrides, "channels": channels, "out": str(out)}
        proc = subprocess.run([sys.executable, "-c", code, json.dumps(args)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        if proc.returncode != 0:
            raise SystemExit(f"prc-edge bench scale: the run of {channels} channels failed "
                             f"({proc.returncode}): {proc.stderr[-400:]}")
        return json.loads(out.read_text())


def search(method: str, overrides: dict, rate_hz: float, seconds: float,
           lateness_us: float, most: int, log) -> dict:
    """The largest channel count in [1, most] that keeps time (0: not even one)."""
    runs: dict[int, dict] = {}

    def run(n: int) -> bool:
        r = _bench_in_child(method, overrides, rate_hz, seconds, n)
        runs[n] = _row(r)
        ok = keeps_time(r, lateness_us)
        log(f"  {n:3d} channels: p99 lateness {r['lateness_us']['p99']:8.1f} us, overruns "
            f"{r['overruns']:5d} ({r['overruns_descheduled']} descheduled), compute "
            f"p50 {r['compute_us']['p50']:7.1f} us: "
            f"{'keeps time' if ok else 'late'}")
        return ok

    good, bad, n = 0, None, 1
    while n <= most and run(n):
        good, n = n, n * 2
    if n <= most:
        bad = n
    elif good < most and run(most):
        good = most
    elif good < most:
        bad = most
    while bad is not None and bad - good > 1:
        mid = (good + bad) // 2
        if run(mid):
            good = mid
        else:
            bad = mid
    return {"keeps_time": good, "first_late": bad,
            "runs": [runs[k] for k in sorted(runs)]}


def main(args: argparse.Namespace) -> int:
    if not args.seconds > 0:
        raise SystemExit(f"prc-edge bench scale: --seconds {args.seconds}: must be > 0")
    rates = [float(x) for x in args.rates.split(",")]
    cases = [c for c in CASES if args.case is None or c[0] in args.case]
    out = {"seconds": args.seconds, "lateness_limit_us": args.lateness_us, "cases": []}
    load0 = os.getloadavg()

    def log(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    for label, method, over in cases:
        for rate in rates:
            log(f"{label} at {rate:g} Hz:")
            found = search(method, over, rate, args.seconds, args.lateness_us, args.most, log)
            out["cases"].append({"case": label, "rate_hz": rate, **found})
            print(f"{label:10s} {rate:6g} Hz: {found['keeps_time']} channels keep time "
                  f"(first late: {found['first_late']})", flush=True)
    out["loadavg"] = [round(v, 2) for v in (*load0, *os.getloadavg())]
    out["machine"] = {"cpu": cpu_name(), "arch": platform.machine(), "cpus": os.cpu_count()}
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))
    return 0


def add_parser(bench_sub: argparse._SubParsersAction) -> None:
    p = bench_sub.add_parser(
        "scale", help="how many channels one loop keeps on time, per controller",
        description=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seconds", type=float, default=10.0,
                   help="each run's duration (default 10; the issue's table: 60)")
    p.add_argument("--rates", default="200,1000", metavar="HZ,HZ",
                   help="loop rates (default 200,1000)")
    p.add_argument("--lateness-us", type=float, default=100.0,
                   help="the p99 lateness a run may have and keep time (default 100)")
    p.add_argument("--most", type=int, default=64, help="largest count tried (default 64)")
    p.add_argument("--case", action="append", choices=[c[0] for c in CASES],
                   help="only this case (repeatable; default all)")
    p.add_argument("--json", type=Path, help="also write the figures to this file")
    p.set_defaults(func=main)
