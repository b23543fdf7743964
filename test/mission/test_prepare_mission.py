"""The planner's mission logic prepares the next stage between decision points (``Coordinator.prepare``,
as the node calls it once a stage's commands are out): once per decided stage, never at the end, and
with the same commands as ``evaluate`` (which does not prepare)."""

from __future__ import annotations

import numpy as np
from mission_helpers import feed_stage, make_config

import marsupial_deploy_ros.planning.learning as learning
from marsupial_deploy_ros.mission.coordinator import Coordinator
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials
from marsupial_deploy_ros.planning.learning import forget_posteriors

PRIOR = "cmp_refit:lam=3,nu=0.9,weight=4"


def test_a_prepared_mission_decides_as_evaluate(monkeypatch):
    monkeypatch.setattr(learning, "PREPARED_VALUES", 8)  # the likeliest values; the others on demand
    cfg = make_config(prior=PRIOR, algorithm="ssap_conflict", num_stages=4)
    prob = cfg.problem()
    for trial, obs in enumerate(sample_trials(prob, 2, 5)):
        forget_posteriors()
        want = run_trial(prob, cfg.new_planner(), obs)
        forget_posteriors()
        coord = Coordinator(cfg)
        assert coord.prepare() > 0  # the first stage, before any point
        assert coord.prepare() == 0  # once
        for j in range(prob.stages):
            feed_stage(coord, j, obs[:, j], now=float(j))
            prepared = coord.prepare()
            assert (prepared > 0) == (j + 1 < prob.stages), (trial, j)
            assert coord.prepare() == 0  # once per decided stage
        assert coord.finished and len(coord.prepare_seconds) == prob.stages
        assert np.array_equal(coord.deployments, want.deployments), trial


def test_a_preparation_the_next_stage_overtakes_stops_and_the_mission_decides_as_evaluate(monkeypatch):
    """The node's way: the preparation in steps, and the next stage's points arriving after a few of
    them; the decision is made without it (the same as evaluate), the preparation stops at its
    next step, and the stage after is prepared afresh."""
    monkeypatch.setattr(learning, "PREPARED_VALUES", 8)
    cfg = make_config(prior=PRIOR, algorithm="ssap", num_stages=4)
    prob = cfg.problem()
    obs = sample_trials(prob, 1, 9)[0]
    forget_posteriors()
    want = run_trial(prob, cfg.new_planner(), obs)
    forget_posteriors()
    coord = Coordinator(cfg)
    for j in range(prob.stages):
        steps = coord.preparing()
        assert steps is not None and coord.preparing() is None  # one per stage
        if j % 2:
            for _ in range(3):
                next(steps)  # a few steps, then the points come
        else:
            assert sum(1 for _ in steps) > 3  # done before the points come
        feed_stage(coord, j, obs[:, j], now=float(j))
        assert list(steps) == [] and coord.prepares_stopped == (j + 1) // 2  # an overtaken one stops
    assert coord.finished and coord.preparing() is None and len(coord.prepare_seconds) == 2
    assert np.array_equal(coord.deployments, want.deployments)


def test_a_preparation_is_timed_by_its_steps_and_one_never_started_stops_too(monkeypatch):
    """prepare_seconds holds the sum of a preparation's steps (a scripted clock: every reading one
    second later, so each step, the last included, takes one second); a preparation overtaken before
    its first step stops without one."""
    import itertools
    from types import SimpleNamespace

    import marsupial_deploy_ros.mission.coordinator as coordinator

    monkeypatch.setattr(learning, "PREPARED_VALUES", 4)
    cfg = make_config(prior=PRIOR, algorithm="ssap", num_stages=3)
    obs = sample_trials(cfg.problem(), 1, 2)[0]
    forget_posteriors()
    coord = Coordinator(cfg)
    steps = coord.preparing()
    clock = itertools.count()
    monkeypatch.setattr(coordinator, "time", SimpleNamespace(perf_counter=lambda: float(next(clock))))
    count = sum(1 for _ in steps)
    assert coord.prepare_seconds == [count + 1.0]  # count yields, then the step that returns
    assert count == len(cfg.carrier_ids) * 4 + 1  # a refit per carrier and value, then the tables
    feed_stage(coord, 0, obs[:, 0], now=0.0)
    steps = coord.preparing()
    feed_stage(coord, 1, obs[:, 1], now=1.0)
    assert list(steps) == [] and coord.prepares_stopped == 1 and len(coord.prepare_seconds) == 1


def test_team_learning_prepares_a_stage_once_its_last_point_is_missing(monkeypatch):
    """With ``learning: team`` the stage waiting for one point is prepared for that point's values
    (once, whichever carrier comes last), and the mission decides as evaluate."""
    from mission_helpers import point

    monkeypatch.setattr(learning, "PREPARED_VALUES", 8)
    monkeypatch.setattr(learning, "PREPARED_MULTISETS", 8)
    cfg = make_config(prior=PRIOR, algorithm="ssap", num_stages=4, learning="team")
    prob = cfg.problem()
    obs = sample_trials(prob, 1, 3)[0]
    obs[1, 2] = np.nan  # an invalid point among the first ones
    forget_posteriors()
    want = run_trial(prob, cfg.new_planner(), obs)
    forget_posteriors()
    coord = Coordinator(cfg)
    assert coord.prepare() > 0  # the first stage's likeliest values
    for j in range(prob.stages):
        order = [(j + k) % 3 for k in range(3)]  # a different carrier comes last at each stage
        for k, c in enumerate(order):
            x = float(obs[c, j])
            coord.on_point(
                point(coord.carriers[c], j, 0.0 if np.isnan(x) else x, valid=not np.isnan(x)), float(j)
            )
            if k == 0:  # two points missing: nothing to prepare yet
                assert coord.prepare() == 0, j
            if k == 1:  # one point missing: its likely values are prepared
                assert coord.prepare() > 0 and coord.prepare() == 0, j
        assert coord.stage == j + 1
        coord.prepare()
    assert coord.finished
    assert np.array_equal(coord.deployments, want.deployments)
