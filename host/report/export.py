"""``prc-host export``: a recording (MCAP of any version, or an edge's ``.tel`` file) to CSV
(one row per control cycle) and .npz.

Reads MCAP with the stream reader, which needs no summary: a file left by a killed
recorder is read up to its last whole chunk, and the truncation is reported. Telemetry
comes from the JSON channels of this version's recorder (``prc.Telemetry``, one message per
cycle) or, for older recordings and ``--raw-msgpack`` channels, from the msgpack batches
(used only for a device that has no JSON telemetry in the file).
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from prc_control.host.net import common as C
from prc_control.host.report import rosbag2
from prc_control.shared import protocol as P
from prc_control.shared.telemetry import FAULT_NAMES, STATE_NAMES, code_name

DESCRIPTION = """\
Turn a recording into
  --csv OUT.csv   one line per control cycle: device, seq (of its telemetry batch),
                  log_time_s (the row's time, s since the UNIX epoch: the edge's clock for
                  recordings of this version, the receive time of the batch for older
                  ones, empty for .tel files), every telemetry field (docs/protocol.md gives
                  their units; state and fault as names such as RUNNING and
                  REFERENCE_UNDERRUN), then method and run_id (empty where not recorded);
  --npz OUT.npz   one structured array per device (np.load(OUT)["edge-1"]["angle_deg"]),
                  with the same columns except device.
A device of several channels has rows per channel: its channels are named
<device>/<channel> where the above says device (edge-1/finger2 in the CSV's device
column, np.load(OUT)["edge-1/finger2"]); the event counts on their lines are the device's.
The recording is an MCAP file of `prc-host record` (this version's JSON channels or an
older version's msgpack batches) or a record file of `prc-edge run --record FILE.tel`
(the device is then named after the file). Lost telemetry batches and events (gaps in
seq) are counted per device and printed. A file cut short (recorder killed) is read up
to its last whole chunk; messages that do not decode are skipped and counted."""

EXAMPLES = """\
  prc-host export run1.mcap --csv run1.csv
  prc-host export run1.mcap --csv run1.csv --npz run1.npz
  prc-host export run1.tel --csv run1.csv                  # prc-edge run --record run1.tel
  prc-host export run1.mcap --rosbag2 run1_bag             # a ROS 2 bag (docs/rosbag2.md)
  python -c "import numpy as np; d = np.load('run1.npz'); print(d['edge-1']['angle_deg'])"
"""

MCAP_MAGIC = b"\x89MCAP0\r\n"
TEL_MAGIC = b"PRCTEL1\n"
TEXT_COLUMNS = ("state", "fault", "method", "run_id")


@dataclass
class DeviceRows:
    """The rows of one device, column by column, and where they came from."""

    numbers: dict[str, list[float]] = field(default_factory=dict)
    texts: dict[str, list[str]] = field(default_factory=dict)
    n: int = 0

    def add(self, seq: int, log_time_s: float, values: dict, method: str = "",
            run_id: str = "") -> None:
        row = {**values, "seq": seq, "log_time_s": log_time_s}
        for name in set(self.numbers) - set(row):
            self.numbers[name].append(math.nan)
        for name, value in row.items():
            if name in TEXT_COLUMNS:
                continue
            self.numbers.setdefault(name, [math.nan] * self.n).append(
                math.nan if value is None else float(value))
        texts = {"state": code_name(STATE_NAMES, _num(values.get("state"))),
                 "fault": code_name(FAULT_NAMES, _num(values.get("fault"))),
                 "method": method, "run_id": run_id}
        for name, value in texts.items():
            self.texts.setdefault(name, []).append(value)
        self.n += 1


def _num(value) -> float:
    return math.nan if value is None else float(value)


@dataclass
class Recording:
    """What was read from a file: rows per device, and the accounting."""

    json_rows: dict[str, DeviceRows] = field(default_factory=dict)
    raw_rows: dict[str, DeviceRows] = field(default_factory=dict)
    seqs: dict[str, C.SeqTracker] = field(default_factory=dict)
    raw_seqs: dict[str, C.SeqTracker] = field(default_factory=dict)
    events: dict[str, C.SeqTracker] = field(default_factory=dict)
    messages: int = 0
    invalid: int = 0
    truncated: str = ""

    @property
    def devices(self) -> dict[str, DeviceRows]:
        """Each device's rows (each channel's, ``<device>/<channel>``, for a device of
        several): its JSON telemetry, or else its msgpack batches."""
        has_json = {d.split("/")[0] for d in self.json_rows}
        out = {d: r for d, r in self.raw_rows.items() if d not in has_json}
        out.update(self.json_rows)
        return out

    def tracker(self, device: str) -> C.SeqTracker:
        return self.seqs[device] if device in self.json_rows else self.raw_seqs[device]


def iter_messages(path: str, out: Recording) -> Iterator[tuple]:
    """``(schema, channel, message)`` in file order; sets ``out.truncated``."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    with open(path, "rb") as fh:
        reader = NonSeekingReader(fh, record_size_limit=1 << 30)
        try:
            yield from reader.iter_messages(log_time_order=False)
        except (McapError, struct.error, EOFError, ValueError) as exc:
            out.truncated = f"{type(exc).__name__} {exc}".strip()


def _add_json(rec: Recording, device: str, kind: str, data: bytes, last: dict) -> None:
    msg = json.loads(data)
    if kind == "events":
        rec.events.setdefault(device, C.SeqTracker()).add(int(msg["seq"]))
        return
    seq = int(msg.get("seq", -1))
    if last.get(device) != seq:  # the rows of one batch share its seq
        rec.seqs.setdefault(device, C.SeqTracker()).add(seq)
        last[device] = seq
    rows = rec.json_rows.setdefault(device, DeviceRows())
    values = {k: v for k, v in msg.items() if k not in ("device", "seq", "state_name",
                                                        "fault_name", "method", "run_id",
                                                        "channel_name")}
    rows.add(seq, last["_log_time_s"], values, msg.get("method", ""), msg.get("run_id", ""))


def _add_batch(rec: Recording, device: str, data: bytes, log_time_s: float) -> None:
    seq, fields, rows = P.decode_telemetry(data)
    rec.raw_seqs.setdefault(device, C.SeqTracker()).add(seq)
    out = rec.raw_rows.setdefault(device, DeviceRows())
    for row in rows.tolist():
        out.add(seq, log_time_s, dict(zip(fields, row, strict=True)))


def read_recording(path: str) -> Recording:
    """Decode every telemetry (and event) message of the MCAP file ``path``."""
    rec = Recording()
    last: dict = {}
    for schema, channel, message in iter_messages(path, rec):
        device = channel.metadata.get("device") or channel.topic
        kind = channel.topic.rsplit("/", 1)[-1]
        if channel.metadata.get("channel") and kind == "telemetry":  # one of several
            device = f"{device}/{channel.metadata['channel']}"
        name = schema.name if schema is not None else ""
        try:
            if channel.message_encoding == "json" and name in ("prc.Telemetry", "prc.Event"):
                rec.messages += 1
                last["_log_time_s"] = message.log_time * 1e-9
                _add_json(rec, device, kind, message.data, last)
            elif channel.message_encoding == "msgpack" and "telemetry" in kind:
                rec.messages += 1
                _add_batch(rec, device, message.data, message.log_time * 1e-9)
        except (P.ProtocolError, ValueError, KeyError, TypeError):
            rec.invalid += 1
    return rec


def read_tel(path: str) -> Recording:
    """A record file of ``prc-edge run --record`` (the device named after the file)."""
    from prc_control.edge.runtime.telemetry import read_record_file

    data = read_record_file(path)
    rec = Recording()
    rows = rec.json_rows.setdefault(Path(path).stem, DeviceRows())
    names = data.dtype.names
    for row in data.tolist():
        rows.add(-1, math.nan, dict(zip(names, row, strict=True)))
    rec.seqs[Path(path).stem] = C.SeqTracker()
    rec.messages = len(data)
    return rec


def read_any(path: str) -> Recording:
    """An MCAP recording or a ``.tel`` file, by its first bytes (``ValueError`` otherwise)."""
    with open(path, "rb") as fh:
        magic = fh.read(len(MCAP_MAGIC))
    if magic == MCAP_MAGIC:
        return read_recording(path)
    if magic == TEL_MAGIC:
        return read_tel(path)
    raise ValueError(f"neither an MCAP recording nor a .tel record file (it starts with "
                     f"{magic!r})")


def columns_of(rows: DeviceRows) -> list[str]:
    """Column order: seq, log_time_s, the telemetry fields as recorded, method, run_id."""
    numbers = [c for c in rows.numbers if c not in ("seq", "log_time_s")]
    order = ["seq", "log_time_s"] + [c for c in numbers]
    for name in ("state", "fault"):
        if name not in order:
            order.append(name)
    return order + ["method", "run_id"]


def device_array(rec: Recording, device: str) -> np.ndarray:
    """The rows of one device as a structured array (seq int64, names as str, else float64)."""
    rows = rec.devices[device]
    cols = columns_of(rows)
    dtype = [(c, "<i8" if c == "seq" else ("U32" if c in TEXT_COLUMNS else "<f8"))
             for c in cols]
    out = np.empty(rows.n, dtype=dtype)
    for c in cols:
        out[c] = rows.texts[c] if c in TEXT_COLUMNS else rows.numbers[c]
    return out


def _cell(value) -> str:
    if isinstance(value, str):
        return value
    return "" if value != value else repr(float(value))


def write_csv(rec: Recording, path: str) -> int:
    """One line per row, device by device; columns: the union of every device's."""
    columns: list[str] = []
    for rows in rec.devices.values():
        columns += [c for c in columns_of(rows) if c not in columns]
    n = 0
    with open(path, "w", newline="") as fh:
        fh.write(",".join(["device", *columns]) + "\n")
        for device, rows in rec.devices.items():
            cols = [rows.texts.get(c) if c in TEXT_COLUMNS else rows.numbers.get(c)
                    for c in columns]
            for i in range(rows.n):
                cells = [("" if col is None else
                          (str(int(col[i])) if c == "seq" else _cell(col[i])))
                         for c, col in zip(columns, cols, strict=True)]
                fh.write(device + "," + ",".join(cells) + "\n")
                n += 1
    return n


def write_npz(path: str, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez`` without its reserved keyword names (a device may be called 'file')."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, arr in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, arr, allow_pickle=False)


def run(args: argparse.Namespace) -> int:
    if not args.csv and not args.npz and not args.rosbag2:
        raise SystemExit("prc-host export: give --csv OUT.csv, --npz OUT.npz and/or "
                         "--rosbag2 DIR")
    rosbag2.check_target(args, "prc-host export")
    if args.rosbag2:
        _check_mcap(args.file)
        run_rosbag2(args, args.file, "prc-host export")
        if not args.csv and not args.npz:
            return 0
    try:
        rec = read_any(args.file)
    except OSError as exc:
        raise SystemExit(f"prc-host export: {args.file}: {exc.strerror}") from None
    except ValueError as exc:
        raise SystemExit(f"prc-host export: {args.file}: not readable: {exc}") from None
    if rec.truncated:
        print(f"export: {args.file} ends early ({rec.truncated}): read up to the last whole "
              f"chunk (a recorder that was killed leaves such a file)", file=sys.stderr)
    devices = rec.devices
    if args.csv:
        n = write_csv(rec, args.csv)
        print(f"export: {n} rows of {len(devices)} devices -> {args.csv}")
    if args.npz:
        arrays = {dev: device_array(rec, dev) for dev in devices}
        write_npz(args.npz, arrays)
        print(f"export: {', '.join(f'{d} ({a.shape[0]} rows)' for d, a in arrays.items())}"
              f" -> {args.npz}")
    rows = []
    for d, r in devices.items():
        t, ev = rec.tracker(d), rec.events.get(d.split("/")[0], C.SeqTracker())
        rows.append([d, t.received, r.n, t.lost, t.restarts, ev.received, ev.lost])
    if rows:
        print(C.table(["DEVICE", "BATCHES", "ROWS", "LOST", "RESTARTS", "EVENTS",
                       "EVENTS_LOST"], rows))
    if rec.invalid:
        print(f"export: {rec.invalid} of {rec.messages} messages skipped (they do not "
              f"decode)", file=sys.stderr)
    return 0


def write_rosbag2(path: str, out_dir: str, namespace: str | None = None,
                  distro: str = "jazzy") -> rosbag2.BagSummary:
    """The MCAP recording ``path`` as the rosbag2 directory ``out_dir`` (host/report/rosbag2.py).

    ``namespace`` (if given) is every device's ROS namespace, else each device's recorded
    ``[ros2] namespace``, else the root. ``ValueError`` names a bad namespace or device
    name or an existing ``out_dir``. A file cut short is converted up to its last chunk.
    """
    if Path(out_dir).exists():
        raise ValueError(f"{out_dir} exists already: a bag is written into a new directory")
    if namespace is not None:
        default = rosbag2.namespace_of(namespace, "--ros-namespace")
        bag = rosbag2.BagWriter(out_dir, {}, distro, default)
    else:
        found = rosbag2.recorded_namespaces(iter_messages(path, Recording()), path)
        bag = rosbag2.BagWriter(out_dir, found, distro)
    bag.joints = rosbag2.recorded_joints(iter_messages(path, Recording()))
    rec = Recording()
    try:
        rosbag2.convert(iter_messages(path, rec), bag)
    except BaseException:
        bag.abort()
        raise
    summary = bag.close()
    summary.truncated = rec.truncated
    return summary


def run_rosbag2(args: argparse.Namespace, path: str, prog: str) -> rosbag2.BagSummary:
    """``--rosbag2`` of ``prc-host export`` and ``record``: write it, say what went in."""
    try:
        s = write_rosbag2(path, args.rosbag2, args.ros_namespace, args.ros_distro)
    except ValueError as exc:
        raise SystemExit(f"{prog}: --rosbag2: {exc}") from None
    cycles = ", ".join(f"{d} {n} cycles" for d, n in s.cycles.items()) or "no telemetry"
    print(f"{prog.split()[-1]}: rosbag2 {args.rosbag2}: {sum(s.topics.values())} messages "
          f"on {len(s.topics)} topics ({cycles})")
    if s.truncated:
        print(f"{prog}: {path} ends early ({s.truncated}): converted up to its last whole "
              f"chunk", file=sys.stderr)
    if s.skipped:
        print(f"{prog}: --rosbag2: {s.skipped} messages skipped (they do not decode)",
              file=sys.stderr)
    return s


def _check_mcap(path: str) -> None:
    """A bag is made from an MCAP recording only (a .tel file has no events or status)."""
    try:
        with open(path, "rb") as fh:
            magic = fh.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise SystemExit(f"prc-host export: {path}: {exc.strerror}") from None
    if magic != MCAP_MAGIC:
        raise SystemExit(f"prc-host export: --rosbag2 needs an MCAP recording of prc-host "
                         f"record; {path} starts with {magic!r}")


def add_parser(sub) -> None:
    p = sub.add_parser("export", help="a recording (MCAP or .tel) to CSV and NumPy .npz",
                       **C.parser_kwargs(DESCRIPTION, EXAMPLES))
    p.add_argument("file", metavar="FILE", help="a recording of prc-host record (.mcap) or "
                                                "of prc-edge run --record (.tel)")
    p.add_argument("--csv", metavar="OUT.csv", help="write one line per telemetry row")
    p.add_argument("--npz", metavar="OUT.npz", help="write one structured array per device")
    rosbag2.add_arguments(p, "the recording")
    p.set_defaults(func=run, needs=rosbag2.needs(("mcap",)))
