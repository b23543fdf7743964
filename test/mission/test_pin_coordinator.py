"""Coordinator pinned by what it commands: every carrier's deploy flag, threshold and expected reward
against an independent optimal-stopping program, the stage timer when a later stage is buffered, and
conflicts from positions recovered from the journal."""

from __future__ import annotations

import json
import math
from functools import cache

import numpy as np
import pytest
from mission_helpers import feed_stage, make_config, point

from marsupial_deploy_ros.mission.coordinator import Coordinator
from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.planning.priors import poisson


@cache
def stopping(n: int, r: int) -> tuple[float, float]:
    """(threshold, optimal value) of one carrier with n Poisson(4) stages left and r passengers, by a DP."""
    vals, probs = poisson(4.0).support()

    @cache
    def value(k: int, rr: int) -> float:
        if k == 0 or rr == 0:
            return 0.0
        if rr >= k:
            return float(vals @ probs) + value(k - 1, rr - 1)
        keep, take = value(k - 1, rr), value(k - 1, rr - 1)
        return float(np.maximum(vals + take, keep) @ probs)

    if r == 0:
        return math.inf, 0.0
    threshold = -math.inf if r >= n else value(n - 1, r) - value(n - 1, r - 1)
    return threshold, value(n, r)


OBS = np.array(
    [
        [3.0, 9.0, 2.0, np.nan, 7.0, 1.0],
        [6.0, 1.0, np.nan, 8.0, 2.0, 5.0],
        [0.0, 5.0, 11.0, 4.0, 3.0, 2.0],
    ]
)


@pytest.mark.parametrize("algorithm", ["ssap", "ssap_conflict", "rollout_ssap"])
def test_every_command_carries_its_carriers_decision_threshold_and_value(algorithm) -> None:
    coord = Coordinator(make_config(algorithm=algorithm))  # passengers 1, 2, 2; Poisson(4); 6 stages
    remaining = [1, 2, 2]
    for j in range(6):
        commands = feed_stage(coord, j, OBS[:, j], now=float(j))
        assert [c.carrier_id for c in commands] == ["c0", "c1", "c2"]
        for c, cmd in enumerate(commands):
            x = OBS[c, j]
            valid_now = not np.isnan(x)
            n = int(valid_now) + 5 - j  # later stages: the schedule (all valid) is all it knows
            threshold, value = stopping(n, remaining[c])
            want = valid_now and remaining[c] > 0 and (remaining[c] >= n or x > threshold)
            assert cmd.stage == j and cmd.deploy == want, (j, c)
            assert cmd.threshold == pytest.approx(threshold), (j, c)
            if algorithm == "ssap":
                assert cmd.expected_reward == pytest.approx(value), (j, c)
            assert cmd.algorithm == algorithm
            assert (math.isnan(cmd.value) and not valid_now) or cmd.value == x
            remaining[c] -= int(want)
    assert coord.finished and coord.remaining.tolist() == [0, 0, 0]
    assert coord.deployments.sum(axis=1).tolist() == [1, 2, 2]


def test_the_stage_timer_restarts_when_a_later_stage_is_already_buffered() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=3))
    assert coord.on_point(point("c0", 0, 1.0), 0.0) == []
    assert coord.on_point(point("c0", 1, 1.0), 0.1) == []  # stage 1 is buffered
    out = coord.on_point(point("c1", 0, 1.0), 0.5)  # stage 0 decided at t = 0.5
    assert [c.stage for c in out] == [0, 0]
    # the timer of stage 1 starts when stage 0 is decided (0.5), not at the first point (0.0)
    assert coord.on_tick(1.2) == []
    assert coord.stage == 1
    out = coord.on_tick(1.6)
    assert [(c.carrier_id, c.stage) for c in out] == [("c0", 1), ("c1", 1)]
    assert math.isnan(out[1].value) and not out[1].deploy  # the missing carrier counts invalid
    assert coord.counters["timeouts"] == 1
    # nothing buffered for stage 2: no timer until its first point
    assert coord.on_tick(100.0) == []
    assert coord.stage == 2


def test_no_timer_runs_once_every_buffered_stage_is_decided() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=3))
    coord.on_point(point("c0", 0, 1.0), 0.0)
    coord.on_point(point("c1", 0, 1.0), 0.2)
    assert coord.on_tick(50.0) == []
    assert coord.stage == 1
    assert coord.on_point(point("c1", 1, 1.0), 60.0) == []
    assert coord.on_tick(60.9) == []
    out = coord.on_tick(61.0)  # exactly stage_timeout after the first point of stage 1
    assert [c.stage for c in out] == [1, 1]


def radius_config(**changes):
    params = {
        "carrier_ids": ["c0", "c1"],
        "passengers": [1, 1],
        "num_stages": 3,
        "algorithm": "ssap_conflict",
        "conflict_radius": 2.0,
    }
    params.update(changes)
    return make_config(**params)


def run_stage(coord, j, points):
    out = []
    for cid, value, pos in points:
        out.extend(coord.on_point(point(cid, j, value, position=pos), float(j)))
    return out


STAGE0 = [("c0", 50.0, (0.0, 0.0, 0.0)), ("c1", 0.0, (100.0, 0.0, 0.0))]
# c1 at stage 1 is 1 m from c0's stage-0 deployment: 7 / (1 + 1) = 3.5 < E[Poisson(4)] = 4 waits;
# without that conflict 7 > 4 would deploy.
STAGE1 = [("c0", 1.0, (50.0, 0.0, 0.0)), ("c1", 7.0, (1.0, 0.0, 0.0))]


def test_a_conflict_with_a_past_deployment_changes_the_decision() -> None:
    coord = Coordinator(radius_config())
    assert [c.deploy for c in run_stage(coord, 0, STAGE0)] == [True, False]
    assert [c.deploy for c in run_stage(coord, 1, STAGE1)] == [False, False]
    far = Coordinator(radius_config())
    run_stage(far, 0, STAGE0)
    moved = [STAGE1[0], ("c1", 7.0, (9.0, 0.0, 0.0))]
    assert [c.deploy for c in run_stage(far, 1, moved)] == [False, True]


def test_positions_are_restored_from_the_journal(tmp_path) -> None:
    path = str(tmp_path / "journal.jsonl")
    first = Coordinator(radius_config(), journal_path=path)
    run_stage(first, 0, STAGE0)
    first.close()
    second = Coordinator(radius_config(), journal_path=path)
    assert second.stage == 1
    # the recovered stage-0 deployment still conflicts with c1's stage-1 point
    assert [c.deploy for c in run_stage(second, 1, STAGE1)] == [False, False]
    out = run_stage(second, 2, [("c0", 1.0, (80.0, 0.0, 0.0)), ("c1", 0.0, (90.0, 0.0, 0.0))])
    assert [c.deploy for c in out] == [False, True]  # c1 forced at its last stage
    second.close()


def test_recovered_observations_and_validity_feed_later_decisions(tmp_path) -> None:
    # ssap_conflict's stage-1 test divides by the conflicts with recovered deployments only; a carrier
    # invalid at a recovered stage stays invalid there (its stage counts as used).
    path = str(tmp_path / "journal.jsonl")
    first = Coordinator(radius_config(), journal_path=path)
    first.on_point(point("c0", 0, 50.0, position=(0.0, 0.0, 0.0)), 0.0)
    first.on_point(point("c1", 0, 0.0, valid=False, position=(0.0, 0.0, 0.0)), 0.0)
    first.close()
    second = Coordinator(radius_config(), journal_path=path)
    status = second.status()
    assert status["carriers"]["c0"]["deployed_stages"] == [0]
    assert status["carriers"]["c0"]["remaining"] == 0 and status["carriers"]["c1"]["remaining"] == 1
    assert second.command("c1", 0).deploy is False and math.isnan(second.command("c1", 0).value)
    assert second.command("c0", 0).value == 50.0
    out = run_stage(second, 1, STAGE1)
    assert [c.deploy for c in out] == [False, False]


def test_scalar_and_missing_planner_reports_reach_every_command() -> None:
    cfg = make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=2, algorithm="random", seed=3)
    coord = Coordinator(cfg)
    out = feed_stage(coord, 0, [1.0, 2.0])
    # random reports no threshold (NaN) and its deploy probability r / n = 1 / 2 per carrier
    assert all(math.isnan(c.threshold) for c in out)
    assert [c.expected_reward for c in out] == [0.5, 0.5]
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=2,
                                    algorithm="mcts_ssap", iterations=64))
    out = feed_stage(coord, 0, [1.0, 2.0])
    assert all(np.isfinite(c.threshold) for c in out)


def journal_lines(tmp_path, name="journal.jsonl", stages=1):
    """A journal of the first ``stages`` stages: (path, config, header line, stage records)."""
    path = tmp_path / name
    cfg = radius_config()
    coord = Coordinator(cfg, journal_path=str(path))
    for j, points in enumerate([STAGE0, STAGE1, STAGE1][:stages]):
        run_stage(coord, j, points)
    coord.close()
    lines = path.read_text().splitlines()
    records = [json.loads(line) for line in lines[1:]]
    return path, cfg, lines[0], records if stages > 1 else records[0]


def rewrite(path, header, *stages):
    path.write_text("\n".join([header, *(json.dumps(s) for s in stages)]) + "\n")


def test_journal_stage_beyond_the_mission_is_refused(tmp_path) -> None:
    path, cfg, header, stages = journal_lines(tmp_path, stages=3)
    extra = json.loads(json.dumps(stages[2]))
    extra["stage"] = 3
    for c in extra["commands"]:
        c["stage"] = 3
        c["deploy"] = False
    rewrite(path, header, *stages, extra)
    with pytest.raises(MissionError, match=r"holds stage 3 >= num_stages 3$"):
        Coordinator(cfg, journal_path=str(path))


def test_journal_carriers_out_of_order_are_refused(tmp_path) -> None:
    path, cfg, header, stage = journal_lines(tmp_path)
    stage["commands"].reverse()
    rewrite(path, header, stage)
    with pytest.raises(MissionError, match=r"stage 0 lists carriers out of order$"):
        Coordinator(cfg, journal_path=str(path))
    path, cfg, header, stage = journal_lines(tmp_path, "other.jsonl")
    stage["commands"][1]["stage"] = 1
    rewrite(path, header, stage)
    with pytest.raises(MissionError, match=r"stage 0 lists carriers out of order$"):
        Coordinator(cfg, journal_path=str(path))


def test_journal_deployment_at_an_invalid_stage_is_refused(tmp_path) -> None:
    path, cfg, header, stage = journal_lines(tmp_path)
    stage["valid"][0] = False
    rewrite(path, header, stage)
    with pytest.raises(MissionError, match=r"deploys at an invalid stage 0$"):
        Coordinator(cfg, journal_path=str(path))


def test_recovery_report_and_counters(tmp_path) -> None:
    path, cfg, _header, _stage = journal_lines(tmp_path)
    coord = Coordinator(cfg, journal_path=str(path))
    (rep,) = [r for r in coord.drain_reports() if r.field == "journal"]
    assert rep.level == "info" and "recovered 1 decided stages" in rep.message
    assert "1 deployments kept, continuing at stage 1" in rep.message
    assert coord.counters["commands"] == 0  # nothing published by this process yet
    assert coord.deployments[:, 0].tolist() == [True, False]


def test_lost_carrier_status_and_rejoin() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 2], num_stages=4))
    coord.on_point(point("c0", 0, 1.0), 0.0)
    status = coord.status()
    assert status["carriers"]["c1"]["waiting_for"] and not status["carriers"]["c0"]["waiting_for"]
    coord.on_tick(1.0)  # c1 times out at stage 0 and is lost
    status = coord.status()
    assert status["carriers"]["c1"]["lost"] and status["carriers"]["c0"]["latest_stage"] == 0
    assert status["counters"]["timeouts"] == 1
    # stage 1 does not wait for the lost carrier
    out = coord.on_point(point("c0", 1, 1.0), 2.0)
    assert [c.stage for c in out] == [1, 1]
    coord.drain_reports()
    out = coord.on_point(point("c1", 2, 9.0), 3.0)  # c1 reports again and is waited for again
    (rep,) = [r for r in coord.drain_reports() if r.field == "carrier_id"]
    assert rep.level == "info" and "2 passengers left" in rep.message
    assert not coord.status()["carriers"]["c1"]["lost"]
    assert out == []  # stage 2 waits for c0 now
    out = coord.on_point(point("c0", 2, 1.0), 3.5)
    assert [c.stage for c in out] == [2, 2]
    assert out[1].deploy  # 2 passengers, 2 stages left: forced
    assert coord.status()["carriers"]["c1"]["remaining"] == 1
    assert coord.status()["finished"] is False
    out = feed_stage(coord, 3, [1.0, 1.0], now=4.0)
    assert coord.finished and coord.status()["finished"] is True
    assert out[1].deploy and coord.remaining.tolist() == [0, 0]


def test_report_line_names_the_carrier_and_field() -> None:
    coord = Coordinator(make_config())
    coord.on_point(point("c0", 0, -3.0), 0.0)
    (rep,) = [r for r in coord.drain_reports() if r.field == "value"]
    assert rep.line() == (
        "carrier 'c0' value: -3.0 is not a finite value >= 0; point ignored (stage 0 waits for a "
        "well-formed point or stage_timeout)"
    )
    coord.on_point(point("ghost", 0, 1.0), 0.0)
    (rep,) = coord.drain_reports()
    # the words of planning.errors.carrier_index, as every layer gives an unknown carrier
    assert rep.line() == "carrier_id: unknown carrier 'ghost' (carriers: c0, c1, c2); point ignored"


# -- the thresholds service, retuning, and the coordinator's own guards ---------------------------------


def test_thresholds_of_a_carrier_now() -> None:
    coord = Coordinator(make_config())  # passengers 1, 2, 2; Poisson(4); 6 stages
    th = coord.thresholds("c1")
    assert (th.carrier_id, th.stage, th.stages_remaining, th.passengers) == ("c1", 0, 6, 2)
    assert th.prior_spec == {"family": "poisson", "lam": 4.0}
    assert th.table.shape == (6, 2)
    for i, k in enumerate(range(6, 0, -1)):  # row i is k = 6 - i stages remaining
        for q in (1, 2):
            assert th.table[i, q - 1] == pytest.approx(stopping(k, q)[0]), (k, q)
    assert th.threshold == pytest.approx(stopping(6, 2)[0])
    assert th.expected_value == pytest.approx(stopping(6, 2)[1])
    feed_stage(coord, 0, [100.0, 100.0, 0.0])  # c0 and c1 deploy
    feed_stage(coord, 1, [0.0, 0.0, 0.0])
    th = coord.thresholds("c0")  # no passenger left
    assert th.passengers == 0 and th.threshold == math.inf and th.table.shape == (4, 0)
    th = coord.thresholds("c1")
    assert (th.stage, th.stages_remaining, th.passengers) == (2, 4, 1)
    assert th.threshold == pytest.approx(stopping(4, 1)[0]) and th.table.shape == (4, 1)
    for j in range(2, 5):
        feed_stage(coord, j, [0.0, 0.0, 0.0])
    th = coord.thresholds("c2")  # the last stage (c2 was forced at stage 4 and has one left): forced
    assert (th.stages_remaining, th.passengers, th.threshold) == (1, 1, -math.inf)
    assert th.table.shape == (1, 1)
    feed_stage(coord, 5, [0.0, 0.0, 0.0])
    th = coord.thresholds("c2")
    assert coord.finished and th.stages_remaining == 0 and th.threshold == math.inf
    with pytest.raises(MissionError, match=r"^carrier_id: unknown carrier 'ghost' \(carriers: c0, c1, c2\)$"):
        coord.thresholds("ghost")


def test_retune_changes_the_planner_and_timeout_from_the_next_stage() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=4))
    out = feed_stage(coord, 0, [1.0, 1.0])
    assert {c.algorithm for c in out} == {"ssap"}
    coord.retune(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=4,
                             algorithm="random", stage_timeout=5.0))
    coord.on_point(point("c0", 1, 1.0), 10.0)
    assert coord.on_tick(14.0) == []  # the new timeout (5 s) applies, not the old 1 s
    out = coord.on_tick(15.0)
    assert {c.algorithm for c in out} == {"random"}
    assert all(math.isnan(c.threshold) for c in out)
    same = coord._planner
    coord.retune(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=4,
                             algorithm="random", stage_timeout=2.0))
    assert coord._planner is same  # only the timeout changed: the planner (and its random state) stays


def test_deployments_the_planner_may_not_make_are_dropped_and_reported(monkeypatch) -> None:
    import marsupial_deploy_ros.planning.evaluation as evaluation

    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=3))
    feed_stage(coord, 0, [100.0, 0.0])  # c0 deploys its only passenger
    coord.drain_reports()
    monkeypatch.setattr(evaluation, "decide_stage", lambda problem, planner, state: np.array([True, True]))
    out = feed_stage(coord, 1, [5.0, float("nan")])  # c0: no passenger left; c1: invalid now
    assert [c.deploy for c in out] == [False, False]
    errors = [r for r in coord.drain_reports() if r.level == "error"]
    assert [r.field for r in errors] == ["algorithm"] and "not allowed at stage 1" in errors[0].message
    assert coord.remaining.tolist() == [0, 1]


def test_a_normal_mission_reports_no_error() -> None:
    coord = Coordinator(make_config())
    for j in range(6):
        feed_stage(coord, j, OBS[:, j], now=float(j))
    assert not [r for r in coord.drain_reports() if r.level == "error"]
    assert coord.counters["commands"] == 18


def test_counters_start_at_zero() -> None:
    coord = Coordinator(make_config())
    counters = coord.status()["counters"]
    assert {"points", "accepted", "resent", "commands", "timeouts"} <= set(counters)
    assert set(counters.values()) == {0}
    feed_stage(coord, 0, [1.0, 1.0, 1.0])
    assert coord.status()["counters"]["commands"] == 3


def test_the_timer_restarts_for_a_stage_buffered_two_ahead() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=4))
    coord.on_point(point("c0", 0, 1.0), 0.0)
    coord.on_point(point("c0", 2, 1.0), 0.0)  # c0 skips stage 1
    assert [c.stage for c in coord.on_point(point("c1", 0, 1.0), 0.5)] == [0, 0]
    assert coord.on_tick(1.4) == []
    out = coord.on_tick(1.5)  # stage 1: c1 timed out, c0 skipped it; stage 2 then waits for no one
    assert [c.stage for c in out] == [1, 1, 2, 2]


def test_a_long_mission_finishes() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0"], passengers=[1], num_stages=300))
    for j in range(300):
        assert not coord.finished
        coord.on_point(point("c0", j, 0.0), float(j))
    assert coord.finished and coord.stage == 300 and coord.remaining.tolist() == [0]


def test_the_default_position_is_the_origin() -> None:
    from marsupial_deploy_ros.mission.coordinator import PointIn

    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=2,
                                    conflict_radius=0.6))
    coord.on_point(PointIn("c0", 0, True, 1.0), 0.0)  # no position given
    coord.on_point(point("c1", 0, 1.0, position=(-0.5, 0.0, 0.0)), 0.0)
    adj = coord._problem.conflicts.adjacency
    assert adj[0, 2] and adj[2, 0]  # 0.5 m apart


def test_report_details() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[2, 1], num_stages=3))
    coord.on_point(point("c0", 0, 5.0), 0.0)
    coord.on_point(point("c0", 0, 1.0), 0.0)
    coord.on_point(point("c0", 0, 5.0), 0.0)
    coord.on_point(point("c0", 0, 9.0), 0.0)
    details = [r.message for r in coord.drain_reports() if r.field == "stage"]
    assert details == [
        "duplicate point for stage 0 (different value 1.0, first 5.0 kept); ignored",
        "duplicate point for stage 0 (same value); ignored",
        "duplicate point for stage 0 (different value 9.0, first 5.0 kept); ignored",
    ]
    coord.on_point(point("c0", 7, 1.0), 0.0)
    (rep,) = coord.drain_reports()
    assert rep.message == "7 outside 0..2 (num_stages); point ignored"
    coord.on_point(point("c1", 0, 1.0, remaining=0), 0.0)
    (rep,) = [r for r in coord.drain_reports() if r.field == "passengers_remaining"]
    assert rep.message.startswith("carrier says 0, planner's count is 1 at stage 0")


def test_unusable_planner_reports_become_nan(monkeypatch) -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=2))
    real = coord._planner.decide

    def decide(problem, state):
        action = real(problem, state)
        coord._planner.last_info = {"threshold": "n/a", "expected_reward": [1.0]}
        return action

    monkeypatch.setattr(coord._planner, "decide", decide)
    out = feed_stage(coord, 0, [1.0, 1.0])
    assert all(math.isnan(c.threshold) for c in out)
    assert out[0].expected_reward == 1.0 and math.isnan(out[1].expected_reward)


def test_a_position_of_two_numbers_is_refused() -> None:
    coord = Coordinator(make_config(conflict_radius=2.0))
    coord.on_point(point("c0", 0, 5.0, position=(1.0, 2.0)), 0.0)
    (rep,) = [r for r in coord.drain_reports() if r.field == "position"]
    assert rep.carrier_id == "c0" and "not three finite numbers" in rep.message


def test_a_point_valid_where_the_scenario_schedule_is_not_counts_invalid(tmp_path) -> None:
    """The scenario schedule wins: a carrier claiming a valid point at a stage its schedule marks invalid
    is rejected (field "valid") and its high value is never deployed on."""
    from mission_helpers import config_from_parameters

    path = tmp_path / "schedule.yaml"
    path.write_text(
        "carriers: [a, b]\npassengers: 1\nstages: 3\nprior: {family: poisson, lam: 4}\n"
        "valid: {a: [true, false, true], b: [true, true, true]}\n"
    )
    params = {"scenario": str(path), "algorithm": "ssap", "stage_timeout": 1.0}
    coord = Coordinator(config_from_parameters(params))
    assert len(coord.on_point(point("a", 0, 1.0), 0.0) + coord.on_point(point("b", 0, 1.0), 0.0)) == 2
    out = coord.on_point(point("a", 1, 50.0), 0.1) + coord.on_point(point("b", 1, 1.0), 0.1)
    a = next(c for c in out if c.carrier_id == "a")
    assert not a.deploy and math.isnan(a.value)
    assert coord.rejected == {"valid": 1} and coord.remaining.tolist() == [1, 1]


# -- a carrier's mission end (`last`), the pooled posterior, the stages taken back ----------------------


def last_point(cid, j, value):
    from marsupial_deploy_ros.mission.coordinator import PointIn

    return PointIn(cid, j, True, value, (0.0, 0.0, 0.0), None, last=True)


def test_a_last_point_forces_the_carriers_deployment_and_ends_its_stages() -> None:
    """With `last` at stage 1 the carrier has one valid stage left: its passenger is forced out on a value
    SSAP would pass, the next stage does not wait for it, and its thresholds show no stage left."""
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=4))
    feed_stage(coord, 0, [0.0, 0.0])
    out = coord.on_point(point("c0", 1, 0.0), 1.0) + coord.on_point(last_point("c1", 1, 0.0), 1.0)
    assert [(c.carrier_id, c.deploy) for c in out] == [("c0", False), ("c1", True)]
    assert out[1].threshold == -math.inf  # forced: one valid stage, one passenger
    assert coord.thresholds("c1").stages_remaining == 0
    assert coord.thresholds("c0").stages_remaining == 2
    assert not coord.status()["carriers"]["c1"]["waiting_for"]
    out = coord.on_point(point("c0", 2, 0.0), 2.0)  # decided at once: c1 has no stage 2
    assert [(c.carrier_id, c.stage, c.deploy) for c in out] == [("c0", 2, False), ("c1", 2, False)]
    assert math.isnan(out[1].value) and coord.counters["timeouts"] == 0
    out = coord.on_point(point("c0", 3, 0.0), 3.0)
    assert [c.deploy for c in out] == [True, False] and coord.finished
    assert coord.remaining.tolist() == [0, 0]


def test_a_mission_end_is_recovered_from_the_journal(tmp_path) -> None:
    path = str(tmp_path / "journal.jsonl")
    cfg = make_config(carrier_ids=["c0", "c1"], passengers=[1, 2], num_stages=4)
    first = Coordinator(cfg, journal_path=path)
    feed_stage(first, 0, [0.0, 0.0])
    first.on_point(point("c0", 1, 0.0), 1.0)
    first.on_point(last_point("c1", 1, 0.0), 1.0)
    first.close()
    records = [json.loads(line) for line in (tmp_path / "journal.jsonl").read_text().splitlines()[1:]]
    assert [r.get("ended") for r in records] in ([None, [False, True]], [[False, False], [False, True]])
    again = Coordinator(cfg, journal_path=path)
    assert [r.field for r in again.drain_reports()] == ["journal"]  # the end is recovered, not re-announced
    assert again.thresholds("c1").stages_remaining == 0
    out = again.on_point(point("c0", 2, 0.0), 2.0)  # the ended carrier is not waited for
    assert [(c.carrier_id, c.stage) for c in out] == [("c0", 2), ("c1", 2)]
    again.drain_reports()
    again.on_point(point("c0", 3, 0.0), 3.0)
    assert again.finished
    (rep,) = [r for r in again.drain_reports() if r.field == "passengers"]
    assert rep.level == "warning" and "last point at stage 1" in rep.message
    again.close()


def test_the_posterior_pools_the_carriers_holding_carrier_0s_prior(tmp_path) -> None:
    from mission_helpers import config_from_parameters

    from marsupial_deploy_ros.planning.learning import poisson_gamma

    path = tmp_path / "team.yaml"
    path.write_text(
        "carriers: [a, b, c]\npassengers: 1\nstages: 3\nlearning: team\nprior:\n"
        "  a: {family: poisson_gamma, shape: 8, rate: 2}\n"
        "  b: {family: poisson_gamma, shape: 8, rate: 2}\n"
        "  c: {family: poisson_gamma, shape: 3, rate: 1}\n"
    )
    coord = Coordinator(config_from_parameters({"scenario": str(path), "stage_timeout": 1.0}))
    assert coord.posterior() is poisson_gamma(8.0, 2.0)
    values = [[2.0, 5.0, 1.0], [7.0, float("nan"), 3.0], [30.0, 40.0, float("nan")]]
    for j in range(3):
        feed_stage(coord, j, [row[j] for row in values], now=float(j))
    assert coord.finished
    # a's and b's valid values (c holds another prior; NaN = invalid, not observed)
    assert coord.posterior() is poisson_gamma(8.0, 2.0).posterior([2.0, 5.0, 1.0, 7.0, 3.0])


def trusting(passengers=3, stages=6):
    return Coordinator(make_config(carrier_ids=["c0"], passengers=[passengers], num_stages=stages,
                                   trust_carrier_counts=True))


def test_a_smaller_shortfall_takes_back_only_the_latest_deployments() -> None:
    coord = trusting()
    for j in range(3):
        (cmd,) = coord.on_point(point("c0", j, 1000.0), float(j))
        assert cmd.deploy
    assert coord.remaining.tolist() == [0]
    coord.drain_reports()
    (cmd,) = coord.on_point(point("c0", 3, 0.0, remaining=1), 3.0)  # one release failed: the latest
    assert coord.deployments[0].tolist()[:3] == [True, True, False]
    assert coord.status()["counters"]["returned"] == 1
    (rep,) = [r for r in coord.drain_reports() if r.field == "passengers_remaining"]
    assert "stage(s) 2 did not happen" in rep.message and "planning with 1 aboard" in rep.message
    assert not cmd.deploy  # one passenger, stages 3..5 left: SSAP waits on a value of 0


def test_two_of_three_taken_back_and_a_count_above_the_payload_capped() -> None:
    coord = trusting()
    for j in range(3):
        coord.on_point(point("c0", j, 1000.0), float(j))
    coord.on_point(point("c0", 3, 0.0, remaining=2), 3.0)
    assert coord.deployments[0].tolist()[:3] == [True, False, False]
    coord = trusting()
    for j in range(2):
        coord.on_point(point("c0", j, 1000.0), float(j))
    coord.drain_reports()
    coord.on_point(point("c0", 2, 0.0, remaining=5), 2.0)  # more than its 3: both deployments undone
    assert coord.deployments[0].tolist()[:2] == [False, False]
    assert int(coord.remaining[0]) == 3 - int(coord.deployments[0, 2])
    reps = [r for r in coord.drain_reports() if r.field == "passengers_remaining"]
    assert "more than its 3 passengers" in reps[0].message
    assert "carrier says 3 aboard at stage 2, planner counted 1" in reps[1].message


def test_a_non_bool_last_is_reported_and_taken_as_false() -> None:
    from marsupial_deploy_ros.mission.coordinator import PointIn

    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=3))
    coord.on_point(point("c0", 0, 0.0), 0.0)
    out = coord.on_point(PointIn("c1", 0, True, 0.0, (0.0, 0.0, 0.0), None, last="yes"), 0.0)
    assert [c.deploy for c in out] == [False, False]  # not ended: c1 still has stages 1 and 2
    (rep,) = [r for r in coord.drain_reports() if r.field == "last"]
    assert rep.line() == "carrier 'c1' last: not a bool ('yes'); taken as false at stage 0"
    assert coord.rejected == {"last": 1} and coord.thresholds("c1").stages_remaining == 2



# -- report flood limits, scalar planner reports, journal repair notes -----------------------------------


def test_rejected_reports_are_limited_per_period_and_the_window_restarts(monkeypatch) -> None:
    import marsupial_deploy_ros.mission.coordinator as coordinator

    assert (coordinator.REPORT_BURST, coordinator.REPORT_PERIOD) == (10, 1.0)  # as documented
    clock = [100.0]
    monkeypatch.setattr(coordinator.time, "monotonic", lambda: clock[0])
    coord = Coordinator(make_config())
    for _ in range(coordinator.REPORT_BURST + 3):
        coord.on_point(point("c0", 0, -1.0), 0.0)
    assert len([r for r in coord.drain_reports() if r.field == "value"]) == coordinator.REPORT_BURST
    assert coord.counters["reports_suppressed"] == 3
    assert coord.rejected["value"] == coordinator.REPORT_BURST + 3
    clock[0] += coordinator.REPORT_PERIOD  # a new window: a whole burst again
    for _ in range(coordinator.REPORT_BURST + 1):
        coord.on_point(point("c0", 0, -1.0), 0.0)
    assert len([r for r in coord.drain_reports() if r.field == "value"]) == coordinator.REPORT_BURST
    assert coord.counters["reports_suppressed"] == 4
    coord.on_point(point("c1", 0, -1.0), 0.0)  # another carrier has its own window
    assert len(coord.drain_reports()) == 1


def test_a_scalar_planner_report_reaches_every_command(monkeypatch) -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=2))
    real = coord._planner.decide

    def decide(problem, state):
        action = real(problem, state)
        coord._planner.last_info = {"threshold": 2.5, "expected_reward": np.float64(7.0)}
        return action

    monkeypatch.setattr(coord._planner, "decide", decide)
    out = feed_stage(coord, 0, [1.0, 1.0])
    assert [(c.threshold, c.expected_reward) for c in out] == [(2.5, 7.0), (2.5, 7.0)]


def test_a_torn_journal_line_is_reported_on_recovery(tmp_path) -> None:
    path, cfg, header, stage = journal_lines(tmp_path)
    path.write_text(header + "\n" + json.dumps(stage) + "\n" + '{"stage": 1, "comm')
    coord = Coordinator(cfg, journal_path=str(path))
    reps = [r for r in coord.drain_reports() if r.field == "journal"]
    assert reps[0].level == "warning" and reps[0].message.startswith("dropped a torn last line")
    assert reps[1].level == "info" and coord.stage == 1
    coord.close()


def test_a_repeated_count_disagreement_is_counted_each_time() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0"], passengers=[2], num_stages=4))
    for j in range(3):
        coord.on_point(point("c0", j, 0.0, remaining=5), float(j))
    assert coord.rejected == {"passengers_remaining": 3}
    assert len([r for r in coord.drain_reports() if r.field == "passengers_remaining"]) == 1


def test_a_large_count_the_carrier_agrees_with_is_no_disagreement() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0"], passengers=[300], num_stages=300))
    coord.on_point(point("c0", 0, 1.0, remaining=300), 0.0)
    assert coord.rejected == {} and coord.stage == 1


def test_a_late_point_at_a_decided_stage_is_reported_unless_expected(tmp_path) -> None:
    """Resent commands: a late point is reported (info) unless it is an invalid point at a stage the
    schedule marks invalid, which a carrier is expected to send."""
    from mission_helpers import config_from_parameters

    path = tmp_path / "schedule.yaml"
    path.write_text(
        "carriers: [a, b]\npassengers: 1\nstages: 3\nprior: {family: poisson, lam: 4}\n"
        "valid: {a: [false, true, true], b: [true, true, true]}\n"
    )
    coord = Coordinator(config_from_parameters({"scenario": str(path), "stage_timeout": 1.0}))
    out = coord.on_point(point("b", 0, 1.0), 0.0)  # a is invalid at 0 in the schedule: not waited for
    assert [c.carrier_id for c in out] == ["a", "b"]
    coord.drain_reports()
    assert coord.on_point(point("a", 0, 0.0, valid=False), 0.1) != []
    assert coord.drain_reports() == [] and coord.counters["resent"] == 1
    coord.on_point(point("b", 0, 0.0, valid=False), 0.2)  # b was valid at 0: a late point is reported
    (rep,) = coord.drain_reports()
    assert rep.level == "info" and "already decided" in rep.message
    coord.on_point(point("a", 0, 3.0), 0.3)  # a claims a valid point where its schedule has none
    (rep,) = coord.drain_reports()
    assert rep.carrier_id == "a" and "already decided" in rep.message


def test_the_posterior_of_a_one_stage_mission() -> None:
    from marsupial_deploy_ros.planning.learning import poisson_gamma

    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=1,
                                    prior="poisson_gamma:shape=8,rate=2", learning="team"))
    feed_stage(coord, 0, [3.0, 5.0])
    assert coord.finished and coord.posterior() is poisson_gamma(8.0, 2.0).posterior([3.0, 5.0])


def test_an_announcement_that_agrees_with_the_books_changes_nothing_and_says_nothing() -> None:
    from marsupial_deploy_ros.mission.coordinator import Announcement

    coord = Coordinator(make_config())
    assert [c.deploy for c in feed_stage(coord, 0, [20.0, 0.0, 0.0])] == [True, False, False]
    coord.drain_reports()
    coord.on_announcement(Announcement("c0", 0, True, local=False), now=0.5)  # it followed the command
    coord.on_announcement(Announcement("c0", 0, True, local=True), now=0.5)  # it decided alike itself
    assert [r.line() for r in coord.drain_reports() if r.field == "local"] == []
    assert coord.status()["carriers"]["c0"]["local_stages"] == [0]
    assert coord.remaining.tolist() == [0, 2, 2]
    coord.on_announcement(Announcement("c1", 0, True, local=True), now=0.6)  # c1 did deploy after all
    lines = [r.message for r in coord.drain_reports() if r.field == "local"]
    assert lines[-1] == "1 passengers aboard by the facts" and coord.remaining.tolist() == [0, 1, 2]


def test_a_carrier_that_went_on_by_itself_is_planned_as_invalid_at_that_stage() -> None:
    from marsupial_deploy_ros.mission.coordinator import Announcement

    coord = Coordinator(make_config())  # passengers 1, 2, 2; Poisson(4); 6 stages
    coord.on_announcement(Announcement("c2", 0, False, local=True), now=0.0)
    out = feed_stage(coord, 0, [20.0, 20.0, 20.0])
    assert [c.deploy for c in out[:3]] == [True, True, False]
    # c2's threshold is the one of 5 valid stages left (stage 0 used up by going on), not 6
    assert out[2].threshold == pytest.approx(stopping(5, 2)[0])
    assert out[2].threshold != pytest.approx(stopping(6, 2)[0])


def test_a_take_back_for_one_carrier_does_not_stop_the_next() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[2, 2], num_stages=5,
                                    trust_carrier_counts=True))
    assert [c.deploy for c in feed_stage(coord, 0, [0.0, 1000.0])] == [False, True]
    coord.drain_reports()
    coord.on_point(point("c0", 1, 0.0, remaining=3), 1.0)  # more than its payload, nothing to take back
    coord.on_point(point("c1", 1, 0.0, remaining=2), 1.0)  # c1's stage-0 release failed
    assert coord.deployments[:, 0].tolist() == [False, False] and coord.remaining.tolist()[1] >= 1
    assert coord.status()["counters"]["returned"] == 1


def _announced_journal(tmp_path):
    from marsupial_deploy_ros.mission.coordinator import Announcement

    path = tmp_path / "j.jsonl"
    cfg = make_config()
    coord = Coordinator(cfg, journal_path=str(path))
    assert [c.deploy for c in feed_stage(coord, 0, [20.0, 0.0, 0.0])] == [True, False, False]
    # c0 (one passenger) says it deploys at stage 1 itself: the commanded stage-0 one did not happen
    coord.on_announcement(Announcement("c0", 1, True, local=True), now=0.5)
    coord.close()
    return coord, cfg, path


def test_an_announced_deployment_takes_back_the_commanded_one_not_itself(tmp_path) -> None:
    coord, _cfg, path = _announced_journal(tmp_path)
    assert not coord.deployments[0, 0] and coord.remaining.tolist() == [1, 2, 2]
    record = json.loads(path.read_text().splitlines()[-1])
    assert record["kind"] == "announced" and record["returned"] == [0]


@pytest.mark.parametrize("change", ["carrier", "stage"])
def test_a_journalled_announcement_of_an_unknown_carrier_or_stage_is_refused(tmp_path, change) -> None:
    _coord, cfg, path = _announced_journal(tmp_path)
    lines = path.read_text().splitlines()
    record = json.loads(lines[-1])
    if change == "carrier":
        record["carrier_id"] = "ghost"
    else:
        record["facts"][0]["stage"] = 6
    path.write_text("\n".join([*lines[:-1], json.dumps(record)]) + "\n")
    with pytest.raises(MissionError, match=r"holds an announcement of an unknown carrier or stage$"):
        Coordinator(cfg, journal_path=str(path))


def test_points_are_frozen_and_an_equal_duplicate_is_the_same_value() -> None:
    import dataclasses

    from marsupial_deploy_ros.mission.coordinator import PointIn

    p = PointIn("c0", 0, True, 5.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.stage = 3  # type: ignore[misc]
    coord = Coordinator(make_config())
    coord.on_point(point("c0", 0, 5.0), 0.0)
    coord.on_point(point("c0", 0, 5), 0.0)  # the same value as an int: another object
    (rep,) = [r for r in coord.drain_reports() if r.field == "stage"]
    assert rep.message == "duplicate point for stage 0 (same value); ignored"


def test_an_announcement_beyond_the_payload_takes_back_the_latest_commanded_one() -> None:
    from marsupial_deploy_ros.mission.coordinator import Announcement

    coord = Coordinator(make_config())  # c1 carries 2
    feed_stage(coord, 0, [0.0, 20.0, 0.0])
    feed_stage(coord, 1, [0.0, 20.0, 0.0], now=1.0)
    assert coord.deployments[1, :2].tolist() == [True, True]
    coord.on_announcement(Announcement("c1", 2, True, local=True), now=1.5)
    assert coord.deployments[1, :2].tolist() == [True, False]


def test_a_count_take_back_is_recovered_from_the_journal(tmp_path) -> None:
    path = str(tmp_path / "j.jsonl")
    cfg = make_config(carrier_ids=["c0"], passengers=[3], num_stages=6, trust_carrier_counts=True)
    coord = Coordinator(cfg, journal_path=path)
    for j in range(3):
        coord.on_point(point("c0", j, 1000.0), float(j))
    coord.on_point(point("c0", 3, 0.0, remaining=1), 3.0)
    coord.close()
    again = Coordinator(cfg, journal_path=path)
    assert again.deployments[0, :3].tolist() == [True, True, False] and again.remaining.tolist() == [1]
    again.close()


def test_the_points_after_an_announced_carrier_are_still_taken() -> None:
    from marsupial_deploy_ros.mission.coordinator import Announcement

    coord = Coordinator(make_config())
    feed_stage(coord, 0, [1.0, 1.0, 1.0])
    feed_stage(coord, 1, [1.0, 1.0, 3.0], now=1.0, skip=[1])  # c1's point never arrives
    out = coord.on_announcement(Announcement("c1", 1, False, local=True), now=1.5)
    assert [(c.carrier_id, c.value) for c in out][::2] == [("c0", 1.0), ("c2", 3.0)]


def test_a_shortfall_with_passengers_still_aboard_takes_back_the_difference() -> None:
    coord = trusting(passengers=4)
    for j in range(3):
        coord.on_point(point("c0", j, 1000.0), float(j))
    assert coord.remaining.tolist() == [1]
    coord.on_point(point("c0", 3, 0.0, remaining=2), 3.0)  # one more aboard than counted
    assert coord.deployments[0].tolist()[:3] == [True, True, False]


def test_status_shows_a_carriers_mission_end() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=4))
    feed_stage(coord, 0, [0.0, 0.0])
    assert [coord.status()["carriers"][c]["ended"] for c in ("c0", "c1")] == [False, False]
    coord.on_point(point("c0", 1, 0.0), 1.0)
    coord.on_point(last_point("c1", 1, 0.0), 1.0)
    assert [coord.status()["carriers"][c]["ended"] for c in ("c0", "c1")] == [False, True]


def test_a_point_without_a_valid_field_counts_invalid() -> None:
    from types import SimpleNamespace

    coord = Coordinator(make_config(carrier_ids=["c0"], passengers=[1], num_stages=3))
    bare = SimpleNamespace(carrier_id="c0", stage=0, value=50.0, position=(0.0, 0.0, 0.0))
    (cmd,) = coord.on_point(bare, 0.0)
    assert not cmd.deploy and math.isnan(cmd.value)
    bare = SimpleNamespace(carrier_id="c0", stage=1, value=float("nan"), position=(0.0, 0.0, 0.0))
    (cmd,) = coord.on_point(bare, 1.0)  # an invalid point's value is not checked
    assert not cmd.deploy and coord.rejected == {}


def test_an_announced_stage_outside_the_mission_is_reported_with_its_range() -> None:
    from marsupial_deploy_ros.mission.coordinator import Announcement

    coord = Coordinator(make_config())  # 6 stages
    assert coord.on_announcement(Announcement("c0", 6, True, local=True), now=0.0) == []
    (rep,) = [r for r in coord.drain_reports() if r.field == "stage"]
    assert rep.message == "announced stage 6 is not in 0..5; ignored"


def test_prior_out_is_written_or_its_failure_reported(tmp_path) -> None:
    obs = [[3.0, 9.0], [5.0, 5.0]]
    for target, level in ((tmp_path / "post.yaml", "info"), (tmp_path / "missing" / "post.yaml", "error")):
        coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=2,
                                        prior="poisson_gamma:shape=8,rate=2", prior_out=str(target)))
        for j in range(2):
            feed_stage(coord, j, [obs[0][j], obs[1][j]], now=float(j))
        (rep,) = [r for r in coord.drain_reports() if r.field == "prior_out"]
        assert rep.level == level and coord.finished
        assert target.exists() == (level == "info")
        assert not (target.parent / "post.yaml.tmp").exists()


# -- announced decisions (hybrid mode): the stage timer, the local rule, long missions, replay ----------


def _note(cid, stage, deploy, **kw):
    from marsupial_deploy_ros.mission.coordinator import Announcement

    return Announcement(cid, stage, deploy, **kw)


def test_an_announcement_at_the_current_stage_starts_its_timer() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=3))
    assert coord.on_announcement(_note("c0", 0, False), now=5.0) == []  # c1 is waited for
    assert coord.on_tick(5.9) == []
    out = coord.on_tick(6.0)  # stage_timeout after the announcement
    assert [(c.carrier_id, c.stage, c.algorithm) for c in out] == [("c0", 0, "local"), ("c1", 0, "ssap")]


def test_an_announcement_of_a_later_stage_starts_the_timer_of_the_current_one() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=3))
    assert coord.on_announcement(_note("c0", 1, False, deployed_stages=()), now=2.0) == []
    assert coord.on_tick(2.9) == []
    out = coord.on_tick(3.0)  # c1 times out at stage 0 (lost); c0's stage 1 is a fact
    assert [(c.carrier_id, c.stage) for c in out] == [("c0", 0), ("c1", 0), ("c0", 1), ("c1", 1)]
    assert coord.stage == 2


def test_an_announcement_does_not_restart_a_running_timer() -> None:
    coord = Coordinator(make_config(passengers=[1, 1, 1]))
    coord.on_point(point("c1", 0, 1.0), 0.0)  # the timer of stage 0 starts
    assert coord.on_announcement(_note("c0", 0, False), now=0.8) == []  # c2 is still missing
    out = coord.on_tick(1.0)
    assert [(c.carrier_id, c.stage) for c in out] == [("c0", 0), ("c1", 0), ("c2", 0)]


def test_an_announcement_of_a_decided_stage_starts_no_timer() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=3))
    feed_stage(coord, 0, [1.0, 1.0])
    coord.on_announcement(_note("c0", 0, False), now=3.0)  # what it was commanded: no news
    assert coord.on_tick(100.0) == [] and coord.stage == 1


def test_a_followed_command_announced_before_it_exists_is_a_fact() -> None:
    """No command yet (an undecided stage): the carrier decided it, whatever its `local` says."""
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=3))
    coord.on_announcement(_note("c0", 0, False, local=False), now=0.0)
    out = coord.on_point(point("c1", 0, 1.0), 0.1)  # c0 is not waited for
    assert [(c.carrier_id, c.deploy, c.algorithm) for c in out] == [
        ("c0", False, "local"), ("c1", False, "ssap")
    ]
    coord.on_announcement(_note("c0", 2, False, local=False, deployed_stages=()), now=1.0)
    out = coord.on_point(point("c1", 1, 1.0), 1.1)  # stage 1 is a fact too
    assert [(c.carrier_id, c.stage, c.algorithm) for c in out] == [("c0", 1, "local"), ("c1", 1, "ssap")]
    assert coord.status()["carriers"]["c0"]["local_stages"] == [0, 1, 2]


def test_a_long_missions_announced_stage_is_recognised_among_its_history() -> None:
    """Stages beyond 256 (distinct int objects): the announced stage keeps its value and `local`."""
    coord = Coordinator(make_config(carrier_ids=["c0"], passengers=[1], num_stages=300))
    for j in range(270):
        coord.on_point(point("c0", j, 0.0, valid=j != 260), float(j))
    assert coord.stage == 270
    out = coord.on_announcement(_note("c0", 280, False, deployed_stages=(), value=7.5), now=300.0)
    assert [c.stage for c in out] == list(range(270, 281))
    assert all(c.algorithm == "local" and not c.deploy for c in out)
    assert out[-1].value == 7.5 and all(math.isnan(c.value) for c in out[:-1])
    # a stage decided by command, announced as decided by the carrier alike: a local fact, no override
    coord.on_announcement(_note("c0", 260, False, deployed_stages=(), value=3.0), now=301.0)
    assert coord.status()["carriers"]["c0"]["local_stages"] == [260, *range(270, 281)]
    assert coord.status()["carriers"]["c0"]["overridden_stages"] == []


def test_an_announced_value_fills_a_decided_stage_nobody_saw() -> None:
    from marsupial_deploy_ros.planning.learning import poisson_gamma

    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=3,
                                    prior="poisson_gamma:shape=8,rate=2", learning="team"))
    feed_stage(coord, 0, [np.nan, 3.0])
    assert coord.posterior().to_spec() == poisson_gamma(8.0, 2.0).posterior([3.0]).to_spec()
    coord.on_announcement(_note("c0", 0, False, value=5.0), now=0.5)  # what c0 saw at stage 0
    assert coord.posterior().to_spec() == poisson_gamma(8.0, 2.0).posterior([3.0, 5.0]).to_spec()
    coord.on_announcement(_note("c1", 0, False, value=9.0), now=0.6)  # c1's own point is kept
    assert coord.posterior().to_spec() == poisson_gamma(8.0, 2.0).posterior([3.0, 5.0]).to_spec()


def test_a_certain_prior_has_no_posterior() -> None:
    assert Coordinator(make_config()).posterior() is None


def _long_journal(tmp_path, stages):
    """A journal of a 1-carrier mission with `stages` stages, every one decided "continue"."""
    path = tmp_path / "long.jsonl"
    cfg = make_config(carrier_ids=["c0"], passengers=[1], num_stages=stages)
    coord = Coordinator(cfg, journal_path=str(path))
    coord.on_point(point("c0", 0, 0.0), 0.0)
    coord.close()
    header, first = path.read_text().splitlines()
    return path, cfg, header, json.loads(first)


def _stage_record(record, j):
    out = json.loads(json.dumps(record))
    out["stage"] = j
    for cmd in out["commands"]:
        cmd["stage"] = j
    return out


def test_a_long_journal_holding_a_stage_beyond_the_mission_is_refused(tmp_path) -> None:
    path, cfg, header, first = _long_journal(tmp_path, 257)
    rewrite(path, header, *(_stage_record(first, j) for j in range(258)))
    with pytest.raises(MissionError, match=r"holds stage 257 >= num_stages 257$"):
        Coordinator(cfg, journal_path=str(path))


def test_a_journalled_announcement_two_stages_beyond_the_mission_is_refused(tmp_path) -> None:
    _coord, cfg, path = _announced_journal(tmp_path)
    lines = path.read_text().splitlines()
    record = json.loads(lines[-1])
    record["facts"][0]["stage"] = 7  # 6 stages
    path.write_text("\n".join([*lines[:-1], json.dumps(record)]) + "\n")
    with pytest.raises(MissionError, match=r"holds an announcement of an unknown carrier or stage$"):
        Coordinator(cfg, journal_path=str(path))


def _history_journal(tmp_path):
    """c1 (2 passengers) was commanded "continue" at stage 0 and announces it deployed at 0 and 1."""
    path = tmp_path / "h.jsonl"
    cfg = make_config()
    coord = Coordinator(cfg, journal_path=str(path))
    feed_stage(coord, 0, [0.0, 0.0, 0.0])
    coord.on_announcement(_note("c1", 1, True, deployed_stages=(0, 1)), now=0.5)
    coord.close()
    return cfg, path


def test_an_announced_history_overrides_only_the_decided_stages_and_replays(tmp_path) -> None:
    cfg, path = _history_journal(tmp_path)
    record = json.loads(path.read_text().splitlines()[-1])
    assert record["overrides"] == [0] and [f["stage"] for f in record["facts"]] == [0, 1]
    again = Coordinator(cfg, journal_path=str(path))
    assert again.stage == 1 and again.deployments[1, :2].tolist() == [True, False]
    assert again.status()["carriers"]["c1"]["overridden_stages"] == [0]
    out = feed_stage(again, 1, [0.0, 0.0, 0.0], now=2.0, skip=[1])  # c1 is not waited for
    assert [(c.carrier_id, c.deploy, c.algorithm) for c in out] == [
        ("c0", False, "ssap"), ("c1", True, "local"), ("c2", False, "ssap")
    ]
    assert again.remaining.tolist() == [1, 0, 2]
    again.close()


def _edit_last(path, cfg, change):
    """Change the journal's last record, after checking that the journal as written is recovered."""
    import shutil

    shutil.copy(path, path.with_suffix(".copy"))
    Coordinator(cfg, journal_path=str(path.with_suffix(".copy"))).close()
    lines = path.read_text().splitlines()
    record = json.loads(lines[-1])
    change(record)
    path.write_text("\n".join([*lines[:-1], json.dumps(record)]) + "\n")


def test_a_journalled_take_back_of_a_deployment_never_had_is_refused(tmp_path) -> None:
    path = tmp_path / "j.jsonl"
    cfg = make_config()
    coord = Coordinator(cfg, journal_path=str(path))
    feed_stage(coord, 0, [20.0, 0.0, 0.0])  # c0 deploys its one passenger
    feed_stage(coord, 1, [0.0, 0.0, 0.0], now=1.0)
    coord.on_announcement(_note("c0", 2, True), now=1.5)  # takes back the stage-0 deployment
    coord.close()
    assert json.loads(path.read_text().splitlines()[-1])["returned"] == [0]

    def stage_one(record):
        record["returned"] = [1]

    _edit_last(path, cfg, stage_one)
    with pytest.raises(MissionError, match=r"takes back a deployment c0 never had$"):
        Coordinator(cfg, journal_path=str(path))


def test_a_journalled_announcement_beyond_the_payload_is_refused(tmp_path) -> None:
    path = tmp_path / "j.jsonl"
    cfg = make_config()
    coord = Coordinator(cfg, journal_path=str(path))
    feed_stage(coord, 0, [20.0, 0.0, 0.0])  # c0 deploys its one passenger
    feed_stage(coord, 1, [20.0, 0.0, 0.0], now=1.0)
    coord.on_announcement(_note("c0", 1, False), now=1.5)  # it went on by itself, as commanded
    coord.close()
    assert json.loads(path.read_text().splitlines()[-1])["facts"][0]["stage"] == 1

    def deploy(record):
        record["facts"][0]["deploy"] = True  # a second deployment, nothing taken back

    _edit_last(path, cfg, deploy)
    with pytest.raises(MissionError, match=r"deploys more passengers than c0 holds$"):
        Coordinator(cfg, journal_path=str(path))


def test_a_journalled_stage_contradicting_an_announcement_is_refused(tmp_path) -> None:
    path = tmp_path / "j.jsonl"
    cfg = make_config()
    coord = Coordinator(cfg, journal_path=str(path))
    coord.on_announcement(_note("c1", 0, True), now=0.0)  # before stage 0 is decided
    out = feed_stage(coord, 0, [0.0, 0.0, 0.0], skip=[1])
    assert [c.deploy for c in out] == [False, True, False]
    coord.close()

    def contradict(record):
        record["commands"][1]["deploy"] = False

    _edit_last(path, cfg, contradict)
    with pytest.raises(MissionError, match=r"stage 0 contradicts c1's announcement$"):
        Coordinator(cfg, journal_path=str(path))


def test_a_second_last_point_changes_nothing() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=4))
    coord.on_point(last_point("c0", 1, 0.0), 0.0)  # c0 skipped stage 0
    coord.on_point(point("c1", 0, 0.0), 0.0)
    coord.on_point(point("c1", 1, 0.0), 1.0)
    assert coord.stage == 2 and coord.deployments[0].tolist() == [False, True, False, False]
    coord.on_point(last_point("c0", 3, 0.0), 2.0)  # junk after its mission end
    coord.on_point(point("c1", 2, 0.0), 2.0)
    coord.on_point(point("c1", 3, 0.0), 3.0)
    assert coord.finished
    assert [r.message for r in coord.drain_reports() if r.field == "last"] == [
        "mission ended (last point at stage 1); later stages are not planned for this carrier"
    ]


def test_a_failure_to_rebuild_the_conflicts_keeps_the_known_ones(monkeypatch) -> None:
    coord = Coordinator(radius_config())
    before = coord._problem

    def broken():
        raise RuntimeError("no map")

    monkeypatch.setattr(coord, "_rebuild_problem", broken)
    out = run_stage(coord, 0, STAGE0)
    assert [c.stage for c in out] == [0, 0] and coord._problem is before
    (rep,) = [r for r in coord.drain_reports() if r.field == "conflict_radius"]
    assert rep.level == "error" and rep.message == (
        "conflicts from the positions failed at stage 0 (RuntimeError: 'no map'); the previous conflicts "
        "are kept"
    )


def test_odd_values_and_positions() -> None:
    from types import SimpleNamespace

    from marsupial_deploy_ros.mission.coordinator import PointIn

    coord = Coordinator(radius_config())
    assert coord.on_point(PointIn("c0", 0, True, True), 0.0) == []  # a bool is not a value
    (rep,) = coord.drain_reports()
    assert rep.field == "value" and rep.message.startswith("nan is not a finite value")
    coord.on_point(PointIn("c0", 0, True, 1.0, None), 0.0)  # no position at all
    (rep,) = coord.drain_reports()
    assert rep.field == "position" and rep.message.startswith("not three finite numbers")
    coord.on_point(PointIn("c1", 0, True, 1.0, SimpleNamespace(x=1.0, y=2.0, z=3.0)), 0.0)  # a message
    assert coord.drain_reports() == [] and coord.stage == 1
    assert coord._positions[1, 0].tolist() == [1.0, 2.0, 3.0] and np.isnan(coord._positions[0, 0]).all()


def test_point_defaults_and_status_before_any_point() -> None:
    from marsupial_deploy_ros.mission.coordinator import PointIn

    p = PointIn("c0", 0, True, 1.0)
    assert (p.position, p.passengers_remaining, p.stamp_ns, p.last) == ((0.0, 0.0, 0.0), None, 0, False)
    status = Coordinator(make_config()).status()
    assert [s["latest_stage"] for s in status["carriers"].values()] == [-1, -1, -1]
    assert not any(s["ended"] or s["lost"] for s in status["carriers"].values())


def test_hybrid_gives_up_every_stage_a_silent_carrier_passed_at_once() -> None:
    coord = Coordinator(make_config(stage_timeout=1.0), hybrid=True)
    assert feed_stage(coord, 3, [0.0, 0.0, 0.0], now=0.0) == []  # every carrier is at stage 3 already
    out = coord.on_tick(1.0)  # stage 0 times out: stages 0..2 passed unheard, stage 3 has its points
    assert [c.stage for c in out] == [0] * 3 + [1] * 3 + [2] * 3 + [3] * 3
    assert all(c.algorithm == "local" and not c.deploy for c in out[:9])
    assert coord.stage == 4 and coord.counters["timeouts"] == 3
    lines = [r.message for r in coord.drain_reports() if r.field == "local"]
    assert lines[0].startswith("passed stages 0..2 without announcing what it did") and len(lines) == 3


def test_an_announcement_below_the_payload_takes_nothing_back() -> None:
    coord = Coordinator(make_config())  # c1 carries 2
    assert [c.deploy for c in feed_stage(coord, 0, [0.0, 20.0, 0.0])] == [False, True, False]
    coord.on_announcement(_note("c1", 1, False), now=0.5)  # one deployment of two: nothing to take back
    assert coord.deployments[1, 0] and coord.remaining.tolist() == [1, 1, 2]
    assert coord.counters["returned"] == 0


def test_an_announcement_beyond_the_payload_takes_back_only_the_excess() -> None:
    coord = Coordinator(make_config(passengers=[1, 3, 2]))
    for j in range(3):
        assert feed_stage(coord, j, [0.0, 50.0, 0.0], now=float(j))[1].deploy
    # c1 says it deployed at stage 3 itself: 4 deployments of 3, so the latest commanded one goes back
    coord.on_announcement(_note("c1", 3, True), now=3.5)
    assert coord.deployments[1, :3].tolist() == [True, True, False]
    assert coord.counters["returned"] == 1 and coord.status()["carriers"]["c1"]["overridden_stages"] == [2]


@pytest.mark.parametrize("stage", [-1, 7, 1000])
def test_an_announced_stage_far_outside_the_mission_is_refused(stage) -> None:
    coord = Coordinator(make_config())  # 6 stages
    assert coord.on_announcement(_note("c0", stage, True), now=0.0) == []
    (rep,) = coord.drain_reports()
    assert rep.field == "stage" and rep.message == f"announced stage {stage} is not in 0..5; ignored"
    assert coord.status()["carriers"]["c0"]["latest_stage"] == -1


def test_an_announced_later_stage_waits_for_its_stage() -> None:
    coord = Coordinator(make_config())  # c0 carries 1
    coord.on_announcement(_note("c0", 2, True, deployed_stages=(2,)), now=0.0)
    status = coord.status()["carriers"]["c0"]
    assert status["local_stages"] == [0, 1, 2] and status["overridden_stages"] == []
    assert coord.counters["overrides"] == 0 and not coord.deployments.any()
    assert [r.message for r in coord.drain_reports() if r.field == "local"] == [
        "decided stage 0 itself (continue); a fact",
        "decided stage 1 itself (continue); a fact",
        "decided stage 2 itself (deploy); a fact",
    ]
    out = [c for j in range(3) for c in feed_stage(coord, j, [50.0, 0.0, 0.0], now=float(j), skip=[0])]
    assert [(c.stage, c.deploy, c.algorithm) for c in out if c.carrier_id == "c0"] == [
        (0, False, "local"), (1, False, "local"), (2, True, "local")
    ]
    assert coord.remaining.tolist() == [0, 2, 2] and coord.counters["overrides"] == 0


def test_a_bad_value_for_a_later_stage_starts_the_timer() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=3))
    assert coord.on_point(point("c0", 1, float("nan")), 0.0) == []
    out = coord.on_tick(1.0)  # nobody sent a usable point for stage 0 in time: both lost
    assert [c.stage for c in out] == [0, 0, 1, 1, 2, 2] and coord.counters["timeouts"] == 2


def test_a_bad_value_for_a_decided_stage_starts_no_timer() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=3))
    feed_stage(coord, 0, [1.0, 1.0])
    assert coord.on_point(point("c0", 0, -1.0), 5.0) == []
    assert coord.on_tick(100.0) == [] and coord.stage == 1


def test_a_last_point_at_stage_0_forces_the_deployment() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=4))
    out = coord.on_point(last_point("c0", 0, 0.0), 0.0) + coord.on_point(point("c1", 0, 0.0), 0.0)
    assert [(c.carrier_id, c.deploy) for c in out] == [("c0", True), ("c1", False)]
    assert out[0].threshold == -math.inf  # forced: one valid stage left


def test_announcement_reports_word_for_word() -> None:
    coord = Coordinator(make_config())  # passengers 1, 2, 2; 6 stages
    assert [c.deploy for c in feed_stage(coord, 0, [0.0, 20.0, 0.0])] == [False, True, False]
    coord.drain_reports()
    notes = [
        _note("c1", 0, False),  # c1 did not deploy at stage 0 after all
        _note("c1", 0, True),  # and now says it did
        _note("c0", 1, False, deployed_stages=(1, 0)),
        _note("c0", 1, False, deployed_stages=(1,)),
        _note("c0", 1, "yes"),
        _note("ghost", 1, False),
        _note("c2", 4, True, deployed_stages=(1, 2, 4)),  # 3 deployments, 2 passengers
    ]
    for k, note in enumerate(notes):
        assert coord.on_announcement(note, now=0.5 + k) == []
    assert [r.line() for r in coord.drain_reports()] == [
        "carrier 'c1' local: stage 0: the carrier announced continue, the planner had commanded deploy; "
        "the carrier's decision stands",
        "carrier 'c1' local: 2 passengers aboard by the facts",
        "carrier 'c1' deployed_stages: stage 0: now announced as deploy, earlier as continue; "
        "the earlier announcement is kept",
        "carrier 'c0' deployed_stages: [1, 0] is not ascending distinct stages in 0..1; announcement ignored",
        "carrier 'c0' deployed_stages: [1] and deploy = False disagree at stage 1; announcement ignored",
        "carrier 'c0' deploy: not a bool ('yes'); announcement ignored",
        "carrier_id: unknown carrier 'ghost' (carriers: c0, c1, c2); announcement ignored",
        "carrier 'c2' deployed_stages: announces 3 deployments, more than its 2 passengers; "
        "announcement ignored",
    ]
    assert coord.deployments.sum() == 0 and coord.counters["announcements"] == len(notes)


def test_a_take_back_for_an_announcement_is_reported_word_for_word() -> None:
    coord = Coordinator(make_config(passengers=[1, 3, 2]))
    for j in range(3):
        feed_stage(coord, j, [0.0, 50.0, 0.0], now=float(j))
    coord.drain_reports()
    coord.on_announcement(_note("c1", 3, True), now=3.5)
    assert [r.line() for r in coord.drain_reports()] == [
        "carrier 'c1' local: its announced deployments leave no passenger for the deployment commanded at "
        "stage(s) 2: taken back",
        "carrier 'c1' local: decided stage 3 itself (deploy); a fact",
        "carrier 'c1' local: 1 passengers aboard by the facts",
    ]


def test_timeout_and_end_of_mission_reports_word_for_word() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 2], num_stages=3))
    coord.on_point(point("c0", 0, 0.0), 0.0)
    coord.on_tick(1.0)  # c1 is lost at stage 0
    coord.on_point(point("c0", 2, 0.0), 2.0)  # c0 skips stage 1
    assert coord.finished and coord.remaining.tolist() == [0, 2]
    assert [r.line() for r in coord.drain_reports()] == [
        "carrier 'c1' stage: no point for stage 0 within stage_timeout 1s; counted invalid, later stages go "
        "on without it until it reports again",
        "carrier 'c0' stage: skipped stage 1 (reported stage 2)",
        "carrier 'c1' passengers: 2 passengers not deployed: too few valid stages "
        "(timeouts or invalid points)",
    ]


def test_a_hybrid_give_up_is_reported_word_for_word() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0"], passengers=[1], num_stages=6, stage_timeout=2.5),
                        hybrid=True)
    coord.on_point(point("c0", 4, 0.0), 0.0)
    coord.on_tick(2.5)
    assert [r.line() for r in coord.drain_reports() if r.field == "local"] == [
        "carrier 'c0' local: passed stages 0..3 without announcing what it did within stage_timeout 2.5s; "
        "counted as not deployed there until it does",
    ]
    assert coord.stage == 5



@pytest.mark.parametrize("stages", [(True, 2), (1, 1, 2), (-1, 2), (0, 2, 3), None])
def test_deployed_stages_must_be_distinct_stages_up_to_the_announced_one(stages) -> None:
    coord = Coordinator(make_config())
    if stages is None:  # the edges are fine: stage 0 and the announced stage itself
        coord.on_announcement(_note("c1", 2, True, deployed_stages=(0, 2)), now=0.0)
        assert coord.rejected == {} and coord.status()["carriers"]["c1"]["local_stages"] == [0, 1, 2]
        return
    assert coord.on_announcement(_note("c1", 2, True, deployed_stages=stages), now=0.0) == []
    assert coord.rejected == {"deployed_stages": 1} and coord.counters["facts"] == 0


@pytest.mark.parametrize(("value", "seen"), [(0.0, 0.0), (4, 4.0), (-1.0, math.nan), (math.inf, math.nan),
                                             ("x", math.nan), (None, math.nan), (True, math.nan)])
def test_an_announced_value_is_kept_only_when_finite_and_not_negative(value, seen) -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=3))
    coord.on_announcement(_note("c0", 0, False, value=value), now=0.0)
    out = coord.on_point(point("c1", 0, 1.0), 0.0)
    assert (math.isnan(seen) and math.isnan(out[0].value)) or out[0].value == seen


def test_status_before_and_after_a_decision_and_a_stage_0_mission_end() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=4))
    assert coord.status()["last_decide_seconds"] is None
    coord.on_point(last_point("c0", 0, 0.0), 0.0)
    coord.on_point(point("c1", 0, 0.0), 0.0)
    coord.on_point(point("c1", 1, 0.0), 1.0)
    status = coord.status()
    assert [status["carriers"][c]["ended"] for c in ("c0", "c1")] == [True, False]
    assert len(coord.decide_seconds) == 2 and status["last_decide_seconds"] == coord.decide_seconds[1]


def test_thresholds_after_the_mission_finished() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0"], passengers=[2], num_stages=2))
    feed_stage(coord, 0, [0.0])
    feed_stage(coord, 1, [0.0], now=1.0)
    assert coord.finished and coord.remaining.tolist() == [0]
    th = coord.thresholds("c0")
    assert (th.stage, th.stages_remaining, th.passengers, th.table.shape) == (2, 0, 0, (0, 0))
    assert th.prior_spec == {"family": "poisson", "lam": 4.0}
    with pytest.raises(MissionError, match=r"^carrier_id: unknown carrier 'zz' \(carriers: c0\)$"):
        coord.thresholds("zz")


def test_a_taken_back_command_is_sent_again_as_what_happened() -> None:
    coord = Coordinator(make_config(passengers=[1, 3, 2]))
    for j in range(3):
        feed_stage(coord, j, [0.0, 50.0, 0.0], now=float(j))
    coord.on_announcement(_note("c1", 3, True), now=3.5)  # stage 2's deployment is taken back
    cmd = coord.command("c1", 2)
    assert (cmd.deploy, cmd.algorithm) == (False, "local")
    assert coord.command("c1", 1).deploy and coord.command("c1", 1).algorithm == "ssap"
    assert coord.on_point(point("c1", 2, 50.0), 4.0) == [cmd]
    assert coord.command("zz", 2) is None and coord.command("c1", 5) is None


@pytest.mark.parametrize("remaining", ["2", True, 2.0])
def test_a_passenger_count_that_is_not_an_integer_is_ignored(remaining) -> None:
    coord = Coordinator(make_config(carrier_ids=["c0"], passengers=[2], num_stages=3,
                                    trust_carrier_counts=True))
    (cmd,) = coord.on_point(point("c0", 0, 0.0, remaining=remaining), 0.0)
    assert coord.rejected == {"passengers_remaining": 1} and not cmd.deploy
    (rep,) = coord.drain_reports()
    assert rep.message == f"not an integer ({remaining!r}); field ignored"


def test_an_announced_deployment_at_a_stage_seen_invalid_conflicts_from_its_position() -> None:
    """The carrier's word makes the stage valid: its position there now counts for conflicts."""
    coord = Coordinator(radius_config())
    out = run_stage(coord, 0, [("c1", 0.0, (100.0, 0.0, 0.0))])
    out += coord.on_point(point("c0", 0, 0.0, valid=False, position=(0.0, 0.0, 0.0)), 0.0)
    assert [c.deploy for c in out] == [False, False]
    coord.on_announcement(_note("c0", 0, True), now=0.5)  # it did deploy there (value unknown)
    assert coord.deployments[0].tolist() == [True, False, False]
    # c1 at stage 1 is 1 m from that deployment: 7 / 2 < 4 waits (without the conflict it deploys)
    assert [c.deploy for c in run_stage(coord, 1, STAGE1)] == [False, False]


def test_a_mission_ended_at_stage_0_with_passengers_aboard_is_a_warning() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0"], passengers=[2], num_stages=3))
    out = coord.on_point(last_point("c0", 0, 0.0), 0.0)
    assert [c.deploy for c in out] == [True, False, False]  # one valid stage: one passenger forced out
    assert coord.finished  # no later stage waits for it
    (rep,) = [r for r in coord.drain_reports() if r.field == "passengers"]
    assert rep.level == "warning" and rep.message == (
        "1 passengers not deployed: the mission ended (last point at stage 0); still aboard"
    )


def test_a_carrier_that_went_on_after_its_point_is_planned_without_that_stage() -> None:
    coord = Coordinator(make_config())  # passengers 1, 2, 2; Poisson(4); 6 stages
    coord.on_announcement(_note("c2", 0, False), now=0.0)
    assert coord.on_point(point("c2", 0, 20.0), 0.0) == []  # its point arrives, but it went on
    out = feed_stage(coord, 0, [20.0, 20.0, 20.0], skip=[2])
    assert [(c.deploy, c.algorithm) for c in out] == [(True, "ssap"), (True, "ssap"), (False, "local")]
    assert out[2].value == 20.0  # what it saw
    assert out[2].threshold == pytest.approx(stopping(5, 2)[0])  # planned with 5 valid stages left


def test_a_carrier_that_deployed_by_itself_is_planned_with_that_stage() -> None:
    coord = Coordinator(make_config())
    coord.on_announcement(_note("c2", 0, True), now=0.0)
    coord.on_point(point("c2", 0, 0.0), 0.0)
    out = feed_stage(coord, 0, [20.0, 20.0, 20.0], skip=[2])
    assert [(c.deploy, c.algorithm) for c in out] == [(True, "ssap"), (True, "ssap"), (True, "local")]
    assert out[2].threshold == pytest.approx(stopping(6, 2)[0])  # planned with the stage it used


def test_a_carrier_past_a_stage_it_did_not_announce_is_planned_without_it() -> None:
    coord = Coordinator(make_config())
    coord.on_point(point("c2", 0, 20.0), 0.0)
    coord.on_announcement(_note("c2", 2, False), now=0.1)  # at stage 2 already; stage 0 unknown
    out = feed_stage(coord, 0, [20.0, 20.0, 20.0], skip=[2])
    assert [(c.deploy, c.algorithm) for c in out] == [(True, "ssap"), (True, "ssap"), (False, "local")]
    assert out[2].threshold == pytest.approx(stopping(5, 2)[0])


def test_a_refused_announcement_leaves_its_stage_to_the_carriers_point() -> None:
    coord = Coordinator(make_config())  # c0 carries 1
    coord.on_announcement(_note("c0", 1, True, deployed_stages=(0, 1)), now=0.0)  # 2 > 1: refused
    assert coord.rejected == {"deployed_stages": 1}
    coord.on_point(point("c0", 0, 0.0), 0.1)
    feed_stage(coord, 0, [0.0, 0.0, 0.0], now=0.2, skip=[0])
    assert coord.stage == 1
    assert feed_stage(coord, 1, [0.0, 0.0, 0.0], now=1.0, skip=[0]) == []  # stage 1 waits for c0
    (cmd,) = [c for c in coord.on_point(point("c0", 1, 50.0), 1.1) if c.carrier_id == "c0"]
    assert (cmd.deploy, cmd.algorithm) == (True, "ssap")


def test_recovered_observations_feed_the_posterior(tmp_path) -> None:
    from marsupial_deploy_ros.planning.learning import poisson_gamma

    path = str(tmp_path / "j.jsonl")
    cfg = make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=4,
                      prior="poisson_gamma:shape=8,rate=2", learning="team")
    first = Coordinator(cfg, journal_path=path)
    feed_stage(first, 0, [3.0, np.nan])
    feed_stage(first, 1, [1.0, 6.0], now=1.0)
    want = first.posterior().to_spec()
    assert want == poisson_gamma(8.0, 2.0).posterior([3.0, 1.0, 6.0]).to_spec()
    first.close()
    second = Coordinator(cfg, journal_path=path)
    assert second.stage == 2 and second.posterior().to_spec() == want
    second.close()


def test_a_journal_naming_a_carrier_twice_is_refused(tmp_path) -> None:
    path, cfg, header, stage = journal_lines(tmp_path)
    stage["commands"][1]["carrier_id"] = "c0"  # c0, c0 instead of c0, c1
    rewrite(path, header, stage)
    with pytest.raises(MissionError, match=r"stage 0 lists carriers out of order$"):
        Coordinator(cfg, journal_path=str(path))


def test_a_carrier_id_that_is_not_a_string_is_named_so() -> None:
    from marsupial_deploy_ros.mission.coordinator import PointIn

    coord = Coordinator(make_config())
    assert coord.on_point(PointIn(5, 0, True, 1.0), 0.0) == []  # type: ignore[arg-type]
    (rep,) = coord.drain_reports()
    assert rep.line() == "carrier_id: empty or not a string (5); point ignored"


def test_a_valid_duplicate_of_an_invalid_point_is_a_different_value() -> None:
    coord = Coordinator(make_config())
    coord.on_point(point("c0", 0, 0.0, valid=False), 0.0)
    coord.on_point(point("c0", 0, 5.0), 0.0)
    (rep,) = [r for r in coord.drain_reports() if r.field == "stage"]
    assert rep.message == "duplicate point for stage 0 (different value 5.0, first nan kept); ignored"


def test_a_count_equal_to_the_payload_is_believed_without_complaint() -> None:
    coord = trusting(passengers=2)
    coord.on_point(point("c0", 0, 1000.0), 0.0)
    assert coord.remaining.tolist() == [1]
    coord.on_point(point("c0", 1, 0.0, remaining=2), 1.0)  # both aboard: stage 0's release failed
    assert coord.deployments[0, 0] == False and coord.rejected == {}  # noqa: E712


def test_a_journal_naming_the_second_carrier_first_is_refused(tmp_path) -> None:
    path, cfg, header, stage = journal_lines(tmp_path)
    stage["commands"][0]["carrier_id"] = "c1"  # c1, c1 instead of c0, c1
    rewrite(path, header, stage)
    with pytest.raises(MissionError, match=r"stage 0 lists carriers out of order$"):
        Coordinator(cfg, journal_path=str(path))


def test_a_journalled_deployment_contradicting_an_announced_continue_is_refused(tmp_path) -> None:
    path = tmp_path / "j.jsonl"
    cfg = make_config()
    coord = Coordinator(cfg, journal_path=str(path))
    coord.on_announcement(_note("c1", 0, False), now=0.0)  # it went on at stage 0
    out = feed_stage(coord, 0, [0.0, 20.0, 0.0])  # its point arrives too: a valid stage
    assert [(c.deploy, c.algorithm) for c in out[:3]] == [(False, "ssap"), (False, "local"), (False, "ssap")]
    coord.close()

    def contradict(record):
        record["commands"][1]["deploy"] = True

    _edit_last(path, cfg, contradict)
    with pytest.raises(MissionError, match=r"stage 0 contradicts c1's announcement$"):
        Coordinator(cfg, journal_path=str(path))


def test_an_announced_later_deployment_is_journalled_without_overrides_and_replayed(tmp_path) -> None:
    path = tmp_path / "j.jsonl"
    cfg = make_config()
    coord = Coordinator(cfg, journal_path=str(path))
    feed_stage(coord, 0, [0.0, 0.0, 0.0])
    coord.on_announcement(_note("c1", 3, True, deployed_stages=(3,)), now=0.5)  # stages 1..3 ahead
    coord.close()
    record = json.loads(path.read_text().splitlines()[-1])
    assert [f["stage"] for f in record["facts"]] == [1, 2, 3] and "overrides" not in record
    again = Coordinator(cfg, journal_path=str(path))
    assert again.stage == 1 and again.status()["carriers"]["c1"]["local_stages"] == [1, 2, 3]
    out = [c for j in (1, 2, 3) for c in feed_stage(again, j, [0.0, 0.0, 0.0], now=float(j), skip=[1])]
    assert [(c.stage, c.deploy) for c in out if c.carrier_id == "c1"] == [(1, False), (2, False), (3, True)]
    again.close()


def test_a_late_invalid_point_at_a_carriers_last_stage_is_reported() -> None:
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=4))
    feed_stage(coord, 0, [0.0, 0.0])
    coord.on_point(point("c0", 1, 0.0), 1.0)
    coord.on_point(last_point("c1", 1, 0.0), 1.0)  # c1's mission ends with stage 1
    coord.drain_reports()
    for j in (0, 1):  # its stages 0 and 1 were in its schedule: a late point there is news
        coord.on_point(point("c1", j, 0.0, valid=False), 2.0)
        (rep,) = coord.drain_reports()
        assert rep.message == f"stage {j} already decided; its command is sent again"


def test_a_late_point_without_validity_at_a_stage_the_schedule_marks_invalid_is_expected(tmp_path) -> None:
    from types import SimpleNamespace

    from mission_helpers import config_from_parameters

    path = tmp_path / "schedule.yaml"
    path.write_text(
        "carriers: [a, b]\npassengers: 1\nstages: 3\nprior: {family: poisson, lam: 4}\n"
        "valid: {a: [false, true, true], b: [true, true, true]}\n"
    )
    coord = Coordinator(config_from_parameters({"scenario": str(path), "stage_timeout": 1.0}))
    coord.on_point(point("b", 0, 1.0), 0.0)
    coord.drain_reports()
    bare = SimpleNamespace(carrier_id="a", stage=0, value=0.0, position=(0.0, 0.0, 0.0))
    assert len(coord.on_point(bare, 0.1)) == 1 and coord.drain_reports() == []


def test_a_restart_replays_announcements_silently(tmp_path) -> None:
    cfg, path = _history_journal(tmp_path)
    again = Coordinator(cfg, journal_path=str(path))
    assert [(r.field, r.level) for r in again.drain_reports()] == [("journal", "info")]
    again.close()


def test_announcements_and_their_payload_check_raise_no_numpy_warning() -> None:
    # Accepted, contradicting and beyond-the-payload announcements, the stages they decide and the
    # reports, all under numpy's errstate(all="raise"): no floating-point or division warning anywhere.
    from marsupial_deploy_ros.mission.coordinator import Announcement

    coord = Coordinator(make_config())
    with np.errstate(all="raise"):
        coord.on_announcement(Announcement("c1", 0, True, local=True, value=2.0), now=0.0)
        out = feed_stage(coord, 0, [20.0, 1.0, 1.0])
        assert [(c.carrier_id, c.deploy) for c in out] == [("c0", True), ("c1", True), ("c2", False)]
        coord.on_announcement(Announcement("c2", 1, True, deployed_stages=(0, 1)), now=1.0)
        coord.on_announcement(Announcement("c1", 2, True, deployed_stages=(0, 1, 2)), now=1.1)
        assert coord.rejected["deployed_stages"] == 1  # c1 (2 passengers) announced 3 deployments
        assert coord.remaining.tolist() == [0, 1, 1]  # c2's stage-1 deployment counts once decided
        out = feed_stage(coord, 1, [1.0, 1.0, 1.0], now=2.0)  # c0 has no passenger left: not allowed
    # decided once c0 and c1 are in (c2's deployment is a fact); c2's point gets its command again
    got = [(c.carrier_id, c.deploy) for c in out]
    assert got == [("c0", False), ("c1", False), ("c2", True), ("c2", True)]
    assert coord.remaining.tolist() == [0, 1, 0]
    assert coord.status()["carriers"]["c2"]["overridden_stages"] == [0]


@pytest.mark.parametrize("stages", [(0, 2.5), (0.0, 2), ("0", 2), (np.float64(0.0), 2)])
def test_deployed_stages_that_are_not_integers_are_refused(stages) -> None:
    # int() would truncate 2.5 to stage 2 (or parse "0"): a stage that is not an integer is bad input.
    coord = Coordinator(make_config())
    assert coord.on_announcement(_note("c1", 2, True, deployed_stages=stages), now=0.0) == []
    assert coord.rejected == {"deployed_stages": 1} and coord.counters["facts"] == 0
    (rep,) = coord.drain_reports()
    assert "is not ascending distinct stages in 0..2; announcement ignored" in rep.message


@pytest.mark.parametrize("stage", [2.0, 2.5, "2"])
def test_an_announced_stage_that_is_not_an_integer_is_refused(stage) -> None:
    coord = Coordinator(make_config())
    assert coord.on_announcement(_note("c1", stage, True), now=0.0) == []
    assert coord.rejected == {"stage": 1} and coord.counters["facts"] == 0


def test_numpy_integer_stages_are_accepted() -> None:
    coord = Coordinator(make_config())
    note = _note("c1", np.int64(2), True, deployed_stages=np.array([0, 2], dtype=np.int32))
    coord.on_announcement(note, now=0.0)
    assert coord.rejected == {} and coord.status()["carriers"]["c1"]["local_stages"] == [0, 1, 2]


def test_a_second_last_point_after_a_mission_ended_at_stage_0_changes_nothing() -> None:
    # c0's mission ends with stage 0; a later `last` point neither ends it again nor moves its end.
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[2, 2], num_stages=4))
    coord.on_point(last_point("c0", 0, 0.0), 0.0)
    coord.on_point(point("c1", 0, 0.0), 0.0)
    assert [r.line() for r in coord.drain_reports()] == [
        "carrier 'c0' last: mission ended (last point at stage 0); "
        "later stages are not planned for this carrier"
    ]
    coord.on_point(last_point("c0", 1, 0.0), 1.0)
    coord.on_point(point("c1", 1, 0.0), 1.0)
    assert [r.line() for r in coord.drain_reports()] == [
        "carrier 'c0' valid: stage 1 is invalid in the scenario schedule; counted invalid"
    ]
    assert coord.status()["carriers"]["c0"]["ended"] and coord.thresholds("c0").stages_remaining == 0


def test_prepare_does_nothing_for_fixed_priors_and_a_failure_only_warns(monkeypatch) -> None:
    import marsupial_deploy_ros.planning.evaluation as evaluation

    coord = Coordinator(make_config())  # poisson: fixed priors, nothing to prepare
    feed_stage(coord, 0, [1.0, 1.0, 1.0])
    assert coord.prepare() == 0 and coord.prepare_seconds == []

    def broken(*args):
        raise RuntimeError("no tables")

    coord = Coordinator(make_config(prior="cmp_refit:lam=3,nu=0.9,weight=4"))
    monkeypatch.setattr(evaluation, "preparing_stage", broken)
    feed_stage(coord, 0, [1.0, 1.0, 1.0])
    coord.drain_reports()
    assert coord.prepare() == 0 and coord.prepare_seconds == []
    assert [r.line() for r in coord.drain_reports()] == [
        "algorithm: preparing stage 1 failed (RuntimeError: 'no tables'); it is decided without"
    ]
    assert coord.prepare() == 0 and coord.drain_reports() == []  # once per decided stage
    assert len(feed_stage(coord, 1, [1.0, 1.0, 1.0], now=1.0)) == 3  # the mission goes on


def test_a_carrier_whose_count_agrees_does_not_stop_the_next_take_back() -> None:
    coord = Coordinator(
        make_config(carrier_ids=["c0", "c1"], passengers=[2, 2], num_stages=5, trust_carrier_counts=True)
    )
    assert [c.deploy for c in feed_stage(coord, 0, [0.0, 1000.0])] == [False, True]
    coord.on_point(point("c0", 1, 0.0, remaining=2), 1.0)  # agrees with the planner's count
    coord.on_point(point("c1", 1, 0.0, remaining=2), 1.0)  # c1's stage-0 release failed
    assert coord.deployments[:, 0].tolist() == [False, False]
    assert coord.status()["counters"]["returned"] == 1


def test_a_decision_is_timed_as_its_end_less_its_start(monkeypatch) -> None:
    # A scripted clock whose readings are 1, 10, 100, ...: each decision's seconds is the difference of
    # two of its readings (end % start would be 0).
    import itertools
    import time
    from types import SimpleNamespace

    import marsupial_deploy_ros.mission.coordinator as coordinator

    readings: list[float] = []
    ticks = itertools.count()

    def now() -> float:
        readings.append(10.0 ** next(ticks))
        return readings[-1]

    monkeypatch.setattr(coordinator, "time", SimpleNamespace(perf_counter=now, monotonic=time.monotonic))
    coord = Coordinator(make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=4))
    feed_stage(coord, 0, [1.0, 1.0])
    diffs = {b - a for i, a in enumerate(readings) for b in readings[i + 1 :]}
    assert len(coord.decide_seconds) == 1 and coord.decide_seconds[0] in diffs


def test_a_posterior_that_cannot_be_written_is_one_error_with_the_system_reason(tmp_path) -> None:
    from mission_helpers import feed_mission

    out = tmp_path / "missing" / "posterior.yaml"  # its directory does not exist
    coord = Coordinator(make_config(prior="poisson_gamma:shape=8,rate=2", prior_out=str(out)))
    feed_mission(coord, np.ones((3, 6)))
    assert coord.finished and not out.exists()
    errors = [r.message for r in coord.drain_reports() if r.field == "prior_out" and r.level == "error"]
    assert errors == [f"cannot write {out}: No such file or directory"]


def test_the_report_window_restarts_after_its_period_whatever_the_clock_reads(monkeypatch) -> None:
    # The window opened at 2.0 s has passed at 4.0 s (4.0 - 2.0 >= 1 s; 4.0 % 2.0 would be 0).
    import marsupial_deploy_ros.mission.coordinator as coordinator

    clock = [2.0]
    monkeypatch.setattr(coordinator.time, "monotonic", lambda: clock[0])
    coord = Coordinator(make_config())
    for _ in range(coordinator.REPORT_BURST + 1):
        coord.on_point(point("c0", 0, -1.0), 0.0)
    assert coord.counters["reports_suppressed"] == 1
    coord.drain_reports()
    clock[0] = 4.0
    for _ in range(coordinator.REPORT_BURST):
        coord.on_point(point("c0", 0, -1.0), 0.0)
    assert len([r for r in coord.drain_reports() if r.field == "value"]) == coordinator.REPORT_BURST
    assert coord.counters["reports_suppressed"] == 1
