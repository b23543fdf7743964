"""decision_point_replay: play a rosbag2 recording of DecisionPoint messages, record the commands.

Modes:

* ``lockstep`` (default): stage j+1 is published only after every carrier's DeployCommand for
  stage j arrived (or ``lockstep_timeout`` passed: then the missing carriers are named and the
  replay goes on), so a whole mission runs headless and deterministically at planning speed.
* ``clock``: messages are published on the recorded clock, ``rate`` times faster (``rate: 0`` =
  as fast as possible).

``start_stage`` skips the stages before it (resuming a mission, e.g. after a planner restart).
The commands received for the played stages (the first one per (carrier, stage); repeats and
commands for other stages are counted, not stored) are written to ``output`` (a rosbag2 MCAP
file) when the replay ends. Exit status: 0 when every expected command arrived, 1 when some did
not, 2 for a bad parameter or an unreadable recording (damaged files are replayed only with
``allow_partial: true``).
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from marsupial_deploy_ros.io.bags import load_decision_points, write_deploy_commands
from marsupial_deploy_ros.io.errors import RecordingError
from marsupial_deploy_ros.io.messages import (
    DecisionPointRecord,
    DeployCommandRecord,
    command_from_msg,
    decision_point_topic,
    deploy_command_topic,
    fill_point,
)
from marsupial_deploy_ros.ros_common import (
    NodeParameter,
    declare_parameters,
    params_files_overrides,
    reliable_qos,
    run_node,
    unknown_overrides,
    with_overrides,
)

NODE_NAME = "decision_point_replay"
MODES = ("lockstep", "clock")


ReplayParameter = NodeParameter  # one replay parameter (README table, declare_parameter)


PARAMETERS: tuple[ReplayParameter, ...] = (
    ReplayParameter("bag", "", "recording to play: .mcap file, .db3 file or rosbag2 directory (required)"),
    ReplayParameter("output", "", "MCAP file the received commands are written to (empty = not written)"),
    ReplayParameter("mode", "lockstep", "lockstep (stage j+1 after all commands of j) or clock"),
    ReplayParameter("rate", 1.0, "clock mode: playback speed factor (0 = as fast as possible)"),
    ReplayParameter("start_stage", 0, "first stage to play (resume a mission)"),
    ReplayParameter("allow_partial", False, "replay the readable part of a damaged recording"),
    ReplayParameter(
        "wait_for_subscribers", 10.0, "seconds to wait for the planner's subscriptions (0 = no wait)"
    ),
    ReplayParameter("lockstep_timeout", 30.0, "lockstep: seconds to wait for one stage's commands"),
    ReplayParameter(
        "resend_period",
        0.0,
        "lockstep: also re-send a stage's unanswered points every this many seconds (0 = only when "
        "a new planner subscribes, e.g. after a restart)",
    ),
    ReplayParameter("drain_timeout", 10.0, "seconds to wait for outstanding commands after the last point"),
    ReplayParameter("restamp", True, "stamp published points with the current time (else the recorded one)"),
    ReplayParameter(
        "track_passengers",
        True,
        "set passengers_remaining from the commands received (as a carrier would), else as recorded",
    ),
)


class ReplayError(Exception):
    """Bad replay parameter (one line naming it)."""


@dataclass
class ReplayConfig:
    """Validated replay parameters."""

    bag: str
    output: str = ""
    mode: str = "lockstep"
    rate: float = 1.0
    start_stage: int = 0
    allow_partial: bool = False
    wait_for_subscribers: float = 10.0
    lockstep_timeout: float = 30.0
    resend_period: float = 0.0
    drain_timeout: float = 10.0
    restamp: bool = True
    track_passengers: bool = True


def replay_config(params: Mapping[str, Any]) -> ReplayConfig:
    """Validate replay parameters (missing ones take their defaults); ReplayError names the culprit."""
    known = {p.name: p for p in PARAMETERS}
    for key in params:
        if key not in known:
            raise ReplayError(f"parameter '{key}': unknown parameter (known: {', '.join(known)})")
    v = {name: params.get(name, p.default) for name, p in known.items()}
    for name, p in known.items():
        value = v[name]
        if isinstance(p.default, bool):
            if not isinstance(value, bool):
                raise ReplayError(f"parameter '{name}': expected true or false, got {value!r}")
        elif isinstance(p.default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ReplayError(f"parameter '{name}': expected an integer, got {value!r}")
        elif isinstance(p.default, float):
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise ReplayError(f"parameter '{name}': expected a finite number, got {value!r}")
            v[name] = float(value)
        elif isinstance(p.default, str) and not isinstance(value, str):
            raise ReplayError(f"parameter '{name}': expected a string, got {value!r}")
    if not v["bag"]:
        raise ReplayError("parameter 'bag': required: the recording to play")
    if v["mode"] not in MODES:
        raise ReplayError(f"parameter 'mode': must be one of {', '.join(MODES)}, got {v['mode']!r}")
    if v["rate"] < 0:
        raise ReplayError(f"parameter 'rate': must be >= 0, got {v['rate']}")
    if v["start_stage"] < 0:
        raise ReplayError(f"parameter 'start_stage': must be >= 0, got {v['start_stage']}")
    for name in ("wait_for_subscribers", "resend_period"):
        if v[name] < 0:
            raise ReplayError(f"parameter '{name}': must be >= 0, got {v[name]}")
    for name in ("lockstep_timeout", "drain_timeout"):
        if v[name] <= 0:
            raise ReplayError(f"parameter '{name}': must be > 0, got {v[name]}")
    return ReplayConfig(**v)


@dataclass
class Plan:
    """What to publish: points grouped by stage (lockstep) and in recorded order (clock)."""

    carriers: tuple[str, ...]
    points: list[DecisionPointRecord]
    stages: list[int]
    by_stage: dict[int, list[DecisionPointRecord]] = field(default_factory=dict)
    damage: str | None = None
    initial_passengers: dict[str, int] = field(default_factory=dict)


def load_plan(config: ReplayConfig) -> Plan:
    """Read the recording (RecordingError for damaged / wrong files) and select stages >= start."""
    read = load_decision_points(config.bag, allow_partial=config.allow_partial)
    carriers: list[str] = []
    for r in read.records:
        if r.carrier_id not in carriers:
            carriers.append(r.carrier_id)
    points = [r for r in read.records if r.stage >= config.start_stage]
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


def _make_node_class() -> type:
    from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand
    from rclpy.node import Node

    class ReplayNode(Node):
        """Publishes the plan's points, collects DeployCommands, sets `done` / `exit_code`."""

        def __init__(self, overrides: Mapping[str, Any] | None = None, **node_kwargs: Any) -> None:
            super().__init__(NODE_NAME, **with_overrides(overrides, node_kwargs))
            params = declare_parameters(self, PARAMETERS)
            extra = unknown_overrides(self, params)
            if extra:
                params[extra[0]] = None
            self.config = replay_config(params)
            self.plan = load_plan(self.config)
            if self.plan.damage:
                self.get_logger().warning(f"allow_partial: {self.plan.damage}")
            point_qos = reliable_qos(max(len(self.plan.points), 10), transient_local=False)
            command_qos = reliable_qos(max(100, 2 * len(self.plan.stages)), transient_local=True)
            self._pubs = {
                c: self.create_publisher(DecisionPoint, decision_point_topic(c), point_qos)
                for c in self.plan.carriers
            }
            self._subs = [
                self.create_subscription(
                    DeployCommand, deploy_command_topic(c), self._on_command, command_qos
                )
                for c in self.plan.carriers
            ]
            self._msg_type = DecisionPoint
            self._initial = self.plan.initial_passengers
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
            self._phase_start = time.monotonic()
            self._stage_index = 0
            self._clock_index = 0
            self._clock_origin: float | None = None
            self._timed_out: list[tuple[int, list[str]]] = []
            self.create_timer(0.01, self._step)
            self.get_logger().info(
                f"replaying {len(self.plan.points)} points of {len(self.plan.carriers)} carriers, stages "
                f"{self.plan.stages[0]}..{self.plan.stages[-1]} from {self.config.bag} ({self.config.mode}"
                + (f", rate {self.config.rate:g}" if self.config.mode == "clock" else "")
                + ")"
            )

        # -------------------------------------------------------------- callbacks
        def _on_command(self, msg: Any) -> None:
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
                now = time.monotonic()
                if self._phase == "wait":
                    self._wait(now)
                elif self._phase == "lockstep":
                    self._lockstep(now)
                elif self._phase == "clock":
                    self._play_clock(now)
                elif self._phase == "drain":
                    self._drain(now)
            except Exception as exc:  # never a traceback from a timer; end the replay with a clear line
                self.get_logger().error(f"replay failed: {exc!r}")
                self._finish(1)

        # -------------------------------------------------------------- phases
        def _wait(self, now: float) -> None:
            missing = [c for c, pub in self._pubs.items() if pub.get_subscription_count() == 0]
            waited = now - self._phase_start
            if missing and waited < self.config.wait_for_subscribers:
                return
            if missing and self.config.wait_for_subscribers > 0:
                self.get_logger().warning(
                    f"no subscriber on {', '.join(decision_point_topic(c) for c in missing)} after "
                    f"{self.config.wait_for_subscribers:g}s; playing anyway"
                )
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
            if self._clock_origin is None:
                self._clock_origin = now
            t0 = points[0].stamp_ns
            while self._clock_index < len(points):
                record = points[self._clock_index]
                if self.config.rate > 0:
                    due = self._clock_origin + (record.stamp_ns - t0) * 1e-9 / self.config.rate
                    if due > now:
                        return
                self._publish_point(record)
                self._clock_index += 1
            self._set_phase("drain", now)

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
            msg = self._msg_type()
            if self.config.restamp:
                record = replace(record, stamp_ns=time.time_ns())
            if self.config.track_passengers:
                deployed = sum(
                    1 for (c, _j), r in self.received.items() if c == record.carrier_id and r.deploy
                )
                left = max(0, self._initial[record.carrier_id] - deployed)
                record = replace(record, passengers_remaining=left)
            fill_point(msg, record)
            self._pubs[record.carrier_id].publish(msg)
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

    return ReplayNode


@functools.cache
def replay_node_class() -> type:
    """The ReplayNode class (built lazily so importing this module needs no ROS)."""
    return _make_node_class()


def make_replay_node(overrides: Mapping[str, Any] | None = None, **node_kwargs: Any) -> Any:
    """A ReplayNode (rclpy must be initialised). Raises ReplayError / RecordingError."""
    return replay_node_class()(overrides, **node_kwargs)


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    """Plain --params-file parameters, then the positional bag."""
    overrides = params_files_overrides(args.params_file, NODE_NAME)
    if args.bag:
        overrides["bag"] = args.bag
    return overrides


def _spin(node: Any, rclpy: Any) -> int:
    """Spin until the replay is done; print its summary; its exit code (1 if it never ended)."""
    while rclpy.ok() and not node.done:
        rclpy.spin_once(node, timeout_sec=0.05)
    if node.summary:
        print(node.summary)
    return int(node.exit_code if node.exit_code is not None else 1)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script decision_point_replay."""
    parser = argparse.ArgumentParser(prog=NODE_NAME, description="Replay DecisionPoint recordings.")
    parser.add_argument("--params-file", action="append", default=[], help="ROS 2 params file; may repeat")
    parser.add_argument("bag", nargs="?", help="recording to play (same as -p bag:=...)")
    return run_node(
        NODE_NAME, argv, parser, _overrides, make_replay_node, (ReplayError, RecordingError), _spin, 130
    )


if __name__ == "__main__":
    sys.exit(main())
