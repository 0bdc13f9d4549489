"""ROS 2 names: the node's name from the device's, namespaces, fully qualified names.

A ROS name token is ``[A-Za-z_][A-Za-z0-9_]*`` (no ``-``, no leading digit); a namespace
is ``/`` or ``/tok/tok...``. Topic and service names given relative (``joint_states``)
are resolved against ``/<namespace>/<node>`` (the node's private namespace, as ``~/``
would), absolute ones (``/diagnostics``) are kept.
"""

from __future__ import annotations

import re

_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class RosNameError(ValueError):
    """A name that ROS 2 would refuse."""


def _check_tokens(text: str, what: str) -> list[str]:
    tokens = text.strip("/").split("/") if text.strip("/") else []
    for tok in tokens:
        if not _TOKEN.match(tok):
            raise RosNameError(f"{what} {text!r}: token {tok!r} is not a ROS name (letters, "
                               f"digits and '_', not starting with a digit; no '-', no "
                               f"empty token)")
    return tokens


def check_namespace(namespace: str) -> str:
    """The namespace as ROS writes it (``"lab"`` -> ``"/lab"``, ``""`` -> ``"/"``)."""
    if "//" in namespace or (len(namespace) > 1 and namespace.endswith("/")):
        raise RosNameError(f"namespace {namespace!r}: no empty token ('//' or a trailing "
                           f"'/')")
    tokens = _check_tokens(namespace, "namespace")
    return "/" + "/".join(tokens)


def node_name(device: str) -> str:
    """The device's name made a ROS node name: ``edge-1`` -> ``edge_1``."""
    name = device.replace("-", "_")
    if not _TOKEN.match(name):
        raise RosNameError(f"device name {device!r} gives the node name {name!r}, which "
                           f"ROS refuses (it must start with a letter or '_')")
    return name


def resolve(namespace: str, node: str, name: str) -> str:
    """The fully qualified name of a topic or service (``/lab/edge_1/joint_states``)."""
    if name.startswith("/"):
        _check_tokens(name, "name")
        return name
    _check_tokens(name, "name")
    ns = check_namespace(namespace)
    return f"{ns.rstrip('/')}/{node}/{name}"


# ---- joints: one per actuator channel (docs/ros2.md, "Several joints") ------------------
DEFAULT_JOINT = "bend"  #: the joint of an edge without [channels]: its one actuator


def joint_names(channels: dict) -> tuple[str, ...]:
    """The edge's joints in channel order, from its ``[channels]`` table: ``("bend",)``
    without one; else each channel's ``joint`` key, or its name."""
    if not channels:
        return (DEFAULT_JOINT,)
    return tuple(str(table.get("joint", name)) if isinstance(table, dict) else str(name)
                 for name, table in channels.items())


def joint_problems(channels: dict, ros2_enabled: bool) -> list[str]:
    """Problems of the joints of a ``[channels]`` table: a ``joint`` that is not a ROS
    name token, a joint named twice, and (with ROS 2 on) a channel name used as its joint
    that is not a ROS name token (its topics carry the joint's name)."""
    out: list[str] = []
    seen: dict[str, str] = {}
    for name, table in channels.items():
        if not isinstance(table, dict):
            continue  # the channel check names it
        given = "joint" in table
        joint = table.get("joint", name)
        where = f"channels.{name}.joint" if given else f"channels.{name}"
        if not isinstance(joint, str) or not _TOKEN.match(joint):
            if given or ros2_enabled:
                fix = "" if given else f" (set {where}.joint to one)"
                out.append(f"{where}: joint {joint!r} is not a ROS name (letters, digits "
                           f"and '_', not starting with a digit){fix}")
            continue
        if joint in seen:
            out.append(f"{where}: joint {joint!r} is channel {seen[joint]}'s already")
        seen[joint] = str(name)
    return out
