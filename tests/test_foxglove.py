"""The live view: a client speaking foxglove.websocket.v1 against ``prc-host foxglove`` and a
real edge process, over loopback.

The client gets the channel and service advertisements, subscribes to the telemetry
channel and receives live rows, arms and starts the device through services, changes a
gain through a parameter, and a service call stops it; a view stopped with SIGTERM stops
a device it started.
"""

from __future__ import annotations

import contextlib
import json
import select
import signal
import struct
import subprocess
import time

import numpy as np
import pytest

from prc_control.shared.endpoints import free_port
from tests.conftest import BIN, ROOT
from tests.edges import running_edge
from tests.test_network import EDGE_CONFIG

websockets = pytest.importorskip("websockets")
# The Foxglove SDK 0.30 negotiates the protocol under its new name, foxglove.sdk.v1 (the
# messages of foxglove.websocket.v1); a client offers both, as the Foxglove app does.
SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


@contextlib.contextmanager
def _edge(tmp_path, name: str):
    """A simulated edge at real time (200 rows/s: what a real device sends)."""
    from prc_control.host.net.client import EdgeClient, open_session

    port = free_port()
    cfg = tmp_path / "edge.toml"
    cfg.write_text(EDGE_CONFIG.format(name=name, port=port, time_scale=1.0, timeout=0.5))
    with running_edge(cfg) as edge:
        edge.wait_ready(60)  # a session opened before READY waits for zenoh's retry
        session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        try:
            client = EdgeClient(session, name)
            assert client.wait_alive(60), "edge did not come up"
            yield client, port
        finally:
            session.close()


def wait_buffered(client, last_index: int, timeout_s: float = 10.0) -> None:
    """Poll the edge's status until its reference buffer holds index ``last_index``
    (bounded): the samples sent have arrived."""
    end = time.monotonic() + timeout_s
    while client.command("status")["buffer_highest"] < last_index and time.monotonic() < end:
        time.sleep(0.02)


def _start_view(edge_port: int, ws_port: int) -> subprocess.Popen:
    proc = subprocess.Popen([str(BIN / "prc-host"), "foxglove", "--port", str(ws_port),
                             "--connect", f"tcp/127.0.0.1:{edge_port}"], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ready, _, _ = select.select([proc.stderr], [], [], 60)
    line = proc.stderr.readline() if ready else ""
    assert line.startswith(f"foxglove: ws://127.0.0.1:{ws_port}"), line
    return proc


class Client:
    """A minimal foxglove.websocket.v1 client: JSON ops, binary data and service calls."""

    def __init__(self, port: int) -> None:
        from websockets.sync.client import connect

        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS).__enter__()
        assert self.ws.subprotocol in SUBPROTOCOLS
        self.channels: dict[str, dict] = {}
        self.services: dict[str, dict] = {}
        self.params: dict[str, float] = {}
        self.data: list[tuple[int, dict]] = []
        self.replies: dict[int, dict] = {}

    def pump(self, until, timeout_s: float = 20.0) -> None:
        end = time.monotonic() + timeout_s
        while not until():
            assert time.monotonic() < end, "timed out waiting on the server"
            try:
                raw = self.ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            self._take(raw)

    def _take(self, raw) -> None:
        if isinstance(raw, str):
            msg = json.loads(raw)
            if msg["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in msg["channels"]})
            elif msg["op"] == "advertiseServices":
                self.services.update({s["name"]: s for s in msg["services"]})
            elif msg["op"] == "parameterValues":
                self.params.update({p["name"]: p["value"] for p in msg["parameters"]})
            elif msg["op"] == "serviceCallFailure":
                self.replies[msg["callId"]] = {"failure": msg["message"]}
            return
        if raw[0] == 0x01:  # message data: subscription id, log time, payload
            sub_id, log_ns = struct.unpack_from("<IQ", raw, 1)
            self.data.append((sub_id, json.loads(raw[13:])))
        elif raw[0] == 0x03:  # service call response: service, call, encoding, payload
            _sid, call_id, n = struct.unpack_from("<III", raw, 1)
            self.replies[call_id] = json.loads(raw[13 + n:])

    def call(self, name: str, call_id: int) -> dict:
        sid = self.services[name]["id"]
        enc = b"json"
        self.ws.send(b"\x02" + struct.pack("<III", sid, call_id, len(enc)) + enc + b"{}")
        self.pump(lambda: call_id in self.replies)
        return self.replies[call_id]


def test_live_telemetry_services_and_parameters_over_the_foxglove_protocol(tmp_path):
    ws_port = free_port()
    with _edge(tmp_path, "fx1") as (client, port):
        view = _start_view(port, ws_port)
        try:
            fx = Client(ws_port)
            fx.pump(lambda: "/fx1/telemetry" in fx.channels and "/fx1/stop" in fx.services)
            tel = fx.channels["/fx1/telemetry"]
            assert tel["encoding"] == "json" and tel["schemaName"] == "prc.Telemetry"
            assert "angle_deg" in json.loads(tel["schema"])["properties"]
            assert {f"/fx1/{op}" for op in ("arm", "start", "stop", "disarm", "reset",
                                            "vent")} <= set(fx.services)
            fx.ws.send(json.dumps({"op": "subscribe",
                                   "subscriptions": [{"id": 7, "channelId": tel["id"]}]}))
            fx.pump(lambda: len(fx.data) >= 20)  # live rows while VENTED
            cycles = [m["cycle"] for sid, m in fx.data if sid == 7]
            assert cycles == list(range(int(cycles[0]), int(cycles[0]) + len(cycles)))

            assert fx.call("/fx1/arm", 1) == {"ok": True, "device": "fx1", "state": "ARMED",
                                              "error": ""}
            client.send_reference(0, np.full(4000, 30.0), end=4000)
            wait_buffered(client, 3999)
            assert fx.call("/fx1/start", 2)["state"] == "RUNNING"
            fx.data.clear()
            fx.pump(lambda: any(m["state_name"] == "RUNNING" for _s, m in fx.data))
            fx.ws.send(json.dumps({"op": "setParameters", "id": "g",
                                   "parameters": [{"name": "/fx1/kp", "value": 0.25}]}))
            fx.pump(lambda: fx.params.get("/fx1/kp") == 0.25)
            assert client.command("status")["kp"] == 0.25

            reply = fx.call("/fx1/stop", 3)  # the service call stops the device
            assert reply["ok"] and reply["state"] == "ARMED"
            assert client.command("status")["state"] == "ARMED"
            refused = fx.call("/fx1/reset", 4)
            assert not refused["ok"] and "no fault latched" in refused["error"]

            at = client.command("status")["ref_index"]  # samples for a run that lasts
            client.send_reference(at, np.full(4000, 30.0), end=at + 4000)
            wait_buffered(client, at + 3999)
            assert fx.call("/fx1/start", 5)["state"] == "RUNNING"
            fx.ws.close()
        finally:
            view.send_signal(signal.SIGTERM)
            _, err = view.communicate(timeout=30)
        assert view.returncode == 0, err
        assert "fx1 stopped (ARMED, outputs vented)" in err  # it stops what it started
        assert client.command("status")["state"] == "ARMED"
