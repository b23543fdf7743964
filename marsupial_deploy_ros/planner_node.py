"""deploy_planner: the centralized deployment planner node (a thin rclpy adapter over mission/).

Subscribes ``/<carrier_id>/decision_point`` (DecisionPoint) for every configured carrier, feeds the
points to `mission.coordinator.Coordinator` (stage aggregation, validation, stage_timeout,
decisions through planning.evaluation.decide_stage, journal) and publishes what it returns as
DeployCommand on ``/<carrier_id>/deploy_command``. Also publishes ``/diagnostics``
(DiagnosticArray: the mission status plus one entry per rejected point or warning) and
``/deploy_planner/markers`` (MarkerArray: decision points and deployments, for RViz).

Parameters: every entry of `mission.config.PARAMETERS` (see config/planner.yaml) plus the node's
own `NODE_PARAMETERS`. They come from ``--ros-args --params-file FILE`` / ``-p name:=value`` as
usual, or from a plain ``--params-file FILE`` (same ROS params-file format) without ROS args.
A bad configuration prints one line and exits with status 2.
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time
from collections.abc import Mapping, Sequence
from typing import Any

from marsupial_deploy_ros.io.messages import (
    DeployCommandRecord,
    decision_point_topic,
    deploy_command_topic,
    fill_command,
    point_from_msg,
)
from marsupial_deploy_ros.ros_common import (  # noqa: F401  (ConfigError, load_params_file: public here too)
    ConfigError,
    NodeParameter,
    declare_parameters,
    load_params_file,
    params_files_overrides,
    reliable_qos,
    run_node,
    unknown_overrides,
    with_overrides,
)

NODE_NAME = "deploy_planner"
MARKERS_TOPIC = "/deploy_planner/markers"
DIAGNOSTICS_TOPIC = "/diagnostics"


NODE_PARAMETERS: tuple[NodeParameter, ...] = (
    NodeParameter("tick_period", 0.1, "seconds between stage_timeout checks"),
    NodeParameter("diagnostics_period", 1.0, "seconds between /diagnostics status messages"),
    NodeParameter("exit_when_finished", False, "shut down (exit 0) once every stage is decided"),
    NodeParameter("frame_id", "map", "frame of the RViz markers"),
)


# --------------------------------------------------------------------------- parameters


def split_parameters(params: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(mission parameters for config_from_parameters, node parameters with defaults filled in)."""
    node_names = {p.name for p in NODE_PARAMETERS}
    mission = {k: v for k, v in params.items() if k not in node_names}
    node = {p.name: params.get(p.name, p.default) for p in NODE_PARAMETERS}
    for p in NODE_PARAMETERS:
        value = node[p.name]
        if isinstance(p.default, bool):
            if not isinstance(value, bool):
                raise ConfigError(f"parameter '{p.name}': expected true or false, got {value!r}")
        elif isinstance(p.default, float):
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ConfigError(f"parameter '{p.name}': expected a number, got {value!r}")
            if value <= 0:
                raise ConfigError(f"parameter '{p.name}': must be > 0, got {value}")
            node[p.name] = float(value)
        elif isinstance(p.default, str) and not isinstance(value, str):
            raise ConfigError(f"parameter '{p.name}': expected a string, got {value!r}")
    return mission, node


def mission_config(params: Mapping[str, Any]) -> tuple[Any, dict[str, Any]]:
    """Validated (PlannerConfig, node parameters) from a parameter dict; MissionError/ConfigError."""
    from marsupial_deploy_ros.mission.config import config_from_parameters

    mission, node = split_parameters(params)
    return config_from_parameters(mission), node


# --------------------------------------------------------------------------- message conversion


def point_in_from_msg(msg: Any) -> Any:
    """DecisionPoint message -> mission.coordinator.PointIn."""
    from marsupial_deploy_ros.mission.coordinator import PointIn

    r = point_from_msg(msg)
    return PointIn(
        carrier_id=r.carrier_id,
        stage=r.stage,
        valid=r.valid,
        value=r.value,
        position=r.position,
        passengers_remaining=r.passengers_remaining,
        stamp_ns=r.stamp_ns,
    )


def command_record(cmd: Any, stamp_ns: int) -> DeployCommandRecord:
    """mission.coordinator.CommandOut -> DeployCommandRecord (stamped)."""
    return DeployCommandRecord(
        stamp_ns=int(stamp_ns),
        carrier_id=cmd.carrier_id,
        stage=int(cmd.stage),
        deploy=bool(cmd.deploy),
        value=float(cmd.value),
        threshold=float(cmd.threshold),
        expected_reward=float(cmd.expected_reward),
        algorithm=str(cmd.algorithm),
    )


def command_msg(cmd: Any, stamp_ns: int) -> Any:
    """mission.coordinator.CommandOut -> marsupial_deploy_msgs/DeployCommand."""
    from marsupial_deploy_msgs.msg import DeployCommand

    return fill_command(DeployCommand(), command_record(cmd, stamp_ns))


def status_values(status: Mapping[str, Any]) -> list[tuple[str, str]]:
    """Flatten Coordinator.status() into (key, value) pairs for a DiagnosticStatus."""
    pairs: list[tuple[str, str]] = [
        ("stage", str(status.get("stage"))),
        ("num_stages", str(status.get("num_stages"))),
        ("finished", str(status.get("finished"))),
        ("algorithm", str(status.get("algorithm"))),
    ]
    for cid, info in (status.get("carriers") or {}).items():
        pairs.append((f"{cid}.remaining", str(info.get("remaining"))))
        pairs.append((f"{cid}.deployed_stages", str(info.get("deployed_stages"))))
        pairs.append((f"{cid}.lost", str(info.get("lost"))))
    for key, value in (status.get("counters") or {}).items():
        pairs.append((f"counters.{key}", str(value)))
    for key, value in (status.get("rejected") or {}).items():
        pairs.append((f"rejected.{key}", str(value)))
    seconds = status.get("last_decide_seconds")
    if seconds is not None:
        pairs.append(("last_decide_seconds", f"{seconds:.6f}"))
    return pairs


def qos_points(num_stages: int) -> Any:
    """Reliable, volatile, keep-last deep enough for a whole mission per carrier."""
    return reliable_qos(max(100, 2 * int(num_stages)), transient_local=False)


def qos_commands(num_stages: int) -> Any:
    """Reliable, transient-local (late joiners get the mission's commands), keep-last >= stages."""
    return reliable_qos(max(100, 2 * int(num_stages)), transient_local=True)


# --------------------------------------------------------------------------- the node


def _make_node_class() -> type:
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand
    from rclpy.node import Node
    from visualization_msgs.msg import Marker, MarkerArray

    from marsupial_deploy_ros.mission.config import PARAMETERS
    from marsupial_deploy_ros.mission.coordinator import Coordinator

    levels = {"info": DiagnosticStatus.OK, "warning": DiagnosticStatus.WARN, "error": DiagnosticStatus.ERROR}

    class PlannerNode(Node):
        """deploy_planner; `overrides` are parameters given without ROS args (plain params file)."""

        def __init__(self, overrides: Mapping[str, Any] | None = None, **node_kwargs: Any) -> None:
            kwargs = with_overrides(overrides, node_kwargs)
            kwargs.setdefault("allow_undeclared_parameters", False)
            kwargs.setdefault("automatically_declare_parameters_from_overrides", False)
            super().__init__(NODE_NAME, **kwargs)
            params = declare_parameters(self, (*PARAMETERS, *NODE_PARAMETERS))
            # a parameter given but unknown to us (typo) must not pass silently
            unknown = unknown_overrides(self, params)
            if unknown:
                params[unknown[0]] = self._parameter_overrides[unknown[0]].value
            self.config, self.options = mission_config(params)
            self.coordinator = Coordinator(self.config, journal_path=self.config.journal or None)
            self.carriers = tuple(self.config.carrier_ids)
            n = self.config.num_stages
            self._command_pubs = {
                c: self.create_publisher(
                    DeployCommand,
                    deploy_command_topic(c),
                    qos_commands(n),
                )
                for c in self.carriers
            }
            self._point_subs = [
                self.create_subscription(
                    DecisionPoint,
                    decision_point_topic(c),
                    lambda msg, topic_carrier=c: self._on_point(topic_carrier, msg),
                    qos_points(n),
                )
                for c in self.carriers
            ]
            self._diagnostics = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 100)
            self._markers = self.create_publisher(MarkerArray, MARKERS_TOPIC, 10)
            self._points: dict[tuple[str, int], tuple[float, float, float, bool, float]] = {}
            self.published: list[DeployCommandRecord] = []  # every command sent (tests, demo)
            self.finished_logged = False
            self.create_timer(self.options["tick_period"], self._on_tick)
            self.create_timer(self.options["diagnostics_period"], self._publish_status)
            self._flush_reports()
            self._republish_recovered()
            self.get_logger().info(
                f"planning {len(self.carriers)} carriers x {n} stages with {self.config.algorithm} "
                f"(seed {self.config.seed}); starting at stage {self.coordinator.stage}"
            )

        def _republish_recovered(self) -> None:
            """Commands recovered from the journal go out again (transient-local: late joiners get them)."""
            stamp = self.get_clock().now().nanoseconds
            for j in range(self.coordinator.stage):
                for c in self.carriers:
                    cmd = self.coordinator.command(c, j)
                    if cmd is not None:
                        self._command_pubs[c].publish(command_msg(cmd, stamp))
                        self.published.append(command_record(cmd, stamp))

        # -------------------------------------------------------------- callbacks
        def _on_point(self, topic_carrier: str, msg: Any) -> None:
            """One DecisionPoint: validate the topic, hand it to the coordinator, publish."""
            try:
                if msg.carrier_id != topic_carrier:
                    self._report_line(
                        "warning",
                        topic_carrier,
                        "carrier_id",
                        f"point names carrier {msg.carrier_id!r} on {decision_point_topic(topic_carrier)}; "
                        "ignored",
                    )
                    return
                point = point_in_from_msg(msg)
                pos = point.position
                self._points[(point.carrier_id, point.stage)] = (*pos, bool(point.valid), point.value)
                self._publish(self.coordinator.on_point(point, now=time.monotonic()))
            except Exception as exc:  # never crash on a message; say what happened
                self.get_logger().error(f"decision point from {topic_carrier!r} not handled: {exc!r}")

        def _on_tick(self) -> None:
            try:
                self._publish(self.coordinator.on_tick(time.monotonic()))
            except Exception as exc:
                self.get_logger().error(f"stage_timeout check failed: {exc!r}")
            if self.coordinator.finished and not self.finished_logged:
                self.finished_logged = True
                remaining = self.coordinator.remaining
                self.get_logger().info(
                    f"mission finished: {int(self.coordinator.deployments.sum())} deployments, "
                    f"passengers left {dict(zip(self.carriers, (int(r) for r in remaining), strict=True))}"
                )
                self._publish_status()

        # -------------------------------------------------------------- output
        def _publish(self, commands: Sequence[Any]) -> None:
            stamp = self.get_clock().now().nanoseconds
            for cmd in commands:
                if cmd is None:
                    continue
                self._command_pubs[cmd.carrier_id].publish(command_msg(cmd, stamp))
                self.published.append(command_record(cmd, stamp))
                if cmd.deploy:
                    self.get_logger().info(
                        f"stage {cmd.stage}: {cmd.carrier_id} deploys (value {cmd.value:g}, "
                        f"threshold {cmd.threshold:g})"
                    )
            self._flush_reports()
            if commands:
                self._publish_markers(commands)

        def _report_line(self, level: str, cid: str, field: str, message: str) -> None:
            from marsupial_deploy_ros.mission.coordinator import Report

            self._emit([Report(level, cid, field, message)])

        def _flush_reports(self) -> None:
            self._emit(self.coordinator.drain_reports())

        def _emit(self, reports: Sequence[Any]) -> None:
            if not reports:
                return
            log = self.get_logger()
            array = DiagnosticArray()
            array.header.stamp = self.get_clock().now().to_msg()
            for report in reports:
                line = report.line()
                # one call site per severity: rclpy refuses a call site whose severity changes
                if report.level == "info":
                    log.info(line)
                elif report.level == "error":
                    log.error(line)
                else:
                    log.warning(line)
                status = DiagnosticStatus()
                status.level = levels.get(report.level, DiagnosticStatus.WARN)
                status.name = f"{NODE_NAME}: {report.field}"
                status.message = line
                status.hardware_id = report.carrier_id
                status.values = [KeyValue(key="field", value=report.field)]
                array.status.append(status)
            self._diagnostics.publish(array)

        def _publish_status(self) -> None:
            try:
                status = self.coordinator.status()
            except Exception as exc:
                self.get_logger().error(f"status failed: {exc!r}")
                return
            s = DiagnosticStatus()
            lost = [c for c, info in status["carriers"].items() if info["lost"]]
            s.level = DiagnosticStatus.WARN if lost else DiagnosticStatus.OK
            s.name = f"{NODE_NAME}: mission"
            s.hardware_id = NODE_NAME
            done = "finished" if status["finished"] else f"stage {status['stage']}/{status['num_stages']}"
            s.message = done + (f"; lost: {', '.join(lost)}" if lost else "")
            s.values = [KeyValue(key=k, value=v) for k, v in status_values(status)]
            array = DiagnosticArray()
            array.header.stamp = self.get_clock().now().to_msg()
            array.status = [s]
            self._diagnostics.publish(array)

        def _publish_markers(self, commands: Sequence[Any]) -> None:
            """Markers of the points the commands decided (RViz keeps earlier ones by ns/id)."""
            if self._markers.get_subscription_count() == 0:
                return
            deployed = self.coordinator.deployments
            n = self.config.num_stages
            index = {c: i for i, c in enumerate(self.carriers)}
            array = MarkerArray()
            stamp = self.get_clock().now().to_msg()
            for cmd in commands:
                cid, stage = cmd.carrier_id, int(cmd.stage)
                point = self._points.get((cid, stage))
                if point is None or cid not in index or not 0 <= stage < n:
                    continue
                x, y, z, valid, value = point
                valid = valid and math.isfinite(cmd.value)  # the planner counted it invalid otherwise
                if not all(map(math.isfinite, (x, y, z))):
                    continue
                c = index[cid]
                m = Marker()
                m.header.frame_id = self.options["frame_id"]
                m.header.stamp = stamp
                m.ns = "decision_points"
                m.id = c * n + stage
                m.type = Marker.SPHERE
                m.action = Marker.ADD
                m.pose.position.x, m.pose.position.y, m.pose.position.z = x, y, z
                m.pose.orientation.w = 1.0
                size = 0.3 + (0.1 * min(value, 20.0) if valid and math.isfinite(value) else 0.0)
                m.scale.x = m.scale.y = m.scale.z = size
                m.color.a = 1.0
                if deployed[c, stage]:
                    m.color.g = 1.0
                elif valid:
                    m.color.b = 1.0
                else:
                    m.color.r = m.color.g = m.color.b = 0.5
                array.markers.append(m)
                if deployed[c, stage]:
                    d = Marker()
                    d.header = m.header
                    d.ns = "deployments"
                    d.id = c * n + stage
                    d.type = Marker.CYLINDER
                    d.action = Marker.ADD
                    d.pose.position.x, d.pose.position.y, d.pose.position.z = x, y, z + 0.5
                    d.pose.orientation.w = 1.0
                    d.scale.x = d.scale.y = 0.4
                    d.scale.z = 1.0
                    d.color.g = d.color.a = 1.0
                    d.text = f"{cid} stage {stage}"
                    array.markers.append(d)
            self._markers.publish(array)

        def wait_for_acks(self, timeout: float) -> bool:
            """Block until every subscriber acknowledged every command (or timeout seconds)."""
            from rclpy.duration import Duration

            deadline = time.monotonic() + timeout
            ok = True
            for pub in self._command_pubs.values():
                left = max(0.0, deadline - time.monotonic())
                ok = pub.wait_for_all_acked(Duration(seconds=left)) and ok
            return ok

        def destroy_node(self) -> None:
            try:
                self.coordinator.close()
            finally:
                super().destroy_node()

    return PlannerNode


@functools.cache
def planner_node_class() -> type:
    """The PlannerNode class (built lazily so importing this module needs no ROS)."""
    return _make_node_class()


def make_planner_node(overrides: Mapping[str, Any] | None = None, **node_kwargs: Any) -> Any:
    """A PlannerNode (rclpy must be initialised; pass context=... for a non-default context)."""
    return planner_node_class()(overrides, **node_kwargs)


def _plain_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=NODE_NAME,
        description="Centralized deployment planner (see docs: ROS parameters in config/planner.yaml).",
    )
    parser.add_argument(
        "--params-file",
        action="append",
        default=[],
        help="ROS 2 params file (also accepted without --ros-args); may repeat",
    )
    return parser


def _spin(node: Any, rclpy: Any) -> int:
    """Spin until shutdown, or (exit_when_finished) until every command is acknowledged."""
    while rclpy.ok():
        rclpy.spin_once(node, timeout_sec=0.1)
        if node.options["exit_when_finished"] and node.coordinator.finished:
            node._publish_status()
            node.wait_for_acks(5.0)  # reliable subscribers must have every command before we go
            break
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console script deploy_planner: exit 0 on shutdown / finished, 2 on bad configuration."""
    from marsupial_deploy_ros.errors import USER_ERRORS

    return run_node(
        NODE_NAME,
        argv,
        _plain_parser(),
        lambda args: params_files_overrides(args.params_file, NODE_NAME),
        make_planner_node,
        (ConfigError, *USER_ERRORS),
        _spin,
    )


if __name__ == "__main__":
    sys.exit(main())
