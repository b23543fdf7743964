"""Message conversion between rclpy messages, recording records and mission types, and CDR
compatibility of the rosidl-built interfaces with the rosbags registration of the same .msg."""

from __future__ import annotations

import math

from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand
from rclpy.serialization import deserialize_message, serialize_message

from marsupial_deploy_ros.io import messages as rec
from marsupial_deploy_ros.io.messages import DecisionPointRecord
from marsupial_deploy_ros.mission.coordinator import CommandOut
from marsupial_deploy_ros.nodes.deploy_planner import (
    command_msg,
    command_record,
    point_in_from_msg,
    status_values,
)

POINT = DecisionPointRecord(
    stamp_ns=1_234_567_890_123,
    carrier_id="r2",
    stage=7,
    valid=True,
    value=12.5,
    position=(1.0, -2.5, 0.25),
    passengers_remaining=2,
)
CMD = CommandOut("r2", 7, True, 12.5, 11.0, 40.5, "mcts_ssap")


def test_point_round_trip_through_rclpy_message():
    msg = rec.fill_point(DecisionPoint(), POINT)
    assert msg.header.stamp.sec == 1234 and msg.header.stamp.nanosec == 567_890_123
    assert msg.header.frame_id == "map"
    assert rec.point_from_msg(msg) == POINT


def test_point_in_from_msg():
    p = point_in_from_msg(rec.fill_point(DecisionPoint(), POINT))
    assert (p.carrier_id, p.stage, p.valid, p.value, p.position, p.passengers_remaining, p.stamp_ns) == (
        "r2",
        7,
        True,
        12.5,
        (1.0, -2.5, 0.25),
        2,
        POINT.stamp_ns,
    )


def test_command_msg_fields():
    msg = command_msg(CMD, 5_000_000_001)
    assert isinstance(msg, DeployCommand)
    assert (msg.carrier_id, msg.stage, msg.deploy, msg.value, msg.threshold, msg.expected_reward) == (
        "r2",
        7,
        True,
        12.5,
        11.0,
        40.5,
    )
    assert msg.algorithm == "mcts_ssap" and msg.header.stamp.sec == 5 and msg.header.stamp.nanosec == 1
    assert rec.command_from_msg(msg) == command_record(CMD, 5_000_000_001)


def test_nan_survives_conversion():
    cmd = CommandOut("a", 0, False, math.nan, math.nan, math.nan, "ssap")
    back = rec.command_from_msg(command_msg(cmd, 0))
    assert math.isnan(back.value) and math.isnan(back.threshold) and math.isnan(back.expected_reward)


def test_rclpy_cdr_equals_rosbags_cdr():
    """Bytes rclpy sends are what rosbags reads and writes: the two registrations agree."""
    store = rec.typestore()
    raw = serialize_message(rec.fill_point(DecisionPoint(), POINT))
    assert rec.point_from_msg(store.deserialize_cdr(raw, rec.DECISION_POINT_TYPE)) == POINT
    ours = bytes(store.serialize_cdr(rec.point_message(POINT), rec.DECISION_POINT_TYPE))
    assert len(ours) == len(raw)  # same layout (padding bytes may differ)
    assert rec.point_from_msg(deserialize_message(ours, DecisionPoint)) == POINT
    record = command_record(CMD, 42)
    raw = serialize_message(command_msg(CMD, 42))
    assert rec.command_from_msg(store.deserialize_cdr(raw, rec.DEPLOY_COMMAND_TYPE)) == record
    ours = bytes(store.serialize_cdr(rec.command_message(record), rec.DEPLOY_COMMAND_TYPE))
    assert rec.command_from_msg(deserialize_message(ours, DeployCommand)) == record


def test_status_values_flatten():
    status = {
        "stage": 3,
        "num_stages": 5,
        "finished": False,
        "algorithm": "ssap",
        "carriers": {"a": {"remaining": 1, "deployed_stages": [0], "lost": True}},
        "counters": {"points": 9},
        "rejected": {"value": 2},
        "last_decide_seconds": 0.25,
    }
    pairs = dict(status_values(status))
    assert pairs["stage"] == "3" and pairs["a.remaining"] == "1" and pairs["a.lost"] == "True"
    assert pairs["counters.points"] == "9" and pairs["rejected.value"] == "2"
    assert pairs["last_decide_seconds"] == "0.250000"
