"""rosbag2 recordings (MCAP or sqlite3) of DecisionPoint / DeployCommand messages, without ROS.

The message types are registered with `rosbags` from the same .msg text as the ament interface
package `msg_defs/` (a test checks the texts are equal), so recordings made here play on a real
ROS 2 Jazzy install and recordings made there are read here.

Paths: ``*.mcap`` is a single MCAP file (the form shipped under ``data/``), ``*.db3`` a single
sqlite3 file, anything else a rosbag2 directory (``metadata.yaml`` + storage file). Decision
points live on ``/<carrier_id>/decision_point``, commands on ``/<carrier_id>/deploy_command``.

Reading is strict: a truncated or corrupt file, a wrong message type on a decision-point topic or
a recording without decision-point topics raises `RecordingError` with one line naming the path.
``allow_partial=True`` salvages the readable messages of a damaged file instead (never silently:
`load_decision_points` says what was damaged).

No rclpy import here (the nodes convert rclpy messages with `point_from_msg` / `fill_command`,
which only use attribute access and so work on rclpy and rosbags messages alike).
"""

from __future__ import annotations

import math
import shutil
import sqlite3
import struct
import tempfile
import zlib
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "DECISION_POINT_MSG",
    "DECISION_POINT_TYPE",
    "DEPLOY_COMMAND_MSG",
    "DEPLOY_COMMAND_TYPE",
    "DecisionPointRecord",
    "DeployCommandRecord",
    "Mission",
    "PointsRead",
    "RecordingError",
    "carrier_of_topic",
    "command_from_msg",
    "decision_point_topic",
    "deploy_command_topic",
    "fill_command",
    "fill_point",
    "load_decision_points",
    "mission_from_records",
    "point_from_msg",
    "read_decision_points",
    "read_deploy_commands",
    "read_messages",
    "read_mission",
    "typestore",
    "write_decision_points",
    "write_deploy_commands",
    "write_messages",
]

DECISION_POINT_TYPE = "marsupial_deploy_msgs/msg/DecisionPoint"
DEPLOY_COMMAND_TYPE = "marsupial_deploy_msgs/msg/DeployCommand"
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
_MCAP_MAGIC = b"\x89MCAP0\r\n"


class RecordingError(Exception):
    """A recording cannot be read or written; the one-line message names the path or topic."""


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


@dataclass
class PointsRead:
    """Result of `load_decision_points`: the records and, if salvaged, what was damaged."""

    records: list[DecisionPointRecord]
    damage: str | None = None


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
        raise RecordingError(f"{name}: must be an integer, got {value!r}") from None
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


def _fill_common(msg: Any, record: DecisionPointRecord | DeployCommandRecord) -> None:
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


def _blank(msgtype: str) -> Any:
    """A default-valued rosbags message object of msgtype (nested messages filled in)."""
    store = typestore()
    return _from_dict(store, msgtype, {})


def _from_dict(store: Any, msgtype: str, data: Any) -> Any:
    """Build a rosbags message of msgtype from a (possibly partial, nested) dict or an object."""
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


def _point_msg(record: DecisionPointRecord) -> Any:
    return fill_point(_blank(DECISION_POINT_TYPE), record)


def _command_msg(record: DeployCommandRecord) -> Any:
    return fill_command(_blank(DEPLOY_COMMAND_TYPE), record)


# --------------------------------------------------------------------------- writing


def write_messages(
    path: str | Path,
    messages: Iterable[tuple[str, str, Any, int]],
    storage: str = "mcap",
) -> Path:
    """Write (topic, msgtype, msg_dict_or_obj, stamp_ns) tuples to a new recording at path.

    Any type known to the Jazzy typestore (or ours) works, e.g. sensor_msgs/msg/PointCloud2 or
    nav_msgs/msg/Odometry given as nested dicts. An existing path is replaced.
    """
    path = Path(path)
    store = typestore()
    rows: list[tuple[str, str, bytes, int]] = []
    for topic, msgtype, msg, stamp_ns in messages:
        if msgtype not in store.fielddefs:
            raise RecordingError(f"{path}: unknown message type {msgtype!r} on topic {topic!r}")
        obj = _from_dict(store, msgtype, msg)
        try:
            raw = bytes(store.serialize_cdr(obj, msgtype))
        except Exception as exc:  # rosbags raises several types for bad field values
            raise RecordingError(f"{path}: cannot serialize {msgtype} on {topic}: {exc}") from None
        stamp = int(stamp_ns)
        if stamp < 0:
            raise RecordingError(f"{path}: stamp_ns must be >= 0 on {topic}, got {stamp}")
        rows.append((topic, msgtype, raw, stamp))
    rows.sort(key=lambda row: row[3])  # stable: equal stamps keep the given order
    if storage not in ("mcap", "sqlite3"):
        raise RecordingError(f"storage: must be 'mcap' or 'sqlite3', got {storage!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".mcap":
        _write_mcap_file(path, rows)
    elif path.suffix == ".db3":
        _write_bag_dir_file(path, rows, "sqlite3")
    else:
        _write_bag_dir(path, rows, storage)
    return path


def _remove(path: Path) -> None:
    if path.is_dir():
        shutil.rmtree(path)
    elif path.exists():
        path.unlink()


def _write_mcap_file(path: Path, rows: Sequence[tuple[str, str, bytes, int]]) -> None:
    """A single MCAP file (ros2 profile, ros2msg schemas, CDR, CRC-checked uncompressed chunks)."""
    from mcap.writer import CompressionType, Writer

    store = typestore()
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as stream:
        writer = Writer(stream, chunk_size=64 * 1024, compression=CompressionType.NONE)
        writer.start(profile="ros2", library="marsupial_deploy_ros")
        schemas: dict[str, int] = {}
        channels: dict[tuple[str, str], int] = {}
        for topic, msgtype, _raw, _stamp in rows:
            if msgtype not in schemas:
                msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
                schemas[msgtype] = writer.register_schema(msgtype, "ros2msg", msgdef.encode())
            if (topic, msgtype) not in channels:
                channels[(topic, msgtype)] = writer.register_channel(topic, "cdr", schemas[msgtype])
        for sequence, (topic, msgtype, raw, stamp) in enumerate(rows):
            writer.add_message(channels[(topic, msgtype)], stamp, raw, stamp, sequence)
        writer.finish()
    _remove(path)
    tmp.replace(path)


def _write_bag_dir(path: Path, rows: Sequence[tuple[str, str, bytes, int]], storage: str) -> None:
    """A rosbag2 directory (metadata.yaml + one storage file) via rosbags' writer."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = typestore()
    _remove(path)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as writer:
        connections: dict[tuple[str, str], Any] = {}
        for topic, msgtype, _raw, _stamp in rows:
            if (topic, msgtype) not in connections:
                connections[(topic, msgtype)] = writer.add_connection(topic, msgtype, typestore=store)
        for topic, msgtype, raw, stamp in rows:
            writer.write(connections[(topic, msgtype)], stamp, raw)


def _write_bag_dir_file(path: Path, rows: Sequence[tuple[str, str, bytes, int]], storage: str) -> None:
    """A single storage file: write a rosbag2 directory aside and keep only its storage file."""
    with tempfile.TemporaryDirectory(dir=path.parent) as tmpdir:
        bag = Path(tmpdir) / path.stem
        _write_bag_dir(bag, rows, storage)
        (produced,) = [p for p in bag.iterdir() if p.name != "metadata.yaml"]
        _remove(path)
        produced.replace(path)


def write_decision_points(
    path: str | Path, records: Iterable[DecisionPointRecord], storage: str = "mcap"
) -> Path:
    """Write DecisionPoint records, one topic per carrier (log time = stamp_ns)."""
    return _write_records(path, records, decision_point_topic, DECISION_POINT_TYPE, _point_msg, storage)


def write_deploy_commands(
    path: str | Path, records: Iterable[DeployCommandRecord], storage: str = "mcap"
) -> Path:
    """Write DeployCommand records, one topic per carrier (log time = stamp_ns)."""
    return _write_records(path, records, deploy_command_topic, DEPLOY_COMMAND_TYPE, _command_msg, storage)


def _write_records(
    path: str | Path,
    records: Iterable[Any],
    topic: Callable[[str], str],
    msgtype: str,
    to_msg: Callable[[Any], Any],
    storage: str,
) -> Path:
    """Records as (topic of its carrier, msgtype, message, stamp_ns) rows through write_messages."""
    rows = [(topic(r.carrier_id), msgtype, to_msg(r), int(r.stamp_ns)) for r in records]
    return write_messages(path, rows, storage=storage)


# --------------------------------------------------------------------------- reading


def _check_path(path: Path) -> None:
    if not path.exists():
        raise RecordingError(f"{path}: recording does not exist")
    if path.is_dir() and not (path / "metadata.yaml").exists():
        raise RecordingError(f"{path}: directory is not a rosbag2 recording (no metadata.yaml)")
    if path.is_file() and path.suffix not in (".mcap", ".db3"):
        raise RecordingError(f"{path}: unknown recording format (want .mcap, .db3 or a rosbag2 directory)")


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text[:200]


def read_messages(path: str | Path, topics: Sequence[str] | None = None) -> list[tuple[str, str, Any, int]]:
    """Every message of a recording as (topic, msgtype, rosbags message, log_time_ns), strictly.

    Raises RecordingError for a missing, truncated or corrupt recording (any read error).
    """
    from rosbags.highlevel import AnyReader

    path = Path(path)
    _check_path(path)
    out: list[tuple[str, str, Any, int]] = []
    try:
        with AnyReader([path], default_typestore=typestore()) as reader:
            conns = [c for c in reader.connections if topics is None or c.topic in topics]
            for conn, stamp, raw in reader.messages(connections=conns):
                out.append((conn.topic, conn.msgtype, reader.deserialize(raw, conn.msgtype), int(stamp)))
    except RecordingError:
        raise
    except Exception as exc:  # rosbags/sqlite/struct errors of a damaged file: one line, no traceback
        raise RecordingError(f"{path}: damaged or unreadable recording ({_one_line(exc)})") from None
    return out


def _topic_types(path: Path) -> dict[str, set[str]]:
    """topic -> message types, from the recording's connection list (strict)."""
    from rosbags.highlevel import AnyReader

    try:
        with AnyReader([path], default_typestore=typestore()) as reader:
            found: dict[str, set[str]] = {}
            for conn in reader.connections:
                found.setdefault(conn.topic, set()).add(conn.msgtype)
            return found
    except Exception as exc:
        raise RecordingError(f"{path}: damaged or unreadable recording ({_one_line(exc)})") from None


def _typed_topics(path: Path, topic_types: dict[str, set[str]], suffix: str, msgtype: str) -> list[str]:
    """The `/<carrier_id><suffix>` topics, sorted; RecordingError if one holds another type."""
    topics = sorted(t for t in topic_types if carrier_of_topic(t, suffix) is not None)
    for topic in topics:
        wrong = topic_types[topic] - {msgtype}
        if wrong:
            raise RecordingError(f"{path}: topic {topic} has type {sorted(wrong)[0]}, expected {msgtype}")
    return topics


def _check_point_topics(path: Path, topic_types: dict[str, set[str]]) -> list[str]:
    topics = _typed_topics(path, topic_types, DECISION_POINT_SUFFIX, DECISION_POINT_TYPE)
    if not topics:
        raise RecordingError(f"{path}: no decision-point topics (/<carrier_id>{DECISION_POINT_SUFFIX})")
    return topics


def load_decision_points(path: str | Path, *, allow_partial: bool = False) -> PointsRead:
    """DecisionPoint records of a recording in log-time order, plus a note if salvaged.

    Strict unless allow_partial: then a damaged MCAP/sqlite3 file yields its readable messages
    and `damage` says what was lost. Wrong types / no decision-point topics always raise.
    """
    path = Path(path)
    _check_path(path)
    try:
        topics = _check_point_topics(path, _topic_types(path))
        rows = read_messages(path, topics)
        damage = None
    except RecordingError as exc:
        if not allow_partial or "damaged or unreadable" not in str(exc):
            if "damaged or unreadable" in str(exc):
                raise RecordingError(f"{exc}; pass allow_partial to replay its readable part") from None
            raise
        rows, damage = _salvage(path)
        topic_types: dict[str, set[str]] = {}
        for topic, msgtype, _msg, _stamp in rows:
            topic_types.setdefault(topic, set()).add(msgtype)
        try:
            topics = _check_point_topics(path, topic_types)
        except RecordingError as inner:
            raise RecordingError(f"{inner} (in the readable part; {damage})") from None
        rows = [row for row in rows if row[0] in topics]
    records = []
    for topic, _msgtype, msg, _stamp in rows:
        record = point_from_msg(msg)
        if record.carrier_id != carrier_of_topic(topic):
            raise RecordingError(f"{path}: topic {topic} carries a point of carrier {record.carrier_id!r}")
        records.append(record)
    return PointsRead(records, damage)


def read_decision_points(path: str | Path, *, allow_partial: bool = False) -> list[DecisionPointRecord]:
    """DecisionPoint records of a recording in log-time order (see `load_decision_points`)."""
    return load_decision_points(path, allow_partial=allow_partial).records


def read_deploy_commands(path: str | Path) -> list[DeployCommandRecord]:
    """DeployCommand records of a recording in log-time order (strict)."""
    path = Path(path)
    _check_path(path)
    topics = _typed_topics(path, _topic_types(path), DEPLOY_COMMAND_SUFFIX, DEPLOY_COMMAND_TYPE)
    return [command_from_msg(msg) for _t, _m, msg, _s in read_messages(path, topics)]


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


def read_mission(path: str | Path, *, allow_partial: bool = False) -> Mission:
    """The recording's decision points as a Mission (values NaN where invalid)."""
    return mission_from_records(read_decision_points(path, allow_partial=allow_partial))


# --------------------------------------------------------------------------- salvage


def _salvage(path: Path) -> tuple[list[tuple[str, str, Any, int]], str]:
    """Readable messages of a damaged recording and a one-line description of the damage."""
    files = [path] if path.is_file() else sorted(p for p in path.iterdir() if p.suffix in (".mcap", ".db3"))
    if not files:
        raise RecordingError(f"{path}: no storage file to salvage")
    rows: list[tuple[str, str, Any, int]] = []
    notes: list[str] = []
    for file in files:
        if file.suffix == ".mcap":
            got, note = _salvage_mcap(file)
        else:
            got, note = _salvage_sqlite(file)
        rows.extend(got)
        if note:
            notes.append(note)
    rows.sort(key=lambda row: row[3])
    return rows, f"{path}: damaged recording, kept {len(rows)} readable message(s): " + "; ".join(notes)


def _deserialize(store: Any, msgtype: str, raw: bytes) -> Any | None:
    if msgtype not in store.fielddefs:
        return None
    try:
        return store.deserialize_cdr(raw, msgtype)
    except Exception:
        return None


def _salvage_mcap(file: Path) -> tuple[list[tuple[str, str, Any, int]], str]:
    """Scan an MCAP file record by record; keep every complete, decodable message."""
    data = file.read_bytes()
    if not data.startswith(_MCAP_MAGIC):
        raise RecordingError(f"{file}: not an MCAP file (bad magic)")
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, int]] = {}
    found: list[tuple[int, int, bytes]] = []  # channel, log_time, data
    problems: list[str] = []

    def string(buf: bytes, pos: int) -> tuple[str, int]:
        (size,) = struct.unpack_from("<I", buf, pos)
        return buf[pos + 4 : pos + 4 + size].decode("utf-8", "replace"), pos + 4 + size

    def records(buf: bytes, pos: int, end: int, in_chunk: bool) -> None:
        while pos < end:
            if pos + 9 > end:
                problems.append("truncated record header")
                return
            op = buf[pos]
            (length,) = struct.unpack_from("<Q", buf, pos + 1)
            body, body_end = pos + 9, pos + 9 + length
            truncated = body_end > end
            try:
                if op == 0x03 and not truncated:  # schema
                    (sid,) = struct.unpack_from("<H", buf, body)
                    schemas[sid], _ = string(buf, body + 2)
                elif op == 0x04 and not truncated:  # channel
                    cid, sid = struct.unpack_from("<HH", buf, body)
                    topic, _ = string(buf, body + 4)
                    channels[cid] = (topic, sid)
                elif op == 0x05 and not truncated:  # message
                    cid, _seq, log_time = struct.unpack_from("<HIQ", buf, body)
                    found.append((cid, log_time, bytes(buf[body + 22 : body_end])))
                elif op == 0x06 and not in_chunk:  # chunk
                    chunk(buf, body, min(body_end, end), truncated)
                elif op == 0x0F or truncated:  # data end, or damage
                    if truncated:
                        problems.append(f"truncated at byte {pos}")
                    return
            except (struct.error, IndexError, UnicodeError):
                problems.append(f"unreadable record at byte {pos}")
                return
            pos = body_end

    def chunk(buf: bytes, body: int, end: int, truncated: bool) -> None:
        _start, _end, _size, crc = struct.unpack_from("<QQQI", buf, body)
        compression, pos = string(buf, body + 28)
        (length,) = struct.unpack_from("<Q", buf, pos)
        payload = buf[pos + 8 : min(pos + 8 + length, end)]
        if compression:
            if truncated:
                problems.append("truncated compressed chunk skipped")
                return
            try:
                from rosbags.rosbag2.storage_mcap import DECOMPRESSORS

                payload = DECOMPRESSORS[compression](payload, _size)
            except Exception:
                problems.append(f"undecodable {compression} chunk skipped")
                return
        elif not truncated and crc and zlib.crc32(payload) != crc:
            problems.append("chunk with bad checksum skipped")
            return
        records(payload, 0, len(payload), True)

    records(data, len(_MCAP_MAGIC), len(data), False)
    store = typestore()
    rows: list[tuple[str, str, Any, int]] = []
    dropped = 0
    for cid, log_time, raw in found:
        if cid not in channels:
            dropped += 1
            continue
        topic, sid = channels[cid]
        msgtype = schemas.get(sid, "")
        msg = _deserialize(store, msgtype, raw)
        if msg is None:
            dropped += 1
            continue
        rows.append((topic, msgtype, msg, log_time))
    if dropped:
        problems.append(f"{dropped} undecodable message(s) dropped")
    return rows, f"{file.name}: " + (", ".join(problems) or "index damaged")


def _salvage_sqlite(file: Path) -> tuple[list[tuple[str, str, Any, int]], str]:
    """Read rows of a damaged rosbag2 sqlite3 file until the first unreadable one."""
    store = typestore()
    rows: list[tuple[str, str, Any, int]] = []
    problem = ""
    try:
        con = sqlite3.connect(f"file:{file}?mode=ro", uri=True)
    except sqlite3.Error as exc:
        raise RecordingError(f"{file}: cannot open sqlite3 file ({_one_line(exc)})") from None
    try:
        topics = {tid: (name, typ) for tid, name, typ in con.execute("SELECT id, name, type FROM topics")}
        cursor = con.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id")
        while True:
            try:
                row = cursor.fetchone()
            except sqlite3.Error as exc:
                problem = f"stopped at an unreadable row ({_one_line(exc)})"
                break
            if row is None:
                break
            tid, stamp, raw = row
            if tid not in topics:
                continue
            topic, msgtype = topics[tid]
            msg = _deserialize(store, msgtype, bytes(raw))
            if msg is not None:
                rows.append((topic, msgtype, msg, int(stamp)))
    except sqlite3.Error as exc:
        problem = problem or f"unreadable ({_one_line(exc)})"
    finally:
        con.close()
    if not rows and problem.startswith("unreadable"):
        raise RecordingError(f"{file}: damaged sqlite3 file, nothing readable ({problem})")
    return rows, f"{file.name}: " + (problem or "index damaged")
