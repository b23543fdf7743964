"""Coordinator: stage aggregation, decisions, bad points, timeouts and rejoin (no ROS)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mission_helpers import feed_mission, feed_stage, make_config, point
from scipy import stats

from marsupial_deploy_ros.mission.coordinator import Coordinator, PointIn


def ssap_single_thresholds(lam: float, stages: int) -> list[float]:
    """v_n = E[max(X, v_{n-1})], v_1 = E[X] for one passenger (independent of planning/ssap.py)."""
    k = np.arange(0, int(lam * 10 + 60))
    pmf = stats.poisson.pmf(k, lam)
    v = [math.nan, float(np.dot(k, pmf))]
    for _ in range(2, stages + 1):
        v.append(float(np.dot(np.maximum(k, v[-1]), pmf)))
    return v


@pytest.mark.parametrize("values", [[3, 9, 2, 8, 1], [1, 2, 3, 4, 0], [7, 7, 7, 7, 7], [0, 0, 0, 0, 0]])
def test_single_carrier_follows_the_ssap_rule(values) -> None:
    cfg = make_config(carrier_ids=["c0"], passengers=1, num_stages=5)
    coord = Coordinator(cfg)
    v = ssap_single_thresholds(4.0, 5)
    expected = None
    for j, x in enumerate(values):
        n = 5 - j
        if expected is None and (n == 1 or x > v[n - 1]):
            expected = j
    commands = feed_mission(coord, np.array([values], dtype=float))
    assert len(commands) == 5 and coord.finished
    deployed = [c.stage for c in commands if c.deploy]
    assert deployed == [expected]
    for cmd in commands[: expected + 1]:
        n = 5 - cmd.stage
        if n > 1:
            assert cmd.threshold == pytest.approx(v[n - 1], rel=1e-9)
        assert cmd.algorithm == "ssap"
        assert cmd.value == values[cmd.stage]


def test_every_carrier_deploys_exactly_its_passengers_never_at_invalid_stages() -> None:
    rng = np.random.default_rng(7)
    for trial in range(8):
        algorithm = ["ssap", "random", "mcts_ssap", "mcts_random"][trial % 4]
        cfg = make_config(
            algorithm=algorithm,
            num_stages=8,
            passengers=[1, 3, 2],
            iterations=30 if "mcts" in algorithm else 0,
        )
        obs = rng.poisson(4.0, size=(3, 8)).astype(float)
        obs[rng.random((3, 8)) < 0.25] = np.nan
        obs[:, -3:] = rng.poisson(4.0, size=(3, 3))  # enough valid stages for every passenger
        coord = Coordinator(cfg)
        commands = feed_mission(coord, obs)
        assert len(commands) == 3 * 8
        dep = coord.deployments
        assert list(dep.sum(axis=1)) == [1, 3, 2], algorithm
        assert not np.any(dep & np.isnan(obs)), algorithm
        assert list(coord.remaining) == [0, 0, 0]
        # one command per (carrier, stage), deploy flag = deployments
        seen = {(c.carrier_id, c.stage): c.deploy for c in commands}
        assert len(seen) == 24
        for (cid, j), d in seen.items():
            assert d == dep[coord.carriers.index(cid), j]


@pytest.mark.parametrize("algorithm", ["ssap", "rollout_ssap", "mcts_ssap", "random"])
def test_decisions_equal_run_trial_on_the_same_observations_and_seed(algorithm) -> None:
    from marsupial_deploy_ros.planning.evaluation import run_trial

    cfg = make_config(algorithm=algorithm, seed=11, iterations=40 if "mcts" in algorithm else 0, num_stages=7)
    rng = np.random.default_rng(3)
    obs = rng.poisson(4.0, size=(3, 7)).astype(float)
    obs[0, 2] = np.nan
    obs[2, 4] = np.nan
    coord = Coordinator(cfg)
    feed_mission(coord, obs)
    reference = run_trial(cfg.problem(), cfg.new_planner(), obs)
    np.testing.assert_array_equal(coord.deployments, reference.deployments)


def test_stage_waits_for_every_carrier_and_out_of_order_points_are_buffered() -> None:
    coord = Coordinator(make_config())
    assert coord.on_point(point("c0", 0, 5.0), 0.0) == []
    assert coord.on_point(point("c0", 1, 5.0), 0.0) == []  # future stage: buffered
    assert coord.on_point(point("c1", 0, 5.0), 0.0) == []
    out = coord.on_point(point("c2", 0, 5.0), 0.0)
    assert [(c.carrier_id, c.stage) for c in out] == [("c0", 0), ("c1", 0), ("c2", 0)]
    assert coord.stage == 1
    out = coord.on_point(point("c1", 1, 1.0), 0.0) + coord.on_point(point("c2", 1, 1.0), 0.0)
    assert [(c.carrier_id, c.stage) for c in out] == [("c0", 1), ("c1", 1), ("c2", 1)]


# ----------------------------------------------------------------------------- bad decision points


def reports_for(coord: Coordinator, field: str):
    return [r for r in coord.drain_reports() if r.field == field]


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, -1.0])
def test_bad_value_is_ignored_and_the_stage_waits_for_a_well_formed_point(value) -> None:
    cfg = make_config(carrier_ids=["c0"], passengers=1, num_stages=3)
    coord = Coordinator(cfg)
    assert coord.on_point(point("c0", 0, value), 0.0) == []
    (rep,) = reports_for(coord, "value")
    assert rep.level == "warning" and rep.carrier_id == "c0" and "ignored" in rep.message
    assert coord.status()["rejected"]["value"] == 1
    # the real point still decides the stage; a carrier sending only bad values times out
    (cmd,) = coord.on_point(point("c0", 0, 2.0), 0.5)
    assert cmd.value == 2.0
    coord.on_point(point("c0", 1, value), 1.0)
    out = coord.on_tick(1.0 + cfg.stage_timeout)
    assert out and out[0].stage == 1 and not out[0].deploy and math.isnan(out[0].value)
    assert coord.deployments.sum() <= 1 and not coord.deployments[0, 1]


def test_bad_value_at_a_forced_stage_does_not_deploy() -> None:
    cfg = make_config(carrier_ids=["c0"], passengers=1, num_stages=1)
    coord = Coordinator(cfg)
    assert coord.on_point(point("c0", 0, math.nan), 0.0) == []
    (cmd,) = coord.on_tick(cfg.stage_timeout)
    assert not cmd.deploy and coord.remaining[0] == 1
    assert any(r.field == "passengers" and r.level == "error" for r in coord.drain_reports())


@pytest.mark.parametrize("carrier", ["", "ghost", None, 5])
def test_unknown_or_empty_carrier_id_is_ignored(carrier) -> None:
    coord = Coordinator(make_config())
    out = coord.on_point(PointIn(carrier, 0, True, 5.0), 0.0)  # type: ignore[arg-type]
    assert out == []
    (rep,) = reports_for(coord, "carrier_id")
    assert rep.level == "warning"
    assert coord.status()["counters"]["accepted"] == 0 and coord.stage == 0


@pytest.mark.parametrize("stage", [6, 7, 10**6, -1])
def test_stage_out_of_range_is_ignored(stage) -> None:
    coord = Coordinator(make_config())
    assert coord.on_point(point("c0", stage, 5.0), 0.0) == []
    (rep,) = reports_for(coord, "stage")
    assert "num_stages" in rep.message
    assert coord.status()["carriers"]["c0"]["latest_stage"] == -1


def test_already_decided_stage_resends_the_stored_command() -> None:
    coord = Coordinator(make_config())
    first = feed_stage(coord, 0, [9.0, 9.0, 9.0])
    coord.drain_reports()
    for value in (9.0, 0.5):  # same or different value: the stored command, unchanged
        (again,) = coord.on_point(point("c1", 0, value), 1.0)
        assert again == first[1]
        (rep,) = reports_for(coord, "stage")
        assert "already decided" in rep.message
    assert coord.deployments.sum() == sum(c.deploy for c in first)
    assert coord.status()["counters"]["resent"] == 2


@pytest.mark.parametrize("second", [5.0, 1.0])
def test_duplicate_point_keeps_the_first(second) -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=1, num_stages=2))
    assert coord.on_point(point("c0", 0, 5.0), 0.0) == []
    assert coord.on_point(point("c0", 0, second), 0.0) == []
    (rep,) = reports_for(coord, "stage")
    assert "duplicate" in rep.message
    out = coord.on_point(point("c1", 0, 1.0), 0.0)
    assert out[0].value == 5.0


def test_passengers_remaining_disagreement_uses_the_planners_count() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0"], passengers=2, num_stages=3))
    coord.on_point(point("c0", 0, 1.0, remaining=0), 0.0)  # carrier says 0, planner says 2
    (rep,) = reports_for(coord, "passengers_remaining")
    assert "planner's count is 2" in rep.message
    coord.on_point(point("c0", 1, 1.0, remaining=0), 1.0)  # the same disagreement again
    assert reports_for(coord, "passengers_remaining") == []  # counted, not logged again
    assert coord.status()["rejected"]["passengers_remaining"] == 2
    coord.on_point(point("c0", 2, 1.0, remaining=0), 2.0)
    assert coord.deployments.sum() == 2  # planner's count, and never more than the payload


def test_point_for_a_carrier_with_no_passengers_left_gets_continue() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0"], passengers=1, num_stages=3))
    (cmd,) = coord.on_point(point("c0", 0, 1000.0), 0.0)
    assert cmd.deploy
    coord.drain_reports()
    (cmd,) = coord.on_point(point("c0", 1, 1000.0, remaining=0), 1.0)
    assert not cmd.deploy
    (rep,) = reports_for(coord, "passengers_remaining")
    assert "no passengers left" in rep.message
    assert coord.deployments.sum() == 1


def test_non_finite_position_with_conflict_radius_is_reported() -> None:
    coord = Coordinator(make_config(conflict_radius=2.0))
    coord.on_point(point("c0", 0, 5.0, position=(math.nan, 0.0, 0.0)), 0.0)
    (rep,) = reports_for(coord, "position")
    assert rep.carrier_id == "c0"


def test_bad_types_never_raise() -> None:
    coord = Coordinator(make_config())
    weird = [
        PointIn("c0", "0", True, 1.0),  # type: ignore[arg-type]
        PointIn("c0", 1.5, True, 1.0),  # type: ignore[arg-type]
        PointIn("c0", True, True, 1.0),  # type: ignore[arg-type]
        PointIn("c0", 0, "yes", 1.0),  # type: ignore[arg-type]
        PointIn("c1", 0, True, "big"),  # type: ignore[arg-type]
        PointIn("c2", 0, True, 1.0, position="here", passengers_remaining="x"),  # type: ignore[arg-type]
    ]
    for p in weird:
        coord.on_point(p, 0.0)
    assert coord.stage == 0  # c0 (bad valid) and c1 (bad value) are ignored: stage 0 waits for them
    assert len(coord.drain_reports()) >= len(weird)
    coord.on_tick(coord.config.stage_timeout)  # ... until stage_timeout counts them invalid
    assert coord.stage >= 1 and not coord.deployments[:, 0][:2].any()


def test_mission_never_exceeds_payload_under_random_garbage() -> None:
    rng = np.random.default_rng(0)
    coord = Coordinator(
        make_config(num_stages=10, passengers=[2, 3, 1], algorithm="mcts_ssap", iterations=20)
    )
    carriers = [*coord.carriers, "ghost", ""]
    for step in range(600):
        cid = carriers[rng.integers(len(carriers))]
        stage = int(rng.integers(-1, 12))
        value = float(rng.choice([rng.poisson(4), math.nan, -2.0, math.inf, rng.normal(5, 3)]))
        coord.on_point(PointIn(cid, stage, bool(rng.random() < 0.9), value), step * 0.1)
        coord.on_tick(step * 0.1)
        assert np.all(coord.remaining >= 0)
        assert np.all(coord.deployments.sum(axis=1) <= np.array([2, 3, 1]))
    assert np.all(coord.deployments.sum(axis=1) <= np.array([2, 3, 1]))


def test_planner_failure_deploys_only_forced_carriers(monkeypatch) -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=2))

    def boom(problem, state):
        raise RuntimeError("broken")

    monkeypatch.setattr(coord._planner, "decide", boom)
    out = feed_stage(coord, 0, [100.0, 100.0])
    assert not any(c.deploy for c in out)
    assert any(r.field == "algorithm" and r.level == "error" for r in coord.drain_reports())
    out = feed_stage(coord, 1, [0.0, 0.0])
    assert all(c.deploy for c in out)  # forced at the last stage


# ----------------------------------------------------------------------------- timeout and rejoin


def test_timeout_counts_the_missing_carrier_invalid_and_goes_on() -> None:
    coord = Coordinator(make_config(stage_timeout=2.0))
    feed_stage(coord, 0, [1.0, 1.0, 1.0], now=0.0)
    assert feed_stage(coord, 1, [1.0, 1.0, 1.0], now=10.0, skip=[1]) == []
    assert coord.on_tick(11.9) == []  # not yet
    out = coord.on_tick(12.0)
    assert [c.stage for c in out] == [1, 1, 1]
    cmd_c1 = out[1]
    assert cmd_c1.carrier_id == "c1" and not cmd_c1.deploy and math.isnan(cmd_c1.value)
    (rep,) = reports_for(coord, "stage")
    assert rep.carrier_id == "c1" and "stage_timeout" in rep.message
    assert coord.status()["carriers"]["c1"]["lost"]
    # stage 2 no longer waits for the lost carrier
    out = feed_stage(coord, 2, [1.0, 1.0, 1.0], now=13.0, skip=[1])
    assert [c.stage for c in out] == [2, 2, 2]
    # it rejoins at stage 3 and is planned for with its remaining passengers and stages
    assert coord.status()["carriers"]["c1"]["lost"]
    assert coord.on_point(point("c1", 3, 1.0), 14.0) == []  # rejoined: stage 3 waits for the others
    assert any(r.field == "carrier_id" and "again" in r.message for r in coord.drain_reports())
    assert not coord.status()["carriers"]["c1"]["lost"]
    out = feed_stage(coord, 3, [1.0, 1.0, 1.0], now=14.0, skip=[1])
    assert [c.stage for c in out] == [3, 3, 3]
    # stage 4 waits for it again
    assert feed_stage(coord, 4, [1.0, 1.0, 1.0], now=15.0, skip=[1]) == []
    out = coord.on_point(point("c1", 4, 1.0), 15.0)
    assert [c.stage for c in out] == [4, 4, 4]
    feed_stage(coord, 5, [1.0, 1.0, 1.0], now=16.0)
    assert coord.finished
    dep = coord.deployments
    assert dep.sum(axis=1).tolist() == [1, 2, 2]
    assert not dep[1, 1] and not dep[1, 2]  # never deployed while it was silent


def test_no_timer_before_the_first_point() -> None:
    coord = Coordinator(make_config(stage_timeout=0.5))
    assert coord.on_tick(1000.0) == []
    assert coord.stage == 0


def test_a_carrier_reporting_a_later_stage_skipped_the_earlier_ones() -> None:
    coord = Coordinator(make_config())
    feed_stage(coord, 0, [1.0, 1.0, 1.0])
    assert coord.on_point(point("c0", 3, 1.0), 0.0) == []
    out = coord.on_point(point("c1", 1, 1.0), 0.0) + coord.on_point(point("c2", 1, 1.0), 0.0)
    assert [(c.carrier_id, c.stage) for c in out] == [("c0", 1), ("c1", 1), ("c2", 1)]
    assert not out[0].deploy and math.isnan(out[0].value)
    assert any("skipped stage 1" in r.message for r in coord.drain_reports())


def test_status_is_plain_data() -> None:
    import json

    coord = Coordinator(make_config())
    feed_stage(coord, 0, [1.0, 1.0, 1.0])
    status = coord.status()
    json.dumps(status)
    assert status["stage"] == 1 and status["num_stages"] == 6 and not status["finished"]
    assert set(status["carriers"]) == {"c0", "c1", "c2"}


def test_conflicts_come_from_reported_positions_within_the_radius() -> None:
    coord = Coordinator(make_config(conflict_radius=2.0))
    for cid, pos in (("c0", (0.0, 0.0, 0.0)), ("c1", (1.5, 0.0, 0.0)), ("c2", (9.0, 0.0, 0.0))):
        coord.on_point(point(cid, 0, 1.0, position=pos), 0.0)
    adj = coord._problem.conflicts.adjacency
    n = coord.num_stages
    assert adj[0 * n, 1 * n] and adj[1 * n, 0 * n]  # 1.5 m apart: overlap
    assert not adj[0 * n, 2 * n] and not adj[1 * n, 2 * n]  # 9 m and 7.5 m: none
    assert adj.sum() == 2
