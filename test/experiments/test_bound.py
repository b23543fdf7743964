"""Information-relaxation bound: zero penalty = oracle, exact without conflicts, never below the optimum."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.experiments.bound import (
    SSAPPenalty,
    penalised_hindsight,
    trial_bound,
    upper_bound,
)
from marsupial_deploy_ros.experiments.instances import fig42_problem, random_instance, truncated_poisson
from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners.baselines import oracle_solve
from marsupial_deploy_ros.planning.planners.exact import exact_value
from marsupial_deploy_ros.planning.problem import Problem


def _zeros(problem):
    return np.zeros((len(problem.carriers), problem.stages, int(max(problem.passengers)) + 1))


@pytest.mark.parametrize("seed", [0, 4, 7])
def test_zero_penalty_is_the_hindsight_oracle(seed):
    prob = random_instance(seed)
    for obs in sample_trials(prob, 10, seed=seed):
        res = penalised_hindsight(prob, obs, _zeros(prob))
        oracle = oracle_solve(prob, obs)
        assert res.exact and oracle.exact
        assert res.value == pytest.approx(oracle.reward, abs=1e-9)
        assert trial_bound(prob, obs, None) == pytest.approx(oracle.reward)
        # the returned set is feasible and scores the value
        assert (res.deployments.sum(axis=1) == prob.passengers).all()
        assert prob.conflicts.reward(obs, res.deployments) == pytest.approx(res.value)


def test_without_conflicts_the_bound_is_the_ssap_optimum_on_every_trial():
    prior = truncated_poisson(3.0)
    prob = Problem.stationary(["a", "b"], 2, 6, prior, Conflicts.none(2, 6))
    optimum = exact_value(prob)
    res = upper_bound(prob, 15, seed=2)
    assert res.exact_trials == 15
    assert np.allclose(res.values, optimum, atol=1e-9)  # perfect penalty: zero variance
    assert res.oracle > optimum


def test_penalty_has_mean_zero_along_a_non_anticipative_policy():
    prob = fig42_problem(10)
    pen = SSAPPenalty.for_problem(prob)
    totals = []
    for t, obs in enumerate(sample_trials(prob, 400, seed=5)):
        dep = run_trial(prob, make_planner("ssap_conflict", seed=t), obs).deployments
        phi, constant = pen.terms(obs)
        total = constant
        for c in range(len(prob.carriers)):
            r = int(prob.passengers[c])
            for j in range(prob.stages):
                r -= int(dep[c, j])
                total += phi[c, j, r]
        totals.append(total)
    mean, sem = np.mean(totals), np.std(totals, ddof=1) / np.sqrt(len(totals))
    assert abs(mean) < 4 * sem + 1e-9


@pytest.mark.parametrize("instance", range(8))
def test_bound_is_never_below_the_exact_optimum(instance):
    prob = random_instance(instance)
    optimum = exact_value(prob)
    for seed in (0, 1):
        res = upper_bound(prob, 60, seed=seed)
        assert res.upper_bound + 3 * res.sem >= optimum
        assert res.upper_bound < res.oracle  # and tighter than the plain oracle


def test_a_budget_limited_search_still_bounds_the_inner_maximum():
    prob = fig42_problem(20)
    pen = SSAPPenalty.for_problem(prob)
    for obs in sample_trials(prob, 3, seed=1):
        phi, _ = pen.terms(obs)
        full = penalised_hindsight(prob, obs, phi)
        cut = penalised_hindsight(prob, obs, phi, node_budget=20)
        assert full.exact and not cut.exact
        assert cut.value >= full.value - 1e-9


def test_bad_input_is_one_line():
    prob = random_instance(0)
    with pytest.raises(PlanningError, match="trials"):
        upper_bound(prob, 0)
    with pytest.raises(PlanningError, match="seed"):
        upper_bound(prob, 3, seed=-1)


def test_every_penalty_scale_is_a_valid_bound_and_scale_zero_is_the_oracle():
    prob = random_instance(2)
    optimum = exact_value(prob)
    trials = sample_trials(prob, 40, seed=9)
    zero = upper_bound(prob, trials, scale=0.0)
    assert zero.values == pytest.approx(zero.oracle_values)
    for scale in (0.5, 2.0):
        res = upper_bound(prob, trials, scale=scale)
        assert res.upper_bound + 3 * res.sem >= optimum and res.as_dict()["penalty_scale"] == scale
    with pytest.raises(PlanningError, match="penalty_scale"):
        upper_bound(prob, 2, scale=float("nan"))
