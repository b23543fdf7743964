"""A carrier reporting more passengers aboard than the planner counts (a failed or skipped release)."""

from __future__ import annotations

import json

import numpy as np
from mission_helpers import make_config, point

from marsupial_deploy_ros.mission.coordinator import Coordinator


def reports(coord: Coordinator, field: str) -> list:
    return [r for r in coord.drain_reports() if r.field == field]


def test_a_larger_reported_count_is_the_truth_and_is_planned_with(tmp_path) -> None:
    path = tmp_path / "journal.jsonl"
    cfg = make_config(carrier_ids=["c0"], passengers=2, num_stages=4, trust_carrier_counts=True)
    coord = Coordinator(cfg, journal_path=str(path))
    (cmd,) = coord.on_point(point("c0", 0, 1000.0, remaining=2), 0.0)
    assert cmd.deploy and int(coord.remaining[0]) == 1
    coord.drain_reports()
    # the release failed: the carrier still carries both
    coord.on_point(point("c0", 1, 0.0, remaining=2), 1.0)
    (rep,) = reports(coord, "passengers_remaining")
    assert "stage(s) 0 did not happen" in rep.message and "planning with 2 aboard" in rep.message
    assert not coord.deployments[0, 0] and coord.status()["counters"]["returned"] == 1
    # both are forced out at the last two stages: never more than aboard, never after the last stage
    (c2,) = coord.on_point(point("c0", 2, 0.0, remaining=2), 2.0)
    (c3,) = coord.on_point(point("c0", 3, 0.0, remaining=1), 3.0)
    assert c2.deploy and c3.deploy and coord.deployments.sum() == 2 and int(coord.remaining[0]) == 0
    lines = [json.loads(x) for x in path.read_text().splitlines()]
    assert lines[2]["returned"] == [[0]] and "returned" not in lines[1]
    coord.close()
    # a restart recovers the corrected count from the journal
    again = Coordinator(cfg, journal_path=str(path))
    assert np.array_equal(again.deployments, coord.deployments) and again.finished


def test_a_report_above_the_payload_is_capped_and_named() -> None:
    coord = Coordinator(
        make_config(carrier_ids=["c0"], passengers=1, num_stages=3, trust_carrier_counts=True)
    )
    coord.on_point(point("c0", 0, 1000.0), 0.0)
    coord.drain_reports()
    coord.on_point(point("c0", 1, 0.0, remaining=5), 1.0)
    got = reports(coord, "passengers_remaining")
    assert any("more than its 1 passengers" in r.message for r in got)
    assert int(coord.remaining[0]) == 1 and coord.deployments.sum() == 0
    (cmd,) = coord.on_point(point("c0", 2, 0.0, remaining=1), 2.0)
    assert cmd.deploy and coord.deployments.sum() == 1  # the last valid stage; payload never exceeded


def test_a_smaller_report_still_leaves_the_planners_count() -> None:
    coord = Coordinator(
        make_config(carrier_ids=["c0"], passengers=2, num_stages=4, trust_carrier_counts=True)
    )
    (cmd,) = coord.on_point(point("c0", 0, 0.0, remaining=1), 0.0)
    assert not cmd.deploy and int(coord.remaining[0]) == 2 and coord.status()["counters"]["returned"] == 0


def test_without_trust_a_recording_s_constant_count_changes_nothing() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0"], passengers=1, num_stages=3))
    (cmd,) = coord.on_point(point("c0", 0, 1000.0, remaining=1), 0.0)
    assert cmd.deploy
    coord.on_point(point("c0", 1, 1000.0, remaining=1), 1.0)  # a recording: the count never moves
    assert coord.deployments.sum() == 1 and coord.status()["counters"]["returned"] == 0
