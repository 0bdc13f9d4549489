"""Every protocol command from the shell against a real edge: one line per device, the
edge's own text and a hint on refusal, exit 1 when refused."""

from __future__ import annotations

import json
import time

import pytest

from tests.conftest import run_cli
from tests.test_network import _running_edge


@pytest.fixture(scope="module")
def edge(tmp_path_factory):
    with _running_edge(tmp_path_factory.mktemp("operate")) as running:
        yield running


def host(port: int, *args: str):
    return run_cli("prc-host", *args, "--connect", f"tcp/127.0.0.1:{port}", check=False)


def test_the_state_machine_from_the_shell_with_refusals_and_hints(edge):
    client, _, port, _ = edge
    st = host(port, "status", "t1")
    assert st.returncode == 0 and st.stdout.startswith("t1: VENTED, prc")
    refused = host(port, "start", "t1")
    assert refused.returncode == 1 and refused.stdout == ""
    assert "t1: start refused: start: needs state ARMED, state is VENTED" in refused.stderr
    assert "`prc-host arm t1`" in refused.stderr
    assert host(port, "arm", "t1").stdout.startswith("t1: ARMED")
    again = host(port, "arm", "t1")
    assert again.returncode == 1 and "`prc-host disarm t1` first" in again.stderr
    assert host(port, "disarm", "--all").stdout.startswith("t1: VENTED")
    no_fault = host(port, "reset", "t1")
    assert no_fault.returncode == 1 and "no fault latched" in no_fault.stderr
    assert client.command("status")["state"] == "VENTED"


def test_gains_method_and_configuration_from_the_shell(edge):
    client, _, port, _ = edge
    assert "kp=0.02 kd=0.0003" in host(port, "gains", "t1", "--kp", "0.02",
                                       "--kd", "0.0003").stdout
    assert host(port, "method", "linear", "t1").stdout.startswith("t1: VENTED, linear")
    got = host(port, "config", "get", "t1")
    assert json.loads(got.stdout)["t1"]["controller"]["method"] == "linear"
    done = host(port, "config", "set", "t1", "--key", "controller.kp=0.03",
                "--key", "supervisor.angle_max_deg=80")
    assert done.returncode == 0, done.stderr
    cfg = json.loads(done.stdout)["t1"]
    assert cfg["controller"]["kp"] == 0.03 and cfg["supervisor"]["angle_max_deg"] == 80.0
    bad = host(port, "config", "set", "t1", "--key", "controller.kp=-1")
    assert bad.returncode == 1 and "controller.kp: -1.0 is out of range" in bad.stderr
    malformed = host(port, "config", "set", "t1", "--key", "kp=1")
    assert malformed.returncode != 0 and "expected section.key=value" in malformed.stderr
    host(port, "config", "set", "t1", "--key", "controller.kp=0.01",
         "--key", "supervisor.angle_max_deg=90", "--key", "controller.method=prc")
    assert client.command("status")["method"] == "prc"


def test_a_fault_says_how_to_clear_it(edge):
    client, _, port, _ = edge
    client.command("arm")
    client.command("start")  # no reference: an underrun fault within the timeout
    end = time.monotonic() + 20
    while client.command("status")["state"] != "FAULT" and time.monotonic() < end:
        time.sleep(0.05)
    refused = host(port, "arm", "t1")
    assert refused.returncode == 1
    assert "state is FAULT (REFERENCE_UNDERRUN at cycle" in refused.stderr
    assert "clear it with `prc-host reset t1`" in refused.stderr
    assert host(port, "reset", "t1").stdout.startswith("t1: VENTED")


def test_a_device_must_be_named(edge):
    _, _, port, _ = edge
    proc = host(port, "status")
    assert proc.returncode != 0 and "name a DEVICE or give --all" in proc.stderr
