"""Small helpers shared by the prc-host command lines."""

from __future__ import annotations


def split_choices(text: str, option: str, allowed, tool: str) -> list[str]:
    """Parse a comma-separated ``option`` value; exit naming the bad items and the choices."""
    items = [t.strip() for t in text.split(",") if t.strip()]
    bad = [t for t in items if t not in allowed]
    if bad or not items:
        raise SystemExit(f"{tool}: {option} {text!r}: unknown "
                         f"{', '.join(bad) or '(empty)'}; choose from {', '.join(allowed)}")
    return items


def guard_settings(items: list[str] | None, tool: str) -> dict[str, float]:
    """Parse ``--guard-set NAME=VALUE`` items into ``ControllerConfig`` guard fields.

    Only ``guard_*`` fields with a number are accepted; anything else exits naming the item
    and the fields that may be set (the values are validated by ``ControllerConfig``).
    """
    from dataclasses import fields

    from prc_control.edge.control.controller import ControllerConfig

    names = sorted(f.name for f in fields(ControllerConfig)
                   if f.name.startswith("guard_") and f.type in ("float", float))
    out: dict[str, float] = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or name not in names:
            raise SystemExit(f"{tool}: --guard-set {item!r}: expected NAME=VALUE with NAME "
                             f"one of {', '.join(names)}")
        try:
            out[name] = float(value)
        except ValueError:
            raise SystemExit(f"{tool}: --guard-set {item!r}: {value!r} is not a number") from None
    return out
