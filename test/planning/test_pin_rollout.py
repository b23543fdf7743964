"""rollout_ssap, lookahead_ssap and ssap_conflict pinned by their decisions and estimates: hand-built
instances with closed-form values, deterministic futures, brute-force Bayes optima, and equality with
optimal single-carrier stopping where nothing couples the carriers."""

from __future__ import annotations

import time

import numpy as np
import pytest
from pin_helpers import BayesOptimum, SimulatedClock, single_carrier_decisions, single_carrier_dp

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials, stage_state
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners.rollout import BasePolicy
from marsupial_deploy_ros.planning.priors import normal, pmf
from marsupial_deploy_ros.planning.problem import Problem

COIN = pmf([0, 1], [0.5, 0.5])
FIRST = pmf([9, 10], [0.5, 0.5])
ROLLOUTS = ("rollout_ssap", "lookahead_ssap")


def two_carrier_clash(prior=COIN, stages=3, first=FIRST):
    """Two carriers, one passenger each, their stage-0 points overlap; nothing else conflicts.

    Stage 0 has the prior ``first`` (the 9 and 10 observed there are in its support), later stages ``prior``.
    """
    conflicts = Conflicts.from_overlaps([[[0, 0], [1, 0]]], 2, stages)
    row = ((first or prior), *([prior] * (stages - 1)))
    return Problem(("0", "1"), np.array([1, 1]), stages, (row, row), conflicts)


def first_state(problem, values):
    obs = np.full((problem.n_carriers, problem.stages), np.nan)
    obs[:, 0] = values
    return stage_state(problem, obs, np.zeros(obs.shape, dtype=bool), 0)


# -- the best first action on a hand-built conflict ------------------------------------------------------


def test_clash_bayes_values_by_closed_form():
    # One passenger over the two coin stages after the clash: deploy a 1 at stage 1, else take stage 2.
    wait = 0.5 * 1 + 0.5 * 0.5
    q = BayesOptimum(two_carrier_clash()).q(0, (1, 1), (), {0: 10.0, 1: 9.0})
    assert q == pytest.approx({(0,): 10 + wait, (1,): 9 + wait, (0, 1): 9.5, (): 2 * wait})


@pytest.mark.parametrize("algorithm", [*ROLLOUTS, "exact", "mcts_ssap"])
def test_the_best_first_action_is_taken(algorithm):
    prob = two_carrier_clash()
    planner = make_planner(algorithm, seed=3, iterations=256)
    action = planner.decide(prob, first_state(prob, [10.0, 9.0]))
    assert np.asarray(action, dtype=bool).tolist() == [True, False]


@pytest.mark.parametrize("algorithm", ROLLOUTS)
def test_the_estimate_of_the_chosen_action_is_its_bayes_value(algorithm):
    prob = two_carrier_clash()
    planner = make_planner(algorithm, seed=1, iterations=256)
    planner.decide(prob, first_state(prob, [10.0, 9.0]))
    assert planner.last_info["expected_reward"] == pytest.approx(10.75, abs=0.15)
    assert planner.last_info["candidates"] == 4


def test_rollout_coordinate_search_reaches_the_best_action():
    # max_actions=2 < 4 joint actions: start from the base action (both deploy) and flip one carrier.
    prob = two_carrier_clash()
    planner = make_planner("rollout_ssap", seed=0, iterations=256, max_actions=2)
    action = planner.decide(prob, first_state(prob, [10.0, 9.0]))
    assert action.tolist() == [True, False]
    assert planner.last_info["candidates"] == 6  # two rounds of (current + 2 flips)
    assert planner.last_info["expected_reward"] == pytest.approx(10.75, abs=0.15)


def test_lookahead_keep_prunes_the_first_actions():
    prob = two_carrier_clash()
    for keep, candidates in ((1, 1), (2, 2), (0, 4)):
        planner = make_planner("lookahead_ssap", seed=0, iterations=64, keep=keep)
        action = planner.decide(prob, first_state(prob, [10.0, 9.0]))
        assert action.tolist() == [True, False], keep
        assert planner.last_info["candidates"] == candidates


def test_iterations_are_the_sample_budget():
    prob = two_carrier_clash()
    for algorithm, samples in (("rollout_ssap", 40), ("lookahead_ssap", 24)):
        planner = make_planner(algorithm, seed=0, iterations=samples)
        planner.decide(prob, first_state(prob, [10.0, 9.0]))
        assert planner.last_info["samples"] == samples


# -- deterministic futures: the base policy's value is exact ---------------------------------------------


def base_policy_problem(c1_next=12.0):
    """c0 and c1 hold one passenger; (c0, 0) overlaps (c1, 1); later values are certain.

    Carrier c0 sees 22 now, then 3 and 4; c1 sees 0 now, then 12 and 4. Hand values (x / (1 + k)):
      thesis base after c0 deploys now: c1's 12 / 2 = 6 > 4 deploys at stage 1 -> 11 + 6 = 17;
      marginal base: 6 - (22 - 11) < 4 waits, 4 at stage 2 -> 22 + 4 = 26;
      both deploy now: 22 + 0 = 22; nobody now: c1 takes 12 at stage 1, c0 forced 4 -> 16.
    """
    first = pmf([0, 30], [0.5, 0.5])
    priors = ((first, pmf([3], [1.0]), pmf([4], [1.0])), (first, pmf([c1_next], [1.0]), pmf([4], [1.0])))
    conflicts = Conflicts.from_overlaps([[[0, 0], [1, 1]]], 2, 3)
    return Problem(("c0", "c1"), np.array([1, 1]), 3, priors, conflicts)


OBS = np.array([[22.0, 3.0, 4.0], [0.0, 12.0, 4.0]])


@pytest.mark.parametrize(
    ("base", "deployments", "reward"),
    [("thesis", [[1, 0, 0], [0, 1, 0]], 17.0), ("marginal", [[1, 0, 0], [0, 0, 1]], 26.0)],
)
def test_ssap_conflict_base_policies_by_hand(base, deployments, reward):
    prob = base_policy_problem()
    res = run_trial(prob, make_planner("ssap_conflict", base=base), OBS)
    assert res.deployments.astype(int).tolist() == deployments
    assert res.reward == pytest.approx(reward)


@pytest.mark.parametrize(
    ("algorithm", "base", "action", "value"),
    [
        ("rollout_ssap", "thesis", [True, True], 22.0),
        ("rollout_ssap", "marginal", [True, False], 26.0),
        ("lookahead_ssap", "thesis", [True, False], 26.0),  # the stage-1 rollout waits for the 4
        ("lookahead_ssap", "marginal", [True, False], 26.0),
    ],
)
def test_rollout_values_are_the_base_policy_values(algorithm, base, action, value):
    prob = base_policy_problem()
    obs = OBS.copy()
    obs[:, 1:] = np.nan
    planner = make_planner(algorithm, seed=0, iterations=16, base=base)
    got = planner.decide(prob, stage_state(prob, obs, np.zeros((2, 3), dtype=bool), 0))
    assert got.tolist() == action
    assert planner.last_info["expected_reward"] == pytest.approx(value)
    # thresholds reported for the stage-0 decision: c0 waits for max(3, 4), c1 for 12 then 4
    assert planner.last_info["threshold"].tolist() == pytest.approx([4.0, 12.0])


# -- equality with optimal stopping where nothing couples the carriers -----------------------------------


def non_stationary_problem(valid=None):
    """Two carriers, no conflicts, a different prior at every stage (thresholds outside other supports)."""
    rng = np.random.default_rng(4)
    rows = []
    for _c in range(2):
        row = []
        for _j in range(6):
            base = float(rng.choice([0, 20, 60]))
            row.append(pmf([base, base + 3, base + 11], [0.5, 0.3, 0.2]))
        rows.append(tuple(row))
    return Problem(("a", "b"), np.array([2, 1]), 6, tuple(rows), Conflicts.none(2, 6), valid)


@pytest.mark.parametrize("algorithm", ["ssap", "ssap_conflict", *ROLLOUTS, "exact"])
@pytest.mark.parametrize("late_start", [False, True])
def test_without_conflicts_every_planner_stops_optimally(algorithm, late_start):
    valid = None
    if late_start:
        valid = np.ones((2, 6), dtype=bool)
        valid[0, :2] = False
        valid[1, 4] = False
    prob = non_stationary_problem(valid)
    for i, obs in enumerate(sample_trials(prob, 4, seed=8)):
        res = run_trial(prob, make_planner(algorithm, seed=i, iterations=32), obs)
        for c in range(2):
            stages = np.flatnonzero(prob.valid[c])
            supports = [tuple(map(list, prob.priors[c][j].support())) for j in stages]
            want = single_carrier_decisions(supports, int(prob.passengers[c]), list(obs[c, stages]))
            assert res.deployments[c, stages].tolist() == want, (algorithm, i, c)
            assert not res.deployments[c, ~prob.valid[c]].any()


@pytest.mark.parametrize("algorithm", ["ssap", "ssap_conflict", *ROLLOUTS])
def test_reported_thresholds_are_the_optimal_stopping_thresholds(algorithm):
    prob = non_stationary_problem()
    obs = sample_trials(prob, 1, seed=3)[0]
    planner = make_planner(algorithm, seed=0, iterations=8)
    dep = np.zeros((2, 6), dtype=bool)
    for j in range(6):
        state = stage_state(prob, obs, dep, j)
        dep[:, j] = planner.decide(prob, state)
        for c in range(2):
            supports = [tuple(map(list, prob.priors[c][s].support())) for s in range(6)]
            _, threshold = single_carrier_dp(supports, int(prob.passengers[c]))
            r = int(state.remaining[c])
            if r == 0:
                continue
            assert planner.last_info["threshold"][c] == pytest.approx(threshold(j, r)), (j, c)


def test_one_carrier_rollouts_equal_ssap_on_a_continuous_prior():
    prob = Problem.stationary(1, 2, 7, normal(5.0, 2.0))
    for i, obs in enumerate(sample_trials(prob, 4, seed=2)):
        want = run_trial(prob, make_planner("ssap"), obs).deployments
        for algorithm in (*ROLLOUTS, "ssap_conflict"):
            got = run_trial(prob, make_planner(algorithm, seed=i, iterations=16), obs).deployments
            assert np.array_equal(got, want), (algorithm, i)


# -- continuous priors with conflicts -------------------------------------------------------------------


@pytest.mark.parametrize("algorithm", [*ROLLOUTS, "mcts_ssap"])
def test_normal_prior_conflict_is_avoided(algorithm):
    # Deploy both into the clash: 20 / 2 + 19 / 2 = 19.5; c0 alone: 20 + E[X] = 25; c1 alone: 24.
    prob = two_carrier_clash(normal(5.0, 1.0), stages=2, first=None)
    planner = make_planner(algorithm, seed=2, iterations=256)
    action = planner.decide(prob, first_state(prob, [20.0, 19.0]))
    assert np.asarray(action).tolist() == [True, False]
    if algorithm != "mcts_ssap":
        assert planner.last_info["expected_reward"] == pytest.approx(25.0, abs=0.4)


# -- quality against the Bayes optimum on small random instances -----------------------------------------


def small_instance(seed):
    rng = np.random.default_rng(seed)
    overlaps = [[[0, int(rng.integers(4))], [1, int(rng.integers(4))]] for _ in range(3)]
    prior = pmf([0, 2, 5], [0.3, 0.4, 0.3])
    return Problem.stationary(2, 2, 4, prior, Conflicts.from_overlaps(overlaps, 2, 4))


@pytest.mark.parametrize("algorithm", ROLLOUTS)
def test_regret_against_the_bayes_optimum_is_small(algorithm):
    """Sum over stages of max_a Q*(a) - Q*(chosen), by brute-force expectimax, is a few % of V*."""
    regrets, values = [], []
    for seed in range(3):
        prob = small_instance(seed)
        bayes = BayesOptimum(prob)
        values.append(bayes.initial_value())
        for t, obs in enumerate(sample_trials(prob, 4, seed=10 + seed)):
            planner = make_planner(algorithm, seed=t, iterations=128 if algorithm == "rollout_ssap" else 24)
            dep = np.zeros(obs.shape, dtype=bool)
            regret = 0.0
            for j in range(prob.stages):
                state = stage_state(prob, obs, dep, j)
                act = planner.decide(prob, state)
                history = tuple(sorted((int(c * 4 + s), float(obs[c, s])) for c, s in np.argwhere(dep)))
                x = {c: float(obs[c, j]) for c in range(2)}
                q = bayes.q(j, tuple(int(r) for r in state.remaining), history, x)
                regret += max(q.values()) - q[tuple(int(c) for c in np.flatnonzero(act))]
                dep[:, j] = act
            regrets.append(regret)
    assert np.mean(regrets) < 0.03 * np.mean(values)


# -- time budgets ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("algorithm", ROLLOUTS)
@pytest.mark.parametrize("max_actions", [64, 2])
def test_a_time_budget_is_used_until_its_deadline(algorithm, max_actions):
    prob = two_carrier_clash()
    planner = make_planner(algorithm, seed=0, time_budget=0.1, max_actions=max_actions)
    start = time.perf_counter()
    action = planner.decide(prob, first_state(prob, [10.0, 9.0]))
    assert time.perf_counter() - start >= 0.1 or max_actions == 2  # coordinate search sizes one batch
    assert action.tolist() == [True, False]
    assert planner.last_info["samples"] >= 8


def test_options_are_checked():
    with pytest.raises(PlanningError, match=r"^max_actions: must be in \[2, 1048576\], got 1$"):
        make_planner("rollout_ssap", max_actions=1)
    with pytest.raises(PlanningError, match=r"^iterations: must be >= 1"):
        make_planner("rollout_ssap", iterations=0)
    with pytest.raises(PlanningError, match=r"^keep: must be in \[0, 1048576\], got -1$"):
        make_planner("lookahead_ssap", keep=-1)
    with pytest.raises(PlanningError, match=r"^prune_samples: must be >= 1, got 0$"):
        make_planner("lookahead_ssap", prune_samples=0)
    with pytest.raises(PlanningError, match=r"^max_cells: unknown option for ssap_conflict"):
        make_planner("ssap_conflict", max_cells=4)
    with pytest.raises(PlanningError, match=r"^keep: unknown option for rollout_ssap"):
        make_planner("rollout_ssap", keep=4)


# -- lookahead's second stage: forced carriers, too many actions, the work cap --------------------------


def forced_second_stage_problem():
    """c0 sees 22 and c1 sees 0 at stage 0, overlapping; c1's certain 12 at stage 1 overlaps c0's stage 0.

    By hand: c0 now and c1 forced at 1: 22/2 + 12/2 = 17; both now: 22/2 + 0/2 = 11; c1 now: 0 + 3;
    nobody now: both forced at 1, 3 + 12 = 15. Skipping c1's forced deployment would be worth 22.
    """
    first = pmf([0, 30], [0.5, 0.5])
    priors = ((first, pmf([3], [1.0])), (first, pmf([12], [1.0])))
    conflicts = Conflicts.from_overlaps([[[0, 0], [1, 1]], [[0, 0], [1, 0]]], 2, 2)
    return Problem(("c0", "c1"), np.array([1, 1]), 2, priors, conflicts)


def test_lookahead_never_skips_a_forced_deployment_at_the_next_stage():
    prob = forced_second_stage_problem()
    obs = np.array([[22.0, np.nan], [0.0, np.nan]])
    planner = make_planner("lookahead_ssap", seed=0, iterations=8)
    action = planner.decide(prob, stage_state(prob, obs, np.zeros((2, 2), dtype=bool), 0))
    assert action.tolist() == [True, False]
    assert planner.last_info["expected_reward"] == pytest.approx(17.0)


def three_carrier_problem():
    """base_policy_problem plus c2: invalid at stage 0, then a certain 6 and 5, no conflicts (+6)."""
    two = base_policy_problem()
    first = two.priors[0][0]
    priors = (*two.priors, (first, pmf([6], [1.0]), pmf([5], [1.0])))
    valid = np.ones((3, 3), dtype=bool)
    valid[2, 0] = False
    conflicts = Conflicts.from_overlaps([[[0, 0], [1, 1]]], 3, 3)
    return Problem(("c0", "c1", "c2"), np.array([1, 1, 1]), 3, priors, conflicts, valid)


@pytest.mark.parametrize(
    ("max_actions", "action", "value"),
    [(8, [True, False, False], 32.0), (4, [True, True, False], 28.0)],  # 4: 8 second actions -> rollout
)
def test_lookahead_falls_back_to_rollout_when_the_next_stage_has_too_many_actions(max_actions, action, value):
    prob = three_carrier_problem()
    obs = np.full((3, 3), np.nan)
    obs[:2, 0] = [22.0, 0.0]
    planner = make_planner("lookahead_ssap", seed=0, iterations=8, max_actions=max_actions)
    got = planner.decide(prob, stage_state(prob, obs, np.zeros((3, 3), dtype=bool), 0))
    assert got.tolist() == action
    assert planner.last_info["expected_reward"] == pytest.approx(value)


def test_lookahead_work_cap_shrinks_both_sample_counts_alike():
    # Clash at stage 0: A = 4 first actions, at most B = 4 second ones, one stage after j + 1, C = 2:
    # a round is A * B * S1 * S2 * 1 * C = 32 * 32 * 64 = 65536 cells with S1 = 32, S2 = 64.
    prob = two_carrier_clash()
    state = first_state(prob, [10.0, 9.0])

    def run(**options):
        planner = make_planner("lookahead_ssap", seed=5, **options)
        action = planner.decide(prob, state)
        return action.tolist(), planner.last_info["expected_reward"]

    free = run(iterations=32, max_cells=0)
    assert run(iterations=32, max_cells=65536) == free  # at the cap: unchanged
    # half the cap: both counts shrink by sqrt(1/2): S1 = int(32 * 0.707) = 22, S2 = int(64 * 0.707) = 45
    assert run(iterations=32, max_cells=32768) == run(iterations=22, inner=45, max_cells=0)
    assert run(iterations=32, max_cells=65535) != free
    tiny = run(iterations=32, max_cells=1)  # floors: S1 = 4, S2 = 8
    assert tiny == run(iterations=4, inner=8, max_cells=0)


@pytest.mark.parametrize(("stages", "cells"), [(2, 4 * 1 * 32 * 64 * 1 * 2), (4, 4 * 4 * 32 * 64 * 2 * 2)])
def test_lookahead_work_cap_counts_the_stages_after_the_next(stages, cells):
    # (stages left after j + 1) is at least 1: 2 stages -> 1 (second stage forced: B = 1), 4 -> 2
    prob = two_carrier_clash(stages=stages)
    state = first_state(prob, [10.0, 9.0])

    def run(**options):
        planner = make_planner("lookahead_ssap", seed=5, **options)
        return planner.decide(prob, state).tolist(), planner.last_info["expected_reward"]

    assert run(iterations=32, max_cells=cells) == run(iterations=32, max_cells=0)
    assert run(iterations=32, max_cells=cells // 2) == run(iterations=22, inner=45, max_cells=0)


def test_class_defaults_are_the_registry_defaults():
    from marsupial_deploy_ros.planning.planners.rollout import LookaheadPlanner, RolloutPlanner

    assert LookaheadPlanner().samples == 32 == make_planner("lookahead_ssap").samples
    assert RolloutPlanner().samples == 256 == make_planner("rollout_ssap").samples
    assert LookaheadPlanner().keep == 4 and LookaheadPlanner().prune_samples == 128
    assert LookaheadPlanner().max_cells == 1 << 19 and LookaheadPlanner().inner is None
    assert RolloutPlanner().max_actions == 64 and RolloutPlanner().base is BasePolicy.THESIS


def test_marginal_loss_is_what_the_deployment_takes_from_its_neighbour():
    # c0 deploys 5 now; c1's certain 14 at stage 1 overlaps it. Marginal gain of c1 there:
    # 14 / 2 - (5 / 1 - 5 / 2) = 4.5 > 4 (the stage-2 value): deploy -> 5 / 2 + 14 / 2 = 9.5.
    prob = base_policy_problem(c1_next=14.0)
    obs = np.array([[5.0, 3.0, 4.0], [0.0, 14.0, 4.0]])
    res = run_trial(prob, make_planner("ssap_conflict", base="marginal"), obs)
    assert res.deployments.astype(int).tolist() == [[1, 0, 0], [0, 1, 0]]
    assert res.reward == pytest.approx(9.5)


def test_lookahead_with_too_many_first_actions_is_the_rollout():
    # 2 free carriers = 4 first actions > max_actions = 2: rollout_ssap's coordinate search decides
    # (thesis base: c0 now and c1 now, 22), not the lookahead (26) -- although keep=2 would leave two
    # first actions whose next stages fit max_actions.
    prob = base_policy_problem()
    obs = OBS.copy()
    obs[:, 1:] = np.nan
    planner = make_planner("lookahead_ssap", seed=0, iterations=16, max_actions=2, keep=2)
    got = planner.decide(prob, stage_state(prob, obs, np.zeros((2, 3), dtype=bool), 0))
    assert got.tolist() == [True, True]
    assert planner.last_info["expected_reward"] == pytest.approx(22.0)


def test_coordinate_search_with_a_long_budget_runs_every_round():
    prob = two_carrier_clash()
    planner = make_planner("rollout_ssap", seed=0, time_budget=30.0, max_actions=2)
    assert planner.decide(prob, first_state(prob, [10.0, 9.0])).tolist() == [True, False]
    assert planner.last_info["candidates"] == 6  # both rounds: the deadline is far away


def test_many_conflicted_points_give_the_same_estimates():
    # 45 extra carriers with no passenger and no valid stage, their 135 points all in overlaps: the
    # reward takes its sparse path (> 128 conflicted points) but nothing they hold can deploy.
    clash = two_carrier_clash()
    C = 47
    valid = np.zeros((C, 3), dtype=bool)
    valid[:2] = True
    row = clash.priors[0]
    overlaps = [[[0, 0], [1, 0]]] + [[[c, j], [c + 1, j]] for c in range(2, C - 1) for j in range(3)]
    dense_conflicts = Conflicts.from_overlaps([[[0, 0], [1, 0]]], C, 3)
    sparse_conflicts = Conflicts.from_overlaps(overlaps, C, 3)
    passengers = np.array([1, 1] + [0] * (C - 2))
    dense = Problem(tuple(map(str, range(C))), passengers, 3, (row,) * C, dense_conflicts, valid)
    sparse = Problem(tuple(map(str, range(C))), passengers, 3, (row,) * C, sparse_conflicts, valid)
    results = []
    for prob in (dense, sparse):
        obs = np.full((C, 3), np.nan)
        obs[:2, 0] = [10.0, 9.0]
        planner = make_planner("rollout_ssap", seed=4, iterations=64)
        action = planner.decide(prob, stage_state(prob, obs, np.zeros((C, 3), dtype=bool), 0))
        results.append((action.tolist(), planner.last_info["expected_reward"]))
    assert results[0] == results[1]
    assert results[0][0][:2] == [True, False]


def test_one_prune_sample_is_enough():
    prob = two_carrier_clash()
    planner = make_planner("lookahead_ssap", seed=0, iterations=16, keep=1, prune_samples=1)
    assert planner.decide(prob, first_state(prob, [10.0, 9.0])).shape == (2,)


def five_carrier_clash():
    """Five carriers, one passenger each, all five stage-0 points in one overlap: five free carriers."""
    conflicts = Conflicts.from_overlaps([[[c, 0] for c in range(5)]], 5, 3)
    row = (FIRST, COIN, COIN)
    return Problem(tuple(map(str, range(5))), np.array([1] * 5), 3, (row,) * 5, conflicts)


@pytest.mark.parametrize(("budget", "samples"), [(408, 100), (8 + 4 * 3, 8), (4, 8), (8 + 4 * 5000, 1000)])
def test_coordinate_search_sizes_its_samples_from_the_timed_probe(monkeypatch, budget, samples):
    # The probe simulates 8 futures (8 cost); the rest of the budget is shared by min(free, 4) = 4
    # rounds: (budget - 8) / (4 * cost) futures, at least 8, at most the planner's ``samples``.
    from marsupial_deploy_ros.planning.planners import rollout

    cost = 1.0 / 1024  # a power of two: the arithmetic is exact
    clock = SimulatedClock(rollout.simulate, cost)
    clock.now = 64.0  # the clock's origin is arbitrary: only differences count
    monkeypatch.setattr(rollout, "time", clock)
    monkeypatch.setattr(rollout, "simulate", clock.simulate)
    prob = five_carrier_clash()
    planner = make_planner("rollout_ssap", seed=0, iterations=1000, time_budget=budget * cost, max_actions=2)
    planner.decide(prob, first_state(prob, [10.0, 9.0, 9.0, 9.0, 9.0]))
    assert planner.last_info["samples"] == samples


@pytest.mark.parametrize(
    ("max_actions", "deploy", "go_on"),
    [(64, [10.75, 9.75], [9.75, 10.75]), (2, [10.75, 9.5], [1.5, 10.75])],
)
def test_reported_deploy_and_continue_values_are_the_compared_estimates(max_actions, deploy, go_on):
    # Per carrier, the best estimate among the scored actions that deploy it and that do not (Bayes
    # values by closed form above: (0,) 10.75, (1,) 9.75, (0, 1) 9.5, () 1.5). The coordinate search
    # reports its last round, the flips of [True, False]: itself, [False, False] and [True, True].
    prob = two_carrier_clash()
    planner = make_planner("rollout_ssap", seed=1, iterations=512, max_actions=max_actions)
    planner.decide(prob, first_state(prob, [10.0, 9.0]))
    assert planner.last_info["deploy_value"] == pytest.approx(deploy, abs=0.15)
    assert planner.last_info["continue_value"] == pytest.approx(go_on, abs=0.15)


def test_futures_simulated_in_chunks_give_the_same_estimates(monkeypatch):
    from marsupial_deploy_ros.planning.planners import rollout

    prob = two_carrier_clash()
    infos = []
    for cells in (rollout.BATCH_CELLS, 13):  # 13 cells: chunks of 13 // (4 actions x 6 points) -> 1 future
        monkeypatch.setattr(rollout, "BATCH_CELLS", cells)
        planner = make_planner("rollout_ssap", seed=2, iterations=64)
        planner.decide(prob, first_state(prob, [10.0, 9.0]))
        infos.append((planner.last_info["expected_reward"], planner.last_info["samples"]))
    assert infos[0] == infos[1]


@pytest.mark.parametrize("algorithm", ROLLOUTS)
@pytest.mark.parametrize(("hazard", "action"), [(0.0, [False, True]), (0.99, [True, True])])
def test_a_mission_likely_to_end_deploys_now(algorithm, hazard, action):
    # Both see 1 now; their certain 10s at stage 1 overlap, stage 2 holds 0. With the known horizon one
    # waits (1 + 10 = 11); when the mission ends after this stage with probability 0.99, waiting is
    # worth 0.01 x 10 (the futures after a sampled end hold 0) and both deploy now (2).
    from marsupial_deploy_ros.planning.horizon import horizon_from_spec

    conflicts = Conflicts.from_overlaps([[[0, 1], [1, 1]]], 2, 3)
    row = (pmf([1], [1.0]), pmf([10], [1.0]), pmf([0], [1.0]))
    horizon = horizon_from_spec(hazard)
    prob = Problem(("0", "1"), np.array([1, 1]), 3, (row, row), conflicts, horizons=horizon)
    planner = make_planner(algorithm, seed=0, iterations=64)
    got = planner.decide(prob, first_state(prob, [1.0, 1.0]))
    assert sorted(got.tolist()) == action


@pytest.mark.parametrize(("samples", "budget", "used"), [(256, 3 * 64, 192), (20, 50, 60), (3, 20, 24)])
def test_a_time_budget_scores_in_batches_of_at_most_64_futures(monkeypatch, samples, budget, used):
    # Enumerated actions under a time budget: batches of min(samples, 64) futures (at least 8) until
    # the deadline; the simulated clock moves one cost per future, so the batches that fit are counted.
    from marsupial_deploy_ros.planning.planners import rollout

    cost = 1.0 / 1024
    clock = SimulatedClock(rollout.simulate, cost)
    monkeypatch.setattr(rollout, "time", clock)
    monkeypatch.setattr(rollout, "simulate", clock.simulate)
    prob = two_carrier_clash()
    planner = make_planner("rollout_ssap", seed=0, iterations=samples, time_budget=budget * cost)
    planner.decide(prob, first_state(prob, [10.0, 9.0]))
    assert planner.last_info["samples"] == used


def test_a_learning_carrier_samples_its_futures_from_its_posterior_predictive():
    # Dirichlet over {0, 10} with concentration (1, 1): the prior predictive mean is 5; after its own
    # 10, c0's is 10 x 2/3, after its own 0, c1's is 10 x 1/3.
    from marsupial_deploy_ros.planning.learning import dirichlet
    from marsupial_deploy_ros.planning.planners import rollout

    clash = Conflicts.from_overlaps([[[0, 0], [1, 0]]], 2, 4)
    prob = Problem.stationary(2, 1, 4, dirichlet([0, 10], [1, 1]), clash)
    ctx = rollout.make_context(rollout._static(prob), first_state(prob, [10.0, 0.0]))
    x = rollout.sample_futures(ctx, np.random.default_rng(0), 6000).reshape(-1, 2, 4)
    assert x[:, :, 0].tolist() == [[10.0, 0.0]] * 6000
    assert x[:, 0, 1:].mean() == pytest.approx(20 / 3, abs=0.2)
    assert x[:, 1, 1:].mean() == pytest.approx(10 / 3, abs=0.2)


@pytest.mark.parametrize(("budget", "rounds"), [(3 * 64, 3), (3 * 64 + 32, 4), (1, 1)])
def test_lookahead_rounds_repeat_until_the_deadline(monkeypatch, budget, rounds):
    # S1 = 4 observations x S2 = 8 futures: a round simulates 32 futures to choose the second actions
    # and 32 to score them (64 costs); rounds repeat until the clock reaches the deadline.
    from marsupial_deploy_ros.planning.planners import rollout

    cost = 1.0 / 1024
    clock = SimulatedClock(rollout.simulate, cost)
    monkeypatch.setattr(rollout, "time", clock)
    monkeypatch.setattr(rollout, "simulate", clock.simulate)
    prob = two_carrier_clash()
    planner = make_planner("lookahead_ssap", seed=0, iterations=4, time_budget=budget * cost)
    assert planner.decide(prob, first_state(prob, [10.0, 9.0])).tolist() == [True, False]
    assert planner.last_info["samples"] == 4 * rounds
    assert clock.now == 64 * rounds * cost


def test_lookahead_without_a_free_carrier_returns_the_base_action_unscored():
    prob = non_stationary_problem()
    obs = sample_trials(prob, 1, seed=3)[0]
    planner = make_planner("lookahead_ssap", seed=0, iterations=8)
    planner.decide(prob, stage_state(prob, obs, np.zeros((2, 6), dtype=bool), 0))
    assert (planner.last_info["candidates"], planner.last_info["samples"]) == (1, 0)


def test_coordinate_search_stops_at_the_first_round_without_a_gain():
    # Five carriers clash at stage 0 seeing 10, 9 and three 0.5s; each waiting one is worth 0.75.
    # The base action deploys the 10 and the 9 (9.5 + 2.25); round 1 takes back the 9 (10 + 3 = 13),
    # round 2 finds no gain and the search stops there: 2 rounds of 6 candidates, not 5.
    prob = five_carrier_clash()
    planner = make_planner("rollout_ssap", seed=0, iterations=512, max_actions=2)
    action = planner.decide(prob, first_state(prob, [10.0, 9.0, 0.5, 0.5, 0.5]))
    assert action.tolist() == [True, False, False, False, False]
    assert planner.last_info["candidates"] == 12
    assert planner.last_info["expected_reward"] == pytest.approx(13.0, abs=0.2)


def test_marginal_loss_counts_the_neighbours_own_deployed_neighbours():
    # c0's 5 and c1's 6 are deployed at stage 0, overlapping; c2's stage-1 point overlaps c1's. c2
    # sees 10 (then a certain 3): its marginal gain is 10 / 2 minus what it takes from c1's 6, which
    # already shares with c0: 6 / 2 - 6 / 3 = 1, so 4 > 3 (deploy); counting c1 alone would take 3.
    conflicts = Conflicts.from_overlaps([[[0, 0], [1, 0]], [[1, 0], [2, 1]]], 3, 3)
    row = (pmf([0, 6], [0.5, 0.5]), pmf([0, 10], [0.5, 0.5]), pmf([3], [1.0]))
    prob = Problem(("a", "b", "c"), np.array([1, 1, 1]), 3, (row,) * 3, conflicts)
    obs = np.array([[5.0, 0.0, np.nan], [6.0, 0.0, np.nan], [0.0, 10.0, np.nan]])
    dep = np.zeros((3, 3), dtype=bool)
    dep[:2, 0] = True
    planner = make_planner("ssap_conflict", base="marginal")
    assert planner.decide(prob, stage_state(prob, obs, dep, 1)).tolist() == [False, False, True]


@pytest.mark.parametrize(
    ("one_point", "cells", "samples", "calls"),
    [
        # two carriers x three stages = 6 points, 2 actions: 12 cells per future
        (False, 40, 8, [8, 3, 3, 2]),  # 40 // 12 = 3 futures per chunk
        (False, 12, 3, [3, 1, 1, 1]),  # 12 // 12 = 1
        (False, 5, 3, [3, 1, 1, 1]),  # fewer cells than one future holds: still one future per chunk
        (False, 10_000, 8, [8]),  # everything in one batch
        # one carrier, one stage, one action: 1 cell per future
        (True, 4, 5, [5, 4, 1]),
    ],
)
def test_simulated_futures_are_split_into_chunks_of_at_most_the_batch_cells(
    monkeypatch, one_point, cells, samples, calls
):
    # simulate's memory bound: a batch holds at most BATCH_CELLS (actions x futures x points) cells, and
    # at least one future; the chunked rewards are the whole batch's, bit for bit.
    from marsupial_deploy_ros.planning.planners import rollout

    if one_point:
        prob = Problem(("0",), np.array([1]), 1, ((FIRST,),), Conflicts.from_overlaps([], 1, 1))
        state = first_state(prob, [10.0])
        actions = np.array([[True]])
    else:
        prob = two_carrier_clash()
        state = first_state(prob, [10.0, 9.0])
        actions = np.array([[False, False], [True, False]])
    ctx = rollout.make_context(rollout._static(prob), state)
    x = rollout.sample_futures(ctx, np.random.default_rng(4), samples)
    whole = rollout.simulate(ctx, actions, x)
    seen = []
    inner = rollout.simulate

    def spy(ctx, actions, x, *args, **kwargs):
        seen.append(x.shape[0])
        return inner(ctx, actions, x, *args, **kwargs)

    monkeypatch.setattr(rollout, "simulate", spy)
    monkeypatch.setattr(rollout, "BATCH_CELLS", cells)
    chunked = rollout.simulate(ctx, actions, x)
    assert seen == calls
    assert chunked.shape == (len(actions), samples)
    assert np.array_equal(chunked, whole)


def test_simulating_no_action_gives_no_rewards():
    # (A, S) rewards for A = 0 actions: an empty (0, S) array, whatever the batch size.
    from marsupial_deploy_ros.planning.planners import rollout

    prob = two_carrier_clash()
    ctx = rollout.make_context(rollout._static(prob), first_state(prob, [10.0, 9.0]))
    x = rollout.sample_futures(ctx, np.random.default_rng(0), 5)
    assert rollout.simulate(ctx, np.zeros((0, 2), dtype=bool), x).shape == (0, 5)


def test_a_carrier_without_a_valid_stage_gives_finite_discounts_without_a_numpy_warning():
    # The conflict discount's mean rate divides by a carrier's valid stages, at least 1: a carrier that
    # never has a valid stage (and so no passenger) makes no 0 / 0. Nothing overlaps carrier 0: discount 1.
    from marsupial_deploy_ros.planning.planners import rollout

    valid = np.array([[True, True, True], [False, False, False]])
    prob = Problem.stationary(2, np.array([1, 0]), 3, COIN, Conflicts.from_overlaps([], 2, 3), valid=valid)
    with np.errstate(all="raise"):
        st = rollout._static(prob)
    assert st.discount[0].tolist() == [1.0, 1.0, 1.0, 1.0] and np.isfinite(st.discount).all()
    assert np.isfinite(st.kept).all()


def test_the_largest_max_actions_and_keep_decide_as_any_limit_above_the_candidates():
    # max_actions and keep at their limit (MAX_JOINT_ACTIONS) enumerate and keep every candidate: the
    # same decision, estimate and futures as the defaults, which already hold the 4 joint actions here;
    # one more is refused by the class itself.
    from marsupial_deploy_ros.planning.planners.rollout import LookaheadPlanner, RolloutPlanner
    from marsupial_deploy_ros.planning.stage_view import MAX_JOINT_ACTIONS

    prob = two_carrier_clash()
    state = first_state(prob, [10.0, 9.0])
    for algorithm, limit, usual in (
        ("rollout_ssap", {"max_actions": MAX_JOINT_ACTIONS}, {}),
        ("lookahead_ssap", {"max_actions": MAX_JOINT_ACTIONS, "keep": MAX_JOINT_ACTIONS}, {"keep": 0}),
    ):
        largest = make_planner(algorithm, seed=0, iterations=64, **limit)
        default = make_planner(algorithm, seed=0, iterations=64, **usual)
        assert largest.decide(prob, state).tolist() == default.decide(prob, state).tolist()
        assert largest.last_info["expected_reward"] == default.last_info["expected_reward"]
        assert largest.last_info["candidates"] == default.last_info["candidates"] == 4
    with pytest.raises(PlanningError, match=r"^max_actions: must be in \[2, 1048576\], got 1048577$"):
        RolloutPlanner(max_actions=MAX_JOINT_ACTIONS + 1)
    with pytest.raises(PlanningError, match=r"^keep: must be in \[0, 1048576\], got 1048577$"):
        LookaheadPlanner(keep=MAX_JOINT_ACTIONS + 1)
    with pytest.raises(PlanningError, match=r"^max_actions: must be in \[2, 1048576\], got 1048577$"):
        LookaheadPlanner(max_actions=MAX_JOINT_ACTIONS + 1)
