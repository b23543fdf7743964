"""evaluation: decide_stage enforcement, trial sampling, fresh seeded planners, workers, reward."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.experiments.sweep import evaluate, mean_sem
from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import (
    decide_stage,
    deployable,
    run_trial,
    sample_trials,
    stage_state,
)
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.priors import Poisson
from marsupial_deploy_ros.planning.problem import Problem


class Always:
    """A planner that always answers the same (to test enforcement outside the planner)."""

    def __init__(self, value: bool):
        self.value = value
        self.name = f"always_{value}"
        self.seen: list[np.ndarray] = []

    def decide(self, problem, state):
        self.seen.append(state.observed.copy())
        return np.full(len(problem.carriers), self.value)


def problem(valid=None):
    conf = Conflicts.from_overlaps([[[0, 1], [1, 1]], [[0, 3], [1, 2]]], 2, 5)
    return Problem.stationary(2, 2, 5, Poisson(3.0), conf, valid=valid)


def test_decide_stage_enforces_payload_and_validity():
    valid = np.ones((2, 5), dtype=bool)
    valid[1, 0] = False
    prob = problem(valid)
    obs = sample_trials(prob, 1, 0)[0]
    res = run_trial(prob, Always(True), obs)
    assert res.deployments.sum(axis=1).tolist() == [2, 2]
    assert res.deployments[0].tolist() == [True, True, False, False, False]
    assert res.deployments[1].tolist() == [False, True, True, False, False]


def test_decide_stage_applies_forced_deployments():
    prob = problem()
    obs = sample_trials(prob, 1, 0)[0]
    obs[0, 4] = np.nan  # carrier 0 unexpectedly invalid at its last stage: forced one stage earlier
    res = run_trial(prob, Always(False), obs)
    assert res.deployments[1].tolist() == [False, False, False, True, True]
    # carrier 0 learns only at stage 4 that it is invalid: forced at 3 by the schedule, the last
    # passenger cannot be deployed (never at an invalid stage)
    assert res.deployments[0].tolist() == [False, False, False, True, False]
    state = stage_state(prob, obs, np.zeros((2, 5), dtype=bool), 3)
    assert decide_stage(prob, Always(False), state).tolist() == [True, True]


def test_planner_sees_no_future():
    prob = problem()
    obs = sample_trials(prob, 1, 0)[0]
    planner = Always(False)
    run_trial(prob, planner, obs)
    for j, seen in enumerate(planner.seen):
        assert np.all(np.isnan(seen[:, j + 1 :]))
        assert np.array_equal(seen[:, : j + 1], obs[:, : j + 1])


def test_reward_with_conflicts_by_hand():
    prob = problem()
    obs = np.array([[1.0, 8.0, 2.0, 6.0, 1.0], [0.0, 4.0, 5.0, 1.0, 2.0]])
    dep = np.array([[False, True, False, True, False], [False, True, True, False, False]])

    class Fixed:
        name = "fixed"

        def solve(self, problem, observations):
            return dep

    # (0,1)-(1,1) conflict and (0,3)-(1,2) conflict: every deployment has k = 1
    assert run_trial(prob, Fixed(), obs).reward == pytest.approx((8 + 6 + 4 + 5) / 2)


def test_sample_trials_nan_at_invalid_and_seeded():
    valid = np.ones((2, 5), dtype=bool)
    valid[0, 2] = False
    prob = problem(valid)
    a = sample_trials(prob, 400, 3)
    b = sample_trials(prob, 400, 3)
    assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b, strict=True))
    stack = np.stack(a)
    assert np.all(np.isnan(stack[:, 0, 2])) and not np.any(np.isnan(stack[:, 1]))
    assert abs(np.nanmean(stack) - 3.0) < 0.1


def test_evaluate_uses_fresh_planner_seeded_per_trial():
    prob = problem()
    trials = sample_trials(prob, 5, 1)
    res = evaluate(prob, "random", trials, seed=10)
    for i, t in enumerate(trials):
        want = run_trial(prob, make_planner("random", seed=10 + i), t)
        assert np.array_equal(res.trials[i].deployments, want.deployments)
    mean, sem = mean_sem([t.reward for t in res.trials])
    assert res.mean_reward == pytest.approx(mean) and res.sem == pytest.approx(sem)


def test_evaluate_workers_same_result():
    prob = problem()
    one = evaluate(prob, "mcts_ssap", 4, seed=2, iterations=200)
    two = evaluate(prob, "mcts_ssap", 4, seed=2, iterations=200, workers=2)
    assert [t.reward for t in one.trials] == [t.reward for t in two.trials]


def test_evaluate_hindsight_and_bad_input():
    prob = problem()
    res = evaluate(prob, "oracle", 3, seed=0)
    assert res.algorithm == "oracle" and len(res.trials) == 3
    with pytest.raises(PlanningError, match="trials\\[0\\]"):
        evaluate(prob, "ssap", [np.full((2, 5), -1.0)])
    with pytest.raises(PlanningError, match="algorithm"):
        evaluate(prob, "no_such_planner", 1)


def test_deployable_is_the_valid_schedule_where_a_value_was_observed():
    valid = np.ones((2, 5), dtype=bool)
    valid[1, 0] = valid[0, 4] = False
    prob = problem(valid)
    nan = np.nan
    obs = [[1.0, nan, 0.0, 2.0, 3.0], [4.0, 5.0, nan, 0.0, nan]]  # a list is read as an array
    expected = [[True, False, True, True, False], [False, True, False, True, False]]
    out = deployable(prob, obs)
    assert out.dtype == bool and out.tolist() == expected
    # a hindsight set outside them is refused by run_trial: here stage 1 of carrier 0 (no value seen)

    class At:
        name = "at"
        solve = staticmethod(lambda problem, observations: np.array([[False, True, False, False, False]] * 2))

    with pytest.raises(PlanningError, match=r"^at: deployed at an invalid stage$"):
        run_trial(prob, At(), np.array(obs))
