"""rollout_fleet: agreement with rollout_ssap and SSAP where they must agree, the horizon's SSAP tail,
the parallel rollout's scores, the conflict discount, coordinate rounds at 20 carriers, budgets, options."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials, stage_state
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners import rollout
from marsupial_deploy_ros.planning.planners.rollout import BasePolicy, Futures
from marsupial_deploy_ros.planning.priors import Pmf, Poisson
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.stage_view import StageView

PRIOR = Pmf([0, 1, 2, 3, 5, 8], [0.1, 0.2, 0.3, 0.2, 0.15, 0.05])


def instance(seed=0, C=3, N=6, D=2, n_overlaps=5):
    rng = np.random.default_rng(seed)
    overlaps = []
    for _ in range(n_overlaps):
        cs = rng.choice(C, int(rng.integers(2, C + 1)), replace=False)
        overlaps.append([[int(c), int(rng.integers(N))] for c in cs])
    return Problem.stationary(C, D, N, PRIOR, Conflicts.from_overlaps(overlaps, C, N))


def fleet(C=20, N=12, overlaps=30, seed=0):
    rng = np.random.default_rng(seed)
    ov = [[[int(c), int(rng.integers(N))] for c in rng.choice(C, 3, replace=False)] for _ in range(overlaps)]
    return Problem.stationary(C, 3, N, Poisson(4.0), Conflicts.from_overlaps(ov, C, N))


def test_thesis_futures_without_horizon_take_rollout_ssap_decisions():
    """One base policy, no horizon, same samples and seed: the same futures, scores and decisions."""
    prob = instance(seed=1)
    for t, obs in enumerate(sample_trials(prob, 3, seed=5)):
        a = run_trial(
            prob, make_planner("rollout_fleet", seed=t, iterations=64, futures="thesis", horizon=0), obs
        )
        b = run_trial(prob, make_planner("rollout_ssap", seed=t, iterations=64), obs)
        assert np.array_equal(a.deployments, b.deployments)


def test_no_conflicts_reduces_to_ssap():
    prob = Problem.stationary(3, 2, 8, PRIOR)
    for i, obs in enumerate(sample_trials(prob, 4, seed=2)):
        a = run_trial(prob, make_planner("rollout_fleet", seed=i, horizon=2), obs)
        b = run_trial(prob, make_planner("ssap"), obs)
        assert np.array_equal(a.deployments, b.deployments)


def test_horizon_tail_is_the_ssap_value_without_conflicts():
    """Stopping early and adding the SSAP closed form equals running SSAP to the end, in expectation."""
    prob = Problem.stationary(2, 2, 8, PRIOR)
    obs = sample_trials(prob, 1, seed=3)[0]
    state = stage_state(prob, obs, np.zeros((2, 8), dtype=bool), 1)
    ctx = rollout.make_context(rollout._static(prob), state)
    acts = np.array([[False, False], [True, False]])
    x = rollout.sample_futures(ctx, np.random.default_rng(0), 6000)
    full = rollout.simulate(ctx, acts, x)
    cut = rollout.simulate(ctx, acts, x, end=4)
    se = np.sqrt(full.var(axis=1) / x.shape[0] + cut.var(axis=1) / x.shape[0])
    assert np.all(np.abs(full.mean(axis=1) - cut.mean(axis=1)) < 4 * se)
    assert np.array_equal(rollout.simulate(ctx, acts, x, end=8), full)


def test_best_futures_score_is_the_better_base_policy():
    prob = instance(seed=4)
    obs = sample_trials(prob, 1, seed=4)[0]
    state = stage_state(prob, obs, np.zeros((3, 6), dtype=bool), 0)
    planner = make_planner("rollout_fleet", seed=0)
    ctxs = [make(prob, state) for make in planner._contexts.values()]
    assert [c.base for c in ctxs] == [BasePolicy.THESIS, BasePolicy.KEPT]
    acts = StageView.of(prob, state).joint_actions()
    x = rollout.sample_futures(ctxs[0], np.random.default_rng(1), 200)
    each = [rollout.simulate(c, acts, x).mean(axis=1) for c in ctxs]
    assert np.allclose(planner._score(ctxs, acts, x, None), np.maximum(*each))


def test_conflict_discount():
    """1 without conflicts; below 1 for a carrier whose later points conflict; lower thresholds."""
    plain = rollout._static(Problem.stationary(2, 1, 4, PRIOR))
    assert np.all(plain.discount == 1.0)
    prob = Problem.stationary(2, 1, 4, PRIOR, Conflicts.from_overlaps([[[0, 3], [1, 3]]], 2, 4))
    st = rollout._static(prob)
    assert np.all(st.discount[:, :3] < 1.0) and np.all(st.discount[:, 3:] == 1.0)
    obs = np.full((2, 4), np.nan)
    obs[:, 0] = [4.0, 4.0]
    state = stage_state(prob, obs, np.zeros((2, 4), dtype=bool), 0)
    ctx = rollout.make_context(st, state, BasePolicy.DISCOUNTED)
    thesis = rollout.make_context(st, state)
    x = np.zeros((1, 8))
    x[0, [0, 4]] = prob.thresholds(0).table[4, 1] - 0.01  # just below the thesis threshold
    dep, r = np.zeros((1, 8), dtype=bool), np.array([[1, 1]])
    assert not rollout.base_policy_step(thesis, 0, x, dep, r).any()
    assert rollout.base_policy_step(ctx, 0, x, dep, r).all()


def test_kept_share_scales_the_value_of_a_point_contested_later():
    """kept = 1 / (1 + e_later), e_later the later-stage neighbours' carrier rates: 1 at points without
    later neighbours. KEPT tests the value times kept against DISCOUNTED's threshold."""
    prob = Problem.stationary(2, 1, 4, PRIOR, Conflicts.from_overlaps([[[0, 0], [1, 3]]], 2, 4))
    st = rollout._static(prob)
    assert st.kept[0, 0] == pytest.approx(1 / 1.25)  # carrier 1 deploys at rate 1/4
    assert st.kept[1, 3] == 1.0 and np.all(st.kept[:, 1:3] == 1.0)  # (1, 3)'s neighbour is earlier
    obs = np.full((2, 4), np.nan)
    obs[:, 0] = [4.0, 0.0]
    state = stage_state(prob, obs, np.zeros((2, 4), dtype=bool), 0)
    kept = rollout.make_context(st, state, BasePolicy.KEPT)
    discounted = rollout.make_context(st, state, BasePolicy.DISCOUNTED)
    x = np.zeros((1, 8))
    x[0, 0] = 1.1 * prob.thresholds(0).table[4, 1] * st.discount[0, 0]  # above the discounted threshold
    dep, r = np.zeros((1, 8), dtype=bool), np.array([[1, 1]])
    assert rollout.base_policy_step(discounted, 0, x, dep, r).tolist() == [[True, False]]
    assert rollout.base_policy_step(kept, 0, x, dep, r).tolist() == [[False, False]]  # 1.1 * 0.8 < 1
    assert Futures.BEST.bases == (BasePolicy.THESIS, BasePolicy.KEPT)
    assert make_planner("rollout_fleet", futures="kept").futures is Futures.KEPT


def test_twenty_carriers_coordinate_rounds():
    C, N = 20, 12
    prob = fleet(C, N)
    obs = sample_trials(prob, 1, seed=0)[0]
    planner = make_planner("rollout_fleet", seed=0, iterations=16, horizon=4)
    action = planner.decide(prob, stage_state(prob, obs, np.zeros((C, N), dtype=bool), 0))
    info = planner.last_info
    assert 1 <= info["rounds"] <= 4 and 1 < info["candidates"] <= 4 * (C + 3)  # never 2^20
    assert action.shape == (C,)
    res = run_trial(prob, make_planner("rollout_fleet", seed=0, iterations=16, horizon=4), obs)
    assert res.deployments.sum(axis=1).tolist() == [3] * C


def test_samples_sized_to_the_budget():
    prob = fleet(8, 10, 12)
    state = stage_state(prob, sample_trials(prob, 1, seed=1)[0], np.zeros((8, 10), dtype=bool), 0)
    tight = make_planner("rollout_fleet", seed=0, time_budget=1e-6, min_samples=8, max_actions=2)
    tight.decide(prob, state)
    assert tight.last_info["samples"] == 8  # the probe only
    wide = make_planner("rollout_fleet", seed=0, time_budget=60.0, iterations=64, max_actions=2)
    wide.decide(prob, state)
    assert wide.last_info["samples"] == 64  # capped by the sample budget


def test_options_checked_once():
    assert make_planner("rollout_fleet", futures="discounted").futures is Futures.DISCOUNTED
    assert make_planner("rollout_fleet", iterations=99).samples == 99
    for key, value in (("horizon", -1), ("rounds", 0), ("min_samples", 0), ("max_actions", 1)):
        with pytest.raises(PlanningError, match=rf"^{key}: must be (>= |in \[)"):
            make_planner("rollout_fleet", **{key: value})
    with pytest.raises(PlanningError, match="futures: must be one of thesis, discounted, kept, best"):
        make_planner("rollout_fleet", futures="greedy")
