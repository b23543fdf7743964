"""The planner node with an uncertain prior: decisions equal `evaluate` on the same recording, and the
posterior is written to prior_out at mission end."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from ros_helpers import deployments_of, evaluate_deployments, make_mission
from test_ros_integration import check_mission, run_in_process

from marsupial_deploy_ros.io.bags import read_deploy_commands
from marsupial_deploy_ros.planning.learning import uncertain_from_spec


@pytest.mark.parametrize(
    ("algorithm", "prior"),
    [
        ("ssap", {"family": "poisson_gamma", "shape": 2.0, "rate": 1.0}),
        ("rollout_ssap", {"family": "poisson_gamma", "shape": 2.0, "rate": 1.0}),
        # refitted between decision points (the node prepares the next stage once its commands are out)
        ("ssap", {"family": "cmp_refit", "lam": 2.0, "nu": 1.0, "weight": 3.0}),
    ],
)
def test_learning_node_matches_evaluate_and_writes_the_posterior(ros_context, tmp_path, algorithm, prior):
    mission = make_mission(tmp_path, prior=prior)
    out = tmp_path / "posterior.yaml"
    params = {"algorithm": algorithm, "seed": 2, "prior_out": str(out)}
    replay, _planner = run_in_process(ros_context, mission, tmp_path, params)
    assert replay.exit_code == 0, replay.summary
    dep = deployments_of(
        read_deploy_commands(tmp_path / "commands.mcap"), mission["carriers"], mission["stages"]
    )
    check_mission(mission, dep)
    np.testing.assert_array_equal(dep, evaluate_deployments(mission["scenario"], algorithm, 2, tmp_path))
    seen = mission["values"][~np.isnan(mission["values"])]
    assert yaml.safe_load(out.read_text()) == uncertain_from_spec(prior).posterior(seen).to_spec()


def test_decision_point_last_reaches_the_coordinator():
    from marsupial_deploy_msgs.msg import DecisionPoint

    from marsupial_deploy_ros.nodes.deploy_planner import point_in_from_msg

    msg = DecisionPoint(carrier_id="a", stage=3, valid=False, last=True)
    assert point_in_from_msg(msg).last is True
    assert point_in_from_msg(DecisionPoint(carrier_id="a", stage=3)).last is False


def test_a_point_arriving_while_the_node_prepares_is_decided_as_evaluate(ros_context, tmp_path):
    """The node prepares in steps between executor rounds: the points of a stage that come while the
    stage is being prepared are taken between two steps and decided without it, the same as
    `evaluate`; the overtaken preparation stops. Odd stages come mid-preparation (a few steps run),
    even ones once it is done; the first stage is prepared at activation."""
    import rclpy
    from geometry_msgs.msg import Point
    from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand
    from rclpy.executors import SingleThreadedExecutor
    from ros_helpers import spin_until

    from marsupial_deploy_ros.nodes.common import command_topic, point_topic, qos_commands, qos_points
    from marsupial_deploy_ros.nodes.deploy_planner import DeployPlanner

    prior = {"family": "cmp_refit", "lam": 4.0, "nu": 1.0, "weight": 3.0}
    mission = make_mission(tmp_path, prior=prior)
    carriers, stages = mission["carriers"], mission["stages"]
    planner = DeployPlanner(
        {"scenario": str(mission["scenario"]), "algorithm": "ssap", "seed": 2, "stage_timeout": 1000.0},
        context=ros_context,
    )
    fleet = rclpy.create_node("fleet", context=ros_context)
    qos = qos_points(stages, len(carriers))
    pubs = {cid: fleet.create_publisher(DecisionPoint, point_topic(cid), qos) for cid in carriers}
    heard: list = []  # the fleet's own copy of its points: delivered to the planner's reader as well
    commands: list = []
    for cid in carriers:
        fleet.create_subscription(DecisionPoint, point_topic(cid), heard.append, qos)
        fleet.create_subscription(DeployCommand, command_topic(cid), commands.append, qos_commands(stages))
    nodes, talk = SingleThreadedExecutor(context=ros_context), SingleThreadedExecutor(context=ros_context)
    nodes.add_node(planner)
    talk.add_node(fleet)
    coord = planner.coordinator
    try:
        assert spin_until(nodes, lambda: all(p.get_subscription_count() == 2 for p in pubs.values()))
        assert spin_until(nodes, lambda: not planner.preparing)
        assert coord.stage == 0 and len(coord.prepare_seconds) == 1  # the first stage, at activation
        by_stage = [[r for r in mission["records"] if r.stage == j] for j in range(stages)]
        for j, records in enumerate(by_stage):
            if j % 2:
                for _ in range(3):
                    nodes.spin_once(timeout_sec=1.0)
                assert planner.preparing, j  # under way
            else:
                assert spin_until(nodes, lambda: not planner.preparing), j
            for r in records:
                pubs[r.carrier_id].publish(
                    DecisionPoint(
                        carrier_id=r.carrier_id,
                        stage=r.stage,
                        valid=r.valid,
                        value=r.value,
                        position=Point(x=r.position[0], y=r.position[1], z=r.position[2]),
                        passengers_remaining=r.passengers_remaining,
                    )
                )
            want = len(heard) + len(records)
            assert spin_until(talk, lambda want=want: len(heard) >= want)
            assert spin_until(nodes, lambda j=j: coord.stage > j) and coord.stage == j + 1
        assert spin_until(nodes, lambda: not planner.preparing)  # the overtaken one stops at its next step
        due = {(cid, j) for c, cid in enumerate(carriers) for j in range(stages) if mission["valid"][c, j]}
        assert spin_until(talk, lambda: due <= {(m.carrier_id, m.stage) for m in commands})
    finally:
        nodes.shutdown()
        talk.shutdown()
        fleet.destroy_node()
        planner.destroy_node()
    from marsupial_deploy_ros.nodes.deploy_planner import mission_entry

    values = {kv.key: kv.value for kv in mission_entry(coord, "active", 1, None).values}
    assert values["preparations"] == str(stages // 2) and values["prepares_stopped"] == str(stages // 2)
    assert float(values["last_prepare_seconds"]) == pytest.approx(coord.prepare_seconds[-1], abs=1e-6)
    assert coord.prepares_stopped == stages // 2  # every odd stage overtook its preparation
    assert len(coord.prepare_seconds) == stages // 2  # every even stage's (the first at activation)
    dep = deployments_of(commands, carriers, stages)
    check_mission(mission, dep)
    np.testing.assert_array_equal(dep, evaluate_deployments(mission["scenario"], "ssap", 2, tmp_path))
