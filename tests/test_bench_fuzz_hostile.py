"""``prc-host bench fuzz --hostile``'s phases against a real edge process, small."""

from __future__ import annotations

import random

from host import fuzz, fuzz_hostile
from tests.test_network import _running_edge


def test_every_hostile_payload_is_rejected_by_the_decoder():
    rng = random.Random(3)
    for i in range(400):
        topic = "reference" if i % 2 == 0 else "command"
        for payload in (fuzz_hostile.tree(rng), fuzz_hostile.worst(rng)):
            assert fuzz.judge(payload, topic, -10.0, 90.0) in ("malformed", "type",
                                                               "unknown_field")
        assert fuzz.judge(fuzz_hostile.oversize(rng), topic, -10.0, 90.0) == "too_large"


def test_a_small_hostile_run_is_counted_cause_by_cause_and_leaves_the_edge_as_it_was(
        tmp_path):
    with _running_edge(tmp_path) as (client, session, _port, proc):
        result = fuzz.run_hostile(client, session, count=600, worst_count=40,
                                  flood_count=1, seed=5, floor_s=1.0)
        assert proc.poll() is None
    assert result["counts_match"], result["phases"]
    assert result["state_after"] == result["state_before"] == "VENTED"
    assert result["phases"]["worst_256k"]["sent"] == 40
    assert result["phases"]["flood_64mb"]["edge_by_cause"] == {}
    assert result["rss_mb_peak"] - result["rss_mb_before"] < 64.0
    exp = result["phases"]["expensive"]
    assert exp["set_config esn_size 5000 while RUNNING"].startswith("refused")
    assert exp["set_method esn (N = 50) while RUNNING"] == "accepted"
