"""One grammar for reference specs: the host's --reference and the edge's local source
read the same text into the same samples."""

from __future__ import annotations

import numpy as np
import pytest

from prc_control.edge.runtime.reference_buffer import ReferenceBuffer, parse_local_source
from prc_control.host.net.cli import make_reference
from prc_control.shared import references as R

PERIOD_S = 5e-3


def _drain(source, n: int) -> np.ndarray:
    buf = ReferenceBuffer(4096)
    out = np.empty(n)
    for k in range(n):
        source.fill(buf, k)
        win = np.empty(1)
        assert buf.window(k, win)
        out[k] = win[0]
    return out


@pytest.mark.parametrize("spec", ["sine:freq=0.5,min=25,max=35,duration=6",
                                  "step:at=1,low=10,high=40,duration=6",
                                  "complex:min=10,max=50,duration=6"])
def test_the_edge_source_and_the_host_sender_give_the_same_samples(spec):
    host = make_reference(spec, duration_s=99.0)
    assert host.shape == (1200,)
    edge = _drain(parse_local_source(spec, PERIOD_S), 1200)
    np.testing.assert_array_equal(edge, host)


def test_an_endless_edge_sine_is_the_shared_sine():
    edge = _drain(parse_local_source("sine:freq=0.2,min=10,max=50", PERIOD_S), 3000)
    np.testing.assert_array_equal(edge, R.sine_deg(3000, 0.2, 10.0, 50.0, PERIOD_S))


@pytest.mark.parametrize("spec, message", [
    ("sine:freq=0", "freq=0 must be > 0 Hz"),
    ("sine:frq=1", "unknown key 'frq'; sine takes freq, min, max, duration"),
    ("sine:freq=1,min=50,max=10", "need min < max, got 50 and 10"),
    ("sine:freq=nan", "freq='nan' is not a finite number"),
    ("ramp:to=5", "unknown kind 'ramp'"),
    ("lorenz:component=w", "component='w' must be x, y or z"),
    ("step:at=1,duration=-2", "duration=-2 must be > 0 s"),
    ("sine:freq", "'freq' is not KEY=VALUE"),
])
def test_a_bad_spec_is_one_line_naming_it_on_both_sides(spec, message):
    with pytest.raises(ValueError, match="^--reference ") as host:
        make_reference(spec, 10.0)
    with pytest.raises(ValueError) as edge:
        parse_local_source(spec, PERIOD_S, where="reference.source")
    assert message in str(host.value) and repr(spec) in str(host.value)
    assert str(edge.value).startswith(f"reference.source {spec!r}: ") and message in str(edge.value)


def test_a_finite_edge_source_needs_a_duration_and_a_csv_is_its_file(tmp_path):
    with pytest.raises(ValueError, match="a step reference needs duration=S"):
        parse_local_source("step:at=1", PERIOD_S)
    path = tmp_path / "ref.csv"
    path.write_text("angle_deg\n10\n11\n12\n")
    np.testing.assert_array_equal(make_reference(f"csv:{path}", 1.0), [10.0, 11.0, 12.0])
    np.testing.assert_array_equal(_drain(parse_local_source(str(path), PERIOD_S), 3),
                                  [10.0, 11.0, 12.0])
