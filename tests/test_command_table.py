"""The one command table (shared/commands.py): the decoder, the dispatcher, the ROS 2
Trigger services and docs/protocol.md all follow it."""

from __future__ import annotations

import inspect
import subprocess
import sys
from pathlib import Path

import msgpack
import pytest

from prc_control.edge.runtime import ros2
from prc_control.edge.runtime.commands import Commands
from prc_control.shared import commands as CT
from prc_control.shared import protocol as P

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL_MD = ROOT / "docs" / "protocol.md"


def command(name: str, **args) -> bytes:
    return msgpack.packb({"v": 1, "cmd": name, "args": args}, use_bin_type=True)


def test_docs_protocol_command_table_is_the_table():
    text = PROTOCOL_MD.read_text(encoding="utf-8")
    assert CT.markdown_table() in text, "docs/protocol.md: run `prc-host docs protocol`"
    assert CT.with_table(text) == text
    for c in CT.TABLE:
        assert f"| `{c.name}` |" in text


def test_docs_command_rewrites_a_stale_table_and_check_fails_on_it(tmp_path):
    stale = PROTOCOL_MD.read_text(encoding="utf-8").replace("| `set_gains` |", "| `set_gain` |")
    path = tmp_path / "protocol.md"
    path.write_text(stale, encoding="utf-8")
    cli = [sys.executable, "-m", "prc_control.host.cli", "docs", "protocol", "--file", str(path)]
    check = subprocess.run([*cli, "--check"], capture_output=True, text=True, timeout=120)
    assert check.returncode == 1 and "differs" in check.stdout
    subprocess.run(cli, check=True, capture_output=True, timeout=120)
    assert path.read_text(encoding="utf-8") == PROTOCOL_MD.read_text(encoding="utf-8")


def test_a_document_without_the_markers_is_refused():
    with pytest.raises(ValueError, match="no block"):
        CT.with_table("# protocol\n")


def test_decoder_knows_exactly_the_table():
    assert P.COMMANDS == CT.NAMES
    with pytest.raises(P.ProtocolError, match="choose from " + ", ".join(CT.NAMES)):
        P.decode_command(command("fly"))


@pytest.mark.parametrize("row", CT.TABLE, ids=lambda c: c.name)
def test_each_row_schema_is_what_the_decoder_enforces(row):
    required = {a.name for a in row.args if a.required}
    for arg in row.args:
        if arg.required:  # leaving it out is refused, naming it
            others = {a.name: _valid(a) for a in row.args if a.required and a is not arg}
            with pytest.raises(P.ProtocolError, match=f"missing {arg.name}") as exc:
                P.decode_command(command(row.name, **others))
            assert exc.value.cause == "missing_field"
        bad_type = 1.5 if arg.kind in ("bool", "choice", "sections", "name") else "1"
        valid_rest = {a.name: _valid(a) for a in row.args if a.name in required}
        with pytest.raises(P.ProtocolError, match=f"command {row.name}.{arg.name}") as exc:
            P.decode_command(command(row.name, **{**valid_rest, arg.name: bad_type}))
        assert exc.value.cause == "type"
        if arg.kind == "number":
            for outside in (arg.lo - 1.0, arg.hi * 2.0 + 1.0):
                with pytest.raises(P.ProtocolError) as exc:
                    P.decode_command(command(row.name, **{**valid_rest, arg.name: outside}))
                assert exc.value.cause == "range" and arg.unit
        if arg.kind == "name":
            for bad in ("a b", "", "x" * 65, "f/1"):
                with pytest.raises(P.ProtocolError, match="letters, digits") as exc:
                    P.decode_command(command(row.name, **{**valid_rest, arg.name: bad}))
                assert exc.value.cause == "range"
        if arg.kind == "choice":
            with pytest.raises(P.ProtocolError, match=", ".join(arg.choices)) as exc:
                P.decode_command(command(row.name, **{**valid_rest, arg.name: "no-such"}))
            assert exc.value.cause == "range"
    with pytest.raises(P.ProtocolError) as exc:
        P.decode_command(command(row.name, **{a.name: _valid(a) for a in row.args},
                                 undeclared=1))
    assert exc.value.cause == "unknown_field"
    name, args = P.decode_command(command(row.name, **{a.name: _valid(a) for a in row.args}))
    assert name == row.name and set(args) == {a.name for a in row.args}


def _valid(arg: CT.Arg):
    if arg.kind == "choice":
        return arg.choices[-1]
    return {"bool": not arg.default, "number": arg.hi, "sections": {"controller": {}},
            "name": "finger1"}[arg.kind]


def test_every_row_has_its_handler_taking_the_decoded_args():
    for row in CT.TABLE:
        handler = getattr(Commands, row.handler, None)
        assert callable(handler), f"{row.name}: Commands.{row.handler} is missing"
        assert list(inspect.signature(handler).parameters) == ["self", "args"], row.name


def test_ros2_trigger_services_are_the_tables_and_send_argument_free_commands():
    assert ros2.SERVICES == tuple(CT.TRIGGERS)
    assert set(ros2.SERVICES) >= {"arm", "start", "stop", "disarm", "reset", "vent"}
    for service, cmd in ros2.COMMAND_OF.items():
        assert P.decode_command(P.encode_command(cmd))[0] == cmd, service
    assert ros2.COMMAND_OF["vent"] == "disarm"


def test_commands_that_build_wait_for_no_other_build_and_stop_is_always_served():
    building = {c.name for c in CT.TABLE if c.builds}
    held = {c.name for c in CT.TABLE if not c.served_while_building}
    assert building == {"arm", "set_method", "set_config"}
    assert held == building | {"set_gains"}
    assert {"stop", "disarm", "reset", "status"} <= set(CT.NAMES) - held


def _in_state(state: str):
    """A real loop on simulated hardware (tests/test_commands.py's), driven to ``state``."""
    from tests.test_commands import command, cycles, make

    app, commands = make()
    cycles(app, 5)
    if state in ("ARMED", "RUNNING"):
        command(commands, "arm")
    if state == "RUNNING":
        command(commands, "start")
        cycles(app, 5)
    assert app.loop.sup.state.name == state
    return app, commands


# The state changes whose row gives its states exactly (no finer note).
STATE_CHANGES = [c for c in CT.TABLE if not c.states_note and c.states != CT.STATES]


@pytest.mark.parametrize("state", ["VENTED", "ARMED", "RUNNING"])
def test_the_states_of_each_row_are_where_the_edge_serves_it(state):
    from prc_control.edge.runtime.commands import CommandError
    from tests.test_commands import finish

    assert {c.name for c in STATE_CHANGES} == {"arm", "start", "stop", "disarm", "reset"}
    for row in STATE_CHANGES:
        _app, commands = _in_state(state)
        try:
            finish(commands, commands.run(row.name, {}))
        except CommandError as exc:
            assert state not in row.states, f"{row.name} refused in {state}: {exc}"
            assert str(exc).startswith(row.name) and state in str(exc), str(exc)
        else:
            assert state in row.states, f"{row.name} served in {state}, the table says " \
                                        f"{row.states}"
        finally:
            commands.close()
