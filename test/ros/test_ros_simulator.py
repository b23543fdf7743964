"""carrier_simulator: a live mission with the planner node in one process (the world itself:
test/mission/test_world.py)."""

from __future__ import annotations

import numpy as np
from ros_helpers import spin_until

from marsupial_deploy_ros.nodes.carrier_simulator import CarrierSimulator
from marsupial_deploy_ros.nodes.deploy_planner import DeployPlanner


def test_live_mission_with_planner(ros_context):
    from rclpy.executors import SingleThreadedExecutor

    ids = ["s0", "s1"]
    sim = CarrierSimulator(
        {
            "carrier_ids": ids,
            "passengers": [2, 1],
            "num_stages": 5,
            "seed": 3,
            "period": 10.0,
            "start_delay": 0.3,
        },
        context=ros_context,
    )
    planner = DeployPlanner(
        {
            "carrier_ids": ids,
            "passengers": [2, 1],
            "num_stages": 5,
            "algorithm": "ssap",
            "prior": "poisson:lam=4",
            "conflict_radius": 2.0,
        },
        context=ros_context,
    )
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    ex.add_node(planner)
    try:
        assert spin_until(ex, lambda: sim.done, 60)
    finally:
        ex.shutdown()
        sim.destroy_node()
        planner.destroy_node()
    assert sim.remaining == {"s0": 0, "s1": 0}
    assert planner.coordinator.finished
    dep = planner.coordinator.deployments
    assert dep.sum(axis=1).tolist() == [2, 1]
    assert {k for k, v in sim.deployments.items() if v} == {
        (ids[c], int(j)) for c, j in zip(*np.nonzero(dep), strict=True)
    }


def test_stage_0_waits_for_the_planner_and_goes_out_once_it_subscribed(ros_context):
    from marsupial_deploy_msgs.msg import DecisionPoint
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from marsupial_deploy_ros.nodes.common import qos_points

    sim = CarrierSimulator(
        {"carrier_ids": ["s0", "s1"], "passengers": [1, 1], "num_stages": 3}, context=ros_context
    )
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    probe = Node("late_planner", context=ros_context)
    try:
        assert spin_until(ex, lambda: sim._subscribers.said, 30)  # it said it is waiting ...
        assert sim.stage == -1  # ... and published nothing
        got: list = []
        for c in ("s0", "s1"):
            probe.create_subscription(DecisionPoint, f"/{c}/decision_point", got.append, qos_points(3))
        ex.add_node(probe)
        assert spin_until(ex, lambda: {(m.carrier_id, m.stage) for m in got} == {("s0", 0), ("s1", 0)}, 30)
    finally:
        ex.shutdown()
        probe.destroy_node()
        sim.destroy_node()


def test_without_a_subscriber_stage_0_goes_out_after_start_delay(ros_context):
    from rclpy.executors import SingleThreadedExecutor

    sim = CarrierSimulator(
        {"carrier_ids": ["s0"], "passengers": [1], "num_stages": 3, "start_delay": 0.2}, context=ros_context
    )
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(sim)
    try:
        assert spin_until(ex, lambda: sim.stage == 0, 30)
        assert sim.get_clock().now().nanoseconds * 1e-9 - sim._subscribers.start >= 0.2
    finally:
        ex.shutdown()
        sim.destroy_node()
