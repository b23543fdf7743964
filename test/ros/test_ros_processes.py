"""The nodes as separate processes (console scripts started by the test): the same mission
guarantees as in-process, and bad input ends a node with one line and a non-zero status."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml
from child_runs import Run, run_in_child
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
    assert "warning: the middleware" not in replay_text + planner_text  # a normal teardown: silent
    dep = deployments_of(read_deploy_commands(output), mission["carriers"], mission["stages"])
    assert dep.sum(axis=1).tolist() == mission["passengers"].tolist()
    assert not np.any(dep & ~mission["valid"])
    np.testing.assert_array_equal(
        dep, evaluate_deployments(mission["scenario"], "mcts_ssap", 7, tmp_path, 300)
    )


def _run(cmd, env, timeout=60):
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


def _one_line(run: Run | None, needle: str) -> None:
    assert run is not None, f"the node did not exit within 60 s ({needle})"
    assert run.returncode == 2, run.stderr
    _no_traceback(run.stderr)
    lines = [line for line in run.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0], run.stderr


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("bad_input")
    files = {"bad": root / "bad.yaml", "typo": root / "typo.yaml", "broken": root / "broken.yaml"}
    files["bad"].write_text(
        yaml.safe_dump(
            {
                "deploy_planner": {
                    "ros__parameters": {"carrier_ids": ["a"], "passengers": [5], "num_stages": 3}
                }
            }
        )
    )
    files["typo"].write_text("deploy_planner:\n  ros__parameters:\n    carrier_ids: [a]\n    num_stage: 3\n")
    files["broken"].write_text("deploy_planner: [unclosed\n")
    mission = make_mission(root)
    data = mission["bag"].read_bytes()
    files["cut"] = root / "cut.mcap"
    files["cut"].write_bytes(data[: len(data) * 2 // 3])
    return files


@pytest.fixture(scope="module")
def bad_planner_runs(module_ros_env, bad_files) -> list[Run | None]:
    """deploy_planner's console script on the bad files, all in one child process."""
    argvs = [
        ["deploy_planner", "--ros-args", "--params-file", str(bad_files["bad"])],
        ["deploy_planner", "--params-file", str(bad_files["bad"])],
        ["deploy_planner", "--params-file", str(bad_files["typo"])],
        ["deploy_planner", "--params-file", str(bad_files["broken"])],
    ]
    return run_in_child(
        argvs,
        target="marsupial_deploy_ros.nodes.console:deploy_planner",
        env=module_ros_env,
        preload=["marsupial_deploy_ros.nodes.deploy_planner"],
    )


@pytest.fixture(scope="module")
def bad_replay_runs(module_ros_env, bad_files) -> list[Run | None]:
    """decision_point_replay's console script on a cut recording and without a bag, in one child."""
    argvs = [
        ["decision_point_replay", "--ros-args", "-p", f"bag:={bad_files['cut']}"],
        ["decision_point_replay"],
    ]
    return run_in_child(
        argvs,
        target="marsupial_deploy_ros.nodes.console:decision_point_replay",
        env=module_ros_env,
        preload=["marsupial_deploy_ros.nodes.decision_point_replay"],
    )


def test_planner_bad_config_one_line(bad_planner_runs):
    for run in bad_planner_runs[:2]:  # --ros-args --params-file, then the plain --params-file
        _one_line(run, "parameter 'passengers'")


def test_planner_unknown_parameter_and_bad_file(bad_planner_runs):
    typo, broken = bad_planner_runs[2:]
    assert typo is not None and typo.returncode == 2 and "num_stage" in typo.stderr, typo
    _no_traceback(typo.stderr)
    assert broken is not None and broken.returncode == 2 and "params file" in broken.stderr, broken
    _no_traceback(broken.stderr)


def test_replay_damaged_recording_exits_non_zero(bad_replay_runs, bad_files):
    run = bad_replay_runs[0]
    _one_line(run, str(bad_files["cut"]))
    assert "allow_partial" in run.stderr.strip().splitlines()[0], run.stderr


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


def test_replay_missing_bag_parameter(bad_replay_runs):
    res = bad_replay_runs[1]
    assert res is not None and res.returncode == 2 and "parameter 'bag'" in res.stderr, res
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
