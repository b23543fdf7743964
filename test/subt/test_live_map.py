"""The live knowledge map: same values as the offline counter's pre-sized map, growth, bound, 2D grids."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.subt.errors import SubtError
from marsupial_deploy_ros.subt.frontiers import FREE, OCCUPIED, UNKNOWN, KnowledgeMap, frontier_mask
from marsupial_deploy_ros.subt.grid import VoxelGrid
from marsupial_deploy_ros.subt.lidar import LidarModel, RayCaster, rotation_z
from marsupial_deploy_ros.subt.live_map import GridMap, GridRule, LiveMap

LIDAR = LidarModel(horizontal=36, channels=5, max_range=8.0, step=0.1)


def corridor() -> VoxelGrid:
    """A 30 x 4 x 3 m corridor (0.25 m voxels) with openings in the ceiling every 6 m."""
    occ = np.zeros((120, 16, 12), dtype=bool)
    occ[[0, -1], :, :] = True
    occ[:, [0, -1], :] = True
    occ[:, :, [0, -1]] = True
    for x in range(10, 120, 24):
        occ[x : x + 4, 6:10, -1] = False
    return VoxelGrid(origin=np.zeros(3), resolution=0.25, occupied=occ)


def drive(n: int = 25):
    """Poses (base, yaw) along the corridor and their sensor-frame scans."""
    caster = RayCaster(corridor())
    offset = np.array([0.0, 0.0, 0.6])
    out = []
    for i in range(n):
        base = np.array([1.0 + 1.1 * i, 2.0 + 0.2 * np.sin(i), 0.4])
        yaw = 0.3 * np.sin(0.5 * i)
        out.append((base, yaw, caster.scan(LIDAR, base + offset, yaw)))
    return out, offset


def test_live_map_equals_the_offline_pre_sized_map():
    scans, offset = drive()
    live = LiveMap(resolution=0.5, sensor_offset=tuple(offset), max_range=8.0)
    bases = np.array([b for b, _, _ in scans])
    reach = 8.0 + 0.6 + 1.0  # the offline counter's box: every pose +- (max range + sensor height + 1)
    offline = KnowledgeMap.covering(np.concatenate([bases - reach, bases + reach]), 0.5, margin=0.0)
    live_values, offline_values = [], []
    for base, yaw, local in scans:
        rot = rotation_z(yaw)
        assert live.integrate(base, rot, local)
        sensor = base + offset
        offline.integrate(sensor, local.astype(np.float64) @ rot.T + sensor)
        live_values.append(live.value(base))
        offline_values.append(offline.value(base))
    assert live_values == offline_values
    assert max(live_values) > 0
    assert live.cells < 3 * offline.cells  # grown in steps with a margin, not without bound


def test_extend_keeps_knowledge():
    km = KnowledgeMap(np.zeros(3), 0.5, (4, 4, 4))
    km.integrate(np.array([0.25, 0.25, 0.25]), np.array([[1.75, 0.25, 0.25]]))
    before = km.state()
    origin, shape = km.cells_to_cover(np.array([-1.0, -1.0, 0.0]), np.array([3.0, 2.0, 2.0]))
    km.extend(origin, shape)
    assert np.allclose(km.origin, [-1.0, -1.0, 0.0])
    shift = (2, 2, 0)
    grown = km.state()
    assert np.array_equal(grown[shift[0] : shift[0] + 4, shift[1] : shift[1] + 4, 0:4], before)
    assert (grown == UNKNOWN).sum() == grown.size - (before != UNKNOWN).sum()
    with pytest.raises(SubtError, match="contain"):
        km.extend(np.zeros(3), (2, 2, 2))


def test_a_scan_beyond_the_cell_limit_is_refused_and_changes_nothing():
    scans, offset = drive(3)
    live = LiveMap(resolution=0.5, sensor_offset=tuple(offset), max_range=8.0, max_cells=200_000)
    base, yaw, local = scans[0]
    assert live.integrate(base, rotation_z(yaw), local)
    cells, value = live.cells, live.value(base)
    assert not live.integrate(base + np.array([5000.0, 0.0, 0.0]), rotation_z(yaw), local)
    assert not live.integrate(np.array([np.nan, 0.0, 0.0]), rotation_z(yaw), local)
    assert live.refused == 2 and live.cells == cells and live.value(base) == value
    assert live.integrate(scans[1][0], rotation_z(scans[1][1]), scans[1][2])  # goes on afterwards


def test_live_map_rejects_bad_settings():
    with pytest.raises(SubtError, match="resolution"):
        LiveMap(resolution=0.0)
    with pytest.raises(SubtError, match="sensor_offset"):
        LiveMap(sensor_offset=(0.0, 1.0))  # type: ignore[arg-type]


def test_frontier_mask_is_four_neighbour_in_2d():
    state = np.full((3, 3), FREE, dtype=np.uint8)
    state[0, 0] = UNKNOWN
    mask = frontier_mask(np.pad(state, 1, constant_values=OCCUPIED))[1:-1, 1:-1]
    assert mask.tolist() == [[False, True, False], [True, False, False], [False, False, False]]


def occupancy(width: int = 20, height: int = 10) -> np.ndarray:
    """Rows of a nav_msgs/OccupancyGrid: known free left half, unknown right half, a wall row at the top."""
    grid = np.full((height, width), -1, dtype=np.int8)
    grid[:, :10] = 0
    grid[-1, :10] = 100
    grid[2, 3] = 50  # between the thresholds: unknown
    return grid


def test_grid_map_counts_free_cells_next_to_unknown():
    gm = GridMap(GridRule(free_threshold=25, occupied_threshold=65, radius=100.0))
    assert gm.value(np.zeros(3)) == 0 and not gm.ready
    gm.update(occupancy().reshape(-1), 20, 10, 0.5, (-1.0, -2.0, 0.0))
    # frontier: column 9 (rows 0..8) next to the unknown half; the 4 neighbours of the cell at
    # (row 2, col 3); the free cells on the grid's left/bottom edges (outside counts unknown)
    expected = np.zeros((10, 20), dtype=bool)
    expected[0:9, 9] = True
    expected[[1, 3, 2, 2], [3, 3, 2, 4]] = True
    expected[0:9, 0] = True
    expected[0, 0:10] = True
    assert gm.value(np.array([1.0, 0.0, 0.0])) == int(expected.sum())
    small = GridMap(GridRule(radius=0.6))
    small.update(occupancy().reshape(-1), 20, 10, 0.5, (-1.0, -2.0, 0.0))
    # cell centre of column 9 row 4 is at x = -1 + 4.75, y = -2 + 2.25; only it and its row neighbours
    assert small.value(np.array([3.75, 0.25, 0.0])) == 3
    assert gm.occupied(np.array([0.0, 2.8, 0.0])) and not gm.occupied(np.array([0.0, 0.0, 0.0]))
    assert not gm.occupied(np.array([100.0, 0.0, 0.0]))


def test_grid_map_origin_yaw_and_bad_input():
    gm = GridMap()
    grid = occupancy()
    gm.update(grid.reshape(-1), 20, 10, 0.5, (0.0, 0.0, np.pi / 2))
    # a quarter turn: grid x runs along world +y
    assert gm.occupied(np.array([-4.8, 2.0, 0.0]))
    with pytest.raises(SubtError, match="width"):
        gm.update(grid.reshape(-1)[:-1], 20, 10, 0.5, (0.0, 0.0, 0.0))
    with pytest.raises(SubtError, match="free_threshold"):
        GridRule(free_threshold=70, occupied_threshold=65)
