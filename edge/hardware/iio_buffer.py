"""IIO buffered capture: scans of a triggered buffer read from ``/dev/iio:deviceN``.

A sysfs read (``in_voltage0_raw``) makes the driver convert once, at the caller's pace
and cost; an inner pressure loop at 1 kHz wants the ADC to sample on a trigger and hand
over whole scans. The kernel's interface:

* ``<device>/scan_elements/<channel>_en`` enables a channel in the scan, ``_index`` is its
  position, ``_type`` its format ``[be|le]:[s|u]BITS/STORAGEBITS>>SHIFT``;
* ``<device>/trigger/current_trigger`` names the trigger, ``<device>/buffer/length`` the
  ring's size in scans, ``<device>/buffer/enable`` starts and stops capture;
* ``/dev/<device>`` then yields scans: the enabled channels in index order, each aligned to
  its own storage size, the scan padded to its largest element.

``IioBuffer.latest`` reads everything pending without blocking and decodes the newest
complete scan (compiled, no allocation for the decode); a partial scan is kept for the
next read. After ``max_stale`` reads in a row without a new scan the values are NaN, so
the supervisor faults on a stalled ADC instead of the loop running on old data.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from prc_control.edge.hardware.base import HardwareError

TYPE_RE = re.compile(r"^(be|le):([su])(\d+)/(\d+)(?:X(\d+))?>>(\d+)$")


@dataclass(frozen=True)
class ScanElement:
    """One channel of the scan: where it sits and how to decode it."""

    name: str
    index: int
    big_endian: bool
    signed: bool
    bits: int
    storage_bytes: int
    shift: int
    offset: int = 0  # byte offset in the scan, set by ``layout``


def parse_type(text: str, where: str) -> tuple[bool, bool, int, int, int]:
    """``le:s12/16>>4`` -> (big_endian, signed, bits, storage_bytes, shift)."""
    m = TYPE_RE.match(text.strip())
    if not m or m.group(5) not in (None, "1"):
        raise HardwareError(f"{where}: {text.strip()!r} is not an IIO scan type "
                            f"[be|le]:[s|u]BITS/STORAGE>>SHIFT")
    bits, storage = int(m.group(3)), int(m.group(4))
    if storage not in (8, 16, 32, 64) or not 0 < bits <= storage:
        raise HardwareError(f"{where}: {text.strip()!r}: storage must be 8, 16, 32 or 64 "
                            f"bits holding 1..storage bits")
    return m.group(1) == "be", m.group(2) == "s", bits, storage // 8, int(m.group(6))


def layout(elements: list[ScanElement]) -> tuple[list[ScanElement], int]:
    """Byte offsets in index order (each element aligned to its storage size) and the
    scan's size (padded to its largest element)."""
    out, pos, largest = [], 0, 1
    for e in sorted(elements, key=lambda e: e.index):
        pos = -(-pos // e.storage_bytes) * e.storage_bytes
        out.append(ScanElement(**{**e.__dict__, "offset": pos}))
        pos += e.storage_bytes
        largest = max(largest, e.storage_bytes)
    return out, -(-pos // largest) * largest


@njit(cache=True, nogil=True)
def decode_scan(buf: np.ndarray, start: int, fmt: np.ndarray, out: np.ndarray) -> None:
    """Decode the scan at ``buf[start:]``; ``fmt`` rows ``[offset, bytes, big_endian,
    signed, bits, shift]`` per wanted channel, raw counts into ``out``."""
    for i in range(fmt.shape[0]):
        off, nbytes, big, signed, bits, shift = (fmt[i, 0], fmt[i, 1], fmt[i, 2], fmt[i, 3],
                                                 fmt[i, 4], fmt[i, 5])
        v = np.uint64(0)
        for b in range(nbytes):
            byte = np.uint64(buf[start + off + (b if big else nbytes - 1 - b)])
            v = (v << np.uint64(8)) | byte
        v = (v >> np.uint64(shift)) & ((np.uint64(1) << np.uint64(bits)) - np.uint64(1))
        value = float(v)
        if signed and v >= (np.uint64(1) << np.uint64(bits - 1)):
            value -= float(np.uint64(1) << np.uint64(bits))
        out[i] = value


def _write_attr(path: Path, value: str, key: str) -> None:
    try:
        path.write_text(value + "\n")
    except OSError as exc:
        raise HardwareError(f"{key}: writing {value!r} to {path} failed: "
                            f"{exc.strerror or exc}") from None


class IioBuffer:
    """One device's triggered buffer, delivering the newest scan's raw values.

    Parameters
    ----------
    device_dir : Path
        The device's sysfs directory (``.../iio:deviceN``).
    dev_path : Path
        Its character device (``/dev/iio:deviceN``; a FIFO in tests).
    channels : list of str
        Scan element names wanted, in the order ``latest`` fills its output
        (``in_voltage0`` for the attribute ``in_voltage0_raw``).
    trigger, length, max_stale : str, int, int
        ``buffer`` keys of the configuration (see ``edge/runtime/config.py``).
    """

    KEY = "hardware.iio.buffer"

    def __init__(self, device_dir: Path, dev_path: Path, channels: list[str], trigger: str,
                 length: int, max_stale: int) -> None:
        self.dir, self.dev_path = Path(device_dir), Path(dev_path)
        self.channels, self.trigger = list(channels), trigger
        self.length, self.max_stale = int(length), int(max_stale)
        self.fd = -1
        self.scans = 0          # complete scans received
        self.stale_reads = 0    # reads in a row without a new scan
        self.stale_total = 0
        self.values = np.full(len(channels), math.nan)

    def open(self) -> None:
        """Enable the channels (and no others), set trigger and length, start capture."""
        scan = self.dir / "scan_elements"
        if not scan.is_dir():
            raise HardwareError(f"{self.KEY}: {scan} does not exist (the device has no "
                                f"buffer support)")
        for name in self.channels:
            if not (scan / f"{name}_en").is_file():
                raise HardwareError(f"{self.KEY}: {scan}/{name}_en does not exist (no scan "
                                    f"element {name!r} on {self.dir.name})")
        elements = []
        for en in sorted(scan.glob("*_en")):
            name = en.name[:-3]
            _write_attr(en, "1" if name in self.channels else "0", self.KEY)
            if name in self.channels:
                where = f"{self.KEY}: {scan}/{name}_type"
                big, signed, bits, nbytes, shift = parse_type(
                    self._read(scan / f"{name}_type"), where)
                elements.append(ScanElement(name, int(self._read(scan / f"{name}_index")),
                                            big, signed, bits, nbytes, shift))
        placed, self.scan_bytes = layout(elements)
        by_name = {e.name: e for e in placed}
        self.fmt = np.array([[by_name[n].offset, by_name[n].storage_bytes,
                              by_name[n].big_endian, by_name[n].signed, by_name[n].bits,
                              by_name[n].shift] for n in self.channels], dtype=np.int64)
        if self.trigger:
            _write_attr(self.dir / "trigger" / "current_trigger", self.trigger, self.KEY)
        _write_attr(self.dir / "buffer" / "length", str(self.length), self.KEY)
        self._buf = np.zeros(self.scan_bytes * max(self.length, 2), dtype=np.uint8)
        self._mv = memoryview(self._buf)
        self._have = 0
        _write_attr(self.dir / "buffer" / "enable", "1", self.KEY)
        try:
            self.fd = os.open(self.dev_path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
        except OSError as exc:
            self.close()
            raise HardwareError(f"{self.KEY}: cannot open {self.dev_path}: "
                                f"{exc.strerror} (check its group and the service's "
                                f"SupplementaryGroups=)") from None
        decode_scan(self._buf, 0, self.fmt, self.values)  # compile before the first cycle
        self.values[:] = math.nan

    def _read(self, path: Path) -> str:
        try:
            return path.read_text().strip()
        except OSError as exc:
            raise HardwareError(f"{self.KEY}: cannot read {path}: {exc.strerror}") from None

    def latest(self) -> np.ndarray:
        """The newest complete scan's raw values (``values``); NaN once stale."""
        size, cap = self.scan_bytes, self._buf.shape[0]
        got = False
        while True:
            try:
                n = os.readv(self.fd, [self._mv[self._have:]])
            except BlockingIOError:
                break
            if n <= 0:
                break
            self._have += n
            if self._have >= size:
                whole = self._have // size
                last = (whole - 1) * size
                decode_scan(self._buf, last, self.fmt, self.values)
                self.scans += whole
                got = True
                rest = self._have - whole * size
                self._buf[:rest] = self._buf[whole * size:self._have]
                self._have = rest
            if self._have == cap:  # cannot happen with whole scans removed; guard anyway
                self._have = 0
        if got:
            self.stale_reads = 0
        else:
            self.stale_reads += 1
            self.stale_total += 1
            if self.stale_reads > self.max_stale:
                self.values[:] = math.nan
        return self.values

    def close(self) -> None:
        """Stop capture and close the character device."""
        if self.fd >= 0:
            try:
                os.close(self.fd)
            except OSError:
                pass
            self.fd = -1
        try:
            (self.dir / "buffer" / "enable").write_text("0\n")
        except OSError:
            pass
