"""tests/edges.py's running_edge: the edge always stops, and a failure shows its stderr."""

from __future__ import annotations

import time

import pytest

from prc_control.host.net.client import EdgeClient, open_session
from prc_control.shared.endpoints import free_port
from tests.edges import running_edge
from tests.test_network import EDGE_CONFIG


def test_a_failing_block_carries_the_edges_stderr_and_the_edge_is_gone(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[loop]\nrate_hz = 5000.0\n")
    with pytest.raises(AssertionError) as exc:
        with running_edge(cfg) as edge:
            end = time.monotonic() + 60
            while edge.poll() is None and time.monotonic() < end:
                time.sleep(0.05)
            raise AssertionError("the test's own failure")
    notes = "\n".join(getattr(exc.value, "__notes__", []))
    assert "prc-edge exit 2" in notes
    assert "loop.rate_hz: 5000.0 is out of range" in notes
    assert edge.returncode == 2


def test_a_running_edge_is_stopped_by_sigint_when_the_block_ends(tmp_path):
    port = free_port()
    cfg = tmp_path / "edge.toml"
    cfg.write_text(EDGE_CONFIG.format(name="e1", port=port, time_scale=10.0, timeout=0.5))
    with running_edge(cfg) as edge:
        assert edge.wait_ready(60), edge.stderr_tail()  # a session opened before READY
        assert "ready in " in edge.stderr_text()          # waits for zenoh's retry
        session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        try:
            assert EdgeClient(session, "e1").wait_alive(60), edge.stderr_tail()
        finally:
            session.close()
        assert edge.poll() is None
    assert edge.returncode == 0 and not edge.killed
    assert "outputs vented" in edge.stderr_text()


def test_waiting_for_ready_ends_when_an_edge_that_will_never_be_ready_exits(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[loop]\nrate_hz = 5000.0\n")
    with running_edge(cfg) as edge:
        assert edge.wait_ready(600) is False  # its exit ends the wait, not the 600 s
        assert edge.poll() == 2
