"""io/bags.py: round trips (MCAP file, sqlite3 file, rosbag2 directories), the .msg texts equal
msg_defs/msg, and every damaged / wrong recording is one RecordingError line (salvage only with
allow_partial)."""

from __future__ import annotations

import math
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from marsupial_deploy_ros.io import bags as rec
from marsupial_deploy_ros.io import messages as msgs
from marsupial_deploy_ros.io.errors import RecordingError
from marsupial_deploy_ros.io.messages import DecisionPointRecord, DeployCommandRecord

MSG_DIR = Path(__file__).resolve().parents[2] / "msg_defs" / "msg"


def points(carriers=("a", "b"), stages=5) -> list[DecisionPointRecord]:
    out = []
    for j in range(stages):
        for c, cid in enumerate(carriers):
            out.append(
                DecisionPointRecord(
                    stamp_ns=1_000_000_000 * j + c,
                    carrier_id=cid,
                    stage=j,
                    valid=(j + c) % 4 != 3,
                    value=float(j * 2 + c) + 0.25,
                    position=(float(j), float(c), -1.5),
                    passengers_remaining=3 - min(j, 3),
                )
            )
    return out


def test_msg_texts_equal_msg_defs():
    assert (MSG_DIR / "DecisionPoint.msg").read_text() == msgs.DECISION_POINT_MSG
    assert (MSG_DIR / "DeployCommand.msg").read_text() == msgs.DEPLOY_COMMAND_MSG


def test_field_order_is_the_contract():
    store = msgs.typestore()
    names = [n for n, _ in store.get_msgdef(msgs.DECISION_POINT_TYPE).fields]
    # Fields are only appended: `last` (the mission ends with this point) came after the original seven.
    assert names == [
        "header",
        "carrier_id",
        "stage",
        "valid",
        "value",
        "position",
        "passengers_remaining",
        "last",
    ]
    names = [n for n, _ in store.get_msgdef(msgs.DEPLOY_COMMAND_TYPE).fields]
    assert names == [
        "header",
        "carrier_id",
        "stage",
        "deploy",
        "value",
        "threshold",
        "expected_reward",
        "algorithm",
    ]


@pytest.mark.parametrize(
    ("name", "storage"),
    [("p.mcap", "mcap"), ("p.db3", "sqlite3"), ("dir_mcap", "mcap"), ("dir_sql", "sqlite3")],
)
def test_decision_point_round_trip(tmp_path, name, storage):
    records = points()
    path = rec.write_decision_points(tmp_path / name, records, storage=storage)
    assert rec.read_decision_points(path) == records
    # an existing recording is replaced, not appended to
    rec.write_decision_points(path, records[:3], storage=storage)
    assert rec.read_decision_points(path) == records[:3]


def test_deploy_command_round_trip(tmp_path):
    cmds = [
        DeployCommandRecord(5 + j, cid, j, j % 2 == 0, 1.5 * j, math.nan, 7.25, "mcts_ssap")
        for j in range(4)
        for cid in ("x", "y")
    ]
    path = rec.write_deploy_commands(tmp_path / "c.mcap", cmds)
    back = rec.read_deploy_commands(path)
    assert [(r.carrier_id, r.stage, r.deploy, r.value, r.expected_reward, r.algorithm) for r in back] == [
        (r.carrier_id, r.stage, r.deploy, r.value, r.expected_reward, r.algorithm) for r in cmds
    ]
    assert all(math.isnan(r.threshold) for r in back)


def test_topics_and_read_mission(tmp_path):
    records = points(("a", "b", "c"), 4)
    path = rec.write_decision_points(tmp_path / "m.mcap", records)
    topics = {t for t, *_ in rec.read_messages(path)}
    assert topics == {"/a/decision_point", "/b/decision_point", "/c/decision_point"}
    m = rec.read_mission(path)
    assert m.carriers == ("a", "b", "c")
    for r in records:
        c = m.carriers.index(r.carrier_id)
        assert m.valid[c, r.stage] == r.valid
        if r.valid:
            assert m.values[c, r.stage] == r.value
        else:
            assert np.isnan(m.values[c, r.stage])
        assert tuple(m.positions[c, r.stage]) == r.position
        assert m.stamps_ns[c, r.stage] == r.stamp_ns


def test_mission_from_records_keeps_first_duplicate_and_marks_missing():
    recs = [
        DecisionPointRecord(1, "a", 0, True, 2.0),
        DecisionPointRecord(2, "a", 0, True, 9.0),
        DecisionPointRecord(3, "a", 2, True, 4.0),
    ]
    m = msgs.mission_from_records(recs)
    assert m.values[0, 0] == 2.0 and not m.valid[0, 1] and m.values[0, 2] == 4.0


def test_write_messages_other_types(tmp_path):
    path = rec.write_messages(
        tmp_path / "odom.mcap",
        [
            ("/odom", "nav_msgs/msg/Odometry", {"pose": {"pose": {"position": {"x": 1.5, "y": -2.0}}}}, 10),
            ("/cloud", "sensor_msgs/msg/PointCloud2", {"height": 1, "width": 2, "data": [1, 2, 3]}, 20),
        ],
    )
    rows = rec.read_messages(path)
    assert rows[0][0] == "/odom" and rows[0][2].pose.pose.position.x == 1.5
    assert rows[1][2].width == 2 and list(rows[1][2].data) == [1, 2, 3]
    with pytest.raises(RecordingError, match="unknown message type"):
        rec.write_messages(tmp_path / "x.mcap", [("/t", "nope_msgs/msg/Nope", {}, 0)])
    with pytest.raises(RecordingError, match="unknown field"):
        rec.write_messages(tmp_path / "x.mcap", [("/t", "std_msgs/msg/String", {"text": "x"}, 0)])


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.lists(
        st.tuples(
            st.sampled_from(["a", "b_1", "Carrier"]),
            st.integers(0, 2**32 - 1),
            st.booleans(),
            st.floats(allow_nan=False, width=64),
            st.integers(0, 2**32 - 1),
            st.integers(0, 2**31 * 10**9 - 1),
        ),
        min_size=1,
        max_size=20,
    )
)
def test_round_trip_property(tmp_path, rows):
    records = sorted(
        (DecisionPointRecord(t, c, s, v, x, (x, -x, 0.0), p) for c, s, v, x, p, t in rows),
        key=lambda r: r.stamp_ns,
    )
    path = rec.write_decision_points(tmp_path / "h.mcap", records)
    assert rec.read_decision_points(path) == records


# ------------------------------------------------------------------ damaged and wrong recordings


def one_line(exc: pytest.ExceptionInfo) -> str:
    text = str(exc.value)
    assert "\n" not in text
    return text


def test_truncated_mcap_strict_and_partial(tmp_path):
    records = points(("a", "b"), 40)
    path = rec.write_decision_points(tmp_path / "p.mcap", records)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError) as exc:
        rec.read_decision_points(cut)
    assert str(cut) in one_line(exc) and "allow_partial" in str(exc.value)
    read = rec.load_decision_points(cut, allow_partial=True)
    assert read.damage and "truncated" in read.damage
    assert 0 < len(read.records) < len(records)
    assert read.records == records[: len(read.records)]  # a clean prefix, nothing invented


def test_corrupt_mcap_chunk_detected(tmp_path):
    path = rec.write_decision_points(tmp_path / "p.mcap", points())
    with path.open("rb") as stream:
        (chunk,) = make_reader(stream).get_summary().chunk_indexes
    data = bytearray(path.read_bytes())
    start = chunk.chunk_start_offset + chunk.chunk_length // 2
    data[start : start + 20] = b"\x00" * 20  # inside the chunk: checksum mismatch
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(RecordingError) as exc:
        rec.read_decision_points(bad)
    assert str(bad) in one_line(exc)


@pytest.mark.parametrize("content", [b"", b"not an mcap file at all", b"\x89MCAP0\r\n" + b"\xff" * 50])
def test_garbage_mcap(tmp_path, content):
    bad = tmp_path / "g.mcap"
    bad.write_bytes(content)
    with pytest.raises(RecordingError) as exc:
        rec.read_decision_points(bad)
    one_line(exc)
    with pytest.raises(RecordingError):
        rec.read_decision_points(bad, allow_partial=True)


def test_truncated_sqlite(tmp_path):
    path = rec.write_decision_points(tmp_path / "p.db3", points(("a", "b"), 200), storage="sqlite3")
    data = path.read_bytes()
    cut = tmp_path / "cut.db3"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError) as exc:
        rec.read_decision_points(cut)
    assert str(cut) in one_line(exc)


def test_sqlite_with_corrupt_message_rows(tmp_path):
    """Rows whose CDR payload is garbage: strict read fails; allow_partial keeps the others."""
    records = points(("a", "b"), 5)
    path = rec.write_decision_points(tmp_path / "p.db3", records, storage="sqlite3")
    con = sqlite3.connect(path)
    con.execute("UPDATE messages SET data = x'0001' WHERE id = 3")
    con.commit()
    con.close()
    with pytest.raises(RecordingError) as exc:
        rec.read_decision_points(path)
    one_line(exc)
    read = rec.load_decision_points(path, allow_partial=True)
    assert read.damage and len(read.records) == len(records) - 1
    assert read.records == records[:2] + records[3:]


def test_wrong_type_on_decision_point_topic(tmp_path):
    path = rec.write_messages(
        tmp_path / "w.mcap",
        [
            ("/a/decision_point", "std_msgs/msg/String", {"data": "x"}, 1),
            ("/b/decision_point", msgs.DECISION_POINT_TYPE, msgs.point_message(points(("b",), 1)[0]), 2),
        ],
    )
    for partial in (False, True):
        with pytest.raises(RecordingError, match=r"/a/decision_point has type std_msgs/msg/String") as exc:
            rec.read_decision_points(path, allow_partial=partial)
        one_line(exc)


def test_no_decision_point_topics(tmp_path):
    path = rec.write_messages(tmp_path / "n.mcap", [("/chatter", "std_msgs/msg/String", {"data": "x"}, 1)])
    with pytest.raises(RecordingError, match="no decision-point topics") as exc:
        rec.read_decision_points(path)
    one_line(exc)


def test_carrier_id_must_match_topic(tmp_path):
    msg = msgs.point_message(DecisionPointRecord(1, "b", 0, True, 1.0))
    path = rec.write_messages(tmp_path / "m.mcap", [("/a/decision_point", msgs.DECISION_POINT_TYPE, msg, 1)])
    with pytest.raises(RecordingError, match="carrier 'b'"):
        rec.read_decision_points(path)


def test_missing_and_unknown_paths(tmp_path):
    with pytest.raises(RecordingError, match="does not exist"):
        rec.read_decision_points(tmp_path / "none.mcap")
    (tmp_path / "emptydir").mkdir()
    with pytest.raises(RecordingError, match=r"no metadata\.yaml"):
        rec.read_decision_points(tmp_path / "emptydir")
    (tmp_path / "x.bag2").write_text("x")
    with pytest.raises(RecordingError, match="unknown recording format"):
        rec.read_decision_points(tmp_path / "x.bag2")


def test_bad_record_values_rejected_on_write(tmp_path):
    with pytest.raises(RecordingError, match="stage"):
        rec.write_decision_points(tmp_path / "s.mcap", [DecisionPointRecord(0, "a", -1, True, 1.0)])
    with pytest.raises(RecordingError, match="stamp_ns"):
        rec.write_decision_points(tmp_path / "s.mcap", [DecisionPointRecord(-5, "a", 0, True, 1.0)])
    with pytest.raises(RecordingError, match="storage"):
        rec.write_decision_points(tmp_path / "s", points(), storage="bag")


def test_shipped_recordings_match_their_scenarios():
    """Every data/*.mcap has config/scenarios/<name>.yaml with the same observations."""
    from marsupial_deploy_ros.io.specs import load_scenario

    root = Path(__file__).resolve().parents[2]
    bags = sorted((root / "marsupial_deploy_ros" / "data").glob("*.mcap"))
    assert bags, "no shipped recording"
    for bag in bags:
        scenario = load_scenario(root / "config" / "scenarios" / f"{bag.stem}.yaml")
        mission = rec.read_mission(bag)
        order = [mission.carriers.index(c) for c in scenario.problem.carriers]
        values = mission.values[order][:, : scenario.problem.stages]
        obs = scenario.trials[0]
        np.testing.assert_array_equal(np.isnan(values), np.isnan(obs))
        np.testing.assert_allclose(np.nan_to_num(values), np.nan_to_num(obs))


def test_synthetic_demo_is_regenerable(tmp_path):
    from marsupial_deploy_ros.demo import write_synthetic_demo

    root = Path(__file__).resolve().parents[2]
    bag, scen = write_synthetic_demo(tmp_path / "d.mcap", tmp_path / "d.yaml")
    assert rec.read_decision_points(bag) == rec.read_decision_points(
        root / "marsupial_deploy_ros" / "data" / "demo_synthetic.mcap"
    )
    assert scen.read_text() == (root / "config" / "scenarios" / "demo_synthetic.yaml").read_text()


def test_recordings_made_before_the_last_field_read_as_not_last(tmp_path, monkeypatch):
    """A recording written with the DecisionPoint definition before `last` reads with last = False."""
    records = [DecisionPointRecord(1, "a", 0, True, 3.0), DecisionPointRecord(2, "a", 1, True, 5.0)]
    before = msgs.DECISION_POINT_MSG.split("# True: the carrier's mission ends")[0]
    monkeypatch.setattr(msgs, "DECISION_POINT_MSG", before)
    path = rec.write_decision_points(tmp_path / "old.mcap", records)
    monkeypatch.undo()
    assert rec.read_decision_points(path) == records


def test_last_round_trips(tmp_path):
    records = [
        DecisionPointRecord(1, "a", 0, True, 3.0),
        DecisionPointRecord(2, "a", 1, False, 0.0, last=True),
    ]
    path = rec.write_decision_points(tmp_path / "l.mcap", records)
    assert [p.last for p in rec.read_decision_points(path)] == [False, True]
