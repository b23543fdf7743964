"""Announced local decisions (hybrid mode): facts the coordinator journals, replays and plans around."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mission_helpers import feed_stage, make_config, point

from marsupial_deploy_ros.mission.coordinator import LOCAL, Announcement, Coordinator
from marsupial_deploy_ros.mission.errors import MissionError


def _fields(coord: Coordinator) -> list[str]:
    return [r.field for r in coord.drain_reports()]


def _lines(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_a_local_decision_at_an_undecided_stage_is_the_carriers_command(tmp_path) -> None:
    path = tmp_path / "j.jsonl"
    coord = Coordinator(make_config(), journal_path=str(path))
    feed_stage(coord, 0, [1.0, 1.0, 1.0])
    # c1's point for stage 1 never reaches the planner; c1 decides by itself and announces it
    out = feed_stage(coord, 1, [1.0, 1.0, 1.0], now=1.0, skip=[1])
    assert out == [] and coord.stage == 1
    out = coord.on_announcement(Announcement("c1", 1, True, local=True, value=0.5), now=1.5)
    assert [(c.carrier_id, c.deploy) for c in out] == [("c0", False), ("c1", True), ("c2", False)]
    assert out[1].algorithm == LOCAL and out[0].algorithm == "ssap"
    assert out[1].value == 0.5  # what the carrier saw (the planner never got the point)
    assert coord.remaining.tolist() == [1, 1, 2]
    status = coord.status()
    assert status["carriers"]["c1"]["local_stages"] == [1]
    assert status["counters"]["facts"] == 1
    kinds = [r["kind"] for r in _lines(path)]
    assert kinds == ["header", "stage", "announced", "stage"]  # written before it is applied
    assert _lines(path)[0]["version"] == 3
    assert "local" in _fields(coord)


def test_a_local_continue_where_the_planner_would_deploy_stands(tmp_path) -> None:
    coord = Coordinator(make_config())
    coord.on_announcement(Announcement("c2", 0, False, local=True), now=0.0)
    out = feed_stage(coord, 0, [20.0, 20.0, 20.0])  # ssap deploys everyone at 20 ...
    # decided once c0 and c1 are in (c2 is not waited for); c2's late point gets its command again
    assert [(c.carrier_id, c.deploy) for c in out] == [
        ("c0", True),
        ("c1", True),
        ("c2", False),  # ... but c2 already went on
        ("c2", False),
    ]
    assert coord.remaining.tolist() == [0, 1, 2]


def test_an_announcement_contradicting_an_issued_command_wins_with_a_warning(tmp_path) -> None:
    path = tmp_path / "j.jsonl"
    coord = Coordinator(make_config(), journal_path=str(path))
    out = feed_stage(coord, 0, [20.0, 1.0, 1.0])
    assert out[0].deploy and coord.remaining[0] == 0
    coord.drain_reports()
    # the command came too late: c0 had already gone on by itself
    coord.on_announcement(Announcement("c0", 0, False, local=True), now=0.5)
    reports = coord.drain_reports()
    assert any(r.level == "warning" and r.field == "local" and "stands" in r.message for r in reports)
    assert coord.remaining[0] == 1 and not coord.deployments[0, 0]
    assert coord.status()["carriers"]["c0"]["overridden_stages"] == [0]
    record = _lines(path)[-1]
    assert record["kind"] == "announced" and record["overrides"] == [0]  # the journal says so too
    assert coord.counters["overrides"] == 1
    resent = coord.on_point(point("c0", 0, 20.0), 1.0)  # the stored command is the fact now
    assert len(resent) == 1 and not resent[0].deploy and resent[0].algorithm == LOCAL
    # and the rest of the mission is planned with its passenger still aboard
    for j in range(1, 6):
        feed_stage(coord, j, [1.0, 1.0, 1.0], now=float(j))
    assert coord.finished and coord.deployments.sum(axis=1).tolist() == [1, 2, 2]
    assert coord.deployments[0, 1:].sum() == 1


def test_a_local_deployment_takes_back_a_commanded_one_beyond_the_payload() -> None:
    coord = Coordinator(make_config())
    feed_stage(coord, 0, [1.0, 1.0, 1.0])
    out = feed_stage(coord, 1, [30.0, 1.0, 1.0])
    assert out[0].deploy  # commanded at stage 1 (c0 carries one passenger)
    # c0 never heard stage 0's "continue" in time and deployed there by itself
    coord.on_announcement(Announcement("c0", 1, False, local=False, deployed_stages=(0,)), now=2.0)
    dep = coord.deployments
    assert dep[0].tolist()[:2] == [True, False] and coord.remaining[0] == 0
    assert coord.command("c0", 1).deploy is False
    assert coord.status()["carriers"]["c0"]["overridden_stages"] == [0, 1]


def test_never_two_decisions_for_one_pair_and_never_more_than_carried() -> None:
    coord = Coordinator(make_config())
    coord.on_announcement(Announcement("c1", 0, True), now=0.0)
    coord.on_announcement(Announcement("c1", 0, True), now=0.1)  # the same again: nothing new
    assert coord.counters["facts"] == 1
    coord.drain_reports()
    coord.on_announcement(Announcement("c1", 0, False), now=0.2)  # contradicts its own word
    assert coord.rejected.get("deployed_stages") == 1
    # three deployments announced by a carrier holding two: refused whole
    coord.on_announcement(Announcement("c1", 3, True, deployed_stages=(0, 1, 3)), now=0.3)
    assert coord.rejected["deployed_stages"] == 2
    assert any(r.level == "error" and "more than its 2" in r.message for r in coord.drain_reports())
    feed_stage(coord, 0, [1.0, 1.0, 1.0])
    assert coord.deployments[1].sum() == 1 and coord.status()["carriers"]["c1"]["local_stages"] == [0]


@pytest.mark.parametrize(
    ("note", "field"),
    [
        (Announcement("zz", 0, True), "carrier_id"),
        (Announcement("c0", 6, True), "stage"),
        (Announcement("c0", -1, True), "stage"),
        (Announcement("c0", 2, "yes"), "deploy"),  # type: ignore[arg-type]
        (Announcement("c0", 2, True, deployed_stages=(2, 1)), "deployed_stages"),
        (Announcement("c0", 2, True, deployed_stages=(3,)), "deployed_stages"),
        (Announcement("c0", 2, False, deployed_stages=(2,)), "deployed_stages"),
        (Announcement("c0", 2, True, deployed_stages=("a",)), "deployed_stages"),  # type: ignore[arg-type]
    ],
)
def test_a_malformed_announcement_is_rejected_naming_the_field(note, field) -> None:
    coord = Coordinator(make_config())
    assert coord.on_announcement(note, now=0.0) == []
    assert coord.rejected == {field: 1} and coord.counters["facts"] == 0
    assert [r.field for r in coord.drain_reports()] == [field]


def test_a_deployment_at_a_stage_the_schedule_marks_invalid_is_refused(tmp_path) -> None:
    scenario = tmp_path / "s.yaml"
    scenario.write_text(
        "carriers: [c0, c1]\npassengers: [1, 1]\nstages: 4\nprior: {family: poisson, lam: 4}\n"
        "valid: {c0: [true, false, true, true], c1: [true, true, true, true]}\n"
    )
    coord = Coordinator(make_config(scenario=str(scenario), carrier_ids=[], passengers=[], num_stages=0))
    coord.on_announcement(Announcement("c0", 1, True), now=0.0)
    assert coord.rejected == {"deploy": 1} and coord.counters["facts"] == 0


def test_a_restart_replays_the_announcements_with_the_stages(tmp_path) -> None:
    path = str(tmp_path / "j.jsonl")
    cfg = make_config()
    first = Coordinator(cfg, journal_path=path)
    feed_stage(first, 0, [20.0, 1.0, 1.0])
    first.on_announcement(Announcement("c0", 0, False), now=0.5)  # overrides stage 0
    first.on_announcement(Announcement("c2", 1, True, value=7.0), now=0.6)  # ahead of the planner
    feed_stage(first, 1, [1.0, 1.0, 9.0], now=1.0, skip=[2])
    before, status = first.deployments, first.status()
    del first  # killed

    second = Coordinator(cfg, journal_path=path)
    assert second.stage == 2
    np.testing.assert_array_equal(second.deployments, before)
    keys = ("remaining", "deployed_stages", "local_stages", "overridden_stages")
    for cid, info in second.status()["carriers"].items():
        assert {k: info[k] for k in keys} == {k: status["carriers"][cid][k] for k in keys}
    assert status["carriers"]["c2"]["local_stages"] == [1]
    assert second.command("c0", 0).deploy is False and second.command("c2", 1).algorithm == LOCAL
    report = [r.message for r in second.drain_reports() if r.field == "journal"]
    assert report and "recovered 2 decided stages and 2 announced decisions" in report[0]
    second.on_announcement(Announcement("c2", 1, True), now=2.0)  # heard again: nothing new
    assert second.counters["facts"] == 2


def test_after_a_restart_the_carriers_history_fills_the_stages_decided_meanwhile(tmp_path) -> None:
    """The planner died after stage 1; the carriers went on alone to stage 3. Back, it resumes from
    the journal and takes their deployed_stages as facts: it never waits for, or re-decides, a
    stage a carrier has passed, and never deploys a carrier beyond its payload."""
    path = str(tmp_path / "j.jsonl")
    cfg = make_config()
    first = Coordinator(cfg, journal_path=path)
    feed_stage(first, 0, [1.0, 1.0, 1.0])
    feed_stage(first, 1, [1.0, 9.0, 1.0], now=1.0)
    assert first.deployments[:, :2].sum(axis=1).tolist() == [0, 1, 0]
    del first

    second = Coordinator(cfg, journal_path=path)
    assert second.stage == 2
    # each carrier's latest FleetState: c0 deployed at 2, c1 at 1 (commanded) and 3, c2 at 3
    out = []
    out += second.on_announcement(Announcement("c0", 3, False, deployed_stages=(2,)), now=5.0)
    out += second.on_announcement(Announcement("c1", 3, True, deployed_stages=(1, 3)), now=5.0)
    out += second.on_announcement(Announcement("c2", 3, True, deployed_stages=(3,)), now=5.0)
    assert second.stage == 4  # stages 2 and 3 decided by the carriers' facts, without points
    assert {c.algorithm for c in out} == {LOCAL}
    assert second.remaining.tolist() == [0, 0, 1]
    for j in (4, 5):
        feed_stage(second, j, [1.0, 1.0, 1.0], now=6.0 + j)
    assert second.finished
    dep = second.deployments
    assert dep.sum(axis=1).tolist() == [1, 2, 2]
    assert dep[:, :4].tolist() == [
        [False, False, True, False],
        [False, True, False, True],
        [False, False, False, True],
    ]


def test_version_2_journals_are_read_and_a_damaged_announcement_is_refused(tmp_path) -> None:
    path = tmp_path / "j.jsonl"
    cfg = make_config()
    first = Coordinator(cfg, journal_path=str(path))
    feed_stage(first, 0, [1.0, 1.0, 1.0])
    first.close()
    lines = _lines(path)
    lines[0]["version"] = 2
    path.write_text("".join(json.dumps(r) + "\n" for r in lines))
    again = Coordinator(cfg, journal_path=str(path))
    assert again.stage == 1
    again.close()

    lines[0]["version"] = 3
    bad = {"kind": "announced", "carrier_id": "c0", "facts": [{"stage": 0, "deploy": 1}], "returned": []}
    path.write_text("".join(json.dumps(r) + "\n" for r in [*lines, bad]))
    with pytest.raises(MissionError, match=r"line 3 .*facts\[0\]"):
        Coordinator(cfg, journal_path=str(path))
    lines[0]["version"] = 2  # a version 2 file holds no announcements
    ok = {"kind": "announced", "carrier_id": "c0", "facts": [], "returned": []}
    path.write_text("".join(json.dumps(r) + "\n" for r in [*lines, ok]))
    with pytest.raises(MissionError, match="unknown kind"):
        Coordinator(cfg, journal_path=str(path))


def test_random_points_and_announcements_keep_every_invariant(tmp_path) -> None:
    """Seeded random missions: points lost, carriers announcing (locally, late, contradicting),
    restarts. Every fact holds in the books, no carrier beyond its payload, deployments only at
    valid stages; a restart reproduces the books exactly."""
    for seed in range(12):
        rng = np.random.default_rng(seed)
        path = tmp_path / f"j{seed}.jsonl"
        cfg = make_config()
        coord = Coordinator(cfg, journal_path=str(path))
        truth = np.zeros((3, 6), dtype=bool)  # what the carriers did (their own books)
        told = {}
        now = 0.0
        for j in range(6):
            for c, cid in enumerate(coord.carriers):
                now += 0.1
                if rng.random() < 0.7:
                    coord.on_point(point(cid, j, float(rng.poisson(4))), now)
                if rng.random() < 0.4:
                    deploy = bool(rng.random() < 0.4) and truth[c].sum() < cfg.passengers[c]
                    if told.get((c, j), deploy) == deploy and not truth[c, j + 1 :].any():
                        truth[c, j] = deploy
                        told[(c, j)] = deploy
                        ks = tuple(int(k) for k in np.flatnonzero(truth[c, : j + 1]))
                        coord.on_announcement(Announcement(cid, j, deploy, deployed_stages=ks), now)
            now += 2.0
            coord.on_tick(now)
            if rng.random() < 0.3:
                books = coord.deployments
                coord.close()
                coord = Coordinator(cfg, journal_path=str(path))
                np.testing.assert_array_equal(coord.deployments, books)
        dep = coord.deployments
        assert np.all(dep.sum(axis=1) <= np.asarray(cfg.passengers)), seed
        for (c, j), deploy in told.items():
            assert dep[c, j] == deploy, (seed, c, j)
        coord.close()


def test_hybrid_waits_for_the_history_of_a_carrier_that_passed_a_stage_unheard(tmp_path) -> None:
    """Back after a crash, points of a later stage arrive before the carriers' FleetStates: in
    hybrid mode the planner does not plan blind over the stages they decided meanwhile; it waits
    for their announcements (or stage_timeout) and then plans stage 3 with their deployments."""
    path = str(tmp_path / "j.jsonl")
    cfg = make_config()
    first = Coordinator(cfg, journal_path=path, hybrid=True)
    feed_stage(first, 0, [1.0, 1.0, 1.0])
    del first
    second = Coordinator(cfg, journal_path=path, hybrid=True)
    assert feed_stage(second, 3, [9.0, 9.0, 9.0], now=3.0) == []  # carriers are at stage 3 already
    assert second.stage == 1
    out = second.on_announcement(Announcement("c0", 2, False, deployed_stages=(1,)), now=3.1)
    out += second.on_announcement(Announcement("c1", 2, True, deployed_stages=(1, 2)), now=3.1)
    assert second.stage == 1  # c2 still unheard
    out += second.on_announcement(Announcement("c2", 2, False, deployed_stages=()), now=3.2)
    assert second.stage == 4
    stage3 = {c.carrier_id: c.deploy for c in out if c.stage == 3}
    assert stage3 == {"c0": False, "c1": False, "c2": True}  # c0 and c1 have no passenger left
    assert second.deployments.sum(axis=1).tolist() == [1, 2, 1]

    # without hybrid mode the same points decide at once (stages 1, 2 count as skipped)
    blind = Coordinator(cfg)
    feed_stage(blind, 0, [1.0, 1.0, 1.0])
    feed_stage(blind, 3, [9.0, 9.0, 9.0], now=3.0)
    assert blind.stage == 4


def test_hybrid_a_carrier_that_never_tells_times_out() -> None:
    coord = Coordinator(make_config(stage_timeout=1.0), hybrid=True)
    feed_stage(coord, 1, [1.0, 1.0, 1.0], now=0.0)
    assert coord.stage == 0 and coord.on_tick(0.5) == []
    out = coord.on_tick(1.5)
    assert coord.stage == 2 and not any(c.deploy for c in out if c.stage == 0)  # stage 1: its points
    assert coord.counters["timeouts"] == 3 and not any(i["lost"] for i in coord.status()["carriers"].values())
    assert [r.field for r in coord.drain_reports()].count("local") == 3


def test_a_reported_count_never_takes_back_an_announced_deployment() -> None:
    coord = Coordinator(make_config(trust_carrier_counts=True))
    coord.on_announcement(Announcement("c1", 0, True, deployed_stages=(0,)), now=0.0)
    feed_stage(coord, 0, [1.0, 1.0, 1.0])
    assert coord.remaining[1] == 1
    coord.on_point(point("c0", 1, 1.0), 1.0)
    coord.on_point(point("c1", 1, 1.0, remaining=2), 1.0)  # says nothing was deployed
    coord.on_point(point("c2", 1, 1.0), 1.0)
    assert coord.stage == 2 and coord.deployments[1, 0]  # the fact stands


def test_a_journal_whose_overrides_disagree_with_its_books_is_refused(tmp_path) -> None:
    path = tmp_path / "j.jsonl"
    cfg = make_config()
    coord = Coordinator(cfg, journal_path=str(path))
    feed_stage(coord, 0, [20.0, 1.0, 1.0])
    coord.on_announcement(Announcement("c1", 0, False), now=0.5)  # agrees with its command
    coord.close()
    lines = _lines(path)
    assert lines[-1]["kind"] == "announced" and "overrides" not in lines[-1]  # local, nothing overridden
    lines[-1]["overrides"] = [0]
    path.write_text("".join(json.dumps(r) + "\n" for r in lines))
    with pytest.raises(MissionError, match="overrides of c1 do not match"):
        Coordinator(cfg, journal_path=str(path))


def test_an_announcement_rejected_whole_moves_nothing() -> None:
    """Beyond the payload or at an invalid stage, a rejected announcement leaves the books as they were:
    where the carrier was last heard, what it told, and so what a restart from the journal recovers."""
    coord = Coordinator(make_config())
    before = coord.status()["carriers"]["c1"]
    coord.on_announcement(Announcement("c1", 3, True, deployed_stages=(0, 1, 3)), now=0.3)
    assert coord.rejected["deployed_stages"] == 1
    assert coord.status()["carriers"]["c1"] == before
    assert coord.counters["facts"] == 0 and not coord.deployments.any()
