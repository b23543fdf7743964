"""The planner's mission logic with an uncertain prior and a random horizon: parameters, decisions equal to
evaluate, the `last` signal, restarts from the journal with the same posterior, prior_out across missions."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml
from mission_helpers import feed_mission, feed_stage, make_config, point
from per_carrier_hazard import CARRIERS, HORIZONS, SPEC, UNKNOWN, UNKNOWN_MESSAGE

from marsupial_deploy_ros.mission.coordinator import Coordinator, PointIn
from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_ends, sample_trials
from marsupial_deploy_ros.planning.horizon import Horizon
from marsupial_deploy_ros.planning.learning import poisson_gamma

PRIOR = "poisson_gamma:shape=8,rate=2"


def test_parameters_hazard_learning_prior_out(tmp_path):
    cfg = make_config(prior=PRIOR, hazard="0.05", learning="team", prior_out=str(tmp_path / "p.yaml"))
    prob = cfg.problem()
    assert prob.learning == "team" and prob.learns
    assert prob.horizons == (Horizon((0.05,)),) * 3
    per = make_config(hazard="{c1: 0.2}").problem()
    assert per.horizons[1] == Horizon((0.2,)) and per.horizons[0].known
    assert "hazard" in cfg.summary() and cfg.fingerprint() != make_config(prior=PRIOR).fingerprint()


def test_the_per_carrier_hazard_rule_of_every_reader():
    ids = {"carrier_ids": list(CARRIERS), "passengers": [1]}
    assert make_config(**ids, hazard=json.dumps(SPEC)).problem().horizons == HORIZONS
    message = UNKNOWN_MESSAGE.removeprefix("hazard: ")  # the parameter's name stands for the field
    with pytest.raises(MissionError, match=r"^parameter 'hazard': " + message):
        make_config(**ids, hazard=json.dumps(UNKNOWN))


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"hazard": "2"}, r"parameter 'hazard': .*must be in \[0, 1\]"),
        ({"hazard": "{zz: 0.1}"}, r"parameter 'hazard': unknown carrier 'zz' \(carriers: c0, c1"),
        ({"learning": "maybe"}, r"parameter 'learning': must be one of carrier, team, off"),
        ({"prior_out": "x.yaml"}, r"parameter 'prior_out': needs an uncertain prior"),
        ({"prior": "missing_prior.yaml"}, r"parameter 'prior': .*no such prior file"),
    ],
)
def test_bad_parameters_are_one_line(changes, match):
    with pytest.raises(MissionError, match=match):
        make_config(**changes)


@pytest.mark.parametrize("algorithm", ["ssap", "rollout_ssap"])
def test_decisions_equal_evaluate_with_learning_and_a_hazard(algorithm):
    """Missions that end early: the carrier reports a last (invalid) point after its final stage."""
    cfg = make_config(prior=PRIOR, hazard="0.15", algorithm=algorithm, seed=3)
    prob = cfg.problem()
    for trial, (obs, last) in enumerate(zip(sample_trials(prob, 4, 3), sample_ends(prob, 4, 3), strict=True)):
        want = run_trial(prob, cfg.new_planner(), obs, last)
        coord = Coordinator(cfg)
        for j in range(prob.stages):
            for c, cid in enumerate(coord.carriers):
                if j <= last[c]:
                    coord.on_point(point(cid, j, float(obs[c, j])), float(j))
                elif j == last[c] + 1:
                    coord.on_point(PointIn(cid, j, False, 0.0, last=True), float(j))
        assert coord.finished, trial
        assert np.array_equal(coord.deployments, want.deployments), trial


def test_last_on_a_valid_point_is_the_final_stage():
    """With last=true on a valid point, that stage has n = 1: a carrier with passengers deploys there."""
    coord = Coordinator(make_config(prior=PRIOR))
    feed_stage(coord, 0, [0.0, 0.0, 0.0])
    out = []
    for cid in coord.carriers:
        out += coord.on_point(PointIn(cid, 1, True, 1.0, last=cid == "c1"), 1.0)
    by = {c.carrier_id: c.deploy for c in out}
    assert by["c1"] is True
    # Later stages of c1 are not planned: the mission finishes without waiting for it.
    for j in range(2, 6):
        feed_stage(coord, j, [0.0, 0.0, 0.0], skip=[1])
    assert coord.finished
    assert not coord.deployments[1, 2:].any()
    assert int(coord.remaining[1]) == 1  # reported, not lost
    lines = [r.line() for r in coord.drain_reports()]
    assert any("the mission ended (last point at stage 1); still aboard" in line for line in lines)


def test_restart_from_the_journal_resumes_with_the_same_posterior(tmp_path):
    journal = tmp_path / "j.jsonl"
    cfg = make_config(prior=PRIOR, hazard="0.1", journal=str(journal), learning="team")
    obs = np.array([[3, 9, 8, 1, 12, 4], [5, 5, 20, 2, 7, 3], [0, 1, 2, 9, 9, 9]], dtype=float)
    whole = Coordinator(make_config(prior=PRIOR, hazard="0.1", learning="team"))
    feed_mission(whole, obs[:, :3])
    whole.on_point(PointIn("c2", 3, False, 0.0, last=True), 3.0)  # c2's mission ends before stage 3
    for cid, c in (("c0", 0), ("c1", 1)):
        whole.on_point(point(cid, 3, float(obs[c, 3])), 3.0)
    first = Coordinator(cfg, journal_path=str(journal))
    feed_mission(first, obs[:, :3])
    first.on_point(PointIn("c2", 3, False, 0.0, last=True), 3.0)
    for cid, c in (("c0", 0), ("c1", 1)):
        first.on_point(point(cid, 3, float(obs[c, 3])), 3.0)
    first.close()
    again = Coordinator(cfg, journal_path=str(journal))  # the planner restarts
    assert again.stage == 4
    assert again.posterior() is whole.posterior()
    seen = obs[:2, :4].reshape(-1).tolist() + obs[2, :3].tolist()
    assert again.posterior() is poisson_gamma(8.0, 2.0).posterior(seen)
    for j in (4, 5):
        for coord in (whole, again):
            feed_stage(coord, j, obs[:, j], now=float(j), skip=[2])
    assert np.array_equal(again.deployments, whole.deployments)
    assert not again.deployments[2, 3:].any()


def test_prior_out_is_the_next_missions_prior(tmp_path):
    out = tmp_path / "posterior.yaml"
    obs = np.array([[3, 9, 8, 1, 12, 4], [5, 5, 20, 2, 7, 3], [0, 1, 2, 9, 9, 9]], dtype=float)
    coord = Coordinator(make_config(prior=PRIOR, prior_out=str(out)))
    feed_mission(coord, obs)
    assert coord.finished
    spec = yaml.safe_load(out.read_text())
    assert spec == {"family": "poisson_gamma", "shape": 8.0 + obs.sum(), "rate": 2.0 + obs.size}
    nxt = make_config(prior=str(out))
    assert nxt.problem().priors[0][0] is poisson_gamma(8.0 + obs.sum(), 2.0 + obs.size)
    # The journal of the next mission is tied to the prior's content, not the file name.
    assert nxt.prior_text != str(out)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("{c1: 0.1, c1: 0.5}", r"^parameter 'hazard': not YAML/JSON: YAML at line 1: duplicate key 'c1'"),
        ("{c1: [0.1, ", r"^parameter 'hazard': not YAML/JSON: invalid YAML at line 1"),
    ],
)
def test_a_per_carrier_hazard_text_is_read_by_the_bounded_reader(text, match):
    # A carrier named twice is refused, not read as its last value.
    with pytest.raises(MissionError, match=match) as info:
        make_config(hazard=text)
    assert "\n" not in str(info.value)
