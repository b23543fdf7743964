"""Baseline planners on hand cases with known answers, and the oracle against brute force."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.evaluation import run_trial
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners.baselines import oracle_solve, partitions
from marsupial_deploy_ros.planning.priors import Pmf, Poisson
from marsupial_deploy_ros.planning.problem import Problem

# Two-point prior {0, 10} with p = 1/2: E[X] = 5, so with two stages and one passenger the
# Cayley–Moser / SSAP threshold is a_{1,2} = E[clip(X, -inf, inf)] = 5.
COIN = Pmf([0, 10], [0.5, 0.5])


def one_carrier(obs, passengers=1, prior=COIN, valid=None):
    obs = np.asarray(obs, dtype=float)[None]
    prob = Problem.stationary(1, passengers, obs.shape[1], prior, valid=valid)
    return prob, obs


def deployed_stages(result) -> list[int]:
    return [int(j) for j in np.flatnonzero(result.deployments[0])]


# -- ssap -------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("obs", "stages"), [([10, 0], [0]), ([0, 10], [1]), ([0, 0], [1])])
def test_ssap_two_stage_coin(obs, stages):
    prob, o = one_carrier(obs)
    assert deployed_stages(run_trial(prob, make_planner("ssap"), o)) == stages


def test_ssap_honours_valid_schedule():
    # Stage 1 is invalid: with stages 0 and 2 valid, n = 2 at stage 0 -> threshold 5 (deploy on 10);
    # on 0 it waits, skips the invalid stage and is forced at stage 2.
    valid = np.array([[True, False, True]])
    prob, o = one_carrier([0, np.nan, 3], valid=valid)
    assert deployed_stages(run_trial(prob, make_planner("ssap"), o)) == [2]
    prob, o = one_carrier([10, np.nan, 3], valid=valid)
    assert deployed_stages(run_trial(prob, make_planner("ssap"), o)) == [0]


def test_ssap_non_stationary_priors_are_used():
    # Stage 0 prior irrelevant; stage 1 (the last) has value 10 for sure under its own prior, so the
    # threshold at stage 0 is a_{1,2} = E[X_1] = 10 and 9 is not enough; with a stage-1 prior of 0
    # for sure the threshold is 0 and 9 is taken.
    for last, expect in ((Pmf([10], [1.0]), [1]), (Pmf([0], [1.0]), [0])):
        base = Problem.stationary(1, 1, 2, COIN)
        prob = Problem(base.carriers, base.passengers, 2, ((COIN, last),), base.conflicts)
        res = run_trial(prob, make_planner("ssap"), np.array([[9.0, 10.0]]))
        assert deployed_stages(res) == expect


def test_ssap_last_info_threshold():
    prob, o = one_carrier([10, 0])
    p = make_planner("ssap")
    run_trial(prob, p, o)
    assert p.last_info["threshold"].shape == (1,)


# -- random -----------------------------------------------------------------------------------------


def test_random_deploys_uniform_subsets_of_valid_stages():
    valid = np.array([[True, True, False, True, True, True]])
    prob = Problem.stationary(1, 2, 6, Poisson(3.0), valid=valid)
    obs = np.array([[1.0, 2.0, np.nan, 3.0, 4.0, 5.0]])
    counts: dict[tuple[int, ...], int] = {}
    trials = 1000
    for seed in range(trials):
        res = run_trial(prob, make_planner("random", seed=seed), obs)
        key = tuple(deployed_stages(res))
        assert len(key) == 2 and 2 not in key
        counts[key] = counts.get(key, 0) + 1
    # 10 subsets of the 5 valid stages, each with probability 1/10
    assert len(counts) == 10
    expected = trials / 10
    chi2 = sum((v - expected) ** 2 / expected for v in counts.values())
    assert chi2 < 27.9  # chi-square, 9 dof, p = 0.001


# -- oracle -----------------------------------------------------------------------------------------


def brute_force_best(prob: Problem, obs: np.ndarray) -> float:
    """Enumerate every feasible deployment set (each carrier deploys all passengers at valid stages)."""
    C, N = len(prob.carriers), prob.stages
    per = []
    for c in range(C):
        stages = [j for j in range(N) if prob.valid[c, j] and not np.isnan(obs[c, j])]
        per.append(list(itertools.combinations(stages, int(prob.passengers[c]))))
    best = -math.inf
    x = np.nan_to_num(obs)
    for combo in itertools.product(*per):
        dep = np.zeros((C, N), dtype=bool)
        for c, js in enumerate(combo):
            dep[c, list(js)] = True
        # independent reward: k = other deployed points sharing an overlap
        total = 0.0
        for c, j in zip(*np.nonzero(dep), strict=True):
            k = sum(
                1
                for c2, j2 in zip(*np.nonzero(dep), strict=True)
                if (c2, j2) != (c, j) and any((c, j) in o and (c2, j2) in o for o in prob.conflicts.overlaps)
            )
            total += x[c, j] / (1 + k)
        best = max(best, total)
    return best


def random_instance(rng, C, N, D, n_overlaps):
    overlaps = []
    for _ in range(n_overlaps):
        size = int(rng.integers(2, C + 1))
        cs = rng.choice(C, size, replace=False)
        overlaps.append([[int(c), int(rng.integers(N))] for c in cs])
    prob = Problem.stationary(C, D, N, Poisson(4.0), Conflicts.from_overlaps(overlaps, C, N))
    obs = rng.poisson(4.0, (C, N)).astype(float) + rng.random((C, N))  # few ties
    return prob, obs


def test_oracle_without_conflicts_is_top_r():
    prob, o = one_carrier([3, 9, 1, 7, 8, 2], passengers=3)
    res = run_trial(prob, make_planner("oracle"), o)
    assert deployed_stages(res) == [1, 3, 4]
    assert res.reward == 24


@pytest.mark.parametrize("seed", range(25))
def test_oracle_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    C, N, D = int(rng.integers(2, 4)), int(rng.integers(3, 6)), int(rng.integers(1, 3))
    prob, obs = random_instance(rng, C, N, D, int(rng.integers(1, 6)))
    res = oracle_solve(prob, obs)
    assert res.exact
    assert res.deployments.sum(axis=1).tolist() == [D] * C
    assert res.reward == pytest.approx(brute_force_best(prob, obs))
    assert res.reward == pytest.approx(prob.conflicts.reward(obs, res.deployments))


def test_oracle_budget_is_labelled():
    rng = np.random.default_rng(3)
    prob, obs = random_instance(rng, 3, 6, 2, 8)
    planner = make_planner("oracle", node_budget=2)
    res = run_trial(prob, planner, obs)
    assert res.label == "oracle(bound)"
    assert res.deployments.sum(axis=1).tolist() == [2, 2, 2]
    assert res.reward <= brute_force_best(prob, obs) + 1e-9


# -- partition methods ------------------------------------------------------------------------------


def test_partitions_equal_contiguous():
    assert partitions([0, 1, 2, 3, 4, 5, 6], 3) == [[0, 1, 2], [3, 4], [5, 6]]


def test_partition_oracle_best_per_partition():
    prob, o = one_carrier([1, 5, 2, 7, 3, 4], passengers=2)
    assert deployed_stages(run_trial(prob, make_planner("partition_oracle"), o)) == [1, 3]


def test_partition_secretary_observes_then_takes_first_better():
    # one partition of 6: observe int(6/e) = 2 points (max 5), then the first value > 5 is stage 3.
    prob, o = one_carrier([3, 5, 4, 6, 9, 2], passengers=1)
    assert deployed_stages(run_trial(prob, make_planner("partition_secretary"), o)) == [3]
    # nothing above the best seen: forced at the partition's end
    prob, o = one_carrier([3, 9, 4, 6, 1, 2], passengers=1)
    assert deployed_stages(run_trial(prob, make_planner("partition_secretary"), o)) == [5]


def test_partition_secretary_two_partitions():
    # partitions [0..4], [5..9]: look = int(5/e) = 1 point each
    prob, o = one_carrier([4, 2, 6, 9, 1, 8, 3, 2, 1, 0], passengers=2)
    assert deployed_stages(run_trial(prob, make_planner("partition_secretary"), o)) == [2, 9]


def test_partition_cayley_moser_uses_partition_thresholds():
    # partitions of length 2 each: threshold at the first stage of a partition is 5 (coin prior)
    prob, o = one_carrier([10, 0, 0, 10, 0, 0], passengers=3)
    assert deployed_stages(run_trial(prob, make_planner("partition_cayley_moser"), o)) == [0, 3, 5]


def test_partition_cayley_moser_equals_ssap_for_one_passenger():
    rng = np.random.default_rng(0)
    prob = Problem.stationary(1, 1, 20, Poisson(4.0))
    for _ in range(20):
        o = rng.poisson(4.0, (1, 20)).astype(float)
        a = run_trial(prob, make_planner("partition_cayley_moser"), o)
        b = run_trial(prob, make_planner("ssap"), o)
        assert deployed_stages(a) == deployed_stages(b)
