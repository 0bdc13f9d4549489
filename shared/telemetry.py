"""The telemetry row of the wire contract: its columns, in order (``docs/protocol.md``
section 7.1). Units are in the names; codes (``state``, ``fault``) are documented there.
Clients look columns up by name: new ones are only ever added at the end."""

from __future__ import annotations

FIELDS = ("cycle", "t_s", "ref_index", "ref_deg", "angle_deg", "u_ff_kpa", "u_fb_kpa",
          "command_kpa", "p_in_cmd_kpa", "p_out_kpa", "state", "fault", "rls_updates",
          "rls_rejected", "rls_trace_events", "bad_input", "lateness_us", "compute_us",
          "overruns", "ref_level", "t_wall_s", "ref_rx_index", "ref_rx_wall_s")
F = {name: i for i, name in enumerate(FIELDS)}  #: column of each field
N_FIELDS = len(FIELDS)
