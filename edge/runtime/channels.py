"""Actuator channels of one edge: their names, groups and configurations.

A channel is one actuator and its reservoir: its own controller (``[controller]``), its
own supervisor limits (``[supervisor]``), its own simulated plant (``[hardware.sim]``)
and its own reference buffer. An edge without a ``[channels]`` table has one channel,
``main``: today's edge, unchanged. With one, each ``[channels.<name>]`` table (in file
order) overrides the edge's sections for that channel::

    [channels.finger1]
    group = "hand"                  # default "body": the whole robot is one group
    [channels.finger1.controller]   # keys of [controller]
    [channels.finger1.supervisor]   # keys of [supervisor]
    [channels.finger1.sim]          # keys of [hardware.sim]

A fault on a channel vents every channel of its group in the same cycle
(``edge/runtime/body.py``); ``stop``, the driver watch and the watchdog act on all.
A channel's simulated plant draws its noise from ``seeds.channel_seed`` unless its
``sim.seed`` is given, so channels differ as physical fingers do.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

from prc_control.shared import seeds
from prc_control.shared.protocol import check_chunk

DEFAULT_NAME = "main"    #: the one channel of an edge without [channels]
DEFAULT_GROUP = "body"   #: the group of a channel that names none: the whole robot
MAX_CHANNELS = 64        #: one loop's channels (each costs a cycle's compute and memory)
#: The tables a channel may override, and where each lives in the edge configuration.
OVERRIDES = {"controller": ("controller",), "supervisor": ("supervisor",),
             "sim": ("hardware", "sim")}


@dataclass(frozen=True)
class ChannelSpec:
    """One channel: ``cfg`` is the whole edge configuration as this channel sees it."""

    name: str
    index: int
    group: str
    cfg: dict


def shorthand(n: int) -> dict:
    """``[channels]`` for ``--channels N``: ``ch1`` .. ``chN`` in the default group."""
    if not 1 <= n <= MAX_CHANNELS:
        raise ValueError(f"--channels {n}: must be in [1, {MAX_CHANNELS}]")
    return {} if n == 1 else {f"ch{i + 1}": {} for i in range(n)}


def apply_shorthand(cfg: dict, n: int) -> None:
    """``--channels N`` into ``cfg`` (``ValueError`` naming the problem; ``cfg`` is left
    as it was then)."""
    if cfg.get("channels"):
        raise ValueError(f"--channels {n}: the configuration declares its channels "
                         f"already ({', '.join(cfg['channels'])})")
    table = shorthand(n)
    from prc_control.edge.runtime.config import SCHEMA

    problems = check_channels(table, cfg, SCHEMA)
    if problems:
        raise ValueError(f"--channels {n}: {'; '.join(problems)}")
    cfg["channels"] = table


def check_channels(data: object, cfg: dict, schema: dict) -> list[str]:
    """Problems of a ``[channels]`` table against the edge configuration ``cfg`` (already
    merged) and its ``schema``; empty when each channel's configuration is valid."""
    from prc_control.edge.runtime.config import cross_checks, merge

    if not isinstance(data, dict):
        return [f"channels: expected a table of [channels.<name>], got "
                f"{type(data).__name__}"]
    if len(data) > MAX_CHANNELS:
        return [f"channels: {len(data)} channels, at most {MAX_CHANNELS}"]
    problems: list[str] = []
    if data and cfg["hardware"]["backend"] != "sim":
        problems.append(f"channels: {len(data)} channels need hardware.backend = \"sim\" "
                        f"(got {cfg['hardware']['backend']!r}): one rig's signals per "
                        f"channel are not built yet; run one edge per actuator")
    if data and cfg["ros2"]["enabled"]:
        problems.append("channels: ros2.enabled is for one-channel edges (a JointState of "
                        "several joints is not built yet)")
    for index, (name, table) in enumerate(data.items()):
        where = f"channels.{name}"
        try:
            check_chunk(str(name), "channel name")
        except ValueError as exc:
            problems.append(f"{where}: {exc}")
            continue
        if not isinstance(table, dict):
            problems.append(f"{where}: expected a table, got {type(table).__name__}")
            continue
        mine_problems = _key_problems(where, table)
        if not mine_problems:
            mine = _channel_cfg(cfg, index, table)
            for key, path in OVERRIDES.items():
                if key in table:
                    mine_problems += merge(_at(mine, path), table[key], _at(schema, path),
                                           f"{where}.{key}.")
            if not mine_problems:
                mine_problems = [f"{where}: {p}" for p in cross_checks(mine)]
        problems += mine_problems
    return problems


def _key_problems(where: str, table: dict) -> list[str]:
    out = []
    for key, value in table.items():
        if key == "group":
            try:
                check_chunk(value if isinstance(value, str) else "", "group")
            except ValueError:
                out.append(f"{where}.group: {value!r}: a name of letters, digits, '-' and "
                           f"'_'")
        elif key not in OVERRIDES:
            out.append(f"{where}.{key}: unknown key (known here: group, "
                       f"{', '.join(OVERRIDES)})")
    return out


def channel_specs(cfg: dict) -> list[ChannelSpec]:
    """Every channel of the (validated) edge configuration ``cfg``, in index order."""
    table = cfg.get("channels") or {}
    if not table:
        return [ChannelSpec(DEFAULT_NAME, 0, DEFAULT_GROUP, cfg)]
    from prc_control.edge.runtime.config import merge

    out = []
    for index, (name, over) in enumerate(table.items()):
        mine = _channel_cfg(cfg, index, over)
        for key, path in OVERRIDES.items():
            if key in over:
                merge(_at(mine, path), over[key], _schema_at(path))
        out.append(ChannelSpec(name, index, over.get("group", DEFAULT_GROUP), mine))
    return out


def _channel_cfg(cfg: dict, index: int, over: dict) -> dict:
    mine = copy.deepcopy({k: v for k, v in cfg.items() if k != "channels"})
    mine["hardware"]["sim"]["seed"] = seeds.channel_seed(cfg["hardware"]["sim"]["seed"],
                                                         index)
    return mine


def _at(tree: dict, path: tuple[str, ...]) -> dict:
    for part in path:
        tree = tree[part]
    return tree


def _schema_at(path: tuple[str, ...]) -> dict:
    from prc_control.edge.runtime.config import SCHEMA

    return _at(SCHEMA, path)
