"""Release bookkeeping: once per stage, passengers in order, retries with a deadline, confirmation."""

from __future__ import annotations

import pytest

from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.mission.release import OnNoAnswer, Phase, ReleaseBook, ReleaseSettings


def book(**kw) -> ReleaseBook:
    return ReleaseBook(ReleaseSettings(passengers=("d1", "d2"), retry_period=1.0, release_deadline=5.0, **kw))


def test_release_once_per_stage_in_order():
    b = book()
    rel = b.on_command(3, True, 0.0)
    assert rel is not None and rel.passenger == "d1" and b.remaining == 1
    assert b.on_command(3, True, 0.1) is None and b.duplicates == 1  # a re-sent command
    assert [r.stage for r in b.due(0.0)] == [3]
    assert b.due(0.5) == []  # the attempt's result is not in yet
    b.attempt_result(3, True, 0.6)
    assert b.released == ["d1"] and b.remaining == 1
    assert b.on_command(4, False, 1.0) is None and b.on_command(4, True, 1.1) is None
    assert b.on_command(5, True, 2.0).passenger == "d2"
    b.due(2.0)
    b.attempt_result(5, True, 2.1)
    assert b.released == ["d1", "d2"] and b.remaining == 0
    none = b.on_command(6, True, 3.0)
    assert none.phase is Phase.NONE_ABOARD and b.released == ["d1", "d2"]
    assert any(e.level == "error" for e in b.drain_events())


def test_failed_attempts_retry_until_the_deadline_then_the_passenger_stays_aboard():
    b = book()
    b.on_command(0, True, 0.0)
    t, attempts = 0.0, 0
    while t < 6.0:
        for rel in b.due(t):
            attempts += 1
            b.attempt_result(rel.stage, False, t, "no listener")
        t += 0.25
    assert attempts == 5  # at 0, 1, 2, 3, 4 s; the deadline is 5 s
    assert b.releases[0].phase is Phase.FAILED and b.aboard == ["d2", "d1"] and b.released == []
    # the next command tries d2 (d1 went last in line), the one after d1 again
    assert b.on_command(1, True, 7.0).passenger == "d2"
    assert b.on_command(2, True, 7.0).passenger == "d1" and b.aboard == []
    b.attempt_result(0, True, 7.1)  # stage 0's last attempt did work: d1 left after all
    assert b.releases[0].phase is Phase.RELEASED and b.releases[2].phase is Phase.NONE_ABOARD
    b.due(7.2)
    b.attempt_result(1, True, 7.3)
    assert b.released == ["d1", "d2"]  # each once


def test_late_success_after_the_deadline_counts_once():
    b = book()
    b.on_command(0, True, 0.0)
    b.due(0.0)  # attempt in flight, no answer
    b.due(5.0)  # deadline: failed, d1 back aboard (last)
    assert b.aboard == ["d2", "d1"]
    b.attempt_result(0, True, 5.5)
    assert b.aboard == ["d2"] and b.released == ["d1"]


@pytest.mark.parametrize(
    ("answer", "phase", "aboard"), [(True, Phase.RELEASING, ["d2"]), (False, Phase.SKIPPED, ["d1", "d2"])]
)
def test_operator_answer(answer, phase, aboard):
    b = book(require_confirmation=True, confirm_deadline=3.0)
    b.on_command(2, True, 0.0)
    assert b.due(1.0) == [] and b.remaining == 1
    ok, _ = b.confirm(answer, 1.5)
    assert ok and b.releases[2].phase is phase and b.aboard == aboard
    assert b.confirm(True, 1.6) == (False, "no release is waiting for confirmation")


@pytest.mark.parametrize(("on_no_answer", "phase"), [("deploy", Phase.RELEASING), ("skip", Phase.SKIPPED)])
def test_no_answer_follows_on_no_answer(on_no_answer, phase):
    b = book(require_confirmation=True, confirm_deadline=3.0, on_no_answer=OnNoAnswer(on_no_answer))
    b.on_command(2, True, 0.0)
    due = b.due(3.0)
    assert b.releases[2].phase is phase and (len(due) == 1) == (phase is Phase.RELEASING)


def test_skipped_passenger_keeps_its_place_in_line():
    b = book(require_confirmation=True, confirm_deadline=3.0)
    b.on_command(0, True, 0.0)
    b.confirm(True, 0.1)
    b.on_command(1, True, 0.2)  # d2 waits for the operator
    b.confirm(False, 0.3)
    assert b.aboard == ["d2"]
    b.due(0.3)
    b.attempt_result(0, False, 0.4, "service error")
    b.due(10.0)  # d1's release failed: last in line
    assert b.aboard == ["d2", "d1"]


def test_settings_name_the_bad_field():
    with pytest.raises(MissionError, match="distinct"):
        ReleaseSettings(passengers=("a", "a"))
    with pytest.raises(MissionError, match="non-empty"):
        ReleaseSettings(passengers=("a", " "))
    with pytest.raises(MissionError, match="release_deadline"):
        ReleaseSettings(passengers=("a",), release_deadline=0.0)
    with pytest.raises(MissionError, match="on_no_answer"):
        ReleaseSettings(passengers=("a",), on_no_answer="maybe")  # type: ignore[arg-type]
