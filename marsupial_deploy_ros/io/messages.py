"""DecisionPoint, DeployCommand, FleetState: message types, records, topics, QoS, conversion; no ROS.

The message types are registered with `rosbags` from the same .msg text as the ament interface
package `msg_defs/` (a test checks the texts are equal), so recordings made here play on a real
ROS 2 Jazzy install and recordings made there are read here. In a recording, decision points
live on ``/<carrier_id>/decision_point`` and commands on ``/<carrier_id>/deploy_command``.

No rclpy import here: `point_from_msg` / `fill_command` and friends only use attribute access,
so they work on rclpy and rosbags messages alike.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum
from functools import lru_cache
from typing import Any

import numpy as np

from marsupial_deploy_ros.io.errors import RecordingError
from marsupial_deploy_ros.planning.errors import brief

DECISION_POINT_TYPE = "marsupial_deploy_msgs/msg/DecisionPoint"
DEPLOY_COMMAND_TYPE = "marsupial_deploy_msgs/msg/DeployCommand"
FLEET_STATE_TYPE = "marsupial_deploy_msgs/msg/FleetState"
DECISION_POINT_SUFFIX = "/decision_point"
DEPLOY_COMMAND_SUFFIX = "/deploy_command"
FRAME_ID = "map"

DECISION_POINT_MSG = """\
# One carrier's decision point at one stage: the value of deploying a passenger here.
# Published by a carrier (or the replay/simulator node) on /<carrier_id>/decision_point.
# Fields may only be appended: recordings made elsewhere rely on this order.

std_msgs/Header header
# Carrier that reached the point (non-empty, one of the planner's carrier_ids).
string carrier_id
# 0-based stage index j < num_stages.
uint32 stage
# False when the carrier has no admissible deployment point at this stage.
bool valid
# Observed value of deploying here (e.g. frontier count); finite and >= 0 when valid.
float64 value
# Where the point is (used for overlaps via conflict_radius and for RViz markers).
geometry_msgs/Point position
# Passengers the carrier still carries before this stage's decision.
uint32 passengers_remaining
# True: the carrier's mission ends with this point (no later point will come; with valid=false,
# the mission has ended before this stage). Points recorded without the field read as false.
bool last
"""

DEPLOY_COMMAND_MSG = """\
# The planner's decision for one carrier at one stage, published on /<carrier_id>/deploy_command.
# Idempotent per (carrier_id, stage): a repeated command for the same pair is identical.
# Fields may only be appended: recordings made elsewhere rely on this order.

std_msgs/Header header
string carrier_id
uint32 stage
# True: deploy one passenger at this stage's decision point; False: continue.
bool deploy
# The decision point's value as the planner saw it (NaN when the stage was treated as invalid).
float64 value
# The value the planner required to deploy (SSAP threshold), NaN when not applicable.
float64 threshold
# The planner's expected reward of the mission from this state, NaN when unknown.
float64 expected_reward
# Name of the planning algorithm that decided (e.g. mcts_ssap).
string algorithm
"""

_UINT32_MAX = 2**32 - 1
_STAMP_LIMIT = 2**31 * 1_000_000_000  # builtin_interfaces/Time.sec is int32


@dataclass
class DecisionPointRecord:
    """One DecisionPoint message, flattened (stamp = header.stamp in ns = bag log time)."""

    stamp_ns: int
    carrier_id: str
    stage: int
    valid: bool
    value: float
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    passengers_remaining: int = 0
    last: bool = False


@dataclass
class DeployCommandRecord:
    """One DeployCommand message, flattened."""

    stamp_ns: int
    carrier_id: str
    stage: int
    deploy: bool
    value: float = math.nan
    threshold: float = math.nan
    expected_reward: float = math.nan
    algorithm: str = ""


@dataclass(frozen=True)
class FleetStateRecord:
    """One FleetState message, flattened: what carrier ``carrier_id`` did at ``stage`` and intends."""

    stamp_ns: int
    carrier_id: str
    mission: int
    stage: int
    deploy: bool
    local: bool  # decided without a central command: an announcement the central planner takes as fact
    passengers_remaining: int
    deployed_stages: tuple[int, ...] = ()
    intent: tuple[float, ...] = ()  # per stage, probability of deploying there (0 at stages <= stage)
    value: float = math.nan  # the value seen at stage (NaN when invalid)


@dataclass
class Mission:
    """The decision points of a recording as carrier-major arrays (see docs/architecture.md)."""

    carriers: tuple[str, ...]
    values: np.ndarray  # (C, N) float64, NaN where invalid or missing
    valid: np.ndarray  # (C, N) bool
    positions: np.ndarray  # (C, N, 3) float64, NaN where missing
    stamps_ns: np.ndarray  # (C, N) int64, -1 where missing
    passengers_remaining: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    # (C,) passengers_remaining at each carrier's first recorded point


# --------------------------------------------------------------------------- topics and types


def decision_point_topic(carrier_id: str) -> str:
    """The topic a carrier's decision points are published on."""
    return f"/{carrier_id}{DECISION_POINT_SUFFIX}"


def deploy_command_topic(carrier_id: str) -> str:
    """The topic a carrier's deploy commands are published on."""
    return f"/{carrier_id}{DEPLOY_COMMAND_SUFFIX}"


def carrier_of_topic(topic: str, suffix: str = DECISION_POINT_SUFFIX) -> str | None:
    """`/<carrier_id><suffix>` -> carrier_id (None for other topics)."""
    if not topic.startswith("/") or not topic.endswith(suffix):
        return None
    carrier = topic[1 : len(topic) - len(suffix)]
    return carrier or None


class Durability(Enum):
    """DDS durability a topic's publishers offer (values are rosbag2's QoS names)."""

    VOLATILE = "volatile"
    TRANSIENT_LOCAL = "transient_local"


def topic_durability(topic: str) -> Durability:
    """What the nodes offer on `topic`: commands are transient-local (a late subscriber gets them all),
    decision points and every other topic volatile. Both are reliable."""
    return Durability.TRANSIENT_LOCAL if topic.endswith(DEPLOY_COMMAND_SUFFIX) else Durability.VOLATILE


@lru_cache(maxsize=1)
def typestore() -> Any:
    """A rosbags Typestore with the Jazzy standard types plus our two message types."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    types.update(get_types_from_msg(DECISION_POINT_MSG, DECISION_POINT_TYPE))
    types.update(get_types_from_msg(DEPLOY_COMMAND_MSG, DEPLOY_COMMAND_TYPE))
    store.register(types)
    return store


# --------------------------------------------------------------------------- message conversion


def _stamp_parts(stamp_ns: int) -> tuple[int, int]:
    stamp_ns = int(stamp_ns)
    if not 0 <= stamp_ns < _STAMP_LIMIT:
        raise RecordingError(f"stamp_ns: must be in 0..{_STAMP_LIMIT - 1} (int32 seconds), got {stamp_ns}")
    return stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000


def _uint32(value: Any, name: str) -> int:
    try:
        number = int(value)
    except (TypeError, ValueError):
        raise RecordingError(f"{name}: must be an integer, got {brief(value)}") from None
    if not 0 <= number <= _UINT32_MAX:
        raise RecordingError(f"{name}: must be in 0..{_UINT32_MAX}, got {number}")
    return number


def _stamp_ns_of(msg: Any) -> int:
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def point_from_msg(msg: Any) -> DecisionPointRecord:
    """A DecisionPoint message (rclpy or rosbags) -> DecisionPointRecord."""
    pos = msg.position
    return DecisionPointRecord(
        stamp_ns=_stamp_ns_of(msg),
        carrier_id=str(msg.carrier_id),
        stage=int(msg.stage),
        valid=bool(msg.valid),
        value=float(msg.value),
        position=(float(pos.x), float(pos.y), float(pos.z)),
        passengers_remaining=int(msg.passengers_remaining),
        last=bool(getattr(msg, "last", False)),
    )


def command_from_msg(msg: Any) -> DeployCommandRecord:
    """A DeployCommand message (rclpy or rosbags) -> DeployCommandRecord."""
    return DeployCommandRecord(
        stamp_ns=_stamp_ns_of(msg),
        carrier_id=str(msg.carrier_id),
        stage=int(msg.stage),
        deploy=bool(msg.deploy),
        value=float(msg.value),
        threshold=float(msg.threshold),
        expected_reward=float(msg.expected_reward),
        algorithm=str(msg.algorithm),
    )


def fleet_state_from_msg(msg: Any) -> FleetStateRecord:
    """A FleetState message (rclpy or rosbags) -> FleetStateRecord."""
    return FleetStateRecord(
        stamp_ns=_stamp_ns_of(msg),
        carrier_id=str(msg.carrier_id),
        mission=int(msg.mission),
        stage=int(msg.stage),
        deploy=bool(msg.deploy),
        local=bool(msg.local),
        passengers_remaining=int(msg.passengers_remaining),
        deployed_stages=tuple(int(s) for s in msg.deployed_stages),
        intent=tuple(float(q) for q in msg.intent),
        value=float(getattr(msg, "value", math.nan)),
    )


def _fill_common(msg: Any, record: DecisionPointRecord | DeployCommandRecord | FleetStateRecord) -> None:
    """The fields both messages share: header (stamp, frame), carrier_id, stage."""
    msg.header.stamp.sec, msg.header.stamp.nanosec = _stamp_parts(record.stamp_ns)
    msg.header.frame_id = FRAME_ID
    msg.carrier_id = str(record.carrier_id)
    msg.stage = _uint32(record.stage, "stage")


def fill_point(msg: Any, record: DecisionPointRecord) -> Any:
    """Write a record into an existing DecisionPoint message (rclpy or rosbags); returns msg."""
    _fill_common(msg, record)
    msg.valid = bool(record.valid)
    msg.value = float(record.value)
    x, y, z = (float(v) for v in record.position)
    msg.position.x, msg.position.y, msg.position.z = x, y, z
    msg.passengers_remaining = _uint32(record.passengers_remaining, "passengers_remaining")
    if hasattr(msg, "last"):
        msg.last = bool(record.last)
    return msg


def fill_command(msg: Any, record: DeployCommandRecord) -> Any:
    """Write a record into an existing DeployCommand message (rclpy or rosbags); returns msg."""
    _fill_common(msg, record)
    msg.deploy = bool(record.deploy)
    msg.value = float(record.value)
    msg.threshold = float(record.threshold)
    msg.expected_reward = float(record.expected_reward)
    msg.algorithm = str(record.algorithm)
    return msg


def fill_fleet_state(msg: Any, record: FleetStateRecord) -> Any:
    """Write a record into an existing FleetState message (rclpy or rosbags); returns msg."""
    _fill_common(msg, record)
    msg.mission = _uint32(record.mission, "mission")
    msg.deploy = bool(record.deploy)
    msg.local = bool(record.local)
    msg.passengers_remaining = _uint32(record.passengers_remaining, "passengers_remaining")
    msg.deployed_stages = [_uint32(s, "deployed_stages") for s in record.deployed_stages]
    msg.intent = [float(q) for q in record.intent]
    msg.value = float(record.value)
    return msg


def message_from_dict(msgtype: str, data: Any) -> Any:
    """A rosbags message of msgtype from a (possibly partial, nested) dict; other objects pass through.

    Missing fields take their default (0, "", False, empty sequence; nested messages filled in).
    Any type of the Jazzy typestore or ours works, e.g. nav_msgs/msg/Odometry.
    """
    return _from_dict(typestore(), msgtype, data)


def _from_dict(store: Any, msgtype: str, data: Any) -> Any:
    from rosbags.interfaces import Nodetype

    if not isinstance(data, dict):
        return data
    msgdef = store.get_msgdef(msgtype)
    known = {name for name, _ in msgdef.fields}
    unknown = set(data) - known
    if unknown:
        raise RecordingError(f"{msgtype}: unknown field(s) {sorted(unknown)}")
    kwargs: dict[str, Any] = {}
    for name, (nodetype, desc) in msgdef.fields:
        given = data.get(name)
        if nodetype == Nodetype.NAME:
            kwargs[name] = _from_dict(store, desc, given if given is not None else {})
            continue
        if nodetype == Nodetype.BASE:
            base = desc[0]
            if given is None:
                given = "" if base == "string" else (False if base == "bool" else 0)
                if base in ("float32", "float64"):
                    given = 0.0
            kwargs[name] = given
            continue
        # arrays / sequences
        subtype, length = desc if nodetype == Nodetype.ARRAY else (desc[0], 0)
        sub_nodetype, sub_desc = subtype
        if sub_nodetype == Nodetype.NAME:
            items = list(given or [])
            if nodetype == Nodetype.ARRAY and not items:
                items = [{}] * length
            kwargs[name] = [_from_dict(store, sub_desc, item) for item in items]
        else:
            base = sub_desc[0]
            if base == "string":
                kwargs[name] = list(given or ([""] * length))
            else:
                dtype = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8}.get(base, base)
                arr = np.asarray(given if given is not None else np.zeros(length), dtype=dtype)
                kwargs[name] = arr
    return msgdef.cls(**kwargs)


def point_message(record: DecisionPointRecord) -> Any:
    """The rosbags DecisionPoint message of a record."""
    return fill_point(message_from_dict(DECISION_POINT_TYPE, {}), record)


def command_message(record: DeployCommandRecord) -> Any:
    """The rosbags DeployCommand message of a record."""
    return fill_command(message_from_dict(DEPLOY_COMMAND_TYPE, {}), record)


# --------------------------------------------------------------------------- records -> arrays


def mission_from_records(records: Sequence[DecisionPointRecord], stages: int | None = None) -> Mission:
    """Carrier-major arrays from decision points (carriers in order of first appearance).

    A (carrier, stage) pair seen twice keeps its first point. Missing points are invalid.
    """
    carriers: list[str] = []
    for r in records:
        if r.carrier_id not in carriers:
            carriers.append(r.carrier_id)
    n = stages if stages is not None else (max((r.stage for r in records), default=-1) + 1)
    c = len(carriers)
    values = np.full((c, n), np.nan)
    valid = np.zeros((c, n), dtype=bool)
    positions = np.full((c, n, 3), np.nan)
    stamps = np.full((c, n), -1, dtype=np.int64)
    passengers = np.zeros(c, dtype=np.int64)
    seen: set[tuple[int, int]] = set()
    for r in records:
        ci = carriers.index(r.carrier_id)
        if not any(k[0] == ci for k in seen):
            passengers[ci] = r.passengers_remaining
        if r.stage >= n or (ci, r.stage) in seen:
            continue
        seen.add((ci, r.stage))
        ok = bool(r.valid) and math.isfinite(r.value)
        valid[ci, r.stage] = ok
        values[ci, r.stage] = r.value if ok else np.nan
        positions[ci, r.stage] = r.position
        stamps[ci, r.stage] = r.stamp_ns
    return Mission(tuple(carriers), values, valid, positions, stamps, passengers)
