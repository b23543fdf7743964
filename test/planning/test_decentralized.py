"""dec_rollout: feasibility on any schedule and comms, per-carrier information, message delivery."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from marsupial_deploy_ros.experiments.instances import fig42_problem
from marsupial_deploy_ros.planning.comms import Comms, Link, parse_comms
from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials, stage_state
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.stage_view import StageView


@st.composite
def missions(draw):
    C = draw(st.integers(1, 4))
    N = draw(st.integers(1, 8))
    valid = np.array(draw(st.lists(st.lists(st.booleans(), min_size=N, max_size=N), min_size=C, max_size=C)))
    passengers = [draw(st.integers(0, int(valid[c].sum()))) for c in range(C)]
    point = st.tuples(st.integers(0, C - 1), st.integers(0, N - 1))
    overlaps = draw(st.lists(st.lists(point, min_size=2, max_size=4), max_size=6))
    conflicts = Conflicts.from_overlaps([[list(p) for p in o] for o in overlaps], C, N)
    problem = Problem.stationary(C, passengers, N, {"family": "poisson", "lam": 4.0}, conflicts, valid)
    comms = Comms(
        Link(
            draw(st.sampled_from([0.0, 0.3, 0.5, 1.0])),
            draw(st.integers(0, 3)),
            tuple(draw(st.lists(st.tuples(st.integers(0, 3), st.integers(3, 9)), max_size=2))),
        )
    )
    return problem, comms, draw(st.integers(0, 2**16))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(missions(), st.integers(0, 3))
def test_every_trial_deploys_the_payload_at_valid_stages(mission, horizon):
    problem, comms, seed = mission
    obs = sample_trials(problem, 1, seed)[0]
    planner = make_planner("dec_rollout", seed=seed, iterations=8, comms=comms, horizon=horizon)
    res = run_trial(problem, planner, obs)
    assert np.array_equal(res.deployments.sum(axis=1), problem.passengers)
    assert not np.any(res.deployments & ~np.asarray(problem.valid))
    # the planner's own actions are already feasible: enforcing them changes nothing
    dep = np.zeros_like(res.deployments)
    planner = make_planner("dec_rollout", seed=seed, iterations=8, comms=comms, horizon=horizon)
    for j in range(problem.stages):
        state = stage_state(problem, obs, dep, j)
        act = planner.decide(problem, state)
        assert np.array_equal(act, StageView.of(problem, state).enforce(act))
        dep[:, j] = act
    assert np.array_equal(dep, res.deployments)


def test_a_carrier_decides_from_its_own_values_only():
    """Carrier 0's choice at a stage does not depend on its teammates' current values."""
    problem = fig42_problem(10, seed=1)
    obs = sample_trials(problem, 1, 3)[0]
    other = obs.copy()
    other[1:, :] = np.where(np.isnan(obs[1:, :]), np.nan, 20.0 - obs[1:, :])
    dep = np.zeros((4, 10), dtype=bool)
    for j in range(4):
        pa = make_planner("dec_rollout", seed=5, iterations=32)
        pb = make_planner("dec_rollout", seed=5, iterations=32)
        for s in range(j + 1):
            a = pa.decide(problem, stage_state(problem, obs, dep, s))
            b = pb.decide(problem, stage_state(problem, other, dep, s))
        assert a[0] == b[0]
        dep[:, j] = a


def test_without_conflicts_it_is_per_carrier_ssap():
    problem = Problem.stationary(3, 2, 8, {"family": "poisson", "lam": 4.0})
    for seed in range(3):
        obs = sample_trials(problem, 1, seed)[0]
        for comms in ("loss=0", "loss=1"):
            a = run_trial(problem, make_planner("dec_rollout", seed=seed, comms=parse_comms(comms)), obs)
            b = run_trial(problem, make_planner("ssap", seed=seed), obs)
            assert np.array_equal(a.deployments, b.deployments)


def test_messages_arrive_late_or_never():
    problem = fig42_problem(10, seed=0)
    obs = sample_trials(problem, 1, 0)[0]

    def heard(comms: str, stage: int) -> list[dict]:
        planner = make_planner("dec_rollout", seed=0, iterations=16, comms=parse_comms(comms))
        dep = np.zeros((4, 10), dtype=bool)
        for j in range(stage + 1):
            dep[:, j] = planner.decide(problem, stage_state(problem, obs, dep, j))
        return [planner.heard(i) for i in range(4)], dep

    box, dep = heard("loss=0", 5)
    for i in range(4):
        assert sorted(box[i]) == [k for k in range(4) if k != i]
        for k, msg in box[i].items():
            assert msg.stage == 4
            assert list(msg.deployed) == np.flatnonzero(dep[k, :5]).tolist()
            assert msg.remaining == 3 - dep[k, :5].sum()
            assert np.all(msg.intent[:5] == 0) and np.all((msg.intent >= 0) & (msg.intent <= 1))
    box, _ = heard("loss=0,delay=2", 5)
    assert all(msg.stage == 2 for i in range(4) for msg in box[i].values())
    box, _ = heard("loss=1", 9)
    assert all(not b for b in box)
    box, _ = heard("loss=0,blackout=0-9", 9)
    assert all(not b for b in box)


def test_seeded():
    problem = fig42_problem(5, seed=2)
    obs = sample_trials(problem, 1, 4)[0]
    comms = parse_comms("loss=0.5,delay=1")
    a = run_trial(problem, make_planner("dec_rollout", seed=9, iterations=32, comms=comms), obs)
    b = run_trial(problem, make_planner("dec_rollout", seed=9, iterations=32, comms=comms), obs)
    assert np.array_equal(a.deployments, b.deployments)


def test_option_errors():
    import pytest

    from marsupial_deploy_ros.planning.errors import PlanningError

    with pytest.raises(PlanningError, match="horizon"):
        make_planner("dec_rollout", horizon=-1)
    with pytest.raises(PlanningError, match="comms"):
        make_planner("dec_rollout", comms="loss=0.5")


def test_a_silent_pair_never_hears_each_other():
    from marsupial_deploy_ros.planning.comms import comms_from_dict

    problem = fig42_problem(10, seed=0)
    obs = sample_trials(problem, 1, 0)[0]
    comms = comms_from_dict({"links": [{"between": ["r1", "r2"], "loss": 1.0}]})
    planner = make_planner("dec_rollout", seed=0, iterations=16, comms=comms)
    dep = np.zeros((4, 10), dtype=bool)
    for j in range(6):
        dep[:, j] = planner.decide(problem, stage_state(problem, obs, dep, j))
    box = [planner.heard(i) for i in range(4)]
    assert sorted(box[0]) == [2, 3] and sorted(box[1]) == [2, 3]
    assert sorted(box[2]) == [0, 1, 3] and all(m.stage == 4 for m in box[2].values())


def test_a_carrier_with_no_passenger_left_goes_on_and_intends_nothing():
    problem = fig42_problem(10, seed=1)
    obs = sample_trials(problem, 1, 3)[0]
    planner = make_planner("dec_rollout", seed=0, iterations=16, horizon=3)
    dep = np.zeros((4, 10), dtype=bool)
    dep[0, :3] = True  # carrier 0 deployed all 3 of its passengers
    for j in range(4):
        state = stage_state(problem, obs, dep, j)
        act = planner.decide(problem, state)
        dep[1:, j] = act[1:]
    assert not act[0]
    view = StageView.of(problem, state)
    deploy, intent = planner.decide_carrier(problem, view, state, 0)
    assert deploy is False and not intent[: 3 + 1 + 3].any()  # stages up to the horizon
    info = planner.last_info
    assert info["carrier_cpu_seconds"].shape == info["carrier_seconds"].shape == (4,)
    assert np.all(info["carrier_cpu_seconds"] >= 0)


def test_a_rebuilt_problem_of_the_same_mission_keeps_the_inboxes():
    """A mission coordinator rebuilds its problem as positions arrive: a new Problem with the same
    carriers, stages, passengers, schedule and priors continues the mission (inboxes, intents, random
    streams), and one with other conflicts plans with those conflicts from then on."""
    problem = fig42_problem(10, seed=1)
    obs = sample_trials(problem, 1, 2)[0]
    comms = Comms(Link(0.3, 1))

    def copy(p, conflicts=None):
        return Problem(p.carriers, p.passengers, p.stages, p.priors, conflicts or p.conflicts, p.valid,
                       p.horizons, p.learning)

    same = make_planner("dec_rollout", seed=4, iterations=32, comms=comms)
    rebuilt = make_planner("dec_rollout", seed=4, iterations=32, comms=comms)
    dep = np.zeros((4, 10), dtype=bool)
    for j in range(10):
        state = stage_state(problem, obs, dep, j)
        a = same.decide(problem, state)
        b = rebuilt.decide(copy(problem), state)
        assert np.array_equal(a, b), j
        assert [rebuilt.heard(c).keys() for c in range(4)] == [same.heard(c).keys() for c in range(4)]
        dep[:, j] = a
    assert any(rebuilt.heard(c) for c in range(4))
    alone = copy(problem, Conflicts.from_overlaps([], 4, 10))
    planner = make_planner("dec_rollout", seed=4, iterations=32, comms=comms)
    dep[:] = False
    for j in range(10):
        dep[:, j] = planner.decide(problem if j < 3 else alone, stage_state(problem, obs, dep, j))
    assert planner._adj.sum() == 0  # conflicts of the rebuilt problem from stage 3 on
