"""State declared once (``edge/control/state.py``, ``edge/control/slots.py``): every slot
block numbers itself, packs from its declaration, and no two blocks share a prefix."""

from __future__ import annotations

import ast
import builtins
import dataclasses
import math
import re
from pathlib import Path

import numpy as np
import pytest

from prc_control.edge.control import kernel as K
from prc_control.edge.control import state
from prc_control.edge.control.controller import ControllerConfig, pack_cfg
from prc_control.edge.control.slots import Block
from prc_control.edge.hardware import pressure_loop
from prc_control.edge.runtime import control_cycle, supervisor

ROOT = Path(__file__).resolve().parents[1]
# The modules that declare slot blocks, their blocks and the prefixes of their names.
BLOCKS = [
    (state, "edge/control/state.py", [(state.CFG, ("C_",)), (state.FST, ("S_",)),
                                       (state.CNT, ("CNT_",)), (state.ARENA, ("A_",))]),
    (supervisor, "edge/runtime/supervisor.py", [(supervisor.CHECKS, ("L_", "H_"))]),
    (pressure_loop, "edge/hardware/pressure_loop.py", [(pressure_loop.PRM, ("OP_",)),
                                                        (pressure_loop.ST, ("OS_",))]),
    (control_cycle, "edge/runtime/control_cycle.py", [(control_cycle.LV, ("LV_",))]),
]


def _assigned(path: Path) -> set[str]:
    """Module-level names ``path`` assigns."""
    out = set()
    for node in ast.parse(path.read_text()).body:
        targets = node.targets if isinstance(node, ast.Assign) else []
        for t in targets:
            for n in ast.walk(t):
                if isinstance(n, ast.Name):
                    out.add(n.id)
    return out


@pytest.mark.parametrize("module, path, blocks", BLOCKS, ids=[b[1] for b in BLOCKS])
def test_each_block_names_every_slot_once_and_nothing_else(module, path, blocks):
    names = _assigned(ROOT / path)
    for block, prefixes in blocks:
        own = {n: getattr(module, n) for n in names
               if n.startswith(prefixes) and isinstance(getattr(module, n), int)
               and not n.endswith("WINDOW")}
        assert sorted(own.values()) == list(range(block.start, block.size)), (
            f"{path}: {block.name}'s names {sorted(own, key=own.get)} are not its slots "
            f"{block.start}..{block.size - 1} once each")


def test_no_two_modules_declare_names_with_one_prefix():
    prefixes = ("C_", "S_", "CNT_", "A_", "L_", "H_", "OP_", "OS_", "LV_", "T_", "P_")
    owners: dict[str, set[str]] = {p: set() for p in prefixes}
    for _module, path, _blocks in BLOCKS:
        for name in _assigned(ROOT / path):
            for p in prefixes:
                if re.match(rf"^{p}[A-Z0-9]", name):
                    owners[p].add(path)
    shared = {p: sorted(paths) for p, paths in owners.items() if len(paths) > 1}
    assert not shared, f"prefixes declared in more than one module: {shared}"
    assert owners["T_"] == {"edge/runtime/control_cycle.py"}  # telemetry columns only


def test_every_name_the_kernel_uses_is_defined():
    """What ruff cannot check through the kernel's star import of the state."""
    tree = ast.parse((ROOT / "edge/control/kernel.py").read_text())
    loads = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)
             and isinstance(n.ctx, ast.Load)}
    local = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)
             and isinstance(n.ctx, ast.Store)}
    local |= {a.arg for n in ast.walk(tree) if isinstance(n, ast.arguments)
              for a in (*n.args, *n.kwonlyargs)}
    from_state = loads - local - set(dir(builtins))
    assert {"C_KP", "S_UBAR", "CNT_BAD_INPUT", "G_ERROR"} <= from_state
    missing = sorted(n for n in from_state if n not in vars(K))
    assert not missing, f"kernel.py uses undefined names {missing}"


def test_a_block_refuses_a_slot_declared_twice():
    b = Block("x", start=3)
    assert (b.slot("a"), b.slot("b"), b.size, b.index("b")) == (3, 4, 5, 4)
    with pytest.raises(ValueError, match="x: slot 'a' declared twice"):
        b.slot("a")


def _other_value(f: dataclasses.Field, value):
    lo, hi = f.metadata["lo"], f.metadata["hi"]
    if lo is None or isinstance(value, bool) or not isinstance(value, int | float):
        return None
    new = 0.5 * (value + (lo if value > lo else min(hi, value * 2.0 + 1.0)))
    return type(value)(new) if type(value)(new) != value else None


def test_each_field_packed_by_name_moves_its_slot_only():
    base = ControllerConfig(method="esn", forgetting=0.999)
    cfg0 = pack_cfg(base)
    by_field = {f.name: f for f in dataclasses.fields(ControllerConfig)}
    derived = [e.get("pack", n) for n, e in zip(state.CFG.names, state.CFG.extra, strict=True)]
    moved = 0
    for i, (name, extra) in enumerate(zip(state.CFG.names, state.CFG.extra, strict=True)):
        how = extra.get("pack", name)
        if callable(how):
            continue
        assert hasattr(base, how), f"cfg slot {name!r} packs {how!r}, not a field"
        if how not in by_field:
            continue  # a property (method_code, state_size)
        value = _other_value(by_field[how], getattr(base, how))
        try:
            other = base.replace(**{how: value}) if value is not None else None
        except ValueError:
            other = None  # a cross-field check (u_min_kpa < u_max_kpa ...)
        if other is None:
            continue
        changed = np.flatnonzero(pack_cfg(other) != cfg0).tolist()
        # Its own slot, and only slots derived from several fields besides.
        assert i in changed, how
        assert all(callable(derived[j]) for j in changed if j != i), (how, changed)
        moved += 1
    assert moved >= 15


def test_problems_checks_every_declared_range_drift_fields_too():
    checked = []
    for f in dataclasses.fields(ControllerConfig):
        lo, hi = f.metadata["in_code"] or (f.metadata["lo"], f.metadata["hi"])
        if lo is None:
            continue
        bad = hi * 2.0 + 1.0 if math.isfinite(hi) else lo - 1.0
        if math.isfinite(bad):
            with pytest.raises(ValueError, match=rf"{f.name}={bad!r}: must be in"):
                ControllerConfig(**{f.name: bad})
        with pytest.raises(ValueError, match=rf"{f.name}=nan: must be in"):
            ControllerConfig(**{f.name: math.nan})
        with pytest.raises(ValueError, match=rf"{f.name}='1': must be a number"):
            ControllerConfig(**{f.name: "1"})
        checked.append(f.name)
    assert {"drift_ratio", "drift_hold_s", "drift_track_start_s", "period_s"} <= set(checked)
