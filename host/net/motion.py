"""A host command that sets a device in motion stops it when the operator stops the command.

``with stopping(client, "prc-host send"):`` around the part of a command that drives a
device: SIGINT (Ctrl-C) or SIGTERM inside it sends ``stop`` to the device (outputs
vented), waits for the edge's confirmation, prints one line and exits 130, without a
traceback. The signals are ignored while the stop is under way, so a second Ctrl-C cannot
cut it short; the stop itself waits at most ``STOP_TIMEOUT_S``. A host that cannot run
this (SIGKILL, a crash, a lost network) is covered by the driver token the block holds.
"""

from __future__ import annotations

import contextlib
import signal
import sys

STOP_TIMEOUT_S = 5.0
EXIT_INTERRUPTED = 130  #: 128 + SIGINT, as a shell reports a command stopped by Ctrl-C


class Interrupted(KeyboardInterrupt):
    """SIGTERM, delivered as an interruption like Ctrl-C."""


def _on_sigterm(_signum, _frame) -> None:
    raise Interrupted()


@contextlib.contextmanager
def stopping(clients, what: str, stream=None):
    """Drive the device of each of ``clients`` (one ``EdgeClient`` or a list) inside the
    block: stop them and exit 130 on SIGINT or SIGTERM (one line per device), and hold a
    driver token for each that its edge watches (``driver_token``)."""
    stream = stream or sys.stderr
    clients = list(clients) if isinstance(clients, (list, tuple)) else [clients]
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    tokens = [driver_token(c) for c in clients]
    try:
        yield
    except KeyboardInterrupt as exc:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        why = "SIGTERM" if isinstance(exc, Interrupted) else "interrupted"
        head = "\n" if stream.isatty() else ""  # after a progress line ending in \r
        for client in clients:
            print(f"{head}{what}: {why}: {stop_text(client)}", file=stream, flush=True)
            head = ""
        raise SystemExit(EXIT_INTERRUPTED) from None
    finally:
        for token in tokens:
            token.undeclare()
        if signal.getsignal(signal.SIGTERM) is _on_sigterm:
            signal.signal(signal.SIGTERM, previous)


def driver_token(client):
    """Declare this session the device's driver: the liveliness token
    ``<prefix>/<device>/driver/<session id>``. If it vanishes while the device runs (the
    host killed, its network cut: zenoh ends it after the session's lease,
    ``shared.zenoh_config.HOST_LEASE_MS``), the edge stops with fault DRIVER_LOST."""
    zid = str(client.session.info.zid())
    return client.session.liveliness().declare_token(f"{client.keys.driver}/{zid}")


def stop_text(client) -> str:
    """Stop the device if it runs; one line on what it is doing now."""
    device = client.keys.device
    try:
        state = client.command("status", timeout_s=STOP_TIMEOUT_S)["state"]
        if state == "RUNNING":
            state = client.command("stop", timeout_s=STOP_TIMEOUT_S)["state"]
            return f"{device} stopped ({state}, outputs vented)"
        return f"{device} was not running ({state})"
    except Exception as exc:  # noqa: BLE001 - the line must say what happened, not crash
        return (f"could not confirm that {device} stopped ({exc}); it stops by itself when "
                f"its reference runs out")


def check_reference(client, samples_deg, what: str) -> None:
    """Refuse, before anything is sent, a reference outside the device's angle limits
    (its ``supervisor`` section, with a channel's own ``[channels.<name>.supervisor]``):
    ``SystemExit`` naming the first bad sample. ``samples_deg``: one array (every
    channel) or ``{channel: array}`` (``host.net.references.plan``)."""
    import numpy as np

    config = client.command("get_config")["config"]
    refs = samples_deg if isinstance(samples_deg, dict) else {None: samples_deg}
    for channel, samples in refs.items():
        for name in [channel] if channel is not None else configured_channels(config):
            sup = {**config["supervisor"], **channel_section(config, name, "supervisor")}
            lo, hi = float(sup["angle_min_deg"]), float(sup["angle_max_deg"])
            ref = np.asarray(samples, dtype=float)
            bad = np.flatnonzero(~np.isfinite(ref) | (ref < lo) | (ref > hi))
            if bad.size:
                i = int(bad[0])
                limit = f"below angle_min_deg {lo:g}" if ref[i] < lo else (
                    f"above angle_max_deg {hi:g}" if ref[i] > hi else "not finite")
                of = client.keys.device + (f" channel {name}" if name is not None else "")
                raise SystemExit(f"{what}: reference sample {i} is {ref[i]:g} deg, {limit} "
                                 f"of {of} ({bad.size} of {ref.size} samples out of "
                                 f"[{lo:g}, {hi:g}]); nothing was sent")


def configured_channels(config: dict) -> list:
    """The channel names of a device's configuration (``[channels.<name>]``); ``[None]``
    for a configuration without channels."""
    channels = config.get("channels") or {}
    names = [c.get("name") for c in channels] if isinstance(channels, list) else list(channels)
    return names or [None]


def channel_section(config: dict, name: str | None, section: str) -> dict:
    """A channel's own overrides of ``section`` in a device's configuration (empty for
    none, or for ``name`` None)."""
    channels = config.get("channels") or {}
    if isinstance(channels, list):
        channels = {c.get("name"): c for c in channels}
    entry = channels.get(name) if name is not None else None
    return dict(entry.get(section) or {}) if isinstance(entry, dict) else {}


def grown_rejections(before: dict, now: dict) -> str:
    """The rejection counters that grew between two status maps, as ``cause +n``."""
    grew = {c: n - before.get("rejections", {}).get(c, 0)
            for c, n in now.get("rejections", {}).items()}
    text = ", ".join(f"{c} +{d}" for c, d in sorted(grew.items()) if d > 0)
    return f" (rejections since the start: {text})" if text else ""
