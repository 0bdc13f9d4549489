"""``prc-host simulate paper`` end to end, as a user runs it."""

from __future__ import annotations

import csv
import json

import pytest

SEEDS = 6


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    from tests.conftest import run_cli

    out = tmp_path_factory.mktemp("paper")
    proc = run_cli("prc-host", "simulate", "paper", "--seeds", str(SEEDS),
                   "--methods", "esn,linear,pd,esn2", "--json", str(out / "r.json"),
                   "--out", str(out / "fig"))
    return proc, json.loads((out / "r.json").read_text()), out


def test_json_has_the_documented_shape(study):
    _, doc, _ = study
    assert isinstance(doc["wall_s"], float) and doc["wall_s"] > 0
    assert set(doc["cases"]) == {"step", "sine", "lorenz_z", "lorenz_y_high_gain"}
    for per_method in doc["cases"].values():
        assert set(per_method) == {"esn", "linear", "pd", "esn2"}
        for r in per_method.values():
            for span in ("all", "after_2000"):
                assert set(r[span]) == {"mean", "std", "median"}
                assert all(isinstance(v, float) for v in r[span].values())
            assert 0.0 <= r["transient_fraction"] <= 1.0


@pytest.mark.parametrize("case", ["step", "sine", "lorenz_z"])
def test_after_step_2000_esn_beats_linear_beats_pd(study, case):
    _, doc, _ = study
    r = doc["cases"][case]
    assert r["esn"]["after_2000"]["median"] < r["linear"]["after_2000"]["median"]
    assert r["linear"]["after_2000"]["mean"] < r["pd"]["after_2000"]["mean"]


def test_high_gain_case_esn_is_best_and_pd_is_close_to_linear(study):
    _, doc, _ = study
    r = doc["cases"]["lorenz_y_high_gain"]
    after = {m: r[m]["after_2000"]["mean"] for m in ("esn", "linear", "pd")}
    assert after["esn"] < min(after["linear"], after["pd"])
    assert 0.5 < after["pd"] / after["linear"] < 2.0


def test_table_progress_figures_and_traces_are_written(study):
    proc, _, out = study
    assert "lorenz_y_high_gain" in proc.stdout and "wall time" in proc.stdout
    assert f"{4 * 4 * SEEDS}/{4 * 4 * SEEDS} runs" in proc.stderr
    for case in ("step", "sine", "lorenz_z", "lorenz_y_high_gain"):
        png = out / "fig" / f"paper_{case}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        with (out / "fig" / f"paper_{case}.csv").open() as fh:
            rows = list(csv.reader(fh))
        assert rows[0][:4] == ["step", "reference", "esn_mean", "esn_std"]
        assert len(rows) == 8401


def test_bad_options_are_rejected_with_the_value(cli):
    proc = cli("prc-host", "simulate", "paper", "--cases", "step,square", check=False)
    assert proc.returncode != 0
    assert "square" in proc.stderr and "lorenz_z" in proc.stderr
    proc = cli("prc-host", "simulate", "paper", "--seeds", "0", check=False)
    assert proc.returncode != 0 and "--seeds 0" in proc.stderr


def test_step_benchmark_prints_per_step_figures(cli, tmp_path):
    proc = cli("prc-edge", "bench", "step", "--methods", "esn,linear", "--batches", "5",
               "--json", str(tmp_path / "b.json"))
    rows = json.loads((tmp_path / "b.json").read_text())["results"]
    assert [r["method"] for r in rows] == ["esn", "linear"]
    assert all(r["median_ns"] > 0 and r["min_ns"] <= r["median_ns"] for r in rows)
    assert [(r["n"], r["delta"]) for r in rows] == [(50, 5), (0, 5)]
    assert "ns/step" in proc.stdout
