"""Hybrid mode: the central planner takes the carriers' announced decisions (FleetState on the fleet
topic) as facts; with carrier_planner processes it can die mid-mission and come back."""

from __future__ import annotations

import math
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand, FleetState, MissionStatus
from onboard_helpers import logs, start, stop
from ros_helpers import mission_params, spin_until

from marsupial_deploy_ros.demo import node_command, write_scenario
from marsupial_deploy_ros.io.messages import (
    DecisionPointRecord,
    FleetStateRecord,
    fill_fleet_state,
    fill_point,
)
from marsupial_deploy_ros.mission.coordinator import LOCAL
from marsupial_deploy_ros.mission.parameters import ParameterError
from marsupial_deploy_ros.nodes.common import FLEET_TOPIC, latched_qos, qos_commands, qos_fleet, qos_points
from marsupial_deploy_ros.nodes.deploy_planner import DeployPlanner, mission_config

CARRIERS = ("a", "b")


@pytest.mark.parametrize(
    ("name", "value"), [("command_topic", "/a/abs"), ("command_topic", ""), ("fleet_topic", "fleet//state")]
)
def test_bad_topic_parameters_are_one_line_errors(name, value) -> None:
    with pytest.raises(ParameterError, match=rf"^parameter '{name}': .*topic name"):
        mission_config(mission_params(**{name: value}))
    assert mission_config(mission_params(fleet_topic=""))[1].fleet_topic == ""  # empty: off


def test_diagnostics_list_a_carriers_local_and_overridden_stages() -> None:
    from marsupial_deploy_ros.mission.coordinator import Announcement, Coordinator, PointIn
    from marsupial_deploy_ros.nodes.deploy_planner import status_values

    coord = Coordinator(mission_config(mission_params())[0])
    coord.on_point(PointIn("a", 0, True, 30.0), 0.0)
    coord.on_point(PointIn("b", 0, True, 1.0), 0.0)
    assert coord.command("a", 0).deploy
    coord.on_announcement(Announcement("a", 0, False), 0.1)
    pairs = dict(status_values(coord.status()))
    assert pairs["a.local_stages"] == "[0]" and pairs["a.overridden_stages"] == "[0]"
    assert pairs["counters.overrides"] == "1" and "b.local_stages" not in pairs


class Fleet:
    """A test node standing in for the carriers: points, FleetState announcements, and what the
    planner publishes on <carrier>/central_command and ~/mission_status."""

    def __init__(self, ctx) -> None:
        from rclpy.node import Node

        self.node = Node("fleet_probe", context=ctx)
        self.central: list[DeployCommand] = []
        self.direct: list[DeployCommand] = []
        self.status: list[MissionStatus] = []
        self.points = {
            c: self.node.create_publisher(DecisionPoint, f"/{c}/decision_point", qos_points(4))
            for c in CARRIERS
        }
        self.fleet = self.node.create_publisher(FleetState, FLEET_TOPIC, qos_fleet(len(CARRIERS)))
        for c in CARRIERS:
            self.node.create_subscription(
                DeployCommand, f"/{c}/central_command", self.central.append, qos_commands(4)
            )
            self.node.create_subscription(
                DeployCommand, f"/{c}/deploy_command", self.direct.append, qos_commands(4)
            )
        self.node.create_subscription(
            MissionStatus, "/deploy_planner/mission_status", self.status.append, latched_qos()
        )

    def point(self, carrier: str, stage: int, value: float) -> None:
        record = DecisionPointRecord(0, carrier, stage, True, value, (0.0, 0.0, 0.0))
        self.points[carrier].publish(fill_point(DecisionPoint(), record))

    def announce(
        self, carrier: str, stage: int, deploy: bool, deployed: tuple[int, ...], left: int, mission: int = 1
    ) -> None:
        record = FleetStateRecord(0, carrier, mission, stage, deploy, True, left, deployed, (0.0,) * 4)
        self.fleet.publish(fill_fleet_state(FleetState(), record))

    def commands(self, carrier: str, stage: int) -> list[DeployCommand]:
        return [c for c in self.central if c.carrier_id == carrier and c.stage == stage]

    def carrier_status(self, carrier: str):
        return next(c for c in self.status[-1].carriers if c.carrier_id == carrier) if self.status else None


def test_the_planner_takes_fleet_announcements_as_facts(ros_context, tmp_path) -> None:
    """b goes on alone at stage 0 and deploys; a's stage 1 deployment came too late: a announces
    it went on. The planner publishes on central_command only, journals both facts, and its
    mission status shows them; a restart keeps them."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=ros_context)
    journal = tmp_path / "planner.journal"
    params = mission_params(command_topic="central_command", journal=str(journal))
    planner = DeployPlanner(params, context=ros_context)
    fleet = Fleet(ros_context)
    for node in (planner, fleet.node):
        executor.add_node(node)
    try:
        assert spin_until(executor, lambda: fleet.fleet.get_subscription_count() > 0, 20)
        assert spin_until(
            executor, lambda: all(p.get_subscription_count() > 0 for p in fleet.points.values()), 20
        )
        facts = lambda: planner.coordinator.counters["facts"]  # noqa: E731
        # best-effort: a carrier sends its latest state again until it is heard (as fleet_period does)
        assert spin_until(executor, lambda: fleet.announce("b", 0, True, (0,), 1) or facts() >= 1, 20)
        fleet.point("a", 0, 1.0)
        assert spin_until(executor, lambda: len(fleet.commands("a", 0)) and len(fleet.commands("b", 0)), 20)
        b0 = fleet.commands("b", 0)[0]
        assert b0.deploy and b0.algorithm == LOCAL and not fleet.commands("a", 0)[0].deploy

        fleet.point("a", 1, 30.0)
        fleet.point("b", 1, 0.0)
        assert spin_until(executor, lambda: len(fleet.commands("a", 1)) == 1, 20)
        assert fleet.commands("a", 1)[0].deploy  # commanded ... but a had already gone on
        assert spin_until(executor, lambda: fleet.announce("a", 1, False, (), 1) or facts() >= 2, 20)
        assert planner.coordinator.remaining.tolist() == [1, 1]
        assert spin_until(
            executor,
            lambda: (s := fleet.carrier_status("a")) is not None and list(s.overridden_stages) == [1],
            20,
        )
        assert list(fleet.carrier_status("b").local_stages) == [0]
        assert list(fleet.carrier_status("a").deployed_stages) == []
        assert fleet.direct == []  # deploy_command is left to the carrier_planner nodes
        kinds = [line.split('"kind":"')[1].split('"')[0] for line in journal.read_text().splitlines()]
        assert kinds == ["header", "announced", "stage", "stage", "announced"]

        # a new mission of the planner ignores the carriers' messages of the mission it ended
        from std_srvs.srv import Trigger

        assert planner._on_reset(Trigger.Request(), Trigger.Response()).success
        ignored = lambda: planner.coordinator.counters.get("other_mission", 0)  # noqa: E731
        assert spin_until(executor, lambda: fleet.announce("b", 0, True, (0,), 1) or ignored() >= 1, 20)
        assert planner.coordinator.counters["facts"] == 0
        assert spin_until(executor, lambda: fleet.announce("b", 0, True, (0,), 1, 2) or facts() >= 1, 20)
        assert planner.coordinator.status()["carriers"]["b"]["local_stages"] == [0]
    finally:
        executor.shutdown()
        fleet.node.destroy_node()
        planner.destroy_node()


# --------------------------------------------------------------------------- processes

P_CARRIERS = ("a", "b", "c")
P_PASSENGERS = {"a": 2, "b": 2, "c": 1}
P_STAGES = 6
DEADLINE = 1.0  # command_deadline: how long a carrier waits for the central command


def _mission_file(tmp_path: Path) -> tuple[Path, np.ndarray]:
    values = np.random.default_rng(5).poisson(4.0, size=(3, P_STAGES)).astype(float)
    values[0, 0] = np.nan  # a late start: a deploys nowhere at stage 0
    data = {
        "name": "hybrid_test",
        "carriers": list(P_CARRIERS),
        "passengers": P_PASSENGERS,
        "stages": P_STAGES,
        "prior": {"family": "poisson", "lam": 4.0},
        "overlaps": [[["a", j], ["b", j]] for j in range(P_STAGES)],
    }
    path = tmp_path / "hybrid.yaml"
    write_scenario(path, data, "three carriers, a and b overlapping")
    return path, values


class Carriers:
    """The test's node: the carriers' decision points out; their deploy_command (what is done),
    the central planner's central_command and mission status, and the fleet topic in."""

    def __init__(self, ctx) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node

        from marsupial_deploy_ros.io.messages import command_from_msg, fleet_state_from_msg

        self.node = Node("hybrid_test", context=ctx)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.done: dict[tuple[str, int], list] = {}  # every deploy_command, by (carrier, stage)
        self.central: list = []
        self.states: list = []
        self.status: list[MissionStatus] = []
        self.points = {
            c: self.node.create_publisher(DecisionPoint, f"/{c}/decision_point", qos_points(P_STAGES))
            for c in P_CARRIERS
        }
        for c in P_CARRIERS:
            self.node.create_subscription(
                DeployCommand,
                f"/{c}/deploy_command",
                lambda m: self.done.setdefault((m.carrier_id, m.stage), []).append(command_from_msg(m)),
                qos_commands(P_STAGES),
            )
            self.node.create_subscription(
                DeployCommand, f"/{c}/central_command", self.central.append, qos_commands(P_STAGES)
            )
        self.node.create_subscription(
            FleetState, FLEET_TOPIC, lambda m: self.states.append(fleet_state_from_msg(m)), qos_fleet(3)
        )
        self.node.create_subscription(
            MissionStatus, "/deploy_planner/mission_status", self.status.append, latched_qos()
        )

    def spin_until(self, done, timeout: float, what: str, logs_of: Path) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            assert time.monotonic() < deadline, f"timed out waiting for {what}\n{logs(logs_of)}"
            self.executor.spin_once(timeout_sec=0.05)

    def stage(self, j: int, values: np.ndarray, logs_of: Path) -> None:
        """Every carrier's point of stage j; returns once every carrier has decided it."""
        for k, c in enumerate(P_CARRIERS):
            x = float(values[k, j])
            aboard = P_PASSENGERS[c] - sum(m[0].deploy for (cid, _), m in self.done.items() if cid == c)
            record = DecisionPointRecord(
                10**18 + j,
                c,
                j,
                not math.isnan(x),
                0.0 if math.isnan(x) else x,
                (float(j), float(k), 0.0),
                aboard,
            )
            self.points[c].publish(fill_point(DecisionPoint(), record))
        self.spin_until(
            lambda: all((c, j) in self.done for c in P_CARRIERS), 60.0, f"stage {j} decisions", logs_of
        )

    def planner_status(self) -> MissionStatus | None:
        return self.status[-1] if self.status else None

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def _planner_command(params: dict[str, object]) -> list[str]:
    cmd = [*node_command("deploy_planner"), "--ros-args"]
    for k, v in params.items():
        cmd += ["-p", f"{k}:={v}"]
    return cmd


@pytest.mark.timeout(300)
@pytest.mark.parametrize("back", [4, P_STAGES], ids=["mid_mission", "after_the_carriers_finished"])
def test_planner_killed_mid_mission_then_back(ros_context, ros_env, tmp_path, back: int) -> None:
    """Hybrid mode with three carrier_planner processes: the central planner decides stages 0-1,
    is killed (SIGKILL); the carriers decide stages 2..back-1 by themselves (with back = N: the
    rest of the mission); a new planner on the same journal resumes at stage `back` from it and the
    carriers' announcements, and the mission ends with every passenger deployed exactly once, the
    planner's books equal to what the carriers did."""
    path, values = _mission_file(tmp_path)
    journal = tmp_path / "planner.journal"
    planner_params = {
        "scenario": str(path),
        "algorithm": "ssap_conflict",
        "journal": str(journal),
        "command_topic": "central_command",
        "stage_timeout": 60.0,  # never decides on timing: every stage waits for every carrier
    }
    procs: list[subprocess.Popen] = []
    fleet = Carriers(ros_context)
    try:
        for c in P_CARRIERS:
            cmd = [*node_command("carrier_planner"), "--ros-args", "-r", f"__ns:=/{c}"]
            for k, v in {
                "scenario": str(path),
                "iterations": 32,
                "command_deadline": DEADLINE,
                "fleet_period": 0.5,
            }.items():
                cmd += ["-p", f"{k}:={v}"]
            procs.append(start(cmd, ros_env, tmp_path / f"{c}.log"))
        planner = start(_planner_command(planner_params), ros_env, tmp_path / "planner1.log")
        procs.append(planner)
        fleet.spin_until(
            lambda: (
                all(p.get_subscription_count() >= 2 for p in fleet.points.values())
                and (s := fleet.planner_status()) is not None
                and s.lifecycle_state == "active"
            ),
            90.0,
            "the planner and the carriers",
            tmp_path,
        )
        for j in (0, 1):
            fleet.stage(j, values, tmp_path)
        fleet.spin_until(
            lambda: (s := fleet.planner_status()) is not None and s.stage == 2, 30.0, "stage 2", tmp_path
        )
        planner.kill()  # mid-mission, no goodbye
        planner.wait(timeout=30)

        alone = range(2, back)
        for j in alone:  # nobody to hear: every carrier decides by itself after its deadline
            fleet.stage(j, values, tmp_path)
        for c in P_CARRIERS:
            assert all(d.algorithm == "dec_rollout" for j in alone for d in fleet.done[(c, j)]), c

        fleet.status.clear()
        planner = start(_planner_command(planner_params), ros_env, tmp_path / "planner2.log")
        procs.append(planner)
        fleet.spin_until(  # journal (stages 0-1) + the carriers' FleetState (2..back-1)
            lambda: (s := fleet.planner_status()) is not None and s.stage == back, 90.0, "resume", tmp_path
        )
        for cs in fleet.planner_status().carriers:
            assert set(alone) <= set(cs.local_stages), (cs.carrier_id, list(cs.local_stages))
        for j in range(back, P_STAGES):
            fleet.stage(j, values, tmp_path)
        fleet.spin_until(
            lambda: (s := fleet.planner_status()) is not None and s.finished, 30.0, "finished", tmp_path
        )

        done = np.zeros((3, P_STAGES), dtype=bool)
        for (cid, j), msgs in fleet.done.items():
            assert len(msgs) == 1, (cid, j, msgs)  # one decision per (carrier, stage), never twice
            done[P_CARRIERS.index(cid), j] = msgs[0].deploy
        assert len(fleet.done) == len(P_CARRIERS) * P_STAGES  # every stage decided by every carrier
        assert done.sum(axis=1).tolist() == [P_PASSENGERS[c] for c in P_CARRIERS]  # nothing lost
        assert not np.any(done & np.isnan(values))  # never at an invalid stage
        truth = {c: np.flatnonzero(done[k]).tolist() for k, c in enumerate(P_CARRIERS)}

        def books() -> dict[str, list[int]]:
            s = fleet.planner_status()
            return {cs.carrier_id: list(cs.deployed_stages) for cs in s.carriers} if s else {}

        # a late command the carrier overrode is corrected by its next FleetState (re-sent each 0.5 s)
        fleet.spin_until(
            lambda: books() == truth, 30.0, f"the planner's books {books()} == {truth}", tmp_path
        )
        assert all(cs.passengers_remaining == 0 for cs in fleet.planner_status().carriers)
        log2 = tmp_path / "planner2.log"
        fleet.spin_until(lambda: "mission finished" in log2.read_text(), 30.0, "its last log line", tmp_path)
        assert "recovered 2 decided stages" in log2.read_text()
        assert all(len(msgs) == 1 for msgs in fleet.done.values())  # its late commands redo nothing
        assert "Traceback" not in logs(tmp_path)
    finally:
        fleet.close()
        stop(procs)
