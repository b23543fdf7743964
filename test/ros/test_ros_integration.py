"""Planner and replay nodes in one process on an rclpy executor, on a recording the test writes:
every carrier deploys exactly its passengers, never at an invalid stage, and the decisions equal
`marsupial-deploy evaluate` on the same observations and seed."""

from __future__ import annotations

import numpy as np
import pytest
from ros_helpers import deployments_of, evaluate_deployments, make_mission, shutdown_executor, spin_until

from marsupial_deploy_ros.io.bags import read_deploy_commands
from marsupial_deploy_ros.nodes.decision_point_replay import DecisionPointReplay
from marsupial_deploy_ros.nodes.deploy_planner import DeployPlanner


def run_in_process(ctx, mission, tmp_path, planner_params, replay_params=None, multi=False):
    """Spin both nodes until the replay is done; return (replay node, planner node)."""
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

    planner = DeployPlanner(
        {"scenario": str(mission["scenario"]), "stage_timeout": 20.0, **planner_params}, context=ctx
    )
    replay = DecisionPointReplay(
        {
            "bag": str(mission["bag"]),
            "output": str(tmp_path / "commands.mcap"),
            "wait_for_subscribers": 10.0,
            **(replay_params or {}),
        },
        context=ctx,
    )
    executor = (MultiThreadedExecutor if multi else SingleThreadedExecutor)(context=ctx)
    executor.add_node(planner)
    executor.add_node(replay)
    try:
        assert spin_until(executor, lambda: replay.done, timeout=120.0), "replay did not finish"
    finally:
        shutdown_executor(executor)
        replay.destroy_node()
        planner.destroy_node()
    return replay, planner


def check_mission(mission, dep):
    """Exactly the payload deployed, only at valid stages."""
    assert dep.sum(axis=1).tolist() == mission["passengers"].tolist()
    assert not np.any(dep & ~mission["valid"])


@pytest.mark.parametrize(
    ("algorithm", "iterations", "seed", "multi"),
    [("ssap", None, 3, False), ("mcts_ssap", 300, 5, False), ("mcts_random", 200, 2, True)],
)
def test_lockstep_replay_matches_evaluate(ros_context, tmp_path, algorithm, iterations, seed, multi):
    mission = make_mission(tmp_path)
    params = {"algorithm": algorithm, "seed": seed}
    if iterations:
        params["iterations"] = iterations
    replay, planner = run_in_process(ros_context, mission, tmp_path, params, multi=multi)
    assert replay.exit_code == 0, replay.summary
    recorded = read_deploy_commands(tmp_path / "commands.mcap")
    # one command per carrier per stage, recorded in the output bag
    assert sorted((r.carrier_id, r.stage) for r in recorded) == sorted(
        (c, j) for c in mission["carriers"] for j in range(mission["stages"])
    )
    dep = deployments_of(recorded, mission["carriers"], mission["stages"])
    check_mission(mission, dep)
    np.testing.assert_array_equal(dep, planner.coordinator.deployments)
    expected = evaluate_deployments(mission["scenario"], algorithm, seed, tmp_path, iterations)
    np.testing.assert_array_equal(dep, expected)
    assert all(r.algorithm == algorithm for r in recorded)


def test_clock_mode_as_fast_as_possible(ros_context, tmp_path):
    """rate 0: every point published at once; the planner still decides each stage once."""
    mission = make_mission(
        tmp_path, carriers=("a", "b", "c", "d"), stages=12, passengers=(3, 2, 1, 4), seed=4
    )
    replay, _planner = run_in_process(
        ros_context, mission, tmp_path, {"algorithm": "ssap", "seed": 0}, {"mode": "clock", "rate": 0.0}
    )
    assert replay.exit_code == 0, replay.summary
    assert replay.published == len(mission["records"])
    dep = deployments_of(replay.commands(), mission["carriers"], mission["stages"])
    check_mission(mission, dep)
    np.testing.assert_array_equal(dep, evaluate_deployments(mission["scenario"], "ssap", 0, tmp_path))


def test_clock_mode_recorded_clock(ros_context, tmp_path):
    """rate 4 on 0.1 s stages: paced playback, same decisions as evaluate."""
    mission = make_mission(tmp_path, stages=5, passengers=(1, 2, 1))
    replay, _planner = run_in_process(
        ros_context, mission, tmp_path, {"algorithm": "ssap", "seed": 1}, {"mode": "clock", "rate": 4.0}
    )
    assert replay.exit_code == 0, replay.summary
    dep = deployments_of(replay.commands(), mission["carriers"], mission["stages"])
    np.testing.assert_array_equal(dep, evaluate_deployments(mission["scenario"], "ssap", 1, tmp_path))


def test_sqlite3_recording(ros_context, tmp_path):
    mission = make_mission(tmp_path, storage="sqlite3")
    replay, _planner = run_in_process(ros_context, mission, tmp_path, {"algorithm": "ssap", "seed": 0})
    assert replay.exit_code == 0, replay.summary
    dep = deployments_of(replay.commands(), mission["carriers"], mission["stages"])
    check_mission(mission, dep)


def test_start_stage_plays_only_later_stages(ros_context, tmp_path):
    """start_stage 2: no point of stages 0-1 is sent; every passenger still goes at stages >= 2."""
    mission = make_mission(tmp_path, stages=7, passengers=(2, 2, 1))
    replay, planner = run_in_process(
        ros_context, mission, tmp_path, {"algorithm": "ssap", "seed": 0}, {"start_stage": 2}
    )
    assert replay.exit_code == 0, replay.summary
    assert replay.published == sum(1 for r in mission["records"] if r.stage >= 2)
    dep = planner.coordinator.deployments
    assert not dep[:, :2].any()
    assert dep.sum(axis=1).tolist() == mission["passengers"].tolist()
    assert not np.any(dep & ~mission["valid"])
