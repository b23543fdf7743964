"""Raw LiDAR recordings: sensor_msgs/PointCloud2 scans + nav_msgs/Odometry poses in rosbag2.

Writing uses io.bags.write_messages (MCAP, Jazzy types). Reading streams any rosbag2 (ROS 2, or
ROS 1 bags converted by rosbags) with rosbags' AnyReader, pairing each cloud with the latest
odometry pose at or before its header stamp. Clouds are in the sensor frame, which sits
`sensor_height` metres above the odometry pose (the carrier's base) and turns with its yaw.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from marsupial_deploy_ros.subt.errors import SubtError

CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
ODOM_TYPE = "nav_msgs/msg/Odometry"
_FLOAT32, _FLOAT64 = 7, 8


def _stamp(stamp_ns: int) -> dict:
    return {"sec": int(stamp_ns // 1_000_000_000), "nanosec": int(stamp_ns % 1_000_000_000)}


def cloud_message(points: np.ndarray, stamp_ns: int, frame_id: str) -> dict:
    """A PointCloud2 (x, y, z float32, unorganised) as a nested dict for write_messages."""
    pts = np.ascontiguousarray(points, dtype="<f4").reshape(-1, 3)
    fields = [{"name": n, "offset": 4 * i, "datatype": _FLOAT32, "count": 1} for i, n in enumerate("xyz")]
    return {
        "header": {"stamp": _stamp(stamp_ns), "frame_id": frame_id},
        "height": 1,
        "width": len(pts),
        "fields": fields,
        "is_bigendian": False,
        "point_step": 12,
        "row_step": 12 * len(pts),
        "data": np.frombuffer(pts.tobytes(), dtype=np.uint8),
        "is_dense": True,
    }


def odometry_message(position: np.ndarray, yaw: float, stamp_ns: int, frame_id: str, child: str) -> dict:
    """A nav_msgs/Odometry pose (yaw only) as a nested dict for write_messages."""
    x, y, z = (float(v) for v in position)
    return {
        "header": {"stamp": _stamp(stamp_ns), "frame_id": frame_id},
        "child_frame_id": child,
        "pose": {
            "pose": {
                "position": {"x": x, "y": y, "z": z},
                "orientation": {"x": 0.0, "y": 0.0, "z": float(np.sin(yaw / 2)), "w": float(np.cos(yaw / 2))},
            },
            "covariance": np.zeros(36),
        },
        "twist": {"covariance": np.zeros(36)},
    }


def cloud_points(msg: Any, topic: str) -> np.ndarray:
    """x, y, z (K, 3) float64 of a rosbags PointCloud2 message (non-finite points dropped)."""
    offsets = {}
    for f in msg.fields:
        if f.name in ("x", "y", "z"):
            if f.datatype not in (_FLOAT32, _FLOAT64):
                raise SubtError(
                    f"{topic}: PointCloud2 field {f.name} has datatype {f.datatype}, want float"
                ) from None
            offsets[f.name] = (f.offset, "<f4" if f.datatype == _FLOAT32 else "<f8")
    if set(offsets) != {"x", "y", "z"}:
        raise SubtError(f"{topic}: PointCloud2 lacks x/y/z fields") from None
    n = int(msg.width) * int(msg.height)
    if n == 0:
        return np.zeros((0, 3))
    endian = ">" if msg.is_bigendian else "<"
    dtype = np.dtype(
        {
            "names": ["x", "y", "z"],
            "formats": [endian + offsets[k][1][1:] for k in "xyz"],
            "offsets": [offsets[k][0] for k in "xyz"],
            "itemsize": int(msg.point_step),
        }
    )
    data = np.asarray(msg.data, dtype=np.uint8)
    if len(data) < n * int(msg.point_step):
        raise SubtError(f"{topic}: PointCloud2 data shorter than width*height*point_step") from None
    rec = np.frombuffer(data.tobytes(), dtype=dtype, count=n)
    pts = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float64)
    return pts[np.all(np.isfinite(pts), axis=1)]


def _yaw(q: Any) -> float:
    return float(np.arctan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z)))


def quaternion_matrix(q: Any) -> np.ndarray:
    """Rotation matrix of a geometry_msgs/Quaternion (normalised)."""
    v = np.array([q.w, q.x, q.y, q.z], dtype=np.float64)
    norm = np.linalg.norm(v)
    if not norm > 0:
        return np.eye(3)
    w, x, y, z = v / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _header_ns(msg: Any, fallback: int) -> int:
    try:
        ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    except AttributeError:
        return fallback
    return ns if ns > 0 else fallback


@dataclass(frozen=True)
class Scan:
    """One cloud paired with its pose: points in the map frame, sensor origin, base position."""

    carrier: str
    stamp_ns: int
    base: np.ndarray  # (3,) odometry position (the carrier's base)
    sensor: np.ndarray  # (3,) sensor origin in the map frame
    points: np.ndarray  # (K, 3) returns in the map frame


@dataclass(frozen=True)
class Stream:
    """Which topics make up one carrier's raw recording."""

    carrier: str
    cloud_topic: str
    odom_topic: str


@contextmanager
def _open(path: Path) -> Iterator[Any]:
    """An opened AnyReader of `path`: a damaged or unreadable recording (rosbags reads its metadata
    and summary on opening) is one SubtError line naming it."""
    from rosbags.highlevel import AnyReader

    from marsupial_deploy_ros.io.messages import typestore

    if not path.exists():
        raise SubtError(f"bag: no such recording {path}") from None
    try:
        reader = AnyReader([path], default_typestore=typestore())
        reader.open()
    except Exception as exc:  # rosbags raises several types (AnyReaderError, YAML, sqlite3, OSError)
        raise SubtError(f"bag: cannot open {path} ({' '.join(str(exc).split())[:150]})") from None
    try:
        yield reader
    finally:
        reader.close()


def _connections(reader: Any, path: Path, topic: str, msgtype: str) -> list:
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        topics = sorted({c.topic for c in reader.connections})
        raise SubtError(f"bag: {path} has no topic {topic} (topics: {', '.join(topics)})") from None
    if conns[0].msgtype != msgtype:
        raise SubtError(f"bag: topic {topic} has type {conns[0].msgtype}, want {msgtype}") from None
    return conns


def odometry_positions(path: str | Path, streams: Sequence[Stream]) -> dict[str, np.ndarray]:
    """All odometry positions (K, 3) per carrier (first pass: sizes the map)."""
    path = Path(path)
    out: dict[str, list] = {s.carrier: [] for s in streams}
    with _open(path) as reader:
        by_topic = {}
        for s in streams:
            for c in _connections(reader, path, s.odom_topic, ODOM_TYPE):
                by_topic[c.id] = s.carrier
        conns = [c for c in reader.connections if c.id in by_topic]
        for conn, _t, raw in reader.messages(connections=conns):
            p = reader.deserialize(raw, conn.msgtype).pose.pose.position
            out[by_topic[conn.id]].append((p.x, p.y, p.z))
    return {k: np.asarray(v, dtype=np.float64).reshape(-1, 3) for k, v in out.items()}


def read_scans(path: str | Path, streams: Sequence[Stream], sensor_height: float = 0.0) -> Iterator[Scan]:
    """Stream the scans of a raw recording in time order, transformed into the odometry frame."""
    path = Path(path)
    with _open(path) as reader:
        roles: dict[int, tuple[str, str]] = {}
        for s in streams:
            for c in _connections(reader, path, s.odom_topic, ODOM_TYPE):
                roles[c.id] = (s.carrier, "odom")
            for c in _connections(reader, path, s.cloud_topic, CLOUD_TYPE):
                roles[c.id] = (s.carrier, "cloud")
        conns = [c for c in reader.connections if c.id in roles]
        pose: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for conn, log_ns, raw in reader.messages(connections=conns):
            carrier, role = roles[conn.id]
            msg = reader.deserialize(raw, conn.msgtype)
            if role == "odom":
                p = msg.pose.pose.position
                pose[carrier] = (np.array([p.x, p.y, p.z]), quaternion_matrix(msg.pose.pose.orientation))
                continue
            if carrier not in pose:
                continue  # no pose yet: the cloud cannot be placed
            base, rot = pose[carrier]
            sensor = base + rot @ np.array([0.0, 0.0, sensor_height])
            local = cloud_points(msg, conn.topic)
            yield Scan(carrier, _header_ns(msg, int(log_ns)), base, sensor, local @ rot.T + sensor)
