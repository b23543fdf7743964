"""CarrierMission: carriers planning alone, linked by the lossy relay, make evaluate's dec_rollout
decisions; hybrid mode follows central commands in time, decides locally otherwise, never twice."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from marsupial_deploy_ros.mission.carrier_mission import CarrierMission
from marsupial_deploy_ros.mission.config import config_from_parameters
from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.mission.fleet_relay import FleetRelay
from marsupial_deploy_ros.planning.comms import parse_comms
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials
from marsupial_deploy_ros.planning.planner import make_planner

CARRIERS = ("a", "b", "c")
STAGES = 8
# every carrier's stages 1..5 overlap a teammate's (stage j or j + 1)
OVERLAPS = [
    [[c, j], [CARRIERS[(k + 1) % 3], j + (k % 2)]] for k, c in enumerate(CARRIERS) for j in range(1, 6)
]


def params(seed: int = 3, **extra) -> dict:
    return {
        "carrier_ids": list(CARRIERS),
        "passengers": [2, 2, 1],
        "num_stages": STAGES,
        "prior": "poisson:lam=4",
        "overlaps": json.dumps(OVERLAPS),
        "algorithm": "dec_rollout",
        "iterations": 32,
        "seed": seed,
        **extra,
    }


def fleet_run(comms_text: str, seed: int, obs: np.ndarray) -> np.ndarray:
    """Three CarrierMissions in lockstep, their messages through a FleetRelay: (C, N) deployments."""
    config = config_from_parameters(params(seed))
    carriers = [CarrierMission(config, cid, 0.0) for cid in CARRIERS]
    relay = FleetRelay(parse_comms(comms_text), CARRIERS, STAGES, seed)
    dep = np.zeros((3, STAGES), dtype=bool)
    for j in range(STAGES):
        for c, m in enumerate(carriers):
            for record in relay.due(m.carrier_id, j):
                assert m.on_fleet(record)
            assert m.heard() == relay.expected(m.carrier_id, j)
            x = obs[c, j]
            (d,) = m.on_point(j, not math.isnan(x), 0.0 if math.isnan(x) else float(x), now=float(j))
            assert d.local and d.stage == j
            dep[c, j] = d.deploy
            relay.on_message(m.fleet_record(d, j))
    return dep


@pytest.mark.parametrize("comms_text", ["loss=0", "loss=0.5", "loss=0.5,delay=1", "loss=1"])
def test_carriers_alone_make_the_decisions_of_evaluate(comms_text):
    seed = 3
    problem = config_from_parameters(params(seed)).problem()
    obs = sample_trials(problem, 1, 7)[0]
    obs[0, 0] = np.nan  # an invalid stage
    planner = make_planner("dec_rollout", seed=seed, iterations=32, comms=parse_comms(comms_text))
    expected = run_trial(problem, planner, obs).deployments
    assert np.array_equal(fleet_run(comms_text, seed, obs), expected)
    assert expected.sum() == 5


def mission(deadline: float = 1.0, cid: str = "a") -> CarrierMission:
    return CarrierMission(config_from_parameters(params()), cid, deadline)


def test_a_central_command_in_time_is_followed():
    m = mission()
    assert m.on_point(0, True, 1.0, now=0.0) == []  # waits for the central command
    assert m.waiting == 0
    (d,) = m.on_central(0, True, "rollout_ssap", now=0.5)
    assert (d.deploy, d.local, d.algorithm, d.remaining) == (True, False, "rollout_ssap", 1)
    # a command that comes before its point is followed when the point comes
    assert m.on_central(1, False, "rollout_ssap", now=0.6) == []
    (d,) = m.on_point(1, True, 50.0, now=0.7)
    assert (d.stage, d.deploy, d.local) == (1, False, False)


def test_no_command_in_time_decides_locally_and_a_late_one_is_ignored():
    m = mission(deadline=1.0)
    assert m.on_point(0, True, 50.0, now=0.0) == []
    assert m.on_tick(0.9) == []
    (d,) = m.on_tick(1.0)
    assert d.local and d.deploy  # 50 beats every threshold
    assert m.on_central(0, False, "rollout_ssap", now=1.5) == []
    assert m.decision(0).deploy and m.counters["central_late"] == 1
    lines = [r.line() for r in m.drain_reports()]
    assert any(
        "late command for stage 0 (deploy=False) ignored: decided locally (deploy=True)" in x for x in lines
    )


def test_never_more_than_carried_and_never_twice():
    m = mission(deadline=1.0, cid="c")  # carries one passenger
    m.on_point(0, True, 1.0, now=0.0)
    (d,) = m.on_central(0, True, "central", now=0.1)
    assert d.deploy and d.remaining == 0
    m.on_point(1, True, 9.0, now=0.2)
    (d,) = m.on_central(1, True, "central", now=0.3)  # no passenger left: refused
    assert (d.deploy, d.local, d.remaining) == (False, True, 0)
    assert m.on_central(1, True, "central", now=0.4) == []  # a repeat changes nothing
    assert m.on_point(1, True, 9.0, now=0.5) == []
    assert m.decision(1).deploy is False
    assert any("refused by the stage view" in r.line() for r in m.drain_reports())


def test_a_forced_deployment_cannot_be_skipped_by_a_command():
    m = mission(deadline=1.0, cid="c")
    for j in range(STAGES - 1):
        m.on_point(j, False, 0.0, now=float(j))
        (d,) = m.on_central(j, False, "central", now=float(j))
        assert not d.deploy and not d.local
    m.on_point(STAGES - 1, True, 0.0, now=10.0)
    (d,) = m.on_central(STAGES - 1, False, "central", now=10.0)
    assert (d.deploy, d.local, d.remaining) == (True, True, 0)
    assert m.finished


def test_a_later_point_decides_the_stages_passed_over():
    m = mission(deadline=5.0)
    m.on_point(0, True, 3.0, now=0.0)
    out = m.on_point(3, True, 3.0, now=1.0)  # stages 0 (waiting), 1, 2 decided now, 3 waits
    assert [d.stage for d in out] == [0, 1, 2] and all(d.local for d in out)
    assert not out[1].deploy and not out[2].deploy  # no point: invalid
    assert m.waiting == 3


def test_a_last_point_ends_the_mission_with_its_forced_deployments():
    m = mission(deadline=0.0)
    (d,) = m.on_point(0, True, 0.0, now=0.0, last=True)
    assert d.deploy and m.finished  # the only stage left: forced (one of two passengers)
    assert m.on_point(1, True, 5.0, now=1.0) == []


def test_fleet_messages_that_do_not_fit_are_ignored():
    m = mission(deadline=0.0)
    (d,) = mission(deadline=0.0, cid="b").on_point(0, True, 9.0, now=0.0)
    good = mission(cid="b").fleet_record(d, 0)
    assert m.on_fleet(good) and m.heard() == {"b": 0}
    bad = [
        good.__class__(**{**good.__dict__, "carrier_id": "zz"}),
        good.__class__(**{**good.__dict__, "intent": (0.5,) * 3}),
        good.__class__(**{**good.__dict__, "passengers_remaining": 2}),
        good.__class__(**{**good.__dict__, "stage": STAGES}),
    ]
    assert not any(m.on_fleet(r) for r in bad)
    assert not m.on_fleet(good.__class__(**{**good.__dict__, "mission": 2}))  # another mission: silent
    assert not m.on_fleet(m.fleet_record(d, 0).__class__(**{**good.__dict__, "carrier_id": "a"}))
    reports = m.drain_reports()
    assert len(reports) == 4
    # worded as planning.errors.carrier_index words it
    assert reports[0].line() == "carrier 'a' fleet: unknown carrier 'zz' (carriers: a, b, c); message ignored"


def test_configuration_errors_name_the_field():
    with pytest.raises(MissionError, match="carrier_id"):
        mission(cid="zz")
    with pytest.raises(MissionError, match="command_deadline"):
        mission(deadline=-1.0)
    with pytest.raises(MissionError, match="algorithm"):
        CarrierMission(config_from_parameters({**params(), "algorithm": "ssap"}), "a", 0.0)


def test_a_planner_failure_falls_back_to_ssap(monkeypatch):
    m = mission(deadline=0.0)

    def broken(*args, **kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(m.planner, "decide_carrier", broken)
    (d,) = m.on_point(0, True, 50.0, now=0.0)
    assert d.deploy and d.local and d.intent.shape == (STAGES,)
    assert any(
        "dec_rollout failed at stage 0 (RuntimeError: 'boom'); SSAP decides" in r.line()
        for r in m.drain_reports()
    )
