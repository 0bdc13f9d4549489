"""A/B of when a test opens its zenoh session to a just-started edge, alternating.

    python scripts/ab_session_ready.py [--rounds 5]

Each round starts two simulated edges (``prc-edge run``, time_scale 10) one after the
other: for one the session is opened at once, as the tests' fixtures did before issue 25's
``tests/edges.py`` ``wait_ready``; for the other once the edge has written its READY
line. Printed per mode: the median over rounds of the seconds from the edge's start to
the first reply of its liveliness token (``EdgeClient.wait_alive``) and of the seconds
from READY to that reply. A session opened before the edge listens connects at zenoh's
connect-retry backoff (1 s, then 2 s and 4 s later), so its wait past READY is up to 4 s.
Taking turns puts the machine's load on both modes alike.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from prc_control.host.net.client import EdgeClient, open_session
from prc_control.shared.endpoints import free_port

CONFIG = """[device]
name = "ab"
[loop]
realtime = false
[hardware.sim]
time_scale = 10.0
[zenoh]
listen = ["tcp/127.0.0.1:{port}"]
"""
READY = "ready in "


def one(tmp: Path, after_ready: bool) -> tuple[float, float]:
    """Seconds from the edge's start to its liveliness reply, and from READY to it."""
    port = free_port()
    cfg, log_path = tmp / "ab.toml", tmp / "ab.log"
    cfg.write_text(CONFIG.format(port=port))
    with open(log_path, "w") as log:
        t0 = time.monotonic()
        proc = subprocess.Popen([sys.executable, "-m", "prc_control.edge.cli", "run",
                                 "--config", str(cfg)], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=log)
    t_ready = None
    try:
        if after_ready:
            while READY not in log_path.read_text() and proc.poll() is None:
                time.sleep(0.02)
        session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        try:
            if not EdgeClient(session, "ab").wait_alive(120.0):
                raise SystemExit(f"the edge did not come up: {log_path.read_text()[-800:]}")
            t_alive = time.monotonic()
        finally:
            session.close()
        while t_ready is None:  # the READY line's own age stamp: the process's age at READY
            for line in log_path.read_text().splitlines():
                if READY in line:
                    t_ready = t0 + float(line.split(READY)[1].split(" s")[0])
            time.sleep(0.02)
    finally:
        proc.send_signal(2)
        proc.wait(timeout=60)
    return t_alive - t0, t_alive - t_ready


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    rows: dict[str, list[tuple[float, float]]] = {"at once": [], "after READY": []}
    with tempfile.TemporaryDirectory(prefix="prc-ab-ready-") as name:
        for _ in range(args.rounds):
            rows["at once"].append(one(Path(name), after_ready=False))
            rows["after READY"].append(one(Path(name), after_ready=True))
    print(f"{'session opened':<16}{'start to alive s':>18}{'READY to alive s':>18}"
          f"  (median of {args.rounds})")
    for mode, got in rows.items():
        print(f"{mode:<16}{statistics.median(r[0] for r in got):>18.2f}"
              f"{statistics.median(r[1] for r in got):>18.2f}"
              f"  READY to alive per round: {', '.join(f'{r[1]:.2f}' for r in got)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
