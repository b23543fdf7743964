"""Numbers the arithmetic cannot hold are refused in one line where each field is validated, and a
failure inside a decision is reported while the mission goes on."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest
from child_runs import run_main
from mission_helpers import feed_stage, make_config, point

from marsupial_deploy_ros.mission.coordinator import Coordinator
from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.scenario import scenario_from_dict


def scenario(**changes):
    data = {
        "carriers": ["a", "b"],
        "passengers": 1,
        "stages": 3,
        "prior": {"family": "poisson", "lam": 4.0},
        "conflict_radius": 3.0,
        "positions": {"a": [[0, 0, 0], [1, 1, 1], [2, 2, 2]], "b": [[0, 0, 0], [1, 1, 1], [2, 2, 2]]},
    }
    data.update(changes)
    return data


def test_a_huge_conflict_radius_is_refused_by_evaluate_in_one_line(tmp_path, capfd) -> None:
    path = tmp_path / "r.yaml"
    path.write_text(
        "carriers: [a, b]\npassengers: 1\nstages: 3\nprior: {family: poisson, lam: 4}\n"
        "conflict_radius: 1.0e+200\npositions: {a: [[0,0,0],[1,1,1],[2,2,2]], b: [[0,0,0],[1,1,1],[2,2,2]]}\n"
    )
    proc = run_main(["evaluate", str(path), "-a", "rollout_ssap", "--trials", "2"], capfd)
    err = proc.stderr.strip()
    assert proc.returncode == 2 and "\n" not in err and "Traceback" not in err, err
    assert err.startswith("marsupial-deploy evaluate: error: conflict_radius:"), err


def test_huge_radius_and_positions_are_refused_in_scenarios() -> None:
    with pytest.raises(PlanningError, match=r"^conflict_radius: must be a finite number <= 1e\+12"):
        scenario_from_dict(scenario(conflict_radius=1e200))
    far = {"a": [[0, 0, 0], [1e308, -1e308, 0], [2, 2, 2]], "b": [[0, 0, 0], [1, 1, 1], [2, 2, 2]]}
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy overflow warning on the way to the error
        with pytest.raises(PlanningError, match=r"^positions\.a\[1\]\[0\]: must be a finite number within"):
            scenario_from_dict(scenario(positions=far))


def test_positions_of_1e308_print_no_overflow_warning(tmp_path, capfd) -> None:
    path = tmp_path / "p.yaml"
    path.write_text(
        "carriers: [a, b]\npassengers: 1\nstages: 3\nprior: {family: poisson, lam: 4}\nconflict_radius: 3.0\n"
        "positions: {a: [[0,0,0],[1.0e+308,-1.0e+308,0],[2,2,2]], b: [[0,0,0],[1,1,1],[2,2,2]]}\n"
    )
    proc = run_main(["evaluate", str(path), "-a", "ssap", "--trials", "1"], capfd)
    assert "RuntimeWarning" not in proc.stderr and "overflow" not in proc.stderr, proc.stderr
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("conflict_radius", 1e200),
        ("iterations", 10**12),
        ("time_budget", 1e300),
        ("exploration", 1e300),
    ],
)
def test_planner_parameters_beyond_what_a_decision_can_hold_are_refused(name, value) -> None:
    with pytest.raises(MissionError, match=rf"^parameter '{name}': must be "):
        make_config(**{name: value})


def test_the_exploration_parameter_has_the_planners_one_limit() -> None:
    """The node's `exploration` range is MCTS's MAX_EXPLORATION (one home): the limit plans, above it
    the parameter is refused naming the range."""
    from marsupial_deploy_ros.mission.config import PARAMETERS
    from marsupial_deploy_ros.planning.planners.mcts import MAX_EXPLORATION

    (spec,) = [p for p in PARAMETERS if p.name == "exploration"]
    assert spec.maximum == MAX_EXPLORATION == 1_000_000 and isinstance(spec.maximum, float)
    cfg = make_config(algorithm="mcts_ssap", exploration=float(MAX_EXPLORATION))
    assert cfg.new_planner().exploration == MAX_EXPLORATION
    with pytest.raises(MissionError, match=r"^parameter 'exploration': must be "):
        make_config(algorithm="mcts_ssap", exploration=MAX_EXPLORATION * (1 + 1e-15))


def test_a_duplicate_prior_key_is_refused() -> None:
    with pytest.raises(MissionError, match=r"^parameter 'prior': 'lam' given twice"):
        make_config(prior="poisson:lam=4,lam=5")


def test_a_failure_deriving_conflicts_is_reported_and_the_mission_goes_on() -> None:
    """A radius that slipped past validation: every stage is still decided, the error is reported."""
    cfg = dataclasses.replace(make_config(conflict_radius=2.0), conflict_radius=1e200)
    coord = Coordinator(cfg)
    out = []
    for j in range(cfg.num_stages):
        for cid in coord.carriers:
            out += coord.on_point(point(cid, j, 5.0, position=(float(j), 0.0, 0.0)), now=float(j))
    assert coord.finished and len(out) == len(coord.carriers) * cfg.num_stages
    errors = [r for r in coord.drain_reports() if r.level == "error" and r.field == "conflict_radius"]
    assert errors and "previous conflicts are kept" in errors[0].message
    np.testing.assert_array_equal(coord.remaining, 0)  # every passenger deployed


def test_a_planner_failure_falls_back_to_forced_deployments(monkeypatch) -> None:
    import marsupial_deploy_ros.planning.evaluation as evaluation

    def broken(*args, **kwargs):
        raise OverflowError("(34, 'Numerical result out of range')")

    monkeypatch.setattr(evaluation, "decide_stage", broken)
    cfg = make_config()
    coord = Coordinator(cfg)
    for j in range(cfg.num_stages):
        feed_stage(coord, j, [5.0, 5.0, 5.0], now=float(j))
    assert coord.finished
    np.testing.assert_array_equal(coord.remaining, 0)  # forced deployments place every passenger
    reports = coord.drain_reports()
    assert any(r.level == "error" and "only forced deployments" in r.message for r in reports)
