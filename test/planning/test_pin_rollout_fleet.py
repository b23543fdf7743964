"""rollout_fleet pinned by its decisions and estimates on instances whose futures are certain (every
later value has a one-point prior), so each candidate's score is a number worked out by hand: where
the horizon ends, which flips the coordinate rounds apply at once, how the samples are sized from the
timed probe, the conflict discount's value and the options' limits."""

from __future__ import annotations

import numpy as np
import pytest
from pin_helpers import SimulatedClock

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import run_trial, stage_state
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners import rollout
from marsupial_deploy_ros.planning.planners.rollout import (
    BasePolicy,
    FleetRolloutPlanner,
    Futures,
    LookaheadPlanner,
    RolloutPlanner,
)
from marsupial_deploy_ros.planning.priors import pmf
from marsupial_deploy_ros.planning.problem import Problem

FUTURES = ("best", "thesis", "discounted")


def certain(value: float):
    return pmf([value], [1.0])


def pair_problem(lead: int = 0) -> Problem:
    """Two carriers, one passenger each, ``lead`` past stages (values 0, nothing deployed), then the
    stages j = lead .. lead + 3 with certain values 3, 4, 6, 1; their points overlap at j and j + 2.

    By hand at stage j with the observed 3 (c0) and 2 (c1): the later thresholds are 6 (stage j + 1)
    and 1 (stage j + 2), so a carrier that waits takes the 6 at j + 2, where the two clash:
      c0 now: 3 + 6 = 9; c1 now: 2 + 6 = 8; both now: 3 / 2 + 2 / 2 = 2.5;
      neither: 6 / 2 + 6 / 2 = 6 when stage j + 2 is simulated, 6 + 6 = 12 when the rollout stops
      before it (the tail is each carrier's SSAP value, conflicts ignored).
    The discounted thresholds (x 0.9 at j + 1, x 1 at j + 2) take the same decisions.
    """
    N = lead + 4
    row = (*[certain(0.0)] * lead, certain(3.0), certain(4.0), certain(6.0), certain(1.0))
    overlaps = [[[0, lead], [1, lead]], [[0, lead + 2], [1, lead + 2]]]
    return Problem(("a", "b"), np.array([1, 1]), N, (row, row), Conflicts.from_overlaps(overlaps, 2, N))


def pair_state(lead: int = 0):
    prob = pair_problem(lead)
    obs = np.full((2, prob.stages), np.nan)
    obs[:, :lead] = 0.0
    obs[:, lead] = [3.0, 2.0]
    return prob, stage_state(prob, obs, np.zeros((2, prob.stages), dtype=bool), lead)


@pytest.mark.parametrize("lead", [0, 1])
@pytest.mark.parametrize("futures", FUTURES)
@pytest.mark.parametrize(
    ("horizon", "action", "value", "go_on"),
    [
        (0, [True, False], 9.0, [8.0, 9.0]),  # to the end: the clash at j + 2 is simulated
        (1, [False, False], 12.0, [12.0, 12.0]),  # ends at j + 2: waiting looks worth 12
        (2, [True, False], 9.0, [8.0, 9.0]),  # ends at j + 3
        (3, [True, False], 9.0, [8.0, 9.0]),  # ends at j + 4 = N
        (32, [True, False], 9.0, [8.0, 9.0]),  # past the end
    ],
)
def test_the_horizon_ends_the_rollout_stage_plus_one_plus_horizon(
    lead, futures, horizon, action, value, go_on
):
    prob, state = pair_state(lead)
    planner = make_planner("rollout_fleet", seed=0, iterations=8, horizon=horizon, futures=futures)
    assert planner.decide(prob, state).tolist() == action
    info = planner.last_info
    assert info["expected_reward"] == pytest.approx(value)
    assert info["deploy_value"].tolist() == pytest.approx([9.0, 8.0])  # c0 now; c1 now
    assert info["continue_value"].tolist() == pytest.approx(go_on)
    assert (info["candidates"], info["samples"], info["rounds"]) == (4, 8, 1)
    assert info["threshold"].tolist() == pytest.approx([6.0, 6.0])


@pytest.mark.parametrize("lead", [0, 1])
@pytest.mark.parametrize(
    ("horizon", "action", "value", "candidates", "rounds"),
    [(1, [False, False], 12.0, 3, 1), (2, [True, False], 9.0, 6, 2), (0, [True, False], 9.0, 6, 2)],
)
def test_a_single_improving_flip_is_applied(lead, horizon, action, value, candidates, rounds):
    # max_actions=2 < 4 candidates: rounds from the base action (neither deploys). The two carriers
    # conflict, so only the best flip (c0 now, +3) is applied; the next round finds no gain.
    prob, state = pair_state(lead)
    planner = make_planner("rollout_fleet", seed=0, iterations=8, horizon=horizon, max_actions=2)
    assert planner.decide(prob, state).tolist() == action
    info = planner.last_info
    assert info["expected_reward"] == pytest.approx(value)
    assert (info["candidates"], info["rounds"]) == (candidates, rounds)


def two_pairs() -> tuple[Problem, object]:
    """pair_problem twice (carriers 0-1 and 2-3), the second pair seeing 3.5 and 2; carriers 0 and 2
    also overlap at stage 3, where nobody deploys (each passenger is gone by then).

    Flips of the base action (nobody now, 6 + 6 = 12 in all): c2 now +3.5, c0 now +3, c1 now +2,
    c3 now +2. With horizon 2 the rounds look at stages 0..2, where c0 and c2 do not conflict: both
    flips at once, 12 + 3 + 3.5 = 18.5 (the optimum). Where the window reaches stage 3 they conflict:
    c2 and then c1 (which conflicts with neither c2 nor c3) are flipped, 12 + 3.5 + 2 = 17.5, and no
    single flip improves on that.
    """
    row = (certain(3.0), certain(4.0), certain(6.0), certain(1.0))
    overlaps = [[[0, 0], [1, 0]], [[0, 2], [1, 2]], [[2, 0], [3, 0]], [[2, 2], [3, 2]], [[0, 3], [2, 3]]]
    prob = Problem(
        tuple("abcd"), np.array([1, 1, 1, 1]), 4, (row,) * 4, Conflicts.from_overlaps(overlaps, 4, 4)
    )
    obs = np.full((4, 4), np.nan)
    obs[:, 0] = [3.0, 2.0, 3.5, 2.0]
    return prob, stage_state(prob, obs, np.zeros((4, 4), dtype=bool), 0)


@pytest.mark.parametrize("futures", FUTURES)
@pytest.mark.parametrize(
    ("horizon", "action", "value", "candidates", "rounds"),
    [
        (2, [True, False, True, False], 18.5, 12, 2),  # (5 flips + the joint pair) + 5 flips
        (0, [False, True, True, False], 17.5, 12, 2),
        (3, [False, True, True, False], 17.5, 12, 2),
        (1, [False, False, False, False], 24.0, 5, 1),  # waiting looks worth 6 each
    ],
)
def test_rounds_apply_the_flips_of_carriers_that_do_not_conflict_inside_the_horizon(
    futures, horizon, action, value, candidates, rounds
):
    prob, state = two_pairs()
    planner = make_planner(
        "rollout_fleet", seed=0, iterations=8, horizon=horizon, max_actions=2, futures=futures
    )
    assert planner.decide(prob, state).tolist() == action
    info = planner.last_info
    assert info["expected_reward"] == pytest.approx(value)
    assert (info["candidates"], info["rounds"], info["samples"]) == (candidates, rounds, 8)


def test_rounds_stop_at_the_rounds_option():
    prob, state = two_pairs()
    planner = make_planner("rollout_fleet", seed=0, iterations=8, horizon=2, max_actions=2, rounds=1)
    assert planner.decide(prob, state).tolist() == [True, False, True, False]  # the first round's joint
    assert (planner.last_info["candidates"], planner.last_info["rounds"]) == (7, 1)
    assert planner.last_info["expected_reward"] == pytest.approx(18.5)


def two_futures_pairs(observed) -> tuple[Problem, object]:
    """Two pairs on which the two base policies disagree; certain values 5.5, 6, 1 after stage 0.

    Pair X (carriers 0-1) clashes at stages 0 and 2, pair Y (2-3) at 0, 1 and 3. A waiting carrier's
    thresholds at stage 1: thesis 6, discounted 6 x 0.9 = 5.4 (the mean factor of its stages 2, 3 is
    (0.8 + 1) / 2), so at stage 1 the thesis base policy waits for the 6 and the discounted one takes
    the 5.5. Mission values (thesis | discounted), nobody deploying now: X 6 (the clash at 2) | 11,
    Y 12 | 5.5 (the clash at 1): the base action scores max(18, 16.5) = 18. A carrier that deploys
    its a now (its partner then plays alone): X a + 6 | a + 5.5, Y a + 6 | a + 5.5. With c0 = a
    and c2 = b (c1 and c3 seeing 2): c0 now a + 18, c2 now max(b + 12, b + 16.5) = b + 16.5; both
    at once (they do not conflict) max(a + b + 12, a + b + 11) = a + b + 12: below c0 alone for
    b < 6, so the round keeps c0's flip; no later flip improves on it.
    """
    row = (certain(3.0), certain(5.5), certain(6.0), certain(1.0))
    overlaps = [[[0, 0], [1, 0]], [[0, 2], [1, 2]], [[2, 0], [3, 0]], [[2, 1], [3, 1]], [[2, 3], [3, 3]]]
    prob = Problem(
        tuple("abcd"), np.array([1, 1, 1, 1]), 4, (row,) * 4, Conflicts.from_overlaps(overlaps, 4, 4)
    )
    obs = np.full((4, 4), np.nan)
    obs[:, 0] = observed
    return prob, stage_state(prob, obs, np.zeros((4, 4), dtype=bool), 0)


@pytest.mark.parametrize(
    ("observed", "value"),
    [
        ([3.0, 2.0, 3.0, 2.0], 21.0),  # c0 now 21, c2 now 19.5, both 18
        ([4.5, 2.0, 6.0, 2.0], 22.5),  # c0 now 22.5 = both (4.5 + 6 + 12): a tie keeps the single flip
    ],
)
@pytest.mark.parametrize(("rounds", "candidates", "rounds_run"), [(4, 12, 2), (1, 7, 1)])
def test_a_joint_flip_scoring_below_the_best_single_flip_is_not_applied(
    observed, value, rounds, candidates, rounds_run
):
    prob, state = two_futures_pairs(observed)
    planner = make_planner("rollout_fleet", seed=0, iterations=8, horizon=0, max_actions=2, rounds=rounds)
    assert planner.decide(prob, state).tolist() == [True, False, False, False]
    info = planner.last_info
    assert info["expected_reward"] == pytest.approx(value)
    assert (info["candidates"], info["rounds"]) == (candidates, rounds_run)


def test_without_a_free_carrier_the_base_action_is_returned_unscored():
    prob = Problem.stationary(2, 1, 3, certain(2.0))  # no conflicts: every carrier follows SSAP
    obs = np.full((2, 3), np.nan)
    obs[:, 0] = [2.0, 2.0]
    planner = make_planner("rollout_fleet", seed=0)
    action = planner.decide(prob, stage_state(prob, obs, np.zeros((2, 3), dtype=bool), 0))
    assert action.tolist() == [False, False]  # 2 is not above the threshold 2
    info = planner.last_info
    assert (info["candidates"], info["samples"], info["rounds"]) == (1, 0, 0)
    assert sorted(info) == ["candidates", "rounds", "samples", "threshold"]


# -- samples sized from the timed probe -----------------------------------------------------------------


COST = 1.0 / 1024  # a power of two: the arithmetic below is exact


@pytest.fixture
def clock(monkeypatch):
    clock = SimulatedClock(rollout.simulate, COST)
    monkeypatch.setattr(rollout, "time", clock)
    monkeypatch.setattr(rollout, "simulate", clock.simulate)
    return clock


@pytest.mark.parametrize(
    ("futures", "options", "budget", "samples"),
    [
        # probe = min(samples, min_samples) futures, scored once per base policy; the rest of the
        # budget buys (budget - probe cost) / (cost per future x passes) futures, at most ``samples``
        ("thesis", {}, 16 + 100, 100),
        ("best", {}, 2 * 16 + 2 * 100, 100),  # two base policies: two calls per future
        ("thesis", {}, 10, 16),  # already past the deadline: the probe only
        ("thesis", {"iterations": 40}, 10_000, 40),
        ("thesis", {"iterations": 4, "min_samples": 8}, 2, 4),  # the probe is at most ``samples``
        ("thesis", {"min_samples": 5}, 5 + 20, 20),
        ("thesis", {"max_actions": 2}, 16 + 3 * 50, 50),  # rounds: min(rounds, 3) = 3 passes
        ("thesis", {"max_actions": 2, "rounds": 2}, 16 + 2 * 50, 50),
        ("best", {"max_actions": 2, "rounds": 1}, 2 * 16 + 2 * 50, 50),
    ],
)
def test_samples_are_sized_from_the_timed_probe(clock, futures, options, budget, samples):
    prob, state = pair_state()
    options = {"iterations": 512, **options}
    planner = make_planner(
        "rollout_fleet", seed=0, futures=futures, horizon=0, time_budget=budget * COST, **options
    )
    action = planner.decide(prob, state)
    assert planner.last_info["samples"] == samples
    assert action.tolist() == [True, False]
    assert planner.last_info["expected_reward"] == pytest.approx(9.0)


def test_rounds_stop_at_the_deadline(clock):
    # The budget is spent by the probe: one round (its joint flip) and no second one.
    prob, state = two_pairs()
    planner = make_planner("rollout_fleet", seed=0, horizon=2, max_actions=2, time_budget=COST)
    assert planner.decide(prob, state).tolist() == [True, False, True, False]
    info = planner.last_info
    assert (info["candidates"], info["rounds"], info["samples"]) == (7, 1, 16)
    assert info["expected_reward"] == pytest.approx(18.5)


# -- the conflict discount, the base policies, the options ----------------------------------------------


def test_conflict_discount_by_hand():
    """c0 carries 2 over its valid stages 0, 2, 3 (rate 2/3), c1 carries 1 over 4 (rate 1/4); (0, 2)
    and (0, 3) overlap (1, 3). A point's factor is 1 / (1 + e), e = the rates of its neighbours:
    (0, 2), (0, 3): 1 / 1.25 = 0.8; (1, 3): 1 / (1 + 4/3) = 3/7. The discount at stage s is the mean
    factor of the carrier's valid points after s (1 where none is left)."""
    row = tuple(certain(1.0) for _ in range(4))
    valid = np.array([[1, 0, 1, 1], [1, 1, 1, 1]], dtype=bool)
    conflicts = Conflicts.from_overlaps([[[0, 3], [1, 3]], [[0, 2], [1, 3]]], 2, 4)
    st = rollout._static(Problem(("a", "b"), np.array([2, 1]), 4, (row, row), conflicts, valid))
    want = [[0.8, 0.8, 0.8, 1.0, 1.0], [(2 + 3 / 7) / 3, (1 + 3 / 7) / 2, 3 / 7, 1.0, 1.0]]
    assert st.discount.tolist() == [pytest.approx(w, rel=1e-6) for w in want]


@pytest.mark.parametrize(("offset", "deploys"), [(-0.01, False), (0.01, True)])
def test_the_discounted_threshold_is_the_thesis_threshold_times_the_discount(offset, deploys):
    prob, state = pair_state()
    st = rollout._static(prob)
    ctx = rollout.make_context(st, state, BasePolicy.DISCOUNTED)
    thesis = rollout.make_context(st, state)
    # at stage 1 (c0 and c1 with their passenger): thesis threshold 6, discount 0.9 (stages 2, 3:
    # (1 / (1 + 1/4) + 1) / 2, the stage-2 points each conflicting with the other carrier's)
    assert st.discount[:, 1].tolist() == pytest.approx([0.9, 0.9])
    x = np.zeros((1, 8))
    x[0, [1, 5]] = 6.0 * 0.9 + offset
    dep, r = np.zeros((1, 8), dtype=bool), np.array([[1, 1]])
    assert rollout.base_policy_step(ctx, 1, x, dep, r).tolist() == [[deploys, deploys]]
    assert not rollout.base_policy_step(thesis, 1, x, dep, r).any()


def test_futures_name_their_base_policies():
    assert Futures.THESIS.bases == (BasePolicy.THESIS,)
    assert Futures.DISCOUNTED.bases == (BasePolicy.DISCOUNTED,)
    assert Futures.KEPT.bases == (BasePolicy.KEPT,)
    assert Futures.BEST.bases == (BasePolicy.THESIS, BasePolicy.KEPT)
    planner = make_planner("rollout_fleet", futures="discounted")
    assert list(planner._contexts) == [BasePolicy.DISCOUNTED]


def test_fleet_defaults_are_the_registry_defaults():
    planner = make_planner("rollout_fleet")
    for p in (planner, FleetRolloutPlanner()):
        assert (p.samples, p.time_budget, p.seed, p.max_actions) == (512, None, 0, 64)
        assert (p.futures, p.horizon, p.rounds, p.min_samples) == (Futures.BEST, 32, 4, 16)


def test_rollout_ssap_defaults_are_the_registry_defaults():
    for p in (make_planner("rollout_ssap"), RolloutPlanner()):
        assert (p.samples, p.time_budget, p.seed, p.max_actions) == (256, None, 0, 64)
        assert p.base is BasePolicy.THESIS


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"samples": 0}, "iterations: must be >= 1 samples, got 0"),
        ({"max_actions": 1}, "max_actions: must be in [2, 1048576], got 1"),
        ({"max_actions": 2**20 + 1}, "max_actions: must be in [2, 1048576], got 1048577"),
        ({"horizon": -1}, "horizon: must be >= 0 stages (0 = to the end), got -1"),
        ({"rounds": 0}, "rounds: must be in [1, 20000], got 0"),
        ({"rounds": 20001}, "rounds: must be in [1, 20000], got 20001"),
        ({"min_samples": 0}, "min_samples: must be >= 1, got 0"),
        ({"samples": True}, "iterations: must be >= 1 samples, got True"),  # a count is never a bool
        ({"rounds": "2"}, "rounds: must be in [1, 20000], got '2'"),
    ],
)
def test_fleet_option_limits(options, message):
    with pytest.raises(PlanningError) as err:
        FleetRolloutPlanner(**options)
    assert str(err.value) == message


def test_the_lowest_allowed_options_are_accepted():
    prob, state = pair_state()
    planner = FleetRolloutPlanner(samples=1, max_actions=2, horizon=0, rounds=1, min_samples=1)
    assert planner.decide(prob, state).tolist() == [True, False]
    assert RolloutPlanner(samples=1, max_actions=2).decide(prob, state).tolist() == [True, False]
    with pytest.raises(PlanningError, match=r"^iterations: must be >= 1 samples, got 0$"):
        RolloutPlanner(samples=0)
    with pytest.raises(PlanningError, match=r"^inner: must be >= 1 samples, got 0$"):
        LookaheadPlanner(inner=0)
    assert LookaheadPlanner(inner=1, keep=0, prune_samples=1).inner == 1
    with pytest.raises(PlanningError, match=r"^max_actions: must be in \[2, 1048576\], got True$"):
        RolloutPlanner(max_actions=True)
    with pytest.raises(PlanningError, match=r"^keep: must be in \[0, 1048576\], got True$"):
        LookaheadPlanner(keep=True)
    with pytest.raises(PlanningError, match=r"^prune_samples: must be >= 1, got 0$"):
        LookaheadPlanner(prune_samples=0)


# -- a stage nobody can deploy at -----------------------------------------------------------------------


@pytest.mark.parametrize("algorithm", ["rollout_ssap", "rollout_fleet"])
def test_a_stage_no_carrier_can_deploy_at_is_skipped_not_the_end(algorithm):
    # Clash at stage 0 (c0 10, c1 9); stage 1 is invalid for both; certain 5s at stage 2.
    # c0 now: 10 + 5 = 15; c1 now: 9 + 5 = 14; both: 9.5; neither: 10.
    row = (certain(10.0), certain(7.0), certain(5.0))
    valid = np.array([[1, 0, 1], [1, 0, 1]], dtype=bool)
    conflicts = Conflicts.from_overlaps([[[0, 0], [1, 0]]], 2, 3)
    prob = Problem(("a", "b"), np.array([1, 1]), 3, (row, row), conflicts, valid)
    obs = np.array([[10.0, np.nan, np.nan], [9.0, np.nan, np.nan]])
    planner = make_planner(algorithm, seed=0, iterations=8)
    assert planner.decide(prob, stage_state(prob, obs, np.zeros((2, 3), dtype=bool), 0)).tolist() == [
        True,
        False,
    ]
    assert planner.last_info["expected_reward"] == pytest.approx(15.0)
    obs[:, 2] = 5.0
    res = run_trial(prob, make_planner(algorithm, seed=0, iterations=8), obs)
    assert res.deployments.astype(int).tolist() == [[1, 0, 0], [0, 0, 1]]
    assert res.reward == pytest.approx(15.0)


def test_rollout_ssap_spends_no_future_on_a_stage_with_no_free_carrier():
    # The problem above at stage 1, where neither carrier can deploy: the base action, no rollout.
    row = (certain(10.0), certain(7.0), certain(5.0))
    valid = np.array([[1, 0, 1], [1, 0, 1]], dtype=bool)
    prob = Problem(("a", "b"), np.array([1, 1]), 3, (row, row), Conflicts.from_overlaps([], 2, 3), valid)
    obs = np.array([[10.0, np.nan, np.nan], [9.0, np.nan, np.nan]])
    planner = make_planner("rollout_ssap", seed=0, iterations=8)
    action = planner.decide(prob, stage_state(prob, obs, np.zeros((2, 3), dtype=bool), 1))
    assert action.tolist() == [False, False]
    assert {k: v for k, v in planner.last_info.items() if k != "threshold"} == {"candidates": 1, "samples": 0}


def test_futures_are_sampled_before_the_rollouts_stop_only():
    prob, state = pair_state()
    ctx = rollout.make_context(rollout._static(prob), state)
    x = rollout.sample_futures(ctx, np.random.default_rng(0), 3, stop=2)
    # observed 3 and 2 at stage 0, the certain 4 at stage 1, nothing sampled from stage 2 on
    assert x.tolist() == [[3.0, 4.0, 0.0, 0.0, 2.0, 4.0, 0.0, 0.0]] * 3
    assert rollout.sample_futures(ctx, np.random.default_rng(0), 1, stop=9).tolist() == [
        [3.0, 4.0, 6.0, 1.0, 2.0, 4.0, 6.0, 1.0]
    ]


@pytest.mark.parametrize("horizon", [0, 1, 2])
def test_a_past_deployment_conflicting_with_the_window_is_counted(horizon):
    # c1 deployed its 8 at stage 0, which overlaps c0's stage-1 point; c0 (certain 3, 6, 1 from
    # stage 1) decides stage 1: now 3 / 2 + 8 / 2 = 5.5, waiting for the 6: 6 + 8 = 14.
    conflicts = Conflicts.from_overlaps([[[1, 0], [0, 1]]], 2, 4)
    prob = Problem(
        ("a", "b"),
        np.array([1, 1]),
        4,
        (tuple(map(certain, (0, 3, 6, 1))), tuple(map(certain, (8, 1, 1, 1)))),
        conflicts,
    )
    obs = np.array([[0.0, 3.0, np.nan, np.nan], [8.0, 1.0, np.nan, np.nan]])
    dep = np.zeros((2, 4), dtype=bool)
    dep[1, 0] = True
    planner = make_planner("rollout_fleet", seed=0, iterations=8, horizon=horizon)
    assert planner.decide(prob, stage_state(prob, obs, dep, 1)).tolist() == [False, False]
    info = planner.last_info
    assert info["expected_reward"] == pytest.approx(14.0)
    assert info["deploy_value"][0] == pytest.approx(5.5) and np.isnan(info["deploy_value"][1])
    assert info["continue_value"].tolist() == pytest.approx([14.0, 14.0])
    assert info["candidates"] == 2


def test_a_rollout_that_ends_before_the_next_stage_ends_right_after_the_action():
    # end <= stage + 1: nothing after the action is simulated; each carrier's passengers left are
    # valued by SSAP from the next stage on. c0 deploys its 3 now, c1 waits (the 6 later): 3 + 6.
    prob, state = pair_state()
    ctx = rollout.make_context(rollout._static(prob), state)
    x = rollout.sample_futures(ctx, np.random.default_rng(0), 4)
    acts = np.array([[True, False], [False, False]])
    for end in (0, 1):
        assert rollout.simulate(ctx, acts, x, end=end).tolist() == [[9.0] * 4, [12.0] * 4]


def test_the_single_flip_of_the_second_carrier_reports_its_own_score():
    # pair_problem with c1 seeing 3 and c0 2: c1 now (3 + 6 = 9) is the best flip; one round only.
    prob = pair_problem()
    obs = np.full((2, 4), np.nan)
    obs[:, 0] = [2.0, 3.0]
    state = stage_state(prob, obs, np.zeros((2, 4), dtype=bool), 0)
    planner = make_planner("rollout_fleet", seed=0, iterations=8, horizon=0, max_actions=2, rounds=1)
    assert planner.decide(prob, state).tolist() == [False, True]
    assert planner.last_info["expected_reward"] == pytest.approx(9.0)


def test_kept_share_by_hand():
    """kept = 1 / (1 + e_later): e_later sums the rates (passengers / valid stages) of a point's
    neighbours at later stages only, never those at its own or an earlier stage. Rates: c0 2/3 (valid
    0, 2, 3), c1 1/4, c2 1 (valid 0, 1, 2). Overlaps: (0, 3)-(1, 3), (0, 2)-(1, 3), the clique
    (2, 0)-(0, 2)-(1, 1), (2, 1)-(1, 1). By hand: (0, 2) has (1, 3) later: 1 / 1.25; (2, 0) has (0, 2)
    and (1, 1) later: 1 / (1 + 2/3 + 1/4) = 12/23; (1, 1) has (0, 2) later ((2, 0) is earlier, (2, 1)
    the same stage): 3/5; every other point 1."""
    N = 4
    valid = np.array([[1, 0, 1, 1], [1, 1, 1, 1], [1, 1, 1, 0]], dtype=bool)
    groups = [[[0, 3], [1, 3]], [[0, 2], [1, 3]], [[2, 0], [0, 2], [1, 1]], [[2, 1], [1, 1]]]
    row = tuple(certain(1.0) for _ in range(N))
    conflicts = Conflicts.from_overlaps(groups, 3, N)
    prob = Problem(("a", "b", "c"), np.array([2, 1, 3]), N, (row,) * 3, conflicts, valid)
    want = np.ones((3, N))
    want[0, 2], want[2, 0], want[1, 1] = 1 / 1.25, 12 / 23, 3 / 5
    assert rollout._static(prob).kept == pytest.approx(want, rel=1e-6)
    # the same rule by plain loops over the overlap groups
    rate = [2 / 3, 1 / 4, 1.0]
    loops = np.ones((3, N))
    for c in range(3):
        for t in range(N):
            later = {(d, u) for g in groups if [c, t] in g for d, u in g if u > t}
            loops[c, t] = 1.0 / (1.0 + sum(rate[d] for d, _ in later))
    assert loops == pytest.approx(want)


@pytest.mark.parametrize("N", [4, 300])
def test_a_rollout_ending_at_the_last_stage_is_the_whole_rollout_to_the_bit(N):
    """``end`` = N is no early stop: the reward is ``final_reward``'s bit for bit, also where three
    carriers clash at one point (k = 2, where x / 3 summed and x - x (1 - 1/3) differ in their last
    bits) and where the end is an equal but distinct int (N > 256)."""
    overlaps = [[[0, N - 1], [1, N - 1], [2, N - 1]]]
    prob = Problem.stationary(3, 1, N, certain(3.0), Conflicts.from_overlaps(overlaps, 3, N))
    obs = np.full((3, N), np.nan)
    obs[:, 0] = 0.0
    state = stage_state(prob, obs, np.zeros((3, N), dtype=bool), 0)
    ctx = rollout.make_context(rollout._static(prob), state)
    x = np.zeros((2, 3 * N))
    x[:, [N - 1, 2 * N - 1, 3 * N - 1]] = 3.0  # the forced deployments at the last stage, k = 2 each
    acts = np.zeros((1, 3), dtype=bool)
    whole = rollout.simulate(ctx, acts, x)
    assert whole == pytest.approx(np.full((1, 2), 3.0))  # each of the three points keeps 3 / 3
    dep = np.zeros((1, 2, 3 * N), dtype=bool)
    dep[..., [N - 1, 2 * N - 1, 3 * N - 1]] = True
    assert np.array_equal(whole, rollout.final_reward(ctx.st, x[None], dep))
    assert np.array_equal(rollout.simulate(ctx, acts, x, end=int(str(N))), whole)


def test_the_kept_base_policy_scales_the_value_by_the_kept_share():
    """(0, 0) keeps 1 / 1.25 = 0.8 of its value; a value of 1.05 / 0.8 times the discounted threshold
    keeps 1.05 times it and deploys; 0.95 / 0.8 times it does not."""
    prob = Problem.stationary(
        2,
        1,
        4,
        pmf([0, 1, 2, 3, 5, 8], [0.1, 0.2, 0.3, 0.2, 0.15, 0.05]),
        Conflicts.from_overlaps([[[0, 0], [1, 3]]], 2, 4),
    )
    st = rollout._static(prob)
    obs = np.full((2, 4), np.nan)
    obs[:, 0] = [4.0, 0.0]
    state = stage_state(prob, obs, np.zeros((2, 4), dtype=bool), 0)
    kept = rollout.make_context(st, state, BasePolicy.KEPT)
    th = prob.thresholds(0).table[4, 1] * st.discount[0, 0]
    dep, r = np.zeros((1, 8), dtype=bool), np.array([[1, 1]])
    for factor, deploys in ((1.05, True), (0.95, False)):
        x = np.zeros((1, 8))
        x[0, 0] = factor * th / 0.8
        assert rollout.base_policy_step(kept, 0, x, dep, r).tolist() == [[deploys, False]]


def test_a_context_factory_builds_the_static_part_of_each_new_problem():
    a, _ = pair_state()
    b = Problem.stationary(2, 1, 4, certain(1.0))
    factory = make_planner("rollout_fleet")._contexts[BasePolicy.THESIS]
    st_a = factory(a, stage_state(a, np.zeros((2, 4)), np.zeros((2, 4), dtype=bool), 0)).st
    assert st_a.problem is a
    assert factory(a, stage_state(a, np.zeros((2, 4)), np.zeros((2, 4), dtype=bool), 0)).st is st_a
    assert factory(b, stage_state(b, np.zeros((2, 4)), np.zeros((2, 4), dtype=bool), 0)).st.problem is b


def test_the_samples_check_names_the_name_a_user_sets_samples_by():
    """rollout_fleet's samples are set by the iterations budget (the unit says what it counts); a
    planner that takes ``samples`` as an option of its own (rollout_nested) names it so, no unit."""
    assert FleetRolloutPlanner.samples_option == "iterations"

    class OwnOption(FleetRolloutPlanner):
        samples_option = "samples"

    with pytest.raises(PlanningError) as err:
        OwnOption(samples=0)
    assert str(err.value) == "samples: must be >= 1, got 0"
    assert OwnOption(samples=1).samples == 1
    with pytest.raises(PlanningError) as err:
        FleetRolloutPlanner(samples=0.5)
    assert str(err.value) == "iterations: must be >= 1 samples, got 0.5"


def test_the_largest_rounds_and_max_actions_decide_as_the_defaults():
    # rounds at MAX_ROUNDS stop when no flip improves (two carriers: within the default 4); max_actions at
    # MAX_JOINT_ACTIONS enumerates the 4 joint actions as the default 64 does
    from marsupial_deploy_ros.planning.planners.rollout import MAX_ROUNDS
    from marsupial_deploy_ros.planning.stage_view import MAX_JOINT_ACTIONS

    assert MAX_ROUNDS == 20_000
    prob, state = pair_state()
    for largest, usual in (
        ({"max_actions": 2, "rounds": MAX_ROUNDS}, {"max_actions": 2}),
        ({"max_actions": MAX_JOINT_ACTIONS}, {}),
    ):
        a = FleetRolloutPlanner(samples=64, seed=0, **largest)
        b = FleetRolloutPlanner(samples=64, seed=0, **usual)
        assert a.decide(prob, state).tolist() == b.decide(prob, state).tolist()
        assert a.last_info["rounds"] == b.last_info["rounds"] >= 1
        assert a.last_info["candidates"] == b.last_info["candidates"]
        assert a.last_info["expected_reward"] == b.last_info["expected_reward"]
