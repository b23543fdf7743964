"""rollout_ssap / lookahead_ssap / ssap_conflict: feasibility, no look-ahead, reproducibility, the
vectorised simulation against a direct loop, policy improvement over the base policy, large C."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.experiments.instances import random_instance
from marsupial_deploy_ros.experiments.sweep import mean_sem
from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials, stage_state
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners import rollout
from marsupial_deploy_ros.planning.planners.exact import solver_for
from marsupial_deploy_ros.planning.priors import Pmf, Poisson
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.stage_view import StageView

PLANNERS = ["rollout_ssap", "lookahead_ssap", "rollout_fleet", "ssap_conflict", "exact"]
PRIOR = Pmf([0, 1, 2, 3, 5, 8], [0.1, 0.2, 0.3, 0.2, 0.15, 0.05])


def instance(seed=0, C=3, N=6, D=2, n_overlaps=4, valid=None, prior=PRIOR):
    rng = np.random.default_rng(seed)
    overlaps = []
    for _ in range(n_overlaps):
        cs = rng.choice(C, int(rng.integers(2, C + 1)), replace=False)
        overlaps.append([[int(c), int(rng.integers(N))] for c in cs])
    return Problem.stationary(C, D, N, prior, Conflicts.from_overlaps(overlaps, C, N), valid=valid)


class Recorder:
    """Wraps a planner and records its raw (un-enforced) actions with the state's masks."""

    def __init__(self, planner):
        self.inner, self.name, self.raw = planner, planner.name, []

    def decide(self, problem, state):
        action = np.asarray(self.inner.decide(problem, state), dtype=bool)
        view = StageView.of(problem, state)
        self.raw.append((action, view.allowed, view.forced))
        return action


@pytest.mark.parametrize("algorithm", PLANNERS)
def test_payloads_invalid_stages_and_raw_actions_feasible(algorithm):
    valid = np.ones((3, 6), dtype=bool)
    valid[0, :2] = False  # late start
    valid[2, 4:] = False  # early finish
    prob = instance(valid=valid)
    for i, obs in enumerate(sample_trials(prob, 3, seed=1)):
        obs = obs.copy()
        if algorithm != "exact" or i == 0:
            obs[1, 3] = np.nan  # carrier 1 stalls at stage 3 (not in the schedule)
        rec = Recorder(make_planner(algorithm, seed=i, iterations=64))
        res = run_trial(prob, rec, obs)
        assert res.deployments.sum(axis=1).tolist() == [2, 2, 2]
        assert not np.any(res.deployments & np.isnan(obs))
        for action, allowed, forced in rec.raw:  # the planner itself already respects both rules
            assert not np.any(action & ~allowed)
            assert np.all(action[forced])


@pytest.mark.parametrize("algorithm", PLANNERS)
def test_no_look_ahead(algorithm):
    prob = instance(seed=2)
    obs = sample_trials(prob, 1, seed=3)[0]
    other = obs.copy()
    j = 2
    other[:, j + 1 :] = np.random.default_rng(9).choice([0.0, 8.0], other[:, j + 1 :].shape)
    a = run_trial(prob, make_planner(algorithm, seed=5, iterations=64), obs)
    b = run_trial(prob, make_planner(algorithm, seed=5, iterations=64), other)
    assert np.array_equal(a.deployments[:, : j + 1], b.deployments[:, : j + 1])


@pytest.mark.parametrize("algorithm", ["rollout_ssap", "lookahead_ssap"])
def test_seeded_reproducible(algorithm):
    prob = instance(seed=4)
    obs = sample_trials(prob, 1, seed=4)[0]
    runs = [run_trial(prob, make_planner(algorithm, seed=7, iterations=32), obs) for _ in range(2)]
    assert np.array_equal(runs[0].deployments, runs[1].deployments)


def direct_base_policy(prob, values, deployed, remaining, start):
    """Conflict-adjusted SSAP by plain loops from stage ``start`` on (the rollout's base policy)."""
    C, N = values.shape
    adj = prob.conflicts.adjacency
    dep, r = deployed.copy(), remaining.copy()
    for s in range(start, N):
        act = np.zeros(C, dtype=bool)
        for c in range(C):
            n = int(prob.valid[c, s:].sum())
            if not prob.valid[c, s] or r[c] == 0:
                continue
            k = sum(1 for q in range(C * N) if dep.flat[q] and adj[c * N + s, q])
            th = prob.thresholds(c).table[n, r[c]]
            act[c] = r[c] >= n or values[c, s] / (1 + k) > th
        dep[:, s] = act
        r -= act
    return dep


def test_simulation_matches_direct_loop():
    prob = instance(seed=6, C=3, N=7, D=2, n_overlaps=5)
    obs = sample_trials(prob, 1, seed=6)[0]
    dep = np.zeros((3, 7), dtype=bool)
    dep[0, 0] = dep[2, 1] = True
    state = stage_state(prob, obs, dep, 2)
    ctx = rollout.make_context(rollout._static(prob), state)
    x = rollout.sample_futures(ctx, np.random.default_rng(0), 40)
    actions = np.array([[False, False, False], [True, False, True], [False, True, False]])
    actions &= StageView.of(prob, state).allowed
    got = rollout.simulate(ctx, actions, x)
    for a, act in enumerate(actions):
        for s in range(x.shape[0]):
            values = x[s].reshape(3, 7)
            d0 = state.deployed.copy()
            d0[:, 2] = act
            full = direct_base_policy(prob, values, d0, state.remaining - act, 3)
            assert got[a, s] == pytest.approx(prob.conflicts.reward(values, full))


def test_common_random_numbers_and_sample_budget():
    prob = instance(seed=8)
    obs = sample_trials(prob, 1, seed=8)[0]
    state = stage_state(prob, obs, np.zeros((3, 6), dtype=bool), 0)
    planner = make_planner("rollout_ssap", seed=1, iterations=100)
    planner.decide(prob, state)
    assert planner.last_info["samples"] == 100
    assert planner.last_info["candidates"] <= 8


def test_no_conflicts_reduces_to_ssap():
    """Without conflicts every carrier is independent: rollout_ssap must take SSAP's decisions."""
    prob = Problem.stationary(3, 2, 8, PRIOR)
    for i, obs in enumerate(sample_trials(prob, 5, seed=2)):
        a = run_trial(prob, make_planner("rollout_ssap", seed=i), obs)
        b = run_trial(prob, make_planner("ssap"), obs)
        assert np.array_equal(a.deployments, b.deployments)


def test_rollout_not_worse_than_base_policy_on_paired_trials():
    diffs = []
    for i in range(6):
        prob = random_instance(100 + i)
        for t, obs in enumerate(sample_trials(prob, 15, seed=200 + i)):
            r = run_trial(prob, make_planner("rollout_ssap", seed=t, iterations=128), obs).reward
            b = run_trial(prob, make_planner("ssap_conflict"), obs).reward
            diffs.append(r - b)
    m, se = mean_sem(diffs)
    assert m > -3 * se


def test_rollout_close_to_exact_by_regret():
    """Sum of exact one-step losses of rollout_ssap's decisions stays small (a few % of V*)."""
    prob = random_instance(3)
    solver = solver_for(prob)
    v = solver.initial_value()
    losses = []
    for t, obs in enumerate(sample_trials(prob, 10, seed=11)):
        planner = make_planner("rollout_ssap", seed=t)
        dep = np.zeros(obs.shape, dtype=bool)
        loss = 0.0
        for j in range(prob.stages):
            state = stage_state(prob, obs, dep, j)
            act = planner.decide(prob, state)
            qs = dict(
                solver.q_at(j, state.remaining, solver.active_from_history(j, state.remaining, dep), obs)
            )
            loss += max(qs.values()) - qs[tuple(int(c) for c in np.flatnonzero(act))]
            dep[:, j] = act
        losses.append(loss)
    assert np.mean(losses) / v < 0.05


@pytest.mark.parametrize("algorithm", ["rollout_ssap", "lookahead_ssap"])
def test_twenty_carriers_use_coordinate_search(algorithm):
    C, N = 20, 12
    rng = np.random.default_rng(0)
    overlaps = [[[int(c), int(rng.integers(N))] for c in rng.choice(C, 3, replace=False)] for _ in range(30)]
    prob = Problem.stationary(C, 3, N, Poisson(4.0), Conflicts.from_overlaps(overlaps, C, N))
    obs = sample_trials(prob, 1, seed=0)[0]
    planner = make_planner(algorithm, seed=0, iterations=16)
    planner.decide(prob, stage_state(prob, obs, np.zeros((C, N), dtype=bool), 0))
    assert 1 < planner.last_info["candidates"] <= C * (C + 1)  # single flips, never 2^20
    res = run_trial(prob, make_planner(algorithm, seed=0, iterations=16), obs)
    assert res.deployments.sum(axis=1).tolist() == [3] * C


def test_time_budget_mode():
    prob = instance(seed=9)
    obs = sample_trials(prob, 1, seed=9)[0]
    for name in ("rollout_ssap", "lookahead_ssap"):
        res = run_trial(prob, make_planner(name, seed=0, time_budget=0.005), obs)
        assert res.deployments.sum(axis=1).tolist() == [2, 2, 2]


def test_bad_options_raise_planning_error():
    with pytest.raises(PlanningError, match="unknown option"):
        make_planner("rollout_ssap", depth=3)
    with pytest.raises(PlanningError, match="base"):
        make_planner("rollout_ssap", base="greedy")
    with pytest.raises(PlanningError, match="inner"):
        make_planner("lookahead_ssap", inner=0)


def test_marginal_base_policy_runs():
    prob = instance(seed=10)
    obs = sample_trials(prob, 1, seed=10)[0]
    res = run_trial(prob, make_planner("rollout_ssap", seed=0, iterations=32, base="marginal"), obs)
    assert res.deployments.sum(axis=1).tolist() == [2, 2, 2]
