"""Old/new A/B of the compiled controller step, both in one process, alternating.

    python scripts/ab_step.py REV [REV ...] [--cases prc:5,prc-ftf:5,esn:50] [--rounds 40]
                              [--steps 3000]

Each REV is a git revision of this repository, or ``.`` for the working tree. Its ``edge``
package is copied into a temporary folder under a name of its own (``edge_<rev>``, imports
renamed), so that every version is imported side by side. For each case the versions take
turns, ``--rounds`` times, each timing ``--steps`` closed-loop steps with
``edge.bench.cost.timed_steps`` (every step timed in compiled code); printed: the median
over rounds of each version's per-round median step, and the median over rounds of its
ratio to the first version in the same round. Alternating short rounds puts the VM's
slow and quick phases on every version alike, which separate runs cannot do. Also
printed: each version's CPU seconds of its first call, which compiles its step (an empty
cache; the versions compile one after another in this process, under the same load).

Needs revisions whose ``edge.bench.cost`` has ``case_config``, ``_loop_inputs`` and
``timed_steps`` (from commit c40282f on). Run pinned, nothing else running:
``taskset -c 1 chrt -f 50 python scripts/ab_step.py d6b5a8b .``
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from prc_control.shared import methods as M

ROOT = Path(__file__).resolve().parents[1]
PAIRS = {M.pair_name(m, r) for m, r in M.PAIRS}


def _export(rev: str, into: Path) -> str:
    """Copy ``edge`` of ``rev`` into ``into/edge_<name>`` with its imports renamed."""
    name = "edge_wt" if rev == "." else "edge_" + re.sub(r"\W", "_", rev)
    dest = into / name
    if rev == ".":
        shutil.copytree(ROOT / "edge", dest, ignore=shutil.ignore_patterns("__pycache__"))
    else:
        tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev, "edge"],
                             capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(into)], input=tar, check=True)
        (into / "edge").rename(dest)
    for path in dest.rglob("*.py"):
        text = path.read_text()
        # Revisions before the prc_control namespace import bare edge/shared.
        text = re.sub(r"\b(from|import) (prc_control\.)?edge\.", rf"\1 {name}.", text)
        text = re.sub(r"\b(from|import) shared\b", r"\1 prc_control.shared", text)
        text = text.replace('"prc_control.edge.', f'"{name}.')
        path.write_text(text.replace('"edge.', f'"{name}.'))
    return name


#: package -> CPU seconds of its first call, on an empty cache: the compile of
#: ``arena_step`` and ``timed_steps`` (one signature each, whatever the case).
_COMPILED: dict[str, float] = {}


def _prepare(pkg: str, method: str, n: int) -> tuple:
    cost = importlib.import_module(pkg + ".bench.cost")
    controller = importlib.import_module(pkg + ".control.controller")
    kernel = importlib.import_module(pkg + ".control.kernel")
    if hasattr(kernel, "tuple_args"):  # revisions before the one form of state (arena)
        args = kernel.tuple_args(controller.allocate(cost.case_config(method, n)))
    else:
        args = controller.allocate_arena(cost.case_config(method, n))[:2]
    ref, noise = cost._loop_inputs()
    plant = np.zeros(4)
    cpu_s = time.process_time()
    cost.timed_steps(*args, ref, noise, plant, 0, np.zeros(2000, np.int64))  # compile, warm
    cpu_s = time.process_time() - cpu_s
    if pkg not in _COMPILED:
        _COMPILED[pkg] = cpu_s
        print(f"  {pkg}: first call (compiles arena_step, timed_steps) {cpu_s:.1f} CPU-s",
              flush=True)
    return cost.timed_steps, args, ref, noise, plant


def compare(pkgs: list[str], method: str, n: int, rounds: int, steps: int) -> dict:
    """Per-round medians (ns) of each package's step for one case."""
    runs = {p: _prepare(p, method, n) for p in pkgs}
    medians = {p: [] for p in pkgs}
    t_ns = np.zeros(steps, np.int64)
    k0 = 2000
    for _ in range(rounds):
        for p in pkgs:
            timed, args, ref, noise, plant = runs[p]
            timed(*args, ref, noise, plant, k0, t_ns)
            medians[p].append(float(np.median(t_ns)))
        k0 += steps
    return {p: np.array(v) for p, v in medians.items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("revs", nargs="+", metavar="REV", help="git revisions, '.' = working tree")
    ap.add_argument("--cases", default="pd:0,linear:0,prc:5,esn:50,esn:200",
                    help="method:n, comma-separated (default %(default)s)")
    ap.add_argument("--rounds", type=int, default=40, help="alternating rounds per case")
    ap.add_argument("--steps", type=int, default=3000, help="timed steps per round")
    args = ap.parse_args(argv)
    cases = []
    for item in args.cases.split(","):
        method, _, n = item.partition(":")
        if method not in PAIRS or not n.isdigit():
            ap.error(f"--cases {item!r}: expected method:n (a method or a feature x "
                     f"readout pair, e.g. prc-ftf:5), e.g. esn:50")
        cases.append((method, int(n)))
    if args.rounds < 1 or args.steps < 100:
        ap.error(f"--rounds {args.rounds} must be >= 1 and --steps {args.steps} >= 100")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ["NUMBA_CACHE_DIR"] = str(Path(tmp) / "numba-cache")  # nothing stale
        sys.path.insert(0, tmp)
        try:
            pkgs = [_export(rev, Path(tmp)) for rev in args.revs]
        except subprocess.CalledProcessError as exc:
            ap.error(f"cannot export 'edge' of a revision: {exc.stderr.decode().strip()}")
        print(f"{'case':<10}" + "".join(f"{rev:>26}" for rev in args.revs))
        for method, n in cases:
            med = compare(pkgs, method, n, args.rounds, args.steps)
            base = med[pkgs[0]]
            cells = [f"{np.median(med[p]):10.0f} ns ({np.median(med[p] / base):5.3f}x)"
                     for p in pkgs]
            print(f"{method + str(n):<10}" + "".join(f"{c:>26}" for c in cells), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
