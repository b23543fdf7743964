"""rosbag2 metadata as rosbag2 (Jazzy, bag version 9) writes it: offered QoS profiles, type hashes, bag info.

``ros2 bag play`` offers each topic with the QoS recorded in the file (reliability, durability,
deadline, liveliness of the recorded publishers; its own default history). A file without it is
played reliable + volatile, which a transient-local subscription (the nodes' commands) never
matches. So every MCAP channel carries ``offered_qos_profiles`` (a YAML string) and
``topic_type_hash`` (RIHS01), and the file carries the ``rosbag2`` metadata record whose
``serialized_metadata`` is the bag information (``metadata.yaml``'s content) that tells a reader
the bag version, hence how to parse the profiles.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from marsupial_deploy_ros.io.errors import RecordingError, one_line
from marsupial_deploy_ros.io.files import FileError, brief, load_yaml
from marsupial_deploy_ros.io.messages import topic_durability, typestore

if TYPE_CHECKING:
    from rosbags.interfaces import Qos

__all__ = [
    "BAG_VERSION",
    "METADATA_RECORD",
    "ROS_DISTRO",
    "RecordedMetadata",
    "TopicMetadata",
    "bag_information",
    "channel_metadata",
    "offered_qos",
    "parse_qos",
    "qos_string",
    "read_recorded_metadata",
    "rosbags_qos",
    "serialized_metadata",
    "type_hash",
]

BAG_VERSION = 9
ROS_DISTRO = "jazzy"
METADATA_RECORD = "rosbag2"
# RMW_DURATION_INFINITE, as rmw reports the deadline / lifespan / lease of a default publisher
_INFINITE = {"sec": 9223372036, "nsec": 854775807}
# rmw's enum values, for the integer form of bag versions <= 8
_POLICY_NAMES = {
    "history": ("system_default", "keep_last", "keep_all", "unknown"),
    "reliability": ("system_default", "reliable", "best_effort", "unknown", "best_available"),
    "durability": ("system_default", "transient_local", "volatile", "unknown", "best_available"),
    "liveliness": (
        "system_default",
        "automatic",
        "manual_by_node",
        "manual_by_topic",
        "unknown",
        "best_available",
    ),
}

QosProfile = dict[str, Any]  # one profile in rosbag2's version-9 YAML form


@dataclass(frozen=True)
class TopicMetadata:
    """One topic of a recording: its type, recorded publisher QoS (version-9 form) and type hash."""

    msgtype: str
    offered_qos_profiles: tuple[QosProfile, ...]
    type_hash: str


@dataclass(frozen=True)
class RecordedMetadata:
    """What a player learns from a single MCAP file before playing it."""

    version: int  # bag version from the rosbag2 record (2 when the record is missing)
    ros_distro: str
    topics: dict[str, TopicMetadata] = field(default_factory=dict)


def offered_qos(topic: str) -> QosProfile:
    """The profile rosbag2 records for the nodes' publishers on `topic`.

    Reliable, with the topic's durability (`messages.topic_durability`); history and depth are not
    announced over DDS discovery, so rosbag2 records them as ``unknown`` / 0 and its player uses
    its default history.
    """
    return {
        "history": "unknown",
        "depth": 0,
        "reliability": "reliable",
        "durability": topic_durability(topic).value,
        "deadline": dict(_INFINITE),
        "lifespan": dict(_INFINITE),
        "liveliness": "automatic",
        "liveliness_lease_duration": dict(_INFINITE),
        "avoid_ros_namespace_conventions": False,
    }


def qos_string(profiles: Sequence[QosProfile]) -> str:
    """Profiles as the YAML string of an MCAP channel's ``offered_qos_profiles``."""
    return yaml.safe_dump(list(profiles), sort_keys=False, default_flow_style=False).strip()


def parse_qos(value: str | list | None, version: int) -> tuple[QosProfile, ...]:
    """Recorded profiles (a YAML string or list) in version-9 form, read as rosbag2 reads them.

    rosbag2 reads reliability, durability and liveliness as integers in bags of version <= 8 and
    as names from version 9 on (history either way); the other form is an error there, so here too.
    """
    try:
        items = load_yaml(value, "offered_qos_profiles") if isinstance(value, str) else value
    except FileError as exc:
        raise RecordingError(str(exc)) from None
    if not items:
        return ()
    if not isinstance(items, list) or not all(isinstance(item, dict) for item in items):
        raise RecordingError(
            f"offered_qos_profiles: expected a list of profiles, got {brief(value)}"
        ) from None
    out = []
    for item in items:
        profile = dict(item)
        for policy, names in _POLICY_NAMES.items():
            raw = profile.get(policy)
            as_int = policy == "history" or version <= 8
            as_name = policy == "history" or version >= 9
            if isinstance(raw, int) and as_int:
                profile[policy] = names[raw] if 0 <= raw < len(names) else "unknown"
            elif not (isinstance(raw, str) and raw in names and as_name):
                raise RecordingError(
                    f"offered_qos_profiles: {policy} {brief(raw)} unreadable in a version-{version} bag"
                ) from None
        out.append(profile)
    return tuple(out)


def rosbags_qos(profile: QosProfile) -> Qos:
    """A version-9 profile as the rosbags Qos its rosbag2 writer takes."""
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    def time(key: str) -> QosTime:
        return QosTime(int(profile[key]["sec"]), int(profile[key]["nsec"]))

    return Qos(
        history=QosHistory[profile["history"].upper()],
        depth=int(profile["depth"]),
        reliability=QosReliability[profile["reliability"].upper()],
        durability=QosDurability[profile["durability"].upper()],
        deadline=time("deadline"),
        lifespan=time("lifespan"),
        liveliness=QosLiveliness[profile["liveliness"].upper()],
        liveliness_lease_duration=time("liveliness_lease_duration"),
        avoid_ros_namespace_conventions=bool(profile["avoid_ros_namespace_conventions"]),
    )


def type_hash(msgtype: str) -> str:
    """The RIHS01 type description hash of msgtype (equal to the one rosidl generates)."""
    return str(typestore().hash_rihs01(msgtype))


def channel_metadata(topic: str, msgtype: str) -> dict[str, str]:
    """An MCAP channel's metadata as rosbag2's MCAP storage writes it."""
    return {"offered_qos_profiles": qos_string([offered_qos(topic)]), "topic_type_hash": type_hash(msgtype)}


def bag_information(file_name: str, rows: Sequence[tuple[str, str, Any, int]]) -> dict[str, Any]:
    """rosbag2's bag information (version 9) for one storage file holding rows (topic, msgtype, _, stamp)."""
    stamps = [int(row[3]) for row in rows]
    start = min(stamps, default=0)
    duration = max(stamps, default=0) - start
    counts: dict[tuple[str, str], int] = {}
    for topic, msgtype, _data, _stamp in rows:
        counts[(topic, msgtype)] = counts.get((topic, msgtype), 0) + 1
    return {
        "version": BAG_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": len(rows),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": topic,
                    "type": msgtype,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": [offered_qos(topic)],
                    "type_description_hash": type_hash(msgtype),
                },
                "message_count": count,
            }
            for (topic, msgtype), count in counts.items()
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [
            {
                "path": file_name,
                "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": duration},
                "message_count": len(rows),
            }
        ],
        "custom_data": {},
        "ros_distro": ROS_DISTRO,
    }


def serialized_metadata(information: dict[str, Any]) -> dict[str, str]:
    """The ``rosbag2`` MCAP metadata record's content for bag information."""
    return {"serialized_metadata": yaml.safe_dump(information, sort_keys=False, default_flow_style=False)}


def read_recorded_metadata(file: str | Path) -> RecordedMetadata:
    """The rosbag2 metadata of a single MCAP file, read as rosbag2's MCAP storage plugin reads it.

    The bag version comes from the ``rosbag2`` record (2 without it, as rosbag2 assumes), and the
    channels' ``offered_qos_profiles`` are parsed for that version.
    """
    from mcap.reader import make_reader

    file = Path(file)
    try:
        with file.open("rb") as stream:
            reader = make_reader(stream)
            summary = reader.get_summary()
            version, distro = 2, ""
            for record in reader.iter_metadata():
                if record.name != METADATA_RECORD:
                    continue
                info = load_yaml(record.metadata.get("serialized_metadata", ""), "serialized_metadata") or {}
                version = int(info.get("version", version))
                distro = str(info.get("ros_distro", record.metadata.get("ROS_DISTRO", "")))
    except (OSError, ValueError, yaml.YAMLError) as exc:
        raise RecordingError(f"{file}: unreadable MCAP metadata ({one_line(exc)})") from None
    except Exception as exc:  # the mcap reader's own errors for a damaged file
        raise RecordingError(f"{file}: unreadable MCAP metadata ({one_line(exc)})") from None
    if summary is None:
        raise RecordingError(f"{file}: MCAP file has no summary section")
    topics = {}
    for channel in summary.channels.values():
        schema = summary.schemas.get(channel.schema_id)
        try:
            profiles = parse_qos(channel.metadata.get("offered_qos_profiles"), version)
        except RecordingError as exc:
            raise RecordingError(f"{file}: topic {channel.topic}: {exc}") from None
        topics[channel.topic] = TopicMetadata(
            msgtype=schema.name if schema else "",
            offered_qos_profiles=profiles,
            type_hash=channel.metadata.get("topic_type_hash", ""),
        )
    return RecordedMetadata(version, distro, topics)
