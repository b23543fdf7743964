"""fleet_relay: a lossy link between carriers (tests, demos): FleetState lost and delayed as in the core.

Subscribes the fleet topic (``/fleet/state``) and publishes, for each carrier c, on its inbox
(``/<c>/fleet_inbox``; run the carriers with ``fleet_inbox_topic:=fleet_inbox``) the teammates'
messages that reach it under `comms` (the text form of ``evaluate --comms``, e.g.
``loss=0.5,delay=1``) with `seed`: `mission.fleet_relay.FleetRelay` draws every (sender, stage)
message's fate as ``Comms.arrivals`` does for ``evaluate --seed``. A message due at stage d goes to
carrier c once c has announced stage d - 1 (before it decides stage d when its points wait for
it, as in the ROS tests). Each message from c (its re-sends included) makes the relay send c again
the newest message it let through from each teammate, so a best-effort loss on the way out is
repaired. A higher mission number in the messages starts a new draw, with the `comms` and `seed`
set by then (both tunable: they apply from the next mission).
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace
from typing import Unpack

from marsupial_deploy_msgs.msg import FleetState
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher

from marsupial_deploy_ros.io.messages import FleetStateRecord, fill_fleet_state, fleet_state_from_msg
from marsupial_deploy_ros.mission.config import PARAMETERS as MISSION_PARAMETERS
from marsupial_deploy_ros.mission.config import check_carrier_id
from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.mission.fleet_relay import FleetRelay
from marsupial_deploy_ros.mission.parameters import Kind, ParameterSpec, Value, by_name, fail
from marsupial_deploy_ros.nodes.common import (
    FLEET_TOPIC,
    RosArgs,
    declare,
    node_init,
    params_parser,
    qos_fleet,
    run_node,
)
from marsupial_deploy_ros.planning.comms import Comms, parse_comms
from marsupial_deploy_ros.planning.errors import PlanningError, brief

NODE_NAME = "fleet_relay"
_MISSION = by_name(MISSION_PARAMETERS)

PARAMETERS: tuple[ParameterSpec, ...] = (
    replace(_MISSION["carrier_ids"], description="the carriers relayed between (required)"),
    replace(_MISSION["num_stages"], description="number of stages N (required)"),
    ParameterSpec(
        "comms",
        "",
        Kind.STRING,
        "message loss, delay, blackouts as evaluate --comms: loss=0.5,delay=1 (from the next mission)",
        tunable=True,
    ),
    replace(
        _MISSION["seed"],
        description="seed of the drop sequence, the planners' evaluate --seed (from the next mission)",
        tunable=True,
    ),
    ParameterSpec("fleet_topic", FLEET_TOPIC, Kind.STRING, "FleetState topic the carriers publish on"),
    ParameterSpec(
        "inbox_topic", "/<carrier>/fleet_inbox", Kind.STRING, "each carrier's inbox (pattern with <carrier>)"
    ),
)


def relay_settings(values: Mapping[str, Value]) -> tuple[tuple[str, ...], int, Comms]:
    """(carriers, stages, comms) from the parameters; MissionError naming the parameter."""
    carriers = tuple(str(c) for c in values["carrier_ids"])  # type: ignore[union-attr]
    if not carriers or len(set(carriers)) != len(carriers):
        raise MissionError("parameter 'carrier_ids': required, distinct carrier ids")
    for carrier in carriers:  # each names topics: the planner's rule, before rclpy builds a topic from it
        check_carrier_id(carrier)
    stages = int(values["num_stages"])  # type: ignore[arg-type]
    if stages < 1:
        raise MissionError(f"parameter 'num_stages': required: an integer >= 1, got {stages}")
    if "<carrier>" not in str(values["inbox_topic"]):
        raise MissionError(
            f"parameter 'inbox_topic': must contain <carrier>, got {brief(values['inbox_topic'])}"
        )
    try:
        comms = parse_comms(str(values["comms"]), "comms")
        comms.arrivals(carriers, 1, 0)  # the carrier ids of its links
    except PlanningError as exc:
        raise fail("comms", str(exc)) from None
    return carriers, stages, comms


class LossyRelay(Node):
    """fleet_relay (see the module docstring)."""

    def __init__(
        self,
        overrides: Mapping[str, Value] | None = None,
        *,
        strict: Iterable[str] | None = None,
        **ros: Unpack[RosArgs],
    ) -> None:
        super().__init__(NODE_NAME, **node_init(overrides, ros))
        self.values = declare(self, PARAMETERS, set(overrides or {}) if strict is None else strict)
        self.carriers, self.stages, self.comms = relay_settings(self.values)
        self.mission = 0
        self.book = FleetRelay(self.comms, self.carriers, self.stages, int(self.values["seed"]))  # type: ignore[arg-type]
        self._announced: dict[str, int] = {}
        self._newest: dict[str, dict[str, FleetStateRecord]] = {c: {} for c in self.carriers}
        qos = qos_fleet(len(self.carriers))
        pattern = str(self.values["inbox_topic"])
        self._inbox: dict[str, Publisher] = {
            c: self.create_publisher(FleetState, pattern.replace("<carrier>", c), qos) for c in self.carriers
        }
        self.create_subscription(FleetState, str(self.values["fleet_topic"]), self._on_state, qos)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(
            f"relaying {', '.join(self.carriers)} over {self.stages} stages: comms "
            f"'{self.values['comms'] or 'loss=0'}', seed {self.values['seed']}"
        )

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """comms and seed: checked now, used from the next mission on."""
        values = {**self.values, **{p.name: p.value for p in parameters}}
        try:
            _, _, comms = relay_settings(values)
        except MissionError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.values, self.comms = values, comms
        self.get_logger().info(
            f"from the next mission on: comms '{values['comms'] or 'loss=0'}', seed {values['seed']}"
        )
        return SetParametersResult(successful=True)

    def _on_state(self, msg: FleetState) -> None:
        try:
            record = fleet_state_from_msg(msg)
        except Exception as exc:  # never crash on a message
            self.get_logger().warning(f"FleetState not read ({type(exc).__name__}); ignored")
            return
        if record.carrier_id not in self.carriers or record.mission < self.mission:
            return
        if record.mission > self.mission:  # a new mission: a new draw, nothing held
            self.mission = int(record.mission)
            self.book = FleetRelay(self.comms, self.carriers, self.stages, int(self.values["seed"]))  # type: ignore[arg-type]
            self._announced = {}
            self._newest = {c: {} for c in self.carriers}
        sender = record.carrier_id
        self.book.on_message(record)
        self._announced[sender] = max(self._announced.get(sender, -1), int(record.stage))
        for c, stage in self._announced.items():
            for r in self.book.due(c, stage + 1):
                held = self._newest[c].get(r.carrier_id)
                if held is None or held.stage < r.stage:
                    self._newest[c][r.carrier_id] = r
                self._send(c, r)
        for r in list(self._newest[sender].values()):  # the sender hears again what got through to it
            self._send(sender, r)

    def _send(self, carrier: str, record: FleetStateRecord) -> None:
        self._inbox[carrier].publish(fill_fleet_state(FleetState(), record))


def _spin(node: LossyRelay) -> int:
    import rclpy

    rclpy.spin(node)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console script fleet_relay: exit 0 on shutdown, 2 on a bad parameter."""
    return run_node(
        NODE_NAME,
        argv,
        params_parser(NODE_NAME, "A lossy FleetState relay between carriers (docs/decentralized.md)."),
        PARAMETERS,
        lambda values, strict: LossyRelay(values, strict=strict),
        (MissionError,),
        _spin,
    )


if __name__ == "__main__":
    sys.exit(main())
