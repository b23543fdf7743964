"""Journal: write-ahead, recovery after a restart, torn and damaged files, wrong configuration."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mission_helpers import feed_mission, feed_stage, make_config, point

from marsupial_deploy_ros.mission.coordinator import Coordinator
from marsupial_deploy_ros.mission.errors import MissionError


def observations(seed: int = 5, shape=(3, 6)) -> np.ndarray:
    obs = np.random.default_rng(seed).poisson(4.0, size=shape).astype(float)
    obs[1, 1] = np.nan
    return obs


def test_every_decided_stage_is_one_line_on_disk_before_its_commands(tmp_path) -> None:
    path = tmp_path / "journal.jsonl"
    coord = Coordinator(make_config(), journal_path=str(path))
    lines = path.read_text().splitlines()
    assert [json.loads(line)["kind"] for line in lines] == ["header"]
    commands = feed_stage(coord, 0, [5.0, 9.0, 1.0])
    lines = path.read_text().splitlines()
    assert len(lines) == 2
    record = json.loads(lines[1])
    assert record["kind"] == "stage" and record["stage"] == 0
    assert [c["deploy"] for c in record["commands"]] == [c.deploy for c in commands]
    assert [c["carrier_id"] for c in record["commands"]] == ["c0", "c1", "c2"]


def test_restart_recovers_and_finishes_without_redeploying(tmp_path) -> None:
    path = str(tmp_path / "journal.jsonl")
    obs = observations()
    cfg = make_config(algorithm="mcts_ssap", iterations=30)
    first = Coordinator(cfg, journal_path=path)
    for j in range(3):
        feed_stage(first, j, obs[:, j], now=float(j))
    before = first.deployments
    remaining = first.remaining.copy()
    del first  # "killed": nothing but the journal survives

    second = Coordinator(cfg, journal_path=path)
    assert second.stage == 3
    np.testing.assert_array_equal(second.deployments, before)
    np.testing.assert_array_equal(second.remaining, remaining)
    assert any(r.field == "journal" and "recovered 3" in r.message for r in second.drain_reports())
    # points for recovered stages get the journalled commands back (idempotent)
    again = second.on_point(point("c0", 1, 0.0), 10.0)
    assert len(again) == 1 and again[0].deploy == bool(before[0, 1])
    for j in range(3, 6):
        feed_stage(second, j, obs[:, j], now=float(j))
    assert second.finished
    final = second.deployments
    assert np.array_equal(final[:, :3], before[:, :3])  # every pre-restart deployment kept
    assert final.sum(axis=1).tolist() == [1, 2, 2]  # every passenger, none beyond the payload
    assert not np.any(final & np.isnan(obs))


def test_restart_with_deterministic_planner_equals_an_uninterrupted_run(tmp_path) -> None:
    obs = observations(9)
    cfg = make_config()
    whole = Coordinator(cfg)
    feed_mission(whole, obs)
    path = str(tmp_path / "j.jsonl")
    a = Coordinator(cfg, journal_path=path)
    for j in range(2):
        feed_stage(a, j, obs[:, j])
    b = Coordinator(cfg, journal_path=path)
    for j in range(2, 6):
        feed_stage(b, j, obs[:, j])
    np.testing.assert_array_equal(b.deployments, whole.deployments)


def test_torn_last_line_is_dropped_and_cut(tmp_path) -> None:
    path = tmp_path / "j.jsonl"
    cfg = make_config()
    coord = Coordinator(cfg, journal_path=str(path))
    feed_stage(coord, 0, [1.0, 1.0, 1.0])
    feed_stage(coord, 1, [1.0, 1.0, 1.0])
    data = path.read_bytes()
    path.write_bytes(data[:-20])  # killed while writing stage 1: it was never published
    coord = Coordinator(cfg, journal_path=str(path))
    assert coord.stage == 1
    reports = coord.drain_reports()
    assert any(r.field == "journal" and "torn" in r.message for r in reports)
    feed_stage(coord, 1, [1.0, 1.0, 1.0])
    kinds = [json.loads(line)["kind"] for line in path.read_text().splitlines()]
    assert kinds == ["header", "stage", "resume", "stage"]


def test_damaged_middle_line_refuses_to_start(tmp_path) -> None:
    path = tmp_path / "j.jsonl"
    cfg = make_config()
    coord = Coordinator(cfg, journal_path=str(path))
    for j in range(3):
        feed_stage(coord, j, [1.0, 1.0, 1.0])
    lines = path.read_text().splitlines(keepends=True)
    lines[2] = "{garbage\n"
    path.write_text("".join(lines))
    with pytest.raises(MissionError, match=r"journal: line 3 of .* damaged"):
        Coordinator(cfg, journal_path=str(path))


def test_journal_of_another_configuration_is_refused(tmp_path) -> None:
    path = str(tmp_path / "j.jsonl")
    coord = Coordinator(make_config(), journal_path=path)
    feed_stage(coord, 0, [1.0, 1.0, 1.0])
    with pytest.raises(MissionError, match="another configuration"):
        Coordinator(make_config(passengers=[2, 2, 2]), journal_path=path)
    # the stage timeout and the algorithm do not define the mission: allowed
    Coordinator(make_config(stage_timeout=9.0, algorithm="random"), journal_path=path)


def test_journal_claiming_more_deployments_than_the_payload_is_refused(tmp_path) -> None:
    path = tmp_path / "j.jsonl"
    cfg = make_config(carrier_ids=["c0"], passengers=1, num_stages=3)
    coord = Coordinator(cfg, journal_path=str(path))
    feed_stage(coord, 0, [100.0])
    lines = path.read_text().splitlines()
    stage0 = json.loads(lines[1])
    stage1 = json.loads(lines[1])
    stage1["stage"] = 1
    for c in stage1["commands"]:
        c["stage"] = 1
    assert stage0["commands"][0]["deploy"]
    path.write_text("\n".join([lines[0], lines[1], json.dumps(stage1)]) + "\n")
    with pytest.raises(MissionError, match="more passengers"):
        Coordinator(cfg, journal_path=str(path))


@pytest.mark.parametrize(
    "content",
    ['{"kind": "stage"}\n', "[1, 2]\n", '{"kind": "header", "fingerprint": "x"}\n'],
)
def test_foreign_files_are_refused(tmp_path, content) -> None:
    path = tmp_path / "j.jsonl"
    path.write_text(content)
    with pytest.raises(MissionError, match="journal:"):
        Coordinator(make_config(), journal_path=str(path))


def test_directory_as_journal_is_refused(tmp_path) -> None:
    with pytest.raises(MissionError, match="directory"):
        Coordinator(make_config(), journal_path=str(tmp_path))


def test_a_failed_journal_write_publishes_nothing_and_retries(tmp_path, monkeypatch) -> None:
    path = tmp_path / "j.jsonl"
    coord = Coordinator(make_config(), journal_path=str(path))
    journal = coord._journal
    real = journal.append_stage

    def full_disk(*args, **kwargs):
        raise MissionError(f"journal: cannot write {path}: No space left on device")

    monkeypatch.setattr(journal, "append_stage", full_disk)
    with pytest.raises(MissionError, match="No space"):
        feed_stage(coord, 0, [1.0, 2.0, 3.0])
    assert coord.stage == 0 and coord.deployments.sum() == 0  # nothing decided, nothing to publish
    monkeypatch.setattr(journal, "append_stage", real)
    out = coord.on_tick(100.0)  # the kept points are decided as soon as the journal works again
    assert [c.stage for c in out] == [0, 0, 0] and [c.value for c in out] == [1.0, 2.0, 3.0]
