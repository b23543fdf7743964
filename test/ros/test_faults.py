"""Faults with real node processes: planner SIGKILL + journal restart, carrier timeout and rejoin,
replay resume, damaged recordings and bad configurations (non-zero exit with one line)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from child_runs import Run, run_in_child
from ros_helpers import deployments_of, make_mission

from marsupial_deploy_ros.demo import node_command, reserved_domain_id, write_params
from marsupial_deploy_ros.demo import ros_env as env_for_domain
from marsupial_deploy_ros.io.bags import read_deploy_commands, write_decision_points, write_messages
from marsupial_deploy_ros.io.messages import DecisionPointRecord

pytestmark = pytest.mark.ros


class Processes:
    """Node processes of one test; every one still running at the end is killed (by its pid)."""

    def __init__(self, tmp_path: Path) -> None:
        self.tmp_path = tmp_path
        self.procs: list[tuple[subprocess.Popen, Path]] = []

    def start(self, script: str, params: dict, env: dict, name: str) -> subprocess.Popen:
        node = {"deploy_planner": "deploy_planner", "decision_point_replay": "decision_point_replay"}[script]
        params_file = write_params(self.tmp_path / f"{name}.yaml", node, params)
        log = self.tmp_path / f"{name}.log"
        with open(log, "w") as out:
            proc = subprocess.Popen(
                [*node_command(script), "--ros-args", "--params-file", str(params_file)],
                env=env,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        self.procs.append((proc, log))
        return proc

    def log(self, proc: subprocess.Popen) -> str:
        for p, path in self.procs:
            if p is proc:
                return path.read_text(errors="replace")
        return ""

    def cleanup(self) -> None:
        for proc, _ in self.procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()


@pytest.fixture
def procs(tmp_path):
    p = Processes(tmp_path)
    yield p
    p.cleanup()


def wait_for(predicate, timeout: float, interval: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return predicate()


def journal_stages(path: Path) -> list[dict]:
    """The complete stage records of a journal (a torn last line is not a record)."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
        except ValueError:
            continue
        if record.get("kind") == "stage":
            out.append(record)
    return out


def journal_deployments(records: list[dict], carriers: tuple[str, ...], stages: int) -> np.ndarray:
    dep = np.zeros((len(carriers), stages), dtype=bool)
    for record in records:
        for cmd in record["commands"]:
            dep[carriers.index(cmd["carrier_id"]), int(cmd["stage"])] = bool(cmd["deploy"])
    return dep


# ----------------------------------------------------------------------------- planner restart


@pytest.mark.slow
def test_planner_sigkill_mid_mission_then_restart_with_the_journal(ros_env, tmp_path, procs) -> None:
    """Kill -9 the planner mid-mission; a new planner on the same journal finishes the mission:
    every deployment made before the kill is kept, none is repeated, every passenger is deployed."""
    carriers = ("a", "b", "c", "d")
    passengers = (3, 3, 2, 4)
    mission = make_mission(tmp_path, carriers=carriers, stages=40, passengers=passengers, seed=4)
    journal = tmp_path / "journal.jsonl"
    planner_params = {
        "scenario": str(mission["scenario"]),
        "algorithm": "mcts_ssap",
        "iterations": 400,
        "seed": 3,
        "journal": str(journal),
        "stage_timeout": 30.0,
        "exit_when_finished": True,
    }
    replay_params = {"bag": str(mission["bag"]), "mode": "lockstep", "lockstep_timeout": 120.0}
    p1 = procs.start("deploy_planner", planner_params, ros_env, "planner1")
    r1 = procs.start(
        "decision_point_replay", {**replay_params, "output": str(tmp_path / "out1.mcap")}, ros_env, "replay1"
    )
    assert wait_for(lambda: len(journal_stages(journal)) >= 12 or p1.poll() is not None, 180.0)
    assert p1.poll() is None, procs.log(p1)
    os.kill(p1.pid, signal.SIGKILL)
    p1.wait()
    os.kill(r1.pid, signal.SIGKILL)
    r1.wait()
    before = journal_stages(journal)
    k = len(before)
    assert 12 <= k < 40, k
    dep_before = journal_deployments(before, carriers, 40)

    # Phase 2 on a fresh domain: no stale DDS participant of the killed processes can swallow the
    # first points; the journal file is the only thing carried over. The replay starts again at
    # stage 0: the planner answers decided stages with the journalled commands (idempotent).
    with reserved_domain_id() as domain:
        env2 = env_for_domain(domain)
        p2 = procs.start("deploy_planner", planner_params, env2, "planner2")
        assert wait_for(lambda: "starting at stage" in procs.log(p2) or p2.poll() is not None, 60.0)
        assert f"starting at stage {k}" in procs.log(p2), procs.log(p2)
        r2 = procs.start(
            "decision_point_replay", {**replay_params, "output": str(tmp_path / "out2.mcap")}, env2, "replay2"
        )
        assert r2.wait(timeout=300) == 0, procs.log(r2)
        assert p2.wait(timeout=60) == 0, procs.log(p2)

    after = journal_stages(journal)
    assert [r["stage"] for r in after] == list(range(40))  # every stage decided exactly once
    assert after[:k] == before  # nothing decided before the kill was changed
    dep = journal_deployments(after, carriers, 40)
    assert np.array_equal(dep[:, :k], dep_before[:, :k])
    assert dep.sum(axis=1).tolist() == list(passengers)  # every passenger, none beyond the payload
    assert not np.any(dep & ~mission["valid"])
    # what the carriers received after the restart is exactly the journal
    received = deployments_of(read_deploy_commands(tmp_path / "out2.mcap"), list(carriers), 40)
    np.testing.assert_array_equal(received, dep)
    assert f"recovered {k} decided stages" in procs.log(p2)


@pytest.mark.slow
def test_planner_sigkill_and_restart_while_the_carriers_keep_waiting(ros_env, tmp_path, procs) -> None:
    """The carriers (replay, lockstep) stay up and re-send unanswered points; only the planner is
    killed and restarted on the same domain and journal. The mission finishes as if nothing happened
    to the deployments: none lost, none repeated, every passenger out."""
    carriers = ("a", "b", "c")
    passengers = (3, 2, 3)
    mission = make_mission(tmp_path, carriers=carriers, stages=30, passengers=passengers, seed=6)
    journal = tmp_path / "journal.jsonl"
    planner_params = {
        "scenario": str(mission["scenario"]),
        "algorithm": "mcts_ssap",
        "iterations": 400,
        "seed": 1,
        "journal": str(journal),
        "exit_when_finished": True,
    }
    out = tmp_path / "out.mcap"
    replay = procs.start(
        "decision_point_replay",
        {
            "bag": str(mission["bag"]),
            "mode": "lockstep",
            "lockstep_timeout": 120.0,
            "resend_period": 1.0,
            "output": str(out),
        },
        ros_env,
        "replay",
    )
    p1 = procs.start("deploy_planner", planner_params, ros_env, "planner1")
    assert wait_for(lambda: len(journal_stages(journal)) >= 10 or p1.poll() is not None, 180.0)
    os.kill(p1.pid, signal.SIGKILL)
    p1.wait()
    before = journal_stages(journal)
    k = len(before)
    assert 10 <= k < 30, k
    p2 = procs.start("deploy_planner", planner_params, ros_env, "planner2")
    assert replay.wait(timeout=300) == 0, procs.log(replay)
    assert p2.wait(timeout=60) == 0, procs.log(p2)
    after = journal_stages(journal)
    assert [r["stage"] for r in after] == list(range(30))
    assert after[:k] == before
    dep = journal_deployments(after, carriers, 30)
    assert dep.sum(axis=1).tolist() == list(passengers)
    assert not np.any(dep & ~mission["valid"])
    received = deployments_of(read_deploy_commands(out), list(carriers), 30)
    np.testing.assert_array_equal(received, dep)  # the carriers got exactly the journalled decisions


@pytest.mark.slow
def test_replay_resumes_from_the_journals_next_stage(ros_env, tmp_path, procs) -> None:
    """Planner restarted on its journal, replay resumed with start_stage = first undecided stage."""
    carriers = ("a", "b", "c")
    mission = make_mission(tmp_path, carriers=carriers, stages=12, passengers=(2, 2, 1), seed=8)
    journal = tmp_path / "journal.jsonl"
    planner_params = {
        "scenario": str(mission["scenario"]),
        "algorithm": "ssap",
        "journal": str(journal),
        "exit_when_finished": True,
    }
    # first run: only stages 0..4 exist in a cut-down recording
    first = [r for r in mission["records"] if r.stage < 5]
    part = write_decision_points(tmp_path / "first.mcap", first)
    p1 = procs.start("deploy_planner", planner_params, ros_env, "planner1")
    # the cut-down recording does not end the missions: a later replay continues them
    r1 = procs.start(
        "decision_point_replay",
        {"bag": str(part), "mode": "lockstep", "mark_last": False},
        ros_env,
        "replay1",
    )
    assert r1.wait(timeout=120) == 0, procs.log(r1)
    assert wait_for(lambda: len(journal_stages(journal)) == 5, 30.0)
    os.kill(p1.pid, signal.SIGKILL)
    p1.wait()
    with reserved_domain_id() as domain:
        env2 = env_for_domain(domain)
        p2 = procs.start("deploy_planner", planner_params, env2, "planner2")
        assert wait_for(lambda: "starting at stage 5" in procs.log(p2) or p2.poll() is not None, 60.0)
        r2 = procs.start(
            "decision_point_replay",
            {
                "bag": str(mission["bag"]),
                "mode": "lockstep",
                "start_stage": 5,
                "output": str(tmp_path / "o.mcap"),
            },
            env2,
            "replay2",
        )
        assert r2.wait(timeout=120) == 0, procs.log(r2)
        assert p2.wait(timeout=60) == 0, procs.log(p2)
    commands = read_deploy_commands(tmp_path / "o.mcap")
    assert {c.stage for c in commands} == set(range(5, 12))  # only the resumed stages were played
    dep = journal_deployments(journal_stages(journal), carriers, 12)
    assert dep.sum(axis=1).tolist() == [2, 2, 1]
    assert not np.any(dep & ~mission["valid"])
    # a deterministic planner resumed from the journal decides what an uninterrupted run decides
    from marsupial_deploy_ros.experiments.sweep import evaluate
    from marsupial_deploy_ros.io.specs import load_scenario

    scenario = load_scenario(mission["scenario"])
    whole = evaluate(scenario.problem, "ssap", scenario.trials, seed=0).trials[0].deployments
    np.testing.assert_array_equal(dep, whole)


# ----------------------------------------------------------------------------- carrier timeout


@pytest.mark.slow
def test_silent_carrier_times_out_and_rejoins(ros_env, ros_context, tmp_path, procs) -> None:
    """Carrier b says nothing at stages 2 and 3: after stage_timeout the mission goes on without it
    (its stage counts invalid, diagnostics say so); it reports again at stage 4 and is planned for."""
    from diagnostic_msgs.msg import DiagnosticArray
    from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from marsupial_deploy_ros.io.messages import decision_point_topic, deploy_command_topic, fill_point

    carriers, stages = ("a", "b", "c"), 8
    params = {
        "carrier_ids": list(carriers),
        "passengers": [1, 2, 1],
        "num_stages": stages,
        "prior": "poisson:lam=4",
        "algorithm": "ssap",
        "stage_timeout": 1.0,
        "exit_when_finished": True,
    }
    planner = procs.start("deploy_planner", params, ros_env, "planner")
    import rclpy

    node = rclpy.create_node("carriers", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    got: dict[tuple[str, int], object] = {}
    diagnostics: list[tuple[str, str]] = []
    reliable = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(
        depth=100, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
    pubs = {c: node.create_publisher(DecisionPoint, decision_point_topic(c), reliable) for c in carriers}
    for c in carriers:
        node.create_subscription(
            DeployCommand,
            deploy_command_topic(c),
            lambda m: got.setdefault((m.carrier_id, m.stage), m),
            latched,
        )
    node.create_subscription(
        DiagnosticArray,
        "/diagnostics",
        lambda m: diagnostics.extend((s.hardware_id, s.message) for s in m.status),
        QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE),
    )

    def spin_until(done, timeout, every=None):
        """Spin until done() (`timeout` is a hang guard), calling every() each 0.5 s meanwhile."""
        deadline, last = time.monotonic() + timeout, -1.0
        while not done() and time.monotonic() < deadline and planner.poll() is None:
            if every is not None and time.monotonic() - last >= 0.5:
                every()
                last = time.monotonic()
            executor.spin_once(timeout_sec=0.05)
        return done()

    values = {"a": [1, 1, 1, 1, 9, 1, 1, 1], "b": [1, 1, 0, 0, 1, 1, 1, 1], "c": [9, 1, 1, 1, 1, 1, 1, 1]}

    def send(j: int) -> None:
        """Stage j's unanswered points, as the carriers (re-)send them (b is out of radio range at
        stages 2 and 3); a point lost while discovery settles is so sent again, not assumed away."""
        for c in carriers:
            if (c == "b" and j in (2, 3)) or (c, j) in got:
                continue
            record = DecisionPointRecord(
                stamp_ns=time.time_ns(), carrier_id=c, stage=j, valid=True, value=float(values[c][j])
            )
            pubs[c].publish(fill_point(DecisionPoint(), record))

    try:
        assert spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 60.0), (
            procs.log(planner)
        )
        for j in range(stages):
            done = lambda j=j: all((c, j) in got for c in carriers)  # noqa: E731
            assert spin_until(done, 30.0, lambda j=j: send(j)), (j, procs.log(planner))
        assert spin_until(lambda: any(h == "b" and "stage_timeout" in m for h, m in diagnostics), 10.0)
    finally:
        executor.shutdown()
        node.destroy_node()
    for j in (2, 3):
        cmd = got[("b", j)]
        assert not cmd.deploy and math.isnan(cmd.value)  # counted invalid, never deployed
    dep = np.array([[got[(c, j)].deploy for j in range(stages)] for c in carriers])
    assert dep.sum(axis=1).tolist() == [1, 2, 1]  # b rejoined and got both passengers out
    assert dep[1, 4:].any()
    assert planner.wait(timeout=30) == 0
    log = procs.log(planner)
    assert "no point for stage 2 within stage_timeout" in log and "reporting again (stage 4)" in log


# ----------------------------------------------------------------------------- bad recordings


def _good_bag(tmp_path: Path, storage: str = "mcap") -> Path:
    records = [
        DecisionPointRecord(
            stamp_ns=10**9 * (j + 1) + c, carrier_id=cid, stage=j, valid=True, value=float(j + c)
        )
        for j in range(40)
        for c, cid in enumerate(("a", "b"))
    ]
    return write_decision_points(
        tmp_path / f"good{'.mcap' if storage == 'mcap' else '.db3'}", records, storage=storage
    )


def _damaged(tmp_path: Path, kind: str) -> Path:
    if kind == "truncated_mcap":
        bag = _good_bag(tmp_path)
        data = bag.read_bytes()
        bag.write_bytes(data[: len(data) * 2 // 3])
        return bag
    if kind == "corrupt_mcap":
        bag = _good_bag(tmp_path)
        data = bytearray(bag.read_bytes())
        mid = len(data) // 2
        data[mid : mid + 64] = b"\xff" * 64
        bag.write_bytes(bytes(data))
        return bag
    if kind == "garbage_mcap":
        bag = tmp_path / "garbage.mcap"
        bag.write_bytes(os.urandom(2000))
        return bag
    if kind == "truncated_db3":
        bag = _good_bag(tmp_path, "sqlite3")
        data = bag.read_bytes()
        bag.write_bytes(data[: len(data) // 2])
        return bag
    if kind == "wrong_type":
        return write_messages(
            tmp_path / "wrong.mcap", [("/a/decision_point", "std_msgs/msg/String", {"data": "hi"}, 10**9)]
        )
    if kind == "missing_topics":
        return write_messages(
            tmp_path / "other.mcap", [("/chatter", "std_msgs/msg/String", {"data": "hi"}, 10**9)]
        )
    if kind == "missing_file":
        return tmp_path / "nope.mcap"
    raise AssertionError(kind)


DAMAGE = [
    "truncated_mcap",
    "corrupt_mcap",
    "garbage_mcap",
    "truncated_db3",
    "wrong_type",
    "missing_topics",
    "missing_file",
]


@pytest.fixture(scope="module")
def damaged_replays(module_ros_env, tmp_path_factory) -> dict[str, tuple[Path, Run | None]]:
    """decision_point_replay on every damaged recording of DAMAGE, one child process for them all
    (each through the console script, with its own timeout): {kind: (bag, run or None if it hung)}."""
    bags, argvs = {}, []
    for kind in DAMAGE:
        root = tmp_path_factory.mktemp(kind)
        bags[kind] = _damaged(root, kind)
        params = write_params(
            root / "replay.yaml",
            "decision_point_replay",
            {"bag": str(bags[kind]), "wait_for_subscribers": 0.0},
        )
        argvs.append(["decision_point_replay", "--ros-args", "--params-file", str(params)])
    runs = run_in_child(
        argvs,
        target="marsupial_deploy_ros.nodes.console:decision_point_replay",
        timeout=120,
        env=module_ros_env,
        preload=["marsupial_deploy_ros.nodes.decision_point_replay"],
    )
    return {kind: (bags[kind], run) for kind, run in zip(DAMAGE, runs, strict=True)}


@pytest.mark.parametrize("kind", DAMAGE)
def test_damaged_recording_makes_replay_exit_non_zero_with_one_line(kind, damaged_replays) -> None:
    bag, run = damaged_replays[kind]
    assert run is not None, f"decision_point_replay on {kind} did not exit within 120 s"
    assert run.returncode != 0
    text = run.stdout + run.stderr
    assert "Traceback" not in text, text
    errors = [line for line in run.stderr.splitlines() if "error" in line.lower()]
    assert len(errors) == 1, run.stderr
    assert errors[0].startswith("decision_point_replay: error:") and str(bag.name) in errors[0], errors[0]


@pytest.mark.slow
def test_damaged_recording_plays_its_readable_part_only_with_allow_partial(ros_env, tmp_path, procs) -> None:
    bag = _damaged(tmp_path, "truncated_mcap")
    planner = procs.start(
        "deploy_planner",
        {
            "carrier_ids": ["a", "b"],
            "passengers": 1,
            "num_stages": 40,
            "prior": "poisson:lam=4",
            "algorithm": "ssap",
        },
        ros_env,
        "planner",
    )
    out = tmp_path / "partial_out.mcap"
    replay = procs.start(
        "decision_point_replay",
        {"bag": str(bag), "allow_partial": True, "output": str(out), "lockstep_timeout": 30.0},
        ros_env,
        "replay",
    )
    assert replay.wait(timeout=180) == 0, procs.log(replay)
    log = procs.log(replay)
    assert "allow_partial" in log and "Traceback" not in log
    stages = {c.stage for c in read_deploy_commands(out)}
    assert stages and max(stages) < 39  # the readable part only, not invented
    assert stages == set(range(max(stages) + 1))
    assert planner.poll() is None  # the planner keeps waiting for the rest of the mission


# ----------------------------------------------------------------------------- bad configuration

GOOD = {
    "carrier_ids": ["a", "b"],
    "passengers": [1, 1],
    "num_stages": 4,
    "prior": "poisson:lam=4",
    "algorithm": "ssap",
}


BAD_CONFIGURATIONS = [
    ({"carrier_ids": []}, "carrier_ids"),
    ({"passengers": "two"}, "passengers"),
    ({"prior": "zeta:s=2"}, "prior"),
    ({"passengers": [1, 9]}, "passengers"),
    ({"num_stages": 0}, "num_stages"),
    ({"algorithm": "oracle"}, "algorithm"),
    ({"stage_timeout": -1.0}, "stage_timeout"),
    ({"pasengers": 1}, "pasengers"),
    ({"journal": "/proc/no/such/dir/j.jsonl"}, "journal"),
]


@pytest.fixture(scope="module")
def bad_planners(module_ros_env, tmp_path_factory) -> list[Run | None]:
    """deploy_planner started with each bad configuration (BAD_CONFIGURATIONS, then one bad -p on the
    command line), one child process for them all, each through the console script."""
    root = tmp_path_factory.mktemp("bad_configuration")
    argvs = []
    for i, (changes, _name) in enumerate(BAD_CONFIGURATIONS):
        params = {**GOOD, **changes}
        if "carrier_ids" in changes and not changes["carrier_ids"]:
            params.pop("carrier_ids")  # an empty list cannot be typed in a params file; missing = empty
        path = write_params(root / f"planner{i}.yaml", "deploy_planner", params)
        argvs.append(["deploy_planner", "--ros-args", "--params-file", str(path)])
    path = write_params(root / "planner.yaml", "deploy_planner", GOOD)
    argvs.append(["deploy_planner", "--ros-args", "--params-file", str(path), "-p", "num_stages:=abc"])
    return run_in_child(
        argvs,
        target="marsupial_deploy_ros.nodes.console:deploy_planner",
        timeout=120,
        env=module_ros_env,
        preload=["marsupial_deploy_ros.nodes.deploy_planner"],
    )


@pytest.mark.parametrize(("case", "name"), [(i, name) for i, (_, name) in enumerate(BAD_CONFIGURATIONS)])
def test_bad_configuration_exits_non_zero_with_one_line(case, name, bad_planners) -> None:
    run = bad_planners[case]
    assert run is not None, f"deploy_planner with {BAD_CONFIGURATIONS[case][0]} did not exit within 120 s"
    assert run.returncode != 0
    assert "Traceback" not in run.stdout + run.stderr
    lines = [line for line in run.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, run.stderr
    assert lines[0].startswith("deploy_planner: error:") and name in lines[0], lines[0]


def test_bad_parameter_on_the_command_line_exits_non_zero(bad_planners) -> None:
    run = bad_planners[-1]
    assert run is not None, "deploy_planner with -p num_stages:=abc did not exit within 120 s"
    assert run.returncode != 0
    assert "Traceback" not in run.stderr
    lines = [line for line in run.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "num_stages" in lines[0], run.stderr
