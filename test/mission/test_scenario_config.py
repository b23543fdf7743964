"""A config naming a scenario plans exactly what `evaluate` plans on that scenario."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from mission_helpers import point

from marsupial_deploy_ros.experiments.sweep import evaluate
from marsupial_deploy_ros.io.specs import load_scenario
from marsupial_deploy_ros.mission.config import config_from_parameters
from marsupial_deploy_ros.mission.coordinator import Coordinator
from marsupial_deploy_ros.mission.errors import MissionError

EXAMPLE = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "example.yaml"


def run_coordinator(coord: Coordinator, obs: np.ndarray) -> None:
    for j in range(obs.shape[1]):
        for c, cid in enumerate(coord.carriers):
            x = obs[c, j]
            coord.on_point(point(cid, j, 0.0 if np.isnan(x) else float(x), valid=not np.isnan(x)), float(j))


@pytest.mark.parametrize("algorithm", ["ssap", "mcts_ssap"])
def test_scenario_config_equals_evaluate(algorithm) -> None:
    scenario = load_scenario(EXAMPLE)
    cfg = config_from_parameters(
        {"scenario": str(EXAMPLE), "algorithm": algorithm, "seed": 4, "iterations": 50}
    )
    assert cfg.carrier_ids == tuple(scenario.problem.carriers)
    assert cfg.passengers == tuple(int(p) for p in scenario.problem.passengers)
    (obs,) = scenario.trials
    coord = Coordinator(cfg)
    run_coordinator(coord, obs)
    assert coord.finished
    result = evaluate(scenario.problem, algorithm, [obs], seed=4, iterations=50)
    np.testing.assert_array_equal(coord.deployments, result.trials[0].deployments)
    assert coord.deployments.sum(axis=1).tolist() == [3, 3, 3]


def test_point_valid_where_the_schedule_is_invalid_counts_invalid() -> None:
    cfg = config_from_parameters({"scenario": str(EXAMPLE), "algorithm": "ssap"})
    coord = Coordinator(cfg)
    coord.on_point(point("r2", 0, 100.0), 0.0)  # r2 stage 0 is null in the scenario
    (rep,) = [r for r in coord.drain_reports() if r.field == "valid"]
    assert rep.carrier_id == "r2" and "schedule" in rep.message
    out = coord.on_point(point("r1", 0, 1.0), 0.0) + coord.on_point(point("r3", 0, 1.0), 0.0)
    assert not out[1].deploy


@pytest.mark.parametrize(
    ("params", "name"),
    [
        ({"carrier_ids": ["a", "b", "c"]}, "carrier_ids"),
        ({"passengers": 2}, "passengers"),
        ({"num_stages": 11}, "num_stages"),
        ({"prior": "poisson:lam=9"}, "prior"),
        ({"conflict_radius": 3.0}, "conflict_radius"),
    ],
)
def test_parameters_that_contradict_the_scenario_are_refused(params, name) -> None:
    with pytest.raises(MissionError, match=f"^parameter '{name}':"):
        config_from_parameters({"scenario": str(EXAMPLE), "algorithm": "ssap", **params})


def test_matching_parameters_are_accepted() -> None:
    cfg = config_from_parameters(
        {"scenario": str(EXAMPLE), "algorithm": "ssap", "carrier_ids": ["r1", "r2", "r3"], "passengers": 3}
    )
    assert cfg.num_stages == 10


@pytest.mark.parametrize(
    "content",
    [
        "carriers: [r1]\n",
        "{{{",
        "carriers: ['1x']\npassengers: 1\nstages: 2\nprior: {family: poisson, lam: 2}\n",
    ],
)
def test_bad_scenario_file_is_one_line(tmp_path, content) -> None:
    path = tmp_path / "s.yaml"
    path.write_text(content)
    with pytest.raises(MissionError) as info:
        config_from_parameters({"scenario": str(path), "algorithm": "ssap"})
    assert str(info.value).startswith("parameter 'scenario':") and "\n" not in str(info.value)


def test_scenario_round_trip_file_is_usable(tmp_path) -> None:
    data = yaml.safe_load(EXAMPLE.read_text())
    data["passengers"] = {"r1": 1, "r2": 2, "r3": 1}
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(data))
    cfg = config_from_parameters({"scenario": str(path), "algorithm": "ssap"})
    assert cfg.passengers == (1, 2, 1)


def test_no_waiting_for_a_carrier_the_schedule_marks_invalid() -> None:
    cfg = config_from_parameters({"scenario": str(EXAMPLE), "algorithm": "ssap"})
    coord = Coordinator(cfg)
    # r2 is invalid at stage 0 in the scenario: r1 and r3 decide the stage
    assert coord.on_point(point("r1", 0, 3.0), 0.0) == []
    out = coord.on_point(point("r3", 0, 2.0), 0.0)
    assert [c.carrier_id for c in out] == ["r1", "r2", "r3"] and not out[1].deploy
    coord.drain_reports()
    # its late "invalid" point gets the stored command back, without a report
    (again,) = coord.on_point(point("r2", 0, 0.0, valid=False), 0.1)
    assert again == out[1] and coord.drain_reports() == []
