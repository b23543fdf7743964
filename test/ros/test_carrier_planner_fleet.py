"""Three carrier_planner processes linked by a fleet_relay process make evaluate's dec_rollout decisions.

The relay drops and delays FleetState with the drop sequence of ``Comms.arrivals`` for the same seed
(`mission.fleet_relay.FleetRelay`); the test steps the stages: it waits until each carrier's
/diagnostics shows it heard what is due by the stage, publishes the stage's decision points and
waits for the commands. Loss 0 and loss 0.5 run one after the other on the same carriers (after
~/reset_mission, the relay's comms parameter set to loss=0.5 in between).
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
from marsupial_deploy_ros.planning.comms import NEVER, parse_comms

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
    """The test's node: decision points out; commands and the carriers' /diagnostics in."""

    def __init__(self, context) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from std_srvs.srv import Trigger

        from marsupial_deploy_ros.io.messages import command_from_msg
        from marsupial_deploy_ros.nodes.common import qos_commands, reliable_qos

        self.node = Node("fleet_test", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.commands: dict[tuple[str, int], object] = {}
        self.heard: dict[str, dict[str, int]] = {c: {} for c in CARRIERS}
        self.mission: dict[str, int] = {c: 0 for c in CARRIERS}
        self.points = {
            c: self.node.create_publisher(
                DecisionPoint, f"/{c}/decision_point", reliable_qos(100, transient_local=False)
            )
            for c in CARRIERS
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
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 100)
        self._point = DecisionPoint

    def _on_diagnostics(self, array) -> None:
        for s in array.status:
            if s.name.startswith("carrier_planner: ") and s.hardware_id in self.heard:
                values = {kv.key: kv.value for kv in s.values}
                self.mission[s.hardware_id] = int(values.get("mission", 0))
                self.heard[s.hardware_id] = {
                    k.removeprefix("heard."): int(v) for k, v in values.items() if k.startswith("heard.")
                }

    def set_comms(self, comms: str) -> None:
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters

        client = self.node.create_client(SetParameters, "/fleet_relay/set_parameters")
        assert client.wait_for_service(timeout_sec=10.0)
        value = ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=comms)
        future = client.call_async(SetParameters.Request(parameters=[Parameter(name="comms", value=value)]))
        self.spin_until(future.done, 10.0, "the relay's set_parameters")
        assert future.result().results[0].successful, future.result().results[0].reason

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
        self.points[carrier].publish(fill_point(self._point(), record))

    def run(self, relay: FleetRelay, values: np.ndarray) -> np.ndarray:
        """One mission in lockstep: (C, N) deployments from the commands; `relay` (the relay
        process's drop sequence) says what each carrier must have heard at each stage."""
        for j in range(STAGES):
            for c in CARRIERS:
                expected = relay.expected(c, j)
                self.spin_until(lambda c=c, e=expected: self.heard[c] == e, 30.0, f"{c} to hear {expected}")
            for k, c in enumerate(CARRIERS):
                self.point(c, j, float(values[k, j]))
            self.spin_until(
                lambda j=j: all((c, j) in self.commands for c in CARRIERS), 60.0, f"stage {j} commands"
            )
        dep = np.zeros((3, STAGES), dtype=bool)
        for (cid, j), cmd in self.commands.items():
            dep[CARRIERS.index(cid), j] = cmd.deploy
        return dep

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


def relay_command(comms: str) -> list[str]:
    args = ["-p", f"carrier_ids:=[{', '.join(CARRIERS)}]", "-p", f"num_stages:={STAGES}"]
    args += ["-p", f"comms:={comms}", "-p", f"seed:={SEED}"]
    return [*node_command("fleet_relay"), "--ros-args", *args]


@pytest.mark.timeout(300)
def test_three_carrier_processes_reproduce_evaluate(tmp_path, ros_context, ros_env):
    from std_srvs.srv import Trigger

    path, values = scenario(tmp_path)
    expected = {comms: evaluate(path, comms, tmp_path) for comms in ("loss=0", "loss=0.5")}
    procs, relay_proc = [], None
    fleet = Fleet(ros_context)
    try:
        relay_proc = start(relay_command("loss=0"), ros_env, tmp_path / "relay.log")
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
            if mission > 1:  # the relay's next mission with the new comms, on the same carriers
                fleet.set_comms(comms)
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
            relay = FleetRelay(parse_comms(comms), CARRIERS, STAGES, SEED)  # what the relay process draws
            got = fleet.run(relay, values)
            assert np.array_equal(got, expected[comms]), (comms, got, expected[comms], logs(tmp_path))
            assert got.sum(axis=1).tolist() == [PASSENGERS[c] for c in CARRIERS]
            off_diagonal = ~np.eye(3, dtype=bool)[None, :, :]
            lost = int(((relay.arrival == NEVER) & off_diagonal).sum())
            assert (lost == 0) if comms == "loss=0" else (lost > 0), lost
    finally:
        fleet.close()
        stop([*procs, *([relay_proc] if relay_proc else [])])
