"""decision_point_replay: play a rosbag2 recording of DecisionPoint messages, record the commands.

Modes:

* ``lockstep`` (default): stage j+1 is published only after every carrier's DeployCommand for
  stage j arrived (or ``lockstep_timeout`` passed on the node clock: then the missing carriers are
  named and the replay goes on), so a whole mission runs headless and deterministically at
  planning speed.
* ``clock``: messages are published on the recorded clock, ``rate`` times faster (``rate: 0`` =
  as fast as possible), paced by the steady clock; with ``publish_clock`` the node publishes that
  recorded clock on ``/clock`` (rosgraph_msgs/Clock), so nodes with ``use_sim_time`` run on it.

Nothing is played until every point topic has a subscriber (the planner, which may start later):
the node says so every ``common.WAIT_LOG_PERIOD`` seconds, and after ``wait_for_subscribers`` without one it
logs an error and exits 1.

Topics are relative (``<carrier_id>/decision_point``, ``<carrier_id>/deploy_command``): a
namespace or remap moves them as it moves the planner's. ``start_stage`` skips the stages before
it (resuming a mission, e.g. after a planner restart). The commands received for the played
stages (the first one per (carrier, stage); repeats and commands for other stages are counted,
not stored) are written to ``output`` (a rosbag2 MCAP file) when the replay ends. Each carrier's
final recorded point goes out with ``last: true`` (its mission ends there) unless ``mark_last`` is
false (a recording cut short that a later replay continues). Exit status: 0 when every expected
command arrived, 1 when some did not (or no planner subscribed), 2 for a bad parameter or an
unreadable recording (damaged files are replayed only with ``allow_partial: true``).
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Unpack

from builtin_interfaces.msg import Time
from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg

from marsupial_deploy_ros.io.bags import check_replaceable, load_decision_points, write_deploy_commands
from marsupial_deploy_ros.io.errors import RecordingError
from marsupial_deploy_ros.io.messages import (
    DecisionPointRecord,
    DeployCommandRecord,
    command_from_msg,
    fill_point,
)
from marsupial_deploy_ros.io.share import Resource, resolve
from marsupial_deploy_ros.mission.parameters import Kind, ParameterError, ParameterSpec, Value, validate
from marsupial_deploy_ros.nodes.common import (
    ConfigError,
    RosArgs,
    SubscriberWait,
    command_topic,
    declare,
    node_init,
    params_parser,
    point_topic,
    reliable_qos,
    run_node,
)
from marsupial_deploy_ros.planning.errors import brief

NODE_NAME = "decision_point_replay"
MODES = ("lockstep", "clock")
CLOCK_TOPIC = "/clock"
# Bring-up: the planner may start after the replay and take a while on a busy robot computer.
WAIT_FOR_SUBSCRIBERS = 120.0
# The slowest clock-mode playback (a recorded second in at most 1000 s): a mistyped rate cannot stall it.
MIN_RATE = 0.001

PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec(
        "bag",
        "",
        Kind.STRING,
        "recording to play: .mcap file, .db3 file, rosbag2 directory or installed name (required)",
    ),
    ParameterSpec(
        "output", "", Kind.STRING, "MCAP file the received commands are written to (empty = not written)"
    ),
    ParameterSpec(
        "mode",
        "lockstep",
        Kind.STRING,
        "lockstep (stage j+1 after all commands of j) or clock",
        choices=MODES,
    ),
    ParameterSpec(
        "rate",
        1.0,
        Kind.DOUBLE,
        f"clock mode: playback speed factor (0 = as fast as possible; else at least {MIN_RATE:g})",
        minimum=0.0,
        maximum=1e6,
    ),
    ParameterSpec("start_stage", 0, Kind.INTEGER, "first stage to play (resume a mission)", minimum=0),
    ParameterSpec("allow_partial", False, Kind.BOOL, "replay the readable part of a damaged recording"),
    ParameterSpec(
        "wait_for_subscribers",
        WAIT_FOR_SUBSCRIBERS,
        Kind.DOUBLE,
        "seconds to wait for the planner's subscription on every point topic before playing (a line "
        "every 10 s while waiting); none by then: an error and exit 1 (0 = play at once)",
        minimum=0.0,
        maximum=3600.0,
    ),
    ParameterSpec(
        "lockstep_timeout",
        30.0,
        Kind.DOUBLE,
        "lockstep: seconds (node clock) to wait for one stage's commands",
        minimum=0.0,
        exclusive_minimum=True,
        maximum=3600.0,
    ),
    ParameterSpec(
        "resend_period",
        5.0,
        Kind.DOUBLE,
        "lockstep: also re-send a stage's unanswered points every this many seconds (a point lost "
        "while discovery settles or in a radio gap; 0 = only when a new planner subscribes)",
        minimum=0.0,
        maximum=3600.0,
    ),
    ParameterSpec(
        "drain_timeout",
        10.0,
        Kind.DOUBLE,
        "seconds to wait for outstanding commands after the last point",
        minimum=0.0,
        exclusive_minimum=True,
        maximum=3600.0,
    ),
    ParameterSpec(
        "restamp",
        True,
        Kind.BOOL,
        "stamp published points with the current time (clock mode: the played clock), else the recorded one",
    ),
    ParameterSpec(
        "track_passengers",
        True,
        Kind.BOOL,
        "set passengers_remaining from the commands received (as a carrier would), else as recorded",
    ),
    ParameterSpec(
        "mark_last",
        True,
        Kind.BOOL,
        "send each carrier's final recorded point with last=true (its mission ends there); false for a "
        "recording cut short that a later replay continues",
    ),
    ParameterSpec(
        "publish_clock",
        True,
        Kind.BOOL,
        "clock mode: publish the recorded clock on /clock (rosgraph_msgs/Clock) for use_sim_time nodes",
    ),
    ParameterSpec(
        "clock_frequency",
        50.0,
        Kind.DOUBLE,
        "clock mode: /clock messages per second between points",
        minimum=0.0,
        exclusive_minimum=True,
        maximum=1000.0,
    ),
)


class ReplayError(ParameterError):
    """Bad replay parameter (one line naming it)."""


@dataclass(frozen=True)
class ReplayConfig:
    """Validated replay parameters."""

    bag: str
    output: str = ""
    mode: str = "lockstep"
    rate: float = 1.0
    start_stage: int = 0
    allow_partial: bool = False
    wait_for_subscribers: float = WAIT_FOR_SUBSCRIBERS
    lockstep_timeout: float = 30.0
    resend_period: float = 5.0
    drain_timeout: float = 10.0
    restamp: bool = True
    track_passengers: bool = True
    mark_last: bool = True
    publish_clock: bool = True
    clock_frequency: float = 50.0


def replay_config(params: Mapping[str, Value]) -> ReplayConfig:
    """Validate replay parameters (missing ones take their defaults); ParameterError names the culprit."""
    v = validate(PARAMETERS, params)
    if 0 < v["rate"] < MIN_RATE:
        raise ReplayError(f"parameter 'rate': must be 0 or >= {MIN_RATE:g}, got {brief(v['rate'])}")
    if not v["bag"]:
        raise ReplayError("parameter 'bag': required: the recording to play")
    v["bag"] = resolve(str(v["bag"]), Resource.RECORDING)  # a path, or an installed recording's name
    output = str(v["output"])
    if output and not output.strip():
        raise ReplayError(f"parameter 'output': must be a path (empty = not written), got {brief(output)}")
    if output:  # before the replay, not after it (the commands received would be lost)
        try:
            check_replaceable(Path(output))
        except RecordingError as exc:
            raise ReplayError(f"parameter 'output': {exc}") from None
    return ReplayConfig(**v)  # type: ignore[arg-type]


@dataclass
class Plan:
    """What to publish: points grouped by stage (lockstep) and in recorded order (clock)."""

    carriers: tuple[str, ...]
    points: list[DecisionPointRecord]
    stages: list[int]
    by_stage: dict[int, list[DecisionPointRecord]] = field(default_factory=dict)
    damage: str | None = None
    initial_passengers: dict[str, int] = field(default_factory=dict)


def mark_last(records: Sequence[DecisionPointRecord]) -> list[DecisionPointRecord]:
    """The records with each carrier's final recorded point (its highest stage; the latest of equal
    ones) marked ``last``: the recording ends the carrier's mission there, so the planner ends it
    too (a carrier whose recording stops early is not waited for, its passengers stay aboard)."""
    final: dict[str, int] = {}
    for i, r in enumerate(records):
        k = final.get(r.carrier_id)
        if k is None or r.stage >= records[k].stage:
            final[r.carrier_id] = i
    ends = set(final.values())
    return [replace(r, last=True) if i in ends and not r.last else r for i, r in enumerate(records)]


def load_plan(config: ReplayConfig) -> Plan:
    """Read the recording (RecordingError for damaged / wrong files), mark each carrier's final point
    ``last`` (with ``mark_last``) and select stages >= start."""
    read = load_decision_points(config.bag, allow_partial=config.allow_partial)
    carriers: list[str] = []
    for r in read.records:
        if r.carrier_id not in carriers:
            carriers.append(r.carrier_id)
    records = mark_last(read.records) if config.mark_last else list(read.records)
    points = [r for r in records if r.stage >= config.start_stage]
    if not points:
        raise RecordingError(f"{config.bag}: no decision points at stage >= start_stage {config.start_stage}")
    by_stage: dict[int, list[DecisionPointRecord]] = {}
    for r in points:
        by_stage.setdefault(r.stage, []).append(r)
    initial: dict[str, int] = {}
    for r in sorted(read.records, key=lambda r: r.stage):
        initial.setdefault(r.carrier_id, int(r.passengers_remaining))
    return Plan(tuple(carriers), points, sorted(by_stage), by_stage, read.damage, initial)


def expected_commands(plan: Plan) -> set[tuple[str, int]]:
    """Every (carrier, stage) a planner answers for the played stages (one command per carrier)."""
    return {(c, j) for j in plan.stages for c in plan.carriers}


def passengers_left(
    initial: Mapping[str, int],
    received: Mapping[tuple[str, int], DeployCommandRecord],
    carrier_id: str,
    stage: int,
) -> int:
    """What a carrier can vouch it holds before `stage`, from the commands received so far.

    An earlier stage whose command has not arrived yet counts as a deployment, so the count never
    exceeds the planner's own: the planner takes a larger count as a failed release and plans the
    passenger again, which a report sent ahead of the commands (clock mode, fastest replay, a
    restarted planner) must not trigger. In lockstep every earlier command has arrived and the count
    is exact.
    """
    deployed = sum(1 for (c, j), r in received.items() if c == carrier_id and j < stage and r.deploy)
    pending = sum(1 for j in range(stage) if (carrier_id, j) not in received)
    return max(0, initial[carrier_id] - deployed - pending)


@dataclass
class PlaybackClock:
    """The recorded clock in clock mode: it runs at `speed` from the last point published and
    never goes back (rate 0: points as fast as possible, real-time speed between them)."""

    speed: float
    base_ns: int = 0
    base_wall: float = 0.0

    def start(self, stamp_ns: int, wall: float) -> None:
        self.base_ns, self.base_wall = int(stamp_ns), wall

    def now_ns(self, wall: float) -> int:
        return self.base_ns + int((wall - self.base_wall) * self.speed * 1e9)

    def reach(self, stamp_ns: int, wall: float) -> None:
        """A point stamped `stamp_ns` goes out now: the clock is at least there."""
        if stamp_ns > self.now_ns(wall):
            self.start(stamp_ns, wall)


def _time_msg(ns: int) -> Time:
    return Time(sec=int(ns // 10**9), nanosec=int(ns % 10**9))


class DecisionPointReplay(Node):
    """Publishes the plan's points, collects DeployCommands, sets `done` / `exit_code`.

    `overrides` are parameters given without ROS args; an unknown name among them (or `strict`)
    is an error, others (a ``/**`` section) a warning. Raises ParameterError / RecordingError."""

    def __init__(
        self,
        overrides: Mapping[str, Value] | None = None,
        *,
        strict: Iterable[str] | None = None,
        **ros: Unpack[RosArgs],
    ) -> None:
        super().__init__(NODE_NAME, **node_init(overrides, ros))
        params = declare(self, PARAMETERS, set(overrides or {}) if strict is None else strict)
        self.config = replay_config(params)
        self.plan = load_plan(self.config)
        if self.plan.damage:
            self.get_logger().warning(f"allow_partial: {self.plan.damage}")
        point_qos = reliable_qos(max(len(self.plan.points), 10), transient_local=False)
        command_qos = reliable_qos(max(100, 2 * len(self.plan.stages)), transient_local=True)
        self._pubs = {
            c: self.create_publisher(DecisionPoint, point_topic(c), point_qos) for c in self.plan.carriers
        }
        self._subs = [
            self.create_subscription(DeployCommand, command_topic(c), self._on_command, command_qos)
            for c in self.plan.carriers
        ]
        clock_mode = self.config.mode == "clock"
        # clock mode paces on the steady clock (it is the clock source); lockstep on the node clock
        self._pace: Clock = Clock(clock_type=ClockType.STEADY_TIME) if clock_mode else self.get_clock()
        self._playback = PlaybackClock(self.config.rate if self.config.rate > 0 else 1.0)
        self._clock_pub = (
            self.create_publisher(ClockMsg, CLOCK_TOPIC, 10)
            if clock_mode and self.config.publish_clock
            else None
        )
        self._last_clock = -1.0
        self.expected = expected_commands(self.plan)
        self.received: dict[tuple[str, int], DeployCommandRecord] = {}
        self.repeats = 0
        self.unexpected = 0
        self.published = 0
        self.resent = 0
        self._last_send = 0.0
        self._sub_counts: dict[str, int] = {}
        self.done = False
        self.exit_code: int | None = None
        self.summary = ""
        self._phase = "wait"
        self._phase_start = self._now()
        self._subscribers = SubscriberWait(
            self._pubs.values(),
            self.config.wait_for_subscribers,
            self._phase_start,
            "the planner",
            "wait_for_subscribers",
        )
        self._stage_index = 0
        self._clock_index = 0
        self._clock_origin: float | None = None
        self._timed_out: list[tuple[int, list[str]]] = []
        self.create_timer(0.01, self._step, clock=self._pace)
        self.get_logger().info(
            f"replaying {len(self.plan.points)} points of {len(self.plan.carriers)} carriers, stages "
            f"{self.plan.stages[0]}..{self.plan.stages[-1]} from {self.config.bag} ({self.config.mode}"
            + (f", rate {self.config.rate:g}" if clock_mode else "")
            + ")"
        )

    def _now(self) -> float:
        return self._pace.now().nanoseconds * 1e-9

    # -------------------------------------------------------------- callbacks
    def _on_command(self, msg: DeployCommand) -> None:
        try:
            record = command_from_msg(msg)
        except Exception as exc:
            self.get_logger().error(f"unreadable DeployCommand ignored: {exc!r}")
            return
        key = (record.carrier_id, record.stage)
        if key in self.received:
            self.repeats += 1
            return
        if key not in self.expected:
            self.unexpected += 1
        self.received[key] = record

    def _step(self) -> None:
        if self.done:
            return
        try:
            now = self._now()
            if self._phase == "wait":
                self._wait(now)
            elif self._phase == "lockstep":
                self._lockstep(now)
            elif self._phase == "clock":
                self._play_clock(now)
            elif self._phase == "drain":
                self._drain(now)
            self._tick_clock(now)
        except Exception as exc:  # never a traceback from a timer; end the replay with a clear line
            self.get_logger().error(f"replay failed: {exc!r}")
            self._finish(1)

    # -------------------------------------------------------------- phases
    def _wait(self, now: float) -> None:
        """Bring-up: play once every point topic has a subscriber (the planner), saying so every
        WAIT_LOG_PERIOD seconds meanwhile; none after wait_for_subscribers: error, exit 1."""
        limit = self.config.wait_for_subscribers
        waited = now - self._phase_start
        state = self._subscribers.check(now, self.get_logger().info)
        if state == "waiting":
            return
        if state == "timeout" and limit > 0:
            self.get_logger().error(
                f"no subscriber on {', '.join(self._subscribers.missing())} after wait_for_subscribers "
                f"{limit:g}s: is the planner running, in this namespace and ROS_DOMAIN_ID? Nothing was played"
            )
            self._finish(1)
            return
        clock_pub = self._clock_pub
        if clock_pub is not None and clock_pub.get_subscription_count() == 0 and waited < min(1.0, limit):
            return  # a moment for use_sim_time nodes' /clock subscriptions to be matched too
        if self._subscribers.said:
            self.get_logger().info(f"the planner subscribed after {waited:.1f}s; playing")
        self._set_phase(self.config.mode, now)
        self._new_subscriber()  # remember who is there now
        if self.config.mode == "lockstep":
            self._publish_stage(now)

    def _publish_stage(self, now: float) -> None:
        stage = self.plan.stages[self._stage_index]
        for record in self.plan.by_stage[stage]:
            self._publish_point(record)
        self._phase_start = now
        self._last_send = now

    def _new_subscriber(self) -> bool:
        """True when a point topic gained a subscriber since the last look (a (re)started planner)."""
        grew = False
        for c, pub in self._pubs.items():
            count = pub.get_subscription_count()
            grew = grew or count > self._sub_counts.get(c, 0)
            self._sub_counts[c] = count
        return grew

    def _resend(self, now: float, stage: int, missing: list[str]) -> None:
        """Unanswered points again (the planner ignores duplicates, re-sends decided commands)."""
        self._last_send = now
        records = [r for r in self.plan.by_stage[stage] if r.carrier_id in missing]
        for record in records:
            self._publish_point(record, resent=True)
        self.resent += len(records)

    def _lockstep(self, now: float) -> None:
        stage = self.plan.stages[self._stage_index]
        missing = [c for c in self.plan.carriers if (c, stage) not in self.received]
        if missing and now - self._phase_start < self.config.lockstep_timeout:
            period = self.config.resend_period
            if self._new_subscriber() or (period > 0 and now - self._last_send >= period):
                self._resend(now, stage, missing)
            return
        if missing:
            self._timed_out.append((stage, missing))
            self.get_logger().warning(
                f"stage {stage}: no command for {', '.join(missing)} within lockstep_timeout "
                f"{self.config.lockstep_timeout:g}s; going on"
            )
        self._stage_index += 1
        if self._stage_index >= len(self.plan.stages):
            self._set_phase("drain", now)
            return
        self._publish_stage(now)

    def _play_clock(self, now: float) -> None:
        points = self.plan.points
        t0 = points[0].stamp_ns
        if self._clock_origin is None:
            self._clock_origin = now
            self._playback.start(t0, now)
        while self._clock_index < len(points):
            record = points[self._clock_index]
            if self.config.rate > 0:
                due = self._clock_origin + (record.stamp_ns - t0) * 1e-9 / self.config.rate
                if due > now:
                    return
            self._playback.reach(record.stamp_ns, now)
            self._tick_clock(now, force=True)
            self._publish_point(record)
            self._clock_index += 1
        self._set_phase("drain", now)

    def _tick_clock(self, now: float, force: bool = False) -> None:
        """/clock at clock_frequency and before every point: held at the first point's stamp until
        playback starts, then the played clock."""
        if self._clock_pub is None:
            return
        if not force and now - self._last_clock < 1.0 / self.config.clock_frequency:
            return
        self._last_clock = now
        started = self._clock_origin is not None
        stamp = self._playback.now_ns(now) if started else self.plan.points[0].stamp_ns
        self._clock_pub.publish(ClockMsg(clock=_time_msg(stamp)))

    def _drain(self, now: float) -> None:
        missing = self.expected - set(self.received)
        if missing and now - self._phase_start < self.config.drain_timeout:
            return
        self._finish(0 if not missing else 1)

    # -------------------------------------------------------------- helpers
    def _set_phase(self, phase: str, now: float) -> None:
        self._phase = phase
        self._phase_start = now

    def _publish_point(self, record: DecisionPointRecord, resent: bool = False) -> None:
        if self.config.restamp:
            if self.config.mode == "clock":
                stamp = self._playback.now_ns(self._now())
            else:
                stamp = self.get_clock().now().nanoseconds
            record = replace(record, stamp_ns=stamp)
        if self.config.track_passengers:
            left = passengers_left(
                self.plan.initial_passengers, self.received, record.carrier_id, record.stage
            )
            record = replace(record, passengers_remaining=left)
        self._pubs[record.carrier_id].publish(fill_point(DecisionPoint(), record))
        if not resent:
            self.published += 1

    def commands(self) -> list[DeployCommandRecord]:
        """Received commands of the played stages (first per (carrier, stage)), stage then carrier
        order; commands for other stages (e.g. a restarted planner's recovered ones) are only counted."""
        order = {c: i for i, c in enumerate(self.plan.carriers)}
        played = [r for k, r in self.received.items() if k in self.expected]
        return sorted(played, key=lambda r: (r.stage, order.get(r.carrier_id, 0)))

    def _finish(self, code: int) -> None:
        missing = sorted(self.expected - set(self.received), key=lambda k: (k[1], k[0]))
        if self.config.output:
            try:
                Path(self.config.output).parent.mkdir(parents=True, exist_ok=True)
                write_deploy_commands(self.config.output, self.commands())
            except (OSError, RecordingError) as exc:
                self.get_logger().error(f"output {self.config.output}: cannot write ({exc})")
                code = 1
        deployments = sum(1 for r in self.commands() if r.deploy)
        self.summary = (
            f"replay: published {self.published} points, received "
            f"{len(self.expected) - len(missing)}/{len(self.expected)} expected commands "
            f"({deployments} deployments, {self.repeats} repeats, {self.unexpected} unexpected, "
            f"{self.resent} points re-sent)"
            + (f", wrote {self.config.output}" if self.config.output and code == 0 else "")
        )
        if missing:
            shown = ", ".join(f"{c}@{j}" for c, j in missing[:10])
            self.summary += f"; missing {len(missing)}: {shown}" + (" ..." if len(missing) > 10 else "")
        if code == 0:
            self.get_logger().info(self.summary)
        else:
            self.get_logger().error(self.summary)
        self.exit_code = code
        self.done = True


def _spin(node: DecisionPointReplay) -> int:
    """Spin until the replay is done; print its summary; its exit code (1 if it never ended)."""
    import rclpy

    while rclpy.ok() and not node.done:
        rclpy.spin_once(node, timeout_sec=0.05)
    if node.summary:
        print(node.summary)
    return int(node.exit_code if node.exit_code is not None else 1)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script decision_point_replay."""
    parser = params_parser(NODE_NAME, "Replay DecisionPoint recordings.")
    parser.add_argument("bag", nargs="?", help="recording to play (same as -p bag:=...)")
    return run_node(
        NODE_NAME,
        argv,
        parser,
        PARAMETERS,
        lambda values, strict: DecisionPointReplay(values, strict=strict),
        (ConfigError, RecordingError),
        _spin,
        130,
        from_args=lambda args: {"bag": args.bag} if args.bag else {},
    )


if __name__ == "__main__":
    sys.exit(main())
