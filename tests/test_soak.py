"""Long runs for ``make soak`` (marked ``soak``: not part of ``make test``)."""

from __future__ import annotations

import pytest

from tests.test_network import edge  # noqa: F401 - the fixture

pytestmark = pytest.mark.soak


def test_full_fuzz_run_of_100k_payloads(edge):  # noqa: F811
    from prc_control.host.bench import fuzz

    client, session, *_ = edge
    client.command("arm")
    before = client.command("status")
    result = fuzz.run(client, session, 100_000, seed=7)
    after = client.command("status")
    print("fuzz:", result)
    assert result["sent"] == 100_000 == sum(result["expected_by_cause"].values())
    for cause, n in result["expected_by_cause"].items():
        assert after["rejections"][cause] - before["rejections"][cause] == n, cause
    assert after["state"] == "ARMED" and after["references_accepted"] == 0
