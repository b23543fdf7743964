"""The whole on-robot loop as separate processes: raw LiDAR recording -> three frontier_value_source
-> deploy_planner -> three passenger_release -> detach topics (and the failure paths)."""

from __future__ import annotations

import ast

import numpy as np
import pytest
from onboard_helpers import (
    Listener,
    logs,
    player_command,
    raw_recording,
    release_command,
    source_command,
    start,
    stop,
)
from ros_helpers import deployments_of

from marsupial_deploy_ros.cli import main as cli_main
from marsupial_deploy_ros.demo import node_command, write_params, write_scenario

CARRIERS = ("r1", "r2", "r3")
PASSENGERS = {c: [f"{c}_d1", f"{c}_d2"] for c in CARRIERS}
STAGES = 8  # 14 m paths, a point every 2 m (0, 2, ..., 14)
PRIOR_LAM = 150.0
PATHS = {
    "r1": np.array([[1.0, 1.5, 0.4], [15.0, 1.5, 0.4]]),
    "r2": np.array([[28.0, 3.0, 0.4], [14.0, 3.0, 0.4]]),
    "r3": np.array([[8.0, 4.5, 0.4], [22.0, 4.5, 0.4]]),
}
SOURCE = {
    "max_range": 8.0,
    "sensor_z": 0.6,
    "spacing": 2.0,
    "num_stages": STAGES,
    "passengers": 2,
    "pending_scans": 500,
}

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def planner_params(tmp_path, **extra):
    params = {
        "carrier_ids": list(CARRIERS),
        "passengers": [2, 2, 2],
        "num_stages": STAGES,
        "prior": f"poisson:lam={PRIOR_LAM:g}",
        "algorithm": "mcts_ssap",
        "iterations": 200,
        "seed": 5,
        "stage_timeout": 60.0,
        "exit_when_finished": True,
        "trust_carrier_counts": True,
        **extra,
    }
    return write_params(tmp_path / "planner.yaml", "deploy_planner", params)


def run_loop(ros_context, ros_env, tmp_path, release_params, listen_to, journal=None, setup=None, gap=0.05):
    bag = raw_recording(tmp_path / "raw.mcap", PATHS)
    listener = Listener(ros_context, CARRIERS, listen_to)
    on_spin = setup(listener) if setup is not None else None
    extra = {"journal": str(journal)} if journal else {}
    procs = [
        start(
            [
                *node_command("deploy_planner"),
                "--ros-args",
                "--params-file",
                str(planner_params(tmp_path, **extra)),
            ],
            ros_env,
            tmp_path / "planner.log",
        )
    ]
    procs += [start(source_command(c, SOURCE), ros_env, tmp_path / f"source_{c}.log") for c in CARRIERS]
    procs += [
        start(release_command(c, release_params[c]), ros_env, tmp_path / f"release_{c}.log") for c in CARRIERS
    ]
    planner = procs[0]
    try:
        # planner + listener read the points; source + release + listener the commands
        assert listener.wait_for_graph(CARRIERS, 2, 3, 60.0), logs(tmp_path)
        listener.spin_until(lambda: False, 1.0)  # discovery settles on the nodes' side too
        procs.append(start(player_command(bag, "--gap", str(gap)), ros_env, tmp_path / "player.log"))

        def finished() -> bool:
            if on_spin is not None:
                on_spin(listener)
            return planner.poll() is not None

        assert listener.spin_until(finished, 240.0, procs), logs(tmp_path)
        assert planner.returncode == 0, logs(tmp_path)
        listener.spin_until(lambda: False, 2.0)  # releases in flight finish, detaches arrive
    finally:
        stop(procs)
        listener.close()
    return listener


def evaluate_on(points, tmp_path):
    """Deployments of `marsupial-deploy evaluate` on a scenario holding the published points."""
    import json

    values = {c: [None] * STAGES for c in CARRIERS}
    positions = {c: [[0.0, 0.0, 0.0]] * STAGES for c in CARRIERS}
    for c in CARRIERS:
        for p in points[c]:
            values[c][p.stage] = int(p.value) if p.valid else None
            positions[c][p.stage] = list(p.position)
    scenario = {
        "name": "onboard",
        "carriers": list(CARRIERS),
        "passengers": {c: 2 for c in CARRIERS},
        "stages": STAGES,
        "prior": {"family": "poisson", "lam": PRIOR_LAM},
        "positions": positions,
        "observations": values,
    }
    path = tmp_path / "published.yaml"
    write_scenario(path, scenario, "the points the sources published")
    out = tmp_path / "evaluate.json"
    argv = [
        "evaluate",
        str(path),
        "--algorithm",
        "mcts_ssap",
        "--seed",
        "5",
        "--iterations",
        "200",
        "--json",
        str(out),
    ]
    assert cli_main(argv) == 0
    dep = np.zeros((len(CARRIERS), STAGES), dtype=bool)
    for cid, j in json.loads(out.read_text())["trials"][0]["deployments"]:
        dep[CARRIERS.index(cid), int(j)] = True
    return dep


def test_lidar_to_released_passengers(ros_context, ros_env, tmp_path):
    release = {
        c: {"passengers": PASSENGERS[c], "retry_period": 0.2, "release_deadline": 5.0} for c in CARRIERS
    }
    listener = run_loop(ros_context, ros_env, tmp_path, release, PASSENGERS)
    for c in CARRIERS:
        assert [p.stage for p in listener.points[c]] == list(range(STAGES)), logs(tmp_path)
        assert all(p.valid for p in listener.points[c])
    commands = [r for c in CARRIERS for r in listener.commands[c]]
    planned = deployments_of(commands, list(CARRIERS), STAGES)
    assert planned.sum(axis=1).tolist() == [2, 2, 2]
    # the planner decided what evaluate decides on the points the sources published
    np.testing.assert_array_equal(planned, evaluate_on(listener.points, tmp_path))
    # every passenger released exactly once, and none before its deploy command. Only causality is
    # asserted: the command and the detach come from two processes on two topics, so their arrival
    # order here is not guaranteed, but the release node detaches passenger k only after it received
    # the carrier's k-th deploy command, stamped (system clock) before it was published.
    names = [(c, n) for c, n, _t in listener.detached]
    assert sorted(names) == sorted((c, n) for c in CARRIERS for n in PASSENGERS[c]), names
    for c in CARRIERS:
        deploys = [r for r in listener.commands[c] if r.deploy]
        stages = [int(j) for j in np.flatnonzero(planned[CARRIERS.index(c)])]
        assert [r.stage for r in deploys] == stages, [(r.stage, r.stamp_ns) for r in deploys]
        for k, name in enumerate(PASSENGERS[c]):
            (arrived,) = listener.detached_ns[(c, name)]
            assert arrived > deploys[k].stamp_ns, (c, name, arrived, [(r.stage, r.stamp_ns) for r in deploys])
        # the carrier's points report what is still aboard before each stage's decision
        aboard = [p.passengers_remaining for p in listener.points[c]]
        assert aboard == [2 - int(planned[CARRIERS.index(c), :j].sum()) for j in range(STAGES)], aboard


class Operator:
    """Answers r3's confirmation requests: no to the first deployment, yes to the others."""

    def __init__(self, listener) -> None:
        from std_srvs.srv import SetBool

        self.client = listener.node.create_client(SetBool, "/r3/passenger_release/confirm")
        self.answers: list[bool] = []  # answers the release node accepted
        self.future = None
        self.next_try = 0.0

    def __call__(self, listener) -> None:
        import time

        from std_srvs.srv import SetBool

        if self.future is not None:
            if not self.future.done():
                return
            if self.future.result().success:
                self.answers.append(self.asked)
            self.future = None
        deploys = sum(1 for r in listener.commands["r3"] if r.deploy)
        if (
            len(self.answers) >= deploys
            or time.monotonic() < self.next_try
            or not self.client.service_is_ready()
        ):
            return
        self.asked = bool(self.answers)  # the first answer is no
        self.future = self.client.call_async(SetBool.Request(data=self.asked))
        self.next_try = time.monotonic() + 0.2


def journal_deployments(path):
    """(C,) deployments per carrier the planner ended with (commands minus the ones it took back)."""
    import json

    count = np.zeros(len(CARRIERS), dtype=int)
    returned = 0
    for line in path.read_text().splitlines():
        rec = json.loads(line)
        if rec.get("kind") != "stage":
            continue
        for c, back in enumerate(rec.get("returned", [[]] * len(CARRIERS))):
            count[c] -= len(back)
            returned += len(back)
        for c, cmd in enumerate(rec["commands"]):
            count[c] += bool(cmd["deploy"])
    return count, returned


def test_failed_and_refused_releases_keep_passengers_aboard(ros_context, ros_env, tmp_path):
    release = {
        "r1": {"passengers": PASSENGERS["r1"], "retry_period": 0.2, "release_deadline": 1.0},
        "r2": {
            "passengers": PASSENGERS["r2"],
            "release_topic": "",
            "release_service": "<passenger>/release",
            "retry_period": 0.2,
            "release_deadline": 1.0,
        },
        "r3": {
            "passengers": PASSENGERS["r3"],
            "require_confirmation": True,
            "confirm_deadline": 30.0,
            "on_no_answer": "skip",
        },
    }
    # nobody listens on r1_d1's detach topic; r2_d1's release service fails, r2_d2's works
    listen = {"r1": ["r1_d2"], "r3": PASSENGERS["r3"]}
    journal = tmp_path / "journal.jsonl"
    calls = {}

    def setup(listener):
        listener.listen_diagnostics()
        calls["r2_d1"] = listener.serve_trigger("/r2/r2_d1/release", False, "latch jammed")
        calls["r2_d2"] = listener.serve_trigger("/r2/r2_d2/release", True)
        return Operator(listener)

    listener = run_loop(
        ros_context, ros_env, tmp_path, release, listen, journal=journal, setup=setup, gap=0.2
    )
    text = logs(tmp_path)
    status = {c: listener.status.get(f"passenger_release: {c}", {}) for c in CARRIERS}
    aboard = {c: ast.literal_eval(status[c].get("aboard", "None")) for c in CARRIERS}
    released = {c: ast.literal_eval(status[c].get("released", "None")) for c in CARRIERS}
    detached = [(c, n) for c, n, _t in listener.detached]
    assert len(detached) == len(set(detached)), detached  # never twice
    for c in CARRIERS:
        assert aboard[c] is not None and released[c] is not None, text
        # every passenger is released or still aboard (reported), never both, never lost
        assert sorted(aboard[c] + released[c]) == sorted(PASSENGERS[c]), (c, aboard[c], released[c])
    assert "r1_d1" in aboard["r1"] and "no listener" in text
    assert set(released["r1"]) == {n for c, n in detached if c == "r1"}
    assert "r2_d1" in aboard["r2"] and len(calls["r2_d1"]) >= 2 and "latch jammed" in text  # retried
    assert len(calls["r2_d2"]) == int("r2_d2" in released["r2"]) <= 1
    assert set(released["r3"]) == {n for c, n in detached if c == "r3"}
    assert "operator said no" in text
    # the planner took the carriers' larger counts as the truth (journalled), and never counted a
    # passenger as deployed twice or beyond the payload
    planned, returned = journal_deployments(journal)
    assert returned >= 1 and "did not happen" in text
    for i, c in enumerate(CARRIERS):
        assert len(released[c]) <= planned[i] <= 2
