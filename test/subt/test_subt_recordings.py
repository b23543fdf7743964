"""Shipped SubT recordings (readable, companion scenarios agree) and a cut-down regeneration from
../shared/subt (skipped when that data is absent)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from marsupial_deploy_ros.io.bags import read_decision_points, read_mission
from marsupial_deploy_ros.io.specs import load_scenario
from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.subt.frontiers import FrontierRule
from marsupial_deploy_ros.subt.lidar import LidarModel
from marsupial_deploy_ros.subt.pipeline import PipelineConfig, run

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "marsupial_deploy_ros" / "data"
SCENARIOS = ROOT / "config" / "scenarios"
SHARED = ROOT.parent / "shared" / "subt"
SCAN = SHARED / "Urban_Circuit_LowRes_Scan_alpha_LowerFloor.pcd.zip"
ARTIFACTS = SHARED / "alpha_artifacts_1.yaml"


def _check_pair(mcap: Path, scenario: Path) -> tuple:
    mission = read_mission(mcap)
    scen = load_scenario(scenario)
    assert scen.problem.carriers == mission.carriers
    assert scen.problem.stages == mission.values.shape[1]
    assert np.array_equal(scen.problem.valid, mission.valid)
    assert np.allclose(scen.trials[0], mission.values, equal_nan=True)
    ok = mission.valid
    assert np.allclose(scen.positions[ok], mission.positions[ok], atol=1e-3)
    return mission, scen


@pytest.mark.parametrize("name", ["r1", "r2", "r3"])
def test_shipped_one_carrier_recordings(name):
    mission, _ = _check_pair(DATA / f"subt_alpha_{name}.mcap", SCENARIOS / f"subt_alpha_{name}.yaml")
    assert mission.carriers == (name,) and mission.valid.all()
    assert np.all(mission.values >= 0) and np.all(mission.values == np.round(mission.values))
    steps = np.linalg.norm(np.diff(mission.positions[0], axis=0), axis=1)
    # a point at the first scan (every 1.25 m) past each 2.5 m of odometry path
    assert np.all(steps <= 2.5 + 1.25 + 1e-6) and abs(np.median(steps) - 2.5) < 0.05
    assert np.all(np.diff(mission.stamps_ns[0]) > 0)
    records = read_decision_points(DATA / f"subt_alpha_{name}.mcap")
    assert {r.passengers_remaining for r in records} == {3}


def test_shipped_team_recording_uses_the_30m_rule():
    mission, scen = _check_pair(DATA / "subt_alpha_team.mcap", SCENARIOS / "subt_alpha_team.yaml")
    assert mission.carriers == ("r1", "r2", "r3") and mission.values.shape == (3, 19)
    # staggered starts: later carriers are invalid at the first stages
    first_valid = [int(np.argmax(v)) for v in mission.valid]
    assert first_valid == sorted(first_valid) and first_valid[-1] > 0
    assert np.all(np.diff(mission.stamps_ns[0]) == 100_000_000_000)  # 100 s stages
    expected = Conflicts.from_positions(mission.positions, 30.0, mission.valid)
    assert np.array_equal(scen.problem.conflicts.adjacency, expected.adjacency)
    assert expected.adjacency.any()


@pytest.fixture(scope="module")
def cut_down(tmp_path_factory):
    if not SCAN.exists() or not ARTIFACTS.exists():
        pytest.skip(f"SubT Alpha data not present at {SHARED} (needs the DARPA scan zip and artifact YAML)")
    folder = tmp_path_factory.mktemp("subt")
    waypoints = folder / "two.yaml"
    waypoints.write_text(
        "artifacts:\n  - type: vent\n    position: [15.045, 2.048, -6.212]\n"
        "  - type: survivor\n    position: [-14.682, 0.715, -7.829]\n"
    )
    config = PipelineConfig(
        carriers=("r1", "r2"),
        lidar=LidarModel(horizontal=90, channels=9, max_range=12.0, step=0.125),
        rule=FrontierRule(radius=10.0),
        scan_spacing=2.5,
        speed=0.5,
        start_offsets=(0.0, 40.0),
        interval=20.0,
        stages=8,
    )
    runs = [run(SCAN, waypoints, folder / f"run{i}", config) for i in range(2)]
    return folder, config, runs


def test_cut_down_regeneration_is_deterministic_and_readable(cut_down):
    folder, config, (first, second) = cut_down
    for carrier in ("r1", "r2"):
        a = read_mission(folder / "run0" / f"subt_alpha_{carrier}.mcap")
        b = read_mission(folder / "run1" / f"subt_alpha_{carrier}.mcap")
        assert np.array_equal(a.values, b.values) and np.array_equal(a.positions, b.positions)
        _check_pair(
            folder / "run0" / f"subt_alpha_{carrier}.mcap", folder / "run0" / f"subt_alpha_{carrier}.yaml"
        )
        # the carrier drives on the lower floor (floor near z = -8.5)
        assert np.all(a.positions[0][:, 2] < -6.5)
        assert np.any(a.values > 0)
    team, _ = _check_pair(folder / "run0" / "subt_alpha_team.mcap", folder / "run0" / "subt_alpha_team.yaml")
    assert team.values.shape == (2, config.stages)
    assert not team.valid[1, 0]  # r2 starts 40 s after r1: not yet moving at t = 20 s
    assert first.raw_bag is None  # the raw bag was a temporary file
    # r1 visits the waypoints in file order, r2 in reverse: different paths, same start
    assert np.allclose(first.paths["r1"][0], first.paths["r2"][0])
    assert not np.allclose(
        first.paths["r1"][len(first.paths["r1"]) // 3], first.paths["r2"][len(first.paths["r2"]) // 3]
    )
    assert second.timings.keys() == first.timings.keys()


def test_subt_recordings_cli_small(tmp_path, capsys):
    if not SCAN.exists() or not ARTIFACTS.exists():
        pytest.skip(f"SubT Alpha data not present at {SHARED} (needs the DARPA scan zip and artifact YAML)")
    from marsupial_deploy_ros.cli import main

    out = tmp_path / "rec"
    code = main(
        [
            "subt-recordings",
            "--scan",
            str(SCAN),
            "--waypoints",
            str(ARTIFACTS),
            "--out",
            str(out),
            "--carriers",
            "2",
            "--channels",
            "5",
            "--horizontal",
            "60",
            "--scan-spacing",
            "5",
            "--spacing",
            "5",
            "--max-range",
            "10",
            "--stages",
            "6",
            "--interval",
            "300",
            "--raw-bag",
            str(tmp_path / "raw.mcap"),
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert "team overlaps (30 m rule)" in text and "peak memory" in text
    assert (tmp_path / "raw.mcap").exists()  # kept on request
    team = read_mission(out / "subt_alpha_team.mcap")
    assert team.carriers == ("r1", "r2") and team.values.shape == (2, 6)
    # the kept raw bag is a valid input of frontier-counts
    code = main(
        [
            "frontier-counts",
            str(tmp_path / "raw.mcap"),
            "--cloud-topic",
            "/r1/lidar/points",
            "--odom-topic",
            "/r1/odom",
            "--out",
            str(tmp_path / "again.mcap"),
            "--spacing",
            "5",
            "--max-range",
            "10",
        ]
    )
    assert code == 0
    again = read_mission(tmp_path / "again.mcap")
    single = read_mission(out / "subt_alpha_r1.mcap")
    assert np.array_equal(again.values, single.values)  # same counter, same points
    bad = tmp_path / "bad.yaml"
    bad.write_text("artifacts: 3\n")
    capsys.readouterr()
    code = main(["subt-recordings", "--scan", str(SCAN), "--waypoints", str(bad), "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2 and "waypoints" in err and len(err.strip().splitlines()) == 1
