"""deploy_planner: the centralized deployment planner, a lifecycle node over mission.coordinator.

Subscribes ``<carrier_id>/decision_point`` (DecisionPoint) for every configured carrier, feeds the
points to `mission.coordinator.Coordinator` (stage aggregation, validation, stage_timeout on the
node clock, decisions through planning.evaluation.decide_stage, journal) and publishes what it
returns as DeployCommand on ``<carrier_id>/deploy_command``. Also publishes ``~/mission_status``
(MissionStatus, transient-local, on change), ``~/markers`` (MarkerArray, transient-local, every
decision point and deployment so far) and ``/diagnostics`` (every status entry each period; the
``decision points`` entry turns WARN after ``silence_timeout`` seconds without a point while active,
from mission.silence).

Hybrid mode (docs/decentralized.md): with ``fleet_topic`` set (default ``/fleet/state``) the node
subscribes the carriers' FleetState messages and hands each to the coordinator as an
`Announcement`: what a carrier decided by itself (``local``) and its deployments so far are facts,
journalled and planned around. ``command_topic`` names the topic under each carrier's namespace
the commands go to (``central_command`` when carrier_planner nodes decide what is deployed: with
both, the node runs the coordinator in hybrid mode).

Lifecycle: configure validates the parameters and opens the mission (and its journal); active
publishes commands; inactive keeps the points that arrive and decides them on activation;
cleanup (and the ``~/reset_mission`` service) ends the mission, keeping its journal under a new
name. ``autostart`` (default true) configures and activates at start-up. ``~/get_thresholds``
(GetThresholds) answers a carrier's SSAP thresholds at the current stage.

Parameters: `PARAMETERS` (mission.config.PARAMETERS + `NODE_PARAMETERS`), typed and ranged;
structural ones are read-only, the tunables apply from the next decision on.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from collections.abc import Generator, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Unpack

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from marsupial_deploy_msgs.msg import CarrierStatus, DecisionPoint, DeployCommand, FleetState, MissionStatus
from marsupial_deploy_msgs.srv import GetThresholds
from rcl_interfaces.msg import SetParametersResult
from rclpy.duration import Duration
from rclpy.guard_condition import GuardCondition
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.subscription import Subscription
from rclpy.timer import Timer
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from marsupial_deploy_ros.io.files import brief
from marsupial_deploy_ros.io.messages import (
    DeployCommandRecord,
    FleetStateRecord,
    fill_command,
    fleet_state_from_msg,
    point_from_msg,
)
from marsupial_deploy_ros.mission import journal
from marsupial_deploy_ros.mission.config import PARAMETERS as MISSION_PARAMETERS
from marsupial_deploy_ros.mission.config import TUNABLE, PlannerConfig, config_from_parameters, retune
from marsupial_deploy_ros.mission.coordinator import (
    LOCAL,
    Announcement,
    CommandOut,
    Coordinator,
    PointIn,
    Report,
)
from marsupial_deploy_ros.mission.parameters import Kind, ParameterSpec, Value, fail, validate
from marsupial_deploy_ros.mission.silence import PointSilence, SilenceStatus
from marsupial_deploy_ros.nodes.common import (
    DEPLOY_COMMAND,
    DIAGNOSTICS_TOPIC,
    FLEET_TOPIC,
    ConfigError,
    RosArgs,
    command_topic,
    declare,
    give_up,
    is_topic_name,
    latched_qos,
    node_init,
    params_parser,
    point_topic,
    qos_commands,
    qos_fleet,
    qos_points,
    run_node,
)

NODE_NAME = "deploy_planner"
PUBLISHED_KEPT = 100_000  # commands kept in `published` (tests, demo): bounded under a re-send flood
MARKERS_TOPIC = "~/markers"
STATUS_TOPIC = "~/mission_status"

NODE_PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec(
        "tick_period",
        0.1,
        Kind.DOUBLE,
        "seconds (node clock) between stage_timeout checks",
        minimum=0.0,
        exclusive_minimum=True,
        maximum=60.0,
    ),
    ParameterSpec(
        "diagnostics_period",
        1.0,
        Kind.DOUBLE,
        "seconds (node clock) between /diagnostics messages (every status entry each time)",
        minimum=0.0,
        exclusive_minimum=True,
        maximum=3600.0,
        tunable=True,
    ),
    ParameterSpec(
        "silence_timeout",
        60.0,
        Kind.DOUBLE,
        "seconds (node clock) without any decision point while active (mission not finished) before "
        "the 'deploy_planner: decision points' diagnostics entry turns WARN (0 = never)",
        minimum=0.0,
        maximum=86400.0,
        tunable=True,
    ),
    ParameterSpec("exit_when_finished", False, Kind.BOOL, "shut down (exit 0) once every stage is decided"),
    ParameterSpec("frame_id", "map", Kind.STRING, "frame of the RViz markers"),
    ParameterSpec(
        "autostart", True, Kind.BOOL, "configure and activate at start-up (else wait for lifecycle)"
    ),
    ParameterSpec(
        "fleet_topic",
        FLEET_TOPIC,
        Kind.STRING,
        "FleetState topic whose carriers' own decisions are taken as facts (hybrid mode); empty: off",
    ),
    ParameterSpec(
        "command_topic",
        DEPLOY_COMMAND,
        Kind.STRING,
        "topic under each carrier's namespace the commands are published on (hybrid mode: "
        "central_command, read by carrier_planner)",
    ),
)

PARAMETERS: tuple[ParameterSpec, ...] = (*MISSION_PARAMETERS, *NODE_PARAMETERS)
_NODE_NAMES = frozenset(p.name for p in NODE_PARAMETERS)
_LEVELS = {"info": DiagnosticStatus.OK, "warning": DiagnosticStatus.WARN, "error": DiagnosticStatus.ERROR}


@dataclass(frozen=True)
class PlannerOptions:
    """The node's own (non-mission) parameters, validated."""

    tick_period: float
    diagnostics_period: float
    silence_timeout: float
    exit_when_finished: bool
    frame_id: str
    autostart: bool
    fleet_topic: str
    command_topic: str

    @property
    def hybrid(self) -> bool:
        """Hybrid mode: announcements heard and the commands left to carrier_planner nodes (they
        decide by themselves when no command reaches them in time)."""
        return bool(self.fleet_topic) and self.command_topic != DEPLOY_COMMAND


# --------------------------------------------------------------------------- parameters


def split_parameters(params: Mapping[str, Value]) -> tuple[dict[str, Value], PlannerOptions]:
    """(mission parameters for config_from_parameters, the node's options, validated)."""
    mission = {k: v for k, v in params.items() if k not in _NODE_NAMES}
    node = validate(NODE_PARAMETERS, {k: v for k, v in params.items() if k in _NODE_NAMES})
    fleet, commands = str(node["fleet_topic"]), str(node["command_topic"])
    if fleet and not is_topic_name(fleet):
        raise fail("fleet_topic", f"{brief(fleet)} is not a topic name (empty: off)")
    if not is_topic_name(commands, relative=True):
        raise fail("command_topic", f"{brief(commands)} is not a relative topic name")
    return mission, PlannerOptions(**node)  # type: ignore[arg-type]


def mission_config(params: Mapping[str, Value]) -> tuple[PlannerConfig, PlannerOptions]:
    """Validated (PlannerConfig, options) from a parameter dict; MissionError naming the parameter."""
    mission, options = split_parameters(params)
    return config_from_parameters(mission), options


# --------------------------------------------------------------------------- message conversion


def point_in_from_msg(msg: DecisionPoint) -> PointIn:
    """DecisionPoint message -> mission.coordinator.PointIn."""
    r = point_from_msg(msg)
    return PointIn(
        carrier_id=r.carrier_id,
        stage=r.stage,
        valid=r.valid,
        value=r.value,
        position=r.position,
        passengers_remaining=r.passengers_remaining,
        stamp_ns=r.stamp_ns,
        last=r.last,
    )


def announcement_from_record(record: FleetStateRecord) -> Announcement:
    """FleetStateRecord -> mission.coordinator.Announcement (the carrier's word on what it did)."""
    return Announcement(
        carrier_id=record.carrier_id,
        stage=record.stage,
        deploy=record.deploy,
        local=record.local,
        deployed_stages=tuple(record.deployed_stages),
        value=float(record.value),
    )


def command_record(cmd: CommandOut, stamp_ns: int) -> DeployCommandRecord:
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


def command_msg(cmd: CommandOut, stamp_ns: int) -> DeployCommand:
    """mission.coordinator.CommandOut -> marsupial_deploy_msgs/DeployCommand."""
    return fill_command(DeployCommand(), command_record(cmd, stamp_ns))


def status_values(status: Mapping[str, object]) -> list[tuple[str, str]]:
    """Flatten Coordinator.status() into (key, value) pairs for a DiagnosticStatus."""
    pairs: list[tuple[str, str]] = [
        ("stage", str(status.get("stage"))),
        ("num_stages", str(status.get("num_stages"))),
        ("finished", str(status.get("finished"))),
        ("algorithm", str(status.get("algorithm"))),
    ]
    carriers = status.get("carriers") or {}
    assert isinstance(carriers, Mapping)
    for cid, info in carriers.items():
        pairs.append((f"{cid}.remaining", str(info.get("remaining"))))
        pairs.append((f"{cid}.deployed_stages", str(info.get("deployed_stages"))))
        pairs.append((f"{cid}.lost", str(info.get("lost"))))
        if info.get("local_stages") or info.get("overridden_stages"):
            pairs.append((f"{cid}.local_stages", str(info.get("local_stages"))))
            pairs.append((f"{cid}.overridden_stages", str(info.get("overridden_stages"))))
        if info.get("ended"):
            pairs.append((f"{cid}.ended", "True"))
    for group in ("counters", "rejected"):
        values = status.get(group) or {}
        assert isinstance(values, Mapping)
        for key, value in values.items():
            pairs.append((f"{group}.{key}", str(value)))
    seconds = status.get("last_decide_seconds")
    if isinstance(seconds, float):
        pairs.append(("last_decide_seconds", f"{seconds:.6f}"))
    return pairs


def mission_expected_reward(commands: Sequence[CommandOut]) -> float:
    """The planner's mission estimate at a decision: its one value when every carrier's command
    carries the same, else the sum of the finite per-carrier values (NaN when none)."""
    values = [c.expected_reward for c in commands if math.isfinite(c.expected_reward)]
    if not values:
        return math.nan
    if len(values) == len(commands) and len(set(values)) == 1:
        return values[0]
    return float(sum(values))


def mission_status_msg(
    coordinator: Coordinator | None, lifecycle_state: str, mission: int, algorithm: str
) -> MissionStatus:
    """The MissionStatus of `coordinator` (header left empty; an empty mission when unconfigured)."""
    msg = MissionStatus(lifecycle_state=lifecycle_state, mission=mission, algorithm=algorithm)
    msg.expected_reward = math.nan
    if coordinator is None:
        return msg
    status = coordinator.status()
    msg.stage = int(status["stage"])
    msg.num_stages = int(status["num_stages"])
    msg.finished = bool(status["finished"])
    last = [coordinator.command(c, coordinator.stage - 1) for c in coordinator.carriers]
    decided = [c for c in last if c is not None]
    msg.expected_reward = mission_expected_reward(decided)
    for cid, info in status["carriers"].items():
        cmd = coordinator.command(cid, coordinator.stage - 1)
        msg.carriers.append(
            CarrierStatus(
                carrier_id=cid,
                passengers=int(info["passengers"]),
                passengers_remaining=max(0, int(info["remaining"])),
                deployed_stages=[int(j) for j in info["deployed_stages"]],
                lost=bool(info["lost"]),
                expected_reward=math.nan if cmd is None else float(cmd.expected_reward),
                local_stages=[int(j) for j in info["local_stages"]],
                overridden_stages=[int(j) for j in info["overridden_stages"]],
                ended=bool(info.get("ended", False)),
            )
        )
    return msg


@dataclass(frozen=True)
class SeenPoint:
    """What the markers show of one decision point."""

    position: tuple[float, float, float]
    valid: bool
    value: float


def point_markers(
    carrier_index: int,
    carrier_id: str,
    stage: int,
    num_stages: int,
    point: SeenPoint,
    deployed: bool,
    frame_id: str,
) -> list[Marker]:
    """The markers of one decided point: a sphere (green deployed, blue valid, grey invalid;
    bigger for bigger values) and, where deployed, a labelled cylinder above it. Ids are unique
    per (carrier, stage) in each namespace."""
    x, y, z = point.position
    if not all(map(math.isfinite, (x, y, z))):
        return []
    m = Marker()
    m.header.frame_id = frame_id
    m.ns = "decision_points"
    m.id = carrier_index * num_stages + stage
    m.type = Marker.SPHERE
    m.action = Marker.ADD
    m.pose.position.x, m.pose.position.y, m.pose.position.z = x, y, z
    m.pose.orientation.w = 1.0
    size = 0.3 + (0.1 * min(point.value, 20.0) if point.valid and math.isfinite(point.value) else 0.0)
    m.scale.x = m.scale.y = m.scale.z = size
    m.color.a = 1.0
    if deployed:
        m.color.g = 1.0
    elif point.valid:
        m.color.b = 1.0
    else:
        m.color.r = m.color.g = m.color.b = 0.5
    out = [m]
    if deployed:
        d = Marker()
        d.header.frame_id = frame_id
        d.ns = "deployments"
        d.id = m.id
        d.type = Marker.CYLINDER
        d.action = Marker.ADD
        d.pose.position.x, d.pose.position.y, d.pose.position.z = x, y, z + 0.5
        d.pose.orientation.w = 1.0
        d.scale.x = d.scale.y = 0.4
        d.scale.z = 1.0
        d.color.g = d.color.a = 1.0
        d.text = f"{carrier_id} stage {stage}"
        out.append(d)
    return out


def clear_markers(frame_id: str) -> Marker:
    """A DELETEALL marker (RViz forgets the previous mission's markers)."""
    m = Marker()
    m.header.frame_id = frame_id
    m.action = Marker.DELETEALL
    return m


def report_entry(report: Report, previous: DiagnosticStatus | None) -> DiagnosticStatus:
    """The status entry of one (field, carrier): the latest report's level and line, and how
    many reports it has had."""
    count = 1 if previous is None else int(previous.values[1].value) + 1
    return DiagnosticStatus(
        level=_LEVELS.get(report.level, DiagnosticStatus.WARN),
        name=f"{NODE_NAME}: {report.field}",
        message=report.line(),
        hardware_id=report.carrier_id,
        values=[KeyValue(key="field", value=report.field), KeyValue(key="count", value=str(count))],
    )


def mission_entry(
    coordinator: Coordinator | None, lifecycle_state: str, mission: int, error: Exception | None
) -> DiagnosticStatus:
    """The ``deploy_planner: mission`` entry: lifecycle state, stage, lost carriers, counters, and the
    preparations between decision points when there were any (their count, those a decision
    overtook, the last one's seconds: the sum of its steps)."""
    s = DiagnosticStatus(name=f"{NODE_NAME}: mission", hardware_id=NODE_NAME)
    if coordinator is None:
        s.level = DiagnosticStatus.WARN if error else DiagnosticStatus.OK
        s.message = lifecycle_state + (f"; configure failed: {error}" if error else "")
        return s
    status = coordinator.status()
    lost = [c for c, info in status["carriers"].items() if info["lost"]]
    s.level = DiagnosticStatus.WARN if lost else DiagnosticStatus.OK
    done = "finished" if status["finished"] else f"stage {status['stage']}/{status['num_stages']}"
    s.message = f"{lifecycle_state}, {done}" + (f"; lost: {', '.join(lost)}" if lost else "")
    s.values = [
        KeyValue(key="lifecycle_state", value=lifecycle_state),
        KeyValue(key="mission", value=str(mission)),
        *(KeyValue(key=k, value=v) for k, v in status_values(status)),
    ]
    if coordinator.prepare_seconds or coordinator.prepares_stopped:  # a learning prior was prepared
        s.values += [
            KeyValue(key="preparations", value=str(len(coordinator.prepare_seconds))),
            KeyValue(key="prepares_stopped", value=str(coordinator.prepares_stopped)),
        ]
        if coordinator.prepare_seconds:
            s.values.append(
                KeyValue(key="last_prepare_seconds", value=f"{coordinator.prepare_seconds[-1]:.6f}")
            )
    return s


def silence_entry(
    status: SilenceStatus, silence: PointSilence, now: float, timeout: float
) -> DiagnosticStatus:
    """The ``deploy_planner: decision points`` entry: WARN after `timeout` seconds without a point
    while active, with the seconds since each carrier's last point."""
    return DiagnosticStatus(
        level=DiagnosticStatus.WARN if status.warn else DiagnosticStatus.OK,
        name=f"{NODE_NAME}: decision points",
        message=status.message,
        hardware_id=NODE_NAME,
        values=[
            KeyValue(key="silent_for", value="" if status.silent_for is None else f"{status.silent_for:.3f}"),
            KeyValue(key="silence_timeout", value=f"{timeout:g}"),
            *(KeyValue(key=f"last_point_{c}", value=ago) for c, ago in silence.ago(now)),
        ],
    )


# --------------------------------------------------------------------------- the node


class DeployPlanner(LifecycleNode):
    """deploy_planner. `overrides` are parameters given without ROS args (e.g. a plain params
    file); an unknown name among them (or among `strict`) is an error, other unknown names (a
    ``/**`` section) are a warning."""

    def __init__(
        self,
        overrides: Mapping[str, Value] | None = None,
        *,
        strict: Iterable[str] | None = None,
        **ros: Unpack[RosArgs],
    ) -> None:
        super().__init__(NODE_NAME, **node_init(overrides, ros))
        self.params = declare(self, PARAMETERS, set(overrides or {}) if strict is None else strict)
        _mission, self.options = split_parameters(self.params)
        self.config: PlannerConfig | None = None
        self.coordinator: Coordinator | None = None
        self.lifecycle_state = "unconfigured"
        self.mission = 0
        self.published: deque[DeployCommandRecord] = deque(maxlen=PUBLISHED_KEPT)  # last commands sent
        self.finished_logged = False
        self.error: Exception | None = None  # why the last configure failed
        self._active = False
        self._buffer: list[PointIn | Announcement] = []
        self._points: dict[tuple[str, int], SeenPoint] = {}
        self._marker_history: dict[tuple[str, int], Marker] = {}  # (ns, id) -> latest marker
        self._command_pubs: dict[str, Publisher] = {}
        self._point_subs: list[Subscription] = []
        self._fleet_sub: Subscription | None = None
        # FleetState.mission per carrier: the number this mission follows, and the highest number
        # an earlier mission of this process followed (older messages are stale)
        self._fleet_mission: dict[str, int] = {}
        self._fleet_floor: dict[str, int] = {}
        self._said_missions: set[tuple[str, int]] = set()
        self._entries: dict[tuple[str, str], DiagnosticStatus] = {}
        self._silence = PointSilence(())  # carriers set at configure
        self._last_status: MissionStatus | None = None
        self._recovered = False
        self._starting = False
        self._said_full = False
        # the next stage's preparation (Coordinator.preparing), a step per guard-condition callback
        self._prep: Generator[None, None, int] | None = None
        self._prep_gc: GuardCondition = self.create_guard_condition(self._on_prepare_step)
        self._diagnostics = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 100)
        self._status_pub = self.create_publisher(MissionStatus, STATUS_TOPIC, latched_qos())
        self._markers = self.create_publisher(MarkerArray, MARKERS_TOPIC, latched_qos())
        self.create_service(Trigger, "~/reset_mission", self._on_reset)
        self.create_service(GetThresholds, "~/get_thresholds", self._on_get_thresholds)
        self._tick_timer: Timer = self.create_timer(self.options.tick_period, self._on_tick)
        self._diag_timer: Timer = self.create_timer(self.options.diagnostics_period, self.publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self._publish_status()
        if self.options.autostart:
            self._starting = True
            self.trigger_configure()
            self._starting = False
            if self.error is not None:
                give_up(self)
                raise self.error
            self.trigger_activate()

    # -------------------------------------------------------------- lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Validate the parameters, open the mission (journal recovery included)."""
        try:
            self.config, self.options = mission_config(self.params)
            self.coordinator = Coordinator(
                self.config, journal_path=self.config.journal or None, hybrid=self.options.hybrid
            )
        except Exception as exc:  # a bad configuration: one line, state stays unconfigured
            self.error = exc
            self.config = self.coordinator = None
            if not self._starting:  # autostart raises it: the console script prints one line
                self.get_logger().error(f"configure failed: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.error = None
        self.mission += 1
        self._silence = PointSilence(tuple(self.config.carrier_ids))
        self._recovered = self.coordinator.stage > 0
        self._open_topics()
        self.lifecycle_state = "inactive"
        self._flush_reports()
        self._publish_status()
        self.get_logger().info(
            f"mission {self.mission}: {len(self.config.carrier_ids)} carriers x {self.config.num_stages} "
            f"stages with {self.config.algorithm} (seed {self.config.seed}); starting at stage "
            f"{self.coordinator.stage}"
        )
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Publish commands from now on: the journal's recovered ones, then the kept points'."""
        self._active = True
        self.lifecycle_state = "active"
        self._silence.start(self.now_seconds())
        if self._recovered:
            self._recovered = False
            self._republish_recovered()
        kept, self._buffer = self._buffer, []
        for point in kept:
            self._take(point)
        self._prepare_next()  # the first stage too, before its points come
        self._publish_status()
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Stop publishing commands; points that arrive are kept for activation."""
        self._active = False
        self.lifecycle_state = "inactive"
        self._silence.stop()
        self._publish_status()
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """End the mission: its journal is kept under a new name; the next configure starts anew."""
        self._end_mission()
        self._close_topics()
        self.config = None
        self.lifecycle_state = "unconfigured"
        self._publish_status()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """Close the journal as it is (a restart recovers from it)."""
        self._active = False
        if self.coordinator is not None:
            self.coordinator.close()
        self.lifecycle_state = "finalized"
        self._publish_status()
        return TransitionCallbackReturn.SUCCESS

    def _open_topics(self) -> None:
        assert self.config is not None
        n = self.config.num_stages
        self._command_pubs = {
            c: self.create_publisher(
                DeployCommand, command_topic(c, self.options.command_topic), qos_commands(n)
            )
            for c in self.config.carrier_ids
        }
        if self.options.fleet_topic:
            self._fleet_sub = self.create_subscription(
                FleetState, self.options.fleet_topic, self._on_fleet, qos_fleet(len(self.config.carrier_ids))
            )
        self._point_subs = [
            self.create_subscription(
                DecisionPoint,
                point_topic(c),
                lambda msg, topic_carrier=c: self._on_point(topic_carrier, msg),
                qos_points(n, len(self.config.carrier_ids), keep_all=True),
            )
            for c in self.config.carrier_ids
        ]

    def _close_topics(self) -> None:
        for pub in self._command_pubs.values():
            self.destroy_publisher(pub)
        for sub in self._point_subs:
            self.destroy_subscription(sub)
        if self._fleet_sub is not None:
            self.destroy_subscription(self._fleet_sub)
        self._command_pubs, self._point_subs, self._fleet_sub = {}, [], None

    def _end_mission(self) -> str:
        """Close the coordinator, keep its journal aside, forget points and markers; a line."""
        kept = ""
        for cid, number in self._fleet_mission.items():  # the next mission ignores these numbers
            self._fleet_floor[cid] = max(self._fleet_floor.get(cid, 0), number)
        self._fleet_mission, self._said_missions = {}, set()
        self._silence.stop()
        self._stop_preparing()
        if self.coordinator is not None:
            self.coordinator.close()
            if self.config is not None and self.config.journal:
                target = journal.rotate(self.config.journal)
                kept = f"; journal kept as {target}" if target else ""
        self.coordinator = None
        self._buffer, self._points, self._marker_history = [], {}, {}
        self.published = deque(maxlen=PUBLISHED_KEPT)
        self.finished_logged = False
        self._markers.publish(MarkerArray(markers=[clear_markers(self.options.frame_id)]))
        return kept

    # -------------------------------------------------------------- services
    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """~/reset_mission: end the mission and start a new one with the current parameters."""
        if self.config is None:
            response.success = False
            response.message = f"not configured (lifecycle state {self.lifecycle_state})"
            return response
        try:
            kept = self._end_mission()
            self._close_topics()  # new publishers: late joiners get no command of the old mission
            self.coordinator = Coordinator(
                self.config, journal_path=self.config.journal or None, hybrid=self.options.hybrid
            )
            self.mission += 1
            self._open_topics()
            if self._active:
                self._silence.start(self.now_seconds())
            self._prepare_next()
        except Exception as exc:
            response.success = False
            response.message = f"reset failed: {exc}"
            self.get_logger().error(response.message)
            return response
        response.success = True
        response.message = f"mission {self.mission} started{kept}"
        self.get_logger().info(response.message)
        self._flush_reports()
        self._publish_status()
        return response

    def _on_get_thresholds(
        self, request: GetThresholds.Request, response: GetThresholds.Response
    ) -> GetThresholds.Response:
        """~/get_thresholds: a carrier's SSAP thresholds at the current stage."""
        if self.coordinator is None:
            response.success = False
            response.message = f"not configured (lifecycle state {self.lifecycle_state})"
            return response
        try:
            th = self.coordinator.thresholds(request.carrier_id)
        except Exception as exc:
            response.success = False
            response.message = str(exc)
            return response
        import json

        response.success = True
        response.stage = th.stage
        response.stages_remaining = th.stages_remaining
        response.passengers = th.passengers
        response.prior = json.dumps(th.prior_spec, sort_keys=True, default=float)
        response.threshold = th.threshold
        response.table = [float(v) for v in th.table.ravel()]
        response.expected_reward = th.expected_value
        response.message = (
            f"{th.carrier_id}: stage {th.stage}, {th.stages_remaining} valid stages left, "
            f"{th.passengers} passengers; deploy iff value > {th.threshold:g}"
        )
        return response

    # -------------------------------------------------------------- parameters
    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """Accept tunables that validate (rclpy has refused read-only / mistyped / out-of-range)."""
        changes = {p.name: p.value for p in parameters if p.name in TUNABLE}
        try:
            for p in parameters:
                if p.name in _NODE_NAMES:
                    split_parameters({**self.params, p.name: p.value})
            if self.config is not None and changes:
                retune(self.config, changes)
            elif changes:
                validate(MISSION_PARAMETERS, changes)
        except Exception as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, parameters: list[Parameter]) -> None:
        """Apply accepted values: the next decision uses them."""
        self.params = {**self.params, **{p.name: p.value for p in parameters if p.name in self.params}}
        _mission, options = split_parameters(self.params)
        if options.diagnostics_period != self.options.diagnostics_period:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = self.create_timer(options.diagnostics_period, self.publish_diagnostics)
        self.options = options
        changes = {p.name: p.value for p in parameters if p.name in TUNABLE}
        if self.config is not None and changes:
            self.config = retune(self.config, changes)
            if self.coordinator is not None:
                self.coordinator.retune(self.config)
            self.get_logger().info(
                "from the next decision on: " + ", ".join(f"{k} = {brief(v)}" for k, v in changes.items())
            )
        self._publish_status()

    # -------------------------------------------------------------- callbacks
    def now_seconds(self) -> float:
        """The node clock in seconds (simulated time with use_sim_time)."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_point(self, topic_carrier: str, msg: DecisionPoint) -> None:
        """One DecisionPoint: check its topic, hand it to the coordinator (or keep it), publish."""
        try:
            if msg.carrier_id != topic_carrier:
                if self.coordinator is not None:
                    self.coordinator.counters["points"] += 1  # received, rejected before the coordinator
                self._reject(
                    topic_carrier,
                    "carrier_id",
                    f"point names carrier {brief(msg.carrier_id)} on {point_topic(topic_carrier)}; ignored",
                )
                return
            point = point_in_from_msg(msg)
            self._silence.heard(topic_carrier, self.now_seconds())
            if self._silence.warned:  # the silence is over: say so now, not at the next period
                self.publish_diagnostics()
            if self._active:
                self._take(point)
            else:
                self._keep(point)
        except Exception as exc:  # never crash on a message; say what happened (log and /diagnostics)
            self._reject(
                topic_carrier,
                "decision_point",
                f"not handled ({type(exc).__name__}: {brief(str(exc), 120)})",
                level="error",
            )

    def _on_fleet(self, msg: FleetState) -> None:
        """One FleetState: the carrier's word on what it did goes to the coordinator (or is kept)."""
        try:
            record = fleet_state_from_msg(msg)
            if not self._same_mission(record):
                return
            note = announcement_from_record(record)
            if self._active:
                self._take(note)
            elif self.coordinator is not None:
                self._keep(note)
        except Exception as exc:  # never crash on a message
            why = f"{type(exc).__name__}: {brief(str(exc), 120)}"
            self._reject("", "fleet_state", f"not handled ({why})", level="error")

    def _same_mission(self, record: FleetStateRecord) -> bool:
        """Whether a FleetState belongs to this mission: the first carrier mission number heard
        after the planner's mission started (above those of its earlier missions) is followed;
        others are ignored (reported once per carrier and number)."""
        cid, number = record.carrier_id, int(record.mission)
        followed = self._fleet_mission.get(cid)
        if followed is None and number > self._fleet_floor.get(cid, 0):
            self._fleet_mission[cid] = followed = number
        if number == followed:
            return True
        if self.coordinator is not None:
            self.coordinator.counters["other_mission"] = self.coordinator.counters.get("other_mission", 0) + 1
        if (cid, number) not in self._said_missions:
            self._said_missions.add((cid, number))
            why = f"this mission follows its mission {followed}" if followed else "from an earlier mission"
            self._reject(cid, "mission", f"FleetState of its mission {number} ignored ({why})", level="info")
        return False

    def _reject(self, carrier_id: str, field: str, message: str, level: str = "warning") -> None:
        """A rejected message: counted and reported through the coordinator's flood limit."""
        if self.coordinator is None:
            self._emit([Report(level, carrier_id, field, message)])
            return
        self.coordinator.reject(carrier_id, field, message, level=level)
        self._flush_reports()

    def _keep(self, point: PointIn | Announcement) -> None:
        """Inactive: keep the point for activation (at most a few missions' worth; the oldest go)."""
        assert self.config is not None
        limit = max(1000, 4 * len(self.config.carrier_ids) * self.config.num_stages)
        if len(self._buffer) >= limit:
            del self._buffer[0]
            if not self._said_full:
                self._said_full = True
                self.get_logger().warning(f"inactive: more than {limit} points kept; dropping the oldest")
        self._buffer.append(point)

    def _take(self, point: PointIn | Announcement) -> None:
        assert self.coordinator is not None
        if isinstance(point, Announcement):
            self._publish(self.coordinator.on_announcement(point, now=self.now_seconds()))
            self._publish_status()  # a fact may change a carrier's count without a new command
            self._prepare_next()
            return
        if 0 <= point.stage < self.coordinator.num_stages:  # markers only for real stages: bounded
            self._points.setdefault(
                (point.carrier_id, point.stage),
                SeenPoint(tuple(point.position), bool(point.valid), float(point.value)),  # type: ignore[arg-type]
            )
        self._publish(self.coordinator.on_point(point, now=self.now_seconds()))
        self._prepare_next()  # the commands are out: get ready for the next stage meanwhile

    @property
    def preparing(self) -> bool:
        """True while a preparation of the next stage is under way (between its steps)."""
        return self._prep is not None

    def _prepare_next(self) -> None:
        """Start preparing the next stage (``Coordinator.preparing``) unless a preparation is under
        way. Its steps run one per guard-condition callback, so the executor takes the decision
        points that arrive meanwhile between two steps; such a point is decided without the
        preparation it overtakes (as ``evaluate`` decides), which then stops."""
        if self._prep is None and self.coordinator is not None and self._active:
            self._prep = self.coordinator.preparing()
            if self._prep is not None:
                self._prep_gc.trigger()

    def _on_prepare_step(self) -> None:
        """One step of the preparation under way; at its end, the next one (the stage that is next
        now, when the mission moved on meanwhile)."""
        steps = self._prep
        if steps is None:
            return
        try:
            next(steps)
        except StopIteration:
            self._prep = None
            self._flush_reports()  # a failed preparation's warning
            self._prepare_next()
            return
        except Exception as exc:  # never crash the executor: the next stage is decided without it
            self._prep = None
            self.get_logger().error(f"preparing the next stage failed: {exc!r}")
            return
        self._prep_gc.trigger()

    def _stop_preparing(self) -> None:
        """Drop the preparation under way (its mission ends)."""
        if self._prep is not None:
            self._prep.close()
            self._prep = None

    def _on_tick(self) -> None:
        if not self._active or self.coordinator is None:
            return
        try:
            self._publish(self.coordinator.on_tick(self.now_seconds()))
            self._prepare_next()
        except Exception as exc:
            self.get_logger().error(f"stage_timeout check failed: {exc!r}")
        if self.coordinator.finished:
            self.log_finished()

    def log_finished(self) -> None:
        """Once per mission: the deployments, passengers left and the point counters, one line."""
        if self.coordinator is None or self.finished_logged:
            return
        self.finished_logged = True
        remaining = self.coordinator.remaining
        left = dict(zip(self.coordinator.carriers, (int(r) for r in remaining), strict=True))
        counts = {**self.coordinator.counters, "rejected": sum(self.coordinator.rejected.values())}
        self.get_logger().info(
            f"mission finished: {int(self.coordinator.deployments.sum())} deployments, "
            f"passengers left {left}; counters " + " ".join(f"{k}={v}" for k, v in counts.items())
        )
        self.publish_diagnostics()

    # -------------------------------------------------------------- output
    def _republish_recovered(self) -> None:
        """Commands recovered from the journal go out again (transient-local: late joiners get them)."""
        assert self.coordinator is not None
        self._publish(
            [
                cmd
                for j in range(self.coordinator.stage)
                for c in self.coordinator.carriers
                if (cmd := self.coordinator.command(c, j)) is not None
            ],
            log=False,
        )

    def _publish(self, commands: Sequence[CommandOut | None], log: bool = True) -> None:
        stamp = self.get_clock().now().nanoseconds
        sent = [cmd for cmd in commands if cmd is not None]
        for cmd in sent:
            self._command_pubs[cmd.carrier_id].publish(command_msg(cmd, stamp))
            self.published.append(command_record(cmd, stamp))
            if cmd.deploy and log and cmd.algorithm == LOCAL:
                self.get_logger().info(f"stage {cmd.stage}: {cmd.carrier_id} deployed (its own decision)")
            elif cmd.deploy and log:
                self.get_logger().info(
                    f"stage {cmd.stage}: {cmd.carrier_id} deploys (value {cmd.value:g}, "
                    f"threshold {cmd.threshold:g})"
                )
        self._flush_reports()
        if sent:
            self._add_markers(sent)
            self._publish_status()

    def _flush_reports(self) -> None:
        if self.coordinator is not None:
            self._emit(self.coordinator.drain_reports())

    def _emit(self, reports: Sequence[Report]) -> None:
        """Log each report and publish it at once; it stays a status entry of every period."""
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
            key = (report.field, report.carrier_id)
            self._entries[key] = status = report_entry(report, self._entries.get(key))
            array.status.append(status)
        self._diagnostics.publish(array)

    def publish_diagnostics(self) -> None:
        """The mission entry and every report entry so far (diagnostic_updater style)."""
        try:
            self._flush_reports()
            array = DiagnosticArray()
            array.header.stamp = self.get_clock().now().to_msg()
            entry = mission_entry(self.coordinator, self.lifecycle_state, self.mission, self.error)
            array.status = [entry, self._silence_entry(), *self._entries.values()]
            self._diagnostics.publish(array)
        except Exception as exc:
            self.get_logger().error(f"diagnostics failed: {exc!r}")

    def _silence_entry(self) -> DiagnosticStatus:
        """The decision points entry now; a line in the log when it turns WARN or back to OK."""
        now, timeout = self.now_seconds(), self.options.silence_timeout
        stage = self.coordinator.stage if self.coordinator is not None else 0
        finished = self.coordinator is not None and self.coordinator.finished
        status = self._silence.status(now, timeout, stage, finished)
        if status.changed and status.warn:
            self.get_logger().warning(status.message)
        elif status.changed:
            self.get_logger().info(f"decision points again ({status.message})")
        return silence_entry(status, self._silence, now, timeout)

    def _publish_status(self) -> None:
        """MissionStatus on change (transient-local: a late subscriber gets the latest)."""
        algorithm = self.config.algorithm if self.config is not None else str(self.params["algorithm"])
        msg = mission_status_msg(self.coordinator, self.lifecycle_state, self.mission, algorithm)
        if self._last_status is not None and _same_status(msg, self._last_status):
            return
        self._last_status = msg
        msg.header.stamp = self.get_clock().now().to_msg()
        self._status_pub.publish(msg)

    def _add_markers(self, commands: Sequence[CommandOut]) -> None:
        """Add the decided points' markers; publish the whole history (transient-local, depth 1)."""
        assert self.coordinator is not None and self.config is not None
        deployed = self.coordinator.deployments
        index = {c: i for i, c in enumerate(self.coordinator.carriers)}
        stamp = self.get_clock().now().to_msg()
        n = self.config.num_stages
        for cmd in commands:
            cid, stage = cmd.carrier_id, int(cmd.stage)
            point = self._points.get((cid, stage))
            if point is None or cid not in index or not 0 <= stage < n:
                continue
            point = replace(point, valid=point.valid and math.isfinite(cmd.value))
            for m in point_markers(
                index[cid], cid, stage, n, point, bool(deployed[index[cid], stage]), self.options.frame_id
            ):
                m.header.stamp = stamp
                self._marker_history[(m.ns, m.id)] = m
        self._markers.publish(MarkerArray(markers=list(self._marker_history.values())))

    def wait_for_acks(self, timeout: float) -> bool:
        """Block until every subscriber acknowledged every command (or `timeout` wall seconds)."""
        deadline = time.monotonic() + timeout
        ok = True
        for pub in self._command_pubs.values():
            left = max(0.0, deadline - time.monotonic())
            ok = pub.wait_for_all_acked(Duration(seconds=left)) and ok
        return ok

    def close_outputs(self) -> None:
        """Close the journal (its stages are on disk already): before the middleware teardown."""
        if self.coordinator is not None:
            self.coordinator.close()

    def destroy_node(self) -> None:
        try:
            self.close_outputs()
        finally:
            super().destroy_node()


def _same_status(a: MissionStatus, b: MissionStatus) -> bool:
    """Equal apart from the header (NaN equals NaN)."""

    def key(m: MissionStatus) -> tuple[object, ...]:
        nan = "nan"
        return (
            m.lifecycle_state,
            m.mission,
            m.stage,
            m.num_stages,
            m.finished,
            m.algorithm,
            nan if math.isnan(m.expected_reward) else m.expected_reward,
            tuple(
                (
                    c.carrier_id,
                    c.passengers,
                    c.passengers_remaining,
                    tuple(c.deployed_stages),
                    c.lost,
                    nan if math.isnan(c.expected_reward) else c.expected_reward,
                    tuple(c.local_stages),
                    tuple(c.overridden_stages),
                    c.ended,
                )
                for c in m.carriers
            ),
        )

    return key(a) == key(b)


# --------------------------------------------------------------------------- console script


def _spin(node: DeployPlanner) -> int:
    """Spin until shutdown, or (exit_when_finished) until every command is acknowledged."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    while rclpy.ok():
        try:
            rclpy.spin_once(node, timeout_sec=0.1)
        except (KeyboardInterrupt, ExternalShutdownException):
            raise
        except Exception as exc:  # a library callback (e.g. the /clock time source on a bad message)
            why = f"{type(exc).__name__}: {brief(str(exc), 120)}"
            node._reject("", "callback", f"a callback failed ({why}); the node goes on", "error")
        coordinator = node.coordinator
        if node.options.exit_when_finished and coordinator is not None and coordinator.finished:
            node.log_finished()
            node.publish_diagnostics()
            node.wait_for_acks(5.0)  # reliable subscribers must have every command before we go
            break
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console script deploy_planner: exit 0 on shutdown / finished, 2 on bad configuration."""
    from marsupial_deploy_ros.errors import USER_ERRORS

    return run_node(
        NODE_NAME,
        argv,
        params_parser(NODE_NAME, "Centralized deployment planner (parameters: docs/ros_interface.md)."),
        PARAMETERS,
        lambda values, strict: DeployPlanner(values, strict=strict),
        (ConfigError, *USER_ERRORS),
        _spin,
    )


if __name__ == "__main__":
    sys.exit(main())
