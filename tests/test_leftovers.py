"""Commands that make a temporary folder for an edge of their own remove it when done."""

from __future__ import annotations

from tests.conftest import run_cli


def test_bench_latency_leaves_no_temporary_folder(tmp_path):
    proc = run_cli("prc-host", "bench", "latency", "--seconds", "1",
                   env={"TMPDIR": str(tmp_path)})
    assert "reference_to_effect_ms.p50" in proc.stdout  # a table, not JSON
    assert not list(tmp_path.glob("prc-lat-*"))


def test_the_demo_leaves_no_temporary_folder(tmp_path):
    out = tmp_path / "out"
    proc = run_cli("prc-host", "demo", "--references", "sine_0.5hz", "--methods", "prc",
                   "--duration", "11", "--out", str(out), env={"TMPDIR": str(tmp_path)})
    assert "the simulated actuator is not the paper's" in proc.stdout
    assert (out / "experiment.json").exists()
    assert not list(tmp_path.glob("prc-demo-*"))


def test_the_demo_of_two_channels_reports_each_channels_rmse(tmp_path):
    import json

    out = tmp_path / "out"
    proc = run_cli("prc-host", "demo", "--channels", "2", "--references", "sine_0.5hz",
                   "--methods", "prc", "--duration", "11", "--out", str(out),
                   env={"TMPDIR": str(tmp_path)})
    assert "mean over 2 channels" in proc.stdout
    table = proc.stdout.split("per channel:")[1].splitlines()
    assert table[1].split() == ["reference", "method", "ch1", "ch2"], table
    rmse = [float(v) for v in table[2].split()[2:]]
    assert len(rmse) == 2 and all(0.0 < v < 20.0 for v in rmse), table
    assert rmse[0] != rmse[1]  # two plants, seeded apart
    assert json.loads((out / "experiment.json").read_text())
    assert (out / "ch1").is_dir() and (out / "ch2").is_dir()
    assert not list(tmp_path.glob("prc-demo-*"))


def test_the_demo_refuses_a_channel_count_naming_it():
    proc = run_cli("prc-host", "demo", "--channels", "65", check=False)
    assert proc.returncode == 2
    assert "--channels: 65: an edge has 1 to 64 channels" in proc.stderr
