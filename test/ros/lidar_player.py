"""A small raw-recording player for the tests: publishes a rosbag2's messages as recorded (CDR bytes).

    python lidar_player.py BAG [--gap S] [--clock] [--end-clock S] [--wait N]

Messages go out in recording order on their recorded topics (reliable, depth 1000), `--gap`
seconds after every PointCloud2. With --clock, /clock follows the messages' header stamps and
finally runs on for --end-clock seconds past the last one (so nodes on sim time see time pass).
--wait N: first wait until every topic has at least one subscriber (up to N seconds).
"""

from __future__ import annotations

import argparse
import sys
import time

import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rosbags.highlevel import AnyReader
from rosgraph_msgs.msg import Clock

from marsupial_deploy_ros.io.messages import typestore

TYPES = {
    "sensor_msgs/msg/PointCloud2": "sensor_msgs.msg.PointCloud2",
    "nav_msgs/msg/Odometry": "nav_msgs.msg.Odometry",
    "nav_msgs/msg/OccupancyGrid": "nav_msgs.msg.OccupancyGrid",
    "nav_msgs/msg/Path": "nav_msgs.msg.Path",
}


def _ros_type(name: str):
    module, cls = TYPES[name].rsplit(".", 1)
    return getattr(__import__(module, fromlist=[cls]), cls)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="lidar_player")
    parser.add_argument("bag")
    parser.add_argument("--gap", type=float, default=0.05)
    parser.add_argument("--clock", action="store_true")
    parser.add_argument("--end-clock", type=float, default=0.0)
    parser.add_argument("--wait", type=float, default=30.0)
    args = parser.parse_args(argv)
    rclpy.init()
    node = rclpy.create_node("lidar_player")
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    latched = QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
    )
    clock = node.create_publisher(Clock, "/clock", 10) if args.clock else None
    with AnyReader([__import__("pathlib").Path(args.bag)], default_typestore=typestore()) as reader:
        pubs = {}
        for c in reader.connections:
            if c.msgtype in TYPES and c.topic not in pubs:
                profile = latched if c.msgtype in ("nav_msgs/msg/Path", "nav_msgs/msg/OccupancyGrid") else qos
                pubs[c.topic] = node.create_publisher(_ros_type(c.msgtype), c.topic, profile)
        deadline = time.monotonic() + args.wait
        while time.monotonic() < deadline and any(p.get_subscription_count() == 0 for p in pubs.values()):
            rclpy.spin_once(node, timeout_sec=0.05)
        last = 0
        sent = 0
        for conn, log_ns, raw in reader.messages():
            if conn.topic not in pubs:
                continue
            stamp = int(log_ns)
            if clock is not None and stamp > last:
                msg = Clock()
                msg.clock.sec, msg.clock.nanosec = stamp // 10**9, stamp % 10**9
                clock.publish(msg)
                last = stamp
            pubs[conn.topic].publish(bytes(raw))
            sent += 1
            if conn.msgtype == "sensor_msgs/msg/PointCloud2":
                time.sleep(args.gap)
    if clock is not None:
        for i in range(1, 41):
            stamp = last + int(args.end_clock * 1e9 * i / 40)
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = stamp // 10**9, stamp % 10**9
            clock.publish(msg)
            time.sleep(0.05)
    from rclpy.duration import Duration

    for pub in pubs.values():  # reliable readers must have every message before we go
        pub.wait_for_all_acked(Duration(seconds=30.0))
    time.sleep(0.2)
    print(f"played {sent} messages", flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
