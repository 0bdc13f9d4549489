"""``prc-host bench fuzz``: the hostile generator against the decoder, and the whole attack
against a real edge process on loopback (small here, full under ``make soak``)."""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import random

import pytest

from prc_control.host.bench import fuzz, fuzz_wire
from prc_control.host.bench import fuzz_trees as T
from prc_control.host.net.cli import free_port
from prc_control.host.net.client import EdgeClient, open_session
from tests.edges import running_edge
from tests.test_network import edge  # noqa: F401 - the fixture

TOPICS = T.TOPICS


# ---- the generator: each payload gets the cause it was built for -----------------------
@pytest.mark.parametrize("recipe", list(T.HOSTILE))
def test_each_hostile_tree_is_rejected_with_its_intended_cause(recipe):
    rng = random.Random(recipe)
    for i in range(40):
        topic = TOPICS[i % 2]
        payload, cause = T.HOSTILE[recipe](rng, topic)
        assert len(payload) <= T.MAX_BYTES
        assert fuzz.judge(payload, topic, -10.0, 90.0) == cause, (recipe, topic, payload[:40])


@pytest.mark.parametrize("recipe", list(T.WORST))
def test_each_worst_structure_is_just_under_256k_and_rejected_as_intended(recipe):
    rng = random.Random(recipe)
    for topic in TOPICS * 2:
        payload, cause = T.worst(rng, topic, recipe)
        assert T.MAX_BYTES - 4200 < len(payload) <= T.MAX_BYTES  # 4 KiB: one string's room
        assert fuzz.judge(payload, topic, -10.0, 90.0) == cause, (recipe, topic)


def test_the_worst_structures_are_the_densest_ones():
    rng = random.Random(0)
    payload, _ = T.worst(rng, "reference", "fixext1_array")
    assert payload.count(b"\xd4") >= 87_000
    assert T.worst(rng, "command", "nil_array")[0].count(b"\xc0") > 262_000
    deep, _ = T.worst(rng, "reference", "deep_262k")
    assert deep.count(b"\x91") > 262_000


def test_oversize_payloads_are_too_large_and_the_uncertain_ones_above_the_transport_limit():
    rng = random.Random(1)
    for i in range(40):
        topic = TOPICS[i % 2]
        payload, cause, certain = T.oversize(rng, topic, i)
        assert fuzz.judge(payload, topic, -10.0, 90.0) == cause == "too_large"
        if certain:
            assert T.MAX_BYTES < len(payload) <= T.TRANSPORT_SAFE
        else:
            assert len(payload) >= 2 ** 20
    assert len(T.padded("command", T.MAX_BYTES + 1)) == T.MAX_BYTES + 1
    flood = T.padded("reference", 16 * 2 ** 20)
    assert len(flood) == 16 * 2 ** 20 and fuzz.judge(flood, "reference", 0, 1) == "too_large"


def test_every_ext_and_timestamp_form_is_generated():
    rng = random.Random(2)
    firsts = {build(rng)[0] for _, build in T.EXT_KINDS}
    assert {0xd4, 0xd5, 0xd6, 0xd7, 0xd8, 0xc7, 0xc8, 0xc9} <= firsts
    for name, build in T.EXT_KINDS:
        for topic in TOPICS:
            payload = T.PREFIX[topic]["start" if topic == "reference" else "kp"] + build(rng)
            assert fuzz.judge(payload, topic, -10.0, 90.0) == "malformed", name


def test_the_streams_are_reproducible_from_the_seed_and_cover_every_recipe():
    for make in (T.hostile_items, T.worst_items, T.oversize_items, fuzz.mutation_items):
        first = list(itertools.islice(make(5), 40))
        assert first == list(itertools.islice(make(5), 40))
        assert first != list(itertools.islice(make(6), 40))
    names = {item[3] for item in itertools.islice(T.hostile_items(0), 2 * len(T.HOSTILE))}
    assert names == set(T.HOSTILE)
    topics = [item[0] for item in itertools.islice(T.worst_items(0), 4)]
    assert topics == ["reference", "command"] * 2


def test_largest_esn_is_the_edge_s_own_memory_rule():
    from prc_control.edge.control.controller import ControllerConfig
    from prc_control.edge.runtime.builder import MAX_CONTROLLER_BYTES, footprint_bytes

    n = fuzz_wire.largest_esn(50)
    fits = [footprint_bytes(ControllerConfig(method="esn", esn_size=k, lookahead=50))
            <= MAX_CONTROLLER_BYTES for k in (n, n + 1)]
    assert fits == [True, False]
    assert fuzz.ESN_SCHEMA_MAX == 5000 > n


def test_the_overrun_tolerance_follows_the_floor():
    assert fuzz.allowed_overruns(0, 10.0, 100.0) == 2
    assert fuzz.allowed_overruns(1, 10.0, 100.0) == 10 + 6 + 2
    assert fuzz.allowed_overruns(3, 0.0, 100.0) == 2  # no floor measured


# ---- against a real edge ------------------------------------------------------------------
def _failed(report: dict) -> dict:
    out = {k: v for k, v in report["checks"].items() if not v}
    for name, ph in report["phases"].items():
        if not ph.get("counts_match", ph.get("ok", True)):
            out[name] = {k: ph.get(k) for k in ("expected_by_cause", "expected_uncertain",
                                                 "edge_by_cause", "intent_examples")}
    exp = report["phases"].get("expensive", {})
    out["expensive_unexpected"] = [e for e in exp.get("commands", []) if not e["as_expected"]]
    return out


# The edge must keep its state through the attack: its loop must not fault on overruns
# caused by another test's load.
@pytest.mark.quiet
def test_a_small_attack_is_counted_cause_by_cause_and_leaves_the_edge_as_it_was(edge):  # noqa: F811
    client, session, _, proc = edge
    client.command("arm")
    report = fuzz.attack(client, session, count=3000, worst=60, flood=2, floor_s=3.0,
                         seed=11, methods=("esn",), bench=False)
    print(json.dumps({k: v for k, v in report.items() if k != "phases"}, indent=1))
    assert proc.poll() is None, "the edge exited"
    ph = report["phases"]
    assert report["payloads_sent"] == 3000 and ph["worst"]["sent"] == 60
    for name in fuzz.ATTACK:
        assert ph[name]["counts_match"], _failed(report)
    assert ph["trees"]["intent_mismatches"] == ph["worst"]["intent_mismatches"] == 0
    assert set(ph["trees"]["by_recipe"]) == set(T.HOSTILE)
    assert set(ph["worst"]["by_recipe"]) == set(T.WORST)
    assert ph["mutations"]["replies"] == ph["mutations"]["replies_with_expected_cause"] > 500
    assert ph["flood"]["edge_by_cause"] == {} and ph["flood"]["queries_answered"] == 0
    checks = report["checks"]
    assert checks["alive"] and checks["state_unchanged"] and checks["no_internal"], \
        _failed(report)
    assert report["state_after"] == "ARMED"
    assert checks["rss_growth_ok"], (report["rss_mb_before"], report["rss_mb_peak"])
    assert report["decode_max_us"] > 0
    exp = ph["expensive"]
    steps = {e["step"]: e for e in exp["commands"]}
    assert steps["set_config esn_size 5000 while RUNNING"]["cause"] == "range"
    assert all(e["as_expected"] for e in exp["commands"]), _failed(report)
    assert exp["state_at_end"] == "RUNNING" and exp["fault_at_end"] == "NONE"
    assert not exp["rejections_delta"] and exp["references_streamed"] > 0


@contextlib.contextmanager
def _deployed_edge(tmp_path):
    """An edge on the embedded defaults (200 Hz real time, SCHED_FIFO when permitted, a
    fault after 20 overruns in a row) but its name and port; stopped whatever happens."""
    port = free_port()
    cfg = tmp_path / "edge.toml"
    cfg.write_text(f'[device]\nname = "soak"\n[zenoh]\nlisten = ["tcp/127.0.0.1:{port}"]\n')
    with running_edge(cfg) as proc:
        proc.wait_ready(120.0)  # a session opened before READY waits for zenoh's retry
        session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
        try:
            client = EdgeClient(session, "soak")
            assert client.wait_alive(120.0), "edge did not come up"
            yield client, session, proc
        finally:
            session.close()


@pytest.mark.soak
def test_full_hostile_attack_of_100k_payloads(tmp_path):
    """The targets: 100,000 hostile payloads (1,000 worst 256 KiB, 20 x 64 MB), every one
    counted under its cause, the edge alive in its state, peak memory growth <= 32 MB, and
    overruns within the idle floor's (``allowed_overruns``) both in the attack and while
    set_config / set_method of the largest ESN are sent to the RUNNING edge."""
    with _deployed_edge(tmp_path) as (client, session, proc):
        report = fuzz.attack(client, session, seed=7,
                             progress=lambda m: print(f"[fuzz] {m}", flush=True))
        assert proc.poll() is None, "the edge exited"
    out = os.environ.get("PRC_FUZZ_JSON")
    if out:
        with open(out, "w") as fh:
            json.dump(report, fh, indent=2)
    print(json.dumps({k: v for k, v in report.items() if k != "phases"}, indent=1))
    assert report["payloads_sent"] == 100_000
    assert report["ok"], _failed(report)


def test_the_markdown_report_is_stamped_and_lists_every_phase():
    report = {"phases": {"floor": {"sent": 0, "counts_match": True, "overruns_delta": 0,
                                   "wall_s": 10.0},
                         "trees": {"sent": 5, "counts_match": False, "overruns_delta": 1,
                                   "decode_max_us": 12.5, "wall_s": 2.0}},
              "payloads_sent": 5, "decode_max_us": 12.5, "rss_mb_before": 190.0, "ok": False}
    text = fuzz.markdown(report, "bench fuzz --count 5")
    assert "UTC" in text and "prc-control" in text and "`prc-host bench fuzz --count 5`" in text
    assert "| trees | 5 | False | 1 | 12.5 | 2.0 |" in text
    assert "| rss_mb_before | 190.0 |" in text and "| ok | False |" in text
