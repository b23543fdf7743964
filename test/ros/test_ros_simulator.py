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
