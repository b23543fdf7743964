"""Load: 20 carriers x 200 stages replayed at the fastest rate through planner and replay processes;
every message is counted and none may be lost once the planner listens. (Latency numbers:
bench/latency.py, not a test.)

What the transport guarantees, and so what is asserted: a reliable, volatile topic delivers every
point published after the planner's subscription has matched the replay's publisher, in order. The
replay starts when its publishers see the planner's subscriptions (it waits for a slow start-up,
and never plays past it), but the planner may match a publisher a moment later (discovery
runs on each side apart), and a point published in that moment never reaches it. So each carrier
may lose a first few points, never a later one, and each loss is logged ("skipped stage"); the
planner then decides exactly as ``evaluate`` on the points it received (each command's ``value``
says which: NaN where it counted the carrier invalid)."""

from __future__ import annotations

import re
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
    seen = np.full((CARRIERS, STAGES), np.nan)  # what the planner decided on (NaN: counted invalid)
    for c in commands:
        dep[ids.index(c.carrier_id), c.stage] = c.deploy
        seen[ids.index(c.carrier_id), c.stage] = c.value
    assert dep.sum(axis=1).tolist() == [PASSENGERS] * CARRIERS
    assert not np.any(dep & np.isnan(seen))
    # every value received is the one sent; the points not received are each carrier's first ones,
    # and each is said in the log (a stage decided without a carrier that reported a later one)
    np.testing.assert_array_equal(seen[~np.isnan(seen)], obs[~np.isnan(seen)])
    skipped = np.zeros((CARRIERS, STAGES), dtype=bool)
    for cid, j in re.findall(r"carrier '(c\d\d)' stage: skipped stage (\d+) ", log):
        skipped[ids.index(cid), int(j)] = True
    assert not np.any(np.isnan(seen) & ~np.isnan(obs) & ~skipped)
    for c in range(CARRIERS):
        first = int(np.argmin(skipped[c]))  # stages 0..first-1 were not received, all later ones were
        assert not skipped[c, first:].any(), f"{ids[c]}: points lost after its first received one"
    # the same decisions as evaluate (run_trial) on the points received: nothing dropped or reordered
    from marsupial_deploy_ros.mission.config import config_from_parameters
    from marsupial_deploy_ros.planning.evaluation import run_trial

    cfg = config_from_parameters({k: v for k, v in planner_params.items() if k != "exit_when_finished"})
    np.testing.assert_array_equal(dep, run_trial(cfg.problem(), cfg.new_planner(), seen).deployments)
