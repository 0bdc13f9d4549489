"""Foxglove (and Lichtblick) layouts of a device: what ``deploy/foxglove/*.json`` hold.

``layout(device)`` is the one-channel layout ``deploy/foxglove/prc-layout.json`` (made for
``edge-1``); ``layout(device, channels)`` for a device of several channels has a panel of
angle against reference per channel (on ``/<device>/<channel>/telemetry``), every
channel's valve command, reservoir pressure, state and fault in the shared panels, the
loop's lateness, and the events and status. ``prc-host foxglove --write-layout FILE``
writes the layout of a running device from its status; ``tests/test_channel_tools.py``
checks that the files in ``deploy/foxglove/`` are what this module writes.
"""

from __future__ import annotations

import json

from prc_control.host.tools.channels import topic

PLOT = {"showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True,
        "legendDisplay": "floating", "showPlotValuesInLegend": True, "isSynced": True,
        "xAxisVal": "timestamp", "followingViewWidth": 20, "sidebarDimension": 240}


def _path(value: str, label: str, enabled: bool = True) -> dict:
    out = {"value": value, "enabled": True} if enabled else {"value": value}
    return {**out, "timestampMethod": "receiveTime", "label": label}


def _plot(title: str, paths: list[dict]) -> dict:
    return {"title": title, "paths": paths, **PLOT}


def _raw(title: str, topic_path: str) -> dict:
    return {"title": title, "topicPath": topic_path, "diffEnabled": False, "expansion": "all"}


def _split(first, second, direction: str, percent: float | None = None) -> dict:
    out = {"first": first, "second": second, "direction": direction}
    return {**out, "splitPercentage": percent} if percent is not None else out


def _stack(ids: list[str], direction: str = "column"):
    """Panels one after another, each as large as the others."""
    if len(ids) == 1:
        return ids[0]
    return _split(ids[0], _stack(ids[1:], direction), direction,
                  round(100 / len(ids), 1))


def layout(device: str, channels: list[str] | None = None) -> dict:
    """The layout of ``device``: of one channel, or of the ``channels`` named (two or
    more, in index order)."""
    if channels is not None and len(channels) > 1:
        return _channels_layout(device, channels)
    tel, status = topic(device, "telemetry"), topic(device, "status")
    panels = {
        "Plot!angle": _plot("Angle vs reference (deg)", [
            _path(f"{tel}.ref_deg", "reference ref_deg"),
            _path(f"{tel}.angle_deg", "measured angle_deg")]),
        "Plot!command": _plot("Valve command and its terms (kPa)", [
            _path(f"{tel}.command_kpa", "command_kpa"),
            _path(f"{tel}.u_ff_kpa", "feed-forward u_ff_kpa"),
            _path(f"{tel}.u_fb_kpa", "feedback u_fb_kpa")]),
        "Plot!pout": _plot("Reservoir pressure P_out (kPa)", [
            _path(f"{tel}.p_out_kpa", "p_out_kpa"), _path(f"{tel}.p_in_cmd_kpa", "p_in_cmd_kpa")]),
        "Plot!trace": _plot("RLS trace of P (status) and trace events", [
            _path(f"{status}.trace_p", "trace_p")]),
        "Plot!lateness": _lateness(tel),
        "StateTransitions!state": _states([(tel, "")]),
        "RawMessages!events": _raw("Events", topic(device, "events")),
        "RawMessages!status": _raw("Status", status),
    }
    tree = _split(
        _split("Plot!angle", _split("Plot!command", "Plot!pout", "column"), "column", 40),
        _split(_split("StateTransitions!state", _split("Plot!trace", "Plot!lateness", "column"),
                      "column", 30),
               _split("RawMessages!events", "RawMessages!status", "column"), "row", 55),
        "row", 55)
    return _document(panels, tree)


def _lateness(tel: str) -> dict:
    return _plot("Wake-up lateness and compute (us)", [
        _path(f"{tel}.lateness_us", "lateness_us"), _path(f"{tel}.compute_us", "compute_us")])


def _states(tels: list[tuple[str, str]]) -> dict:
    """State, fault and method over time of each ``(telemetry topic, label prefix)``."""
    paths = [_path(f"{tel}.{field}", f"{head}{label}", enabled=False)
             for tel, head in tels
             for field, label in (("state_name", "state"), ("fault_name", "fault"),
                                  ("method", "method"))]
    return {"title": "State, fault, method", "paths": paths, "isSynced": True,
            "showPoints": False}


def _channels_layout(device: str, channels: list[str]) -> dict:
    tels = {c: topic(device, "telemetry", c) for c in channels}
    angle = {f"Plot!angle-{c}": _plot(f"{c}: angle vs reference (deg)", [
        _path(f"{t}.ref_deg", f"{c} reference ref_deg"),
        _path(f"{t}.angle_deg", f"{c} measured angle_deg")]) for c, t in tels.items()}
    panels = {
        **angle,
        "Plot!command": _plot("Valve command per channel (kPa)", [
            _path(f"{t}.command_kpa", f"{c} command_kpa") for c, t in tels.items()]),
        "Plot!pout": _plot("Reservoir pressure P_out per channel (kPa)", [
            _path(f"{t}.p_out_kpa", f"{c} p_out_kpa") for c, t in tels.items()]),
        "Plot!lateness": _lateness(tels[channels[0]]),  # one loop: one lateness per cycle
        "StateTransitions!state": _states([(t, f"{c} ") for c, t in tels.items()]),
        "RawMessages!events": _raw("Events", topic(device, "events")),
        "RawMessages!status": _raw("Status", topic(device, "status")),
    }
    tree = _split(
        _stack(list(angle)),
        _split(_stack(["Plot!command", "Plot!pout", "StateTransitions!state", "Plot!lateness"]),
               _split("RawMessages!events", "RawMessages!status", "column"), "row", 55),
        "row", 50)
    return _document(panels, tree)


def _document(panels: dict, tree: dict) -> dict:
    return {"configById": panels, "globalVariables": {}, "userNodes": {},
            "playbackConfig": {"speed": 1}, "layout": tree}


def layout_text(device: str, channels: list[str] | None = None) -> str:
    """The layout as the files of ``deploy/foxglove/`` hold it."""
    return json.dumps(layout(device, channels), indent=2) + "\n"
