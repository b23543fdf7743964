"""MCTS-SSAP: feasibility, no look-ahead, reproducibility, rollout scoring, conflict avoidance, and the
batched search against the faithful one-rollout-per-iteration loop."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.experiments import faithful_mcts  # noqa: F401  (registers mcts_ssap_loop)
from marsupial_deploy_ros.experiments.sweep import mean_sem
from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials, stage_state
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners import mcts
from marsupial_deploy_ros.planning.priors import Pmf, Poisson
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.stage_view import StageView


def instance(seed=0, C=3, N=6, D=2, n_overlaps=4, valid=None):
    rng = np.random.default_rng(seed)
    overlaps = []
    for _ in range(n_overlaps):
        cs = rng.choice(C, int(rng.integers(2, C + 1)), replace=False)
        overlaps.append([[int(c), int(rng.integers(N))] for c in cs])
    return Problem.stationary(C, D, N, Poisson(4.0), Conflicts.from_overlaps(overlaps, C, N), valid=valid)


@pytest.mark.parametrize("algorithm", ["mcts_ssap", "mcts_random", "mcts_ssap_loop"])
def test_payloads_and_invalid_stages(algorithm):
    valid = np.ones((3, 6), dtype=bool)
    valid[0, :2] = False  # late start
    valid[2, 4:] = False  # early finish
    prob = instance(valid=valid)
    for i, obs in enumerate(sample_trials(prob, 3, seed=1)):
        obs = obs.copy()
        obs[1, 3] = np.nan  # carrier 1 stalls at stage 3 (not in the schedule)
        res = run_trial(prob, make_planner(algorithm, seed=i, iterations=300), obs)
        assert res.deployments.sum(axis=1).tolist() == [2, 2, 2]
        assert not np.any(res.deployments & np.isnan(obs))


def test_no_look_ahead():
    prob = instance(seed=2)
    obs = sample_trials(prob, 1, seed=3)[0]
    other = obs.copy()
    j = 2
    other[:, j + 1 :] = np.random.default_rng(9).poisson(8.0, other[:, j + 1 :].shape)
    a = run_trial(prob, make_planner("mcts_ssap", seed=5, iterations=500), obs)
    b = run_trial(prob, make_planner("mcts_ssap", seed=5, iterations=500), other)
    assert np.array_equal(a.deployments[:, : j + 1], b.deployments[:, : j + 1])


def test_seeded_reproducible():
    prob = instance(seed=4)
    obs = sample_trials(prob, 1, seed=4)[0]
    runs = [run_trial(prob, make_planner("mcts_ssap", seed=7, iterations=400), obs) for _ in range(2)]
    assert np.array_equal(runs[0].deployments, runs[1].deployments)


def test_root_children_are_the_feasible_joint_actions():
    prob = instance(seed=5, C=4)
    obs = sample_trials(prob, 1, seed=5)[0]
    state = stage_state(prob, obs, np.zeros((4, 6), dtype=bool), 0)
    ctx = mcts._build_context(prob, state, mcts._ProblemData.of(prob, mcts.Normalize.DEPLOYMENT))
    acts, lazy = mcts._feasible_children(ctx, 0, state.remaining, np.random.default_rng(0), 256)
    assert lazy is None
    want = StageView.of(prob, state).joint_actions()
    assert sorted(map(tuple, acts.tolist())) == sorted(map(tuple, want.tolist()))


def test_rollout_reward_equals_conflict_reward():
    """The vectorised rollout's score equals Conflicts.reward_batch on the same deployments."""
    prob = instance(seed=6, C=3, N=6, D=2, n_overlaps=6)
    obs = sample_trials(prob, 1, seed=6)[0]
    state = stage_state(prob, obs, np.zeros((3, 6), dtype=bool), 0)
    ctx = mcts._build_context(prob, state, mcts._ProblemData.of(prob, mcts.Normalize.DEPLOYMENT))
    rng = np.random.default_rng(0)
    B = 64
    x = mcts.sample_futures(ctx, rng, B)
    per_c, _ = mcts.rollout_batch(
        ctx, rng, np.zeros((0, 3, B), bool), np.zeros(B, int), state.remaining, state.deployed,
        mcts.SSAPRollout(), x,
    )
    # Replay the SSAP rollout independently, one trajectory at a time.
    for b in range(B):
        vals = x[:, b].reshape(3, 6)
        dep = np.zeros((3, 6), dtype=bool)
        r = np.array(prob.passengers)
        for s in range(6):
            for c in range(3):
                n = 6 - s
                if r[c] == 0:
                    continue
                k = sum(
                    1
                    for c2 in range(3)
                    for s2 in range(s)
                    if dep[c2, s2] and prob.conflicts.adjacency[c * 6 + s, c2 * 6 + s2]
                )
                th = prob.thresholds(c).table[n, r[c]]
                if r[c] >= n or vals[c, s] / (1 + k) > th:
                    dep[c, s] = True
                    r[c] -= 1
        assert per_c[b].sum() == pytest.approx(prob.conflicts.reward(vals, dep))


def test_avoids_an_obvious_conflict():
    """Two carriers, one passenger each, two stages; both see 10 now at conflicting points and the
    future is worth 1: deploying both earns 10/2 + 10/2 = 10, one now and one later 10 + 1 = 11.
    Per-carrier SSAP deploys both; MCTS-SSAP deploys exactly one."""
    one = Pmf([1], [1.0])
    conf = Conflicts.from_overlaps([[[0, 0], [1, 0]]], 2, 2)
    prob = Problem.stationary(2, 1, 2, one, conf)
    obs = np.array([[10.0, 1.0], [10.0, 1.0]])
    ssap = run_trial(prob, make_planner("ssap"), obs)
    assert ssap.deployments[:, 0].tolist() == [True, True] and ssap.reward == 10
    for alg in ("mcts_ssap", "mcts_random", "mcts_ssap_loop"):
        res = run_trial(prob, make_planner(alg, seed=0, iterations=200), obs)
        assert res.deployments[:, 0].sum() == 1 and res.reward == 11


def test_large_carrier_count_samples_children():
    C, N = 20, 8
    prob = Problem.stationary(C, 2, N, Poisson(4.0))
    obs = sample_trials(prob, 1, seed=0)[0]
    state = stage_state(prob, obs, np.zeros((C, N), dtype=bool), 0)
    planner = make_planner("mcts_ssap", seed=0, iterations=2000, max_children=64)
    action = planner.decide(prob, state)
    assert action.shape == (C,)
    assert planner.last_info["children"] <= 64
    assert planner.last_info["threshold"].shape == (C,)
    assert planner.last_info["expected_reward"].shape == (C,)


def test_batched_matches_faithful_loop_quality():
    """Same instance, same observation trials: the batched search is not worse than the faithful
    loop beyond noise (paired difference within 3 standard errors, or better)."""
    prob = instance(seed=11, C=2, N=5, D=1, n_overlaps=3)
    trials = sample_trials(prob, 24, seed=12)
    diffs = []
    for i, obs in enumerate(trials):
        a = run_trial(prob, make_planner("mcts_ssap", seed=i, iterations=1500), obs).reward
        b = run_trial(prob, make_planner("mcts_ssap_loop", seed=i, iterations=1500), obs).reward
        diffs.append(a - b)
    mean, sem = mean_sem(diffs)
    assert mean >= -3 * max(sem, 1e-9) - 1e-9


def test_rollout_sampler_is_the_inverse_cdf():
    """The bucketed sampler (``DiscretePrior.draw``) returns exactly the inverse-CDF draw of the same
    uniforms, and the empirical distribution matches the prior."""
    prior = Poisson(4.0)
    u = np.random.default_rng(1).random(50_000)

    class Fixed:
        def random(self, size):
            return u.reshape(size)

    got = prior.draw(Fixed(), u.shape)
    values, probs = prior.support()
    cdf = np.cumsum(probs)
    want = values[np.minimum(np.searchsorted(cdf, u, side="right"), values.size - 1)]
    assert np.array_equal(got, want)
    x = prior.draw(np.random.default_rng(2), (200_000,))
    emp = np.array([(x == v).mean() for v in values])
    assert np.abs(emp - probs).max() < 0.005


def test_non_stationary_priors_in_rollouts():
    """Stage 1 is worth 10 for sure under its own prior: with 9 now, waiting is better; with 11 now,
    deploying is better (one carrier, one passenger, no conflicts)."""
    coin = Pmf([0, 10], [0.5, 0.5])
    ten = Pmf([10], [1.0])
    base = Problem.stationary(1, 1, 2, coin)
    prob = Problem(base.carriers, base.passengers, 2, ((coin, ten),), base.conflicts)
    for now, expect in ((9.0, [False, True]), (11.0, [True, False])):
        for alg in ("mcts_ssap", "mcts_random", "mcts_ssap_loop"):
            res = run_trial(prob, make_planner(alg, seed=0, iterations=100), np.array([[now, 10.0]]))
            assert res.deployments[0].tolist() == expect


def test_batch_shape_scales_with_the_iteration_budget():
    """Rollouts per leaf = clip(iterations // 625, 1, 16): small budgets still expand ~625+ leaves
    (a fixed 16 gave 2,000 iterations only 125), and 10,000 iterations keep the 32 x 16 shape."""
    assert [mcts.rollouts_per_leaf_for(n) for n in (1, 100, 624, 625, 2000, 5000, 10_000, 10**6)] == [
        1,
        1,
        1,
        1,
        3,
        8,
        16,
        16,
    ]
    assert mcts.rollouts_per_leaf_for(None) == 16  # wall-clock budget: the fixed shape
    prob = instance(seed=6, C=4, N=8, D=2, n_overlaps=6)
    obs = sample_trials(prob, 1, seed=6)[0]
    state = stage_state(prob, obs, np.zeros((4, 8), dtype=bool), 0)
    scaled = make_planner("mcts_ssap", seed=3, iterations=2000)
    scaled.decide(prob, state)
    assert scaled.last_info["iterations"] == 2000
    assert scaled.last_info["rollouts_per_leaf"] == 3
    assert scaled.last_info["leaves"] == -(-2000 // 3)  # one leaf per 3 rollouts (last one short)
    fixed = make_planner("mcts_ssap", seed=3, iterations=2000, rollouts_per_leaf=16)
    fixed.decide(prob, state)
    assert fixed.last_info["leaves"] == 125
    # 10,000 iterations: the default is exactly the explicit 16-per-leaf search (same seed).
    a = make_planner("mcts_ssap", seed=4, iterations=10_000)
    b = make_planner("mcts_ssap", seed=4, iterations=10_000, rollouts_per_leaf=16)
    assert np.array_equal(a.decide(prob, state), b.decide(prob, state))
    assert a.last_info["value"] == b.last_info["value"] and a.last_info["leaves"] == 625


@pytest.mark.parametrize("option", ["rollouts_per_leaf", "leaves_per_batch"])
def test_batch_shape_options_validated(option):
    with pytest.raises(PlanningError, match=option):
        make_planner("mcts_ssap", iterations=10, **{option: 0})


def test_final_child_by_mean_or_by_visits():
    """final="mean" returns the root child with the best mean (thesis), final="visits" the most
    scored one; both report per-child visits that sum to the iteration budget."""
    prob = instance(seed=8, C=3, N=6, D=2, n_overlaps=5)
    obs = sample_trials(prob, 1, seed=8)[0]
    state = stage_state(prob, obs, np.zeros((3, 6), dtype=bool), 0)
    actions = StageView.of(prob, state).joint_actions()
    for final in ("mean", "visits"):
        planner = make_planner("mcts_ssap", seed=2, iterations=3000, final=final)
        action = planner.decide(prob, state)
        info = planner.last_info
        assert info["visits"].sum() == 3000
        if final == "visits":
            assert info["best"] == int(np.argmax(info["visits"]))
        assert any(np.array_equal(action, a) for a in actions)
    with pytest.raises(PlanningError, match="final"):
        make_planner("mcts_ssap", iterations=10, final="max")
