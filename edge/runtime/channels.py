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
    [channels.finger1.signals.angle]  # hardware.backend = "rig": this finger's own
                                      # signal map (keys of [hardware.rig.signals])

A fault on a channel vents every channel of its group in the same cycle
(``edge/runtime/body.py``); ``stop``, the driver watch and the watchdog act on all.
A channel's simulated plant draws its noise from ``seeds.channel_seed`` unless its
``sim.seed`` is given, so channels differ as physical fingers do.
"""

from __future__ import annotations

from dataclasses import dataclass

from prc_control.edge.runtime.config import (
    DEFAULT_GROUP,
    SCHEMA,
    apply_channel_overrides,
    apply_shorthand,
    channel_cfg,
)

DEFAULT_NAME = "main"    #: the one channel of an edge without [channels]
__all__ = ["DEFAULT_GROUP", "DEFAULT_NAME", "ChannelSpec", "apply_shorthand", "channel_specs"]


@dataclass(frozen=True)
class ChannelSpec:
    """One channel: ``cfg`` is the whole edge configuration as this channel sees it."""

    name: str
    index: int
    group: str
    cfg: dict


def channel_specs(cfg: dict) -> list[ChannelSpec]:
    """Every channel of the (validated) edge configuration ``cfg``, in index order."""
    table = cfg.get("channels") or {}
    if not table:
        return [ChannelSpec(DEFAULT_NAME, 0, DEFAULT_GROUP, cfg)]
    out = []
    for index, (name, over) in enumerate(table.items()):
        mine = channel_cfg(cfg, index)
        apply_channel_overrides(mine, over, SCHEMA)
        out.append(ChannelSpec(name, index, over.get("group", DEFAULT_GROUP), mine))
    return out
