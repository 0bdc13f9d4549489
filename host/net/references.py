"""What ``prc-host send`` streams to each channel of an edge (docs/protocol.md 4).

A multi-channel edge (issue 28) takes a reference chunk with a ``channel`` field for that
channel alone, and a chunk without one for every channel. From the command line:

* ``--reference SPEC``: one reference, sent without ``channel`` (every channel; a
  one-channel edge gets exactly what it got before channels existed);
* ``--channel NAME=SPEC`` (repeatable): a reference for channel NAME; with
  ``--reference`` too, that one is for the channels not named;
* ``--reference csv:PATH`` whose header row names channels: one column per channel.

Every channel of the edge must get a reference (one left without would fault by
underrun the moment it starts), and the references of one run have one length (the run
ends for the whole body at once). Every error names the option and value it came from.
"""

from __future__ import annotations

import math

import numpy as np

from prc_control.shared import references as R

#: The key of the reference that goes to every channel (a chunk without ``channel``).
EVERY = None


def channel_names(status: dict) -> list[str] | None:
    """The edge's channels in index order, from its status; None for an edge that does
    not report them (older than issue 28: it takes no ``channel`` field)."""
    channels = status.get("channels")
    if not isinstance(channels, list):
        return None
    return [str(c["name"]) for c in sorted(channels, key=lambda c: c["index"])]


def parse_channel_args(items: list[str]) -> dict[str, str]:
    """``--channel NAME=SPEC`` values as ``{name: spec}`` (``ValueError`` naming the bad
    one: not NAME=SPEC, a name of other characters than letters, digits, '-', '_', or a
    channel given twice)."""
    out: dict[str, str] = {}
    for item in items:
        name, eq, spec = item.partition("=")
        name = name.strip()
        if not eq or not spec.strip():
            raise ValueError(f"--channel {item!r}: expected NAME=SPEC, e.g. "
                             f"finger1=sine:freq=0.2,min=10,max=50")
        if not name or not all(c.isascii() and (c.isalnum() or c in "-_") for c in name):
            raise ValueError(f"--channel {item!r}: channel name {name!r}: use letters, "
                             f"digits, '-' and '_' only")
        if name in out:
            raise ValueError(f"--channel {item!r}: channel {name} is given twice")
        out[name] = spec.strip()
    return out


def read_csv_table(path: str) -> tuple[list[str] | None, np.ndarray]:
    """A CSV file's header (None without one: its first cell is a number) and its values,
    ``(n_rows, n_columns)`` deg. ``ValueError`` names the file, line and column."""
    try:
        with open(path) as fh:
            lines = [(n, ln) for n, ln in enumerate(fh.read().splitlines(), 1) if ln.strip()]
    except OSError as exc:
        raise ValueError(f"reference file {path}: {exc.strerror}") from None
    if not lines:
        raise ValueError(f"reference file {path}: no samples")
    header = None
    first = [c.strip() for c in lines[0][1].split(",")]
    try:
        float(first[0])
    except ValueError:
        header, lines = first, lines[1:]
    width = len(header) if header else len(first)
    rows = []
    for n, line in lines:
        cells = [c.strip() for c in line.split(",")]
        if len(cells) != width:
            raise ValueError(f"reference file {path}, line {n}: {len(cells)} cells, expected "
                             f"{width} (one per column{' of the header' if header else ''})")
        rows.append([_number(path, n, header, j, c) for j, c in enumerate(cells)])
    if not rows:
        raise ValueError(f"reference file {path}: no samples")
    return header, np.array(rows, dtype=float)


def _number(path: str, line: int, header: list[str] | None, col: int, cell: str) -> float:
    where = f"column {header[col]!r}" if header else f"column {col + 1}"
    try:
        v = float(cell)
    except ValueError:
        raise ValueError(f"reference file {path}, line {line}, {where}: {cell!r} is not a "
                         f"number") from None
    if not math.isfinite(v):
        raise ValueError(f"reference file {path}, line {line}, {where}: {cell!r} is not "
                         f"finite")
    return v


def make_reference(spec: str, duration_s: float, period_s: float = 5e-3,
                   where: str = "--reference") -> np.ndarray:
    """The samples of a reference spec (``shared.references.SPEC_HELP``; deg, one per
    period), ``duration_s`` long unless the spec gives its own ``duration``; errors name
    ``where``."""
    parsed = R.parse_spec(spec, where)
    if parsed.duration_s is not None:
        duration_s = parsed.duration_s
    return R.make(parsed, int(round(duration_s / period_s)), period_s)


def _csv_columns(spec: str, channels: list[str] | None) -> dict[str, np.ndarray] | None:
    """The columns of a ``csv:PATH`` ``--reference`` whose header names channels of the
    edge, by channel; None for any other spec (one reference for every channel)."""
    parsed = R.parse_spec(spec, "--reference")
    if parsed.kind != "csv" or not channels:
        return None
    header, values = read_csv_table(parsed.path)
    if not header or not set(header) & set(channels):
        return None
    unknown = [h for h in header if h not in channels]
    if unknown:
        raise ValueError(f"--reference {spec!r}: column {unknown[0]!r} of the header is not "
                         f"a channel of the edge (its channels: {', '.join(channels)})")
    twice = [h for h in header if header.count(h) > 1]
    if twice:
        raise ValueError(f"--reference {spec!r}: the header names channel {twice[0]} twice")
    return {name: values[:, j].copy() for j, name in enumerate(header)}


def plan(reference: str | None, channel_specs: list[str], channels: list[str] | None,
         duration_s: float, period_s: float = 5e-3) -> dict[str | None, np.ndarray]:
    """What to stream: ``{EVERY: samples}`` (one reference, no ``channel`` field) or
    ``{channel: samples}`` for every channel of the edge, in its order.

    Parameters
    ----------
    reference : str or None
        ``--reference SPEC``.
    channel_specs : list of str
        ``--channel NAME=SPEC`` values.
    channels : list of str or None
        The edge's channels (``channel_names``); None for an edge without channels.
    duration_s : float
        Seconds of a spec that gives no ``duration`` of its own.
    period_s : float
        The edge's control period, s (one sample per period).
    """
    named = parse_channel_args(channel_specs)
    if reference is None and not named:
        raise ValueError("give --reference SPEC (every channel) or --channel NAME=SPEC "
                         "(one per channel)")
    if named and channels is None:
        raise ValueError(f"--channel {next(iter(named))}=...: the edge reports no channels "
                         f"(an edge older than multi-channel support): use --reference")
    columns = _csv_columns(reference, channels) if reference is not None else None
    if columns is None and not named:
        return {EVERY: make_reference(reference, duration_s, period_s)}
    per: dict[str, np.ndarray] = dict(columns or {})
    for name, spec in named.items():
        if name not in channels:
            raise ValueError(f"--channel {name}={spec}: the edge has no channel {name!r} "
                             f"(its channels: {', '.join(channels)})")
        if name in per:
            raise ValueError(f"--channel {name}={spec}: channel {name} has a column in "
                             f"--reference {reference!r} already")
        per[name] = make_reference(spec, duration_s, period_s, f"--channel {name}")
    rest = [c for c in channels if c not in per]
    if rest and columns is not None:
        raise ValueError(f"no reference for channel(s) {', '.join(rest)} of the edge: "
                         f"--reference {reference!r} has no column for it; add one, or "
                         f"--channel NAME=SPEC")
    if rest and reference is None:
        raise ValueError(f"no reference for channel(s) {', '.join(rest)} of the edge: give "
                         f"--channel NAME=SPEC for each, or --reference SPEC for the rest")
    if rest:
        common = make_reference(reference, duration_s, period_s)
        per.update({c: common for c in rest})
    lengths = {c: per[c].shape[0] for c in channels}
    if len(set(lengths.values())) > 1:
        text = ", ".join(f"{c} {n}" for c, n in lengths.items())
        raise ValueError(f"the channels' references differ in length ({text} samples): one "
                         f"run ends for every channel at once; give them one duration")
    return {c: per[c] for c in channels}
