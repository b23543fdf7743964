"""rollout_nested pinned: the nested futures a time budget lets finish (a scripted clock), the first
level's share of the budget, its share of the work, the switch rule at its edge, the random streams."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from pin_helpers import SimulatedClock

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import sample_trials, stage_state
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners import nested, rollout
from marsupial_deploy_ros.planning.planners.nested import NestedRolloutPlanner
from marsupial_deploy_ros.planning.planners.rollout import FleetRolloutPlanner
from marsupial_deploy_ros.planning.priors import Pmf
from marsupial_deploy_ros.planning.problem import Problem

PRIOR = Pmf([0, 1, 2, 3, 5, 8], [0.1, 0.2, 0.3, 0.2, 0.15, 0.05])


def conflicted():
    C, N = 3, 5
    overlaps = [[[0, 4], [1, 4], [2, 4]], [[0, 1], [1, 2]], [[1, 1], [2, 0]]]
    prob = Problem.stationary(C, 2, N, PRIOR, Conflicts.from_overlaps(overlaps, C, N))
    obs = sample_trials(prob, 1, seed=3)[0]
    return prob, stage_state(prob, obs, np.zeros((C, N), dtype=bool), 0)


class Clock:
    """A scripted clock for both rollout modules: it moves only when a test moves it."""

    def __init__(self, now=1000.0):  # perf_counter's origin is arbitrary: not 0
        self.now = now

    def perf_counter(self):
        return self.now


@pytest.fixture
def ticking(monkeypatch):
    """Every inner rollout_fleet decision of the nested level takes one second; the first level none."""
    clock = Clock()
    monkeypatch.setattr(nested, "time", clock)
    monkeypatch.setattr(rollout, "time", clock)
    inner = nested.decide_stage
    clock.decisions = 0

    def decide_stage(problem, planner, state):
        clock.now += 1.0
        clock.decisions += 1
        return inner(problem, planner, state)

    monkeypatch.setattr(nested, "decide_stage", decide_stage)
    return clock


def recorded(monkeypatch, planner):
    """planner.nested_rewards recording what it is given and returns."""
    seen = {}
    rewards = planner.nested_rewards

    def recording(problem, state, kept, deadline=None):
        seen["kept"], seen["deadline"] = kept, deadline
        seen["rewards"] = rewards(problem, state, kept, deadline)
        return seen["rewards"]

    monkeypatch.setattr(planner, "nested_rewards", recording)
    return seen


# 8 kept candidates at stage 0 of 5: a nested future is 8 x 4 = 32 inner decisions (32 s on the clock).
NESTED = {"iterations": 3, "inner": 4, "samples": 8, "keep": 8}


@pytest.mark.parametrize(
    ("budget", "used", "decisions"),
    [
        (32.0, 1, 32),  # future 1 would start at the deadline: not started
        (40.0, 1, 40),  # future 1 reaches the deadline before its 9th inner decision: discarded
        (64.0, 2, 64),
        (70.5, 2, 71),  # the clock read 71 >= 70.5 before future 2's 8th decision
        (3600.0, 3, 96),  # every future (``rollouts`` = 3) within the largest budget
    ],
)
def test_the_nested_futures_finished_before_the_deadline_are_all_used(
    ticking, monkeypatch, budget, used, decisions
):
    """The clock is read before each nested future and each inner decision: the futures finished before
    it reads the deadline are used, the one in progress then is discarded (none past ``rollouts``), and
    the decision is the best nested mean over the futures used, the same as without a budget on them."""
    prob, state = conflicted()
    planner = make_planner("rollout_nested", seed=0, time_budget=budget, **NESTED)
    seen = recorded(monkeypatch, planner)
    action = planner.decide(prob, state)
    assert seen["deadline"] == 1000.0 + budget
    assert ticking.decisions == decisions and planner.last_info["rollouts"] == used
    assert planner.last_info["samples"] == 8  # the first level took no time: all its samples
    full = make_planner("rollout_nested", seed=0, **NESTED).nested_rewards(prob, state, seen["kept"])
    assert full.shape == (8, 3)
    assert np.array_equal(seen["rewards"], full[:, :used])
    means = full[:, :used].mean(axis=1)
    assert np.array_equal(action, seen["kept"][int(np.argmax(means))])
    assert planner.last_info["nested_reward"] == pytest.approx(means.max())


@pytest.mark.parametrize("budget", [32.0, 40.0])
def test_one_nested_future_in_the_budget_is_not_rollout_fleets_choice(ticking, budget):
    """The futures of the test above: with one future finished the nested level switches here (so the
    expired deadline below is seen in the decision)."""
    prob, state = conflicted()
    fleet = make_planner("rollout_fleet", seed=0, iterations=8).decide(prob, state)
    planner = make_planner("rollout_nested", seed=0, time_budget=budget, **NESTED)
    assert not np.array_equal(planner.decide(prob, state), fleet) and planner.last_info["switched"]


@pytest.mark.parametrize("cost", [1.0, 2.0])  # the first level ends at or past the deadline (1 s)
def test_a_deadline_passed_by_the_first_level_gives_rollout_fleets_decision(ticking, monkeypatch, cost):
    """No nested future finished: rollout_fleet's decision on the same futures (``samples`` = 8 is the
    probe, so the same as without a budget), ``rollouts`` 0, no nested reward, no inner decision; the
    nested futures are still drawn from their stream (the next decision's streams do not depend on
    the clock)."""
    prob, state = conflicted()
    fleet = make_planner("rollout_fleet", seed=0, iterations=8)
    expected = fleet.decide(prob, state)
    planner = make_planner("rollout_nested", seed=0, time_budget=1.0, **NESTED)
    score = planner._score

    def slow(*args):
        ticking.now += cost / 2  # the probe's scoring, then the candidates' scoring
        return score(*args)

    monkeypatch.setattr(planner, "_score", slow)
    before = planner._nested_rng.bit_generator.state
    assert np.array_equal(planner.decide(prob, state), expected)
    assert ticking.decisions == 0
    info = planner.last_info
    assert info == {
        "threshold": info["threshold"],
        "candidates": 8,
        "samples": 8,
        "rollouts": 0,
        "expected_reward": pytest.approx(fleet.last_info["expected_reward"]),
    }
    assert planner._nested_rng.bit_generator.state != before


def test_an_expired_deadline_draws_the_nested_futures_and_returns_none():
    prob, state = conflicted()
    planner = make_planner("rollout_nested", seed=0, **NESTED)
    other = make_planner("rollout_nested", seed=0, **NESTED)
    rewards = planner.nested_rewards(prob, state, np.eye(3, dtype=bool), deadline=-1e300)
    assert rewards.shape == (3, 0)
    other.nested_rewards(prob, state, np.eye(3, dtype=bool))
    assert planner._nested_rng.bit_generator.state == other._nested_rng.bit_generator.state


@pytest.fixture
def simulated(monkeypatch):
    """rollout_fleet's clock of its sizing tests (pin_helpers.SimulatedClock): ``COST`` per future
    simulated, for the first level's probe and for the inner decisions alike."""
    clock = SimulatedClock(rollout.simulate, COST)
    clock.now = 64.0  # an origin that is not 0
    monkeypatch.setattr(nested, "time", clock)
    monkeypatch.setattr(rollout, "time", clock)
    monkeypatch.setattr(rollout, "simulate", clock.simulate)
    return clock


COST = 1.0 / 1024  # a power of two: the arithmetic below is exact


@pytest.mark.parametrize(
    ("share", "budget", "samples"),
    [
        # rollout_fleet's rule on first_share x budget: a probe of 16 futures, then as many as the rest
        # of the share buys (16 + 100 -> 100 futures, as rollout_fleet with a budget of 16 + 100)
        (0.5, 2 * (16 + 100), 100),
        (0.25, 4 * (16 + 100), 100),
        (1.0, 16 + 100, 100),
        (0.5, 2 * 10, 16),  # the probe alone passes the share: the probe only
        (0.5, 2 * 10_000, 512),  # at most ``samples``
    ],
)
def test_the_first_level_is_sized_to_its_share_of_the_budget(simulated, share, budget, samples):
    prob, state = conflicted()
    planner = make_planner(
        "rollout_nested",
        seed=0,
        futures="thesis",
        horizon=0,
        iterations=2,
        inner=4,
        keep=2,
        first_share=share,
        time_budget=budget * COST,
    )
    planner.decide(prob, state)
    assert planner.last_info["samples"] == samples


def test_first_share_at_one_leaves_the_nested_level_nothing(simulated):
    """The first level's futures fill the whole budget: rollout_fleet's decision with that budget."""
    prob, state = conflicted()
    options = {"seed": 0, "futures": "thesis", "horizon": 0, "time_budget": 116 * COST}
    planner = make_planner("rollout_nested", iterations=2, inner=4, first_share=1.0, **options)
    action = planner.decide(prob, state)
    assert (planner.last_info["samples"], planner.last_info["rollouts"]) == (100, 0)
    fleet = make_planner("rollout_fleet", **options)
    assert np.array_equal(action, fleet.decide(prob, state)) and fleet.last_info["samples"] == 100


class Recording(FleetRolloutPlanner):
    """rollout_fleet that records the observations each of its decisions is given."""

    def decide(self, problem, state):
        self.seen.append((state.stage, np.array(state.observed)))
        return super().decide(problem, state)


def test_inner_decisions_see_the_past_as_observed_and_the_sampled_future():
    """Decision at stage 3 after a stall at stages 1 and 2 (valid points, nothing observed): every
    inner decision sees NaN there and the real values up to stage 3 (also one that cannot be deployed
    now), the sampled values after stage 3 only."""
    prob, _ = conflicted()
    C, N = 3, 5
    obs = sample_trials(prob, 1, seed=3)[0]
    obs[0, 1] = obs[1, 2] = np.nan
    dep = np.zeros((C, N), dtype=bool)
    state = stage_state(prob, obs, dep, 3)
    valid = state.valid.copy()
    valid[2, 3] = False  # observed, but carrier 2 cannot deploy now: its value is still what was seen
    state = dataclasses.replace(state, valid=valid)
    planner = make_planner("rollout_nested", seed=0, iterations=2, inner=4, samples=8)
    planner._inner = Recording(samples=4)
    planner._inner.seen = []
    planner.nested_rewards(prob, state, np.eye(C, dtype=bool))
    assert len(planner._inner.seen) == 2 * C  # stage 4 only, per future and candidate
    for stage, seen in planner._inner.seen:
        assert stage == 4
        assert np.isnan(seen[0, 1]) and np.isnan(seen[1, 2])
        known = ~np.isnan(obs[:, :4])
        assert np.array_equal(seen[:, :4][known], obs[:, :4][known]) and seen[2, 3] == obs[2, 3]
        assert np.isin(seen[:, 4], PRIOR.support()[0]).all()


def test_large_fleets_take_rollout_fleets_coordinate_rounds():
    """More candidates than max_actions: rollout_fleet's decision (same seed, same futures)."""
    prob, state = conflicted()
    planner = make_planner("rollout_nested", seed=2, iterations=2, inner=4, samples=8, max_actions=4)
    fleet = make_planner("rollout_fleet", seed=2, iterations=8, max_actions=4)
    assert np.array_equal(planner.decide(prob, state), fleet.decide(prob, state))
    assert "rounds" in planner.last_info and "rollouts" not in planner.last_info


def test_two_kept_candidates_are_rolled_out():
    prob, state = conflicted()
    planner = make_planner("rollout_nested", seed=0, iterations=3, inner=4, samples=8, keep=2)
    planner.decide(prob, state)
    assert planner.last_info["rollouts"] == 3 and planner.last_info["candidates"] == 8


def test_defaults():
    planner = make_planner("rollout_nested")
    assert (planner.confidence, planner.rollouts, planner.keep, planner.inner) == (0.0, 32, 4, 128)
    assert (planner.time_budget, planner.first_share) == (None, 0.5)
    assert planner.samples == 512  # the first level: rollout_fleet's


def test_exactly_max_actions_candidates_are_still_enumerated():
    """3 free carriers: 8 candidates; max_actions = 8 keeps the nested level (9 would not be needed)."""
    prob, state = conflicted()
    planner = make_planner("rollout_nested", seed=0, iterations=2, inner=4, samples=8, max_actions=8)
    planner.decide(prob, state)
    info = planner.last_info
    assert info["candidates"] == 8 and info["rollouts"] == 2 and info["samples"] == 8


def test_no_free_carrier_draws_nothing():
    """Every carrier forced or done: the base action, no future sampled (the seeds' streams untouched)."""
    prob, _ = conflicted()
    obs = sample_trials(prob, 1, seed=3)[0]
    dep = np.zeros((3, 5), dtype=bool)
    dep[:, :2] = True  # every carrier has deployed both passengers
    state = stage_state(prob, obs, dep, 2)
    planner = make_planner("rollout_nested", seed=0, iterations=2, inner=4, samples=8)
    before = planner.rng.bit_generator.state
    assert not planner.decide(prob, state).any()
    assert planner.last_info == {
        "threshold": planner.last_info["threshold"],
        "candidates": 1,
        "samples": 0,
        "rollouts": 0,
    }
    assert planner.rng.bit_generator.state == before


def test_one_future_switches_on_any_lead():
    """With one nested future there is no standard error: any lead over rollout_fleet's choice switches
    (the action is the best of the 8 on that future)."""
    prob, state = conflicted()
    fleet = make_planner("rollout_fleet", seed=0, iterations=8).decide(prob, state)
    acts = np.array([[bool(a >> c & 1) for c in range(3)] for a in range(8)])
    rewards = make_planner("rollout_nested", seed=0, iterations=1, inner=4).nested_rewards(prob, state, acts)
    assert rewards.shape == (8, 1)
    for confidence in (0.0, 1e9):  # no standard error: even a huge confidence lets any lead switch
        planner = make_planner(
            "rollout_nested", seed=0, iterations=1, inner=4, samples=8, keep=8, confidence=confidence
        )
        action = planner.decide(prob, state)
        assert not np.array_equal(action, fleet) and planner.last_info["switched"]
        assert np.array_equal(action, acts[int(np.argmax(rewards[:, 0]))])


def test_one_kept_candidate_is_not_rolled_out():
    prob, state = conflicted()
    planner = make_planner("rollout_nested", seed=0, iterations=2, inner=4, samples=8, keep=1)
    before = planner._nested_rng.bit_generator.state
    planner.decide(prob, state)
    assert planner.last_info["rollouts"] == 0 and "nested_reward" not in planner.last_info
    assert planner._nested_rng.bit_generator.state == before


def test_a_point_with_nothing_observed_is_worth_nothing():
    """A candidate deploying where nothing was observed (a stall at the decision's stage) gains 0 there,
    and that deployment still counts in its neighbours' conflicts: one-point priors make every future
    the same, so the nested reward is the direct loop's with the point's value 0."""
    C, N = 2, 3
    priors = [[pmf_one(3.0) for _ in range(N)] for _ in range(C)]
    conflicts = Conflicts.from_overlaps([[[0, 0], [1, 0]]], C, N)
    prob = Problem(("0", "1"), np.array([1, 1]), N, priors, conflicts)
    obs = np.array([[np.nan, 3.0, 3.0], [6.0, 3.0, 3.0]])
    state = stage_state(prob, obs, np.zeros((C, N), dtype=bool), 0)
    rewards = make_planner("rollout_nested", seed=0, iterations=1, inner=4).nested_rewards(
        prob, state, np.array([[True, True]])
    )
    # carrier 0 gains 0 at its stalled point, carrier 1 gets 6 / (1 + 1): both deployed, nothing after
    assert rewards[0, 0] == pytest.approx(3.0)


def pmf_one(value):
    return Pmf([value], [1.0])


def test_one_base_policy_and_the_repr():
    """futures=thesis (one base policy, one context) works like the default pair; the repr shows the
    options, not the planner's generators and inner planner."""
    prob, state = conflicted()
    planner = make_planner(
        "rollout_nested", seed=0, iterations=2, inner=4, samples=8, keep=1, futures="thesis"
    )
    fleet = make_planner("rollout_fleet", seed=0, iterations=8, futures="thesis")
    assert np.array_equal(planner.decide(prob, state), fleet.decide(prob, state))
    text = repr(planner)
    assert "keep=1" in text and "_nested_rng" not in text and "_inner" not in text


def test_expected_reward_is_the_first_levels_best_score():
    prob, state = conflicted()
    planner = make_planner("rollout_nested", seed=0, iterations=2, inner=4, samples=8, keep=3)
    planner.decide(prob, state)
    fleet = make_planner("rollout_fleet", seed=0, iterations=8)
    fleet.decide(prob, state)
    assert planner.last_info["expected_reward"] == pytest.approx(fleet.last_info["expected_reward"])


def test_a_lead_of_exactly_confidence_standard_errors_does_not_switch(monkeypatch):
    """The switch needs a lead of more than ``confidence`` paired standard errors. Given nested rewards
    (decide's rule alone): on two futures the second kept candidate leads rollout_fleet's choice by 3 and 1
    (mean 2, standard error sqrt(2) / sqrt(2) = 1), so confidence 2 keeps rollout_fleet's choice and
    1.99 switches."""
    prob, state = conflicted()
    given = {}

    def rewards(problem, state, kept, deadline=None):
        given["kept"] = kept
        out = np.full((len(kept), 2), -10.0)
        out[0] = [0.0, 0.0]
        out[1] = [3.0, 1.0]
        return out

    for confidence, pick in ((2.0, 0), (1.99, 1)):
        planner = make_planner(
            "rollout_nested", seed=0, iterations=2, inner=4, samples=8, keep=4, confidence=confidence
        )
        monkeypatch.setattr(planner, "nested_rewards", rewards)
        action = planner.decide(prob, state)
        assert len(given["kept"]) == 4
        assert np.array_equal(action, given["kept"][pick])
        info = planner.last_info
        assert info["switched"] == (pick > 0) and info["rollouts"] == 2
        assert info["nested_reward"] == pytest.approx(0.0 if pick == 0 else 2.0)


class Streams(FleetRolloutPlanner):
    """rollout_fleet that records its stage and its generator's state when each decision starts."""

    def decide(self, problem, state):
        self.seen.append((state.stage, self.rng.bit_generator.state))
        return super().decide(problem, state)


def test_each_random_stream_of_its_own(monkeypatch):
    """Reproducible and independent streams: the nested futures are drawn from the stream (seed, 1); on
    nested future f of a decision at stage j, every candidate's inner rollout_fleet starts from the
    stream (seed, 2, j, f) (the first level's futures are rollout_fleet's own stream, seed)."""
    drawn = []

    def recording(ctx, rng, samples, **options):
        x = rollout.sample_futures(ctx, rng, samples, **options)
        drawn.append((ctx, rng, samples, options, x))
        return x

    monkeypatch.setattr(nested, "sample_futures", recording)
    prob, _ = conflicted()
    obs = sample_trials(prob, 1, seed=3)[0]
    C, N = 3, 5
    planner = make_planner("rollout_nested", seed=7, iterations=3, inner=4, samples=8)
    planner._inner = Streams(samples=4)
    for j in (0, 2):
        planner._inner.seen = []
        drawn.clear()
        planner.nested_rewards(
            prob, stage_state(prob, obs, np.zeros((C, N), dtype=bool), j), np.eye(C, dtype=bool)
        )
        ((ctx, rng, samples, options, x),) = drawn
        assert rng is planner._nested_rng and samples == 3 and options == {}
        if j == 0:  # the stream's first draw
            assert np.array_equal(x, rollout.sample_futures(ctx, np.random.default_rng([7, 1]), 3))
        first = [s for stage, s in planner._inner.seen if stage == j + 1]
        assert len(first) == 3 * C  # per future, per candidate (futures outer)
        for k, seen in enumerate(first):
            assert seen == np.random.default_rng([7, 2, j, k // C]).bit_generator.state


def test_the_largest_keep_keeps_every_candidate_as_keep_8_does():
    # 3 free carriers: 8 candidates, all kept at keep = 8 and at the limit MAX_JOINT_ACTIONS alike
    from marsupial_deploy_ros.planning.stage_view import MAX_JOINT_ACTIONS

    prob, state = conflicted()
    largest = make_planner("rollout_nested", seed=0, **{**NESTED, "keep": MAX_JOINT_ACTIONS})
    usual = make_planner("rollout_nested", seed=0, **NESTED)
    assert largest.decide(prob, state).tolist() == usual.decide(prob, state).tolist()
    for key in ("candidates", "samples", "rollouts", "expected_reward", "nested_reward", "switched"):
        assert largest.last_info[key] == usual.last_info[key]
    assert largest.last_info["candidates"] == 8
    with pytest.raises(PlanningError) as err:
        NestedRolloutPlanner(keep=MAX_JOINT_ACTIONS + 1)
    assert str(err.value) == "keep: must be in [1, 1048576], got 1048577"
