"""frontier_value_source played from a raw LiDAR recording publishes what `frontier-counts` computes
offline on it: same stages, validity, positions and values (one carrier by distance, a team by time)."""

from __future__ import annotations

import numpy as np
import pytest
from onboard_helpers import Listener, logs, player_command, raw_recording, source_command, start, stop

from marsupial_deploy_ros.cli import main as cli_main
from marsupial_deploy_ros.io.bags import read_decision_points

COMMON = {
    "max_range": 8.0,
    "sensor_z": 0.6,
    "resolution": 0.5,
    "command_wait": 0.0,
    "pending_scans": 500,
}

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def offline(bag, out, carriers, *extra):
    argv = ["frontier-counts", str(bag), "--out", str(out), "--max-range", "8", "--sensor-height", "0.6"]
    for c in carriers:
        argv += ["--cloud-topic", f"/{c}/lidar/points", "--odom-topic", f"/{c}/odom", "--carrier-id", c]
    assert cli_main([*argv, *extra]) == 0
    return read_decision_points(out)


def check_equal(got, expected):
    assert [p.stage for p in got] == [p.stage for p in expected]
    assert [p.valid for p in got] == [p.valid for p in expected]
    values = [p.value for p in got]
    assert np.array_equal(values, [p.value for p in expected], equal_nan=True), values
    assert np.allclose([p.position for p in got], [p.position for p in expected], atol=1e-9)


def run_sources(ros_context, ros_env, tmp_path, bag, params, expected):
    carriers = sorted(params)
    listener = Listener(ros_context, carriers, {})
    procs = [start(source_command(c, params[c]), ros_env, tmp_path / f"source_{c}.log") for c in carriers]
    try:
        assert listener.wait_for_graph(carriers, 1, 2, 60.0), logs(tmp_path)
        procs.append(start(player_command(bag, "--gap", "0.05"), ros_env, tmp_path / "player.log"))
        want = {c: sum(1 for p in expected if p.carrier_id == c) for c in carriers}
        done = listener.spin_until(
            lambda: all(len(listener.points[c]) >= want[c] for c in carriers), 180.0, procs
        )
        assert done, logs(tmp_path)
        listener.spin_until(lambda: False, 0.5)  # nothing more comes
    finally:
        stop(procs)
        listener.close()
    return listener, carriers


def test_one_carrier_by_distance_equals_frontier_counts(ros_context, ros_env, tmp_path):
    path = np.array([[1.0, 2.0, 0.4], [22.0, 2.0, 0.4], [22.0, 4.5, 0.4]])
    bag = raw_recording(tmp_path / "raw.mcap", {"r1": path})
    expected = offline(bag, tmp_path / "offline.mcap", ["r1"], "--spacing", "2.5", "--passengers", "3")
    assert len(expected) >= 8 and any(p.value > 0 for p in expected)
    params = {"r1": {**COMMON, "num_stages": len(expected), "spacing": 2.5, "passengers": 3}}
    listener, _ = run_sources(ros_context, ros_env, tmp_path, bag, params, expected)
    got = listener.points["r1"]
    check_equal(got, expected)
    assert {p.passengers_remaining for p in got} == {3}


def test_team_by_interval_equals_frontier_counts(ros_context, ros_env, tmp_path):
    paths = {
        "r1": np.array([[1.0, 1.5, 0.4], [20.0, 1.5, 0.4]]),
        "r2": np.array([[2.0, 3.0, 0.4], [16.0, 3.0, 0.4], [16.0, 5.0, 0.4]]),
        "r3": np.array([[28.0, 4.5, 0.4], [12.0, 4.5, 0.4]]),
    }
    bag = raw_recording(tmp_path / "raw.mcap", paths, offsets=(0.0, 3.0, 6.0))
    stages, interval = 12, 2.0
    expected = offline(
        bag,
        tmp_path / "offline.mcap",
        list(paths),
        "--interval",
        str(interval),
        "--stages",
        str(stages),
        "--start-ns",
        "1",
        "--passengers",
        "2",
    )
    valid = np.array([p.valid for p in expected]).reshape(3, stages)
    assert valid.any(axis=1).all() and not valid.all()  # staggered: invalid before the start, after the end
    params = {
        c: {
            **COMMON,
            "stage_rule": "interval",
            "interval": interval,
            "num_stages": stages,
            "mission_start": 1,
            "stage_deadline": 5.0,
            "passengers": 2,
        }
        for c in paths
    }
    listener, carriers = run_sources(ros_context, ros_env, tmp_path, bag, params, expected)
    for c in carriers:
        check_equal(listener.points[c], [p for p in expected if p.carrier_id == c])
