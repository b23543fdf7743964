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
        assert coord.prepare() == 0  # nothing decided yet
        for j in range(prob.stages):
            feed_stage(coord, j, obs[:, j], now=float(j))
            prepared = coord.prepare()
            assert (prepared > 0) == (j + 1 < prob.stages), (trial, j)
            assert coord.prepare() == 0  # once per decided stage
        assert coord.finished and len(coord.prepare_seconds) == prob.stages - 1
        assert np.array_equal(coord.deployments, want.deployments), trial
