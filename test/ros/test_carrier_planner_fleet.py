"""Three carrier_planner processes linked by a lossy relay make evaluate's dec_rollout decisions.

The relay (`mission.fleet_relay.FleetRelay` in a test node) drops and delays FleetState with the
drop sequence of ``Comms.arrivals`` for the same seed; the test steps the stages: it hands each
carrier what is due, waits until the carrier's /diagnostics shows it heard it, publishes the stage's
decision points and waits for the commands. One set of processes runs loss 0, then (after
~/reset_mission) loss 0.5.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
from onboard_helpers import logs, start, stop

from marsupial_deploy_ros.demo import node_command, write_scenario
from marsupial_deploy_ros.mission.fleet_relay import FleetRelay
from marsupial_deploy_ros.planning.comms import parse_comms

CARRIERS = ("a", "b", "c")
PASSENGERS = {"a": 2, "b": 2, "c": 1}
STAGES = 6
SEED = 4
ITERATIONS = 32
OVERLAPS = [[[c, j], [CARRIERS[(k + 1) % 3], j + (k % 2)]] for k, c in enumerate(CARRIERS) for j in range(4)]


def scenario(tmp_path: Path) -> tuple[Path, np.ndarray]:
    rng = np.random.default_rng(21)
    values = rng.poisson(4.0, size=(3, STAGES)).astype(float)
    values[0, 0] = np.nan  # an invalid stage
    data = {
        "name": "fleet_test",
        "carriers": list(CARRIERS),
        "passengers": PASSENGERS,
        "stages": STAGES,
        "prior": {"family": "poisson", "lam": 4.0},
        "overlaps": OVERLAPS,
        "observations": {
            c: [None if math.isnan(v) else int(v) for v in values[k]] for k, c in enumerate(CARRIERS)
        },
    }
    path = tmp_path / "fleet.yaml"
    write_scenario(path, data, "three carriers, overlapping stages")
    return path, values


def evaluate(path: Path, comms: str, tmp_path: Path) -> np.ndarray:
    """(C, N) deployments of `marsupial-deploy evaluate --algorithm dec_rollout --comms ...` (trial 0)."""
    from marsupial_deploy_ros.cli import main as cli_main

    out = tmp_path / "evaluate.json"
    argv = ["evaluate", str(path), "--algorithm", "dec_rollout", "--seed", str(SEED)]
    argv += ["--iterations", str(ITERATIONS), "--comms", comms, "--json", str(out)]
    assert cli_main(argv) == 0
    dep = np.zeros((3, STAGES), dtype=bool)
    for cid, j in json.loads(out.read_text())["trials"][0]["deployments"]:
        dep[CARRIERS.index(cid), int(j)] = True
    return dep


class Fleet:
    """The test's node: decision points out, commands and FleetState in, the relay's deliveries out."""

    def __init__(self, context) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand, FleetState
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from std_srvs.srv import Trigger

        from marsupial_deploy_ros.io.messages import command_from_msg, fleet_state_from_msg
        from marsupial_deploy_ros.nodes.common import qos_commands, qos_fleet, reliable_qos

        self.node = Node("fleet_test", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.commands: dict[tuple[str, int], object] = {}
        self.states: list = []
        self.heard: dict[str, dict[str, int]] = {c: {} for c in CARRIERS}
        self.mission: dict[str, int] = {c: 0 for c in CARRIERS}
        self.points = {
            c: self.node.create_publisher(
                DecisionPoint, f"/{c}/decision_point", reliable_qos(100, transient_local=False)
            )
            for c in CARRIERS
        }
        self.inbox = {
            c: self.node.create_publisher(FleetState, f"/{c}/fleet_inbox", qos_fleet(3)) for c in CARRIERS
        }
        self.reset = {
            c: self.node.create_client(Trigger, f"/{c}/carrier_planner/reset_mission") for c in CARRIERS
        }
        for c in CARRIERS:
            self.node.create_subscription(
                DeployCommand,
                f"/{c}/deploy_command",
                lambda m: self.commands.setdefault((m.carrier_id, m.stage), command_from_msg(m)),
                qos_commands(STAGES),
            )
        self.node.create_subscription(
            FleetState, "/fleet/state", lambda m: self.states.append(fleet_state_from_msg(m)), qos_fleet(3)
        )
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 100)
        self._msg = (DecisionPoint, FleetState)

    def _on_diagnostics(self, array) -> None:
        for s in array.status:
            if s.name.startswith("carrier_planner: ") and s.hardware_id in self.heard:
                values = {kv.key: kv.value for kv in s.values}
                self.mission[s.hardware_id] = int(values.get("mission", 0))
                self.heard[s.hardware_id] = {
                    k.removeprefix("heard."): int(v) for k, v in values.items() if k.startswith("heard.")
                }

    def spin_until(self, done, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not done():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            self.executor.spin_once(timeout_sec=0.05)

    def point(self, carrier: str, stage: int, value: float) -> None:
        from marsupial_deploy_ros.io.messages import DecisionPointRecord, fill_point

        record = DecisionPointRecord(
            stamp_ns=10**18 + stage,
            carrier_id=carrier,
            stage=stage,
            valid=not math.isnan(value),
            value=0.0 if math.isnan(value) else value,
            passengers_remaining=PASSENGERS[carrier],
        )
        self.points[carrier].publish(fill_point(self._msg[0](), record))

    def deliver(self, carrier: str, records) -> None:
        from marsupial_deploy_ros.io.messages import fill_fleet_state

        for r in records:
            self.inbox[carrier].publish(fill_fleet_state(self._msg[1](), r))

    def run(self, relay: FleetRelay, values: np.ndarray, mission: int) -> np.ndarray:
        """One mission in lockstep through `relay`: (C, N) deployments from the commands."""
        fed = 0
        held: dict[str, list] = {c: [] for c in CARRIERS}
        for j in range(STAGES):
            for c in CARRIERS:
                held[c] += relay.due(c, j)
                expected = relay.expected(c, j)
                deadline = time.monotonic() + 30.0
                while self.heard[c] != expected:  # best-effort: re-send until the carrier shows it
                    assert time.monotonic() < deadline, f"{c} heard {self.heard[c]}, expected {expected}"
                    self.deliver(c, held[c])
                    t = time.monotonic()
                    while self.heard[c] != expected and time.monotonic() < t + 0.5:
                        self.executor.spin_once(timeout_sec=0.05)
            for k, c in enumerate(CARRIERS):
                self.point(c, j, float(values[k, j]))
            self.spin_until(
                lambda j=j: all((c, j) in self.commands for c in CARRIERS), 60.0, f"stage {j} commands"
            )

            def stage_states(j: int = j) -> bool:
                nonlocal fed
                for r in self.states[fed:]:
                    if r.mission == mission:
                        relay.on_message(r)
                fed = len(self.states)
                return all(relay.seen(c, j) for c in CARRIERS)

            self.spin_until(stage_states, 30.0, f"stage {j} FleetState")
        dep = np.zeros((3, STAGES), dtype=bool)
        for (cid, j), cmd in self.commands.items():
            dep[CARRIERS.index(cid), j] = cmd.deploy
        return dep

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.mark.timeout(300)
def test_three_carrier_processes_reproduce_evaluate(tmp_path, ros_context, ros_env):
    from std_srvs.srv import Trigger

    path, values = scenario(tmp_path)
    expected = {comms: evaluate(path, comms, tmp_path) for comms in ("loss=0", "loss=0.5")}
    procs = []
    fleet = Fleet(ros_context)
    try:
        for c in CARRIERS:
            cmd = [*node_command("carrier_planner"), "--ros-args", "-r", f"__ns:=/{c}"]
            for k, v in {
                "scenario": str(path),
                "seed": SEED,
                "iterations": ITERATIONS,
                "fleet_inbox_topic": "fleet_inbox",
                "fleet_period": 0.5,
            }.items():
                cmd += ["-p", f"{k}:={v}"]
            procs.append(start(cmd, ros_env, tmp_path / f"{c}.log"))
        fleet.spin_until(
            lambda: all(m == 1 for m in fleet.mission.values()), 60.0, "the carriers' diagnostics"
        )
        fleet.spin_until(
            lambda: all(p.get_subscription_count() for p in fleet.points.values()), 30.0, "subscriptions"
        )
        for mission, comms in enumerate(("loss=0", "loss=0.5"), start=1):
            if mission > 1:
                fleet.commands.clear()
                for c in CARRIERS:
                    assert fleet.reset[c].wait_for_service(timeout_sec=10.0)
                    future = fleet.reset[c].call_async(Trigger.Request())
                    fleet.spin_until(future.done, 10.0, "reset")
                    assert future.result().success
                fleet.spin_until(
                    lambda mission=mission: all(m == mission for m in fleet.mission.values()),
                    10.0,
                    "mission 2",
                )
            relay = FleetRelay(parse_comms(comms), CARRIERS, STAGES, SEED)
            got = fleet.run(relay, values, mission)
            assert np.array_equal(got, expected[comms]), (comms, got, expected[comms], logs(tmp_path))
            assert got.sum(axis=1).tolist() == [PASSENGERS[c] for c in CARRIERS]
            if comms == "loss=0.5":
                assert relay.counters["dropped"] > 0
    finally:
        fleet.close()
        stop(procs)
