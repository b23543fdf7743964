"""carrier_planner in process: descriptors, hybrid mode through its topics (a central command in
time followed, none in time: local and announced, a late one ignored), a bad parameter's one line."""

from __future__ import annotations

import json

import pytest

pytestmark = pytest.mark.ros

PARAMS = {
    "carrier_ids": ["a", "b"],
    "passengers": [1, 1],
    "num_stages": 4,
    "overlaps": json.dumps([[["a", 1], ["b", 1]]]),
    "seed": 2,
    "iterations": 16,
    "command_deadline": 0.3,
    "fleet_period": 0.0,
}


def test_hybrid_mode_through_the_topics(ros_context):
    from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand, FleetState
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from marsupial_deploy_ros.io.messages import (
        DecisionPointRecord,
        DeployCommandRecord,
        command_from_msg,
        fill_command,
        fill_point,
        fleet_state_from_msg,
    )
    from marsupial_deploy_ros.nodes.carrier_planner import CarrierPlanner
    from marsupial_deploy_ros.nodes.common import qos_commands, qos_fleet, qos_points

    planner = CarrierPlanner(PARAMS, context=ros_context, namespace="/a")
    test = Node("hybrid_test", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(planner)
    executor.add_node(test)
    commands, states = [], []
    test.create_subscription(
        DeployCommand, "/a/deploy_command", lambda m: commands.append(command_from_msg(m)), qos_commands(4)
    )
    test.create_subscription(
        FleetState, "/fleet/state", lambda m: states.append(fleet_state_from_msg(m)), qos_fleet(2)
    )
    points = test.create_publisher(DecisionPoint, "/a/decision_point", qos_points(4))
    central = test.create_publisher(DeployCommand, "/a/central_command", qos_commands(4))

    def spin_until(done, timeout=20.0):
        import time

        end = time.monotonic() + timeout
        while not done() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        return done()

    def point(stage, value):
        points.publish(
            fill_point(
                DecisionPoint(), DecisionPointRecord(10**9, "a", stage, True, value, passengers_remaining=1)
            )
        )

    def command(stage, deploy):
        record = DeployCommandRecord(10**9, "a", stage, deploy, algorithm="rollout_ssap")
        central.publish(fill_command(DeployCommand(), record))

    try:
        d = planner.describe_parameter("command_deadline")
        assert d.read_only and d.floating_point_range[0].to_value == 3600.0
        assert planner.carrier_id == "a"
        assert spin_until(lambda: points.get_subscription_count() and central.get_subscription_count())
        assert spin_until(
            lambda: test.count_publishers("/fleet/state") and test.count_publishers("/a/deploy_command")
        )
        # stage 0: the central command comes first, then the point: followed (not local)
        command(0, False)
        spin_until(lambda: planner.book.counters["central"] == 1)
        point(0, 2.0)
        assert spin_until(lambda: len(commands) == 1 and len(states) == 1)
        assert (commands[0].stage, commands[0].deploy, commands[0].algorithm) == (0, False, "rollout_ssap")
        assert (states[0].stage, states[0].local, states[0].value) == (0, False, 2.0)
        # stage 1: no central command within the deadline: decided locally (50 beats any threshold)
        point(1, 50.0)
        assert spin_until(lambda: len(commands) == 2 and len(states) == 2)
        assert (commands[1].stage, commands[1].deploy, commands[1].algorithm) == (1, True, "dec_rollout")
        s = states[1]
        assert (s.carrier_id, s.mission, s.stage, s.deploy, s.local) == ("a", 1, 1, True, True)
        assert (s.passengers_remaining, s.deployed_stages, len(s.intent)) == (0, (1,), 4)
        assert all(q == 0.0 for q in s.intent)  # nothing left to deploy
        # the late central command for stage 1 is ignored: no second command, still one deployment
        command(1, False)
        assert spin_until(lambda: planner.book.counters["central_late"] == 1)
        # stage 2: a command to deploy with no passenger left is refused (and announced as local)
        point(2, 9.0)
        command(2, True)
        assert spin_until(lambda: len(commands) == 3)
        assert commands[2].deploy is False and states[-1].local
        assert [c.stage for c in commands] == [0, 1, 2] and sum(c.deploy for c in commands) == 1
    finally:
        executor.shutdown()
        test.destroy_node()
        planner.destroy_node()


def test_a_bad_parameter_is_one_line_naming_it(ros_context):
    """The console script prints this line and exits 2 (nodes.common.run_node, as for every node)."""
    from marsupial_deploy_ros.mission.errors import MissionError
    from marsupial_deploy_ros.nodes.carrier_planner import CarrierPlanner

    with pytest.raises(MissionError, match=r"^carrier_id: 'zz' is not one of carrier_ids \(a, b\)$"):
        CarrierPlanner({**PARAMS, "autostart": False}, context=ros_context, namespace="/zz")
    with pytest.raises(MissionError, match=r"^parameter 'fleet_topic': ' ' is not a topic name$"):
        CarrierPlanner({**PARAMS, "fleet_topic": " "}, context=ros_context, namespace="/a")


@pytest.mark.parametrize(
    ("name", "topic", "line"),
    [
        ("fleet_topic", "a//b", "parameter 'fleet_topic': 'a//b' is not a topic name"),
        (
            "fleet_inbox_topic",
            "9x",
            "parameter 'fleet_inbox_topic': '9x' is not a topic name ('' = fleet_topic)",
        ),
        ("central_command_topic", "a b", "parameter 'central_command_topic': 'a b' is not a topic name"),
    ],
)
def test_a_topic_rclpy_would_refuse_is_one_line_naming_it(ros_context, name, topic, line):
    # was: "configure failed" (rclpy's InvalidTopicName inside on_configure), naming no parameter
    from marsupial_deploy_ros.mission.errors import MissionError
    from marsupial_deploy_ros.nodes.carrier_planner import CarrierPlanner

    with pytest.raises(MissionError) as err:
        CarrierPlanner({**PARAMS, name: topic}, context=ros_context, namespace="/a")
    assert str(err.value) == line


def test_parameter_table_is_current():
    """docs/decentralized.md holds the table the schema writes (parameter_docs regenerates it)."""
    from marsupial_deploy_ros.nodes.parameter_docs import DOC, render

    doc = DOC.parent / "decentralized.md"
    text = doc.read_text()
    assert "<!-- parameters: carrier_planner -->" in text
    assert render(text) == text, f"run python -m marsupial_deploy_ros.nodes.parameter_docs {doc}"


def test_relay_parameters_are_checked(ros_context):
    from marsupial_deploy_ros.mission.errors import MissionError
    from marsupial_deploy_ros.nodes.fleet_relay import LossyRelay

    base = {"carrier_ids": ["a", "b"], "num_stages": 4}
    with pytest.raises(MissionError, match=r"^parameter 'comms': comms.loss: must be in \[0, 1\], got 2"):
        LossyRelay({**base, "comms": "loss=2"}, context=ros_context)
    with pytest.raises(MissionError, match="parameter 'num_stages'"):
        LossyRelay({**base, "num_stages": 0}, context=ros_context)
    relay = LossyRelay({**base, "comms": "loss=0.5"}, context=ros_context)
    try:
        assert relay.describe_parameter("comms").read_only is False
        from rclpy.parameter import Parameter

        bad = relay.set_parameters([Parameter("comms", value="delay=-1")])[0]
        assert not bad.successful and "comms.delay" in bad.reason
        assert relay.set_parameters([Parameter("comms", value="loss=1")])[0].successful
        assert relay.comms.default.loss == 1.0
    finally:
        relay.destroy_node()
