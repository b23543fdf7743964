"""Regenerate alpha_slice_grid.npz: an OccupancyGrid-style map from a slice of the SubT Alpha scan.

    python test/data/make_alpha_grid.py SCAN.pcd.zip [OUT.npz]

SCAN is DARPA's Alpha course lower-floor survey scan
(Urban_Circuit_LowRes_Scan_alpha_LowerFloor.pcd.zip, subtchallenge/systems_urban_ground_truth).
The slice is the scan between z -6.8 and -5.8 (about 1.5 to 2.5 m above the lower floor near the
entrance): a 0.5 m cell holding a point is a wall. A carrier driving the first 16 m of the
shipped subt_alpha_r1 recording's path (its decision-point positions, WAYPOINTS) "maps" it as a
2D SLAM would: 720 rays every 0.5 m of path, 15 m range, cells crossed before a wall known free
(0), walls occupied (100), everything else unknown (-1). Saved: data (int8, rows along y as in
OccupancyGrid.data), resolution, origin (x, y) and the path, for test/ros/test_onboard_grid.py.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from marsupial_deploy_ros.subt.grid import load_scan

RES = 0.5
RANGE = 15.0
WAYPOINTS = np.array([[-0.1, 0.4], [2.8, 1.5], [4.5, 3.2], [6.8, 3.6], [9.3, 3.6], [11.5, 3.4], [14.0, 3.4]])


def along(waypoints: np.ndarray, step: float) -> np.ndarray:
    """Points every `step` m along a polyline (both ends included)."""
    seg = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    marks = np.append(np.arange(0.0, arc[-1], step), arc[-1])
    return np.stack([np.interp(marks, arc, waypoints[:, i]) for i in range(2)], axis=1)


def make(scan: Path) -> dict[str, np.ndarray]:
    points = load_scan(scan)
    wall = points[(points[:, 2] > -6.8) & (points[:, 2] < -5.8), :2]
    lo = np.floor(wall.min(axis=0) / RES) * RES - RES
    shape = np.floor((wall.max(axis=0) - lo) / RES).astype(int) + 3
    occupied = np.zeros(shape, dtype=bool)
    idx = np.floor((wall - lo) / RES).astype(int)
    occupied[idx[:, 0], idx[:, 1]] = True
    grid = np.full(shape, -1, dtype=np.int8)
    path = along(WAYPOINTS, 0.5)
    angles = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    steps = np.arange(0.0, RANGE, RES / 4)
    for pose in path:
        rays = pose + steps[None, :, None] * np.stack([np.cos(angles), np.sin(angles)], axis=1)[:, None, :]
        cells = np.floor((rays - lo) / RES).astype(int)
        inside = np.all((cells >= 0) & (cells < shape), axis=2)
        for ray, ok in zip(cells, inside, strict=True):
            for i, j in ray[ok]:
                if occupied[i, j]:
                    grid[i, j] = 100
                    break
                if grid[i, j] != 100:
                    grid[i, j] = 0
    # crop to the known part (+ 2 cells) so the fixture stays small
    known = np.argwhere(grid >= 0)
    a, b = np.maximum(known.min(axis=0) - 2, 0), known.max(axis=0) + 3
    grid = grid[a[0] : b[0], a[1] : b[1]]
    origin = lo + a * RES
    return {"data": grid.T.copy(), "resolution": np.float64(RES), "origin": origin, "path": path}


if __name__ == "__main__":
    out = Path(sys.argv[2]) if len(sys.argv) > 2 else Path(__file__).with_name("alpha_slice_grid.npz")
    np.savez_compressed(out, **make(Path(sys.argv[1])))
    print(f"wrote {out} ({out.stat().st_size} bytes)")
