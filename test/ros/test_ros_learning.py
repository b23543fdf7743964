"""The planner node with an uncertain prior: decisions equal `evaluate` on the same recording, and the
posterior is written to prior_out at mission end."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from ros_helpers import deployments_of, evaluate_deployments, make_mission
from test_ros_integration import check_mission, run_in_process

from marsupial_deploy_ros.io.bags import read_deploy_commands
from marsupial_deploy_ros.planning.learning import uncertain_from_spec


@pytest.mark.parametrize(
    ("algorithm", "prior"),
    [
        ("ssap", {"family": "poisson_gamma", "shape": 2.0, "rate": 1.0}),
        ("rollout_ssap", {"family": "poisson_gamma", "shape": 2.0, "rate": 1.0}),
        # refitted between decision points (the node prepares the next stage once its commands are out)
        ("ssap", {"family": "cmp_refit", "lam": 2.0, "nu": 1.0, "weight": 3.0}),
    ],
)
def test_learning_node_matches_evaluate_and_writes_the_posterior(ros_context, tmp_path, algorithm, prior):
    mission = make_mission(tmp_path, prior=prior)
    out = tmp_path / "posterior.yaml"
    params = {"algorithm": algorithm, "seed": 2, "prior_out": str(out)}
    replay, _planner = run_in_process(ros_context, mission, tmp_path, params)
    assert replay.exit_code == 0, replay.summary
    dep = deployments_of(
        read_deploy_commands(tmp_path / "commands.mcap"), mission["carriers"], mission["stages"]
    )
    check_mission(mission, dep)
    np.testing.assert_array_equal(dep, evaluate_deployments(mission["scenario"], algorithm, 2, tmp_path))
    seen = mission["values"][~np.isnan(mission["values"])]
    assert yaml.safe_load(out.read_text()) == uncertain_from_spec(prior).posterior(seen).to_spec()


def test_decision_point_last_reaches_the_coordinator():
    from marsupial_deploy_msgs.msg import DecisionPoint

    from marsupial_deploy_ros.nodes.deploy_planner import point_in_from_msg

    msg = DecisionPoint(carrier_id="a", stage=3, valid=False, last=True)
    assert point_in_from_msg(msg).last is True
    assert point_in_from_msg(DecisionPoint(carrier_id="a", stage=3)).last is False
