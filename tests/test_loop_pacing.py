"""Pacing helpers of the loop: the deadline grid of ``loop.phase_us`` and its validation."""

from __future__ import annotations

import pytest

from prc_control.edge.runtime.config import cross_checks, defaults
from prc_control.edge.runtime.loop import first_deadline


def test_free_running_loop_starts_one_period_after_now():
    assert first_deadline(100.0012, 0.005, -1.0) == pytest.approx(100.0062)


@pytest.mark.parametrize("now", [100.0, 100.0012, 100.0049, 123.4567891])
@pytest.mark.parametrize("phase", [0.0, 0.0003125, 0.0049])
def test_phased_deadline_lies_on_the_grid_at_least_a_period_ahead(now, phase):
    period = 0.005
    t = first_deadline(now, period, phase)
    k = (t - phase) / period
    assert k == pytest.approx(round(k), abs=1e-6)  # on the grid k * period + phase
    assert now + period <= t + 1e-12 < now + 2 * period


def test_two_loops_with_different_phases_never_share_a_deadline():
    a = first_deadline(50.0, 0.005, 0.0)
    b = first_deadline(50.0, 0.005, 0.0025)
    assert abs((b - a) % 0.005 - 0.0025) < 1e-9


def test_a_phase_of_a_period_or_more_is_rejected_with_the_key_and_the_period():
    cfg = defaults()
    cfg["loop"]["phase_us"] = 5000.0
    assert any("loop.phase_us: 5000 must be below the period, 5000 us" in p
               for p in cross_checks(cfg))
    cfg["loop"]["phase_us"] = 4999.0
    assert cross_checks(cfg) == []
