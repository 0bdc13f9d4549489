"""The learned state of a controller on disk: save atomically, load only what fits.

A file holds one controller's state, the arena and the ints of
``controller.allocate_arena`` (weights, P, reservoir and filter states, histories,
counters), with the configuration it belongs to. The format is ``docs/learned_state.md``::

    magic b"PRCSTATE" | version u32 LE | header length u32 LE | header (JSON, UTF-8)
    | arena (float64 LE) | ints (int64 LE) | SHA-256 of everything before it (32 bytes)

Writing is atomic: a temporary file in the same directory, fsync, rename over the old
file, fsync of the directory; a kill at any point leaves the old file or the new one,
never a part of either. Reading refuses, with ``StateRefused`` naming the file and the
reason, a file that is not one, is truncated or corrupt (checksum), has another format
version or belongs to another configuration.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import struct
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np

from prc_control.edge.control import kernel as K
from prc_control.edge.control.controller import Controller, ControllerConfig

MAGIC = b"PRCSTATE"
FORMAT_VERSION = 1
SUFFIX = ".prcstate"
_PREFIX = struct.Struct("<8sII")
_DIGEST = 32


class StateRefused(Exception):
    """A learned-state file that is not loaded; the message names the file and why."""


def config_hash(config: ControllerConfig) -> str:
    """SHA-256 (hex) of the controller configuration, every field, canonical JSON."""
    values = {k: (repr(v) if isinstance(v, float) and not math.isfinite(v) else v)
              for k, v in asdict(config).items()}
    return hashlib.sha256(json.dumps(values, sort_keys=True).encode()).hexdigest()


def file_name(device: str, config: ControllerConfig) -> str:
    """``DEVICE-HASH16.prcstate``: one file per device and configuration."""
    return f"{device}-{config_hash(config)[:16]}{SUFFIX}"


def encode(config: ControllerConfig, arena: np.ndarray, ints: np.ndarray, device: str,
           reason: str = "") -> bytes:
    """The bytes of a state file for ``arena`` and ``ints`` (copies taken by the caller)."""
    fst_at = int(ints[K.I_LAYOUT + 3 * K.A_FST])
    header = {"config_hash": config_hash(config), "device": device, "reason": reason,
              "steps": int(arena[fst_at + K.S_K]),
              "saved_unix_s": time.time(), "method": config.method,
              "arena_len": int(arena.shape[0]), "ints_len": int(ints.shape[0]),
              "config": {k: (repr(v) if isinstance(v, float) and not math.isfinite(v) else v)
                         for k, v in asdict(config).items()}}
    head = json.dumps(header, sort_keys=True).encode()
    body = (_PREFIX.pack(MAGIC, FORMAT_VERSION, len(head)) + head
            + np.ascontiguousarray(arena, dtype="<f8").tobytes()
            + np.ascontiguousarray(ints, dtype="<i8").tobytes())
    return body + hashlib.sha256(body).digest()


def decode(data: bytes, where: str) -> tuple[dict, np.ndarray, np.ndarray]:
    """``(header, arena, ints)`` of a state file's bytes; ``StateRefused`` otherwise."""
    if len(data) < _PREFIX.size + _DIGEST or data[:8] != MAGIC:
        raise StateRefused(f"{where}: not a learned-state file (no {MAGIC.decode()} header)")
    body, digest = data[:-_DIGEST], data[-_DIGEST:]
    if hashlib.sha256(body).digest() != digest:
        raise StateRefused(f"{where}: corrupt (checksum mismatch): truncated or altered")
    _, version, head_len = _PREFIX.unpack_from(body)
    if version != FORMAT_VERSION:
        raise StateRefused(f"{where}: format version {version}, this edge reads version "
                           f"{FORMAT_VERSION}")
    try:
        header = json.loads(body[_PREFIX.size:_PREFIX.size + head_len])
        n_arena, n_ints = int(header["arena_len"]), int(header["ints_len"])
    except (ValueError, KeyError, TypeError) as exc:
        raise StateRefused(f"{where}: corrupt header: {exc}") from None
    start = _PREFIX.size + head_len
    if len(body) != start + 8 * (n_arena + n_ints):
        raise StateRefused(f"{where}: corrupt: {len(body) - start} payload bytes, the header "
                           f"says {8 * (n_arena + n_ints)}")
    arena = np.frombuffer(body, "<f8", n_arena, start).astype(np.float64)
    ints = np.frombuffer(body, "<i8", n_ints, start + 8 * n_arena).astype(np.int64)
    return header, arena, ints


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path``: temporary file, fsync, rename, fsync of the directory."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def save(directory: Path, device: str, config: ControllerConfig, arena: np.ndarray,
         ints: np.ndarray, reason: str = "") -> Path:
    """Save a state (from copies of a controller's arena and ints); return the path."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / file_name(device, config)
    write_atomic(path, encode(config, arena, ints, device, reason))
    return path


def read(path: Path, config: ControllerConfig) -> tuple[dict, np.ndarray, np.ndarray]:
    """The state in ``path`` if it belongs to ``config``; ``StateRefused`` otherwise."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise StateRefused(f"{path}: cannot read: {exc.strerror or exc}") from None
    header, arena, ints = decode(data, str(path))
    want = config_hash(config)
    if header.get("config_hash") != want:
        raise StateRefused(f"{path}: belongs to configuration {str(header.get('config_hash'))[:16]}"
                           f", this controller's is {want[:16]} (a changed [controller] key)")
    return header, arena, ints


def load_into(ctrl: Controller, path: Path) -> dict:
    """Copy the state of ``path`` into ``ctrl`` (between steps); return its header."""
    header, arena, ints = read(path, ctrl.config)
    if arena.shape != ctrl.arena.shape or ints.shape != ctrl.ints.shape:
        raise StateRefused(f"{path}: corrupt: arena {arena.shape[0]}/ints {ints.shape[0]} "
                           f"values, this controller has {ctrl.arena.shape[0]}/"
                           f"{ctrl.ints.shape[0]}")
    if not np.all(np.isfinite(arena[np.isfinite(ctrl.arena)])):
        raise StateRefused(f"{path}: corrupt: non-finite learned values")
    ctrl.arena[:] = arena
    ctrl.ints[:] = ints
    return header


def find(directory: Path, device: str, config: ControllerConfig) -> Path | None:
    """The file this device would load for ``config``, if there is one."""
    path = Path(directory) / file_name(device, config)
    return path if path.exists() else None


def listing(directory: Path, device: str) -> list[dict]:
    """Every state file of ``device`` in ``directory``: name, size, header or the refusal."""
    out = []
    directory = Path(directory)
    if not directory.is_dir():
        return out
    for path in sorted(directory.glob(f"{device}-*{SUFFIX}")):
        entry: dict = {"file": path.name, "bytes": path.stat().st_size}
        try:
            header, _, _ = decode(path.read_bytes(), str(path))
            entry.update({k: header[k] for k in ("config_hash", "method", "saved_unix_s",
                                                  "reason", "steps")})
        except StateRefused as exc:
            entry["refused"] = str(exc)
        out.append(entry)
    return out


def clear(directory: Path, device: str) -> list[str]:
    """Remove every state file of ``device``; return the names removed."""
    removed = []
    directory = Path(directory)
    if directory.is_dir():
        for path in sorted(directory.glob(f"{device}-*{SUFFIX}")):
            path.unlink()
            removed.append(path.name)
    return removed
