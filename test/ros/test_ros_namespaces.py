"""Namespaces and remaps: two fleets on one domain run two missions without crosstalk, and every
node's names follow its namespace and remaps."""

from __future__ import annotations

import numpy as np
from ros_helpers import deployments_of, evaluate_deployments, make_mission, spin_until

from marsupial_deploy_ros.nodes.carrier_simulator import CarrierSimulator
from marsupial_deploy_ros.nodes.decision_point_replay import DecisionPointReplay
from marsupial_deploy_ros.nodes.deploy_planner import DeployPlanner


def test_two_namespaced_fleets_without_crosstalk(ros_context, tmp_path):
    """Same carrier ids, different observations, /fleet_a and /fleet_b: each planner sees only
    its fleet's points and decides as evaluate does on its own scenario."""
    from rclpy.executors import SingleThreadedExecutor

    fleets = {}
    for name, seed, passengers in (("fleet_a", 11, (2, 2, 1)), ("fleet_b", 29, (1, 1, 2))):
        d = tmp_path / name
        d.mkdir()
        fleets[name] = (d, make_mission(d, seed=seed, passengers=passengers))
    assert not np.array_equal(fleets["fleet_a"][1]["values"], fleets["fleet_b"][1]["values"], equal_nan=True)
    executor = SingleThreadedExecutor(context=ros_context)
    nodes = {}
    try:
        for name, (d, mission) in fleets.items():
            planner = DeployPlanner(
                {"scenario": str(mission["scenario"]), "algorithm": "ssap", "seed": 2, "stage_timeout": 30.0},
                context=ros_context,
                namespace=f"/{name}",
            )
            replay = DecisionPointReplay(
                {"bag": str(mission["bag"]), "output": str(d / "commands.mcap")},
                context=ros_context,
                namespace=f"/{name}",
            )
            nodes[name] = (planner, replay)
            executor.add_node(planner)
            executor.add_node(replay)
        assert spin_until(executor, lambda: all(r.done for _p, r in nodes.values()), 120)
        for name, (d, mission) in fleets.items():
            planner, replay = nodes[name]
            assert replay.exit_code == 0, replay.summary
            assert replay.unexpected == 0
            assert planner.coordinator.counters["points"] == len(
                mission["records"]
            )  # none of the other fleet's
            dep = deployments_of(replay.commands(), mission["carriers"], mission["stages"])
            np.testing.assert_array_equal(dep, evaluate_deployments(mission["scenario"], "ssap", 2, d))
            topics = dict(planner.get_topic_names_and_types())
            assert (
                f"/{name}/a/decision_point" in topics and f"/{name}/deploy_planner/mission_status" in topics
            )
    finally:
        executor.shutdown()
        for planner, replay in nodes.values():
            replay.destroy_node()
            planner.destroy_node()


def test_every_node_follows_namespace_and_remaps(ros_context, tmp_path):
    """Resolved names: relative topics under the namespace, ~/ under the node, remaps applied,
    /diagnostics and /clock absolute."""
    mission = make_mission(tmp_path)
    remap = ["--ros-args", "-r", "a/decision_point:=/robots/a/points", "-r", "b/deploy_command:=cmd_b"]
    planner = DeployPlanner(
        {"scenario": str(mission["scenario"]), "algorithm": "ssap"},
        context=ros_context,
        namespace="/ns",
        cli_args=remap,
    )
    replay = DecisionPointReplay(
        {"bag": str(mission["bag"]), "mode": "clock"}, context=ros_context, namespace="/ns", cli_args=remap
    )
    sim = CarrierSimulator(
        {"carrier_ids": ["a", "b"], "passengers": [1]}, context=ros_context, namespace="/sim", cli_args=remap
    )
    try:

        def names(node, kind):
            get = (
                node.get_publisher_names_and_types_by_node
                if kind == "pub"
                else node.get_subscriber_names_and_types_by_node
            )
            return {n for n, _t in get(node.get_name(), node.get_namespace())}

        assert spin_until_names(planner, names)
        planner_pubs, planner_subs = names(planner, "pub"), names(planner, "sub")
        assert {"/ns/cmd_b", "/ns/a/deploy_command", "/ns/c/deploy_command"} <= planner_pubs
        assert {
            "/ns/deploy_planner/mission_status",
            "/ns/deploy_planner/markers",
            "/diagnostics",
        } <= planner_pubs
        assert {"/robots/a/points", "/ns/b/decision_point", "/ns/c/decision_point"} <= planner_subs
        services = {n for n, _t in planner.get_service_names_and_types_by_node("deploy_planner", "/ns")}
        assert {"/ns/deploy_planner/reset_mission", "/ns/deploy_planner/get_thresholds"} <= services
        assert "/ns/deploy_planner/change_state" in services
        assert {"/robots/a/points", "/ns/b/decision_point", "/clock"} <= names(replay, "pub")
        assert {"/ns/cmd_b", "/ns/a/deploy_command"} <= names(replay, "sub")
        assert {"/robots/a/points", "/sim/b/decision_point"} <= names(sim, "pub")
        assert {"/sim/cmd_b", "/sim/a/deploy_command"} <= names(sim, "sub")
    finally:
        sim.destroy_node()
        replay.destroy_node()
        planner.destroy_node()


def spin_until_names(node, names, timeout: float = 10.0) -> bool:
    """The graph lists the node's own endpoints (they are local: no spinning needed, only time)."""
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if names(node, "pub") and names(node, "sub"):
            return True
        time.sleep(0.05)
    return False
