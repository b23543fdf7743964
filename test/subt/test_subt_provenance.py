"""Scenario headers name the inputs the pipeline was actually given."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from marsupial_deploy_ros.subt.frontiers import FrontierRule
from marsupial_deploy_ros.subt.lidar import LidarModel
from marsupial_deploy_ros.subt.pipeline import KNOWN_INPUTS, PipelineConfig, provenance, run


def room_scan(path: Path) -> Path:
    """Surface points of a closed 12 x 4 x 2.5 m room (floor at z = 0), every 0.1 m."""
    g = np.arange(0.0, 12.01, 0.1)
    h = np.arange(0.0, 4.01, 0.1)
    v = np.arange(0.0, 2.51, 0.1)
    faces = []
    for z in (0.0, 2.5):
        x, y = np.meshgrid(g, h)
        faces.append(np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1))
    for y in (0.0, 4.0):
        x, z = np.meshgrid(g, v)
        faces.append(np.stack([x.ravel(), np.full(x.size, y), z.ravel()], axis=1))
    for x in (0.0, 12.0):
        y, z = np.meshgrid(h, v)
        faces.append(np.stack([np.full(y.size, x), y.ravel(), z.ravel()], axis=1))
    np.save(path, np.concatenate(faces))
    return path


def test_scenario_header_names_the_actual_inputs(tmp_path):
    scan = room_scan(tmp_path / "room.npy")
    waypoints = tmp_path / "my_points.yaml"
    waypoints.write_text("artifacts:\n  - type: backpack\n    position: [10.0, 2.0, 0.5]\n")
    config = PipelineConfig(
        carriers=("r1",),
        start=(1.5, 2.0),
        lidar=LidarModel(horizontal=24, channels=3, max_range=6.0, step=0.1),
        rule=FrontierRule(radius=5.0),
        scan_spacing=2.0,
        speed=1.0,
        interval=2.0,
        stages=3,
        waypoint_z_max=None,
    )
    result = run(scan, waypoints, tmp_path / "out", config)
    headers = [f.read_text().split("\nname:")[0] for f in result.files if f.suffix == ".yaml"]
    assert len(headers) == 2
    for header in headers:
        assert "configuration 1" not in header and "DARPA" not in header
        assert "scan room.npy (sha256 " in header and "waypoints my_points.yaml (sha256 " in header


def test_known_inputs_are_recognised_by_content_not_name(tmp_path, monkeypatch):
    data = tmp_path / "alpha_artifacts_1.yaml"  # the published name, other content
    data.write_text("artifacts: []\n")
    scan = tmp_path / "s.npy"
    np.save(scan, np.zeros((1, 3)))
    assert "configuration 1" not in provenance(scan, data)
    import hashlib

    monkeypatch.setitem(KNOWN_INPUTS, hashlib.sha256(data.read_bytes()).hexdigest(), "config one")
    assert provenance(scan, data).endswith("; config one)")
