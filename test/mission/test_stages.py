"""A carrier's own stages: route points, arrival, skips, route changes, and the counter's rules."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.mission.stages import StageRule, StageSettings, StageTracker, route_points
from marsupial_deploy_ros.subt.counter import ValueTrack, by_distance, by_interval

ROUTE = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0]])


def value_of(p: np.ndarray) -> float:
    return float(round(p[0] + 100 * p[1]))


def never(_p: np.ndarray) -> bool:
    return False


def test_route_points_every_spacing_from_the_start():
    pts, arcs = route_points(ROUTE, 4.0)
    assert arcs.tolist() == [0.0, 4.0, 8.0, 12.0, 16.0, 20.0]
    assert np.allclose(pts[3], [10.0, 2.0, 0.0]) and np.allclose(pts[-1], [10.0, 10.0, 0.0])


def route_tracker(**kw) -> StageTracker:
    return StageTracker(StageSettings(rule=StageRule.ROUTE, spacing=4.0, arrival_radius=1.0, **kw))


def test_route_stages_are_reached_by_radius_or_by_passing():
    tr = route_tracker()
    tr.set_route(ROUTE)
    assert tr.num_stages == 6
    got = []
    for x in np.arange(0.0, 10.01, 0.5):
        got += tr.update(np.array([x, 0.3, 0.0]), int(x * 1e9), x, value_of, never)
    assert [p.stage for p in got] == [0, 1, 2]
    assert all(p.valid for p in got) and got[1].position == (4.0, 0.0, 0.0)
    # the value is taken at the point, on the map as known when it was reached
    assert got[1].value == value_of(np.array([4.0, 0.0, 0.0]))
    # cut the corner: stage 3 at (10, 2) is passed along the route at y = 2.5
    got = tr.update(np.array([9.0, 2.5, 0.0]), 11, 11.0, value_of, never)
    assert [p.stage for p in got] == [3]


def test_a_stage_reached_early_waits_for_the_skipped_one_then_it_is_invalid():
    tr = route_tracker(stage_deadline=5.0, route_tolerance=0.5)
    tr.set_route(ROUTE)
    assert [p.stage for p in tr.update(np.zeros(3), 0, 0.0, value_of, never)] == [0]
    # off the route (no progress), but within radius of stage 2's point
    assert tr.update(np.array([8.0, 0.9, 0.0]), 1, 1.0, value_of, never) == []
    assert tr.tick(5.9, 2) == []
    late = tr.tick(6.1, 3)
    assert [(p.stage, p.valid) for p in late] == [(1, False), (2, True)]
    assert "skipped" in late[0].note and late[1].value == value_of(np.array([8.0, 0.0, 0.0]))


def test_occupied_points_are_invalid():
    tr = route_tracker()
    tr.set_route(ROUTE)
    got = tr.update(np.zeros(3), 0, 0.0, value_of, lambda p: True)
    assert got[0].stage == 0 and not got[0].valid and got[0].note == "occupied"


def test_shorter_route_cuts_stages_longer_route_warns():
    tr = route_tracker()
    tr.set_route(ROUTE)
    tr.drain_notes()
    tr.update(np.zeros(3), 0, 0.0, value_of, never)
    tr.set_route(ROUTE[:2])  # 10 m: points at 0, 4, 8
    assert any("cut off" in n for n in tr.drain_notes())
    got = []
    for x in np.arange(0.0, 10.01, 0.5):
        got += tr.update(np.array([x, 0.0, 0.0]), 1, x, value_of, never)
    assert [(p.stage, p.valid) for p in got] == [(1, True), (2, True), (3, False), (4, False), (5, False)]
    assert tr.finished
    tr2 = route_tracker()
    tr2.set_route(ROUTE[:2])
    tr2.set_route(ROUTE)
    assert tr2.num_stages == 3 and any("fixed" in n for n in tr2.drain_notes())


def test_route_after_distance_stages_is_ignored_and_bad_routes_warn():
    tr = StageTracker(StageSettings(spacing=1.0, num_stages=3))
    tr.update(np.zeros(3), 0, 0.0, value_of, never)
    tr.set_route(ROUTE)
    tr.set_route(np.zeros((0, 3)))
    notes = tr.drain_notes()
    assert tr.rule is StageRule.DISTANCE and len(notes) == 2


def track(seed: int = 0) -> ValueTrack:
    rng = np.random.default_rng(seed)
    steps = rng.choice([0.0, 0.8, 1.25, 2.6], size=(40, 1)) * np.array([[1.0, 0.0, 0.0]])
    pos = np.cumsum(steps, axis=0)
    stamps = (np.cumsum(rng.integers(1, 4, 40)) * 10**9 + 5 * 10**9).astype(np.int64)
    return ValueTrack("r1", stamps, pos, rng.integers(0, 40, 40).astype(float))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_distance_rule_equals_the_offline_schedule(seed):
    tr = track(seed)
    offline = by_distance(tr, 2.5)
    n = offline.values.shape[1]
    live = StageTracker(StageSettings(spacing=2.5, num_stages=n))
    values = iter(tr.values)
    got = []
    for p, s in zip(tr.positions, tr.stamps_ns, strict=True):
        v = next(values)
        got += live.update(p, int(s), 0.0, lambda _p, v=v: v, never)
    assert [g.stage for g in got] == list(range(n))
    assert [g.value for g in got] == offline.values[0].tolist()
    assert np.allclose([g.position for g in got], offline.positions[0])


@pytest.mark.parametrize("seed", [0, 3])
def test_interval_rule_equals_the_offline_schedule(seed):
    tr = track(seed)
    start = int(tr.stamps_ns[0]) - 4 * 10**9
    offline = by_interval([tr], 3.0, 40, start)
    live = StageTracker(
        StageSettings(
            rule=StageRule.INTERVAL, interval=3.0, num_stages=40, start_ns=start, stage_deadline=1.0
        )
    )
    got = []
    for p, s, v in zip(tr.positions, tr.stamps_ns, tr.values, strict=True):
        got += live.before_update(int(s), p)
        got += live.update(p, int(s), 0.0, lambda _p, v=v: v, never)
    got += live.tick(0.0, int(tr.stamps_ns[-1]) + 10**12)
    assert [g.stage for g in got] == list(range(40)) and live.finished
    assert [g.valid for g in got] == offline.valid[0].tolist()
    assert np.array_equal([g.value for g in got], offline.values[0], equal_nan=True)
    assert np.allclose([g.position for g in got], offline.positions[0])
    assert [g.stamp_ns for g in got] == offline.stamps_ns[0].tolist()


def test_settings_name_the_bad_field():
    with pytest.raises(MissionError, match="spacing"):
        StageSettings(spacing=0.0)
    with pytest.raises(MissionError, match="num_stages"):
        StageSettings(num_stages=0)
    with pytest.raises(MissionError, match="stage_deadline"):
        StageSettings(stage_deadline=-1.0)
