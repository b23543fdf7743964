"""A junk flood into a deploy_planner process: every real point decided, every passenger deployed,
the log bounded (bench/flood.py measures the rate)."""

from __future__ import annotations

import importlib.util
import os
import re
from collections import Counter
from pathlib import Path

import pytest

from marsupial_deploy_ros.mission.coordinator import REPORT_BURST, REPORT_PERIOD

pytestmark = pytest.mark.ros

BENCH = Path(__file__).resolve().parents[2] / "bench" / "flood.py"


def _flood_module():
    spec = importlib.util.spec_from_file_location("flood_bench", BENCH)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_a_seeded_junk_flood_loses_no_real_point(ros_domain, tmp_path) -> None:
    flood = _flood_module()
    r = flood.run(carriers=2, stages=10, passengers=2, junk=5000, seed=0, workdir=tmp_path)
    log = (tmp_path / "planner.log").read_text(errors="replace")
    assert r["junk"] == 5000 and r["real"] == 20
    assert r["decided"] == 20, (r, log[-2000:])  # every real point decided ...
    assert r["every_passenger"], r  # ... and every passenger deployed
    assert r["counters"].get("timeouts") == 0, r  # by the real points, not by stage_timeout
    assert r["planner_rc"] == 0, log[-2000:]
    assert "Traceback" not in log
    # reports are bounded per (carrier, field): at most REPORT_BURST in each REPORT_PERIOD of the
    # planner's life, however long a loaded machine makes that life; every other line is a decision
    stamps = [float(t) for t in re.findall(r"^\[[A-Z]+\] \[(\d+\.\d+)\]", log, re.M)]
    windows = (max(stamps) - min(stamps)) / REPORT_PERIOD + 2
    report = r"^\[[A-Z]+\] \[[\d.]+\] \[deploy_planner\]: carrier '([^']*)' (\w+):"
    reports = Counter(re.findall(report, log, re.M))
    assert reports and max(reports.values()) <= REPORT_BURST * windows, (reports, windows)
    assert r["log_lines"] - sum(reports.values()) <= 3 * (r["real"] + r["resent"]) + 5, r["log_lines"]


def test_the_node_keeps_nothing_per_rejected_point(ros_context) -> None:
    """Points with distinct stages outside the mission leave no marker state, and re-sent commands
    for decided stages are kept in a bounded history."""
    from marsupial_deploy_msgs.msg import DecisionPoint

    from marsupial_deploy_ros.nodes.deploy_planner import PUBLISHED_KEPT, DeployPlanner

    params = {"carrier_ids": ["a"], "passengers": [1], "num_stages": 3, "algorithm": "ssap"}
    planner = DeployPlanner(params, context=ros_context)
    try:
        for stage in range(10, 20_010):  # distinct, beyond the mission
            planner._on_point("a", DecisionPoint(carrier_id="a", stage=stage, valid=True, value=1.0))
        assert len(planner._points) == 0
        planner._on_point("a", DecisionPoint(carrier_id="a", stage=0, valid=True, value=1.0))
        assert len(planner._points) == 1
        assert planner.published.maxlen == PUBLISHED_KEPT
    finally:
        planner.destroy_node()


def test_the_flood_tool_keeps_dds_on_this_host(monkeypatch) -> None:
    # Whatever the caller's environment says, the tool's own rclpy context discovers on loopback only.
    flood = _flood_module()
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    seen = {}

    def stop(*_args, **_kwargs):
        seen["range"] = os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"]
        raise SystemExit(0)

    monkeypatch.setattr(flood, "run", stop)
    with pytest.raises(SystemExit):
        flood.main([])
    assert seen["range"] == "LOCALHOST"
