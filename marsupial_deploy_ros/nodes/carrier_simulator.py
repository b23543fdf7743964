"""carrier_simulator: the thesis's 2D Poisson world (mission.world), live, for runs without recordings.

The node publishes one DecisionPoint per carrier per stage on ``<carrier_id>/decision_point``,
counts down ``passengers_remaining`` on every deploy command it receives on
``<carrier_id>/deploy_command``, and moves to the next stage when every carrier's command arrived
(``lockstep``) or after ``period`` seconds of the node clock (simulated time with use_sim_time).
Stage 0 waits for a subscriber on every point topic (the planner, which may start later; a line
every ``common.WAIT_LOG_PERIOD`` seconds), at most ``start_delay`` seconds: a point published to nobody is
lost.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Unpack

from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand
from rclpy.node import Node

from marsupial_deploy_ros.io.messages import DecisionPointRecord, command_from_msg, fill_point
from marsupial_deploy_ros.mission.config import check_carrier_id
from marsupial_deploy_ros.mission.parameters import Kind, ParameterError, ParameterSpec, Value, validate
from marsupial_deploy_ros.mission.world import PoissonWorld, carrier_paths, simulate_mission
from marsupial_deploy_ros.nodes.common import (
    ConfigError,
    RosArgs,
    SubscriberWait,
    command_topic,
    declare,
    node_init,
    params_parser,
    point_topic,
    qos_commands,
    qos_points,
    run_node,
)
from marsupial_deploy_ros.planning.conflicts import check_points
from marsupial_deploy_ros.planning.errors import PlanningError, brief
from marsupial_deploy_ros.planning.problem import MAX_STAGES

__all__ = ["CarrierSimulator", "PoissonWorld", "SimulatorConfig", "carrier_paths", "simulate_mission"]

NODE_NAME = "carrier_simulator"

PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec(
        "carrier_ids", ["c0", "c1", "c2"], Kind.STRING_ARRAY, "carrier ids (one topic namespace each)"
    ),
    ParameterSpec(
        "passengers",
        [3],
        Kind.INTEGER_ARRAY,
        "passengers per carrier (one value = every carrier; at most one deploys per stage)",
        minimum=0,
        maximum=MAX_STAGES,
    ),
    ParameterSpec(
        "num_stages", 10, Kind.INTEGER, "decision points per carrier", minimum=1, maximum=MAX_STAGES
    ),
    ParameterSpec(
        "lam",
        4.0,
        Kind.DOUBLE,
        "mean number of features in one sensing disk (Poisson lam)",
        minimum=0.0,
        exclusive_minimum=True,
    ),
    ParameterSpec(
        "sensing_radius",
        1.0,
        Kind.DOUBLE,
        "sensing disk radius in metres (overlap when 2 r apart)",
        minimum=0.0,
        exclusive_minimum=True,
    ),
    ParameterSpec("step", 2.5, Kind.DOUBLE, "metres between a carrier's decision points", minimum=0.0),
    ParameterSpec(
        "spread", 0.6, Kind.DOUBLE, "radians between neighbouring carriers' initial headings", minimum=0.0
    ),
    ParameterSpec(
        "turn_std",
        0.25,
        Kind.DOUBLE,
        "standard deviation of the heading change per stage (radians)",
        minimum=0.0,
    ),
    ParameterSpec(
        "invalid_probability",
        0.0,
        Kind.DOUBLE,
        "probability that a decision point is invalid",
        minimum=0.0,
        maximum=1.0,
    ),
    ParameterSpec("seed", 0, Kind.INTEGER, "world seed", minimum=0),
    ParameterSpec(
        "period",
        1.0,
        Kind.DOUBLE,
        "seconds (node clock) per stage (without lockstep, or as its timeout)",
        minimum=0.0,
        exclusive_minimum=True,
        maximum=3600.0,
    ),
    ParameterSpec("lockstep", True, Kind.BOOL, "next stage as soon as every carrier's command arrived"),
    ParameterSpec(
        "start_delay",
        120.0,
        Kind.DOUBLE,
        "at most this many seconds (node clock) to wait before stage 0 for a subscriber on every "
        "point topic (the planner); stage 0 goes out as soon as they are all there",
        minimum=0.0,
        maximum=3600.0,
    ),
    ParameterSpec("exit_when_finished", True, Kind.BOOL, "exit after the last stage's commands (or period)"),
)


class SimulatorError(ParameterError):
    """Bad simulator parameter (one line naming it)."""


@dataclass(frozen=True)
class SimulatorConfig:
    """Validated simulator parameters (passengers: one per carrier)."""

    carrier_ids: tuple[str, ...]
    passengers: tuple[int, ...]
    num_stages: int
    lam: float
    sensing_radius: float
    step: float
    spread: float
    turn_std: float
    invalid_probability: float
    seed: int
    period: float
    lockstep: bool
    start_delay: float
    exit_when_finished: bool


def simulator_config(params: Mapping[str, Value]) -> SimulatorConfig:
    """Validated simulator parameters (defaults filled in); ParameterError names the culprit."""
    v = validate(PARAMETERS, params)
    ids = v["carrier_ids"]
    assert isinstance(ids, list)
    if not ids or not all(ids):
        raise SimulatorError(f"parameter 'carrier_ids': expected a non-empty list of ids, got {brief(ids)}")
    if len(set(ids)) != len(ids):
        raise SimulatorError("parameter 'carrier_ids': duplicate carrier id")
    for carrier in ids:  # each names a topic namespace: the planner's rule, before rclpy builds one
        check_carrier_id(str(carrier))
    pas = v["passengers"]
    assert isinstance(pas, list)
    if len(pas) == 1:
        pas = pas * len(ids)
    if len(pas) != len(ids):
        raise SimulatorError(f"parameter 'passengers': need {len(ids)} values, got {brief(v['passengers'])}")
    try:  # the problem's one size limit, before any path is drawn
        check_points(len(ids), int(v["num_stages"]), "parameter 'num_stages'")  # type: ignore[arg-type]
    except PlanningError as exc:
        raise SimulatorError(str(exc)) from None
    return SimulatorConfig(**{**v, "carrier_ids": tuple(ids), "passengers": tuple(pas)})  # type: ignore[arg-type]


class CarrierSimulator(Node):
    """Publishes the simulated mission stage by stage; reacts to deploy commands.

    `overrides` are parameters given without ROS args; an unknown name among them (or `strict`)
    is an error, others (a ``/**`` section) a warning."""

    def __init__(
        self,
        overrides: Mapping[str, Value] | None = None,
        *,
        strict: Iterable[str] | None = None,
        **ros: Unpack[RosArgs],
    ) -> None:
        super().__init__(NODE_NAME, **node_init(overrides, ros))
        params = declare(self, PARAMETERS, set(overrides or {}) if strict is None else strict)
        self.cfg = simulator_config(params)
        ids = self.cfg.carrier_ids
        n = self.cfg.num_stages
        try:
            self.mission = simulate_mission(
                len(ids),
                n,
                self.cfg.lam,
                self.cfg.seed,
                self.cfg.sensing_radius,
                self.cfg.step,
                self.cfg.spread,
                self.cfg.turn_std,
                self.cfg.invalid_probability,
            )
        except ValueError as exc:  # the world's size: numpy's "lam value too large" before
            raise SimulatorError(f"parameters 'lam', 'sensing_radius', 'step', 'num_stages': {exc}") from None
        self._pubs = {c: self.create_publisher(DecisionPoint, point_topic(c), qos_points(n)) for c in ids}
        self._subs = [
            self.create_subscription(DeployCommand, command_topic(c), self._on_command, qos_commands(n))
            for c in ids
        ]
        self.remaining = dict(zip(ids, self.cfg.passengers, strict=True))
        self.deployments: dict[tuple[str, int], bool] = {}
        self.commands: set[tuple[str, int]] = set()
        self.stage = -1
        self.done = False
        self._stage_start = self._now()
        self._subscribers = SubscriberWait(
            self._pubs.values(), self.cfg.start_delay, self._stage_start, "the planner", "start_delay"
        )
        self.create_timer(0.02, self._step)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_command(self, msg: DeployCommand) -> None:
        try:
            cmd = command_from_msg(msg)
        except Exception as exc:
            self.get_logger().error(f"unreadable DeployCommand ignored: {exc!r}")
            return
        key = (cmd.carrier_id, cmd.stage)
        if cmd.carrier_id not in self.remaining or key in self.commands:
            return  # unknown carrier or a repeated (idempotent) command
        self.commands.add(key)
        if cmd.deploy:
            if self.remaining[cmd.carrier_id] <= 0:
                self.get_logger().error(f"{cmd.carrier_id}: deploy at stage {cmd.stage} with none left")
                return
            self.remaining[cmd.carrier_id] -= 1
            self.deployments[key] = True
            self.get_logger().info(
                f"{cmd.carrier_id} deployed a passenger at stage {cmd.stage} (value {cmd.value:g}); "
                f"{self.remaining[cmd.carrier_id]} left"
            )

    def _subscribed(self, now: float) -> bool:
        """Before stage 0: True once every point topic has a subscriber, or start_delay passed
        (then said once: the world does not wait for ever)."""
        state = self._subscribers.check(now, self.get_logger().info)
        if state == "timeout" and self.cfg.start_delay > 0:
            self.get_logger().warning(
                f"no subscriber on {', '.join(self._subscribers.missing())} after start_delay "
                f"{self.cfg.start_delay:g}s; starting anyway"
            )
        return state != "waiting"

    def _step(self) -> None:
        if self.done:
            return
        now = self._now()
        ids = self.cfg.carrier_ids
        if self.stage < 0:
            if not self._subscribed(now):
                return
        else:
            answered = all((c, self.stage) in self.commands for c in ids)
            if not ((self.cfg.lockstep and answered) or now - self._stage_start >= self.cfg.period):
                return
        if self.stage + 1 >= self.cfg.num_stages:
            self.done = True
            self.get_logger().info(f"mission over; passengers left {self.remaining}")
            return
        self.stage += 1
        self._stage_start = now
        stamp = self.get_clock().now().nanoseconds
        for c, cid in enumerate(ids):
            j = self.stage
            value = self.mission.values[c, j]
            record = DecisionPointRecord(
                stamp_ns=stamp,
                carrier_id=cid,
                stage=j,
                valid=bool(self.mission.valid[c, j]),
                value=0.0 if math.isnan(value) else float(value),
                position=tuple(float(v) for v in self.mission.positions[c, j]),
                passengers_remaining=self.remaining[cid],
            )
            self._pubs[cid].publish(fill_point(DecisionPoint(), record))


def _spin(node: CarrierSimulator) -> int:
    """Spin until shutdown, or until the mission is over when exit_when_finished."""
    import rclpy

    while rclpy.ok() and not (node.done and node.cfg.exit_when_finished):
        rclpy.spin_once(node, timeout_sec=0.05)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console script carrier_simulator."""
    return run_node(
        NODE_NAME,
        argv,
        params_parser(NODE_NAME, "2D Poisson world carrier simulator."),
        PARAMETERS,
        lambda values, strict: CarrierSimulator(values, strict=strict),
        (ConfigError,),
        _spin,
    )


if __name__ == "__main__":
    sys.exit(main())
