"""Sensor and valve presets from their datasheets, named in the configuration.

A preset fills the keys of one table that the configuration leaves out; every key given
overrides it (``apply_presets`` runs on the parsed file, before validation).

* ``[hardware.rig.signals.<input>] preset = "smc_pse540a_r06"`` (or a channel's
  ``[channels.<name>.signals.<input>]``): gain, offset and unit of an SMC PSE540A
  pressure sensor read in volts;
* ``[hardware.rig.signals.<output>] preset = "festo_mpye5"``: the Festo MPYE-5 command in
  volts, and ``[hardware.outputs.<output>] preset = "festo_mpye5"``: the flow-valve mode
  with the valve's voltages as the defaults of the edge's PI loop.
"""

from __future__ import annotations

SIGNAL_PRESETS: dict[str, dict] = {
    # SMC, "PSE53#/54# series pressure sensor" catalogue: PSE540A, rated pressure range
    # 0 to 1 MPa, analog voltage output 1 to 5 V (1 V at 0 MPa, 5 V at 1 MPa, linear);
    # -R06 is the piping (R1/16 male thread, M5 female), which leaves the output as is.
    # kPa = 250 kPa/V * V - 250 kPa. (The same 1-5 V over 0-1 MPa as the PSE530's; check
    # the label of the sensor at hand, and override gain/offset for another range.)
    "smc_pse540a_r06": {"gain": 250.0, "offset": -250.0, "unit": "kPa"},
    # Festo, "Proportional directional control valves MPYE" datasheet: MPYE-5-...-010-B,
    # set-point input 0-10 V (the board writes the command's volts as they are).
    "festo_mpye5": {"gain": 1.0, "offset": 0.0, "unit": "V"},
}
OUTPUT_PRESETS: dict[str, dict] = {
    # Festo MPYE datasheet (as above): 0-10 V set-point, mid-position (closed) at 5 V;
    # 0 V opens the working port to exhaust (the vent). The PI gains stay the paper's.
    "festo_mpye5": {"mode": "flow_valve", "neutral_v": 5.0, "min_v": 0.0, "max_v": 10.0,
                    "vent_v": 0.0},
}
INPUT_SIGNALS = ("angle", "p_out", "p_act", "p_in")


def _fill(table: object, presets: dict, where: str, problems: list[str]) -> None:
    if not isinstance(table, dict) or "preset" not in table:
        return
    name = table["preset"]
    if name == "":
        return
    if name not in presets:
        problems.append(f"{where}.preset: {name!r} is not a preset here (known: "
                        f"{', '.join(sorted(presets))})")
        return
    for key, value in presets[name].items():
        table.setdefault(key, value)


def apply_presets(data: dict) -> list[str]:
    """Fill the keys the presets of ``data`` (a parsed configuration) give; problems."""
    problems: list[str] = []
    hw = data.get("hardware")
    if not isinstance(hw, dict):
        return problems
    outputs = hw.get("outputs")
    if isinstance(outputs, dict):
        for name, table in outputs.items():
            _fill(table, OUTPUT_PRESETS, f"hardware.outputs.{name}", problems)
    rig = hw.get("rig")
    signals = rig.get("signals") if isinstance(rig, dict) else None
    return problems + apply_signal_presets(signals, "hardware.rig.signals")


def apply_signal_presets(signals: object, where: str) -> list[str]:
    """Fill the keys the presets of one signal map give (``[hardware.rig.signals]`` or a
    channel's ``[channels.<name>.signals]``, named by ``where``); problems."""
    problems: list[str] = []
    if isinstance(signals, dict):
        for name, table in signals.items():
            presets = {k: v for k, v in SIGNAL_PRESETS.items()
                       if (v["unit"] == "V") != (name in INPUT_SIGNALS)}
            _fill(table, presets, f"{where}.{name}", problems)
    return problems
