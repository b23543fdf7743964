"""The planner node's /diagnostics and RViz markers, and its handling of bad messages: one
diagnostics entry naming the field, no crash, no deployment beyond the payload."""

from __future__ import annotations

import math

from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand
from ros_helpers import spin_until

from marsupial_deploy_ros.io.messages import DecisionPointRecord, fill_point
from marsupial_deploy_ros.nodes.common import latched_qos, qos_commands, qos_points
from marsupial_deploy_ros.nodes.deploy_planner import DeployPlanner


def test_bad_points_reported_on_diagnostics(ros_context):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from visualization_msgs.msg import MarkerArray

    planner = DeployPlanner(
        {
            "carrier_ids": ["a", "b"],
            "passengers": [1],
            "num_stages": 3,
            "algorithm": "ssap",
            "conflict_radius": 0.0,
            "diagnostics_period": 0.2,
        },
        context=ros_context,
    )
    probe = Node("probe", context=ros_context)
    diagnostics: list = []
    markers: list = []
    commands: list = []
    probe.create_subscription(DiagnosticArray, "/diagnostics", diagnostics.append, 100)
    probe.create_subscription(MarkerArray, "/deploy_planner/markers", markers.append, latched_qos())
    for c in ("a", "b"):
        probe.create_subscription(DeployCommand, f"/{c}/deploy_command", commands.append, qos_commands(3))
    pubs = {
        c: probe.create_publisher(DecisionPoint, f"/{c}/decision_point", qos_points(3)) for c in ("a", "b")
    }
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(planner)
    ex.add_node(probe)
    try:
        assert spin_until(ex, lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 10)

        def send(topic, **kw):
            fields = {"stamp_ns": 0, "carrier_id": topic, "stage": 0, "valid": True, "value": 1.0}
            fields.update(kw)
            pubs[topic].publish(fill_point(DecisionPoint(), DecisionPointRecord(**fields)))

        send("a", carrier_id="b")  # wrong carrier on a's topic: ignored
        send("a", value=math.nan)  # NaN value: a counts invalid at stage 0
        send("b", value=3.0, position=(1.0, 2.0, 0.0))
        assert spin_until(ex, lambda: len(commands) >= 2, 10)
        send("a", stage=9)  # stage >= num_stages: ignored

        def entries():
            return [s for arr in diagnostics for s in arr.status]

        assert spin_until(
            ex,
            lambda: (
                {"deploy_planner: carrier_id", "deploy_planner: value", "deploy_planner: stage"}
                <= {s.name for s in entries()}
            ),
            10,
        ), [s.name for s in entries()]
        value_entry = next(s for s in entries() if s.name == "deploy_planner: value")
        assert value_entry.hardware_id == "a" and "nan" in value_entry.message
        assert spin_until(ex, lambda: any(s.name == "deploy_planner: mission" for s in entries()), 5)
        stage0 = {c.carrier_id: c for c in commands if c.stage == 0}
        assert not stage0["a"].deploy  # invalid: never deployed
        assert spin_until(ex, lambda: bool(markers), 5)
        ns = {m.ns for arr in markers for m in arr.markers}
        assert "decision_points" in ns
        assert planner.coordinator.stage == 1
        # diagnostic_updater habit: each period's array repeats every entry, not only the mission's
        diagnostics.clear()
        wanted = {"deploy_planner: mission", "deploy_planner: value", "deploy_planner: carrier_id"}
        assert spin_until(ex, lambda: any(wanted <= {s.name for s in arr.status} for arr in diagnostics), 5)
        periodic = next(arr for arr in diagnostics if wanted <= {s.name for s in arr.status})
        value_entry = next(s for s in periodic.status if s.name == "deploy_planner: value")
        assert (
            value_entry.level == value_entry.WARN
            and dict((v.key, v.value) for v in value_entry.values)["count"] == "1"
        )
    finally:
        ex.shutdown()
        probe.destroy_node()
        planner.destroy_node()


def test_a_planner_without_points_warns_on_diagnostics_and_is_ok_again_when_one_comes(ros_context):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    planner = DeployPlanner(
        {
            "carrier_ids": ["a", "b"],
            "passengers": [1],
            "num_stages": 3,
            "algorithm": "ssap",
            "diagnostics_period": 0.05,
            "silence_timeout": 0.2,
        },
        context=ros_context,
    )
    probe = Node("probe", context=ros_context)
    entries: list = []

    def on_diagnostics(array) -> None:
        entries.extend(s for s in array.status if s.name == "deploy_planner: decision points")

    probe.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 100)
    point = probe.create_publisher(DecisionPoint, "/a/decision_point", qos_points(3))
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(planner)
    ex.add_node(probe)
    try:
        assert spin_until(ex, lambda: any(s.level == DiagnosticStatus.WARN for s in entries), 30)
        warn = next(s for s in entries if s.level == DiagnosticStatus.WARN)
        assert warn.message.startswith("no decision point for ") and "at stage 0" in warn.message
        assert "waiting on a/decision_point, b/decision_point" in warn.message
        values = {v.key: v.value for v in warn.values}
        assert float(values["silent_for"]) > 0.2 and values["silence_timeout"] == "0.2"
        assert values["last_point_a"] == values["last_point_b"] == "never"
        assert spin_until(ex, lambda: point.get_subscription_count() > 0, 10)
        entries.clear()
        record = DecisionPointRecord(stamp_ns=0, carrier_id="a", stage=0, valid=True, value=1.0)
        point.publish(fill_point(DecisionPoint(), record))
        # the point ends the silence: the OK entry goes out at once (not only at the next period)
        assert spin_until(ex, lambda: any(s.level == DiagnosticStatus.OK for s in entries), 30)
        ok = next(s for s in entries if s.level == DiagnosticStatus.OK)
        assert {v.key: v.value for v in ok.values}["last_point_b"] == "never"
        assert {v.key: v.value for v in ok.values}["last_point_a"] != "never"
        # no point for the next silence_timeout either: WARN again (the silence counts from the point)
        assert spin_until(ex, lambda: entries[-1].level == DiagnosticStatus.WARN if entries else False, 30)
    finally:
        ex.shutdown()
        probe.destroy_node()
        planner.destroy_node()
