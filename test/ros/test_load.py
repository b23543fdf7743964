"""Load: 20 carriers x 200 stages replayed at the fastest rate through planner and replay processes;
every message is counted and none may be lost. (Latency numbers: bench/latency.py, not a test.)"""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from marsupial_deploy_ros.demo import node_command, write_params
from marsupial_deploy_ros.io.bags import read_deploy_commands, write_decision_points
from marsupial_deploy_ros.io.messages import DecisionPointRecord

pytestmark = pytest.mark.ros

CARRIERS, STAGES, PASSENGERS = 20, 200, 3


def observations(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    obs = rng.poisson(4.0, size=(CARRIERS, STAGES)).astype(float)
    obs[rng.random((CARRIERS, STAGES)) < 0.05] = np.nan  # some points invalid
    obs[:, -10:] = rng.poisson(4.0, size=(CARRIERS, 10))
    return obs


@pytest.mark.slow
def test_twenty_carriers_two_hundred_stages_fastest_replay_loses_nothing(ros_env, tmp_path) -> None:
    ids = [f"c{i:02d}" for i in range(CARRIERS)]
    obs = observations()
    records = [
        DecisionPointRecord(
            stamp_ns=10**18 + j * 10**9 + c,
            carrier_id=cid,
            stage=j,
            valid=not np.isnan(obs[c, j]),
            value=0.0 if np.isnan(obs[c, j]) else float(obs[c, j]),
            position=(float(c), float(j), 0.0),
            passengers_remaining=PASSENGERS,
        )
        for j in range(STAGES)
        for c, cid in enumerate(ids)
    ]
    bag = write_decision_points(tmp_path / "load.mcap", records)
    planner_params = {
        "carrier_ids": ids,
        "passengers": [PASSENGERS] * CARRIERS,
        "num_stages": STAGES,
        "prior": "poisson:lam=4",
        "algorithm": "ssap",
        "seed": 0,
        "stage_timeout": 120.0,  # no carrier is silent: nothing may be decided by timeout
        "exit_when_finished": True,
    }
    out = tmp_path / "commands.mcap"
    replay_params = {
        "bag": str(bag),
        "output": str(out),
        "mode": "clock",
        "rate": 0.0,  # as fast as possible
        "drain_timeout": 240.0,
    }
    planner_file = write_params(tmp_path / "planner.yaml", "deploy_planner", planner_params)
    replay_file = write_params(tmp_path / "replay.yaml", "decision_point_replay", replay_params)
    with open(tmp_path / "planner.log", "w") as plog:
        planner = subprocess.Popen(
            [*node_command("deploy_planner"), "--ros-args", "--params-file", str(planner_file)],
            env=ros_env,
            stdout=plog,
            stderr=subprocess.STDOUT,
        )
        try:
            replay = subprocess.run(
                [*node_command("decision_point_replay"), "--ros-args", "--params-file", str(replay_file)],
                env=ros_env,
                capture_output=True,
                text=True,
                timeout=600,
            )
            planner_rc = planner.wait(timeout=60)
        finally:
            if planner.poll() is None:
                planner.kill()
                planner.wait()
    log = (tmp_path / "planner.log").read_text(errors="replace")
    assert replay.returncode == 0, replay.stdout + replay.stderr
    assert planner_rc == 0, log[-2000:]
    assert f"published {CARRIERS * STAGES} points" in replay.stdout + replay.stderr
    commands = read_deploy_commands(out)
    keys = [(c.carrier_id, c.stage) for c in commands]
    assert len(keys) == len(set(keys)) == CARRIERS * STAGES  # every command arrived, each once
    assert "timed out" not in log and "within stage_timeout" not in log

    dep = np.zeros((CARRIERS, STAGES), dtype=bool)
    for c in commands:
        dep[ids.index(c.carrier_id), c.stage] = c.deploy
    assert dep.sum(axis=1).tolist() == [PASSENGERS] * CARRIERS
    assert not np.any(dep & np.isnan(obs))
    # the same decisions as evaluate (run_trial) on these observations: nothing dropped or reordered
    from marsupial_deploy_ros.mission.config import config_from_parameters
    from marsupial_deploy_ros.planning.evaluation import run_trial

    cfg = config_from_parameters({k: v for k, v in planner_params.items() if k != "exit_when_finished"})
    np.testing.assert_array_equal(dep, run_trial(cfg.problem(), cfg.new_planner(), obs).deployments)
