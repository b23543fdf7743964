"""Random horizons through ROS: the planner node with a hazard decides as `evaluate` does on the same
seed and horizon ends, a `last` point ends a carrier's mission (nothing more deployed, its passengers
reported aboard in the mission status, not lost), the replay marks each carrier's final recorded
point `last`, and a restarted learning planner resumes from its journal with the same posterior."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from marsupial_deploy_msgs.msg import MissionStatus
from ros_helpers import deployments_of, spin_until

from marsupial_deploy_ros.demo import write_scenario
from marsupial_deploy_ros.experiments.sweep import evaluate
from marsupial_deploy_ros.io.bags import read_deploy_commands, write_decision_points
from marsupial_deploy_ros.io.messages import DecisionPointRecord
from marsupial_deploy_ros.io.specs import load_scenario
from marsupial_deploy_ros.nodes.common import latched_qos
from marsupial_deploy_ros.nodes.decision_point_replay import DecisionPointReplay, load_plan, replay_config
from marsupial_deploy_ros.nodes.deploy_planner import DeployPlanner
from marsupial_deploy_ros.planning.learning import poisson_gamma

CARRIERS = ("a", "b", "c")
STAGES = 6
PASSENGERS = (2, 2, 1)
END_A = 1  # the last stage carrier a reaches: its recording ends with an invalid point at END_A + 1
HAZARD = 0.2  # with these values every planner below decides otherwise without it


def horizon_mission(tmp_path: Path, prior: dict, learning: str = "carrier", hazard: float = HAZARD) -> dict:
    """Every stage valid; carrier a's recording stops after an invalid point at stage END_A + 1 (its
    mission has ended: the replay marks that final point `last`), the others play all stages.
    The scenario holds the same values (a's unreached ones too), positions and a hazard."""
    rng = np.random.default_rng(3)
    values = rng.poisson(4.0, size=(len(CARRIERS), STAGES)).astype(float)
    values[0, : END_A + 1] = [1.0, 0.0]  # low: carrier a keeps both passengers until its mission ends
    positions = np.zeros((len(CARRIERS), STAGES, 3))
    for c in range(len(CARRIERS)):
        positions[c, :, 0] = np.arange(STAGES) * 3.0
        positions[c, :, 1] = np.where(np.arange(STAGES) % 2 == 0, 1.5 * c, 10.0 * c)
    records = []
    for j in range(STAGES):
        for c, cid in enumerate(CARRIERS):
            if c == 0 and j > END_A + 1:
                continue
            valid = not (c == 0 and j == END_A + 1)
            records.append(
                DecisionPointRecord(
                    stamp_ns=10**18 + j * 10**8 + c * 10**6,
                    carrier_id=cid,
                    stage=j,
                    valid=valid,
                    value=float(values[c, j]) if valid else 0.0,
                    position=tuple(float(v) for v in positions[c, j]),
                    passengers_remaining=PASSENGERS[c],
                )
            )
    bag = write_decision_points(tmp_path / "mission.mcap", records)
    scenario = {
        "name": "horizon_mission",
        "carriers": list(CARRIERS),
        "passengers": dict(zip(CARRIERS, PASSENGERS, strict=True)),
        "stages": STAGES,
        "prior": prior,
        "hazard": hazard,
        "learning": learning,
        "conflict_radius": 2.0,
        "positions": {cid: positions[c].tolist() for c, cid in enumerate(CARRIERS)},
        "observations": {cid: [int(v) for v in values[c]] for c, cid in enumerate(CARRIERS)},
    }
    path = tmp_path / f"mission_h{hazard:g}.yaml"
    write_scenario(path, scenario, "horizon test mission")
    return {"bag": bag, "scenario": path, "values": values}


def reference(mission: dict, algorithm: str, seed: int) -> np.ndarray:
    """`evaluate`'s deployments on the mission's values with carrier a's horizon ending at END_A."""
    problem = load_scenario(mission["scenario"]).problem
    ends = [np.array([END_A, STAGES - 1, STAGES - 1])]
    result = evaluate(problem, algorithm, [mission["values"]], seed=seed, ends=ends)
    return result.trials[0].deployments


def replay_node(ctx, mission: dict, tmp_path: Path, **extra) -> DecisionPointReplay:
    params = {
        "bag": str(mission["bag"]),
        "output": str(tmp_path / "commands.mcap"),
        "wait_for_subscribers": 10.0,
    }
    return DecisionPointReplay({**params, **extra}, context=ctx)


def status_listener(ctx, statuses: list):
    from rclpy.node import Node

    node = Node("status_listener", context=ctx)
    node.create_subscription(MissionStatus, "/deploy_planner/mission_status", statuses.append, latched_qos())
    return node


def played(tmp_path: Path) -> np.ndarray:
    return deployments_of(read_deploy_commands(tmp_path / "commands.mcap"), CARRIERS, STAGES)


def check_ended_carrier(dep: np.ndarray, status: MissionStatus) -> None:
    """Carrier a deployed nothing after its end; its passengers are reported aboard, not lost."""
    assert not dep[0, END_A + 1 :].any()
    assert dep[1:].sum(axis=1).tolist() == list(PASSENGERS[1:])
    a = next(c for c in status.carriers if c.carrier_id == "a")
    assert status.finished
    assert a.ended and not a.lost
    assert a.passengers_remaining == PASSENGERS[0] - int(dep[0].sum()) == 2
    # b and c end with their final stage (the replay marks it `last` too), every passenger deployed
    assert all(c.ended and c.passengers_remaining == 0 for c in status.carriers if c.carrier_id != "a")


def test_replay_marks_each_carriers_final_point_last(tmp_path):
    mission = horizon_mission(tmp_path, {"family": "poisson", "lam": 4.0})
    for start in (0, 3):
        plan = load_plan(replay_config({"bag": str(mission["bag"]), "start_stage": start}))
        marked = {(r.carrier_id, r.stage) for r in plan.points if r.last}
        final = {("a", END_A + 1), ("b", STAGES - 1), ("c", STAGES - 1)}
        assert marked == {(c, j) for c, j in final if j >= start}
        assert all(r.stage >= start for r in plan.points)
    unmarked = load_plan(replay_config({"bag": str(mission["bag"]), "mark_last": False}))
    assert not any(r.last for r in unmarked.points)


@pytest.mark.parametrize(
    ("algorithm", "seed", "mode"), [("ssap", 3, "parameters"), ("rollout_ssap", 4, "scenario")]
)
def test_hazard_planner_matches_evaluate_and_last_ends_the_mission(
    ros_context, tmp_path, algorithm, seed, mode
):
    from rclpy.executors import SingleThreadedExecutor

    mission = horizon_mission(tmp_path, {"family": "poisson", "lam": 4.0})
    if mode == "parameters":  # the node's own hazard parameter, no scenario
        params = {
            "carrier_ids": list(CARRIERS),
            "passengers": list(PASSENGERS),
            "num_stages": STAGES,
            "prior": "poisson:lam=4",
            "conflict_radius": 2.0,
            "hazard": str(HAZARD),
        }
    else:
        params = {"scenario": str(mission["scenario"])}
    planner = DeployPlanner(
        {**params, "algorithm": algorithm, "seed": seed, "stage_timeout": 20.0}, context=ros_context
    )
    replay = replay_node(ros_context, mission, tmp_path)
    statuses: list[MissionStatus] = []
    listener = status_listener(ros_context, statuses)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (planner, replay, listener):
        executor.add_node(node)
    try:
        assert spin_until(executor, lambda: replay.done, timeout=120.0), "replay did not finish"
        assert spin_until(executor, lambda: bool(statuses) and statuses[-1].finished, timeout=10.0)
    finally:
        executor.shutdown()
        for node in (replay, planner, listener):
            node.destroy_node()
    assert replay.exit_code == 0, replay.summary
    dep = played(tmp_path)
    np.testing.assert_array_equal(dep, reference(mission, algorithm, seed))
    check_ended_carrier(dep, statuses[-1])
    known_horizon = horizon_mission(tmp_path, {"family": "poisson", "lam": 4.0}, hazard=0.0)
    assert (dep != reference(known_horizon, algorithm, seed)).any()  # the hazard changed decisions


def test_restarted_learning_planner_resumes_with_the_same_posterior(ros_context, tmp_path):
    """The planner is destroyed mid-mission; a new one on the same journal has the posterior the first
    had, finishes the mission as `evaluate` decides it, and ends with the whole mission's posterior."""
    from rclpy.executors import SingleThreadedExecutor

    prior = {"family": "poisson_gamma", "shape": 2.0, "rate": 1.0}
    mission = horizon_mission(tmp_path, prior, learning="team")
    journal = tmp_path / "journal.jsonl"
    params = {"scenario": str(mission["scenario"]), "journal": str(journal), "seed": 2, "stage_timeout": 20.0}
    first = DeployPlanner(params, context=ros_context)
    replay = replay_node(ros_context, mission, tmp_path, resend_period=0.5)
    statuses: list[MissionStatus] = []
    listener = status_listener(ros_context, statuses)
    executor = SingleThreadedExecutor(context=ros_context)
    for node in (first, replay, listener):
        executor.add_node(node)
    second = None
    try:
        assert spin_until(executor, lambda: first.coordinator.stage >= 3, timeout=60.0)
        executor.remove_node(first)
        stage, posterior = first.coordinator.stage, first.coordinator.posterior()
        assert stage < STAGES  # mid-mission
        first.destroy_node()
        second = DeployPlanner(params, context=ros_context)
        assert second.coordinator.stage == stage
        assert second.coordinator.posterior() is posterior
        executor.add_node(second)
        assert spin_until(executor, lambda: replay.done, timeout=120.0), "replay did not finish"
        assert spin_until(executor, lambda: bool(statuses) and statuses[-1].finished, timeout=10.0)
        final = second.coordinator.posterior()
    finally:
        executor.shutdown()
        for node in (replay, second, listener):
            if node is not None:
                node.destroy_node()
    assert replay.exit_code == 0, replay.summary
    values = mission["values"]
    seen = np.concatenate([values[0, : END_A + 1], values[1:].reshape(-1)])
    assert final is poisson_gamma(2.0, 1.0).posterior(seen)
    dep = played(tmp_path)
    np.testing.assert_array_equal(dep, reference(mission, "rollout_ssap", 2))
    check_ended_carrier(dep, statuses[-1])
