"""The nodes as separate processes (console scripts started by the test): the same mission
guarantees as in-process, and bad input ends a node with one line and a non-zero status."""

from __future__ import annotations

import subprocess

import numpy as np
import yaml
from ros_helpers import deployments_of, evaluate_deployments, make_mission

from marsupial_deploy_ros.demo import node_command, run_nodes
from marsupial_deploy_ros.io.bags import read_deploy_commands


def _no_traceback(text: str) -> None:
    assert "Traceback" not in text, text


def test_processes_match_evaluate(ros_env, tmp_path):
    mission = make_mission(tmp_path)
    output = tmp_path / "out" / "commands.mcap"
    replay_rc, planner_rc, replay_text, planner_text = run_nodes(
        mission["bag"],
        {"scenario": str(mission["scenario"]), "algorithm": "mcts_ssap", "iterations": 300, "seed": 7},
        output,
        tmp_path,
        timeout=120,
    )
    assert replay_rc == 0, replay_text + planner_text
    assert planner_rc == 0, planner_text  # exit_when_finished
    assert "received 18/18 expected commands" in replay_text
    dep = deployments_of(read_deploy_commands(output), mission["carriers"], mission["stages"])
    assert dep.sum(axis=1).tolist() == mission["passengers"].tolist()
    assert not np.any(dep & ~mission["valid"])
    np.testing.assert_array_equal(
        dep, evaluate_deployments(mission["scenario"], "mcts_ssap", 7, tmp_path, 300)
    )


def _run(cmd, env, timeout=60):
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


def test_planner_bad_config_one_line(ros_env, tmp_path):
    params = tmp_path / "bad.yaml"
    params.write_text(
        yaml.safe_dump(
            {
                "deploy_planner": {
                    "ros__parameters": {"carrier_ids": ["a"], "passengers": [5], "num_stages": 3}
                }
            }
        )
    )
    for args in (["--ros-args", "--params-file", str(params)], ["--params-file", str(params)]):
        res = _run([*node_command("deploy_planner"), *args], ros_env)
        assert res.returncode == 2, res.stderr
        _no_traceback(res.stderr)
        lines = [line for line in res.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and "parameter 'passengers'" in lines[0], res.stderr


def test_planner_unknown_parameter_and_bad_file(ros_env, tmp_path):
    typo = tmp_path / "typo.yaml"
    typo.write_text("deploy_planner:\n  ros__parameters:\n    carrier_ids: [a]\n    num_stage: 3\n")
    res = _run([*node_command("deploy_planner"), "--params-file", str(typo)], ros_env)
    assert res.returncode == 2 and "num_stage" in res.stderr, res.stderr
    _no_traceback(res.stderr)
    broken = tmp_path / "broken.yaml"
    broken.write_text("deploy_planner: [unclosed\n")
    res = _run([*node_command("deploy_planner"), "--params-file", str(broken)], ros_env)
    assert res.returncode == 2 and "params file" in res.stderr, res.stderr
    _no_traceback(res.stderr)


def test_replay_damaged_recording_exits_non_zero(ros_env, tmp_path):
    mission = make_mission(tmp_path)
    data = mission["bag"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    res = _run([*node_command("decision_point_replay"), "--ros-args", "-p", f"bag:={cut}"], ros_env)
    assert res.returncode == 2, res.stderr
    _no_traceback(res.stderr)
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and str(cut) in lines[0] and "allow_partial" in lines[0], res.stderr


def test_replay_allow_partial_plays_readable_part(ros_env, tmp_path):
    """With allow_partial the readable prefix is played (no planner here: commands are missing)."""
    mission = make_mission(tmp_path)
    data = mission["bag"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    res = _run(
        [
            *node_command("decision_point_replay"),
            "--ros-args",
            "-p",
            f"bag:={cut}",
            "-p",
            "allow_partial:=true",
            "-p",
            "wait_for_subscribers:=0.0",
            "-p",
            "lockstep_timeout:=0.2",
            "-p",
            "drain_timeout:=0.2",
        ],
        ros_env,
    )
    _no_traceback(res.stderr)
    assert res.returncode == 1  # played, but nobody answered
    assert "damaged recording" in res.stderr and "published" in res.stdout, res.stdout + res.stderr


def test_replay_missing_bag_parameter(ros_env):
    res = _run([*node_command("decision_point_replay")], ros_env)
    assert res.returncode == 2 and "parameter 'bag'" in res.stderr, res.stderr
    _no_traceback(res.stderr)


def test_shared_params_file_with_wildcard_section(ros_env, tmp_path):
    """One nav2-style params file for both nodes: `/**` names another node's parameter (a warning),
    each node's section holds its own; the mission runs. A typo in a node's own section: exit 2."""
    mission = make_mission(tmp_path)
    output = tmp_path / "commands.mcap"
    shared = {
        "/**": {"ros__parameters": {"use_sim_time": False, "robot_radius": 0.4}},
        "deploy_planner": {
            "ros__parameters": {
                "scenario": str(mission["scenario"]),
                "algorithm": "ssap",
                "exit_when_finished": True,
            }
        },
        "decision_point_replay": {"ros__parameters": {"bag": str(mission["bag"]), "output": str(output)}},
    }
    params = tmp_path / "fleet.yaml"
    params.write_text(yaml.safe_dump(shared))
    args = ["--ros-args", "--params-file", str(params)]
    with open(tmp_path / "planner.log", "w") as log:
        planner = subprocess.Popen(
            [*node_command("deploy_planner"), *args], env=ros_env, stdout=log, stderr=log
        )
    try:
        replay = _run([*node_command("decision_point_replay"), *args], ros_env, timeout=120)
        assert replay.returncode == 0, replay.stdout + replay.stderr
        assert planner.wait(timeout=60) == 0
    finally:
        if planner.poll() is None:
            planner.kill()
            planner.wait()
    planner_text = (tmp_path / "planner.log").read_text()
    assert "robot_radius" in planner_text and "robot_radius" in replay.stderr  # one warning each
    dep = deployments_of(read_deploy_commands(output), mission["carriers"], mission["stages"])
    np.testing.assert_array_equal(dep, evaluate_deployments(mission["scenario"], "ssap", 0, tmp_path))

    shared["deploy_planner"]["ros__parameters"]["num_stagez"] = 6
    params.write_text(yaml.safe_dump(shared))
    res = _run([*node_command("deploy_planner"), *args], ros_env)
    assert res.returncode == 2, res.stderr
    _no_traceback(res.stderr)
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "parameter 'num_stagez'" in lines[0], res.stderr
