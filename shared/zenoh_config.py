"""Building a zenoh configuration from a JSON5 file plus explicit endpoints.

``zenoh`` is imported only when a session is made, so ``shared`` stays importable with
numpy and msgpack alone.
"""

from __future__ import annotations

import json
from pathlib import Path

DEFAULT_EDGE_ENDPOINT = "tcp/127.0.0.1:7447"
#: zenoh's receive limit for one reassembled message (its own default is 1 GiB): messages
#: above it are dropped by the transport, so a huge put cannot swell a process. Twice the
#: protocol's payload limit, so that payloads just above that are still counted.
MAX_MESSAGE_BYTES = 512 * 1024
_ZENOH_DEFAULT_MAX = 1 << 30
#: The zenoh lease of a host's sessions, ms: a host that vanishes (network cut, frozen
#: laptop) is declared gone by its peers this long after its last message, which ends the
#: liveliness token by which an edge knows its driver (zenoh's own default is 10 s).
HOST_LEASE_MS = 500
_ZENOH_DEFAULT_LEASE_MS = 10000


def make_config(config_file: str = "", mode: str = "peer", listen: list[str] | None = None,
                connect: list[str] | None = None, lease_ms: int | None = None):
    """A ``zenoh.Config``: the file (if any), then mode and endpoints; scouting off.

    Multicast and gossip scouting are disabled unless the file enables them: explicit
    endpoints make ``open()`` take ~1 ms instead of ~0.5 s and keep traffic on the
    configured links (loopback by default). The receive limit of one message is
    ``MAX_MESSAGE_BYTES`` unless the file sets its own; so is ``lease_ms`` (hosts pass
    ``HOST_LEASE_MS``).
    """
    import zenoh

    if config_file:
        path = Path(config_file)
        if not path.is_file():
            raise ValueError(f"zenoh config file {config_file}: not found")
        try:
            cfg = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises its own error type for bad JSON5
            raise ValueError(f"zenoh config file {config_file}: {exc}") from None
        has_file = True
    else:
        cfg = zenoh.Config()
        has_file = False
    if not has_file:
        cfg.insert_json5("mode", json.dumps(mode))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        cfg.insert_json5("scouting/gossip/enabled", "false")
    if not has_file or cfg.get_json("transport/link/rx/max_message_size") == \
            str(_ZENOH_DEFAULT_MAX):
        cfg.insert_json5("transport/link/rx/max_message_size", str(MAX_MESSAGE_BYTES))
    if lease_ms is not None and (not has_file or cfg.get_json("transport/link/tx/lease")
                                 == str(_ZENOH_DEFAULT_LEASE_MS)):
        cfg.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    if listen:
        cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return cfg
