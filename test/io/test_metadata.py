"""io/metadata.py: every MCAP the package writes or ships carries rosbag2's metadata as rosbag2
(Jazzy) writes it — offered QoS per channel (transient-local for commands), RIHS01 type hashes
equal to rosidl's, and the rosbag2 record that makes the profiles readable."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader

from marsupial_deploy_ros.io import metadata as md
from marsupial_deploy_ros.io.bags import (
    read_decision_points,
    read_deploy_commands,
    write_decision_points,
    write_deploy_commands,
    write_messages,
)
from marsupial_deploy_ros.io.errors import RecordingError
from marsupial_deploy_ros.io.messages import (
    DECISION_POINT_TYPE,
    DEPLOY_COMMAND_TYPE,
    DecisionPointRecord,
    DeployCommandRecord,
    Durability,
    topic_durability,
)

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "marsupial_deploy_ros" / "data").glob("*.mcap"))
POINTS = [
    DecisionPointRecord(10 * j + c, cid, j, True, 1.0 + j)
    for j in range(3)
    for c, cid in enumerate("ab")
]
COMMANDS = [
    DeployCommandRecord(10 * j + c, cid, j, j == 1, 1.0 + j, 2.0, 3.0, "ssap")
    for j in range(3)
    for c, cid in enumerate("ab")
]


def check_carries_metadata(path: Path) -> md.RecordedMetadata:
    recorded = md.read_recorded_metadata(path)
    assert recorded.version == md.BAG_VERSION and recorded.ros_distro == "jazzy"
    assert recorded.topics
    for topic, meta in recorded.topics.items():
        (profile,) = meta.offered_qos_profiles
        assert profile["reliability"] == "reliable"
        assert profile["durability"] == topic_durability(topic).value
        assert meta.type_hash == md.type_hash(meta.msgtype) and meta.type_hash.startswith("RIHS01_")
    return recorded


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_shipped_recordings_carry_metadata_and_are_what_the_writer_writes(path, tmp_path):
    check_carries_metadata(path)
    # byte for byte what writing its own records gives (so regenerating changes nothing)
    again = write_decision_points(tmp_path / path.name, read_decision_points(path))
    assert again.read_bytes() == path.read_bytes()


def test_commands_are_transient_local_points_volatile(tmp_path):
    commands = check_carries_metadata(write_deploy_commands(tmp_path / "c.mcap", COMMANDS))
    assert {t: m.offered_qos_profiles[0]["durability"] for t, m in commands.topics.items()} == {
        "/a/deploy_command": "transient_local",
        "/b/deploy_command": "transient_local",
    }
    assert {m.msgtype for m in commands.topics.values()} == {DEPLOY_COMMAND_TYPE}
    points = check_carries_metadata(write_decision_points(tmp_path / "p.mcap", POINTS))
    assert {m.offered_qos_profiles[0]["durability"] for m in points.topics.values()} == {"volatile"}
    assert topic_durability("/x/deploy_command") is Durability.TRANSIENT_LOCAL
    assert topic_durability("/x/decision_point") is Durability.VOLATILE


def test_profile_is_what_rosbag2_records_for_a_default_publisher():
    """History and depth are not discoverable, so rosbag2 records them as unknown / 0; the
    durations are rmw's infinite."""
    infinite = {"sec": 9223372036, "nsec": 854775807}
    assert md.offered_qos("/c0/deploy_command") == {
        "history": "unknown",
        "depth": 0,
        "reliability": "reliable",
        "durability": "transient_local",
        "deadline": infinite,
        "lifespan": infinite,
        "liveliness": "automatic",
        "liveliness_lease_duration": infinite,
        "avoid_ros_namespace_conventions": False,
    }


def test_rosbag2_record_holds_the_bag_information(tmp_path):
    path = write_deploy_commands(tmp_path / "c.mcap", COMMANDS)
    with path.open("rb") as stream:
        reader = make_reader(stream)
        (record,) = list(reader.iter_metadata())
        channels = reader.get_summary().channels.values()
    assert record.name == "rosbag2"
    info = yaml.safe_load(record.metadata["serialized_metadata"])
    assert info["version"] == 9 and info["storage_identifier"] == "mcap" and info["ros_distro"] == "jazzy"
    assert info["message_count"] == len(COMMANDS) and info["relative_file_paths"] == ["c.mcap"]
    assert info["starting_time"] == {"nanoseconds_since_epoch": 0}
    assert info["duration"] == {"nanoseconds": 21}
    assert info["custom_data"] == {} and info["compression_format"] == ""
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    counts = {name: t["message_count"] for name, t in topics.items()}
    assert counts == {"/a/deploy_command": 3, "/b/deploy_command": 3}
    for channel in channels:
        # the channel's string and the record's list are the same profiles
        assert yaml.safe_load(channel.metadata["offered_qos_profiles"]) == (
            topics[channel.topic]["topic_metadata"]["offered_qos_profiles"]
        )
        assert channel.metadata["topic_type_hash"] == topics[channel.topic]["topic_metadata"][
            "type_description_hash"
        ]


def _rosidl_hash(msgtype: str) -> str | None:
    """The hash rosidl generated for msgtype (share/<pkg>/msg/<Name>.json of an installed interface)."""
    package, _, name = msgtype.split("/")
    prefixes = [*os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep), sys.prefix]
    for prefix in filter(None, prefixes):
        found = Path(prefix) / "share" / package / "msg" / f"{name}.json"
        if found.exists():
            hashes = json.loads(found.read_text())["type_hashes"]
            return next(h["hash_string"] for h in hashes if h["type_name"] == msgtype)
    return None


@pytest.mark.parametrize(
    "msgtype",
    [
        DECISION_POINT_TYPE,
        DEPLOY_COMMAND_TYPE,
        "std_msgs/msg/String",
        "sensor_msgs/msg/PointCloud2",
        "nav_msgs/msg/Odometry",
    ],
)
def test_type_hash_equals_rosidl(msgtype):
    expected = _rosidl_hash(msgtype)
    if expected is None:
        pytest.skip(f"no rosidl type description of {msgtype} installed")
    assert md.type_hash(msgtype) == expected


def test_other_message_types_carry_metadata(tmp_path):
    path = write_messages(
        tmp_path / "s.mcap",
        [("/chatter", "std_msgs/msg/String", {"data": "x"}, 1), ("/odom", "nav_msgs/msg/Odometry", {}, 2)],
    )
    recorded = check_carries_metadata(path)
    assert set(recorded.topics) == {"/chatter", "/odom"}


def test_directory_bags_record_the_profiles(tmp_path):
    """rosbag2 directories (written through rosbags) list the same profiles in metadata.yaml."""
    for storage in ("mcap", "sqlite3"):
        bag = write_deploy_commands(tmp_path / f"dir_{storage}", COMMANDS, storage=storage)
        info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        assert info["version"] == 9
        assert isinstance(info["custom_data"], dict)  # rosbag2 reads it as a mapping (null fails there)
        for topic in info["topics_with_message_count"]:
            meta = topic["topic_metadata"]
            assert md.parse_qos(meta["offered_qos_profiles"], 9) == (md.offered_qos(meta["name"]),)
            assert meta["type_description_hash"] == md.type_hash(DEPLOY_COMMAND_TYPE)
        assert read_deploy_commands(bag) == COMMANDS


def test_rosbags_reads_the_profiles(tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import QosDurability

    path = write_deploy_commands(tmp_path / "c.mcap", COMMANDS)
    with AnyReader([path]) as reader:
        found = {c.topic: [q.durability for q in c.ext.offered_qos_profiles] for c in reader.connections}
    expected = [QosDurability.TRANSIENT_LOCAL]
    assert found == {"/a/deploy_command": expected, "/b/deploy_command": expected}


def test_parse_qos_follows_the_bag_version():
    old_form = "- history: 3\n  depth: 0\n  reliability: 1\n  durability: 1\n  liveliness: 1\n"
    (profile,) = md.parse_qos(old_form, 8)
    assert (profile["history"], profile["reliability"], profile["durability"], profile["liveliness"]) == (
        "unknown",
        "reliable",
        "transient_local",
        "automatic",
    )
    new_form = md.qos_string([md.offered_qos("/a/deploy_command")])
    assert md.parse_qos(new_form, 9) == (md.offered_qos("/a/deploy_command"),)
    # rosbag2 reads a file without the rosbag2 record as version 2: names would not parse there
    with pytest.raises(RecordingError, match="version-2"):
        md.parse_qos(new_form, 2)
    with pytest.raises(RecordingError, match="version-9"):
        md.parse_qos(old_form, 9)
    assert md.parse_qos("", 9) == ()


def test_parse_qos_quotes_a_bad_value_briefly():
    huge = "x" * 10_000
    with pytest.raises(RecordingError) as err:
        md.parse_qos([huge], 9)
    text = str(err.value)
    assert text.startswith("offered_qos_profiles: expected a list of profiles, got ")
    assert "\n" not in text and len(text) < 150
    with pytest.raises(RecordingError) as err:
        md.parse_qos([{"history": "keep_last", "reliability": huge}], 9)
    text = str(err.value)
    assert text.startswith("offered_qos_profiles: reliability ")
    assert text.endswith("unreadable in a version-9 bag")
    assert len(text) < 150
