"""rollout_nested: rollout_fleet exactly at keep = 1, feasibility, no look-ahead, the decisions without
a budget, the nested scores against a direct loop, the candidate it picks, a tiny budget, options."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import decide_stage, run_trial, sample_trials, stage_state
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners.nested import NestedRolloutPlanner
from marsupial_deploy_ros.planning.planners.rollout import FleetRolloutPlanner
from marsupial_deploy_ros.planning.priors import Pmf
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.stage_view import StageView

PRIOR = Pmf([0, 1, 2, 3, 5, 8], [0.1, 0.2, 0.3, 0.2, 0.15, 0.05])
FAST = {"iterations": 3, "inner": 8, "samples": 16}  # rollouts, inner futures, first-level futures


def instance(seed=0, C=3, N=6, D=2, n_overlaps=4, valid=None, prior=PRIOR):
    rng = np.random.default_rng(seed)
    overlaps = []
    for _ in range(n_overlaps):
        cs = rng.choice(C, int(rng.integers(2, C + 1)), replace=False)
        overlaps.append([[int(c), int(rng.integers(N))] for c in cs])
    return Problem.stationary(C, D, N, prior, Conflicts.from_overlaps(overlaps, C, N), valid=valid)


def test_keep_one_is_rollout_fleet():
    prob = instance(seed=1)
    for t, obs in enumerate(sample_trials(prob, 3, seed=5)):
        a = run_trial(prob, make_planner("rollout_nested", seed=t, keep=1, samples=64), obs)
        b = run_trial(prob, make_planner("rollout_fleet", seed=t, iterations=64), obs)
        assert np.array_equal(a.deployments, b.deployments)


def test_feasible_with_late_starts_early_finishes_and_stalls():
    valid = np.ones((3, 6), dtype=bool)
    valid[0, :2] = False  # late start
    valid[2, 4:] = False  # early finish
    prob = instance(valid=valid)
    for i, obs in enumerate(sample_trials(prob, 2, seed=1)):
        obs = obs.copy()
        obs[1, 3] = np.nan  # carrier 1 stalls at stage 3 (not in the schedule)
        planner = make_planner("rollout_nested", seed=i, **FAST)
        dep = np.zeros((3, 6), dtype=bool)
        for j in range(6):
            state = stage_state(prob, obs, dep, j)
            action = np.asarray(planner.decide(prob, state), dtype=bool)
            view = StageView.of(prob, state)
            assert not np.any(action & ~view.allowed) and np.all(action[view.forced])
            dep[:, j] = action
        assert dep.sum(axis=1).tolist() == [2, 2, 2]
        assert not np.any(dep & np.isnan(obs))


def test_no_look_ahead():
    prob = instance(seed=2)
    obs = sample_trials(prob, 1, seed=3)[0]
    other = obs.copy()
    j = 2
    other[:, j + 1 :] = np.random.default_rng(9).choice([0.0, 8.0], other[:, j + 1 :].shape)
    a = run_trial(prob, make_planner("rollout_nested", seed=5, **FAST), obs)
    b = run_trial(prob, make_planner("rollout_nested", seed=5, **FAST), other)
    assert np.array_equal(a.deployments[:, : j + 1], b.deployments[:, : j + 1])


def test_nested_scores_follow_rollout_fleet_to_the_end():
    """With one-point priors every future is the same: a candidate's score is the reward of applying it
    and then rollout_fleet's decisions on that future (a direct loop), the observed values kept."""
    C, N = 3, 5
    overlaps = [[[0, 1], [1, 1]], [[1, 2], [2, 3]], [[0, 3], [2, 2]], [[0, 0], [1, 0]]]
    priors = [[Pmf([float(2 + (c + s) % 3)], [1.0]) for s in range(N)] for c in range(C)]
    prob = Problem(("0", "1", "2"), np.array([2, 2, 1]), N, priors, Conflicts.from_overlaps(overlaps, C, N))
    obs = np.array([[9.0, 2, 3, 4, 2], [1.0, 3, 4, 2, 3], [7.0, 4, 2, 3, 4]])  # stage 0: not the prior's
    state = stage_state(prob, obs, np.zeros((C, N), dtype=bool), 0)
    planner = make_planner("rollout_nested", seed=3, iterations=2, inner=4)
    candidates = np.array([[True, False, False], [False, True, True], [True, True, False]])
    rewards = planner.nested_rewards(prob, state, candidates)
    assert rewards.shape == (3, 2)
    future = np.array([[float(2 + (c + s) % 3) for s in range(N)] for c in range(C)])
    future[:, 0] = obs[:, 0]
    for row, action in zip(rewards, candidates, strict=True):
        dep = np.zeros((C, N), dtype=bool)
        dep[:, 0] = action
        inner = FleetRolloutPlanner(samples=4)
        for s in range(1, N):
            dep[:, s] = decide_stage(prob, inner, stage_state(prob, future, dep, s))
        assert row == pytest.approx([float(prob.conflicts.reward(future, dep))] * 2)


def fully_conflicted(trial=10):
    """3 carriers, every one with a conflict at the last stage: all 8 joint actions at stage 0 are
    candidates."""
    C, N = 3, 6
    overlaps = [[[0, 5], [1, 5], [2, 5]], [[0, 1], [1, 2]], [[1, 1], [2, 0]], [[0, 0], [2, 1]]]
    prob = Problem.stationary(C, 2, N, PRIOR, Conflicts.from_overlaps(overlaps, C, N))
    obs = sample_trials(prob, 1, seed=trial)[0]  # trials where the nested best is not rollout_fleet's
    acts = np.array([[bool(a >> c & 1) for c in range(C)] for a in range(8)])
    return prob, stage_state(prob, obs, np.zeros((C, N), dtype=bool), 0), acts


def test_without_confidence_takes_the_best_nested_score():
    """keep >= every candidate: the action is the best of all 8 by the nested mean (a candidate's
    rewards depend on the futures and the inner seed only, not on the order they are scored in)."""
    prob, state, acts = fully_conflicted()
    planner = make_planner("rollout_nested", seed=1, keep=8, confidence=0.0, **FAST)
    action = planner.decide(prob, state)
    info = planner.last_info
    assert info["rollouts"] == 3 and info["candidates"] == 8
    means = make_planner("rollout_nested", seed=1, **FAST).nested_rewards(prob, state, acts).mean(axis=1)
    assert len(set(np.round(means, 9))) > 1  # the candidates differ, so the choice matters
    assert info["nested_reward"] == pytest.approx(means.max())
    assert np.array_equal(action, acts[int(np.argmax(means))])


@pytest.mark.parametrize("trial", [10, 4])  # trial 4: the best trails rollout_fleet's on some futures
def test_confidence_keeps_rollout_fleets_choice_unless_the_lead_is_clear(trial):
    prob, state, acts = fully_conflicted(trial)
    fleet = make_planner("rollout_fleet", seed=1, iterations=16).decide(prob, state)
    sure = make_planner("rollout_nested", seed=1, keep=8, confidence=1e9, **FAST)
    assert np.array_equal(sure.decide(prob, state), fleet) and not sure.last_info["switched"]
    rewards = make_planner("rollout_nested", seed=1, **FAST).nested_rewards(prob, state, acts)
    first = int(np.flatnonzero((acts == fleet).all(axis=1))[0])
    best = int(np.argmax(rewards.mean(axis=1)))
    lead = rewards[best] - rewards[first]
    assert best != first and lead.mean() > 0
    z = lead.mean() / (lead.std(ddof=1) / np.sqrt(lead.size))
    for confidence in (0.99 * z, 1.01 * z):  # just below and above the lead in standard errors
        planner = make_planner("rollout_nested", seed=1, keep=8, confidence=confidence, **FAST)
        expected = acts[best] if confidence < z else fleet
        assert np.array_equal(planner.decide(prob, state), expected)


def test_a_tiny_time_budget_still_decides_feasibly():
    prob = instance(seed=9)
    obs = sample_trials(prob, 1, seed=9)[0]
    planner = make_planner("rollout_nested", seed=0, time_budget=1e-6, iterations=50, inner=8)
    res = run_trial(prob, planner, obs)
    assert res.deployments.sum(axis=1).tolist() == [2, 2, 2]
    assert planner.last_info["rollouts"] < 50


# Decisions without a time budget, recorded before the budget covered the first level and the inner
# decisions (and again after): for each (instance seed, trial), the stages each carrier deploys at and
# how many of the 6 decisions switched away from rollout_fleet's choice.
WITHOUT_BUDGET = {
    (1, 0): ([[1, 5], [2, 3], [0, 5]], 2),
    (1, 1): ([[0, 3], [2, 5], [0, 4]], 1),
    (1, 2): ([[2, 3], [0, 5], [2, 3]], 2),
    (4, 0): ([[0, 3], [0, 2], [0, 2]], 2),
    (4, 1): ([[0, 2], [1, 5], [0, 1]], 1),
    (4, 2): ([[3, 5], [1, 4], [1, 4]], 3),
}


@pytest.mark.parametrize("seed", [1, 4])
def test_decisions_without_a_budget_are_unchanged(seed):
    prob = instance(seed=seed, n_overlaps=5)
    for t, obs in enumerate(sample_trials(prob, 3, seed=20 + seed)):
        planner = make_planner("rollout_nested", seed=t, keep=4, **FAST)
        dep = np.zeros((3, 6), dtype=bool)
        switched = 0
        for j in range(6):
            dep[:, j] = decide_stage(prob, planner, stage_state(prob, obs, dep, j))
            switched += bool(planner.last_info.get("switched"))
        stages, switches = WITHOUT_BUDGET[seed, t]
        assert [np.flatnonzero(row).tolist() for row in dep] == stages and switched == switches


@pytest.mark.parametrize("key", ["rollouts", "keep", "inner", "samples"])
def test_bad_options_name_the_field(key):
    low = r"in \[1, 1048576\]" if key == "keep" else ">= 1"
    with pytest.raises(PlanningError, match=rf"^{key}: must be {low}, got 0$"):
        NestedRolloutPlanner(**{key: 0})
    with pytest.raises(PlanningError, match=rf"^{key}: must be {low}, got True$"):
        NestedRolloutPlanner(**{key: True})
    assert getattr(NestedRolloutPlanner(**{key: 1}), key) == 1
    with pytest.raises(PlanningError, match=r"^confidence: must be >= 0 standard errors, got -1.0$"):
        make_planner("rollout_nested", confidence=-1.0)


def test_samples_is_checked_once_under_its_own_name(monkeypatch):
    """``samples`` is an option of rollout_nested (``iterations`` sets ``rollouts``): its one range
    check, rollout_fleet's, names it as the user set it, without rollout_fleet's unit; rollout_fleet
    itself names the iterations budget that sets it there."""
    from marsupial_deploy_ros.planning import errors
    from marsupial_deploy_ros.planning.planners import nested, rollout

    checked = []

    def at_least(field, value, low, unit="", **limit):
        checked.append((field, value))
        errors.at_least(field, value, low, unit, **limit)

    monkeypatch.setattr(nested, "at_least", at_least)
    monkeypatch.setattr(rollout, "at_least", at_least)
    NestedRolloutPlanner(samples=3, inner=5)
    # the first level's samples once; the inner rollout_fleet (samples = inner) checks its own
    assert [c for c in checked if c[1] == 3] == [("samples", 3)]
    assert [c for c in checked if c[1] == 5] == [("inner", 5), ("iterations", 5)]
    with pytest.raises(PlanningError) as err:
        make_planner("rollout_nested", samples=0)
    assert str(err.value) == "samples: must be >= 1, got 0"
    with pytest.raises(PlanningError) as err:
        make_planner("rollout_nested", iterations=0)
    assert str(err.value) == "iterations: must be >= 1, got 0"
    with pytest.raises(PlanningError) as err:
        FleetRolloutPlanner(samples=0)
    assert str(err.value) == "iterations: must be >= 1 samples, got 0"


@pytest.mark.parametrize("share", [0.0, -0.5, 1.5, float("nan")])
def test_first_share_is_a_share(share):
    with pytest.raises(PlanningError, match=rf"^first_share: must be in \(0, 1\], got {share}$"):
        make_planner("rollout_nested", first_share=share)
    assert make_planner("rollout_nested", first_share=1.0).first_share == 1.0
