"""Learning and random horizons through Problem, scenarios, the SSAP planner and the evaluation loop."""

from __future__ import annotations

import math

import numpy as np
import pytest

from marsupial_deploy_ros.experiments.sweep import evaluate
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_ends, sample_trials
from marsupial_deploy_ros.planning.horizon import Horizon
from marsupial_deploy_ros.planning.learning import poisson_gamma
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.priors import poisson
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.scenario import scenario_from_dict, scenario_to_dict
from marsupial_deploy_ros.planning.ssap import compute_thresholds


def test_scenario_fields_hazard_and_learning_round_trip():
    data = {
        "carriers": ["a", "b"],
        "passengers": 2,
        "stages": 6,
        "prior": "poisson_gamma:shape=8,rate=2",
        "hazard": {"a": 0.05, "b": {"stages": [4, 6], "probs": [0.5, 0.5]}},
        "learning": "team",
    }
    data["prior"] = {"family": "poisson_gamma", "shape": 8, "rate": 2}
    sc = scenario_from_dict(data)
    prob = sc.problem
    assert prob.learning == "team" and prob.learns and prob.has_hazard
    assert prob.horizons[0] == Horizon((0.05,))
    assert prob.horizons[1].reach(6).tolist() == [1, 1, 1, 1, 0.5, 0.5]
    again = scenario_from_dict(scenario_to_dict(sc)).problem
    assert again.horizons == prob.horizons and again.learning == "team"
    assert scenario_to_dict(scenario_from_dict({**data, "hazard": 0.1}))["hazard"] == 0.1


@pytest.mark.parametrize(
    ("patch", "match"),
    [
        ({"hazard": 2}, r"hazard: must be in \[0, 1\]"),
        ({"hazard": {"a": 0.1, "z": 0.1}}, r"hazard: unknown carrier 'z' \(carriers: a, b\)"),
        ({"hazard": {"a": 0.1, "b": "x"}}, r"hazard\.b: must be a number"),
        ({"learning": "yes"}, r"learning: must be one of carrier, team, off"),
        (
            {
                "prior": {
                    "a": [
                        {"family": "poisson_gamma", "shape": 1, "rate": 1},
                        {"family": "poisson", "lam": 1},
                    ],
                    "b": {"family": "poisson", "lam": 1},
                },
                "stages": 2,
            },
            r"prior\.a: an uncertain \(learning\) prior must be the same at every stage",
        ),
    ],
)
def test_scenario_errors_name_the_field(patch, match):
    data = {"carriers": ["a", "b"], "passengers": 1, "stages": 4, "prior": {"family": "poisson", "lam": 3}}
    with pytest.raises(PlanningError, match=match):
        scenario_from_dict({**data, **patch})


def test_ssap_plans_with_the_posterior_predictive():
    """Each decision equals the threshold of the posterior given the carrier's values so far."""
    prior = poisson_gamma(2.0, 1.0)  # mean 2, but the world is much richer
    prob = Problem.stationary(1, 3, 10, prior)
    obs = np.array([[9, 11, 8, 2, 10, 30, 9, 12, 1, 7]], dtype=float)
    res = run_trial(prob, make_planner("ssap"), obs)
    r = 3
    for j in range(10):
        n = 10 - j
        post = prior.posterior(obs[0, : j + 1])
        th = compute_thresholds(post, 10, 3)
        want = r > 0 and (r >= n or obs[0, j] > th.table[n, r])
        assert bool(res.deployments[0, j]) == want
        r -= int(want)
    # Learning off: the prior predictive's fixed thresholds.
    fixed = run_trial(Problem.stationary(1, 3, 10, prior, learning="off"), make_planner("ssap"), obs)
    th0 = compute_thresholds(prior, 10, 3)
    r = 3
    for j in range(10):
        want = r > 0 and (r >= 10 - j or obs[0, j] > th0.table[10 - j, r])
        assert bool(fixed.deployments[0, j]) == want
        r -= int(want)


def test_team_learning_pools_the_carriers_values():
    prior = poisson_gamma(2.0, 1.0)
    obs = np.array([[5, 6, 7, 8], [20, 21, 22, 23]], dtype=float)
    planner = make_planner("ssap")
    from marsupial_deploy_ros.planning.evaluation import stage_state
    from marsupial_deploy_ros.planning.learning import posterior_prior

    for mode, want in [("carrier", (2 + 5 + 6, 1 + 2)), ("team", (2 + 5 + 6 + 20 + 21, 1 + 4))]:
        prob = Problem.stationary(2, 1, 4, prior, learning=mode)
        state = stage_state(prob, obs, np.zeros((2, 4), dtype=bool), 1)
        post = posterior_prior(prob, state, 0)
        assert (post.shape, post.rate) == want
        planner.decide(prob, state)


def test_sampled_worlds_come_from_the_hyperprior():
    """With an uncertain prior each trial's values share one lam drawn from the Gamma hyperprior."""
    prior = poisson_gamma(4.0, 1.0)
    prob = Problem.stationary(1, 1, 40, prior)
    trials = sample_trials(prob, 2000, seed=3)
    means = np.array([t.mean() for t in trials])
    # Var of the trial mean = Var(lam) + E[lam]/N = 4 + 4/40 (iid draws would give 0.1 + 0.1 / 40 ...).
    assert abs(means.mean() - 4.0) < 3 * means.std(ddof=1) / math.sqrt(means.size)
    assert 3.5 < means.var() < 4.7
    # A certain prior samples exactly as before (same stream).
    plain = Problem.stationary(1, 1, 40, poisson(4.0))
    a, b = sample_trials(plain, 3, seed=1), sample_trials(plain, 3, seed=1)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_hazard_ends_deploy_nothing_more_and_report_passengers_aboard():
    prob = Problem.stationary(["a", "b"], 3, 12, poisson(4.0), hazard={"a": 0.3, "b": 0.0})
    trials = sample_trials(prob, 50, seed=4)
    ends = sample_ends(prob, 50, seed=4)
    assert all(e[1] == 11 for e in ends) and any(e[0] < 11 for e in ends)
    result = evaluate(prob, "ssap", trials, seed=4)
    for t, e in zip(result.trials, ends, strict=True):
        assert np.array_equal(t.last, e)
        for c in range(2):
            assert not t.deployments[c, e[c] + 1 :].any()
        assert np.array_equal(t.aboard, 3 - t.deployments.sum(axis=1))
        assert t.reward == pytest.approx(float(np.sum(np.where(t.deployments, t.observations, 0.0))))
    assert any(t.aboard[0] > 0 for t in result.trials)
    # Same seed, same ends: paired comparisons across planners see the same missions.
    again = evaluate(prob, "ssap", trials, seed=4)
    assert [t.reward for t in again.trials] == [t.reward for t in result.trials]


def test_hazard_aware_ssap_evaluation_matches_the_closed_form():
    prob = Problem.stationary(1, 3, 20, poisson(4.0), hazard=0.1)
    result = evaluate(prob, "ssap", 800, seed=9)
    th = compute_thresholds(poisson(4.0), 20, 3, survival=0.9)
    assert abs(result.mean_reward - th.expected_value) < 3 * result.sem


def test_learning_does_not_lose_against_the_fixed_prior_predictive():
    """Worlds drawn from the hyperprior: the posterior policy's mean is at least the fixed policy's
    (paired trials, within noise)."""
    prior = poisson_gamma(2.0, 0.25)  # lam ~ Gamma(2, 0.25): mean 8, sd 5.7
    learn = Problem.stationary(1, 3, 30, prior)
    fixed = Problem.stationary(1, 3, 30, prior, learning="off")
    trials = sample_trials(learn, 200, seed=2)
    a = evaluate(learn, "ssap", trials, seed=2).rewards
    b = evaluate(fixed, "ssap", trials, seed=2).rewards
    d = a - b
    assert d.mean() > -3 * d.std(ddof=1) / math.sqrt(d.size)


PLANNERS = ["ssap", "ssap_conflict", "rollout_ssap", "lookahead_ssap", "mcts_ssap"]


@pytest.mark.parametrize("name", PLANNERS)
def test_every_planner_uses_the_posterior_thresholds(name):
    """At each stage the threshold a planner reports is the posterior predictive's SSAP threshold."""
    prior = poisson_gamma(2.0, 1.0)
    prob = Problem.stationary(["a", "b"], 2, 6, prior)
    obs = np.array([[9, 11, 8, 2, 10, 30], [1, 0, 2, 1, 3, 0]], dtype=float)
    planner = make_planner(name, seed=1, iterations=64)
    from marsupial_deploy_ros.planning.evaluation import decide_stage, stage_state

    dep = np.zeros((2, 6), dtype=bool)
    for j in range(6):
        state = stage_state(prob, obs, dep, j)
        dep[:, j] = decide_stage(prob, planner, state)
        for c in range(2):
            r = int(state.remaining[c])
            if 0 < r < 6 - j:
                post = prior.posterior(obs[c, : j + 1])
                want = compute_thresholds(post, 6, 2).table[6 - j, r]
                assert planner.last_info["threshold"][c] == pytest.approx(want, rel=1e-12)


def test_rollout_futures_sample_the_posterior_and_the_horizon():
    from marsupial_deploy_ros.planning.evaluation import stage_state
    from marsupial_deploy_ros.planning.planners import mcts, rollout

    prior = poisson_gamma(2.0, 1.0)
    prob = Problem.stationary(1, 2, 12, prior, hazard=0.2)
    obs = np.array([[9, 11, 8, 12] + [0] * 8], dtype=float)
    state = stage_state(prob, obs, np.zeros((1, 12), dtype=bool), 3)
    post = prior.posterior(obs[0, :4])
    rng = np.random.default_rng(0)
    ctx_r = rollout.make_context(rollout._static(prob), state)
    x_r = rollout.sample_futures(ctx_r, rng, 20_000)  # (S, P)
    ctx_m = mcts._build_context(prob, state, mcts._ProblemData.of(prob, mcts.Normalize.DEPLOYMENT))
    x_m = mcts.sample_futures(ctx_m, rng, 20_000).T  # (S, P)
    for x in (x_r, x_m):
        assert np.array_equal(x[:, :4], np.broadcast_to(obs[0, :4], (x.shape[0], 4)))
        # Stage 4 (the next) is reached with probability 0.8, stage 6 with 0.8^3.
        for s, reach in [(4, 0.8), (6, 0.8**3)]:
            v = x[:, s]
            want = reach * post.mean()
            assert abs(v.mean() - want) < 3 * v.std(ddof=1) / math.sqrt(v.size)


@pytest.mark.parametrize("name", PLANNERS)
def test_every_planner_uses_the_hazard_thresholds(name):
    prob = Problem.stationary(["a", "b"], 2, 8, poisson(4.0), hazard={"a": 0.1})
    obs = sample_trials(prob, 1, seed=5)[0]
    planner = make_planner(name, seed=1, iterations=64)
    from marsupial_deploy_ros.planning.evaluation import decide_stage, stage_state

    tables = [compute_thresholds(poisson(4.0), 8, 2, survival=0.9), compute_thresholds(poisson(4.0), 8, 2)]
    dep = np.zeros((2, 8), dtype=bool)
    for j in range(8):
        state = stage_state(prob, obs, dep, j)
        dep[:, j] = decide_stage(prob, planner, state)
        for c in range(2):
            r = int(state.remaining[c])
            if 0 < r < 8 - j:
                assert planner.last_info["threshold"][c] == pytest.approx(
                    tables[c].table[8 - j, r], rel=1e-12
                )


def _ssap_policy(post, n, r, x):
    return bool(x > compute_thresholds(post, n, r).table[n, r])


def test_bayes_value_reduces_to_ssap_for_a_known_prior():
    from marsupial_deploy_ros.planning.planners.exact import bayes_value
    from marsupial_deploy_ros.planning.priors import pmf

    prior = pmf([0, 1, 3, 7], [0.4, 0.3, 0.2, 0.1])
    for survival in (1.0, 0.9):
        want = compute_thresholds(prior, 9, 3, survival=None if survival == 1 else survival).expected_value
        assert bayes_value(prior, 9, 3, survival) == pytest.approx(want, rel=1e-12)
        th = compute_thresholds(prior, 9, 3, survival=None if survival == 1 else survival)
        policy = lambda post, n, r, x, th=th: bool(x > th.table[n, r])  # noqa: E731
        assert bayes_value(prior, 9, 3, survival, policy=policy) == pytest.approx(want, rel=1e-12)


def test_bayes_optimum_under_a_dirichlet_hyperprior_bounds_learning_ssap_and_matches_monte_carlo():
    from marsupial_deploy_ros.planning.learning import dirichlet
    from marsupial_deploy_ros.planning.planners.exact import bayes_value

    prior = dirichlet([0, 1, 2, 4, 8], [0.5, 0.5, 0.5, 0.5, 0.5])
    N, R = 7, 2
    best = bayes_value(prior, N, R)
    learn = bayes_value(prior, N, R, policy=_ssap_policy)
    fixed_th = compute_thresholds(prior, N, R)
    fixed = bayes_value(prior, N, R, policy=lambda post, n, r, x: bool(x > fixed_th.table[n, r]))
    assert best >= learn - 1e-12 and best >= fixed - 1e-12
    assert learn > fixed  # learning pays under this hyperprior
    # The exact value of learning SSAP against simulated missions in worlds drawn from the hyperprior.
    prob = Problem.stationary(1, R, N, prior)
    res = evaluate(prob, "ssap", 1500, seed=4)
    assert abs(res.mean_reward - learn) < 3 * res.sem
