"""The joints of an edge of several channels on its ROS 2 node (docs/ros2.md).

One joint per channel, in channel order (``shared/ros2/names.joint_names``: the channel's
``joint`` key, or its name). What the participant publishes per joint:

- ``joint_states``: one JointState per cycle batch carrying every joint, its positions
  from the telemetry rows of one cycle (consecutive, one per channel, in channel order);
- ``<joint>/reservoir_pressure``: a FluidPressure per channel (the message holds one
  pressure), its ``frame_id`` ``<node>/<joint>``; an edge of one joint keeps its one
  ``reservoir_pressure`` with the node as its frame;
- ``/diagnostics``: the node's status for the whole body, then one status per joint.

An edge of one joint (``bend``, or one declared channel) publishes what it always did.
"""

from __future__ import annotations

import numpy as np

from prc_control.edge.runtime.supervisor import State
from prc_control.shared.ros2 import messages as M


def pressure_topics(joints: tuple[str, ...]) -> tuple[str, ...]:
    """The reservoir pressure topic of each joint, relative to the node."""
    if len(joints) == 1:
        return ("reservoir_pressure",)
    return tuple(f"{joint}/reservoir_pressure" for joint in joints)


def pressure_frames(node: str, joints: tuple[str, ...]) -> tuple[str, ...]:
    """The ``frame_id`` of each joint's FluidPressure."""
    if len(joints) == 1:
        return (node,)
    return tuple(f"{node}/{joint}" for joint in joints)


def cycles_of(rows: np.ndarray, n_channels: int) -> np.ndarray:
    """Rows ``(cycles * n_channels, fields)`` as ``(cycles, n_channels, fields)``: a view,
    the rows of one cycle together (``ValueError`` if the rows are not whole cycles)."""
    if rows.shape[0] % n_channels:
        raise ValueError(f"{rows.shape[0]} telemetry rows are not whole cycles of "
                         f"{n_channels} channels")
    return rows.reshape(-1, n_channels, rows.shape[1])


def joint_statuses(loop, node: str, device: str, joints: tuple[str, ...]) -> list[dict]:
    """One DiagnosticStatus per joint (its channel's state, fault and gains)."""
    out = []
    for ch, joint in zip(loop.channels, joints, strict=True):
        sup, cfg = ch.sup, ch.ctrl.config
        fault = sup.state == State.FAULT
        message = sup.state.name + (f": {sup.fault.name}: {sup.fault_detail}" if fault
                                    else "")
        values = {"channel": ch.name, "group": ch.group, "state": sup.state.name,
                  "fault": sup.fault.name, "fault_detail": sup.fault_detail,
                  "ref_index": ch.k_ref, "method": cfg.method, "kp": cfg.kp, "kd": cfg.kd}
        out.append(M.diagnostic_status(M.DIAG_ERROR if fault else M.DIAG_OK,
                                       f"{node}: joint {joint}", message, device, values))
    return out
