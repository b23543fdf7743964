"""Raw LiDAR bag round trip, the frontier counter, decision-point schedules and the frontier-counts CLI."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.cli import main
from marsupial_deploy_ros.io.bags import read_mission
from marsupial_deploy_ros.subt.bags import read_scans
from marsupial_deploy_ros.subt.counter import ValueTrack, by_distance, by_interval, count_frontiers
from marsupial_deploy_ros.subt.errors import SubtError
from marsupial_deploy_ros.subt.frontiers import KnowledgeMap
from marsupial_deploy_ros.subt.grid import VoxelGrid
from marsupial_deploy_ros.subt.lidar import LidarModel, RayCaster, rotation_z
from marsupial_deploy_ros.subt.pipeline import PipelineConfig, simulate_bag

LIDAR = LidarModel(horizontal=36, channels=5, max_range=8.0, step=0.1)


def closed_room() -> VoxelGrid:
    """A 10 x 5 x 3 m box (0.25 m voxels) with a 1 x 1 m hole in the ceiling at x = 7 m."""
    occ = np.zeros((40, 20, 12), dtype=bool)
    occ[[0, -1], :, :] = True
    occ[:, [0, -1], :] = True
    occ[:, :, [0, -1]] = True
    occ[26:30, 8:12, -1] = False
    return VoxelGrid(origin=np.zeros(3), resolution=0.25, occupied=occ)


@pytest.fixture(scope="module")
def raw_bag(tmp_path_factory):
    grid = closed_room()
    paths = {
        "a": np.array([[1.0, 2.5, 0.25], [8.0, 2.5, 0.25]]),
        "b": np.array([[8.0, 1.5, 0.25], [2.0, 1.5, 0.25]]),
    }
    config = PipelineConfig(
        lidar=LIDAR, scan_spacing=1.0, speed=0.5, start_offsets=(0.0, 10.0), close_walls=False
    )
    bag = tmp_path_factory.mktemp("raw") / "raw.mcap"
    streams = simulate_bag(grid, paths, config, bag)
    return grid, paths, config, bag, streams


def test_bag_round_trip_reproduces_the_returns(raw_bag):
    grid, _paths, config, bag, streams = raw_bag
    scans = list(read_scans(bag, streams, sensor_height=config.sensor_height))
    assert len(scans) == 8 + 7  # 7 m and 6 m paths, a scan every metre (both ends included)
    assert [s.stamp_ns for s in scans] == sorted(s.stamp_ns for s in scans)
    first = next(s for s in scans if s.carrier == "a")
    assert np.allclose(first.base, [1.0, 2.5, 0.25])
    caster = RayCaster(grid)
    # carrier a heads +x (yaw 0): recompute its first scan directly in the world frame
    local = caster.scan(LIDAR, first.sensor, 0.0)
    assert np.allclose(first.points, local @ rotation_z(0.0).T + first.sensor, atol=1e-4)
    # carrier b heads -x: its points, mapped to the world, lie on the room's walls/floor/ceiling
    b = next(s for s in scans if s.carrier == "b")
    ray = b.points - b.sensor
    nudged = b.points + 1e-3 * ray / np.linalg.norm(ray, axis=1)[:, None]  # float32 points on cell faces
    idx = grid.index_of(nudged)
    assert grid.occupied[tuple(np.clip(idx, 0, np.array(grid.shape) - 1).T)].all()


def test_counter_values_match_an_independent_replay(raw_bag):
    _grid, _paths, config, bag, streams = raw_bag
    tracks = count_frontiers(bag, streams, resolution=0.5, sensor_height=config.sensor_height, max_range=8.0)
    assert [t.carrier for t in tracks] == ["a", "b"]
    # replay carrier a by hand on a map of the same geometry
    scans = [s for s in read_scans(bag, streams, config.sensor_height) if s.carrier == "a"]
    odom = np.array([s.base for s in scans])
    km = KnowledgeMap.covering(np.concatenate([odom - 9.6, odom + 9.6]), 0.5, margin=0.0)
    expected = []
    for s in scans:
        km.integrate(s.sensor, s.points)
        expected.append(km.value(s.base))
    assert tracks[0].values.tolist() == expected
    # the ceiling hole is an opening above the robot: values rise when it comes into view
    assert tracks[0].values.max() > 0


def test_by_distance_and_by_interval():
    track = ValueTrack(
        "r1",
        stamps_ns=np.arange(11, dtype=np.int64) * 1_000_000_000 + 5_000_000_000,  # 5 s .. 15 s
        positions=np.stack([np.arange(11) * 1.25, np.zeros(11), np.zeros(11)], axis=1),
        values=np.arange(11, dtype=float) * 10,
    )
    single = by_distance(track, 2.5)
    assert single.values.tolist() == [[0, 20, 40, 60, 80, 100]]
    assert np.allclose(single.positions[0, :, 0], [0, 2.5, 5, 7.5, 10, 12.5])
    team = by_interval([track], interval=4.0, stages=5, start_ns=0)  # t = 4, 8, 12, 16, 20 s
    assert team.valid.tolist() == [[False, True, True, False, False]]  # before start / after end
    assert team.values[0, 1] == 30 and team.values[0, 2] == 70  # latest scan at or before t
    assert team.stamps_ns[0].tolist() == [4e9, 8e9, 12e9, 16e9, 20e9]
    with pytest.raises(SubtError, match="spacing"):
        by_distance(track, 0)


def test_frontier_counts_cli(raw_bag, tmp_path, capsys):
    _grid, _paths, _config, bag, _streams = raw_bag
    out = tmp_path / "points.mcap"
    scen = tmp_path / "points.yaml"
    code = main(
        [
            "frontier-counts",
            str(bag),
            "--cloud-topic",
            "/a/lidar/points",
            "--odom-topic",
            "/a/odom",
            "--out",
            str(out),
            "--spacing",
            "2",
            "--max-range",
            "8",
            "--scenario",
            str(scen),
        ]
    )
    assert code == 0
    mission = read_mission(out)
    assert mission.carriers == ("r1",) and mission.values.shape == (1, 4)  # 0, 2, 4, 6 m
    from marsupial_deploy_ros.io.specs import load_scenario

    s = load_scenario(scen)
    assert np.allclose(s.trials[0], mission.values)
    code = main(
        [
            "frontier-counts",
            str(bag),
            "--cloud-topic",
            "/a/lidar/points",
            "--odom-topic",
            "/a/odom",
            "--cloud-topic",
            "/b/lidar/points",
            "--odom-topic",
            "/b/odom",
            "--interval",
            "2",
            "--stages",
            "12",
            "--out",
            str(out),
            "--max-range",
            "8",
            "--start-ns",
            "0",
        ]
    )
    assert code == 0
    mission = read_mission(out)
    assert mission.carriers == ("r1", "r2")
    assert not mission.valid[1, :4].any() and mission.valid[1, 5]  # b starts at 10 s
    capsys.readouterr()
    code = main(
        ["frontier-counts", str(bag), "--cloud-topic", "/nope", "--odom-topic", "/a/odom", "--out", str(out)]
    )
    err = capsys.readouterr().err
    assert code == 2 and "/nope" in err and len(err.strip().splitlines()) == 1


def test_counter_refuses_a_map_too_large_for_memory(raw_bag):
    _grid, _paths, _config, bag, streams = raw_bag
    with pytest.raises(SubtError, match="counter-resolution"):
        count_frontiers(bag, streams, resolution=0.005)
