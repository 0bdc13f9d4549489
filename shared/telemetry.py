"""The telemetry row of the wire contract: its columns, in order (``docs/protocol.md``
section 7.1). Units are in the names; codes (``state``, ``fault``) are documented there.
Clients look columns up by name: new ones are only ever added at the end."""

from __future__ import annotations

FIELDS = ("cycle", "t_s", "ref_index", "ref_deg", "angle_deg", "u_ff_kpa", "u_fb_kpa",
          "command_kpa", "p_in_cmd_kpa", "p_out_kpa", "state", "fault", "rls_updates",
          "rls_rejected", "rls_trace_events", "bad_input", "lateness_us", "compute_us",
          "overruns", "ref_level", "t_wall_s", "ref_rx_index", "ref_rx_wall_s", "channel")
F = {name: i for i, name in enumerate(FIELDS)}  #: column of each field
N_FIELDS = len(FIELDS)

#: The codes of the ``state`` and ``fault`` columns, by value (``edge/runtime/supervisor.py``;
#: tests/test_recording.py checks that the two agree).
STATE_NAMES = ("VENTED", "ARMED", "RUNNING", "FAULT")
FAULT_NAMES = ("NONE", "SENSOR_NONFINITE", "SENSOR_RANGE", "SENSOR_STUCK", "REFERENCE_UNDERRUN",
               "RLS_DIVERGED", "OVERRUNS", "HARDWARE", "DRIVER_LOST")
#: Unit of every column (docs/protocol.md section 7.1), for schemas and axis labels.
UNITS = {"cycle": "count", "t_s": "s", "ref_index": "count", "ref_deg": "deg",
         "angle_deg": "deg", "u_ff_kpa": "kPa", "u_fb_kpa": "kPa", "command_kpa": "kPa",
         "p_in_cmd_kpa": "kPa", "p_out_kpa": "kPa", "state": "code", "fault": "code",
         "rls_updates": "count", "rls_rejected": "count", "rls_trace_events": "count",
         "bad_input": "count", "lateness_us": "us", "compute_us": "us", "overruns": "count",
         "ref_level": "samples", "t_wall_s": "s", "ref_rx_index": "index",
         "ref_rx_wall_s": "s", "channel": "index"}


def code_name(names: tuple[str, ...], code: float) -> str:
    """The name of a ``state`` or ``fault`` code; ``"?<code>"`` for one not in ``names``."""
    if code == code and 0 <= code < len(names) and code == int(code):
        return names[int(code)]
    return f"?{code:g}"
