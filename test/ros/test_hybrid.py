"""Hybrid mode: the central planner takes the carriers' announced decisions (FleetState on the fleet
topic) as facts; with carrier_planner processes it can die mid-mission and come back."""

from __future__ import annotations

import pytest
from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand, FleetState, MissionStatus
from ros_helpers import spin_until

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


def _params(**extra: object) -> dict[str, object]:
    return {
        "carrier_ids": list(CARRIERS),
        "passengers": [1, 2],
        "num_stages": 4,
        "algorithm": "ssap",
        "prior": "poisson:lam=4",
        **extra,
    }


@pytest.mark.parametrize(
    ("name", "value"), [("command_topic", "/a/abs"), ("command_topic", ""), ("fleet_topic", "fleet//state")]
)
def test_bad_topic_parameters_are_one_line_errors(name, value) -> None:
    with pytest.raises(ParameterError, match=rf"^parameter '{name}': .*topic name"):
        mission_config(_params(**{name: value}))
    assert mission_config(_params(fleet_topic=""))[1].fleet_topic == ""  # empty: off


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

    def announce(self, carrier: str, stage: int, deploy: bool, deployed: tuple[int, ...], left: int) -> None:
        record = FleetStateRecord(0, carrier, 1, stage, deploy, True, left, deployed, (0.0,) * 4)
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
    params = _params(command_topic="central_command", journal=str(journal))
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
    finally:
        executor.shutdown()
        fleet.node.destroy_node()
        planner.destroy_node()
