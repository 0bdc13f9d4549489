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
