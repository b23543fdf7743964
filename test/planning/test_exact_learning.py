"""The exact solver with learning priors on several carriers: against the one-carrier expectimax, the
prior-predictive solver, a brute force over whole histories, and Monte Carlo over the hyperprior."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import evaluate_one, sample_trials
from marsupial_deploy_ros.planning.horizon import Horizon
from marsupial_deploy_ros.planning.learning import dirichlet
from marsupial_deploy_ros.planning.planners.baselines import set_reward
from marsupial_deploy_ros.planning.planners.exact import BayesSolver, bayes_value, exact_value
from marsupial_deploy_ros.planning.priors import Pmf
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.stage_view import deploy_masks, stages_left

PRIOR = dirichlet([1.0, 3.0, 6.0], [0.6, 0.8, 0.4])


def _problem(C, N, passengers, overlaps, learning="carrier", priors=None, valid=None):
    priors = priors or [PRIOR] * C
    conflicts = Conflicts.from_overlaps(overlaps, C, N) if overlaps else Conflicts.none(C, N)
    valid = np.ones((C, N), dtype=bool) if valid is None else valid
    ids = tuple(f"c{i}" for i in range(C))
    return Problem(
        ids, tuple(passengers), N, tuple((p,) * N for p in priors), conflicts, valid, learning=learning
    )


def _brute(problem) -> float:
    """max over actions / mean over values of the whole history, the reward of the final deployment
    set (set_reward), every valid carrier observing; posteriors recomputed from all values so far."""
    C, N = problem.n_carriers, problem.stages
    valid = np.asarray(problem.valid, dtype=bool)
    adj = np.asarray(problem.conflicts.adjacency, dtype=bool)
    left = stages_left(valid)

    def predictive(c, observed, t):
        prior = problem.priors[c][t]
        if problem.learning == "off":
            return prior.support()
        rows = [d for d in range(C) if problem.priors[d][0] is prior]  # the carriers sharing its world
        x = observed[rows, :t].reshape(-1)
        return prior.posterior(x[~np.isnan(x)]).support()

    def walk(t, observed, deployed, remaining):
        if t == N:
            return set_reward(observed, deployed, adj)
        cs = [c for c in range(C) if valid[c, t]]
        sups = [predictive(c, observed, t) for c in cs]
        allowed, forced = deploy_masks(valid[:, t], np.asarray(remaining), left[:, t])
        free = np.flatnonzero(allowed & ~forced).tolist()
        total = 0.0
        for combo in itertools.product(*(range(len(v)) for v, _ in sups)):
            obs = observed.copy()
            prob = 1.0
            for c, (v, p), i in zip(cs, sups, combo, strict=True):
                obs[c, t], prob = v[i], prob * p[i]
            best = -np.inf
            for size in range(len(free) + 1):
                for sub in itertools.combinations(free, size):
                    act = forced.copy()
                    act[list(sub)] = True
                    dep = deployed.copy()
                    dep[:, t] = act
                    best = max(best, walk(t + 1, obs, dep, tuple(np.asarray(remaining) - act)))
            total += prob * best
        return total

    return walk(0, np.full((C, N), np.nan), np.zeros((C, N), dtype=bool), tuple(problem.passengers))


@pytest.mark.parametrize(("stages", "passengers"), [(3, 1), (4, 2), (5, 2)])
def test_one_carrier_equals_the_one_carrier_expectimax(stages, passengers):
    solver = BayesSolver(_problem(1, stages, [passengers], ()))
    assert solver.initial_value() == pytest.approx(bayes_value(PRIOR, stages, passengers), rel=1e-12)


def test_independent_carriers_add_up():
    other = dirichlet([0.0, 2.0, 5.0], [1.0, 1.0, 1.0])
    value = BayesSolver(_problem(2, 4, [1, 2], (), priors=[PRIOR, other])).initial_value()
    want = bayes_value(PRIOR, 4, 1) + bayes_value(other, 4, 2)
    assert value == pytest.approx(want, rel=1e-12)


def test_learning_off_is_the_prior_predictive_optimum():
    overlaps = [((0, 1), (1, 1)), ((0, 2), (1, 3))]
    learning = _problem(2, 4, [1, 2], overlaps, learning="off")
    v, p = PRIOR.support()
    fixed = _problem(2, 4, [1, 2], overlaps, priors=[Pmf(v, p)] * 2)
    assert BayesSolver(learning).initial_value() == pytest.approx(exact_value(fixed), rel=1e-12)


@pytest.mark.parametrize("learning", ["carrier", "team"])
def test_conflicts_and_learning_equal_brute_force(learning):
    valid = np.ones((2, 3), dtype=bool)
    valid[1, 0] = False
    problem = _problem(2, 3, [1, 2], [((0, 1), (1, 1)), ((0, 2), (1, 2))], learning=learning, valid=valid)
    assert BayesSolver(problem).initial_value() == pytest.approx(_brute(problem), rel=1e-12)


def test_learning_mode_does_not_change_the_optimum():
    """One world per prior object: the optimum pools the values of the carriers sharing it."""
    overlaps = [((0, 1), (1, 1))]
    team = BayesSolver(_problem(2, 4, [1, 1], overlaps, learning="team")).initial_value()
    alone = BayesSolver(_problem(2, 4, [1, 1], overlaps, learning="carrier")).initial_value()
    assert team == alone


def test_exact_planner_plays_the_bayes_optimum_monte_carlo():
    problem = _problem(2, 4, [1, 2], [((0, 1), (1, 1)), ((0, 3), (1, 2))])
    want = BayesSolver(problem).initial_value()
    trials = sample_trials(problem, 600, 4)  # each trial's world drawn from the hyperprior
    rewards = np.array([evaluate_one(problem, "exact", t, i).reward for i, t in enumerate(trials)])
    se = rewards.std(ddof=1) / np.sqrt(rewards.size)
    assert abs(rewards.mean() - want) < 3 * se


def test_hazard_is_refused_with_one_line():
    problem = _problem(1, 3, [1], ())
    hazard = Problem(
        problem.carriers,
        problem.passengers,
        3,
        problem.priors,
        problem.conflicts,
        problem.valid,
        horizons=(Horizon((0.1,)),),
    )
    with pytest.raises(PlanningError, match=r"^hazard: "):
        BayesSolver(hazard)
