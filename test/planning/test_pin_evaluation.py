"""evaluation pinned at its boundaries: what a planner sees at each stage (values, validity, past
deployments, passengers left, missions that ended), the checks of seeds, counts, observations and
last stages at their limits, the hindsight feasibility checks, and the trial's reward and books."""

from __future__ import annotations

import re

import numpy as np
import pytest
from pin_helpers import NEG, message

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError, brief
from marsupial_deploy_ros.planning.evaluation import (
    MAX_TRIALS,
    TrialResult,
    check_last,
    check_observations,
    check_seed,
    check_trials,
    decide_stage,
    evaluate_one,
    reached,
    run_trial,
    sample_ends,
    sample_trials,
    stage_state,
)
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.priors import Pmf, Poisson
from marsupial_deploy_ros.planning.problem import Problem


class Recorder:
    """Deploys where ``plan`` says, and keeps every state it was shown."""

    name = "recorder"

    def __init__(self, plan=None):
        self.plan = plan
        self.states = []

    def decide(self, problem, state):
        self.states.append(state)
        if self.plan is None:
            return np.zeros(problem.n_carriers, dtype=bool)
        return np.asarray(self.plan[:, state.stage], dtype=bool)


class Fixed:
    """A hindsight planner returning a given deployment set."""

    def __init__(self, dep, label=None):
        self.dep = dep
        self.name = "fixed"
        if label is not None:
            self.label = label

    def solve(self, problem, observations):
        self.seen = observations
        return self.dep


def problem(passengers=(1, 2), stages=4, valid=None, conflicts=None):
    return Problem.stationary(("a", "b"), list(passengers), stages, Poisson(2.0), conflicts, valid=valid)


OBS = np.array([[1.0, 2.0, 3.0, 4.0], [5.0, 6.0, 7.0, 8.0]])


def test_check_seed_at_its_limits():
    assert check_seed(0) == 0 and check_seed(np.int64(3)) == 3 and type(check_seed(np.int64(3))) is int
    for bad in (-1, True, 1.0, "1"):
        with pytest.raises(PlanningError, match=rf"^seed: must be an integer >= 0, got {bad!r}$"):
            check_seed(bad)
    with pytest.raises(PlanningError, match=r"^trial_seed: must be an integer >= 0, got -2$"):
        check_seed(-2, "trial_seed")
    assert message(check_seed, np.int64(-4)) == "seed: must be an integer >= 0, got -4"
    assert message(check_seed, -(10**80)) == f"seed: must be an integer >= 0, got {NEG}"
    assert len(message(check_seed, "7" * 10**5)) < 100


def test_sample_trials_count_and_validity():
    prob = problem()
    assert sample_trials(prob, 0, 1) == []
    assert len(sample_trials(prob, np.int64(2), 1)) == 2
    for bad in (-1, True, 1.5):
        with pytest.raises(PlanningError, match=rf"^trials: must be an integer >= 0, got {bad!r}$"):
            sample_trials(prob, bad, 0)
    with pytest.raises(PlanningError, match=r"^seed: "):
        sample_trials(prob, 1, -1)
    valid = np.ones((2, 4), dtype=bool)
    valid[0, 1] = valid[1, 3] = False
    (x,) = sample_trials(problem(valid=valid), 1, 5)
    assert x.shape == (2, 4)
    assert np.isnan(x).tolist() == (~valid).tolist()


def test_the_trial_limit_is_a_million_trials_inclusive():
    # the documented limit of every run's trial count, checked before anything is sampled
    assert MAX_TRIALS == 1_000_000
    assert check_trials(MAX_TRIALS) == MAX_TRIALS and check_trials(0) == 0
    kept = check_trials(np.int64(7))
    assert kept == 7 and type(kept) is int
    for huge in (MAX_TRIALS + 1, 100_000_000_000, 10**28, 10**400, np.int64(2**62)):
        message = rf"^trials: must be <= 1000000, got {re.escape(brief(huge))}$"
        with pytest.raises(PlanningError, match=message):
            check_trials(huge)
        with pytest.raises(PlanningError, match=message):
            sample_trials(problem(), huge, 0)
        with pytest.raises(PlanningError, match=message):
            sample_ends(problem(), huge, 0)
    with pytest.raises(PlanningError, match=r"^--trials: must be <= 1000000, got 1000001$"):
        check_trials(MAX_TRIALS + 1, "--trials")
    with pytest.raises(PlanningError, match=r"^--trials: must be an integer >= 0, got -1$"):
        check_trials(-1, "--trials")
    assert "..." in brief(10**400)  # a huge count is quoted, never written out whole


def test_sample_ends_checks_its_count():
    prob = problem()
    assert sample_ends(prob, 0, 1) == []
    assert len(sample_ends(prob, np.int64(3), 1)) == 3
    for bad in (-1, True, 1.5, "2"):
        with pytest.raises(PlanningError, match=rf"^trials: must be an integer >= 0, got {bad!r}$"):
            sample_ends(prob, bad, 0)


def test_sample_ends_has_a_stream_of_its_own():
    prob = Problem.stationary(2, 1, 6, Poisson(2.0), hazard=0.3)
    ends = sample_ends(prob, 50, 7)
    rng = np.random.default_rng([7, 0x4A7A])
    want = [[h.sample_last(rng, 6) for h in prob.horizons] for _ in range(50)]
    assert [e.tolist() for e in ends] == want
    assert all(e.dtype == np.int64 and e.shape == (2,) for e in ends)
    assert len({tuple(e) for e in ends}) > 1
    with pytest.raises(PlanningError, match=r"^seed: "):
        sample_ends(prob, 1, -1)
    # the same observations with or without a hazard
    plain = Problem.stationary(2, 1, 6, Poisson(2.0))
    assert all(
        np.array_equal(a, b)
        for a, b in zip(sample_trials(prob, 3, 7), sample_trials(plain, 3, 7), strict=True)
    )


def test_check_last_at_its_limits():
    prob = problem()
    assert check_last(prob, None).tolist() == [3, 3] and check_last(prob, None).dtype == np.int64
    assert check_last(prob, np.array([0, 3])).tolist() == [0, 3]
    assert check_last(prob, np.array([0, 3], dtype=np.int32)).dtype == np.int64
    for bad in ([-1, 3], [0, 4], [0.0, 3.0], [1, 2, 3]):
        with pytest.raises(PlanningError, match=r"^last: must be 2 stage indices in 0\.\.3, got "):
            check_last(prob, np.array(bad))
    with pytest.raises(PlanningError, match=r"^ends: must be 2 "):
        check_last(prob, np.array([9, 9]), "ends")
    huge = message(check_last, prob, np.arange(10**5))  # a huge array is quoted briefly
    assert huge.startswith("last: must be 2 stage indices in 0..3, got array([") and len(huge) < 120


def test_reached_keeps_the_last_stage():
    out = reached(OBS, np.array([1, 3]))
    assert np.isnan(out).tolist() == [[False, False, True, True], [False, False, False, False]]
    assert out[0, 1] == 2.0 and OBS[0, 2] == 3.0  # a copy


def test_check_observations_at_its_limits():
    prob = problem()
    obs = OBS.copy()
    obs[0, 0] = 0.0
    obs[1, 1] = np.nan
    out = check_observations(prob, obs)
    assert out.dtype == np.float64 and np.array_equal(out, obs, equal_nan=True)
    for value, shown in ((-1e-9, "-1e-09"), (np.inf, "inf"), (-np.inf, "-inf")):
        bad = OBS.copy()
        bad[1, 2] = value
        message = rf"^observations\[b\]\[2\]: must be finite and >= 0, got {shown}$"
        with pytest.raises(PlanningError, match=message):
            check_observations(prob, bad)
    with pytest.raises(PlanningError, match=r"^trial: shape must be \(2, 4\), got \(4, 2\)$"):
        check_observations(prob, OBS.T, "trial")
    # shapes that sort before (2, 4) too: fewer stages, fewer carriers, one row, a flat array
    for shape in ((2, 3), (1, 4), (1, 9), (2,), (8,)):
        with pytest.raises(PlanningError) as err:
            check_observations(prob, np.zeros(shape), "trial")
        assert str(err.value) == f"trial: shape must be (2, 4), got {shape}"


def test_stage_state_shows_the_past_and_the_present_only():
    valid = np.ones((2, 4), dtype=bool)
    valid[1, 3] = False
    prob = problem(valid=valid)
    obs = OBS.copy()
    obs[0, 2] = np.nan  # carrier a is not valid at stage 2 after all
    dep = np.array([[True, False, True, True], [False, True, True, True]])
    s = stage_state(prob, obs, dep, 2)
    assert s.stage == 2
    assert np.isnan(s.observed).tolist() == [[False, False, True, True], [False, False, False, True]]
    assert s.observed[1, 2] == 7.0 and s.observed[0, 1] == 2.0
    assert s.valid.tolist() == [[True, True, False, True], [True, True, True, False]]
    assert s.deployed.tolist() == [[True, False, False, False], [False, True, False, False]]
    assert s.remaining.tolist() == [0, 1] and s.remaining.dtype == np.int64
    assert dep[0, 2] and np.isnan(obs[0, 2]) and not prob.valid[1, 3]  # inputs untouched
    assert not np.isnan(stage_state(prob, OBS, dep, 3).observed[0, 3])


def test_decide_stage_makes_any_answer_feasible():
    valid = np.ones((2, 4), dtype=bool)
    valid[1, 0] = False
    prob = problem(passengers=(1, 3), valid=valid)
    state = stage_state(prob, OBS, np.zeros((2, 4), dtype=bool), 0)
    every = Recorder(np.ones((2, 4), dtype=bool))
    assert decide_stage(prob, every, state).tolist() == [True, False]  # b is not valid at stage 0
    state = stage_state(prob, OBS, np.zeros((2, 4), dtype=bool), 1)
    assert decide_stage(prob, Recorder(), state).tolist() == [False, True]  # b: 3 left, 3 stages
    assert decide_stage(prob, Recorder(np.ones((1, 8), dtype=bool).reshape(2, 4)), state).tolist() == [
        True,
        True,
    ]


def test_online_trial_with_missions_that_end():
    """A carrier whose mission ends at stage 1 is still valid there; from stage 2 on it is invalid,
    and the passenger it still carries stays aboard (no reward)."""
    prob = problem(passengers=(2, 1))
    planner = Recorder(np.array([[False, True, False, True], [False, False, True, False]]))
    res = run_trial(prob, planner, OBS, last=np.array([1, 3]))
    seen = planner.states
    assert [s.stage for s in seen] == [0, 1, 2, 3]
    assert seen[1].valid[0].tolist() == [True, True, True, True]
    assert seen[2].valid[0].tolist() == [True, True, False, False]
    assert seen[3].valid[0].tolist() == [True, True, True, False]  # past stages: the schedule
    assert seen[1].observed[0, 1] == 2.0 and np.isnan(seen[2].observed[0, 2])
    # a deploys at its last stage, 1; its stage-3 deployment never comes (its mission ended)
    assert res.deployments.tolist() == [[False, True, False, False], [False, False, True, False]]
    assert res.reward == pytest.approx(2.0 + 7.0)
    assert res.aboard.tolist() == [1, 0] and res.last.tolist() == [1, 3]
    assert np.array_equal(res.observations, OBS) and res.label is None and len(res.decide_seconds) == 4
    # b's mission ends at stage 0 with its passenger aboard: deployed nowhere, not counted
    planner = Recorder(np.zeros((2, 4), dtype=bool))
    res = run_trial(problem(passengers=(1, 1)), planner, OBS, last=np.array([3, 0]))
    assert res.deployments[1].tolist() == [False] * 4 and res.aboard.tolist() == [0, 1]
    assert planner.states[1].valid[1].tolist() == [True, False, False, False]
    assert res.reward == pytest.approx(4.0)


def test_hindsight_trial_checks_the_set_it_is_given():
    conflicts = Conflicts.from_overlaps([[["a", 1], ["b", 1]]], ("a", "b"), 4)
    prob = problem(conflicts=conflicts)
    dep = np.array([[False, True, False, False], [False, True, False, True]])
    planner = Fixed(dep)
    res = run_trial(prob, planner, OBS, last=np.array([3, 3]))
    assert res.reward == pytest.approx(2.0 / 2 + 6.0 / 2 + 8.0)
    assert res.deployments.tolist() == dep.tolist() and res.label is None and len(res.decide_seconds) == 1
    assert res.aboard.tolist() == [0, 0]
    assert run_trial(prob, Fixed(dep, label="fixed(bound)"), OBS).label == "fixed(bound)"
    # the planner sees the stages its missions reached only
    early = Fixed(np.array([[False, True, False, False], [True, True, False, False]]))
    assert run_trial(prob, early, OBS, last=np.array([3, 1])).reward == pytest.approx(2.0 / 2 + 5.0 + 6.0 / 2)
    planner = early
    assert np.isnan(planner.seen[1, 2:]).all() and not np.isnan(planner.seen[1, :2]).any()
    with pytest.raises(PlanningError, match=r"^fixed: deployed at an invalid stage$"):
        run_trial(prob, Fixed(dep), OBS, last=np.array([3, 2]))
    bad = OBS.copy()
    bad[0, 1] = np.nan
    with pytest.raises(PlanningError, match=r"^fixed: deployed at an invalid stage$"):
        run_trial(prob, Fixed(dep), bad)
    over = dep.copy()
    over[0, 0] = True
    with pytest.raises(PlanningError, match=r"^fixed: deployed more passengers than a carrier has$"):
        run_trial(prob, Fixed(over), OBS)
    fewer = dep.copy()
    fewer[1, 3] = False
    assert run_trial(prob, Fixed(fewer), OBS).aboard.tolist() == [0, 1]


def test_evaluate_one_builds_the_named_planner_with_its_seed_and_options():
    prob = Problem.stationary(1, 1, 4, Pmf([0.0, 1.0], [0.5, 0.5]))
    obs = np.array([[1.0, 0.0, 0.0, 1.0]])
    assert evaluate_one(prob, "ssap", obs, seed=0).deployments.tolist() == [[True, False, False, False]]
    a = evaluate_one(prob, "random", np.array([[1.0, 1.0, 1.0, 1.0]]), seed=3)
    b = run_trial(prob, make_planner("random", seed=3), np.array([[1.0, 1.0, 1.0, 1.0]]))
    assert a.deployments.tolist() == b.deployments.tolist()
    res = evaluate_one(prob, "ssap", obs, seed=0, last=np.array([1]))
    assert res.last.tolist() == [1] and res.deployments.tolist() == [[True, False, False, False]]
    with pytest.raises(PlanningError, match=r"^max_support: unknown option for ssap"):
        evaluate_one(prob, "ssap", obs, seed=0, max_support=3)
    with pytest.raises(PlanningError, match=r"^iterations: must be >= 1"):
        evaluate_one(prob, "mcts_ssap", obs, seed=0, iterations=0)
    with pytest.raises(PlanningError, match=r"^time_budget: must be in \(0, 3600.0\] seconds, got 0$"):
        evaluate_one(prob, "oracle", obs, seed=0, time_budget=0)
    assert evaluate_one(prob, "oracle", obs, seed=0, time_budget=1.0).deployments.tolist() == [
        [True, False, False, False]
    ]


def test_trial_result_defaults():
    r = TrialResult(np.zeros((1, 1), dtype=bool), 0.0)
    assert r.decide_seconds == [] and r.observations is None and r.label is None
    assert r.last is None and r.aboard is None
    assert TrialResult(np.zeros((1, 1), dtype=bool), 0.0).decide_seconds is not r.decide_seconds


def test_decide_seconds_are_the_clock_differences(monkeypatch):
    """Each decide (or the one solve) is timed as end - start of the clock (a scripted clock here)."""
    from types import SimpleNamespace

    from marsupial_deploy_ros.planning import evaluation

    prob = problem()
    clock = iter([5.0, 5.5])
    monkeypatch.setattr(evaluation, "time", SimpleNamespace(perf_counter=lambda: next(clock)))
    dep = np.array([[False, True, False, False], [False, True, True, False]])
    assert run_trial(prob, Fixed(dep), OBS).decide_seconds == [0.5]
    clock = iter([1.0, 1.25, 2.0, 2.5, 3.0, 3.125, 4.0, 4.0])
    assert run_trial(prob, Recorder(), OBS).decide_seconds == [0.25, 0.5, 0.125, 0.0]


def test_the_observation_check_raises_no_floating_point_warning():
    prob = problem()
    obs = OBS.copy()
    obs[0, 1] = np.nan
    with np.errstate(all="raise"):
        assert np.array_equal(check_observations(prob, obs), obs, equal_nan=True)


def test_passengers_left_and_aboard_are_the_payload_less_the_deployments():
    # Three passengers, certain values 5, 1, 1, 1: SSAP deploys the 5 at stage 0, then waits; the
    # mission ends with stage 1 (last), so 3 - 1 = 2 stay aboard. The state at stage 1 has 2 left.
    prob = Problem(
        ("a",), np.array([3]), 4, (tuple(Pmf([v], [1.0]) for v in (5, 1, 1, 1)),), Conflicts.none(1, 4)
    )
    obs = np.array([[5.0, 1.0, 1.0, 1.0]])
    dep = np.array([[True, False, False, False]])
    assert stage_state(prob, obs, dep, 1).remaining.tolist() == [2]
    res = run_trial(prob, make_planner("ssap"), obs, last=np.array([1]))
    assert res.deployments.tolist() == [[True, False, False, False]] and res.aboard.tolist() == [2]


def test_a_hindsight_trial_raises_no_numpy_warning():
    prob = Problem.stationary(2, 1, 3, Poisson(4.0))
    obs = np.array([[1.0, 5.0, 2.0], [3.0, 1.0, 4.0]])
    with np.errstate(all="raise"):
        res = run_trial(prob, make_planner("oracle"), obs)
    assert res.deployments.tolist() == [[False, True, False], [False, False, True]]  # each its largest


def test_a_hindsight_solve_is_timed_as_its_end_less_its_start(monkeypatch):
    # 5.0 - 2.0 = 3.0 (5.0 % 2.0 would be 1.0, 5.0 + 2.0 would be 7.0)
    from types import SimpleNamespace

    from marsupial_deploy_ros.planning import evaluation

    clock = iter([2.0, 5.0])
    monkeypatch.setattr(evaluation, "time", SimpleNamespace(perf_counter=lambda: next(clock)))
    dep = np.array([[False, True, False, False], [False, True, True, False]])
    assert run_trial(problem(), Fixed(dep), OBS).decide_seconds == [3.0]
