"""instances: the random small-instance generator's ranges, seeding and prior; the Fig. 4.2 set-up."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from marsupial_deploy_ros.experiments.instances import (
    describe,
    fig42_problem,
    random_instance,
    random_instances,
    truncated_poisson,
)
from marsupial_deploy_ros.planning.errors import PlanningError


def test_random_instances_respect_the_issue_ranges():
    lams = []
    for prob in random_instances(60, seed=0):
        C, N = len(prob.carriers), prob.stages
        assert 2 <= C <= 3 and 5 <= N <= 7
        assert len(set(prob.passengers.tolist())) == 1 and 1 <= prob.passengers[0] <= 3
        assert 3 <= len(prob.conflicts.overlaps) <= 5
        for overlap in prob.conflicts.overlaps:
            carriers = [c for c, _ in overlap]
            assert len(carriers) == len(set(carriers)) >= 2  # distinct carriers, no self-conflict
        values, probs = prob.priors[0][0].support()
        assert len(values) == 10 and probs.sum() == pytest.approx(1.0)
        lams.append(float(np.dot(values, probs)))
    assert 1.9 < min(lams) and max(lams) < 4.1


def test_seeded_and_distinct():
    a, b, c = random_instance(5), random_instance(5), random_instance(6)
    assert describe(a) == describe(b)
    assert describe(a) != describe(c)


def test_truncated_poisson_is_the_renormalised_top_ten():
    prior = truncated_poisson(3.0)
    values, probs = prior.support()
    x = np.arange(40)
    p = stats.poisson.pmf(x, 3.0)
    top = np.sort(np.argsort(-p)[:10])
    assert values.tolist() == top.tolist()
    assert probs == pytest.approx(p[top] / p[top].sum())
    with pytest.raises(PlanningError, match="lam"):
        truncated_poisson(0.0)


def test_fig42_setup():
    prob = fig42_problem(10, seed=3)
    assert len(prob.carriers) == 4 and prob.stages == 10 and prob.passengers.tolist() == [3] * 4
    assert len(prob.conflicts.overlaps) == 10 and prob.conflicts.any
    assert prob.priors[0][0].to_spec() == {"family": "poisson", "lam": 4.0}
    assert describe(fig42_problem(10, seed=3)) == describe(prob)
    assert not fig42_problem(0).conflicts.any
    with pytest.raises(PlanningError, match="overlaps"):
        fig42_problem(-1)


def test_fig42_overlaps_follow_the_thesis_definition():
    """2..C points of distinct carriers at uniformly random stages; k + 1 overlaps extend k's."""
    sizes = set()
    for seed in range(20):
        prob = fig42_problem(20, seed=seed)
        for overlap in prob.conflicts.overlaps:
            carriers = [c for c, _ in overlap]
            assert len(carriers) == len(set(carriers)) and 2 <= len(carriers) <= 4
            assert all(0 <= j < 10 for _, j in overlap)
            sizes.add(len(carriers))
        fewer = fig42_problem(5, seed=seed).conflicts.overlaps
        assert set(fewer) <= set(prob.conflicts.overlaps)
    assert sizes == {2, 3, 4}
    capped = fig42_problem(50, seed=1, carriers=20, stages=30, max_size=3)
    assert max(len(o) for o in capped.conflicts.overlaps) <= 3


def _subt_team():
    from marsupial_deploy_ros.experiments.benchmark import SUBT_TEAM
    from marsupial_deploy_ros.io.specs import load_scenario

    return load_scenario(SUBT_TEAM).problem


def test_coarsened_keeps_the_mean_on_equal_mass_bins_and_splits_straddling_atoms():
    from marsupial_deploy_ros.experiments.instances import coarsened
    from marsupial_deploy_ros.planning.priors import histogram, pmf

    prior = histogram([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    q = coarsened(prior, 3)
    values, probs = q.support()
    assert values.tolist() == [1.5, 3.5, 5.5] and probs == pytest.approx([1 / 3] * 3)
    # An atom of mass 1/2 at 0 straddles the first two of 4 bins; the rest is 1/2 at 10.
    values, probs = coarsened(pmf([0.0, 10.0], [0.5, 0.5]), 4).support()
    assert values.tolist() == [0.0, 10.0] and probs == pytest.approx([0.5, 0.5])
    values, probs = coarsened(pmf([0.0, 4.0], [0.25, 0.75]), 2).support()
    assert values.tolist() == pytest.approx([2.0, 4.0]) and probs == pytest.approx([0.5, 0.5])
    team = _subt_team()
    for c in range(3):
        p = team.priors[c][0]
        values, probs = coarsened(p, 6).support()
        assert values.size == 6 and probs == pytest.approx([1 / 6] * 6)
        assert float(values @ probs) == pytest.approx(p.mean(), rel=1e-9)
        assert np.all(np.diff(values) > 0) and values[0] >= p.support()[0][0]
    with pytest.raises(PlanningError, match="support"):
        coarsened(prior, 0)


def test_truncated_team_keeps_each_carriers_first_stages_in_place_and_their_conflicts():
    from marsupial_deploy_ros.experiments.instances import truncated_team

    team = _subt_team()
    starts = [int(np.flatnonzero(team.valid[c])[0]) for c in range(3)]
    assert starts == [0, 1, 3]  # staggered starts
    p = truncated_team(team, 6, support=6, passengers=1)
    assert p.stages == 9 and p.valid.sum(axis=1).tolist() == [6, 6, 6]
    assert p.passengers.tolist() == [1, 1, 1]
    for c in range(3):
        assert np.flatnonzero(p.valid[c]).tolist() == list(range(starts[c], starts[c] + 6))
        assert p.priors[c][0].support()[0].size == 6
    N, M = team.stages, p.stages
    for a in range(3 * M):
        for b in range(3 * M):
            ca, ja, cb, jb = a // M, a % M, b // M, b % M
            kept = p.valid[ca, ja] and p.valid[cb, jb]
            expect = kept and team.conflicts.adjacency[ca * N + ja, cb * N + jb]
            assert p.conflicts.adjacency[a, b] == expect
    assert all(len(o) > 1 and all(p.valid[c, j] for c, j in o) for o in p.conflicts.overlaps)
    same = truncated_team(team, 30)  # more stages than any carrier has: the whole mission
    assert same.stages == N and np.array_equal(same.valid, team.valid)
    assert np.array_equal(same.conflicts.adjacency, team.conflicts.adjacency)
    assert same.priors[0][0] is team.priors[0][0]
    with pytest.raises(PlanningError, match="stages_per_carrier"):
        truncated_team(team, 0)


def test_truncated_team_is_played_by_exact_at_its_optimum_below_the_oracle():
    from marsupial_deploy_ros.experiments.bound import upper_bound
    from marsupial_deploy_ros.experiments.instances import truncated_team
    from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials
    from marsupial_deploy_ros.planning.planner import make_planner
    from marsupial_deploy_ros.planning.planners.exact import exact_value

    p = truncated_team(_subt_team(), 3, support=3, passengers=1)
    v = exact_value(p)
    trials = sample_trials(p, 200, 3)
    played = np.array([run_trial(p, make_planner("exact"), o).reward for o in trials])
    assert abs(played.mean() - v) < 3 * played.std(ddof=1) / np.sqrt(played.size)
    oracle = upper_bound(p, trials, penalty="none")
    assert float(np.mean(np.array(oracle.values) - played)) > 0  # the oracle gains on these trials
    assert v < oracle.upper_bound + 3 * oracle.sem


def test_coarse_observations_map_values_to_their_bins_and_play_the_coarse_optimum_on_real_values():
    from marsupial_deploy_ros.experiments.instances import coarse_observations, truncated_team
    from marsupial_deploy_ros.experiments.optimality import run_stepped
    from marsupial_deploy_ros.planning.evaluation import sample_trials
    from marsupial_deploy_ros.planning.planner import make_planner
    from marsupial_deploy_ros.planning.planners.exact import exact_value
    from marsupial_deploy_ros.planning.priors import histogram
    from marsupial_deploy_ros.planning.problem import Problem

    p = Problem.stationary(1, 1, 3, histogram([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]))
    seen = coarse_observations(p, 3, np.array([[1.0, 4.0, np.nan]]))
    assert seen[0, :2].tolist() == [1.5, 3.5] and np.isnan(seen[0, 2])
    with pytest.raises(PlanningError, match=r"observations\[0\]\[0\]"):
        coarse_observations(p, 3, np.array([[1.25, 4.0, 5.0]]))
    with pytest.raises(PlanningError, match="observations: must have shape"):
        coarse_observations(p, 3, np.zeros((2, 3)))
    # The coarse problem's optimal policy, fed the bins of real values, earns the coarse optimum
    # on average (the reward is linear in the values): a lower bound on the real optimum.
    team = truncated_team(_subt_team(), 3, passengers=1)
    coarse = truncated_team(team, 3, support=3)
    v = exact_value(coarse)
    points = list(zip(*np.nonzero(team.valid), strict=True))
    rewards = []
    for t, obs in enumerate(sample_trials(team, 300, 5)):
        seen = coarse_observations(team, 3, obs)
        assert all(seen[c, j] in coarse.priors[c][j].support()[0] for c, j in points)
        dep = run_stepped(coarse, make_planner("exact", seed=t), seen)[3]
        rewards.append(team.conflicts.reward(np.nan_to_num(obs), dep))
    rewards = np.array(rewards)
    assert abs(rewards.mean() - v) < 3 * rewards.std(ddof=1) / np.sqrt(rewards.size)


def test_the_overlap_count_and_the_size_are_checked_before_any_overlap_is_drawn():
    import pytest

    from marsupial_deploy_ros.experiments.instances import MAX_OVERLAPS, check_overlaps, fig42_problem
    from marsupial_deploy_ros.planning.errors import PlanningError

    assert MAX_OVERLAPS == 20_000 and check_overlaps(20_000) == 20_000 and check_overlaps(np.int64(0)) == 0
    for bad, shown in ((20_001, "20001"), (-1, "-1"), (True, "True"), (2.0, "2.0"), (10**400, "1000000")):
        with pytest.raises(PlanningError) as err:
            fig42_problem(bad)
        assert str(err.value).startswith(f"overlaps: must be an integer in 0..20000, got {shown}")
    with pytest.raises(PlanningError, match=r"^stages: 4 carriers x 10000 stages = 40000 decision points"):
        fig42_problem(3, stages=10_000)
