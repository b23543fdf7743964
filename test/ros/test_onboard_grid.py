"""frontier_value_source on a 2D OccupancyGrid made from a slice of the SubT Alpha scan, with a route.

The grid is test/data/alpha_slice_grid.npz (how it was made: test/data/make_alpha_grid.py). The
carrier drives its route; every route point is reached and published with the frontier count
(free cells with an unknown 4-neighbour within the radius) of the grid at that point.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from onboard_helpers import Listener, logs, source_command, start, stop

from marsupial_deploy_ros.mission.stages import route_points
from marsupial_deploy_ros.subt.live_map import GridMap, GridRule

GRID = Path(__file__).resolve().parents[1] / "data" / "alpha_slice_grid.npz"
SPACING = 3.0
RADIUS = 6.0

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def grid_message(data: np.ndarray, resolution: float, origin: np.ndarray):
    from nav_msgs.msg import OccupancyGrid

    msg = OccupancyGrid()
    msg.header.frame_id = "map"
    msg.info.resolution = float(resolution)
    msg.info.height, msg.info.width = (int(n) for n in data.shape)
    msg.info.origin.position.x, msg.info.origin.position.y = (float(v) for v in origin)
    msg.info.origin.orientation.w = 1.0
    msg.data = [int(v) for v in data.reshape(-1)]
    return msg


def test_grid_from_the_alpha_scan_with_a_route(ros_context, ros_env, tmp_path):
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from nav_msgs.msg import Path as PathMsg

    from marsupial_deploy_ros.nodes.common import latched_qos

    fixture = np.load(GRID)
    data, res, origin, path = (
        fixture["data"],
        float(fixture["resolution"]),
        fixture["origin"],
        fixture["path"],
    )
    route = np.column_stack([path, np.zeros(len(path))])
    points, _arcs = route_points(route, SPACING)
    expected_map = GridMap(GridRule(radius=RADIUS))
    expected_map.update(data.reshape(-1), data.shape[1], data.shape[0], res, (origin[0], origin[1], 0.0))
    expected = [expected_map.value(p) for p in points]
    assert sum(v > 0 for v in expected) >= 2  # openings and the mapped range's edge are frontiers

    listener = Listener(ros_context, ["r1"], {})
    listener.listen_diagnostics()
    node = listener.node
    map_pub = node.create_publisher(type(grid_message(data, res, origin)), "/r1/map", latched_qos())
    route_pub = node.create_publisher(PathMsg, "/r1/route", latched_qos())
    odom_pub = node.create_publisher(Odometry, "/r1/odom", 100)
    map_pub.publish(grid_message(data, res, origin))
    msg = PathMsg()
    msg.header.frame_id = "map"
    for p in route:
        pose = PoseStamped()
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = (float(v) for v in p)
        msg.poses.append(pose)
    route_pub.publish(msg)
    params = {
        "input": "2d",
        "stage_rule": "route",
        "spacing": SPACING,
        "radius": RADIUS,
        "arrival_radius": 0.3,
    }
    procs = [start(source_command("r1", params), ros_env, tmp_path / "source_r1.log")]
    try:
        assert listener.spin_until(lambda: odom_pub.get_subscription_count() > 0, 60.0, procs), logs(tmp_path)

        def has_map_and_route() -> bool:  # the source's own word: the latched map and route arrived
            status = listener.status.get("frontier_value_source: r1", {})
            return status.get("maps", "0") != "0" and status.get("num_stages") == str(len(points))

        assert listener.spin_until(has_map_and_route, 60.0, procs), (listener.status, logs(tmp_path))
        # drive the route in 0.25 m steps
        seg = np.linalg.norm(np.diff(route, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        for i, s in enumerate(np.arange(0.0, arc[-1] + 0.25, 0.25)):
            p = [np.interp(min(s, arc[-1]), arc, route[:, k]) for k in range(3)]
            odom = Odometry()
            odom.header.stamp.sec, odom.header.stamp.nanosec = 100 + i // 10, (i % 10) * 100_000_000
            odom.pose.pose.position.x, odom.pose.pose.position.y, odom.pose.pose.position.z = p
            odom.pose.pose.orientation.w = 1.0
            odom_pub.publish(odom)
            listener.spin_until(lambda: False, 0.02)
        done = listener.spin_until(lambda: len(listener.points["r1"]) >= len(points), 30.0, procs)
        assert done, logs(tmp_path)
    finally:
        stop(procs)
        listener.close()
    got = listener.points["r1"]
    assert [p.stage for p in got] == list(range(len(points)))
    assert all(p.valid for p in got)
    assert np.allclose([p.position for p in got], points)
    assert [p.value for p in got] == expected
