"""``prc-edge bench cost``: formulas, the timed loop, and the CLI (no timed assertions)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from prc_control.edge.bench import cost
from prc_control.edge.control.controller import Controller, allocate, allocate_arena
from prc_control.edge.control.ftf_state import state_shape as ftf_state_shape
from prc_control.edge.control.kernel import N_CFG, N_CNT, N_FST
from prc_control.edge.control.rls import padded_size
from prc_control.host.report import results

KEYS = {"method": str, "n": int, "delta": int, "median_ns": float, "p99_ns": float,
        "flops": int, "state_bytes": int, "numpy_median_ns": float}


@pytest.mark.parametrize("method,n", cost.cases((7, 60)))
def test_flops_and_state_bytes_follow_the_array_sizes(method, n):
    config = cost.case_config(method, n)
    ftf = config.readout == "ftf"
    method = config.method  # the feature map of the pair
    a = allocate(config)
    r, delta = config.state_size, config.lookahead
    d, dp = r + delta, padded_size(r + delta)  # regressor; RLS arrays padded to dp
    assert dp % 4 == 0 and d <= dp < d + 4
    p_shape = ftf_state_shape(dp) if ftf else (dp, dp)
    assert a["P"].shape == p_shape and a["w"].size == dp
    assert a["w_r_t"].size == (n * n if method in ("esn", "esn2") else 0)
    expected_flops = 9  # analytic: on the regressor, the padding's zeros not counted
    channels = 2 if method == "prc" else 1
    if method != "pd":
        expected_flops += 2 * d + (12 * channels * d + 4 * d + (30 if channels == 2 else 12)
                                   if ftf else 5 * d * d + 8 * d + 5)
    reservoirs = {"esn": 1, "esn2": 2}.get(method, 0)
    expected_flops += reservoirs * (2 * a["w_r_t"].size + 5 * a["w_in"].size + 1)
    expected_flops += 5 if method == "prc" else 0
    assert cost.step_flops(config) == expected_flops
    # cfg, fst, w, P, hp, work, xh, x2, yh, uh, then w_r_t, w_in, pre; cnt is int64.
    doubles = (N_CFG + N_FST + dp + p_shape[0] * p_shape[1] + (dp + 1) + 3 * dp
               + (delta + 1) * r
               + (r if method == "esn2" else 0) + delta + (delta + 1)
               + (n * n + 2 * n if method in ("esn", "esn2") else 0))
    assert cost.state_bytes(a) == 8 * doubles + 8 * N_CNT


@pytest.mark.parametrize("method,n", [("prc", 5), ("esn", 40), ("esn2", 40), ("pd", 0),
                                      ("prc-ftf", 5), ("linear-ftf", 0)])
def test_the_timed_loop_takes_the_steps_controller_step_takes(method, n):
    config = cost.case_config(method, n)
    arena, ints, a = allocate_arena(config)
    ref, noise = cost._loop_inputs()
    plant = np.array([0.0, 0.0, 0.0, 100.0])
    steps = 400
    t_ns = np.zeros(steps, np.int64)
    cost.timed_steps(arena, ints, ref, noise, plant, 0, t_ns)
    assert np.all(t_ns > 0)

    ctrl = Controller(config)
    plant2 = np.array([0.0, 0.0, 0.0, 100.0])
    for k in range(steps):
        u = ctrl.step(ref[k:k + 51], plant2[1] + 0.2 * noise[k], plant2[3] + 0.3 * noise[k + 1])
        cost.plant_advance(plant2, u, ctrl.reservoir_command_kpa)
    np.testing.assert_array_equal(plant, plant2)
    np.testing.assert_array_equal(a["w"][:ctrl.regressor_size], ctrl.weights)
    assert a["cnt"][0] == (0 if method == "pd" else steps - 50)


def test_clock_overhead_is_measured():
    out = np.zeros(1000, np.int64)
    cost.clock_overhead_ns(out)
    assert np.all(out >= 0) and np.median(out) < 100_000


def test_ratios_pair_every_esn_size_with_prc_and_esn2():
    rows = [{"method": "prc", "n": 5, "median_ns": 2.0},
            {"method": "esn", "n": 50, "median_ns": 8.0},
            {"method": "esn2", "n": 50, "median_ns": 12.0}]
    assert cost.ratios(rows) == [{"n": 50, "esn_over_prc": 4.0, "esn2_over_esn": 1.5}]


def test_quick_cli_writes_the_documented_json_and_the_figure(cli, tmp_path):
    proc = cli("prc-edge", "bench", "cost", "--quick", "--sizes", "20,1000",
               "--json", str(tmp_path / "c.json"), "--out", str(tmp_path / "fig"))
    doc = json.loads((tmp_path / "c.json").read_text())
    rows = doc["results"]
    assert [(r["method"], r["n"]) for r in rows] == [
        ("pd", 0), ("linear", 0), ("linear-ftf", 0), ("prc", 5), ("prc-ftf", 5), ("esn", 20),
        ("esn", 1000), ("esn2", 20), ("esn2", 1000)]
    assert [(q["delta"], q["rls_flops"] > q["ftf_flops"]) for q in doc["delta_scaling"]] == [
        (25, True), (50, True), (100, True), (200, True)]
    assert all(q["rls_median_ns"] > 0 and q["ftf_median_ns"] > 0
               for q in doc["delta_scaling"])
    for r in rows:
        for key, typ in KEYS.items():
            assert isinstance(r[key], typ), (key, r[key])
        assert r["delta"] == 50
        assert 0 < r["median_ns"] <= r["p99_ns"] <= r["max_ns"]
        assert r["numpy_median_ns"] > 0 and r["state_bytes"] > 0 and r["flops"] > 0
        assert r["updates"] == (0 if r["method"] == "pd" else r["steps"])
        assert r["steps"] == (200 if r["n"] == 1000 else 2000)
    assert [q["n"] for q in doc["ratios"]] == [20, 1000]
    assert doc["timer_ns"] > 0 and doc["quick"] is True
    assert (tmp_path / "fig" / "cost.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "esn/prc" in proc.stdout and "clock_gettime" in proc.stdout
    assert "prc-ftf ns" in proc.stdout
    assert "numpy" in proc.stdout and "% of 5 ms" in proc.stdout
    # docs/results.md's cost section renders the lookahead table from the same JSON.
    folder = tmp_path / "results"
    folder.mkdir()
    (folder / "cost.json").write_text((tmp_path / "c.json").read_text())
    page = results.render(folder)
    for q in doc["delta_scaling"]:
        assert (f"| {q['delta']} | {q['rls_median_ns']:.0f} |" in page
                and f"| {q['ftf_median_ns']:.0f} |" in page), q


def test_bad_sizes_are_rejected_with_the_value(cli):
    proc = cli("prc-edge", "bench", "cost", "--quick", "--sizes", "50,x", check=False)
    assert proc.returncode != 0 and "--sizes '50,x'" in proc.stderr


# Long (compiles two versions of the kernels from a cold cache: run by `make soak`).
@pytest.mark.soak
def test_ab_script_times_two_versions_side_by_side():
    # scripts/ab_step.py: HEAD's edge and the working tree's, imported together, alternating.
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, str(root / "scripts" / "ab_step.py"), "HEAD", ".",
                           "--cases", "pd:0", "--rounds", "2", "--steps", "200"],
                          capture_output=True, text=True, cwd=root, timeout=600)
    assert proc.returncode == 0, proc.stderr
    header, row = proc.stdout.strip().splitlines()[-2:]
    assert header.split()[1:] == ["HEAD", "."]
    cells = row.split()
    assert cells[0] == "pd0" and float(cells[1]) > 0 and float(cells[4]) > 0
    assert cells[3] == "(1.000x)"  # the first version is the reference of the ratios
