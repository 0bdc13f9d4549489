"""``prc-host export``: an MCAP recording to CSV (one row per telemetry row) and .npz.

Reads with the MCAP stream reader, which needs no summary: a file left by a killed
recorder is read up to its last whole chunk, and the truncation is reported.
"""

from __future__ import annotations

import argparse
import struct
import sys
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from prc_control.host.net import common as C
from prc_control.shared import protocol as P

DESCRIPTION = """\
Turn a recording of `prc-host record` into
  --csv OUT.csv   one line per telemetry row: device, seq (of its batch), recv_time_s
                  (receive time, s since the UNIX epoch), then every telemetry field
                  (docs/protocol.md gives their units);
  --npz OUT.npz   one structured array per device (np.load(OUT)["edge-1"]["angle_deg"]),
                  with the same columns except device.
Lost batches (gaps in seq) are counted per device and printed. A file cut short (recorder
killed) is read up to its last whole chunk; messages that do not decode as telemetry are
skipped and counted."""

EXAMPLES = """\
  prc-host export run1.mcap --csv run1.csv
  prc-host export run1.mcap --csv run1.csv --npz run1.npz
  python -c "import numpy as np; d = np.load('run1.npz'); print(d['edge-1']['angle_deg'])"
"""

EXTRA = ("seq", "recv_time_s")
MCAP_MAGIC = b"\x89MCAP0\r\n"


@dataclass
class Recording:
    """What was read from a file: rows per device, and the accounting."""

    fields: dict[str, list[str]] = field(default_factory=dict)
    chunks: dict[str, list[np.ndarray]] = field(default_factory=dict)
    seqs: dict[str, C.SeqTracker] = field(default_factory=dict)
    messages: int = 0
    invalid: int = 0
    truncated: str = ""


def iter_messages(path: str, out: Recording) -> Iterator[tuple[str, str, int, bytes]]:
    """``(topic, device, log_time_ns, payload)`` in file order; sets ``out.truncated``."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    with open(path, "rb") as fh:
        if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise ValueError("no MCAP magic at the start")
        fh.seek(0)
        reader = NonSeekingReader(fh, record_size_limit=1 << 30)
        try:
            for _schema, channel, message in reader.iter_messages(log_time_order=False):
                device = channel.metadata.get("device") or channel.topic
                yield channel.topic, device, message.log_time, message.data
        except (McapError, struct.error, EOFError, ValueError) as exc:
            out.truncated = f"{type(exc).__name__} {exc}".strip()


def read_recording(path: str) -> Recording:
    """Decode every telemetry message of ``path``."""
    rec = Recording()
    for _topic, device, log_time, payload in iter_messages(path, rec):
        rec.messages += 1
        try:
            seq, fields, rows = P.decode_telemetry(payload)
        except P.ProtocolError:
            rec.invalid += 1
            continue
        known = rec.fields.setdefault(device, fields)
        if fields != known:
            rec.invalid += 1  # a device whose field list changed mid-file (another version)
            continue
        rec.seqs.setdefault(device, C.SeqTracker()).add(seq)
        block = np.empty((rows.shape[0], len(EXTRA) + len(fields)))
        block[:, 0] = seq
        block[:, 1] = log_time * 1e-9
        block[:, len(EXTRA):] = rows
        rec.chunks.setdefault(device, []).append(block)
    return rec


def device_array(rec: Recording, device: str) -> np.ndarray:
    """The rows of one device as a structured array (seq int64, the rest float64)."""
    names = list(EXTRA) + rec.fields[device]
    data = np.concatenate(rec.chunks[device]) if rec.chunks[device] else np.empty((0, len(names)))
    dtype = [("seq", "<i8")] + [(n, "<f8") for n in names[1:]]
    out = np.empty(data.shape[0], dtype=dtype)
    for i, n in enumerate(names):
        out[n] = data[:, i]
    return out


def write_csv(rec: Recording, path: str) -> int:
    """One line per row, in file order per device; columns: the union of the fields."""
    columns: list[str] = []
    for fields in rec.fields.values():
        columns += [f for f in fields if f not in columns]
    n = 0
    with open(path, "w", newline="") as fh:
        fh.write(",".join(["device", *EXTRA, *columns]) + "\n")
        for device, blocks in rec.chunks.items():
            where = [columns.index(f) for f in rec.fields[device]]
            for block in blocks:
                for r in block:
                    cells = [""] * len(columns)
                    for j, value in zip(where, r[len(EXTRA):], strict=True):
                        cells[j] = repr(float(value))
                    fh.write(f"{device},{int(r[0])},{r[1]:.9f}," + ",".join(cells) + "\n")
                    n += 1
    return n


def write_npz(path: str, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez`` without its reserved keyword names (a device may be called 'file')."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
        for name, arr in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, arr, allow_pickle=False)


def run(args: argparse.Namespace) -> int:
    if not args.csv and not args.npz:
        raise SystemExit("prc-host export: give --csv OUT.csv and/or --npz OUT.npz")
    try:
        rec = read_recording(args.file)
    except OSError as exc:
        raise SystemExit(f"prc-host export: {args.file}: {exc.strerror}") from None
    except ValueError as exc:
        raise SystemExit(f"prc-host export: {args.file}: not a readable MCAP file ({exc})") \
            from None
    if rec.truncated:
        print(f"export: {args.file} ends early ({rec.truncated}): read up to the last whole "
              f"chunk (a recorder that was killed leaves such a file)", file=sys.stderr)
    if args.csv:
        n = write_csv(rec, args.csv)
        print(f"export: {n} rows of {len(rec.chunks)} devices -> {args.csv}")
    if args.npz:
        arrays = {dev: device_array(rec, dev) for dev in rec.chunks}
        write_npz(args.npz, arrays)
        print(f"export: {', '.join(f'{d} ({a.shape[0]} rows)' for d, a in arrays.items())}"
              f" -> {args.npz}")
    rows = [[d, t.received, sum(b.shape[0] for b in rec.chunks[d]), t.lost, t.restarts]
            for d, t in rec.seqs.items()]
    if rows:
        print(C.table(["DEVICE", "BATCHES", "ROWS", "LOST", "RESTARTS"], rows))
    if rec.invalid:
        print(f"export: {rec.invalid} of {rec.messages} messages skipped (not telemetry)",
              file=sys.stderr)
    return 0


def add_parser(sub) -> None:
    p = sub.add_parser("export", help="MCAP recording to CSV and NumPy .npz",
                       **C.parser_kwargs(DESCRIPTION, EXAMPLES))
    p.add_argument("file", metavar="FILE.mcap", help="a recording of prc-host record")
    p.add_argument("--csv", metavar="OUT.csv", help="write one line per telemetry row")
    p.add_argument("--npz", metavar="OUT.npz", help="write one structured array per device")
    p.set_defaults(func=run, needs=("mcap",))
