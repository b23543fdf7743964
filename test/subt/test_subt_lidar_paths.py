"""Ray casting on hand cases, traversable floor and shortest paths on synthetic grids, waypoints."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.subt.errors import SubtError
from marsupial_deploy_ros.subt.grid import VoxelGrid, load_scan
from marsupial_deploy_ros.subt.lidar import LidarModel, RayCaster, rotation_z
from marsupial_deploy_ros.subt.paths import (
    build_floor_graph,
    load_waypoints,
    path_length,
    plan_path,
    resample,
)


def box_grid(shape=(40, 20, 12), res=0.25) -> VoxelGrid:
    occ = np.zeros(shape, dtype=bool)
    return VoxelGrid(origin=np.zeros(3), resolution=res, occupied=occ)


def test_ray_hits_a_wall_at_the_right_range():
    g = box_grid()
    g.occupied[30, :, :] = True  # wall at x in [7.5, 7.75)
    rc = RayCaster(g)
    origin = np.array([1.0, 2.5, 1.5])
    dirs = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [np.cos(0.3), np.sin(0.3), 0]])
    r = rc.cast(origin, dirs, max_range=20.0, step=0.05)
    assert r[0] == pytest.approx(6.5, abs=0.051)  # first sample inside the wall
    assert np.isinf(r[1]) and np.isinf(r[2])  # leaves the grid: no return
    assert r[3] == pytest.approx(6.5 / np.cos(0.3), abs=0.06)


def test_max_range_and_floor_returns():
    g = box_grid()
    g.occupied[:, :, 0] = True  # floor z in [0, 0.25)
    rc = RayCaster(g)
    origin = np.array([5.0, 2.5, 1.25])
    down = np.array([[0.0, 0.0, -1.0], [np.cos(-0.5), 0.0, np.sin(-0.5)]])
    r = rc.cast(origin, down, max_range=20.0, step=0.01)
    assert r[0] == pytest.approx(1.0, abs=0.011)
    assert r[1] == pytest.approx(1.0 / np.sin(0.5), abs=0.02)
    assert np.isinf(rc.cast(origin, down, max_range=0.5, step=0.01)).all()  # beyond max range


def test_scan_points_are_in_the_sensor_frame():
    g = box_grid()
    g.occupied[30, :, :] = True
    rc = RayCaster(g)
    model = LidarModel(horizontal=8, channels=1, vertical_fov_deg=0.0, max_range=20.0, step=0.01)
    origin = np.array([1.0, 2.5, 1.5])
    yaw = np.pi / 2  # sensor faces +y: the wall (at +x in the world) is at -y in the sensor frame
    pts = rc.scan(model, origin, yaw)
    world = pts @ rotation_z(yaw).T + origin
    hit_wall = np.abs(world[:, 0] - 7.5) < 0.02
    assert hit_wall.any()
    assert np.allclose(pts[hit_wall][:, 1], -6.5, atol=0.02)
    assert len(model.directions()) == 8
    assert np.allclose(np.linalg.norm(LidarModel().directions(), axis=1), 1.0)


def test_lidar_model_validation():
    with pytest.raises(SubtError, match=r"lidar\.channels"):
        LidarModel(channels=0)
    with pytest.raises(SubtError, match=r"lidar\.max_range"):
        LidarModel(max_range=-1)


def room_with_wall() -> VoxelGrid:
    """Floor at k=0, a wall across x = 2.5 m with a gap at y in [3.5, 4.5) m, 0.25 m voxels."""
    occ = np.zeros((24, 20, 12), dtype=bool)
    occ[:, :, 0] = True
    occ[10, :, :] = True
    occ[10, 14:18, 1:] = False  # doorway (floor stays)
    return VoxelGrid(origin=np.zeros(3), resolution=0.25, occupied=occ)


def test_path_avoids_the_wall_and_uses_the_doorway():
    g = room_with_wall()
    floor = build_floor_graph(g, clearance=0.75, radius=0.25, support=0.0)
    start = np.array([0.75, 0.75, 0.0])
    goal = np.array([5.0, 0.75, 0.25])
    path, ends = plan_path(floor, start, [goal])
    idx = g.index_of(path + np.array([0, 0, 0.01]))  # base positions sit on the floor surface
    assert not g.occupied[idx[:, 0], idx[:, 1], idx[:, 2]].any()  # never inside an obstacle
    through = path[np.abs(path[:, 0] - 2.625) < 0.2]
    assert len(through) and np.all((through[:, 1] > 3.5) & (through[:, 1] < 4.5))  # via the doorway
    # footprint (radius one cell): next to the wall only doorway cells are traversable
    at_wall = floor.cells[floor.cells[:, 0] == 10]
    beside = floor.cells[np.abs(floor.cells[:, 0] - 10) == 1]
    assert set(at_wall[:, 1].tolist()) == {15, 16}
    assert set(beside[:, 1].tolist()) == {14, 15, 16, 17}
    assert ends == [len(path) - 1]
    direct = np.linalg.norm(goal[:2] - path[0, :2])
    assert path_length(path) > direct + 3.0  # the detour through the doorway is longer


def test_unreachable_waypoint_snaps_within_the_start_component():
    g = room_with_wall()
    g.occupied[10, 14:18, 1:] = True  # close the doorway
    floor = build_floor_graph(g, clearance=0.75, radius=0.25, support=0.0)
    path, _ = plan_path(floor, np.array([0.75, 0.75, 0.0]), [np.array([5.0, 0.75, 0.25])])
    assert np.all(path[:, 0] < 2.5)  # stays on the start side (nearest reachable cell)


def test_resample_spacing():
    path = np.array([[0.0, 0, 0], [10.0, 0, 0], [10.0, 5.0, 0]])
    pts, arc = resample(path, 2.5)
    assert np.allclose(arc, np.arange(0, 15.01, 2.5))
    assert np.allclose(pts[4], [10.0, 0, 0]) and np.allclose(pts[-1], [10.0, 5.0, 0])


def test_waypoints_yaml(tmp_path):
    f = tmp_path / "w.yaml"
    f.write_text(
        "frame_id: darpa\nartifacts:\n  - type: vent\n    position: [1, 2, -6]\n"
        "  - type: gas\n    position: [3, 4, 1]\n"
    )
    wps = load_waypoints(f)
    assert [w.name for w in wps] == ["vent#0"] and np.allclose(wps[0].position, [1, 2, -6])
    assert len(load_waypoints(f, z_max=None)) == 2
    f.write_text("artifacts:\n  - type: vent\n    position: [1, 2]\n")
    with pytest.raises(SubtError, match=r"artifacts\[0\]\.position"):
        load_waypoints(f)
    with pytest.raises(SubtError, match="no such waypoints file"):
        load_waypoints(tmp_path / "missing.yaml")


def test_scan_formats(tmp_path):
    pts = np.array([[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]])
    ascii_pcd = tmp_path / "a.pcd"
    ascii_pcd.write_text(
        "VERSION 0.7\nFIELDS x y z i\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\n"
        "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n0 1 2 9\n3 4 5 9\n"
    )
    assert np.allclose(load_scan(ascii_pcd), pts)
    binary = tmp_path / "b.pcd"
    header = (
        "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\n"
        "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA binary\n"
    )
    binary.write_bytes(header.encode() + pts.astype("<f4").tobytes())
    assert np.allclose(load_scan(binary), pts)
    with pytest.raises(SubtError, match="no such file"):
        load_scan(tmp_path / "none.pcd")
    grid = VoxelGrid.from_points(pts, 0.5, padding=1)
    assert grid.occupied.sum() == 2
    assert np.all(grid.occupied[tuple(grid.index_of(pts).T)])


def test_the_lidar_model_has_upper_limits():
    """Beam counts and their product within MAX_RAYS, the range within MAX_RANGE (the CLI's limits)."""
    from marsupial_deploy_ros.subt.lidar import MAX_RANGE, MAX_RAYS

    LidarModel(horizontal=MAX_RAYS, channels=1, max_range=MAX_RANGE)
    with pytest.raises(SubtError, match=rf"^lidar\.channels: must be <= {MAX_RAYS}, got {MAX_RAYS + 1}$"):
        LidarModel(channels=MAX_RAYS + 1)
    with pytest.raises(SubtError, match=r"^lidar\.horizontal x lidar\.channels: 2048 azimuths x 1024 "):
        LidarModel(horizontal=2048, channels=1024)
    for bad in (MAX_RANGE * 1.001, float("inf"), float("nan"), 0.0):
        with pytest.raises(SubtError, match=r"^lidar\.max_range: must be in \(0, 1000\] m, got "):
            LidarModel(max_range=bad)
