"""``prc-host simulate experiment`` and the your-own-plant path, as a user runs them."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from prc_control.edge.plants import BendingActuator, DualPamReservoir
from prc_control.host.simulate import experiment as ex
from tests.conftest import ROOT


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    from tests.conftest import run_cli

    out = tmp_path_factory.mktemp("experiment")
    proc = run_cli("prc-host", "simulate", "experiment", "--seeds", "2", "--duration", "25",
                   "--json", str(out / "e.json"), "--out", str(out / "fig"))
    return proc, json.loads((out / "e.json").read_text()), out


def test_json_has_the_documented_shape(study):
    _, doc, _ = study
    assert isinstance(doc["wall_s"], float)
    assert set(doc["references"]) == {"sine_0.1hz", "sine_0.2hz", "sine_0.5hz", "complex"}
    for per in doc["references"].values():
        assert set(per) == {"pd", "linear", "prc", "esn", "esn2"}
        for r in per.values():
            assert np.isfinite(r["rmse_mean"]) and r["rmse_std"] >= 0.0
    expected = np.mean([1 - per["prc"]["rmse_mean"] / per["linear"]["rmse_mean"]
                        for per in doc["references"].values()])
    assert doc["prc_vs_linear_reduction"] == pytest.approx(expected, rel=1e-12)


def test_prc_beats_linear_everywhere_and_pd_is_far_behind(study):
    _, doc, _ = study
    for name, per in doc["references"].items():
        assert per["prc"]["rmse_mean"] < per["linear"]["rmse_mean"], name
        assert per["pd"]["rmse_mean"] > 1.4 * per["linear"]["rmse_mean"], name


def test_table_beside_table_i_and_figures(study):
    proc, _, out = study
    assert "paper Table I" in proc.stdout and "14.6 / 2.47 / 1.75" in proc.stdout
    for name in ex.REFERENCES:
        assert (out / "fig" / f"experiment_{name}.png").read_bytes()[:4] == b"\x89PNG"
        assert (out / "fig" / f"experiment_{name}.csv").stat().st_size > 0


@pytest.mark.parametrize("method", ["linear", "prc"])
def test_python_plant_objects_give_the_compiled_loop_result(method):
    ref = ex.REFERENCES["sine_0.5hz"].make(2400)

    def builtin_as_objects(seed):
        a_seed, r_seed = ex.plant_seeds(seed)
        return BendingActuator(seed=a_seed), DualPamReservoir(seed=r_seed)

    compiled = ex.run_one(method, 3, ref)
    python = ex.run_one(method, 3, ref, plants=builtin_as_objects)
    for key in ("angle_meas_deg", "u_kpa"):
        np.testing.assert_array_equal(compiled[key], python[key])


def test_the_documented_own_plant_example_is_this_file_and_runs():
    example = (ROOT / "examples" / "own_plant.py").read_text()
    doc = (ROOT / "docs" / "controller.md").read_text()
    assert example.strip() in doc
    proc = subprocess.run([sys.executable, str(ROOT / "examples" / "own_plant.py")],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert "sine_0.2hz" in proc.stdout and "PRC+PD vs Linear+PD" in proc.stdout


def test_plant_option_runs_your_own_module(cli):
    proc = cli("prc-host", "simulate", "experiment", "--plant", "examples.own_plant:make_plants",
               "--references", "sine_0.5hz", "--methods", "linear,prc", "--seeds", "1",
               "--duration", "12", "--quiet")
    assert "sine_0.5hz" in proc.stdout
    bad = cli("prc-host", "simulate", "experiment", "--plant", "examples.own_plant:nothing",
              check=False)
    assert bad.returncode != 0 and "has no function nothing" in bad.stderr
