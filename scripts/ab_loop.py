"""Old/new A/B of the real loop: ``prc-edge bench loop`` of two checkouts, alternating.

    python scripts/ab_loop.py OLD_CHECKOUT NEW_CHECKOUT [--rounds 5] [--seconds 20]
                              [-- more bench loop arguments, e.g. --rate 1000]

Each CHECKOUT is a folder with this project installed in its own ``.venv`` (``make
.venv/.installed-test`` there; e.g. ``git worktree add /tmp/base <rev>``). The two take
turns, ``--rounds`` times, each running ``prc-edge bench loop --seconds S --json`` in a
process of its own. Printed: each version's median over rounds of compute p50, lateness
p99 and overruns, and the median over rounds of the new/old compute ratio of the same
round. Alternating short runs puts the machine's slow and quick phases on both versions
alike, which separate runs cannot do.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path


def bench(checkout: Path, seconds: float, extra: list[str]) -> dict:
    exe = checkout / ".venv" / "bin" / "prc-edge"
    if not exe.exists():
        raise SystemExit(f"ab_loop: {exe} is missing: run `make .venv/.installed-test` in "
                         f"{checkout}")
    with tempfile.NamedTemporaryFile(suffix=".json") as out:
        subprocess.run([str(exe), "bench", "loop", "--seconds", str(seconds), "--json",
                        out.name, *extra], check=True, cwd=checkout,
                       stdout=subprocess.DEVNULL)
        return json.loads(Path(out.name).read_text())


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[1])
    p.add_argument("old", type=Path)
    p.add_argument("new", type=Path)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("extra", nargs="*", help="after --: more prc-edge bench loop arguments")
    args = p.parse_args()
    runs: dict[str, list[dict]] = {"old": [], "new": []}
    for r in range(args.rounds):
        for name in ("old", "new") if r % 2 == 0 else ("new", "old"):
            runs[name].append(bench(getattr(args, name), args.seconds, args.extra))
        o, n = runs["old"][-1], runs["new"][-1]
        print(f"round {r + 1}/{args.rounds}: compute p50 {o['compute_us']['p50']:.2f} / "
              f"{n['compute_us']['p50']:.2f} us, lateness p99 {o['lateness_us']['p99']:.2f} "
              f"/ {n['lateness_us']['p99']:.2f} us, overruns {o['overruns']} / "
              f"{n['overruns']}", file=sys.stderr, flush=True)

    def med(name: str, key: str, q: str | None = None) -> float:
        return statistics.median(x[key][q] if q else x[key] for x in runs[name])

    ratio = statistics.median(n["compute_us"]["p50"] / o["compute_us"]["p50"]
                              for o, n in zip(runs["old"], runs["new"], strict=True))
    print(f"{'':8s} {'compute p50 us':>15s} {'lateness p99 us':>16s} {'overruns':>9s}")
    for name in ("old", "new"):
        print(f"{name:8s} {med(name, 'compute_us', 'p50'):15.2f} "
              f"{med(name, 'lateness_us', 'p99'):16.2f} {med(name, 'overruns'):9.0f}")
    print(f"new/old compute p50, median of the rounds' ratios: {ratio:.3f} "
          f"({args.rounds} rounds of {args.seconds:g} s, alternating)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
