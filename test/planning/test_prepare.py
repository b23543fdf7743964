"""Preparing between decision points (``evaluation.prepare_stage``): the next stage's refitted
posteriors and their tables are built off the decision's path, and a mission's commands are the
same with and without it, for every planner that plans with the posterior; the prepared decision
refits nothing; a problem that does not refit prepares nothing."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import marsupial_deploy_ros.planning.learning as learning
from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.evaluation import (
    before_start,
    decide_stage,
    prepare_stage,
    preparing_stage,
    run_trial,
    stage_state,
)
from marsupial_deploy_ros.planning.learning import poisson_gamma, uncertain_from_spec
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.priors import Poisson
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.stage_view import StageView

C, N = 3, 4
CMP_SPEC = {"family": "cmp_refit", "lam": 3.0, "nu": 0.9, "weight": 4.0}


def _problem(rows: tuple) -> Problem:
    valid = np.ones((C, N), dtype=bool)
    valid[1, 2] = False
    conflicts = Conflicts.from_overlaps([[(0, 1), (1, 1)], [(0, 3), (2, 3)]], C, N)
    return Problem(("a", "b", "c"), (2, 1, 2), N, rows, conflicts, valid)


def _refitting() -> Problem:
    return _problem(((uncertain_from_spec(CMP_SPEC),) * N,) * C)


def _missions(count: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        x = rng.poisson(rng.uniform(1.0, 6.0), (C, N)).astype(float)
        x[0, 1] = 40.0 if len(out) == 1 else x[0, 1]  # a value no preparation covers: refit then
        x[rng.random((C, N)) < 0.1] = np.nan
        out.append(x)
    return out


@pytest.mark.parametrize("algorithm", ["ssap", "ssap_conflict", "rollout_ssap", "mcts_ssap"])
def test_commands_are_the_same_with_and_without_preparing(algorithm, monkeypatch):
    monkeypatch.setattr(learning, "PREPARED_VALUES", 8)  # the likeliest values; the others on demand
    its = 60 if algorithm.startswith("mcts") else None
    got = {}
    for prepare in (False, True):
        learning.forget_posteriors()  # neither run reuses the other's refits
        problem = _refitting()
        got[prepare] = [
            run_trial(problem, make_planner(algorithm, seed=i, iterations=its), obs, prepare=prepare)
            for i, obs in enumerate(_missions(2, 7))
        ]
    for cold, ready in zip(got[False], got[True], strict=True):
        assert np.array_equal(cold.deployments, ready.deployments)
        assert cold.reward == ready.reward
        assert not cold.prepare_seconds and len(ready.prepare_seconds) == N  # before every stage


def test_a_prepared_decision_refits_nothing_and_reads_the_prepared_thresholds(monkeypatch):
    monkeypatch.setattr(learning, "PREPARED_VALUES", 12)
    learning.forget_posteriors()
    problem = _refitting()
    planner = make_planner("ssap")
    obs = _missions(1, 3)[0]
    deployed = np.zeros((C, N), dtype=bool)
    refits = []
    real = learning.refit_cmp_counted
    monkeypatch.setattr(learning, "refit_cmp_counted", lambda *a: refits.append(a) or real(*a))
    assert prepare_stage(problem, planner, before_start(problem)) > 0  # the first decision too
    for j in range(N):
        state = stage_state(problem, obs, deployed, j)
        refits.clear()
        deployed[:, j] = decide_stage(problem, planner, state)
        assert refits == []  # every value of this mission lies in the prepared window
        if j > 0:
            want = learning.planning_priors(problem, state)  # the posteriors from scratch
            got = problem.tables.posteriors.priors(state)
            assert [p.state for p in got] == [p.state for p in want]
            assert [p.fit.lam for p in got] == [p.fit.lam for p in want]  # the very same refit
        if j + 1 < N:
            assert prepare_stage(problem, planner, state) > 0


def test_problems_that_do_not_refit_prepare_nothing():
    obs = _missions(1, 1)[0]
    for problem, algorithm in (
        (_problem(((Poisson(3.0),) * N,) * C), "ssap"),  # no learning
        (_problem(((poisson_gamma(3.0, 1.0),) * N,) * C), "ssap"),  # its warmed-up tables serve
        (_refitting(), "oracle"),  # a hindsight planner
    ):
        state = stage_state(problem, obs, np.zeros((C, N), dtype=bool), 0)
        assert prepare_stage(problem, make_planner(algorithm), state) == 0


def test_prepared_seconds_are_end_less_start(monkeypatch):
    import itertools
    from types import SimpleNamespace

    import marsupial_deploy_ros.planning.evaluation as evaluation

    clock = (10.0**k for k in itertools.count())  # every reading 10x the last: end % start would be 0
    monkeypatch.setattr(evaluation, "time", SimpleNamespace(perf_counter=lambda: next(clock)))
    res = run_trial(_refitting(), make_planner("ssap"), _missions(1, 3)[0], prepare=True)
    assert len(res.prepare_seconds) == N and all(s >= 9.0 for s in res.prepare_seconds)


def test_the_first_decision_reads_the_prepared_thresholds_of_the_priors(monkeypatch):
    """Before the first stage the posteriors are the priors: each carrier's first value selects its
    prepared posterior and table, and the decision is the unprepared one."""
    monkeypatch.setattr(learning, "PREPARED_VALUES", 12)
    obs = _missions(1, 4)[0]
    got = {}
    for prepare in (False, True):
        learning.forget_posteriors()
        problem = _refitting()
        start = before_start(problem)
        assert start.stage == -1 and np.isnan(start.observed).all() and not start.deployed.any()
        assert np.array_equal(start.valid, problem.valid) and start.remaining.tolist() == [2, 1, 2]
        assert start.observed.shape == start.deployed.shape == (C, N)
        if prepare:
            assert prepare_stage(problem, make_planner("ssap"), start) > 0
        state = stage_state(problem, obs, np.zeros((C, N), dtype=bool), 0)
        view = StageView.of(problem, state)
        ready = problem.tables.prepared_entries(state, view.n, view.passengers)
        assert (ready is not None) == prepare
        got[prepare] = (view.threshold_now(), decide_stage(problem, make_planner("ssap"), state))
        want = learning.planning_priors(problem, state)
        assert [p.state for p in problem.tables.posteriors.priors(state)] == [p.state for p in want]
    np.testing.assert_allclose(got[True][0], got[False][0], rtol=1e-12)  # the batched recurrence's rounding
    np.testing.assert_array_equal(got[True][1], got[False][1])


def test_a_preparation_stopped_between_steps_leaves_the_decision_as_it_was(monkeypatch):
    """Stepping ``preparing_stage`` and stopping before its end keeps nothing prepared (the next
    decision refits as without preparing, and decides the same); run to its end it prepares."""
    monkeypatch.setattr(learning, "PREPARED_VALUES", 6)
    learning.forget_posteriors()
    problem = _refitting()
    obs = _missions(1, 3)[0]
    deployed = np.zeros((C, N), dtype=bool)
    state = stage_state(problem, obs, deployed, 0)
    deployed[:, 0] = decide_stage(problem, make_planner("ssap"), state)
    steps = preparing_stage(problem, make_planner("ssap"), state)
    for _ in range(5):
        next(steps)
    steps.close()
    nxt = stage_state(problem, obs, deployed, 1)
    view = StageView.of(problem, nxt)
    assert problem.tables.prepared_entries(nxt, view.n, view.passengers) is None
    refits = []
    real = learning.refit_cmp_counted
    monkeypatch.setattr(learning, "refit_cmp_counted", lambda *a: refits.append(a) or real(*a))
    decided = decide_stage(problem, make_planner("ssap"), nxt)
    assert len(refits) == int((~np.isnan(obs[:, 1])).sum())  # each carrier with a value refits
    learning.forget_posteriors()
    fresh = _refitting()
    want = run_trial(fresh, make_planner("ssap"), obs)
    np.testing.assert_array_equal(decided, want.deployments[:, 1])
    assert sum(1 for _ in preparing_stage(problem, make_planner("ssap"), nxt)) == C * 6 + 1  # a step
    # per carrier and prepared value, then the tables
    nxt2 = stage_state(problem, obs, np.zeros((C, N), dtype=bool), 2)
    view = StageView.of(problem, nxt2)
    assert problem.tables.prepared_entries(nxt2, view.n, view.passengers) is not None


def test_before_the_first_stage_only_chained_posteriors_prepare():
    """Stage -1 holds the priors when the posteriors chain (every learner refits, from its own values
    or the team's); a Poisson-Gamma problem and a stage before -1 have nothing to prepare there."""
    learning.forget_posteriors()
    mixed = _problem(((Poisson(2.0),) * N, *((uncertain_from_spec(CMP_SPEC),) * N,) * (C - 1)))
    start = before_start(mixed)
    priors = mixed.tables.posteriors.priors(start)
    assert priors[0] is None and priors[1] is mixed.priors[1][0] and priors[2] is mixed.priors[2][0]
    ready = mixed.tables.posteriors.prepare(start)
    assert sorted(ready) == [1, 2] and all(len(v) > 0 for v in ready.values())
    before = dataclasses.replace(before_start(mixed), stage=-2)
    assert mixed.tables.posteriors.prepare(before) == {}
    problem = _problem(((poisson_gamma(3.0, 1.0),) * N,) * C)
    assert problem.tables.posteriors.prepare(before_start(problem)) == {}
    assert prepare_stage(problem, make_planner("ssap"), before_start(problem)) == 0
    team = Problem(
        ("a", "b", "c"),
        (2, 1, 2),
        N,
        ((uncertain_from_spec(CMP_SPEC),) * N,) * C,
        Conflicts.none(C, N),
        learning="team",
    )
    assert list(team.tables.posteriors.prepare(before_start(team))) == [("team", 0)]  # one shared posterior


def test_each_prepared_stage_is_timed_as_its_end_less_its_start(monkeypatch):
    # A scripted clock whose readings are recorded: decisions and preparations read it in pairs
    # (start, end), so each reported second is the difference of two consecutive readings.
    import itertools
    from types import SimpleNamespace

    import marsupial_deploy_ros.planning.evaluation as evaluation

    readings = []

    def now():
        readings.append(10.0 ** next(ticks))
        return readings[-1]

    ticks = itertools.count()
    monkeypatch.setattr(evaluation, "time", SimpleNamespace(perf_counter=now))
    res = run_trial(_refitting(), make_planner("ssap"), _missions(1, 3)[0], prepare=True)
    pairs = [b - a for a, b in zip(readings[::2], readings[1::2], strict=True)]
    # the first preparation, then each stage's decision and (but the last) its next stage's preparation
    assert res.prepare_seconds == [pairs[0], *pairs[2::2]]
    assert res.decide_seconds == pairs[1::2]
    assert pairs[:3] == [9.0, 900.0, 90000.0]


def test_a_mission_of_more_than_256_stages_is_prepared_before_each_stage_only():
    """Before the first stage and after every stage but the last: N preparations, also where stage
    numbers are not small integers (300 stages)."""
    n = 300
    problem = Problem(("a",), (1,), n, ((Poisson(3.0),) * n,), Conflicts.none(1, n))
    res = run_trial(problem, make_planner("ssap"), np.full((1, n), 2.0), prepare=True)
    assert len(res.prepare_seconds) == n and len(res.decide_seconds) == n
