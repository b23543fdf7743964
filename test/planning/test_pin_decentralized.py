"""dec_rollout pinned by its decisions, intents and bookkeeping on instances with certain values (each
later value has a one-point prior, so the rollouts and the teammates' base-policy marginals are exact):
the deploy/go-on boundary of a conflict, the horizon's end in the intent, the thesis own future, the
teammate model from a message, the decision window, message delivery and the mission's reset rules."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.planning.comms import Comms, Link
from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import stage_state
from marsupial_deploy_ros.planning.horizon import horizon_from_spec
from marsupial_deploy_ros.planning.planner import load_planners, make_planner
from marsupial_deploy_ros.planning.planners import decentralized as dec
from marsupial_deploy_ros.planning.planners.decentralized import DecentralizedPlanner, FleetMessage
from marsupial_deploy_ros.planning.priors import pmf
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.stage_view import StageView

COIN9 = pmf([0, 9], [0.5, 0.5])


def certain(*values):
    return tuple(pmf([v], [1.0]) for v in values)


# -- the base-policy marginals of a teammate not heard from ----------------------------------------------


def test_base_policy_marginals_with_certain_values():
    # c0 (1 passenger; 3, 5, 4, 1): SSAP takes the 5 at stage 1. c1 (2 passengers, stage 2 invalid;
    # 2, 6, -, 5): 2 is below the 5 it would give up, then 2 passengers for 2 valid stages: forced.
    valid = np.array([[1, 1, 1, 1], [1, 1, 0, 1]], dtype=bool)
    prob = Problem(
        ("a", "b"),
        np.array([1, 2]),
        4,
        (certain(3, 5, 4, 1), certain(2, 6, 7, 5)),
        Conflicts.none(2, 4),
        valid,
    )
    assert dec.base_policy_marginals(prob, 16, 0).tolist() == [[0, 1, 0, 0], [0, 1, 0, 1]]


def test_base_policy_marginals_of_a_coin():
    # One passenger over three {0, 1} coin stages: deploy a 1 at stage 0 (1/2), else a 1 at stage 1
    # (1/4), else forced at stage 2 (1/4).
    prob = Problem.stationary(1, 1, 3, pmf([0, 1], [0.5, 0.5]))
    got = dec.base_policy_marginals(prob, 2048, 0)[0]
    assert got == pytest.approx([0.5, 0.25, 0.25], abs=0.04)
    assert got.sum() == pytest.approx(1.0)


def test_base_policy_marginals_read_the_row_of_the_passengers_left():
    # Two passengers over certain 5, 6, 1: at stage 0, 5 + 6 (deploy, then the 6) beats 6 + 1, so SSAP
    # deploys; one passenger would wait for the 6. Then the 6 with one passenger left: [1, 1, 0].
    prob = Problem(("a",), np.array([2]), 3, (certain(5, 6, 1),), Conflicts.none(1, 3))
    assert dec.base_policy_marginals(prob, 8, 0).tolist() == [[1, 1, 0]]


# -- one carrier's decision: the conflict boundary, the horizon in its intent ----------------------------


def clash_problem(overlaps=((0, 0), (1, 0))) -> Problem:
    """c0: a stage-0 value 0 or 9 (prior), then certain 4, 6, 1; c1: certain 10, 8, 1, 1 (its SSAP
    deploys the 10 at stage 0: marginal 1). One passenger each; ``overlaps`` is one overlap.

    c0's base policy under its prior: deploy a 9 at stage 0 (9 > 6), else wait past the 4 for the 6:
    marginals about [1/2, 0, 1/2, 0]. Its rollouts after stage 0 wait past the 4 for the 6 (stage 2).
    """
    conflicts = Conflicts.from_overlaps([[list(p) for p in overlaps]], 2, 4)
    return Problem(
        ("a", "b"), np.array([1, 1]), 4, ((COIN9, *certain(4, 6, 1)), certain(10, 8, 1, 1)), conflicts
    )


def carrier_decision(prob, x, **options):
    obs = np.full((2, 4), np.nan)
    obs[:, 0] = [x, 10.0]
    state = stage_state(prob, obs, np.zeros((2, 4), dtype=bool), 0)
    planner = make_planner("dec_rollout", seed=0, iterations=4, **options)
    planner.reset(prob)
    deploy, intent = planner.decide_carrier(prob, StageView.of(prob, state), state, 0)
    return deploy, intent, planner._prior[0]


@pytest.mark.parametrize("horizon", [0, 1, 2])
@pytest.mark.parametrize(("x", "deploy"), [(21.9, False), (22.1, True), (6.0, False)])
def test_a_clash_with_a_teammate_that_deploys_now(x, deploy, horizon):
    # c1 deploys its 10 at stage 0 (its marginal is 1): c0 now is worth x / 2 + 10 / 2, going on
    # 6 + 10 = 16 (the 6 at stage 2 conflicts with nothing; with horizon 1 it is the SSAP value of
    # the stages after the window, 2 and 3): c0 deploys iff x > 22.
    got, intent, prior = carrier_decision(clash_problem(), x, horizon=horizon)
    assert got is deploy
    assert prior.tolist() == pytest.approx([0.5, 0, 0.5, 0], abs=0.04)
    if horizon == 0:
        assert intent.tolist() == ([0, 0, 0, 0] if deploy else [0, 0, 1, 0])


@pytest.mark.parametrize(("x", "deploy"), [(21.9, False), (22.1, True)])
def test_an_invalid_own_stage_is_passed_over_in_the_rollouts(x, deploy):
    # clash_problem with c0's stage 1 invalid: going on still takes the 6 at stage 2 (16 with c1's 10).
    base = clash_problem()
    valid = np.ones((2, 4), dtype=bool)
    valid[0, 1] = False
    prob = Problem(base.carriers, base.passengers, 4, base.priors, base.conflicts, valid)
    got, intent, _ = carrier_decision(prob, x, horizon=0)
    assert got is deploy
    assert intent.tolist() == ([0, 0, 0, 0] if deploy else [0, 0, 1, 0])


@pytest.mark.parametrize(("x", "deploy"), [(21.9, False), (22.1, True)])
def test_the_rollouts_start_after_the_past_deployments(x, deploy):
    # c0 (2 passengers) deployed its 9 at stage 0 and decides stage 1 (x; then certain 6, 1); c1's
    # SSAP deploys its certain 10 at stage 1 (marginal 1), where the two clash. Now: 9 + x / 2 + 5;
    # going on: 9 + 6 + 10 = 25: deploy iff x > 22. The past deployment is never played again.
    conflicts = Conflicts.from_overlaps([[[0, 1], [1, 1]]], 2, 4)
    prob = Problem(
        ("a", "b"), np.array([2, 1]), 4, ((COIN9, *certain(4, 6, 1)), certain(1, 10, 1, 1)), conflicts
    )
    obs = np.array([[9.0, x, np.nan, np.nan], [1.0, 10.0, np.nan, np.nan]])
    dep = np.zeros((2, 4), dtype=bool)
    dep[0, 0] = True
    state = stage_state(prob, obs, dep, 1)
    planner = make_planner("dec_rollout", seed=0, iterations=4, horizon=0)
    planner.reset(prob)
    got, intent = planner.decide_carrier(prob, StageView.of(prob, state), state, 0)
    assert got is deploy
    assert intent.tolist() == ([0, 0, 0, 0] if deploy else [0, 0, 1, 0])


@pytest.mark.parametrize("horizon", [0, 1])
@pytest.mark.parametrize(("x", "deploy"), [(13.9, False), (14.1, True)])
def test_the_passengers_left_at_the_horizon_are_valued_by_the_later_stages(x, deploy, horizon):
    # c0 carries 2 (then certain 8, 2, 1), c1 deploys its 10 at stage 0 into c0's stage-0 point.
    # Going on: the 8 at stage 1, then the 2 (horizon 0) or, with horizon 1, the SSAP value of one
    # passenger over stages 2 and 3 (2): 8 + 2 + 10 = 20. Now: x / 2 + 10 / 2 + 8. Deploy iff x > 14.
    conflicts = Conflicts.from_overlaps([[[0, 0], [1, 0]]], 2, 4)
    prob = Problem(
        ("a", "b"), np.array([2, 1]), 4, ((COIN9, *certain(8, 2, 1)), certain(10, 8, 1, 1)), conflicts
    )
    got, _, _ = carrier_decision(prob, x, horizon=horizon)
    assert got is deploy


@pytest.mark.parametrize(
    ("horizon", "simulated"),
    [(0, 4), (1, 2), (2, 3), (3, 4), (20, 4)],  # stages j + 1 .. j + horizon are simulated
)
def test_the_intent_beyond_the_horizon_is_the_prior_marginal(horizon, simulated):
    # Going on (x = 6): the rollouts deploy at stage 2 (intent 1) when it is simulated; beyond the
    # horizon the intent is the base policy's marginal under the prior (about 1/2 at stage 2).
    deploy, intent, prior = carrier_decision(clash_problem(), 6.0, horizon=horizon)
    assert deploy is False
    want = np.zeros(4)
    want[simulated:] = prior[simulated:]
    want[1:simulated] = [0, 1, 0][: simulated - 1]
    assert intent.tolist() == pytest.approx(want.tolist())
    assert 0.4 < prior[2] < 0.6


@pytest.mark.parametrize(
    ("future", "deploy", "intent"), [("ssap", True, [0, 0, 0, 0]), ("thesis", False, [0, 0, 1, 0])]
)
def test_the_thesis_own_future_counts_a_teammates_earlier_deployment(future, deploy, intent):
    # c1's stage-0 point (deployed: marginal 1) overlaps c0's stage 1, where c0 would see a certain 6
    # (row 0 or 9, 6, 4, 1). c0 sees 1 now: now 1 + 10 = 11. Going on, the SSAP own future takes the
    # 6 into the conflict (6 / 2 + 10 / 2 = 8: c0 deploys now); the thesis one tests 6 / 2 < 4 and
    # takes the 4 at stage 2 (4 + 10 = 14: c0 goes on).
    conflicts = Conflicts.from_overlaps([[[1, 0], [0, 1]]], 2, 4)
    prob = Problem(
        ("a", "b"), np.array([1, 1]), 4, ((COIN9, *certain(6, 4, 1)), certain(10, 8, 1, 1)), conflicts
    )
    got, got_intent, _ = carrier_decision(prob, 1.0, horizon=0, future=future)
    assert got is deploy
    assert got_intent.tolist() == intent


@pytest.mark.parametrize(
    ("future", "x", "deploy"),
    [("ssap", 13.9, False), ("ssap", 14.1, True), ("thesis", 5.9, False), ("thesis", 6.1, True)],
)
def test_the_thesis_own_future_counts_the_carriers_own_earlier_deployment(future, x, deploy):
    # c0 alone carries 2 (then certain 1, 6, 4); its own stage-0 and stage-2 points overlap. Going on:
    # forced at stages 2 and 3 after passing the 1, 6 + 4 = 10. Deploying x now, the SSAP own future
    # takes the 6 into its own conflict ((x + 6) / 2: deploy iff x > 14); the thesis one tests
    # 6 / 2 < 4 and takes the 4 (x + 4: deploy iff x > 6).
    conflicts = Conflicts.from_overlaps([[[0, 0], [0, 2]]], 2, 4)
    prob = Problem(
        ("a", "b"), np.array([2, 1]), 4, ((COIN9, *certain(1, 6, 4)), certain(10, 8, 1, 1)), conflicts
    )
    got, _, _ = carrier_decision(prob, x, horizon=0, future=future)
    assert got is deploy


def test_no_passenger_left_intends_the_prior_beyond_the_horizon():
    prob = clash_problem()
    obs = np.full((2, 4), np.nan)
    obs[:, :2] = [[9.0, 4.0], [10.0, 8.0]]
    dep = np.zeros((2, 4), dtype=bool)
    dep[0, 0] = True
    state = stage_state(prob, obs, dep, 1)
    planner = make_planner("dec_rollout", seed=0, iterations=4, horizon=1)
    planner.reset(prob)
    deploy, intent = planner.decide_carrier(prob, StageView.of(prob, state), state, 0)
    assert deploy is False
    assert intent[:3].tolist() == [0, 0, 0] and intent[3] == planner._prior[0, 3]  # hi = 1 + 1 + 1


# -- the teammate model and the decision window ---------------------------------------------------------


@pytest.mark.parametrize(
    ("message", "hi", "row"),
    [
        (None, 4, [True, False, False, False]),  # not heard: its prior marginals (1, 0, 0, 0)
        (FleetMessage(1, 0, 1, (), np.array([0, 1.0, 1.0, 0])), 4, [False, True, False, False]),  # one left
        (FleetMessage(1, 0, 2, (), np.array([0, 1.0, 1.0, 0])), 4, [False, True, True, False]),
        (FleetMessage(1, 0, 2, (), np.array([0, 1.0, 1.0, 0])), 2, [False, True, False, False]),  # < hi
        (FleetMessage(1, 1, 1, (0,), np.array([0, 0, 1.0, 1.0])), 2, [True, False, False, False]),
        (FleetMessage(1, 1, 0, (0, 1), np.array([0, 0, 1.0, 1.0])), 4, [True, True, False, False]),
    ],
)
def test_a_teammate_is_sampled_from_what_was_heard(message, hi, row):
    prob = clash_problem()
    planner = make_planner("dec_rollout", seed=0)
    planner.reset(prob)
    if message is not None:
        planner.receive(0, message)
    out = planner._teammate(prob, 0, 1, 5, hi)
    assert out.tolist() == [row] * 5


def test_a_teammate_intent_is_a_per_stage_probability():
    prob = Problem.stationary(2, 8, 8, pmf([1], [1.0]))
    planner = make_planner("dec_rollout", seed=0)
    planner.reset(prob)
    planner.receive(0, FleetMessage(1, 1, 6, (), np.array([0, 0, 0.25, 0.25, 0.75, 0.75, 0, 0])))
    out = planner._teammate(prob, 0, 1, 4000, 8)
    assert out.mean(axis=0) == pytest.approx([0, 0, 0.25, 0.25, 0.75, 0.75, 0, 0], abs=0.03)


def test_the_decision_window_by_hand():
    # Carrier 0 deployed at stage 0 and decides stage 1 with hi = 3. Overlaps: (0,1)-(1,1),
    # (0,2)-(1,3), (0,0)-(0,2), (1,0)-(0,1). Own points: stages 0 (past), 1, 2; teammate points
    # conflicting with them before stage 3: (1,0) and (1,1) ((1,3) is past the window).
    overlaps = [[[0, 1], [1, 1]], [[0, 2], [1, 3]], [[0, 0], [0, 2]], [[1, 0], [0, 1]]]
    adj = np.asarray(Conflicts.from_overlaps(overlaps, 2, 4).adjacency, dtype=bool)
    win = dec._window(adj, 4, 0, np.array([0]), 1, 3)
    assert win.own_stage.tolist() == [0, 1, 2]
    assert win.q_carrier.tolist() == [1, 1] and win.q_stage.tolist() == [0, 1]
    # order: own 0, 1, 2, then (1,0), (1,1)
    pairs = {(0, 2), (1, 3), (1, 4)}
    want = [[float((a, b) in pairs or (b, a) in pairs) for b in range(5)] for a in range(5)]
    assert win.adj.tolist() == want
    assert win.before.tolist() == [[0, 1, 0], [0, 0, 0]]  # (1,0) is before (0,1); (1,1) is not
    assert win.own_adj.tolist() == [[0, 0, 1], [0, 0, 0], [0, 0, 0]]  # stage 0 before stage 2
    assert dec._window(adj, 4, 1, np.array([], dtype=int), 2, 4).own_adj is None


def test_the_decision_window_of_a_later_carrier_excludes_its_own_points():
    # Three carriers, N = 3. Carrier 1 decides stage 0 (nothing deployed, hi = 3): its own points
    # (1, 0) and (1, 2) overlap each other (an own conflict, not a teammate), (1, 1) overlaps (0, 1)
    # and (2, 2) overlaps (1, 2). Carrier 0 with the same overlaps sees only (1, 1).
    overlaps = [[[1, 0], [1, 2]], [[1, 1], [0, 1]], [[2, 2], [1, 2]]]
    adj = np.asarray(Conflicts.from_overlaps(overlaps, 3, 3).adjacency, dtype=bool)
    win = dec._window(adj, 3, 1, np.array([], dtype=int), 0, 3)
    assert win.own_stage.tolist() == [0, 1, 2]
    assert list(zip(win.q_carrier.tolist(), win.q_stage.tolist(), strict=True)) == [(0, 1), (2, 2)]
    assert win.own_adj.tolist() == [[0, 0, 1], [0, 0, 0], [0, 0, 0]]
    first = dec._window(adj, 3, 0, np.array([], dtype=int), 0, 3)
    assert list(zip(first.q_carrier.tolist(), first.q_stage.tolist(), strict=True)) == [(1, 1)]
    assert first.own_adj is None


# -- messages, delivery, the mission's reset rules ------------------------------------------------------


def test_an_older_or_same_stage_message_does_not_replace_the_held_one():
    prob = clash_problem()
    planner = make_planner("dec_rollout", seed=0)
    planner.reset(prob)
    first = FleetMessage(1, 2, 1, (), np.zeros(4))
    planner.receive(0, first)
    planner.receive(0, FleetMessage(1, 2, 0, (1,), np.zeros(4)))
    planner.receive(0, FleetMessage(1, 1, 0, (0,), np.zeros(4)))
    assert planner.heard(0) == {1: first}
    newer = FleetMessage(1, 3, 0, (3,), np.zeros(4))
    planner.receive(0, newer)
    assert planner.heard(0) == {1: newer} and planner.heard(1) == {}


def test_the_messages_tell_the_last_stage_decided():
    prob = Problem.stationary(2, 2, 4, pmf([1], [1.0]))
    planner = make_planner("dec_rollout", seed=0)
    planner.reset(prob)
    dep = np.array([[1, 0, 1, 0], [0, 1, 0, 0]], dtype=bool)
    state = stage_state(prob, np.ones((2, 4)), dep, 3)
    msgs = planner.messages(state)
    assert [(m.carrier, m.stage, m.remaining, m.deployed) for m in msgs] == [
        (0, 2, 0, (0, 2)),
        (1, 2, 1, (1,)),
    ]


def run_stages(planner, problems, obs, stages):
    dep = np.zeros(obs.shape, dtype=bool)
    for j in range(stages):
        prob = problems(j)
        dep[:, j] = planner.decide(prob, stage_state(prob, obs, dep, j))
    return dep


def delayed_problem(**changes) -> Problem:
    base = {
        "carriers": ("a", "b"),
        "passengers": np.array([2, 2]),
        "stages": 6,
        "priors": (certain(1, 2, 3, 4, 5, 6), certain(6, 5, 4, 3, 2, 1)),
        "conflicts": Conflicts.from_overlaps([[[0, 3], [1, 3]]], 2, 6),
    }
    base.update(changes)
    return Problem(**base)


@pytest.mark.parametrize("delay", [0, 1, 2])
def test_messages_arrive_after_their_delay(delay):
    prob = delayed_problem()
    obs = np.array([[1, 2, 3, 4, 5, 6], [6, 5, 4, 3, 2, 1]], dtype=float)
    planner = DecentralizedPlanner(samples=4, comms=Comms(Link(0.0, delay)))
    run_stages(planner, lambda j: prob, obs, 4)
    # stage-s messages arrive at s + 1 + delay; after deciding stage 3 the last one used is of 2 - delay
    assert [m.stage for m in planner.heard(0).values()] == [2 - delay]
    assert [m.stage for m in planner.heard(1).values()] == [2 - delay]


@pytest.mark.parametrize(
    ("change", "kept"),
    [
        ({}, True),
        ({"passengers": np.array([2, 3])}, False),
        ({"priors": (certain(1, 2, 3, 4, 5, 6), certain(6, 5, 4, 3, 2, 1))}, False),  # equal, not the same
        ({"valid": np.array([[1, 1, 1, 1, 1, 0], [1] * 6], dtype=bool)}, False),
        ({"horizons": horizon_from_spec(0.1)}, False),
        ({"carriers": ("a", "c")}, False),
        ({"conflicts": Conflicts.none(2, 6)}, True),
    ],
)
def test_a_rebuilt_problem_continues_the_mission_only_if_only_its_conflicts_differ(change, kept):
    # With a delay of 2 the inbox after stage 3 holds stage-0 messages, which a reset at stage 3 drops
    # (the stage-2 messages it then sends arrive at stage 5).
    prob = delayed_problem()
    other = delayed_problem(priors=prob.priors, **{k: v for k, v in change.items() if k != "priors"})
    if "priors" in change:
        other = delayed_problem(priors=change["priors"])
    obs = np.array([[1, 2, 3, 4, 5, 6], [6, 5, 4, 3, 2, 1]], dtype=float)
    planner = DecentralizedPlanner(samples=4, comms=Comms(Link(0.0, 2)))
    run_stages(planner, lambda j: prob if j < 3 else other, obs, 4)
    assert bool(planner.heard(0)) is kept


def test_an_earlier_stage_decided_again_restarts_the_mission():
    prob = delayed_problem()
    obs = np.array([[1, 2, 3, 4, 5, 6], [6, 5, 4, 3, 2, 1]], dtype=float)
    planner = DecentralizedPlanner(samples=4, comms=Comms(Link(0.0, 2)))
    dep = run_stages(planner, lambda j: prob, obs, 4)
    planner.decide(prob, stage_state(prob, obs, dep, 3))  # stage 3 again: a new mission from there
    assert not planner.heard(0)


def test_a_skipped_stage_restarts_the_mission():
    prob = delayed_problem()
    obs = np.array([[1, 2, 3, 4, 5, 6], [6, 5, 4, 3, 2, 1]], dtype=float)
    planner = DecentralizedPlanner(samples=4, comms=Comms(Link(0.0, 2)))
    dep = run_stages(planner, lambda j: prob, obs, 3)
    planner.decide(prob, stage_state(prob, obs, dep, 3))
    assert planner.heard(0)
    again = DecentralizedPlanner(samples=4, comms=Comms(Link(0.0, 2)))
    run_stages(again, lambda j: prob, obs, 2)
    again.decide(prob, stage_state(prob, obs, dep, 3))  # stage 2 was never decided: a new mission
    assert not again.heard(0)


def test_a_fresh_planner_can_start_mid_mission():
    # e.g. a coordinator restarted from its journal: the first decision is at a later stage
    prob = clash_problem()
    obs = np.array([[0.0, 4.0, 6.0, np.nan], [10.0, 8.0, 1.0, np.nan]])
    dep = np.zeros((2, 4), dtype=bool)
    dep[1, 0] = True
    planner = make_planner("dec_rollout", seed=0, iterations=4)
    action = planner.decide(prob, stage_state(prob, obs, dep, 2))
    assert action.tolist() == [True, False]  # c0 takes its 6 (its threshold is 1); c1 has deployed
    assert planner.last_info["heard"] == [1, 1]  # the stage-1 messages, told from the state
    assert planner.heard(0)[1].deployed == (0,) and planner.heard(0)[1].remaining == 0


def test_option_limits():
    assert DecentralizedPlanner(samples=1, horizon=0).horizon == 0
    for options, message in (
        ({"samples": 0}, "iterations: must be >= 1 samples, got 0"),
        ({"samples": True}, "iterations: must be >= 1 samples, got True"),
        ({"horizon": -1}, "horizon: must be >= 0 stages, got -1"),
        ({"horizon": True}, "horizon: must be >= 0 stages, got True"),
    ):
        with pytest.raises(PlanningError) as err:
            DecentralizedPlanner(**options)
        assert str(err.value) == message
    planner = make_planner("dec_rollout")
    assert (planner.samples, planner.horizon, planner.future, planner.comms) == (
        256,
        20,
        dec.OwnFuture.SSAP,
        None,
    )


class _TickingClock:
    """Wall and thread clocks that advance by 1 and 2 at every read: each carrier's decision spans
    exactly one tick of each."""

    def __init__(self):
        self.wall, self.cpu = 0.0, 0.0

    def perf_counter(self):
        self.wall += 1.0
        return self.wall

    def thread_time(self):
        self.cpu += 2.0
        return self.cpu


def test_each_carrier_decision_is_timed_on_its_own(monkeypatch):
    monkeypatch.setattr(dec, "time", _TickingClock())
    prob = clash_problem()
    obs = np.full((2, 4), np.nan)
    obs[:, 0] = [6.0, 10.0]
    planner = make_planner("dec_rollout", seed=0, iterations=4)
    planner.decide(prob, stage_state(prob, obs, np.zeros((2, 4), dtype=bool), 0))
    assert planner.last_info["carrier_seconds"].tolist() == [1.0, 1.0]
    assert planner.last_info["carrier_cpu_seconds"].tolist() == [2.0, 2.0]


def test_the_prior_marginals_are_frequencies_over_the_prior_draws():
    prob = Problem.stationary(1, 1, 3, pmf([0, 1], [0.5, 0.5]))
    planner = make_planner("dec_rollout", seed=3)
    planner.reset(prob)
    counts = planner._prior * dec.PRIOR_SAMPLES
    assert dec.PRIOR_SAMPLES == 2048 and np.allclose(counts, np.round(counts)) and counts.sum() == 2048
    assert planner._prior.tolist() == dec.base_policy_marginals(prob, 2048, 3).tolist()


def test_the_default_seed_is_zero():
    assert make_planner("dec_rollout").seed == 0 == DecentralizedPlanner().seed


@pytest.mark.parametrize(("x", "deploy"), [(21.9, False), (22.1, True)])
def test_each_teammate_is_sampled_at_its_own_points(x, deploy):
    # clash_problem plus c2 (certain 1, 8, 1, 1: its SSAP deploys the 8 at stage 1), whose stage-1
    # point overlaps c0's stage 1. Now: x / 2 + 10 / 2 + 8; going on (the 6 at stage 2): 6 + 10 + 8.
    # c0 deploys iff x > 22; c1's deployment at stage 0 must not be read from c2's row (0 there).
    conflicts = Conflicts.from_overlaps([[[0, 0], [1, 0]], [[2, 1], [0, 1]]], 3, 4)
    priors = ((COIN9, *certain(4, 6, 1)), certain(10, 8, 1, 1), certain(1, 8, 1, 1))
    prob = Problem(("a", "b", "c"), np.array([1, 1, 1]), 4, priors, conflicts)
    obs = np.full((3, 4), np.nan)
    obs[:, 0] = [x, 10.0, 1.0]
    state = stage_state(prob, obs, np.zeros((3, 4), dtype=bool), 0)
    planner = make_planner("dec_rollout", seed=0, iterations=4, horizon=0)
    planner.reset(prob)
    got, _ = planner.decide_carrier(prob, StageView.of(prob, state), state, 0)
    assert got is deploy


def test_the_options_are_the_user_fields_only():
    # The bookkeeping fields (the stage the mission expects next, the streams, the problem, last_info)
    # are neither constructor arguments, registry options nor part of the repr.
    assert set(load_planners()["dec_rollout"].options) == {"comms", "horizon", "future"}
    for name in ("last_info", "_rngs", "_problem", "_next_stage"):
        with pytest.raises(TypeError, match=name):
            DecentralizedPlanner(**{name: None})
    with pytest.raises(PlanningError, match="_next_stage: unknown option for dec_rollout"):
        make_planner("dec_rollout", _next_stage=3)
    assert repr(DecentralizedPlanner()) == (
        "DecentralizedPlanner(samples=256, comms=None, horizon=20, future=<OwnFuture.SSAP: 'ssap'>, "
        "seed=0, name='dec_rollout', last_info={})"
    )


def test_a_teammate_with_no_passenger_left_costs_no_draw():
    # Heard with 0 passengers left it deploys nowhere after its message, and carrier 0's random stream
    # is left as it was, so its later draws are those it would make without that teammate.
    prob = clash_problem()
    planner = make_planner("dec_rollout", seed=0)
    planner.reset(prob)
    planner.receive(0, FleetMessage(1, 0, 0, (0,), np.array([0, 1.0, 1.0, 1.0])))
    before = planner._rngs[0].bit_generator.state
    out = planner._teammate(prob, 0, 1, 5, 4)
    assert out.tolist() == [[True, False, False, False]] * 5
    assert planner._rngs[0].bit_generator.state == before
    planner.receive(0, FleetMessage(1, 1, 1, (0,), np.array([0, 0, 1.0, 1.0])))  # one left: drawn
    planner._teammate(prob, 0, 1, 5, 4)
    assert planner._rngs[0].bit_generator.state != before


def test_messages_are_delivered_at_their_stage_beyond_256():
    # Stages compared by value: beyond 256 equal ints are distinct objects. A fresh planner deciding
    # stage 257 hears the stage-256 messages it tells from the state (no delay: due at 257).
    prob = Problem.stationary(2, 1, 259, pmf([1], [1.0]))
    obs = np.ones((2, 259))
    planner = make_planner("dec_rollout", seed=0, iterations=4)
    planner.decide(prob, stage_state(prob, obs, np.zeros((2, 259), dtype=bool), 257))
    assert planner.last_info["heard"] == [1, 1]
    assert planner.heard(0)[1].stage == 256 and planner.heard(1)[0].stage == 256


def test_a_comms_that_is_no_model_is_one_brief_line():
    with pytest.raises(PlanningError) as err:
        DecentralizedPlanner(samples=4, comms="x" * 10**5)
    text = str(err.value)
    assert text.startswith("comms: must be a communication model, got 'xxx") and len(text) < 110
    with pytest.raises(PlanningError, match=r"^comms: must be a communication model, got 3$"):
        DecentralizedPlanner(samples=4, comms=np.int64(3))
