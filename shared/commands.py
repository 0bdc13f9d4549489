"""The one table of the edge's commands: the wire contract of ``<prefix>/<device>/command``.

Each row (``Command``) holds a command's name, its arguments' schema (``Arg``: type, range,
unit, default), the states it is allowed in, whether it builds a controller, whether a
build holds it back, the edge's handler (a method of ``edge.runtime.commands.Commands``)
and the ROS 2 Trigger services that call it. Everything that lists the commands derives
from ``TABLE``: the decoder (``protocol.decode_command`` validates the arguments from it),
the edge's dispatcher (``Commands.run``), the ROS 2 Trigger services
(``edge/runtime/ros2.py``) and the command table of ``docs/protocol.md`` (written by
``prc-host docs protocol``; ``tests/test_command_table.py`` fails when they differ).

Adding a command is one row here and its handler in ``edge/runtime/commands.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

from prc_control.shared import methods as M

#: Largest PD gain a command accepts (kPa/deg, kPa·s/deg).
GAIN_MAX = 1e6
#: ``learned``'s actions on the device's learned-state files.
LEARNED_ACTIONS = ("save", "load", "list", "clear")
#: Every state of the supervisor (``edge.runtime.supervisor.State``), for ``states``.
STATES = ("VENTED", "ARMED", "RUNNING", "FAULT")
#: Argument kinds: a boolean, a finite number in [lo, hi], one string of ``choices``,
#: a map of maps (``set_config``'s sections; their keys are checked by the edge's schema),
#: a name (letters, digits, '-' and '_': a channel's; the edge checks that it has it).
KINDS = ("bool", "number", "choice", "sections", "name")


@dataclass(frozen=True)
class Arg:
    """One argument of a command.

    ``default`` is the value an absent optional argument means; with ``fill`` the decoder
    writes it into the decoded arguments (so the handler always sees it).
    """

    name: str
    kind: str                          #: one of ``KINDS``
    required: bool = False
    default: object = None
    fill: bool = False
    lo: float = 0.0                    #: number: inclusive range, in ``unit``
    hi: float = 0.0
    unit: str = ""
    choices: tuple[str, ...] = ()      #: choice: the accepted strings

    def __post_init__(self) -> None:
        assert self.kind in KINDS, self.kind
        assert not (self.required and self.fill), self.name
        assert self.kind != "choice" or self.choices, self.name


@dataclass(frozen=True)
class Command:
    """One command: its schema, where it is allowed, and who serves it."""

    name: str
    args: tuple[Arg, ...]
    states: tuple[str, ...]            #: allowed states (a subset of ``STATES``)
    builds: bool                       #: builds a controller off the loop's thread
    served_while_building: bool        #: False: refused while a controller is built
    handler: str                       #: ``Commands``'s method serving it: ``(args) -> ...``
    effect: str                        #: docs/protocol.md's "effect" (markdown)
    result: str                        #: docs/protocol.md's "result" (markdown)
    states_note: str = ""              #: conditions finer than ``states`` (markdown)
    triggers: tuple[str, ...] = ()     #: ROS 2 std_srvs/Trigger services calling it

    def __post_init__(self) -> None:
        assert set(self.states) <= set(STATES), self.states
        assert not self.builds or not self.served_while_building, self.name
        # A Trigger request carries no arguments.
        assert not self.triggers or not any(a.required for a in self.args), self.name


_GAIN = dict(kind="number", lo=0.0, hi=GAIN_MAX)
_KP = Arg("kp", unit="kPa/deg", **_GAIN)
_KD = Arg("kd", unit="kPa·s/deg", **_GAIN)
_ANY = STATES
#: The channel a command is for (edge/runtime/channels.py); absent: every channel.
_CHANNEL = Arg("channel", "name")

TABLE = (
    Command("status", (), _ANY, False, True, "_status", "none", "status map (§6)"),
    Command(
        "arm", (Arg("fresh", "bool", default=False),), ("VENTED",), True, False, "_arm",
        "new controller, reference buffer and `end` cleared, `ref_index = 0`; unless "
        "`fresh` (or `learning.warm_start` is false) it continues what was learned: the "
        "state of the last run of the same controller configuration in this process (one "
        "that ended by `stop`, `disarm`, the end of its reference or a fault of "
        "`KEEP_ON_FAULT`), else, with a state directory, the learned state saved for that "
        "configuration (warm start); else, and with `fresh`, the weights start from zero",
        "status plus `learned`: what happened (`continues from the last run in this "
        "process ...`, `warm start from FILE ...`, `no learned state ...`, `fresh start "
        "asked: fresh controller`, or `learned state refused: FILE: REASON; fresh "
        "controller`)", triggers=("arm",)),
    Command(
        "start", (), ("ARMED",), False, True, "_start",
        "outputs driven from the next cycle; underrun counter reset; resumes at the "
        "current `ref_index` (after a `stop` the run continues where it stopped, weights "
        "kept)", "status", triggers=("start",)),
    Command("stop", (), ("RUNNING",), False, True, "_stop",
            "→ ARMED, outputs vented, `ref_index` and buffer kept", "status",
            triggers=("stop",)),
    Command("disarm", (), ("ARMED", "RUNNING"), False, True, "_disarm",
            "→ VENTED, outputs vented", "status", triggers=("disarm", "vent")),
    Command("reset", (), ("FAULT",), False, True, "_reset",
            "→ VENTED, fault cleared (the only way out of a fault)", "status",
            triggers=("reset",)),
    Command("set_method",
            (Arg("method", "choice", required=True, choices=M.NAMES), _KP, _KD, _CHANNEL),
            _ANY, True, False, "_set_method",
            "a new controller of that method (learning starts from zero weights); while "
            "RUNNING it continues from the command being applied; on the `channel` named, "
            "else on every channel", "status"),
    Command("set_gains", (_KP, _KD, _CHANNEL), _ANY, False, False, "_set_gains",
            "PD gains changed in place (bumpless); on the `channel` named, else on every "
            "channel", "status"),
    Command("get_config", (_CHANNEL,), _ANY, False, True, "_get_config", "none",
            "`{\"config\": {...}}` the whole edge configuration (sections as maps; "
            "non-finite floats as strings such as `\"inf\"`); with `channel`, that "
            "channel's configuration as it runs"),
    Command(
        "set_config", (Arg("changes", "sections", required=True), _CHANNEL),
        ("VENTED", "ARMED", "FAULT"), True, False, "_set_config",
        "validated against the configuration schema (types, ranges, cross-checks); a "
        "changed `controller` section builds a new controller (learning restarts), a "
        "changed `supervisor` section a new supervisor (state and fault carried over), "
        "and every key takes effect in the loop, `safe_pressure_kpa` on the outputs "
        "included; `controller.lookahead` is refused (it sizes the loop's buffers); on "
        "an edge of several channels, on the `channel` named, else on every channel "
        "(each its own configuration; all or none)",
        "`{\"config\": {...}}`; several channels: `{\"channels\": {NAME: {...}}}`",
        states_note="`controller`: not RUNNING; `supervisor` (the safety values): VENTED "
                    "only"),
    Command(
        "bench", (Arg("quick", "bool", default=True, fill=True),), _ANY, False, True,
        "_start_bench",
        "runs `prc-edge bench cost [--quick]` in a child process while the loop keeps "
        "running; only one at a time",
        "the JSON report of `prc-edge bench cost` plus `wall_s`; **the reply comes only "
        "when the child ends** (tens of seconds: use a long timeout)"),
    Command(
        "learned", (Arg("action", "choice", required=True, choices=LEARNED_ACTIONS),
                    _CHANNEL),
        _ANY, False, True, "_learned",
        "the device's learned-state files (`docs/learned_state.md`): `save` writes the "
        "current controller's state now (off the loop's thread); `load` loads this "
        "configuration's file into the armed controller (refused, naming the file and the "
        "reason, for a mismatch, a corrupt file or another format version); `clear` "
        "removes every file of the device and forgets the learning kept in memory from "
        "the last run (so the next `arm` starts fresh); without a state directory `clear` "
        "only forgets, and the others are refused, saying how to configure one; on an "
        "edge of several channels each channel has its own files (`<device>-<channel>`): "
        "`save` and `load` need the `channel`, `list` and `clear` act on the one named or "
        "on every channel (`list`: `{\"directory\", \"channels\": {NAME: list}}`)",
        "`save`: `{\"saved\": PATH, \"reason\"}` (reply when written); `list`: "
        "`{\"directory\", \"current\": FILE, \"states\": [{\"file\", \"bytes\", "
        "\"config_hash\", \"method\", \"steps\", \"saved_unix_s\", \"reason\"} or "
        "{\"file\", \"bytes\", \"refused\"}]}`; `load`: status plus `learned`; `clear`: "
        "`{\"removed\": [FILE, ...]}`",
        states_note="`save`, `list`: any; `load`: ARMED; `clear`: not RUNNING"),
)
BY_NAME = {c.name: c for c in TABLE}
NAMES = tuple(c.name for c in TABLE)
#: ROS 2 Trigger service name -> the command it sends (no arguments).
TRIGGERS = {srv: c.name for c in TABLE for srv in c.triggers}

assert len(BY_NAME) == len(TABLE)
assert len(TRIGGERS) == sum(len(c.triggers) for c in TABLE)


# ---- docs/protocol.md's command table -------------------------------------------------------
DOC_BEGIN = ("<!-- commands: begin (generated by `prc-host docs protocol` from "
             "shared/commands.py) -->")
DOC_END = "<!-- commands: end -->"


def _num(x: float) -> str:
    """``1e6``, not ``1e+06``."""
    return f"{x:g}".replace("e+0", "e").replace("e+", "e")


def _arg_doc(a: Arg) -> str:
    if a.kind == "bool":
        what = "bool"
    elif a.kind == "number":
        what = f"number, finite, `{_num(a.lo)} ≤ x ≤ {_num(a.hi)}` {a.unit}".rstrip()
    elif a.kind == "choice":
        what = "str: " + ", ".join(f"`{c}`" for c in a.choices)
    elif a.kind == "name":
        what = "str: a channel's name (`status` `channels`)"
    else:
        what = "map of section maps: `{\"controller\": {...}, \"supervisor\": {...}}`"
    need = "required" if a.required else "optional"
    default = "" if a.default is None else f", default {str(a.default).lower()}"
    return f"`{a.name}` ({what}; {need}{default})"


def _states_doc(c: Command) -> str:
    if c.states_note:
        return c.states_note
    return "any" if c.states == STATES else ", ".join(c.states)


def markdown_table() -> str:
    """docs/protocol.md's command table (§5.1), between ``DOC_BEGIN`` and ``DOC_END``."""
    lines = [DOC_BEGIN,
             "| `cmd` | `args` | allowed in | builds a controller | effect | `result` |"
             " ROS 2 Trigger |",
             "|---|---|---|---|---|---|---|"]
    for c in TABLE:
        args = "; ".join(_arg_doc(a) for a in c.args) or "—"
        build = "yes" if c.builds else ("no; refused while one is built"
                                        if not c.served_while_building else "no")
        triggers = ", ".join(f"`{t}`" for t in c.triggers) or "—"
        lines.append(f"| `{c.name}` | {args} | {_states_doc(c)} | {build} | {c.effect} | "
                     f"{c.result} | {triggers} |")
    lines.append(DOC_END)
    return "\n".join(lines)


def with_table(document: str) -> str:
    """``document`` with its generated block replaced by ``markdown_table()``;
    ``ValueError`` when it has no such block."""
    head, begin, rest = document.partition(DOC_BEGIN)
    _, end, tail = rest.partition(DOC_END)
    if not begin or not end:
        raise ValueError(f"no block {DOC_BEGIN!r} ... {DOC_END!r} to write the command "
                         f"table into")
    return head + markdown_table() + tail
