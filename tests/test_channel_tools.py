"""The host side of several channels on one edge (issue 28), without an edge: what
``prc-host send`` plans to stream per channel from its options and real CSV files, and
telemetry rows split by their ``channel`` column."""

from __future__ import annotations

import csv
import json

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


# ---- recordings: a topic per channel -------------------------------------------------
class _Sample:
    """What the relay reads of a zenoh sample: its key and payload."""

    def __init__(self, key: str, payload: bytes) -> None:
        self.key_expr = key

        class _Payload:
            def to_bytes(self, data=payload) -> bytes:
                return data

        self.payload = _Payload()


def _batches(fields: list[str], channels: int, n_batches: int, rows_per: int = 4):
    """Telemetry batches of a device of ``channels`` channels: ``rows_per`` cycles each,
    one row per channel per cycle, channel ``i``'s angle ``10 i + cycle``."""
    from prc_control.shared import protocol as P

    f = {name: i for i, name in enumerate(fields)}
    out = []
    for seq in range(n_batches):
        rows = np.zeros((rows_per * channels, len(fields)))
        for k in range(rows_per):
            cycle = seq * rows_per + k
            for i in range(channels):
                r = rows[k * channels + i]
                r[f["cycle"]], r[f["t_wall_s"]], r[f["state"]] = cycle, 1.0 + cycle / 200, 2
                r[f["angle_deg"]] = 10 * i + cycle
                if "channel" in f:
                    r[f["channel"]] = i
        out.append(P.encode_telemetry(seq, tuple(fields), rows))
    return out


def _record(tmp_path, device: str, names: list[str], fields: list[str]):
    """A real recorder (zenoh session, Foxglove SDK MCAP writer) fed a status and
    telemetry batches of ``device``; the file's path."""
    from prc_control.host.net.client import open_session
    from prc_control.host.tools.record import TelemetryRecorder
    from prc_control.shared import protocol as P

    session = open_session(connect=[f"tcp/127.0.0.1:{free_port()}"])
    path = tmp_path / "run.mcap"
    try:
        rec = TelemetryRecorder(session, str(path), device=device, query_timeout_s=0.2)
        status = {"state": "RUNNING", "fault": "NONE", "cycle": 0, "method": "prc",
                  "kp": 0.01, "kd": 0.0001,
                  "channels": [{"name": n, "index": i, "method": "prc"}
                               for i, n in enumerate(names)]}
        rec._write("status", _Sample(f"prc/{device}/status", P.encode_status(status)))
        for batch in _batches(fields, len(names), 3):
            rec._write("telemetry", _Sample(f"prc/{device}/telemetry", batch))
        rec.close()
    finally:
        session.close()
    return path


def free_port() -> int:
    from prc_control.shared.endpoints import free_port as free

    return free()


def _fields() -> list[str]:
    return list(FIELDS) if "channel" in FIELDS else [*FIELDS, "channel"]


def test_a_recording_has_a_telemetry_topic_per_channel_and_exports_each(tmp_path):
    pytest.importorskip("foxglove")
    from mcap.reader import make_reader

    from tests.conftest import run_cli

    path = _record(tmp_path, "grip", FINGERS, _fields())
    by_topic: dict[str, list] = {}
    with open(path, "rb") as fh:
        for _s, ch, m in make_reader(fh).iter_messages():
            by_topic.setdefault(ch.topic, []).append((ch.metadata, json.loads(m.data)))
    tel = {t: msgs for t, msgs in by_topic.items() if t.endswith("/telemetry")}
    assert sorted(tel) == [f"/grip/{n}/telemetry" for n in FINGERS]
    for i, name in enumerate(FINGERS):
        msgs = tel[f"/grip/{name}/telemetry"]
        assert [m["cycle"] for _meta, m in msgs] == list(range(12))
        assert [m["angle_deg"] for _meta, m in msgs] == [10 * i + c for c in range(12)]
        assert {m["channel_name"] for _meta, m in msgs} == {name}
        assert msgs[0][0]["channel"] == name and msgs[0][0]["device"] == "grip"
    out = tmp_path / "run.csv"
    npz = tmp_path / "run.npz"
    proc = run_cli("prc-host", "export", str(path), "--csv", str(out), "--npz", str(npz))
    with out.open() as fh:
        lines = list(csv.DictReader(fh))
    assert [r["device"] for r in lines] == [f"grip/{n}" for n in FINGERS for _ in range(12)]
    assert [float(r["angle_deg"]) for r in lines if r["device"] == "grip/finger3"] == \
        [20.0 + c for c in range(12)]
    arrays = np.load(npz)
    assert sorted(arrays.files) == [f"grip/{n}" for n in FINGERS]
    assert arrays["grip/finger2"]["angle_deg"].tolist() == [10.0 + c for c in range(12)]
    table = [line.split() for line in proc.stdout.splitlines()]
    assert ["grip/finger1", "3", "12", "0", "0", "0", "0"] in table  # 3 batches, none lost


def test_a_one_channel_device_keeps_its_one_telemetry_topic(tmp_path):
    pytest.importorskip("foxglove")
    from mcap.reader import make_reader

    path = _record(tmp_path, "solo", ["main"], _fields())
    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    assert sorted(c.topic for c in summary.channels.values()) == ["/solo/status",
                                                                  "/solo/telemetry"]


# ---- the Foxglove layout: a panel per channel ----------------------------------------
def test_the_layout_files_are_what_the_generator_writes():
    from prc_control.host.tools.foxglove_layout import layout_text
    from tests.conftest import ROOT

    deploy = ROOT / "deploy" / "foxglove"
    assert (deploy / "prc-layout.json").read_text() == layout_text("edge-1")
    assert (deploy / "prc-gripper-layout.json").read_text() == layout_text("gripper", FINGERS)


def test_a_layout_of_several_channels_has_an_angle_panel_per_channel():
    from prc_control.host.tools.channels import schema
    from prc_control.host.tools.foxglove_layout import layout

    doc = layout("gripper", FINGERS)
    panels = doc["configById"]
    angle = [k for k in panels if k.startswith("Plot!angle")]
    assert angle == [f"Plot!angle-{n}" for n in FINGERS]
    for name in FINGERS:
        values = [p["value"] for p in panels[f"Plot!angle-{name}"]["paths"]]
        assert values == [f"/gripper/{name}/telemetry.ref_deg",
                          f"/gripper/{name}/telemetry.angle_deg"]
    props = schema("telemetry")["properties"]
    for panel in panels.values():
        for p in panel.get("paths", []):
            topic, _, field = p["value"].partition(".")
            parts = topic.split("/")
            assert parts[1] == "gripper" and parts[2] in FINGERS and parts[3] == "telemetry"
            assert field in props, p["value"]
    tree = json.dumps(doc["layout"])
    assert all(f'"{key}"' in tree for key in panels)  # every panel is placed


# ---- the experiment's per-channel parts ---------------------------------------------
ORIGIN = {"method": "prc", "kp": 0.01, "kd": 1e-4,
          "channels": [{"name": "finger1", "index": 0, "method": "prc", "kp": 0.01,
                        "kd": 1e-4},
                       {"name": "finger2", "index": 1, "method": "linear", "kp": 0.02,
                        "kd": 2e-4}]}


def test_each_channel_keeps_its_own_gains_unless_the_options_give_them():
    from prc_control.host.net.experiment import channel_gains

    assert channel_gains(ORIGIN, None, None) == {"finger1": (0.01, 1e-4),
                                                 "finger2": (0.02, 2e-4)}
    assert channel_gains(ORIGIN, 0.5, None) == {"finger1": (0.5, 1e-4), "finger2": (0.5, 2e-4)}
    one = {**ORIGIN, "channels": ORIGIN["channels"][:1]}
    assert channel_gains(one, None, None) is None  # one channel: today's experiment


def test_not_restored_names_the_command_of_each_channel():
    from prc_control.host.net.experiment import not_restored

    class Keys:
        device = "grip"

    class Client:
        keys = Keys()

    text = not_restored(Client(), ORIGIN)
    assert "`prc-host method prc grip --kp 0.01 --kd 0.0001 --channel finger1`" in text
    assert "`prc-host method linear grip --kp 0.02 --kd 0.0002 --channel finger2`" in text


def test_the_per_channel_table_has_a_column_per_channel():
    from prc_control.host.net.experiment import format_channels

    cell = {"channels": {"finger1": {"rmse": 1.25, "steps": 10},
                         "finger2": {"rmse": 2.5, "steps": 10}}}
    result = {"channels": ["finger1", "finger2"], "references": {"sine_0.2hz": {"prc": cell}}}
    lines = format_channels(result).splitlines()
    assert lines[1].split() == ["reference", "method", "finger1", "finger2"]
    assert lines[2].split() == ["sine_0.2hz", "prc", "1.250", "2.500"]
    assert format_channels({"references": {}}) == ""


def test_a_fault_event_line_names_the_channel_and_group_that_tripped():
    from prc_control.host.tools.channels import event_text

    event = {"kind": "fault", "cycle": 812, "fault": "SENSOR_RANGE", "detail": "angle 120",
             "channel": "finger2", "group": "hand"}
    assert event_text(event) == ("cycle 812: FAULT SENSOR_RANGE on channel finger2 (group "
                                 "hand): angle 120")
    one = {k: v for k, v in event.items() if k not in ("channel", "group")}
    assert event_text(one) == "cycle 812: FAULT SENSOR_RANGE: angle 120"  # as before


def test_a_bag_of_a_recording_of_channels_is_one_node_of_a_joint_per_channel(tmp_path):
    pytest.importorskip("foxglove")
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from tests.conftest import run_cli

    path = _record(tmp_path, "grip", FINGERS, _fields())
    res = run_cli("prc-host", "export", str(path), "--rosbag2", str(tmp_path / "bag"))
    assert "grip 12 cycles" in res.stdout  # each cycle once, not once per channel
    store = get_typestore(Stores.ROS2_JAZZY)
    states, pressures = [], {}
    with Reader(tmp_path / "bag") as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        for conn, _t, raw in reader.messages():
            msg = store.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == "/grip/joint_states":
                states.append(msg)
            elif conn.topic.endswith("/reservoir_pressure"):
                pressures.setdefault(conn.topic, []).append(msg.header.frame_id)
    assert counts["/grip/joint_states"] == 12  # as live: one node, every joint per cycle
    assert all(list(m.name) == FINGERS for m in states)
    # finger i's angle in cycle c is 10 i + c deg (the batches _record writes)
    for c, m in enumerate(states):
        np.testing.assert_allclose(m.position, np.radians([10 * i + c for i in range(3)]))
    assert sorted(pressures) == [f"/grip/{n}/reservoir_pressure" for n in FINGERS]
    assert all(frames == [f"grip/{n}"] * 12
               for n, frames in zip(FINGERS, (pressures[f"/grip/{n}/reservoir_pressure"]
                                               for n in FINGERS), strict=True))
    assert not any(t.startswith("/grip_") for t in counts)  # no node per channel
