"""frontier_value_source: a carrier's own decision points from its LiDAR (3D) or its map (2D).

Runs in the carrier's namespace (``__ns:=/r1``); every topic name is relative:

=====================  ============================  ================================================
topic                  type                          role
=====================  ============================  ================================================
``lidar/points``       sensor_msgs/PointCloud2       3D input: scans in the sensor frame
``odom``               nav_msgs/Odometry             the carrier's pose (both inputs)
``map``                nav_msgs/OccupancyGrid        2D input (slam_toolbox / nav2 convention)
``route``              nav_msgs/Path                 planned route, transient-local (optional)
``deploy_command``     DeployCommand                 the planner's commands (counts deployments)
``passengers_aboard``  std_msgs/UInt32MultiArray     passenger_release's [aboard, stages handled]
``decision_point``     DecisionPoint (published)     one per stage, in order
=====================  ============================  ================================================

Each scan is paired with the latest odometry pose at or before its header stamp (a scan waits
until a pose at or after its stamp has arrived) and integrated into `subt.live_map.LiveMap`; the
stage rules are `mission.stages.StageTracker`. The value of a point is the frontier count on the
map as known when the point is reached. ``passengers_remaining`` is passenger_release's count
when it publishes one, otherwise `passengers` minus the deployments commanded so far. A point for
stage k > 0 goes out once the planner's command for stage k - 1 has arrived (and, while a
passenger_release publishes ``passengers_aboard``, once it has handled that command), so the
count it carries is the one before this stage's decision; after `command_wait` seconds it goes
out with the count known then.
A LifecycleNode: configure reads the parameters and builds the map, activate starts publishing
(`autostart` does both at start-up).
"""

from __future__ import annotations

import sys
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand
from nav_msgs.msg import OccupancyGrid, Odometry, Path
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import UInt32MultiArray

from marsupial_deploy_ros.io.messages import DecisionPointRecord, fill_point
from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.mission.parameters import Kind, ParameterSpec
from marsupial_deploy_ros.mission.stages import StagePoint, StageRule, StageSettings, StageTracker
from marsupial_deploy_ros.nodes.carrier_node import CARRIER_NODE_PARAMETERS, CarrierNode, console
from marsupial_deploy_ros.nodes.common import (
    one_line,
    reliable_qos,
)
from marsupial_deploy_ros.subt.bags import cloud_points, quaternion_matrix
from marsupial_deploy_ros.subt.counter import MAX_MAP_CELLS
from marsupial_deploy_ros.subt.errors import SubtError
from marsupial_deploy_ros.subt.frontiers import FrontierRule
from marsupial_deploy_ros.subt.live_map import GridMap, GridRule, LiveMap

NODE_NAME = "frontier_value_source"

PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec(
        "carrier_id", "", Kind.STRING, "carrier id in the points (default: the namespace without '/')"
    ),
    ParameterSpec(
        "input", "3d", Kind.STRING, "3d: lidar/points + odom; 2d: map + odom", choices=("3d", "2d")
    ),
    ParameterSpec("passengers", 1, Kind.INTEGER, "passengers aboard at the start", minimum=0, maximum=1000),
    ParameterSpec(
        "stage_rule",
        "distance",
        Kind.STRING,
        "distance: every spacing m of path (a route, when one arrives, takes over); route: wait for a "
        "route; interval: every interval s of mission time",
        choices=("distance", "route", "interval"),
    ),
    ParameterSpec(
        "spacing", 2.5, Kind.DOUBLE, "metres between decision points (path or route)", 0.0, 1e6, True
    ),
    ParameterSpec(
        "num_stages", 19, Kind.INTEGER, "stages without a route (distance and interval rules)", 1, 100000
    ),
    ParameterSpec(
        "arrival_radius",
        1.5,
        Kind.DOUBLE,
        "a route point is reached within this distance (m)",
        0.0,
        1e6,
        True,
    ),
    ParameterSpec(
        "route_tolerance",
        3.0,
        Kind.DOUBLE,
        "progress along the route counts within this distance of it (m)",
        0.0,
        1e6,
        True,
    ),
    ParameterSpec(
        "stage_deadline", 30.0, Kind.DOUBLE, "seconds a skipped / unfinished stage is waited for", 0.0, 1e6
    ),
    ParameterSpec(
        "interval",
        100.0,
        Kind.DOUBLE,
        "interval rule: seconds of mission time between stages",
        0.0,
        1e9,
        True,
    ),
    ParameterSpec(
        "mission_start",
        0,
        Kind.INTEGER,
        "interval rule: mission clock start (ns); 0 = the first scan",
        0,
        2**62,
    ),
    ParameterSpec("resolution", 0.5, Kind.DOUBLE, "3D map voxel size (m)", 0.0, 100.0, True),
    ParameterSpec(
        "max_range",
        20.0,
        Kind.DOUBLE,
        "LiDAR range (m): the map covers this much around every pose",
        0.0,
        1e4,
        True,
    ),
    ParameterSpec("sensor_x", 0.0, Kind.DOUBLE, "sensor origin in the base frame: x (m)", -100.0, 100.0),
    ParameterSpec("sensor_y", 0.0, Kind.DOUBLE, "sensor origin in the base frame: y (m)", -100.0, 100.0),
    ParameterSpec("sensor_z", 0.6, Kind.DOUBLE, "sensor origin in the base frame: z (m)", -100.0, 100.0),
    ParameterSpec(
        "radius", 10.0, Kind.DOUBLE, "frontier cells within this distance count (m)", 0.0, 1e4, True
    ),
    ParameterSpec(
        "above", 1.0, Kind.DOUBLE, "3D: count frontiers more than this above the robot (m)", 0.0, 1e4
    ),
    ParameterSpec("below", 0.1, Kind.DOUBLE, "3D: ... or more than this below it (m)", 0.0, 1e4),
    ParameterSpec(
        "max_cells",
        float(MAX_MAP_CELLS),
        Kind.DOUBLE,
        "3D map cell limit (a scan needing more is refused)",
        1.0,
        1e12,
    ),
    ParameterSpec("free_threshold", 25, Kind.INTEGER, "2D: occupancy <= this is free", 0, 100),
    ParameterSpec("occupied_threshold", 65, Kind.INTEGER, "2D: occupancy >= this is occupied", 0, 100),
    ParameterSpec(
        "command_wait", 10.0, Kind.DOUBLE, "seconds a point waits for the previous stage's command", 0.0, 1e6
    ),
    ParameterSpec(
        "pending_scans", 20, Kind.INTEGER, "scan queue depth (also while waiting for their pose)", 1, 10000
    ),
    ParameterSpec("tick_period", 0.1, Kind.DOUBLE, "seconds between deadline checks", 0.0, 60.0, True),
    *CARRIER_NODE_PARAMETERS,
)


def stage_settings(v: dict[str, Any]) -> StageSettings:
    """The stage rule parameters (MissionError names a bad one)."""
    return StageSettings(
        rule=StageRule(v["stage_rule"]),
        spacing=float(v["spacing"]),
        num_stages=int(v["num_stages"]),
        arrival_radius=float(v["arrival_radius"]),
        stage_deadline=float(v["stage_deadline"]),
        route_tolerance=float(v["route_tolerance"]),
        interval=float(v["interval"]),
        start_ns=int(v["mission_start"]),
    )


class FrontierValueSource(CarrierNode):
    """frontier_value_source (see the module docstring)."""

    NODE_NAME = NODE_NAME
    PARAMETERS = PARAMETERS

    def check(self) -> None:
        self.published: list[DecisionPointRecord] = []

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        v = self.values
        try:
            self.tracker = StageTracker(stage_settings(v))
            rule = FrontierRule(radius=v["radius"], above=v["above"], below=v["below"])
            offset = (v["sensor_x"], v["sensor_y"], v["sensor_z"])
            self.live = LiveMap(v["resolution"], rule, offset, v["max_range"], v["max_cells"])
            self.grid = GridMap(GridRule(v["free_threshold"], v["occupied_threshold"], v["radius"]))
        except (MissionError, SubtError) as exc:
            return self.failed(exc)
        self.three_d = v["input"] == "3d"
        self._poses: deque[tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=400)
        self._clouds: deque[Any] = deque()
        self._commanded: set[int] = set()  # stages with deploy=true
        self._decided: set[int] = set()  # stages with any command
        self._aboard: tuple[int, int] | None = None  # (aboard, stages handled) from passenger_release
        self._outbox: deque[tuple[StagePoint, float]] = deque()
        self._said: set[str] = set()
        self.counters = {"scans": 0, "refused": 0, "dropped": 0, "points": 0, "maps": 0}
        self._last_data: tuple[int, float] | None = None  # (data stamp ns, clock s) of the latest update
        self._pub = self.create_lifecycle_publisher(
            DecisionPoint, "decision_point", reliable_qos(1000, transient_local=False)
        )
        depth = int(v["pending_scans"])
        self.create_subscription(Odometry, "odom", self._on_odom, max(100, 4 * depth))
        if self.three_d:
            self.create_subscription(PointCloud2, "lidar/points", self._on_cloud, depth)
        else:
            self.create_subscription(
                OccupancyGrid, "map", self._on_map, reliable_qos(1, transient_local=True)
            )
        self.create_subscription(Path, "route", self._on_route, reliable_qos(1, transient_local=True))
        self.create_subscription(
            DeployCommand, "deploy_command", self._on_command, reliable_qos(1000, transient_local=True)
        )
        self._aboard_sub = self.create_subscription(
            UInt32MultiArray, "passengers_aboard", self._on_aboard, reliable_qos(1, transient_local=True)
        )
        self.create_timer(v["tick_period"], self._on_tick)
        self.create_timer(v["diagnostics_period"], self._publish_status)
        self._configured = True
        self.get_logger().info(
            f"{self.carrier_id}: {v['input']} input, {v['stage_rule']} rule "
            f"(spacing {v['spacing']:g} m, {v['num_stages']} stages without a route)"
        )
        return TransitionCallbackReturn.SUCCESS

    # ------------------------------------------------------------------ inputs
    def _now(self) -> tuple[float, int]:
        ns = self.get_clock().now().nanoseconds
        return ns * 1e-9, ns

    def _on_odom(self, msg: Odometry) -> None:
        if not self._active:
            return
        try:
            stamp = _stamp_ns(msg)
            p = msg.pose.pose.position
            base = np.array([p.x, p.y, p.z], dtype=np.float64)
            rot = quaternion_matrix(msg.pose.pose.orientation)
            self._poses.append((stamp, base, rot))
            if self.three_d:
                self._drain_clouds(final=False)
            else:
                self._update(base, stamp, self.grid.value, self.grid.occupied)
        except Exception as exc:  # never crash on a message
            self._once("odom", f"odometry message not handled: {one_line(exc)}")

    def _on_cloud(self, msg: PointCloud2) -> None:
        if not self._active:
            return
        self._clouds.append(msg)
        if len(self._clouds) > self.values["pending_scans"]:
            self._clouds.popleft()
            self.counters["dropped"] += 1
            self._once("pending", "scans arrive without odometry at or after their stamp; oldest dropped")
        self._drain_clouds(final=False)

    def _drain_clouds(self, final: bool) -> None:
        """Integrate the waiting scans whose pose is known (newest pose stamp >= scan stamp)."""
        while self._clouds and self._poses:
            msg = self._clouds[0]
            stamp = _stamp_ns(msg)
            if self._poses[-1][0] < stamp and not final:
                return
            self._clouds.popleft()
            pose = None
            for entry in reversed(self._poses):
                if entry[0] <= stamp:
                    pose = entry
                    break
            if pose is None:
                self.counters["dropped"] += 1  # no pose before it: it cannot be placed
                continue
            self._integrate(msg, stamp, pose[1], pose[2])

    def _integrate(self, msg: PointCloud2, stamp: int, base: np.ndarray, rot: np.ndarray) -> None:
        try:
            local = cloud_points(msg, "lidar/points")
        except SubtError as exc:
            self._once("cloud", str(exc))
            return
        self._publish(self.tracker.before_update(stamp, base))
        if not self.live.integrate(base, rot, local):
            self.counters["refused"] += 1
            self._once(
                "refused",
                f"scan at {base.round(1).tolist()} refused: covering it needs more than max_cells "
                f"{self.values['max_cells']:.2g} cells (map stays as it was)",
            )
            return
        self.counters["scans"] += 1
        self._update(base, stamp, self.live.value, self.live.occupied)

    def _update(self, base: np.ndarray, stamp: int, value: Any, occupied: Any) -> None:
        now, _ = self._now()
        if not self.three_d:
            self._publish(self.tracker.before_update(stamp, base))
        self._last_data = (stamp, now)
        self._publish(self.tracker.update(base, stamp, now, value, occupied))

    def _on_map(self, msg: OccupancyGrid) -> None:
        try:
            o = msg.info.origin
            yaw = float(np.arctan2(2 * (o.orientation.w * o.orientation.z), 1 - 2 * o.orientation.z**2))
            self.grid.update(
                np.frombuffer(bytes(memoryview(msg.data).cast("B")), dtype=np.int8),
                int(msg.info.width),
                int(msg.info.height),
                float(msg.info.resolution),
                (o.position.x, o.position.y, yaw),
            )
            self.counters["maps"] += 1
        except (SubtError, ValueError, TypeError) as exc:
            self._once("map", f"map ignored: {one_line(exc)}")

    def _on_route(self, msg: Path) -> None:
        route = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in msg.poses])
        self.tracker.set_route(route.reshape(-1, 3))
        self._log_notes()

    def _on_command(self, msg: DeployCommand) -> None:
        if msg.carrier_id != self.carrier_id:
            return
        self._decided.add(int(msg.stage))
        if msg.deploy:
            self._commanded.add(int(msg.stage))
        self._flush()

    def _on_aboard(self, msg: UInt32MultiArray) -> None:
        if len(msg.data) >= 2:
            self._aboard = (int(msg.data[0]), int(msg.data[1]))
            self._flush()

    def _on_tick(self) -> None:
        if not self._active:
            return
        now, now_ns = self._now()
        try:
            if self._last_data is not None:  # mission time runs on from the latest data stamp
                now_ns = self._last_data[0] + int((now - self._last_data[1]) * 1e9)
                self._publish(self.tracker.tick(now, now_ns))
        except Exception as exc:
            self._once("tick", f"deadline check failed: {one_line(exc)}")
        self._flush()

    # ------------------------------------------------------------------ output
    @property
    def passengers_remaining(self) -> int:
        """passenger_release's count when known, else passengers minus the deployments commanded."""
        if self._aboard is not None:
            return self._aboard[0]
        return max(0, int(self.values["passengers"]) - len(self._commanded))

    def _ready(self, stage: int, since: float, now: float) -> bool:
        """Stage `stage` may go out: the previous stage's command (and its release) is known."""
        if stage == 0 or now - since >= self.values["command_wait"]:
            return True
        if stage - 1 not in self._decided:
            return False
        if self.count_publishers(self._aboard_sub.topic_name) > 0:
            return self._aboard is not None and self._aboard[1] >= stage
        return True

    def _publish(self, points: Sequence[StagePoint]) -> None:
        self._log_notes()
        now, _ = self._now()
        self._outbox.extend((p, now) for p in points)
        self._flush()

    def _flush(self) -> None:
        now, _ = self._now()
        sent = False
        while self._outbox and self._ready(self._outbox[0][0].stage, self._outbox[0][1], now):
            p, _since = self._outbox.popleft()
            sent = True
            record = DecisionPointRecord(
                stamp_ns=max(0, int(p.stamp_ns)),
                carrier_id=self.carrier_id,
                stage=p.stage,
                valid=p.valid,
                value=p.value if p.valid else float("nan"),
                position=p.position,
                passengers_remaining=self.passengers_remaining,
            )
            self._pub.publish(fill_point(DecisionPoint(), record))
            self.published.append(record)
            self.counters["points"] += 1
            detail = f"value {p.value:g}" if p.valid else f"invalid ({p.note})"
            self.get_logger().info(f"{self.carrier_id} stage {p.stage}: {detail}")
        if sent and self.tracker.finished and not self._outbox:
            self.get_logger().info(f"{self.carrier_id}: all {self.tracker.num_stages} stages published")

    def _log_notes(self) -> None:
        for note in self.tracker.drain_notes():
            self.get_logger().warning(note)

    def _once(self, key: str, message: str) -> None:
        if key not in self._said:
            self._said.add(key)
            self.get_logger().warning(message)

    def status(self) -> dict[str, Any]:
        """Diagnostics values: counters, map size, stages, passengers."""
        return {
            **self.counters,
            "cells": self.live.cells,
            "stages_published": self.tracker.published,
            "num_stages": self.tracker.num_stages,
            "rule": self.tracker.rule.value,
            "passengers_remaining": self.passengers_remaining,
        }

    def _publish_status(self) -> None:
        if not self._configured:
            return
        values = self.status()
        message = f"stage {values['stages_published']}/{values['num_stages']}; {values['scans']} scans"
        self.publish_status(bool(values["refused"] or values["dropped"]), message, values)


def _stamp_ns(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script frontier_value_source: exit 0 on shutdown, 2 on a bad parameter."""
    return console(
        FrontierValueSource,
        argv,
        "A carrier's decision points from its LiDAR or map (docs/on_robot.md).",
        (MissionError, SubtError),
    )


if __name__ == "__main__":
    sys.exit(main())
