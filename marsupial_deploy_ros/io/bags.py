"""rosbag2 recordings (MCAP or sqlite3) of DecisionPoint / DeployCommand messages, without ROS.

Paths: ``*.mcap`` is a single MCAP file (the form shipped under ``data/``), ``*.db3`` a single
sqlite3 file, anything else a rosbag2 directory (``metadata.yaml`` + storage file).

Reading is strict: a truncated or corrupt file, a wrong message type on a decision-point topic or
a recording without decision-point topics raises `RecordingError` with one line naming the path.
``allow_partial=True`` salvages the readable messages of a damaged file instead (never silently:
`load_decision_points` says what was damaged; see `io.salvage`).
"""

from __future__ import annotations

import os
import re
import shutil
import stat
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from marsupial_deploy_ros.io.errors import RecordingError, one_line
from marsupial_deploy_ros.io.messages import (
    DECISION_POINT_SUFFIX,
    DECISION_POINT_TYPE,
    DEPLOY_COMMAND_SUFFIX,
    DEPLOY_COMMAND_TYPE,
    DecisionPointRecord,
    DeployCommandRecord,
    Mission,
    carrier_of_topic,
    command_from_msg,
    command_message,
    decision_point_topic,
    deploy_command_topic,
    message_from_dict,
    mission_from_records,
    point_from_msg,
    point_message,
    typestore,
)
from marsupial_deploy_ros.io.metadata import (
    BAG_VERSION,
    METADATA_RECORD,
    bag_information,
    channel_metadata,
    offered_qos,
    rosbags_qos,
    serialized_metadata,
)
from marsupial_deploy_ros.io.salvage import check_mcap_checksums, salvage
from marsupial_deploy_ros.planning.errors import brief

__all__ = [
    "PointsRead",
    "load_decision_points",
    "read_decision_points",
    "read_deploy_commands",
    "read_messages",
    "read_mission",
    "write_decision_points",
    "write_deploy_commands",
    "write_messages",
]


@dataclass
class PointsRead:
    """Result of `load_decision_points`: the records and, if salvaged, what was damaged."""

    records: list[DecisionPointRecord]
    damage: str | None = None


# --------------------------------------------------------------------------- writing


def write_messages(
    path: str | Path,
    messages: Iterable[tuple[str, str, Any, int]],
    storage: str = "mcap",
) -> Path:
    """Write (topic, msgtype, msg_dict_or_obj, stamp_ns) tuples to a new recording at path.

    Any type known to the Jazzy typestore (or ours) works, e.g. sensor_msgs/msg/PointCloud2 or
    nav_msgs/msg/Odometry given as nested dicts. An existing path is replaced when it is what a
    writer leaves (`check_replaceable`); anything else is refused before any work.
    """
    path = Path(path)
    check_replaceable(path)
    store = typestore()
    rows: list[tuple[str, str, bytes, int]] = []
    for topic, msgtype, msg, stamp_ns in messages:
        if msgtype not in store.fielddefs:
            raise RecordingError(f"{path}: unknown message type {brief(msgtype)} on topic {brief(topic)}")
        obj = message_from_dict(msgtype, msg)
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
        raise RecordingError(f"storage: must be 'mcap' or 'sqlite3', got {brief(storage)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix == ".mcap":
        _write_mcap_file(path, rows)
    elif path.suffix == ".db3":
        _write_bag_dir_file(path, rows, "sqlite3")
    else:
        _write_bag_dir(path, rows, storage)
    return path


# What a rosbag2 directory holds: its metadata and storage files (sqlite3's journal files too).
_BAG_DIR_FILE = re.compile(r"^metadata\.yaml$|\.(mcap|db3|db3-shm|db3-wal)$")
_NOT_REPLACED = (
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISSOCK, "a socket"),
)


def check_replaceable(path: Path) -> None:
    """Nothing at `path`, or what a writer may replace: a file, a link (the link itself is
    replaced, never its target) or a rosbag2 directory (only metadata.yaml and storage files; or
    empty). Anything else, a device such as /dev/null, a FIFO or a directory holding other files,
    is a one-line RecordingError: it is never deleted."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    except OSError as exc:
        raise RecordingError(f"{path}: cannot write a recording here ({exc.strerror})") from None
    if stat.S_ISREG(st.st_mode) or stat.S_ISLNK(st.st_mode):
        return
    if stat.S_ISDIR(st.st_mode):
        try:
            names = os.listdir(path)
        except OSError as exc:
            raise RecordingError(f"{path}: cannot write a recording here ({exc.strerror})") from None
        if not names or ("metadata.yaml" in names and all(_BAG_DIR_FILE.search(n) for n in names)):
            return
        raise RecordingError(
            f"{path}: is a directory holding other files than a rosbag2 recording; not replaced"
        ) from None
    kind = next((name for test, name in _NOT_REPLACED if test(st.st_mode)), "not a regular file")
    raise RecordingError(f"{path}: is {kind}, not a recording; not replaced") from None


def _remove(path: Path) -> None:
    check_replaceable(path)
    if path.is_symlink():
        path.unlink()
    elif path.is_dir():
        shutil.rmtree(path)
    elif path.exists():
        path.unlink()


def _write_mcap_file(path: Path, rows: Sequence[tuple[str, str, bytes, int]]) -> None:
    """A single MCAP file as rosbag2 writes one: ros2 profile, ros2msg schemas, CDR, channel
    metadata (offered QoS, type hash), the rosbag2 metadata record; CRC-checked uncompressed chunks."""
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
                channels[(topic, msgtype)] = writer.register_channel(
                    topic, "cdr", schemas[msgtype], metadata=channel_metadata(topic, msgtype)
                )
        for sequence, (topic, msgtype, raw, stamp) in enumerate(rows):
            writer.add_message(channels[(topic, msgtype)], stamp, raw, stamp, sequence)
        writer.add_metadata(METADATA_RECORD, serialized_metadata(bag_information(path.name, rows)))
        writer.finish()
    _remove(path)
    tmp.replace(path)


def _write_bag_dir(path: Path, rows: Sequence[tuple[str, str, bytes, int]], storage: str) -> None:
    """A rosbag2 directory (metadata.yaml + one storage file) via rosbags' writer, with offered QoS."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = typestore()
    _remove(path)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=BAG_VERSION, storage_plugin=plugin) as writer:
        # rosbag2 reads custom_data as a mapping; rosbags writes null when it is empty
        writer.set_custom_data("recorded_by", "marsupial_deploy_ros")
        connections: dict[tuple[str, str], Any] = {}
        for topic, msgtype, _raw, _stamp in rows:
            if (topic, msgtype) not in connections:
                connections[(topic, msgtype)] = writer.add_connection(
                    topic, msgtype, typestore=store, offered_qos_profiles=[rosbags_qos(offered_qos(topic))]
                )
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
    return _write_records(path, records, decision_point_topic, DECISION_POINT_TYPE, point_message, storage)


def write_deploy_commands(
    path: str | Path, records: Iterable[DeployCommandRecord], storage: str = "mcap"
) -> Path:
    """Write DeployCommand records, one topic per carrier (log time = stamp_ns)."""
    return _write_records(path, records, deploy_command_topic, DEPLOY_COMMAND_TYPE, command_message, storage)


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


def read_messages(path: str | Path, topics: Sequence[str] | None = None) -> list[tuple[str, str, Any, int]]:
    """Every message of a recording as (topic, msgtype, rosbags message, log_time_ns), strictly.

    Raises RecordingError for a missing, truncated or corrupt recording (any read error, or an
    MCAP chunk whose checksum does not match its content).
    """
    from rosbags.highlevel import AnyReader

    path = Path(path)
    _check_path(path)
    out: list[tuple[str, str, Any, int]] = []
    try:
        for file in [path] if path.is_file() else sorted(path.glob("*.mcap")):
            if file.suffix == ".mcap":
                check_mcap_checksums(file)
        with AnyReader([path], default_typestore=typestore()) as reader:
            conns = [c for c in reader.connections if topics is None or c.topic in topics]
            for conn, stamp, raw in reader.messages(connections=conns):
                out.append((conn.topic, conn.msgtype, reader.deserialize(raw, conn.msgtype), int(stamp)))
    except RecordingError:
        raise
    except Exception as exc:  # rosbags/sqlite/struct errors of a damaged file: one line, no traceback
        raise RecordingError(f"{path}: damaged or unreadable recording ({one_line(exc)})") from None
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
        raise RecordingError(f"{path}: damaged or unreadable recording ({one_line(exc)})") from None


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
        rows, damage = salvage(path)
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
            raise RecordingError(
                f"{path}: topic {topic} carries a point of carrier {brief(record.carrier_id)}"
            )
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


def read_mission(path: str | Path, *, allow_partial: bool = False) -> Mission:
    """The recording's decision points as a Mission (values NaN where invalid)."""
    return mission_from_records(read_decision_points(path, allow_partial=allow_partial))
