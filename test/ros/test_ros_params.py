"""Parameter parsing: params files (with and without ROS args), shipped config files, node
parameters, and the one-line errors for bad ones."""

from __future__ import annotations

from pathlib import Path

import pytest

from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.mission.parameters import ParameterError
from marsupial_deploy_ros.nodes.carrier_simulator import PARAMETERS as SIM_PARAMETERS
from marsupial_deploy_ros.nodes.carrier_simulator import SimulatorError, simulator_config
from marsupial_deploy_ros.nodes.common import ConfigError, load_params_file
from marsupial_deploy_ros.nodes.decision_point_replay import PARAMETERS as REPLAY_PARAMETERS
from marsupial_deploy_ros.nodes.decision_point_replay import ReplayError, replay_config
from marsupial_deploy_ros.nodes.deploy_planner import (
    NODE_PARAMETERS,
    DeployPlanner,
    mission_config,
    split_parameters,
)

CONFIG = Path(__file__).resolve().parents[2] / "config"


def test_shipped_planner_config_is_valid():
    params = load_params_file(CONFIG / "planner.yaml")
    config, node = mission_config(params)
    assert config.carrier_ids == ("c0", "c1", "c2")
    assert config.passengers == (3, 3, 3)
    assert config.num_stages == 10
    assert config.algorithm == params["algorithm"]
    assert vars(node) == {p.name: params.get(p.name, p.default) for p in NODE_PARAMETERS}


def test_shipped_replay_and_simulator_configs_are_valid():
    replay = replay_config(load_params_file(CONFIG / "replay.yaml", "decision_point_replay"))
    assert replay.mode == "lockstep" and replay.bag.endswith("demo_synthetic.mcap")
    sim = simulator_config(load_params_file(CONFIG / "simulator.yaml", "carrier_simulator"))
    assert sim.passengers == (3, 3, 3) and sim.carrier_ids == ("c0", "c1", "c2")
    # every documented parameter appears in the shipped file
    for path, node, names in (
        (CONFIG / "replay.yaml", "decision_point_replay", [p.name for p in REPLAY_PARAMETERS]),
        (CONFIG / "simulator.yaml", "carrier_simulator", [p.name for p in SIM_PARAMETERS]),
    ):
        assert set(load_params_file(path, node)) == set(names)


def test_params_file_wildcard_and_node_sections(tmp_path):
    f = tmp_path / "p.yaml"
    f.write_text(
        "/**:\n  ros__parameters:\n    seed: 4\n    num_stages: 3\n"
        "deploy_planner:\n  ros__parameters:\n    num_stages: 5\n    carrier_ids: [x]\n"
        "other_node:\n  ros__parameters:\n    seed: 99\n"
    )
    assert load_params_file(f) == {"seed": 4, "num_stages": 5, "carrier_ids": ["x"]}


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("deploy_planner: [1, 2\n", "invalid YAML"),
        ("- a\n- b\n", "mapping of node names"),
        ("other:\n  ros__parameters: {a: 1}\n", r"no '/\*\*/deploy_planner:' or 'deploy_planner:' section"),
        ("deploy_planner:\n  ros__parameters: [1]\n", "ros__parameters"),
    ],
)
def test_bad_params_files(tmp_path, text, needle):
    f = tmp_path / "p.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=needle):
        load_params_file(f)


def test_missing_params_file(tmp_path):
    with pytest.raises(ConfigError, match="no such params file"):
        load_params_file(tmp_path / "nope.yaml")


def test_node_parameters_validated():
    mission, node = split_parameters({"carrier_ids": ["a"], "tick_period": 0.5})
    assert mission == {"carrier_ids": ["a"]} and node.tick_period == 0.5
    with pytest.raises(ParameterError, match="'tick_period'"):
        split_parameters({"tick_period": 0})
    # a period beyond the node's range (a timer rclpy could not even create) is one line naming it
    assert split_parameters({"tick_period": 60.0, "diagnostics_period": 3600.0})[1].tick_period == 60.0
    for name, value in (("tick_period", 60.5), ("tick_period", 1e300), ("diagnostics_period", 1e10)):
        with pytest.raises(ParameterError) as err:
            split_parameters({name: value})
        assert str(err.value).startswith(f"parameter '{name}': must be 0 < x <= ") and "\n" not in str(
            err.value
        )
    with pytest.raises(ParameterError, match="'exit_when_finished'"):
        split_parameters({"exit_when_finished": "yes"})


@pytest.mark.parametrize(
    ("params", "name"),
    [
        ({"carrier_ids": [], "passengers": [1], "num_stages": 3}, "carrier_ids"),
        ({"carrier_ids": ["a"], "passengers": [4], "num_stages": 3}, "passengers"),
        ({"carrier_ids": ["a"], "passengers": [1], "num_stages": 3, "prior": "zipf:a=2"}, "prior"),
        ({"carrier_ids": ["a"], "passengers": [1], "num_stages": "3"}, "num_stages"),
        ({"carrier_ids": ["a"], "passengers": [1], "num_stages": 3, "algorithm": "nope"}, "algorithm"),
    ],
)
def test_bad_mission_parameters_name_the_parameter(params, name):
    with pytest.raises(MissionError, match=f"parameter '{name}'"):
        mission_config(params)


def test_a_cmp_refit_start_outside_the_refits_box_names_the_prior_parameter():
    with pytest.raises(ParameterError) as err:
        mission_config(
            {"carrier_ids": ["a"], "passengers": [1], "num_stages": 3, "prior": "cmp_refit:lam=2,nu=0.001"}
        )
    assert str(err.value) == (
        "parameter 'prior': prior.nu: must be in [0.01, 5] for cmp_refit (the refit's box), got 0.001"
    )


def test_replay_config_errors():
    with pytest.raises(ReplayError, match="'bag'"):
        replay_config({})
    with pytest.raises(ParameterError, match="'mode'"):
        replay_config({"bag": "x.mcap", "mode": "fast"})
    with pytest.raises(ParameterError, match="'rate'"):
        replay_config({"bag": "x.mcap", "rate": -1.0})
    with pytest.raises(ParameterError, match="'start_stage'"):
        replay_config({"bag": "x.mcap", "start_stage": 1.5})
    with pytest.raises(ParameterError, match="'bogus'"):
        replay_config({"bag": "x.mcap", "bogus": 1})
    assert replay_config({"bag": "x.mcap", "rate": 0}).rate == 0.0
    for name in ("wait_for_subscribers", "lockstep_timeout", "resend_period", "drain_timeout"):
        with pytest.raises(
            ParameterError, match=f"^parameter '{name}': must be 0 <?=? ?x <= 3600, got 3600.5$"
        ):
            replay_config({"bag": "x.mcap", name: 3600.5})
        assert getattr(replay_config({"bag": "x.mcap", name: 3600.0}), name) == 3600.0
    with pytest.raises(ReplayError, match=r"^parameter 'rate': must be 0 or >= 0.001, got 0.0005$"):
        replay_config({"bag": "x.mcap", "rate": 0.0005})
    assert replay_config({"bag": "x.mcap", "rate": 0.001}).rate == 0.001


def test_simulator_config_errors():
    with pytest.raises(SimulatorError, match="'carrier_ids'"):
        simulator_config({"carrier_ids": []})
    with pytest.raises(SimulatorError, match="'passengers'"):
        simulator_config({"carrier_ids": ["a", "b"], "passengers": [1, 2, 3]})
    with pytest.raises(ParameterError, match="'lam'"):
        simulator_config({"lam": -1.0})
    # the problem's size limits, before any path is drawn
    with pytest.raises(
        ParameterError, match=r"^parameter 'num_stages': must be 1 <= x <= 1000000, got 10000000$"
    ):
        simulator_config({"num_stages": 10_000_000})
    with pytest.raises(
        ParameterError, match=r"^parameter 'passengers': must be 0 <= x <= 1000000, got 9223372036854775808$"
    ):
        simulator_config({"carrier_ids": ["a"], "passengers": [2**63]})
    for name in ("period", "start_delay"):
        with pytest.raises(
            ParameterError, match=f"^parameter '{name}': must be 0 <?=? ?x <= 3600, got 1e\\+80$"
        ):
            simulator_config({name: 1e80})
        assert getattr(simulator_config({name: 3600.0}), name) == 3600.0
    with pytest.raises(SimulatorError) as err:
        simulator_config({"carrier_ids": ["a", "b", "c"], "num_stages": 10_000})
    assert str(err.value) == (
        "parameter 'num_stages': 3 carriers x 10000 stages = 30000 decision points (limit 20000)"
    )
    assert simulator_config({"carrier_ids": ["a"], "num_stages": 20_000}).num_stages == 20_000


def test_node_declares_every_parameter_from_ros_overrides(ros_context, tmp_path):
    """Parameters given as ROS overrides (what --params-file produces) reach the config."""
    from rclpy.parameter import Parameter

    from marsupial_deploy_ros.mission.config import PARAMETERS

    node = DeployPlanner(
        None,
        context=ros_context,
        parameter_overrides=[
            Parameter("carrier_ids", value=["p", "q"]),
            Parameter("passengers", value=[1, 2]),
            Parameter("num_stages", value=4),
            Parameter("algorithm", value="ssap"),
            Parameter("stage_timeout", value=2.5),
        ],
    )
    try:
        assert node.config.carrier_ids == ("p", "q")
        assert node.config.passengers == (1, 2)
        assert node.config.stage_timeout == 2.5
        declared = {name for name in (p.name for p in (*PARAMETERS, *NODE_PARAMETERS))}
        assert all(node.has_parameter(name) for name in declared)
    finally:
        node.destroy_node()


@pytest.mark.parametrize(
    ("stages", "message"),
    [
        (100_000_000_000, "must be 0 <= x <= 1000000, got 100000000000"),
        (30_000, "1 carriers x 30000 stages = 30000 decision points (limit 20000)"),
    ],
)
def test_node_refuses_num_stages_beyond_the_problem_size_limits(ros_context, stages, message):
    """The planner node's parameters meet the same one-line refusal as config_from_parameters."""
    with pytest.raises(MissionError) as info:
        DeployPlanner({"carrier_ids": ["a"], "passengers": [2], "num_stages": stages}, context=ros_context)
    assert str(info.value) == f"parameter 'num_stages': {message}"


def test_node_rejects_unknown_own_parameter(ros_context):
    """A typo among the node's own parameters is an error naming it."""
    with pytest.raises(MissionError, match="num_stage"):
        DeployPlanner({"carrier_ids": ["a"], "passengers": [1], "num_stage": 3}, context=ros_context)


def test_docs_parameter_tables_are_current():
    """docs/ros_interface.md holds the tables the schema writes (parameter_docs regenerates them)."""
    from marsupial_deploy_ros.nodes.parameter_docs import DOC, main, render

    text = DOC.read_text()
    assert render(text) == text, "run python -m marsupial_deploy_ros.nodes.parameter_docs"
    assert main(["--check"]) == 0
    for p in (*NODE_PARAMETERS, *REPLAY_PARAMETERS, *SIM_PARAMETERS):
        assert f"| `{p.name}` |" in text, p.name
