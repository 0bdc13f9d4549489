"""``prc-host simulate characterize``: the figures' helpers, the study, the command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from prc_control.host.simulate import characterize as chz

PNG = b"\x89PNG\r\n\x1a\n"
FIGURES = ("characterize_loops.png", "characterize_steps.png", "characterize_memory.png")


def _leaves(obj, prefix: str = ""):
    """Every (path, number) of a nested JSON document."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, f"{prefix}/{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            yield from _leaves(v, f"{prefix}[{i}]")
    elif isinstance(obj, bool) or not isinstance(obj, int | float):
        return
    else:
        yield prefix, obj


# ---- helpers on synthetic signals -----------------------------------------------------------
def test_loop_width_of_a_play_operator_is_twice_its_threshold():
    x = chz.triangle_kpa(10.0, 1, 0.005)
    r = 10.0
    f, y = -r, np.empty_like(x)  # play operator relaxed at the lower edge
    for i, xi in enumerate(x):
        f = max(xi - r, min(xi + r, f))
        y[i] = f
    w_max, _, w_mean = chz.loop_width(x, y, x.size // 2)
    assert w_max == pytest.approx(2 * r, abs=0.05)
    assert 0 < w_mean <= w_max + 1e-9
    assert chz.dead_zone(x, y, x.size // 2, 0.01) == pytest.approx(2 * r, abs=0.5)


def test_crossing_time_rising_and_falling():
    t = np.arange(1, 101) * 0.01
    rise = 1.0 - np.exp(-t / 0.2)
    assert chz.crossing_time(t, rise, 0.0, 1.0, 0.63) == pytest.approx(0.2, abs=0.011)
    assert chz.crossing_time(t, 1.0 - rise, 1.0, 0.0, 0.90) == pytest.approx(0.46, abs=0.011)
    assert math.isnan(chz.crossing_time(t, rise, 0.0, 2.0, 0.9))


def test_narma2_follows_its_recursion():
    u = np.random.default_rng(0).uniform(0, 0.5, 50)
    y = chz.narma2(u)
    t = np.arange(2, 50)
    expect = 0.4 * y[t - 1] + 0.4 * y[t - 1] * y[t - 2] + 0.6 * u[t - 1] ** 3 + 0.1
    np.testing.assert_allclose(y[t], expect)
    np.testing.assert_array_equal(chz.delayed(u, 3)[3:], u[:-3])


def test_memory_capacity_of_an_exact_delay_line_is_its_length():
    s = chz.Settings(washout_holds=20, train_holds=600, test_holds=300, max_delay=8)
    u = np.random.default_rng(1).uniform(0, 0.5, 920)
    x = np.stack([chz.delayed(u, k) for k in range(4)], axis=1)
    r = chz.memory_and_narma(x, u, chz.narma2(u), s)
    assert r["mc"] == pytest.approx(3.0, abs=0.1)
    assert r["r2_k0"] == pytest.approx(1.0, abs=1e-6)


# ---- the command, as a user runs it ---------------------------------------------------------
@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    from tests.conftest import run_cli

    out = tmp_path_factory.mktemp("characterize")
    proc = run_cli("prc-host", "simulate", "characterize", "--quick", "--out",
                   str(out / "fig"), "--json", str(out / "c.json"))
    return proc, json.loads((out / "c.json").read_text()), out


def test_json_keys_present_and_every_value_finite(quick_run):
    _, doc, _ = quick_run
    for key in ("settings", "seed", "wall_s", "actuator_loop", "reservoir_loop",
                "actuator_steps", "reservoir_steps", "memory"):
        assert key in doc
    for name in ("0_200", "0_400", "vent_400_0"):
        assert {"t63_s", "t90_s"} <= set(doc["actuator_steps"][name]["pressure"])
        assert {"t63_s", "t90_s"} <= set(doc["actuator_steps"][name]["angle"])
        assert {"t63_s", "t90_s"} <= set(doc["reservoir_steps"][name]["p_in"])
        assert {"t63_s", "t90_s"} <= set(doc["reservoir_steps"][name]["p_out"])
    assert set(doc["memory"]["methods"]) == {"reservoir", "reservoir_noise_free",
                                             "input_only", "tap_delay"}
    for r in doc["memory"]["methods"].values():
        assert {"mc", "r2", "r2_k0", "narma2_nmse", "features"} <= set(r)
    leaves = list(_leaves(doc))
    assert len(leaves) > 100
    bad = [p for p, v in leaves if not math.isfinite(v)]
    assert not bad, f"non-finite values at {bad}"


def test_loops_have_width_and_dead_zones(quick_run):
    _, doc, _ = quick_run
    a, r = doc["actuator_loop"], doc["reservoir_loop"]
    assert a["loop_width_max_deg"] > 0 and a["loop_width_mean_deg"] > 0
    assert r["loop_width_max_kpa"] > 0 and r["loop_width_mean_kpa"] > 0
    assert all(v > 0 for v in a["dead_zone_top_kpa"].values())
    # P_out moves almost at once (thermal relaxation); the bladder is held by friction.
    assert all(v >= 0 for v in r["dead_zone_top_kpa"].values())
    assert r["dead_zone_top_kpa"]["0.5_kpa"] > 0
    assert r["friction_hold_kpa"] > 0


def test_steps_are_ordered_and_p_out_overshoots(quick_run):
    _, doc, _ = quick_run
    for plant, keys in (("actuator_steps", ("pressure", "angle")),
                        ("reservoir_steps", ("p_in", "p_out"))):
        for name in ("0_200", "0_400", "vent_400_0"):
            for k in keys:
                t = doc[plant][name][k]
                assert 0 < t["t63_s"] <= t["t90_s"]
    assert doc["reservoir_steps"]["0_400"]["p_out_overshoot_kpa"] > 0


def test_reservoir_beats_input_only_and_memory_is_sane(quick_run):
    _, doc, _ = quick_run
    m = doc["memory"]["methods"]
    assert m["reservoir"]["narma2_nmse"] < m["input_only"]["narma2_nmse"]
    for r in m.values():
        assert r["mc"] >= 0
        assert all(0.0 <= v <= 1.0 + 1e-9 for v in r["r2"])
    assert m["reservoir"]["features"] == m["tap_delay"]["features"] == 4
    assert m["input_only"]["features"] == 1


def test_table_progress_and_figures_are_written(quick_run):
    proc, _, out = quick_run
    assert "Memory and NARMA-2" in proc.stdout and "tap delay" in proc.stdout
    assert "[characterize] 5/5" in proc.stderr and "done" in proc.stderr
    for name in FIGURES:
        assert (out / "fig" / name).read_bytes()[:8] == PNG


def test_help_teaches_with_examples():
    from tests.conftest import run_cli

    proc = run_cli("prc-host", "simulate", "characterize", "--help")
    assert "examples:" in proc.stdout and "--quick" in proc.stdout
    assert "characterize" in run_cli("prc-host", "--help").stdout
