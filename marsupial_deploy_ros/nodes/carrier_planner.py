"""carrier_planner: one carrier's own deployment planner (dec_rollout), talking to its teammates.

Runs in the carrier's namespace, one per carrier; topic names are relative unless absolute:

==========================  ===========================  =========================================
name                        type                         role
==========================  ===========================  =========================================
``decision_point``          DecisionPoint                the carrier's points (its value source)
``deploy_command``          DeployCommand (published)    its decisions (passenger_release follows
                                                         them); reliable, transient-local
``/fleet/state``            FleetState (pub and sub)     teammates' state and intent
                                                         (`fleet_topic`; best-effort, volatile)
``central_command``         DeployCommand                the central planner's commands in hybrid
                                                         mode (`central_command_topic`)
``~/reset_mission``         std_srvs/Trigger (served)    start the next mission
==========================  ===========================  =========================================

The bookkeeping is `mission.carrier_mission.CarrierMission`: the carrier plans only its own action
with `DecentralizedPlanner.decide_carrier`, from its own points and the FleetState it last heard
from each teammate. Hybrid mode (`command_deadline` > 0): a point waits up to that many seconds
(node clock) for the central planner's command for it and follows one in time; otherwise the
carrier decides locally and announces it (FleetState local=true). After every decision it
publishes its FleetState, and the latest again every `fleet_period` seconds. `fleet_inbox_topic`
reads teammates' messages from another topic (a relay's output for this carrier). A LifecycleNode
(`autostart` configures and activates it); /diagnostics shows the stage, what it heard, counters.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand, FleetState
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from std_srvs.srv import Trigger

from marsupial_deploy_ros.io.files import brief
from marsupial_deploy_ros.io.messages import (
    DeployCommandRecord,
    FleetStateRecord,
    fill_command,
    fill_fleet_state,
    fleet_state_from_msg,
)
from marsupial_deploy_ros.mission.carrier_mission import CarrierDecision, CarrierMission
from marsupial_deploy_ros.mission.config import PARAMETERS as MISSION_PARAMETERS
from marsupial_deploy_ros.mission.config import PlannerConfig, config_from_parameters
from marsupial_deploy_ros.mission.coordinator import Report
from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.mission.parameters import Kind, ParameterSpec, by_name
from marsupial_deploy_ros.nodes.carrier_node import CARRIER_NODE_PARAMETERS, CarrierNode, console
from marsupial_deploy_ros.nodes.common import (
    DECISION_POINT,
    DEPLOY_COMMAND,
    FLEET_TOPIC,
    is_topic_name,
    qos_commands,
    qos_fleet,
    qos_points,
)

NODE_NAME = "carrier_planner"
ALGORITHM = "dec_rollout"

# The mission description, from the one schema (the central planner's names and checks); fixed
# while the node runs (a new value applies at the next start).
_MISSION_NAMES = (
    "carrier_ids",
    "passengers",
    "num_stages",
    "prior",
    "overlaps",
    "scenario",
    "seed",
    "iterations",
)
_MISSION = {n: replace(s, tunable=False) for n, s in by_name(MISSION_PARAMETERS).items()}

PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec(
        "carrier_id", "", Kind.STRING, "this carrier's id, one of carrier_ids (default: the namespace)"
    ),
    *(_MISSION[n] for n in _MISSION_NAMES),
    ParameterSpec(
        "command_deadline",
        0.0,
        Kind.DOUBLE,
        "seconds (node clock) a decision point waits for the central planner's command (0 = always local)",
        0.0,
        3600.0,
    ),
    ParameterSpec("fleet_topic", FLEET_TOPIC, Kind.STRING, "FleetState topic shared by the fleet"),
    ParameterSpec(
        "fleet_inbox_topic",
        "",
        Kind.STRING,
        "topic teammates' FleetState is read from ('' = fleet_topic; e.g. a relay's output for this carrier)",
    ),
    ParameterSpec(
        "central_command_topic",
        "central_command",
        Kind.STRING,
        "DeployCommand topic of the central planner's commands for this carrier (hybrid mode)",
    ),
    ParameterSpec(
        "fleet_period",
        1.0,
        Kind.DOUBLE,
        "seconds between re-sends of the latest FleetState (0 = once per stage only)",
        0.0,
        3600.0,
    ),
    ParameterSpec(
        "tick_period", 0.05, Kind.DOUBLE, "seconds between command_deadline checks", 0.0, 60.0, True
    ),
    *CARRIER_NODE_PARAMETERS,
)


def carrier_config(values: dict[str, Any]) -> PlannerConfig:
    """The mission parameters as a PlannerConfig planning with dec_rollout (MissionError names one)."""
    config = config_from_parameters({**{n: values[n] for n in _MISSION_NAMES}, "algorithm": ALGORITHM})
    for name in ("fleet_topic", "fleet_inbox_topic", "central_command_topic"):
        topic = str(values[name])
        if not (is_topic_name(topic) or (name == "fleet_inbox_topic" and not topic)):
            empty = " ('' = fleet_topic)" if name == "fleet_inbox_topic" else ""
            raise MissionError(f"parameter '{name}': {brief(topic)} is not a topic name{empty}")
    return config


def command_record(carrier_id: str, d: CarrierDecision, stamp_ns: int) -> DeployCommandRecord:
    """A decision as the DeployCommand passenger_release follows."""
    return DeployCommandRecord(
        stamp_ns=int(stamp_ns),
        carrier_id=carrier_id,
        stage=d.stage,
        deploy=d.deploy,
        value=d.value,
        threshold=d.threshold if math.isfinite(d.threshold) else math.nan,
        expected_reward=math.nan,
        algorithm=d.algorithm,
    )


class CarrierPlanner(CarrierNode):
    """carrier_planner (see the module docstring)."""

    NODE_NAME = NODE_NAME
    PARAMETERS = PARAMETERS

    def check(self) -> None:
        self.config = carrier_config(self.values)
        self.mission_number = 1
        self.book = CarrierMission(self.config, self.carrier_id, float(self.values["command_deadline"]))
        self.published: list[DeployCommandRecord] = []  # this mission's commands (tests, status)
        self._latest: FleetStateRecord | None = None
        self._finished_logged = False
        self._local = 0  # decisions of this mission taken locally

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        v = self.values
        n, carriers = self.book.num_stages, len(self.config.carrier_ids)
        self._cmd_pub = self.create_publisher(DeployCommand, DEPLOY_COMMAND, qos_commands(n))
        self._fleet_pub = self.create_publisher(FleetState, v["fleet_topic"], qos_fleet(carriers))
        self.create_subscription(DecisionPoint, DECISION_POINT, self._on_point, qos_points(n))
        self.create_subscription(
            FleetState, v["fleet_inbox_topic"] or v["fleet_topic"], self._on_fleet, qos_fleet(carriers)
        )
        if self.book.command_deadline > 0:
            self.create_subscription(
                DeployCommand, v["central_command_topic"], self._on_central, qos_commands(n)
            )
        self.create_service(Trigger, "~/reset_mission", self._on_reset)
        self.create_timer(v["tick_period"], self._on_tick)
        if v["fleet_period"] > 0:
            self.create_timer(v["fleet_period"], self._resend)
        self.create_timer(v["diagnostics_period"], self._publish_status)
        self._configured = True
        deadline = self.book.command_deadline
        mode = (
            f"hybrid: central commands on {v['central_command_topic']} within {deadline:g} s"
            if deadline > 0
            else "local decisions only"
        )
        self.get_logger().info(
            f"{self.carrier_id}: {self.book.remaining} passengers, {n} stages, {ALGORITHM} "
            f"(seed {self.config.seed}); {mode}; fleet on {v['fleet_topic']}"
        )
        return TransitionCallbackReturn.SUCCESS

    # ------------------------------------------------------------------ inputs
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_point(self, msg: DecisionPoint) -> None:
        if not self._active:
            return
        if msg.carrier_id != self.carrier_id:
            self._warn(
                f"point names carrier {brief(msg.carrier_id)} on {self.carrier_id}'s decision_point; ignored"
            )
            return
        try:
            out = self.book.on_point(
                int(msg.stage),
                bool(msg.valid),
                float(msg.value),
                self._now(),
                bool(getattr(msg, "last", False)),
            )
        except Exception as exc:  # never crash on a message
            self.get_logger().error(f"point not handled ({type(exc).__name__}: {brief(str(exc), 120)})")
            return
        self._publish(out)

    def _on_central(self, msg: DeployCommand) -> None:
        if not self._active:
            return
        if msg.carrier_id != self.carrier_id:
            self._warn(f"central command for {brief(msg.carrier_id)} on {self.carrier_id}'s topic; ignored")
            return
        try:
            out = self.book.on_central(int(msg.stage), bool(msg.deploy), str(msg.algorithm), self._now())
        except Exception as exc:  # never crash on a message
            self.get_logger().error(
                f"central command not handled ({type(exc).__name__}: {brief(str(exc), 120)})"
            )
            return
        self._publish(out)

    def _on_fleet(self, msg: FleetState) -> None:
        if not self._active:
            return
        before = self.book.heard()
        try:
            self.book.on_fleet(fleet_state_from_msg(msg))
        except Exception as exc:
            self.get_logger().error(
                f"fleet message not handled ({type(exc).__name__}: {brief(str(exc), 120)})"
            )
        self._emit(self.book.drain_reports())
        if self.book.heard() != before:
            self._publish_status()

    def _on_tick(self) -> None:
        if self._active:
            self._publish(self.book.on_tick(self._now()))

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """~/reset_mission: a new mission (number + 1) with the same parameters."""
        self.mission_number += 1
        self.book = CarrierMission(
            self.config, self.carrier_id, float(self.values["command_deadline"]), mission=self.mission_number
        )
        self.published, self._latest, self._finished_logged, self._local = [], None, False, 0
        response.success = True
        response.message = f"mission {self.mission_number} started"
        self.get_logger().info(f"{self.carrier_id}: {response.message}")
        self._publish_status()
        return response

    # ------------------------------------------------------------------ output
    def _publish(self, decisions: Sequence[CarrierDecision]) -> None:
        self._emit(self.book.drain_reports())
        if not decisions:
            return
        stamp = self.get_clock().now().nanoseconds
        for d in decisions:
            record = command_record(self.carrier_id, d, stamp)
            self._cmd_pub.publish(fill_command(DeployCommand(), record))
            self.published.append(record)
            self._local += int(d.local)
            self._latest = self.book.fleet_record(d, stamp)
            self._fleet_pub.publish(fill_fleet_state(FleetState(), self._latest))
            if d.deploy:
                how = "locally" if d.local else f"following {d.algorithm}"
                self.get_logger().info(
                    f"stage {d.stage}: {self.carrier_id} deploys {how} (value {d.value:g}); "
                    f"{d.remaining} passengers left"
                )
        if self.book.finished and not self._finished_logged:
            self._finished_logged = True
            self.get_logger().info(
                f"{self.carrier_id}: mission {self.mission_number} finished: deployed at stages "
                f"{list(decisions[-1].deployed)}, {self.book.remaining} left; "
                f"{self._local} of {self.book.stage} stages decided locally"
            )
        self._publish_status()

    def _resend(self) -> None:
        """The latest FleetState again (best-effort: a teammate that missed it hears it now)."""
        if self._active and self._latest is not None:
            self._fleet_pub.publish(fill_fleet_state(FleetState(), self._latest))

    def _warn(self, line: str) -> None:
        self.get_logger().warning(line)

    def _emit(self, reports: Sequence[Report]) -> None:
        log = self.get_logger()
        for r in reports:
            if r.level == "info":
                log.info(r.line())
            elif r.level == "error":
                log.error(r.line())
            else:
                log.warning(r.line())

    def _publish_status(self) -> None:
        book = self.book
        values: dict[str, object] = {
            "mission": self.mission_number,
            "stage": book.stage,
            "num_stages": book.num_stages,
            "remaining": book.remaining,
            "waiting": "" if book.waiting is None else book.waiting,
            **{f"heard.{k}": s for k, s in book.heard().items()},
            **{f"counters.{k}": c for k, c in book.counters.items()},
        }
        done = "finished" if book.finished else f"stage {book.stage}/{book.num_stages}"
        self.publish_status(False, f"mission {self.mission_number}, {done}, {book.remaining} aboard", values)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script carrier_planner: exit 0 on shutdown, 2 on a bad parameter."""
    from marsupial_deploy_ros.errors import USER_ERRORS

    return console(
        CarrierPlanner,
        argv,
        "A carrier's own deployment planner over its teammates' messages (docs/decentralized.md).",
        USER_ERRORS,
    )


if __name__ == "__main__":
    sys.exit(main())
