"""``prc-host monitor``: a live terminal view of every device (plain ANSI, no curses)."""

from __future__ import annotations

import argparse
import collections
import math
import sys
import time
from dataclasses import dataclass, field

from prc_control.host.net import common as C
from prc_control.shared import protocol as P

DESCRIPTION = """\
A live view per device, refreshed about 5 times a second: state and fault, the reference
(while RUNNING) and the measured angle (numbers, and a gauge: R reference, A angle, * both),
the error and its RMS over the last second of RUNNING rows, the valve command, the wake-up
lateness (last row, and the edge's p99 from its status), overruns, the reference buffer
level, the telemetry rate and lost batches (from gaps in seq). Data come from <prefix>/*/telemetry,
<prefix>/*/status and the liveliness tokens <prefix>/*/alive; a device silent for 2 s is
shown as stale, one whose token went away as gone. Ctrl-C quits. --once waits --wait
seconds, prints one plain snapshot (no escape codes) and exits."""

EXAMPLES = """\
  prc-host monitor                                  # every device, until Ctrl-C
  prc-host monitor --device edge-1 --range 0 60
  prc-host monitor --once --wait 2 > snapshot.txt
  prc-host monitor --zenoh-config deploy/zenoh/host-client.json5
"""

COLORS = {"RUNNING": "\x1b[32m", "ARMED": "\x1b[33m", "FAULT": "\x1b[1;31m",
          "stale": "\x1b[2m", "gone": "\x1b[2m"}
RESET = "\x1b[0m"
HEADER = ["DEVICE", "STATE", "FAULT", "REF_DEG", "ANGLE_DEG", "ERR_DEG", "RMS_1S", "CMD_KPA",
          "LATE_US", "P99_US", "OVERRUNS", "BUFFER", "TEL_HZ", "LOST"]
STALE_S = 2.0


@dataclass
class DeviceView:
    """What the monitor knows of one device."""

    name: str
    alive: bool | None = None
    status: dict = field(default_factory=dict)
    row: dict = field(default_factory=dict)
    last_seen: float = -math.inf
    seq: C.SeqTracker = field(default_factory=C.SeqTracker)
    arrivals: collections.deque = field(default_factory=collections.deque)
    errors: collections.deque = field(default_factory=lambda: collections.deque(maxlen=4000))

    def on_telemetry(self, fields: list[str], rows, seq: int, now: float) -> None:
        self.seq.add(seq)
        self.last_seen = now
        self.arrivals.append((now, rows.shape[0]))
        if rows.shape[0]:
            self.row = dict(zip(fields, rows[-1].tolist(), strict=True))
        if "ref_deg" in fields and "angle_deg" in fields and "state" in fields:
            ir, ia, st = fields.index("ref_deg"), fields.index("angle_deg"), fields.index("state")
            self.errors.extend((now, r[ir] - r[ia]) for r in rows.tolist() if r[st] == 2.0)
        while self.errors and self.errors[0][0] < now - 1.0:
            self.errors.popleft()

    def rate_hz(self, now: float, window_s: float = 2.0) -> float:
        """Rows per second over the last ``window_s`` of arrivals (0 when silent)."""
        while self.arrivals and self.arrivals[0][0] < now - window_s:
            self.arrivals.popleft()
        if len(self.arrivals) < 2:
            return 0.0
        span = self.arrivals[-1][0] - self.arrivals[0][0]
        rows = sum(n for _, n in self.arrivals) - self.arrivals[0][1]
        return rows / span if span > 0 else 0.0

    def state(self, now: float) -> str:
        if self.alive is False:
            return "gone"
        st = self.status.get("state") or _state_name(self.row.get("state"))
        if now - self.last_seen > STALE_S:
            return f"{st or '?'} stale" if st else "stale"
        return st or "?"


def _state_name(code) -> str:
    names = ("VENTED", "ARMED", "RUNNING", "FAULT")
    return names[int(code)] if isinstance(code, float) and code in (0, 1, 2, 3) else ""


def _num(v, fmt: str = ".2f") -> str:
    return format(v, fmt) if isinstance(v, (int, float)) and math.isfinite(v) else "-"


def gauge(ref, angle, lo: float, hi: float, width: int = 24) -> str:
    """``|---R--A---|``: where the reference and the angle sit in ``[lo, hi]``."""
    cells = ["-"] * width

    def put(v, ch: str) -> None:
        if isinstance(v, float) and math.isfinite(v):
            i = min(width - 1, max(0, int((v - lo) / (hi - lo) * (width - 1) + 0.5)))
            cells[i] = "*" if cells[i] not in ("-", ch) else ch
    put(ref, "R")
    put(angle, "A")
    return "|" + "".join(cells) + "|"


class Monitor:
    """Subscriptions (ring channels) and the per-device views."""

    def __init__(self, session, prefix: str, device: str | None) -> None:
        import zenoh

        ring = zenoh.handlers.RingChannel
        self.session, self.prefix = session, prefix
        self.only = None if device in (None, "all") else device
        self.views: dict[str, DeviceView] = {}
        self.tel = session.declare_subscriber(C.key_for(prefix, device, "telemetry"), ring(4096))
        self.st = session.declare_subscriber(C.key_for(prefix, device, "status"), ring(1024))
        self.live = session.liveliness().declare_subscriber(C.key_for(prefix, device, "alive"),
                                                            ring(1024), history=True)

    def view(self, name: str) -> DeviceView:
        return self.views.setdefault(name, DeviceView(name))

    def ask_status(self, timeout_s: float = 0.5) -> None:
        """Fill in the status of every live device at once (for a first snapshot)."""
        names = [self.only] if self.only else C.live_devices(self.session, self.prefix,
                                                             timeout_s)
        for dev, st in C.status_queries(self.session, self.prefix, names, timeout_s).items():
            if isinstance(st, dict):
                v = self.view(dev)
                v.status, v.alive = st, True

    def poll(self) -> None:
        import zenoh

        now = time.monotonic()
        for s in C.drain(self.live):
            dev = C.device_of(str(s.key_expr), self.prefix, "alive")
            if dev:
                self.view(dev).alive = s.kind == zenoh.SampleKind.PUT
        for s in C.drain(self.st):
            dev = C.device_of(str(s.key_expr), self.prefix, "status")
            try:
                status = P.decode_status(s.payload.to_bytes())
            except P.ProtocolError:
                continue
            if dev:
                v = self.view(dev)
                v.status = status
                v.last_seen = now
        for s in C.drain(self.tel):
            dev = C.device_of(str(s.key_expr), self.prefix, "telemetry")
            try:
                seq, fields, rows = P.decode_telemetry(s.payload.to_bytes())
            except P.ProtocolError:
                continue
            if dev:
                self.view(dev).on_telemetry(fields, rows, seq, now)

    def render(self, lo: float, hi: float, color: bool) -> str:
        now = time.monotonic()
        out = []
        for name in sorted(self.views):
            v = self.views[name]
            r, st = v.row, v.status
            state = v.state(now)
            errs = [e for _, e in v.errors]
            rms = math.sqrt(sum(e * e for e in errs) / len(errs)) if errs else math.nan
            ang = r.get("angle_deg")
            ref = r.get("ref_deg") if r.get("state") == 2.0 else None  # stale otherwise
            err = ref - ang if ref is not None and ang is not None else None
            fault = st.get("fault") or (f"code {int(r['fault'])}" if r.get("fault") else "NONE")
            level = st.get("buffer_level", r.get("ref_level"))
            cap = st.get("buffer_capacity")
            out.append([name, state, fault if fault != "NONE" else "-", _num(ref), _num(ang),
                        _num(err), _num(rms), _num(r.get("command_kpa"), ".1f"),
                        _num(r.get("lateness_us"), ".0f"),
                        _num(st.get("lateness_p99_us"), ".0f"),
                        _num(st.get("overruns", r.get("overruns")), ".0f"),
                        f"{_num(level, '.0f')}/{cap}" if cap else _num(level, ".0f"),
                        _num(v.rate_hz(now), ".0f"), v.seq.lost, gauge(ref, ang, lo, hi)])
        text = C.table(HEADER + [f"{lo:g} .. {hi:g} deg"], out) if out else \
            f"no device yet under {self.prefix}/*/ (waiting for telemetry, status or liveliness)"
        if color:
            for word, code in COLORS.items():
                text = text.replace(f"  {word}", f"  {code}{word}{RESET}")
        return text

    def close(self) -> None:
        for e in (self.live, self.st, self.tel):
            e.undeclare()


def run(args: argparse.Namespace) -> int:
    prefix = C.check_prefix(args.prefix)
    lo, hi = args.range
    if not hi > lo:
        raise SystemExit("prc-host monitor: --range LO HI needs LO < HI")
    session = C.open_from_args(args)
    stop = C.StopFlag()
    mon = Monitor(session, prefix, args.device)
    tty = sys.stdout.isatty() and not args.once
    try:
        mon.ask_status()
        if args.once:
            end = time.monotonic() + args.wait
            while not stop and time.monotonic() < end:
                mon.poll()
                stop.wait(0.05)
            mon.poll()
            print(mon.render(lo, hi, color=False))
            return 0 if mon.views else 1
        period = 1.0 / args.rate if tty else max(1.0, 1.0 / args.rate)
        if tty:
            sys.stdout.write("\x1b[?25l")  # hide the cursor
        while not stop:
            mon.poll()
            head = (f"prc-host monitor  {prefix}/{args.device}  "
                    f"{time.strftime('%H:%M:%S')}  (Ctrl-C quits)")
            body = mon.render(lo, hi, color=tty and not args.no_color)
            if tty:
                sys.stdout.write("\x1b[H\x1b[J" + head + "\n\n" + body + "\n")
            else:
                sys.stdout.write(head + "\n" + body + "\n\n")
            sys.stdout.flush()
            stop.wait(period)
    finally:
        if tty:
            sys.stdout.write("\x1b[?25h\n")
            sys.stdout.flush()
        mon.close()
        session.close()
        stop.restore()
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("monitor", help="live terminal view of the devices",
                       **C.parser_kwargs(DESCRIPTION, EXAMPLES))
    p.add_argument("--device", metavar="D", default="all", help="one device or all (default)")
    p.add_argument("--once", action="store_true", help="print one snapshot and exit")
    p.add_argument("--wait", type=float, default=1.5, metavar="S",
                   help="with --once: collect for S seconds first (default 1.5)")
    p.add_argument("--rate", type=float, default=5.0, metavar="HZ",
                   help="refresh rate (default 5)")
    p.add_argument("--range", type=float, nargs=2, default=(-10.0, 90.0), metavar=("LO", "HI"),
                   help="gauge range in deg (default -10 90, the supervisor's)")
    p.add_argument("--no-color", action="store_true", help="no colours")
    C.add_zenoh_args(p)
    p.set_defaults(func=run)
