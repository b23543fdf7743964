"""Scan throughput of frontier_value_source's map: decode + integrate + recount per LiDAR scan.

    .venv/bin/python bench/scan_throughput.py                      # SubT Alpha if ../shared/subt has it
    .venv/bin/python bench/scan_throughput.py --scan SCAN.pcd.zip --scans 40

A carrier drives the first metres of the shipped subt_alpha_r1 recording's path through the
voxelised SubT Alpha survey scan (or, without the scan, a synthetic corridor); at every scan the
simulated LiDAR of the shipped recordings (360 azimuths x 32 channels = 11,520 rays, 20 m) is
cast, packed as a PointCloud2 message, and timed through what the node does per scan: decode
the cloud (subt.bags.cloud_points), integrate it (subt.live_map.LiveMap: ray-crossed cells free,
returns occupied, box grown as needed) and recount the frontier value at the carrier. Printed:
per-scan times (median, p90, max, first scan with the map's first allocation), rays and returns
per scan, the map size, and the ratio to the shipped recordings' scan period (scan_spacing /
speed of subt.pipeline.PipelineConfig). Exit 0 when the p90 is below that period.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from scipy import ndimage

from marsupial_deploy_ros.subt.bags import cloud_message, cloud_points
from marsupial_deploy_ros.subt.grid import VoxelGrid, load_scan
from marsupial_deploy_ros.subt.lidar import LidarModel, RayCaster, rotation_z
from marsupial_deploy_ros.subt.live_map import LiveMap
from marsupial_deploy_ros.subt.pipeline import PipelineConfig

REPO = Path(__file__).resolve().parents[1]
ALPHA = REPO.parent / "shared" / "subt" / "Urban_Circuit_LowRes_Scan_alpha_LowerFloor.pcd.zip"
# the first decision-point positions of the shipped subt_alpha_r1 recording (lower floor)
ALPHA_PATH = np.array(
    [
        [-0.1, 0.4, -7.2],
        [2.8, 1.5, -8.2],
        [4.5, 3.2, -7.9],
        [6.8, 3.6, -7.8],
        [9.3, 3.6, -7.8],
        [11.5, 3.4, -8.0],
        [14.0, 3.4, -8.0],
    ]
)


def corridor() -> tuple[VoxelGrid, np.ndarray]:
    """A 60 x 6 x 4 m corridor (0.25 m voxels) with side openings, and a path along it."""
    occ = np.zeros((240, 24, 16), dtype=bool)
    occ[[0, -1], :, :] = True
    occ[:, [0, -1], :] = True
    occ[:, :, [0, -1]] = True
    for x in range(20, 240, 40):
        occ[x : x + 8, 0, 2:10] = False
    return VoxelGrid(np.zeros(3), 0.25, occ), np.array([[2.0, 3.0, 0.5], [40.0, 3.0, 0.5]])


def along(path: np.ndarray, step: float, count: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    marks = np.minimum(np.arange(count) * step, arc[-1])
    return np.stack([np.interp(marks, arc, path[:, i]) for i in range(3)], axis=1)


def rclpy_cloud(points: np.ndarray):
    """A sensor_msgs/PointCloud2 as the node receives it (rclpy), or a stand-in without ROS."""
    d = cloud_message(points, 1, "lidar")
    try:
        from sensor_msgs.msg import PointCloud2, PointField
    except ImportError:
        fields = [SimpleNamespace(**f) for f in d["fields"]]
        return SimpleNamespace(**{**d, "fields": fields, "data": bytes(d["data"])})
    msg = PointCloud2()
    msg.height, msg.width = d["height"], d["width"]
    msg.fields = [
        PointField(name=f["name"], offset=f["offset"], datatype=f["datatype"], count=1) for f in d["fields"]
    ]
    msg.point_step, msg.row_step, msg.is_dense = d["point_step"], d["row_step"], True
    msg.data = bytes(d["data"])
    return msg


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="scan_throughput", description=__doc__.splitlines()[0])
    parser.add_argument("--scan", type=Path, help="survey scan (default: ../shared/subt Alpha if present)")
    parser.add_argument("--scans", type=int, default=13, help="scans to time (13: 16 m of path)")
    args = parser.parse_args(argv)
    config = PipelineConfig()
    lidar = LidarModel(horizontal=360, channels=32, max_range=20.0)
    period = config.scan_spacing / config.speed
    scan = args.scan or (ALPHA if ALPHA.exists() else None)
    if scan is not None:
        grid = VoxelGrid.from_points(load_scan(scan), config.resolution)
        if config.close_walls:  # as the pipeline's simulated LiDAR: sparse walls stop rays
            grid = replace(grid, occupied=ndimage.binary_dilation(grid.occupied))
        path, world = ALPHA_PATH, f"SubT Alpha ({scan.name}, {config.resolution} m voxels)"
    else:
        grid, path = corridor()
        world = "synthetic corridor (no survey scan found)"
    caster = RayCaster(grid)
    live = LiveMap(config.counter_resolution, config.rule, (0.0, 0.0, config.sensor_height), lidar.max_range)
    poses = along(path, config.scan_spacing, args.scans)
    decode, integrate, count, total, returns = [], [], [], [], []
    for i, base in enumerate(poses):
        nxt = poses[min(i + 1, len(poses) - 1)] - poses[max(i - 1, 0)]
        yaw = float(np.arctan2(nxt[1], nxt[0]))
        local = caster.scan(lidar, base + np.array([0.0, 0.0, config.sensor_height]), yaw)
        msg = rclpy_cloud(local)
        t0 = time.perf_counter()
        pts = cloud_points(msg, "lidar/points")
        t1 = time.perf_counter()
        live.integrate(base, rotation_z(yaw), pts)
        t2 = time.perf_counter()
        live.value(base)
        t3 = time.perf_counter()
        decode.append(t1 - t0)
        integrate.append(t2 - t1)
        count.append(t3 - t2)
        total.append(t3 - t0)
        returns.append(len(pts))

    def fmt(xs: list[float]) -> str:
        a = np.asarray(xs[1:] or xs) * 1e3
        return f"median {np.median(a):.1f} ms, p90 {np.percentile(a, 90):.1f} ms, max {a.max():.1f} ms"

    rays = lidar.horizontal * lidar.channels
    p90 = float(np.percentile(np.asarray(total[1:] or total), 90))
    print(f"world: {world}; {len(poses)} scans every {config.scan_spacing} m; {rays} rays per scan")
    print(f"returns per scan: median {int(np.median(returns))}, max {max(returns)}")
    print(f"decode   {fmt(decode)}")
    print(f"integrate {fmt(integrate)}")
    print(f"recount  {fmt(count)}")
    print(f"per scan {fmt(total)} (first scan, map allocation included: {total[0] * 1e3:.1f} ms)")
    print(f"map: {live.cells} cells of {live.resolution} m after {live.scans} scans")
    print(
        f"shipped recording's scan period {period:.2f} s (scan_spacing {config.scan_spacing} m / speed "
        f"{config.speed} m/s): p90 per scan is {p90 / period * 100:.2f}% of it"
    )
    return 0 if p90 < period else 1


if __name__ == "__main__":
    sys.exit(main())
