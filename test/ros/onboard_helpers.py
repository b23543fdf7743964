"""Helpers of the on-robot tests: a small raw LiDAR recording, node processes, a listener node."""

from __future__ import annotations

import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from marsupial_deploy_ros.demo import node_command
from marsupial_deploy_ros.subt.grid import VoxelGrid
from marsupial_deploy_ros.subt.lidar import LidarModel
from marsupial_deploy_ros.subt.pipeline import PipelineConfig, simulate_bag

PLAYER = Path(__file__).with_name("lidar_player.py")
LIDAR = LidarModel(horizontal=36, channels=5, max_range=8.0, step=0.1)
SENSOR_HEIGHT = 0.6


def corridor() -> VoxelGrid:
    """A 30 x 6 x 3 m corridor (0.25 m voxels) with openings in the ceiling every 6 m."""
    occ = np.zeros((120, 24, 12), dtype=bool)
    occ[[0, -1], :, :] = True
    occ[:, [0, -1], :] = True
    occ[:, :, [0, -1]] = True
    for x in range(10, 120, 24):
        occ[x : x + 4, 8:14, -1] = False
    return VoxelGrid(origin=np.zeros(3), resolution=0.25, occupied=occ)


def raw_recording(path: Path, paths: dict[str, np.ndarray], offsets: Sequence[float] = ()) -> Path:
    """A raw PointCloud2 + Odometry MCAP of carriers driving `paths` through the corridor."""
    config = PipelineConfig(
        lidar=LIDAR,
        scan_spacing=1.0,
        speed=1.0,
        start_offsets=tuple(offsets) or (0.0,) * len(paths),
        sensor_height=SENSOR_HEIGHT,
        close_walls=False,
    )
    simulate_bag(corridor(), paths, config, path)
    return path


def start(cmd: Sequence[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    """A node process, output to `log`."""
    handle = open(log, "w")
    return subprocess.Popen(list(cmd), env=env, stdout=handle, stderr=subprocess.STDOUT)


def source_command(carrier: str, params: dict[str, Any]) -> list[str]:
    """frontier_value_source in /<carrier> with -p overrides."""
    args = [*node_command("frontier_value_source"), "--ros-args", "-r", f"__ns:=/{carrier}"]
    for k, v in params.items():
        args += ["-p", f"{k}:={_ros_value(v)}"]
    return args


def release_command(carrier: str, params: dict[str, Any]) -> list[str]:
    """passenger_release in /<carrier> with -p overrides."""
    args = [*node_command("passenger_release"), "--ros-args", "-r", f"__ns:=/{carrier}"]
    for k, v in params.items():
        args += ["-p", f"{k}:={_ros_value(v)}"]
    return args


def player_command(bag: Path, *extra: str) -> list[str]:
    return [sys.executable, str(PLAYER), str(bag), *extra]


def _ros_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if v == "":
        return "''"
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_ros_value(x) for x in v) + "]"
    return str(v)


def stop(procs: Sequence[subprocess.Popen]) -> None:
    """Terminate (then kill) the processes this test started."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def logs(folder: Path) -> str:
    return "\n".join(f"--- {f.name}\n{f.read_text()[-3000:]}" for f in sorted(folder.glob("*.log")))


class Listener:
    """An in-test node recording decision points, deploy commands and detach messages."""

    def __init__(self, context: Any, carriers: Sequence[str], passengers: dict[str, Sequence[str]]) -> None:
        from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from std_msgs.msg import Empty

        from marsupial_deploy_ros.io.messages import command_from_msg, point_from_msg
        from marsupial_deploy_ros.nodes.common import reliable_qos

        self.node = Node("onboard_listener", context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.points: dict[str, list] = {c: [] for c in carriers}
        self.commands: dict[str, list] = {c: [] for c in carriers}
        self.detached: list[tuple[str, str, float]] = []  # (carrier, passenger, time)
        # (carrier, passenger) -> arrival time on this node's clock (ns; the system clock, as the
        # planner's command stamps): comparable with DeployCommandRecord.stamp_ns on one host
        self.detached_ns: dict[tuple[str, str], list[int]] = {}
        self.events: list[tuple[str, str, Any]] = []  # arrival order: ("command"|"detach", carrier, data)
        for c in carriers:
            self.node.create_subscription(
                DecisionPoint,
                f"/{c}/decision_point",
                lambda m, c=c: self.points[c].append(point_from_msg(m)),
                reliable_qos(1000, transient_local=False),
            )
            self.node.create_subscription(
                DeployCommand,
                f"/{c}/deploy_command",
                lambda m, c=c: self._command(c, command_from_msg(m)),
                reliable_qos(1000, transient_local=True),
            )
            for name in passengers.get(c, ()):
                self.node.create_subscription(
                    Empty, f"/{c}/{name}/detach", lambda _m, c=c, n=name: self._detach(c, n), 10
                )

    def listen_diagnostics(self) -> None:
        """Keep the latest /diagnostics status per name in self.status ({key: value})."""
        from diagnostic_msgs.msg import DiagnosticArray

        self.status: dict[str, dict[str, str]] = {}

        def on_array(msg: Any) -> None:
            for st in msg.status:
                self.status[st.name] = {kv.key: kv.value for kv in st.values}

        self.node.create_subscription(DiagnosticArray, "/diagnostics", on_array, 100)

    def serve_trigger(self, name: str, success: bool, message: str = "") -> list[float]:
        """A std_srvs/Trigger server answering `success`; returns the list of call times."""
        from std_srvs.srv import Trigger

        calls: list[float] = []

        def answer(_req: Any, res: Any) -> Any:
            calls.append(time.monotonic())
            res.success, res.message = success, message
            return res

        self.node.create_service(Trigger, name, answer)
        return calls

    def _command(self, carrier: str, record: Any) -> None:
        self.commands[carrier].append(record)
        self.events.append(("command", carrier, record))

    def _detach(self, carrier: str, name: str) -> None:
        self.detached.append((carrier, name, time.monotonic()))
        self.detached_ns.setdefault((carrier, name), []).append(self.node.get_clock().now().nanoseconds)
        self.events.append(("detach", carrier, name))

    def spin_until(
        self, done: Callable[[], bool], timeout: float, alive: Sequence[subprocess.Popen] = ()
    ) -> bool:
        deadline = time.monotonic() + timeout
        while not done() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
            if any(p.poll() not in (None, 0) for p in alive):
                break
        return done()

    def wait_for_graph(
        self, carriers: Sequence[str], point_readers: int, command_readers: int, timeout: float
    ) -> bool:
        """Wait until each carrier's decision_point / deploy_command topics have their readers matched."""
        node = self.node

        def ready() -> bool:
            return all(
                node.count_publishers(f"/{c}/decision_point") >= 1
                and node.count_subscribers(f"/{c}/decision_point") >= point_readers
                and node.count_subscribers(f"/{c}/deploy_command") >= command_readers
                for c in carriers
            )

        return self.spin_until(ready, timeout)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
