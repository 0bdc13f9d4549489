"""Where a result came from: written into every result file the host makes.

``provenance(client)``: the device's full configuration as its edge reports it
(``get_config``), its method and gains (and each channel's, on a device of several), the
versions of the edge and of this host, the time, and the host's and device's names.
"""

from __future__ import annotations

import datetime
import platform

from prc_control.shared.version import version


def provenance(client) -> dict:
    """One device's provenance now (two commands to the edge through ``client``, an
    ``EdgeClient``)."""
    st = client.command("status")
    cfg = client.command("get_config")["config"]
    return {"device": client.keys.device, "prefix": client.keys.prefix,
            "edge_version": st.get("version", "unknown"), "host_version": version(),
            "host": platform.node(),
            "time_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "method": st["method"], "kp": st["kp"], "kd": st["kd"],
            "rate_hz": st["rate_hz"], "time_scale": st["time_scale"], "config": cfg,
            **({"channels": [{k: c.get(k) for k in CHANNEL_KEYS} for c in st["channels"]]}
               if len(st.get("channels") or ()) > 1 else {})}


#: What the provenance of a multi-channel device keeps of each channel.
CHANNEL_KEYS = ("name", "index", "group", "method", "readout", "kp", "kd")


def metadata(session, prefix: str, device: str) -> dict[str, str]:
    """A device's provenance as MCAP metadata (strings); what failed, if it failed."""
    import json

    from prc_control.host.net.client import EdgeClient

    try:
        origin = provenance(EdgeClient(session, device, prefix))
    except Exception as exc:  # noqa: BLE001 - a recording goes on without it
        return {"device": device, "host_version": version(), "host": platform.node(),
                "unavailable": str(exc)[:200]}
    return {k: json.dumps(v) if isinstance(v, dict) else str(v) for k, v in origin.items()}
