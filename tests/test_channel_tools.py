"""The host side of several channels on one edge (issue 28), without an edge: what
``prc-host send`` plans to stream per channel from its options and real CSV files, and
telemetry rows split by their ``channel`` column."""

from __future__ import annotations

import numpy as np
import pytest

from prc_control.host.net import references as REF
from prc_control.host.net.common import by_channel
from prc_control.shared.telemetry import FIELDS

FINGERS = ["finger1", "finger2", "finger3"]


def test_one_reference_goes_to_every_channel_without_a_channel_field():
    plan = REF.plan("sine:freq=0.5,min=10,max=50", [], FINGERS, duration_s=2.0)
    assert list(plan) == [REF.EVERY] and plan[REF.EVERY].shape == (400,)
    # and so for an edge older than channels, byte for byte what it got before
    old = REF.plan("sine:freq=0.5,min=10,max=50", [], None, duration_s=2.0)
    np.testing.assert_array_equal(old[REF.EVERY], plan[REF.EVERY])


def test_a_spec_per_channel_and_the_reference_for_the_rest():
    plan = REF.plan("step:at=1,low=10,high=20", ["finger2=sine:freq=0.2,min=15,max=45"],
                    FINGERS, duration_s=3.0)
    assert list(plan) == FINGERS  # the edge's order
    assert plan["finger1"].max() == plan["finger3"].max() == 20.0
    assert plan["finger2"].min() == pytest.approx(15.0) and plan["finger2"].shape == (600,)


def test_a_csv_with_a_column_per_channel(tmp_path):
    path = tmp_path / "grip.csv"
    path.write_text("finger3,finger1,finger2\n30,10,20\n31,11,21\n32,12,22\n")
    plan = REF.plan(f"csv:{path}", [], FINGERS, duration_s=99.0)
    assert list(plan) == FINGERS
    np.testing.assert_array_equal(plan["finger1"], [10, 11, 12])
    np.testing.assert_array_equal(plan["finger3"], [30, 31, 32])
    # a header that names no channel: today's reading, the first column to every channel
    path.write_text("ref_deg,other\n30,10\n31,11\n")
    np.testing.assert_array_equal(REF.plan(f"csv:{path}", [], FINGERS, 9.0)[REF.EVERY],
                                  [30, 31])


@pytest.mark.parametrize(("text", "channels", "error"), [
    ("finger1,finger2,fingr3\n1,2,3\n", FINGERS,
     "column 'fingr3' of the header is not a channel of the edge (its channels: finger1, "
     "finger2, finger3)"),
    ("finger1,finger2\n1,2\n", FINGERS, "no reference for channel(s) finger3"),
    ("finger1,finger2,finger3\n1,2,3\n4,x,6\n", FINGERS,
     "line 3, column 'finger2': 'x' is not a number"),
    ("finger1,finger2,finger3\n1,2,3\n4,5\n", FINGERS, "line 3: 2 cells, expected 3"),
    ("finger1,finger1,finger3\n1,2,3\n", ["finger1", "finger3"],
     "the header names channel finger1 twice"),
    ("finger1,finger2,finger3\n1,2,nan\n", FINGERS, "'nan' is not finite"),
])
def test_a_bad_csv_is_refused_naming_file_line_and_column(tmp_path, text, channels, error):
    path = tmp_path / "grip.csv"
    path.write_text(text)
    with pytest.raises(ValueError, match="grip.csv") as exc:
        REF.plan(f"csv:{path}", [], channels, duration_s=1.0)
    assert error in str(exc.value)


@pytest.mark.parametrize(("reference", "named", "channels", "error"), [
    (None, [], FINGERS, "give --reference SPEC (every channel) or --channel NAME=SPEC"),
    (None, ["finger1"], FINGERS, "--channel 'finger1': expected NAME=SPEC"),
    (None, ["finger 1=step:at=1"], FINGERS, "channel name 'finger 1': use letters"),
    (None, ["finger1=step:at=1", "finger1=step:at=2"], FINGERS,
     "channel finger1 is given twice"),
    (None, ["finger4=step:at=1"], FINGERS,
     "the edge has no channel 'finger4' (its channels: finger1, finger2, finger3)"),
    (None, ["finger1=step:at=1"], FINGERS, "no reference for channel(s) finger2, finger3"),
    (None, ["main=step:at=1"], None, "the edge reports no channels"),
    (None, ["finger1=square:freq=1"], FINGERS, "--channel finger1 'square:freq=1': unknown "
                                               "kind 'square'"),
    ("step:at=1", ["finger1=step:at=1,duration=2"], FINGERS,
     "differ in length (finger1 400, finger2 600, finger3 600 samples)"),
])
def test_bad_options_are_refused_with_what_to_give(reference, named, channels, error):
    with pytest.raises(ValueError) as exc:
        REF.plan(reference, named, channels, duration_s=3.0)
    assert error in str(exc.value)


def test_channel_names_come_from_the_status_in_index_order():
    status = {"channels": [{"name": "b", "index": 1}, {"name": "a", "index": 0}]}
    assert REF.channel_names(status) == ["a", "b"]
    assert REF.channel_names({"state": "VENTED"}) is None


def test_rows_split_by_their_channel_column():
    fields = [*FIELDS, "channel"] if "channel" not in FIELDS else list(FIELDS)
    rows = np.zeros((6, len(fields)))
    rows[:, fields.index("channel")] = [0, 1, 2, 0, 1, 2]
    rows[:, fields.index("cycle")] = [5, 5, 5, 6, 6, 6]
    split = by_channel(rows, fields)
    assert list(split) == [0, 1, 2]
    assert [r[:, fields.index("cycle")].tolist() for r in split.values()] == [[5, 6]] * 3
    without = [f for f in fields if f != "channel"]
    assert list(by_channel(rows[:, :len(without)], without)) == [0]  # an older edge
