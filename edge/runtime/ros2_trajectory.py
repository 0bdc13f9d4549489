"""A JointTrajectory made a reference chunk, placed by the loop's state (docs/ros2.md).

Positions only, linearly interpolated onto the control grid (``k * period_s`` from the
trajectory's start), as ros2_control's joint_trajectory_controller does with positions
alone; before the first point its position is held. The chunk goes to the bridge's inbox
as an ordinary reference message, so the reference checks (angle limits, NaN, size) and
their counted causes are the msgpack protocol's own.

Where it goes: while ARMED, it is the run's reference from sample 0 (replacing one loaded
before); while RUNNING, it replaces the future from the first sample the controller has
not yet seen in its lookahead (``ref_index + lookahead + 1``). Either way the run ends
after its last point, as a finite reference sent by ``prc-host send`` does. In VENTED and
FAULT it is refused (cause ``range``: arm first). A non-zero ``header.stamp`` (a start
at a given time) is refused (cause ``range``): only "start now" is supported.

An edge of several channels has a joint per channel (``names.joint_names``). Its
trajectory names every joint, in any order, as joint_trajectory_controller requires
without ``allow_partial_joints_goal``, and becomes one reference message per channel (with
its ``channel`` field). It is all or nothing: before any message goes, every joint's
samples are checked against its own channel's angle limits and for NaN (the protocol's
causes ``range`` and ``non_finite``, naming the joint); the protocol's path checks them
again.
"""

from __future__ import annotations

import math

import numpy as np

from prc_control.edge.runtime.supervisor import State
from prc_control.shared import protocol as P
from prc_control.shared.ros2.messages import MessageError, Trajectory
from prc_control.shared.ros2.names import DEFAULT_JOINT

JOINTS = (DEFAULT_JOINT,)  #: the joints of an edge without [channels]
WHAT = "JointTrajectory"


def _grid_s(traj: Trajectory, period_s: float) -> np.ndarray:
    """The control grid the trajectory spans, s from its start (checks the times)."""
    t = traj.times_s
    if t.shape[0] == 0:
        raise MessageError("length", f"{WHAT}.points: none")
    if t[0] < 0.0 or np.any(np.diff(t) <= 0.0):
        raise MessageError("range", f"{WHAT}.points: time_from_start must be >= 0 and "
                                    f"strictly increasing")
    n = int(math.floor(t[-1] / period_s + 1e-9)) + 1
    if n > P.MAX_REFERENCE_SAMPLES:
        raise MessageError("length", f"{WHAT}: {t[-1]:g} s is {n} samples at "
                                     f"{1 / period_s:g} Hz, at most "
                                     f"{P.MAX_REFERENCE_SAMPLES} in one trajectory")
    return np.arange(n) * period_s


def _check_names(traj: Trajectory, joints: tuple[str, ...], required: tuple[str, ...]
                 ) -> None:
    unknown = [n for n in traj.joint_names if n not in joints]
    if unknown:
        raise MessageError("unknown_field", f"{WHAT}.joint_names: {unknown} not joints of "
                                            f"this edge ({', '.join(joints)})")
    missing = [j for j in required if j not in traj.joint_names]
    if len(missing) == 1 and len(joints) == 1:
        raise MessageError("missing_field", f"{WHAT}.joint_names: no {missing[0]!r}")
    if missing:
        raise MessageError("missing_field", f"{WHAT}.joint_names: no {missing}: every joint "
                                            f"of this edge is required (repeat a joint's "
                                            f"position to hold it)")


def _samples_deg(traj: Trajectory, joint: str, grid_s: np.ndarray) -> np.ndarray:
    rad = np.interp(grid_s, traj.times_s, traj.positions[:, traj.joint_names.index(joint)])
    return np.degrees(rad)


def trajectory_samples_deg(traj: Trajectory, joint: str, period_s: float,
                           joints: tuple[str, ...] = JOINTS) -> np.ndarray:
    """The joint's positions on the control grid, in degrees (the edge's reference unit).

    Raises
    ------
    MessageError
        Joints not in ``joints``, no ``joint``, no points, times not strictly increasing,
        or more samples than one reference chunk holds.
    """
    _check_names(traj, joints, (joint,))
    return _samples_deg(traj, joint, _grid_s(traj, period_s))


def _check_placeable(traj: Trajectory, loop) -> State:
    if traj.stamp_ns != 0:
        raise MessageError("range", f"{WHAT}.header.stamp: only 0 (start now) is "
                                    f"supported")
    return loop.sup.state


def _check_state(state: State) -> None:
    if state not in (State.ARMED, State.RUNNING):
        raise MessageError("range", f"{WHAT}: refused in state {state.name} (arm first)")


def place(traj: Trajectory, loop, lookahead: int, joints: tuple[str, ...] = JOINTS) -> bytes:
    """The reference message for ``traj`` on a one-joint edge given the loop's state now
    (see the module); it carries no ``channel`` (the edge's one channel)."""
    state = _check_placeable(traj, loop)
    samples = trajectory_samples_deg(traj, joints[0], loop.period_s, joints)
    _check_state(state)
    start = 0 if state == State.ARMED else loop.k_ref + lookahead + 1
    return P.encode_reference(start, samples, start + samples.shape[0])


def place_joints(traj: Trajectory, loop, joints: tuple[str, ...]) -> list[bytes]:
    """One reference message per channel of ``loop`` (``joints`` in channel order) for
    ``traj``, each with its ``channel`` (see the module): all, or ``MessageError``."""
    state = _check_placeable(traj, loop)
    _check_names(traj, joints, joints)
    grid_s = _grid_s(traj, loop.period_s)
    _check_state(state)
    per_channel = []
    for ch, joint in zip(loop.channels, joints, strict=True):
        samples = _samples_deg(traj, joint, grid_s)
        if not np.all(np.isfinite(samples)):
            raise MessageError("non_finite", f"{WHAT}: joint {joint!r} has a position that "
                                             f"is not finite")
        lo_deg, hi_deg = ch.sup.angle_min, ch.sup.angle_max
        if samples.min() < lo_deg or samples.max() > hi_deg:
            raise MessageError("range", f"{WHAT}: joint {joint!r} reaches "
                                        f"{samples.min():g}..{samples.max():g} deg, outside "
                                        f"channel {ch.name}'s [{lo_deg:g}, {hi_deg:g}]")
        per_channel.append((ch, samples))
    out = []
    for ch, samples in per_channel:
        start = 0 if state == State.ARMED else ch.k_ref + ch.ctrl.config.lookahead + 1
        out.append(P.encode_reference(start, samples, start + samples.shape[0],
                                      channel=ch.name))
    return out
