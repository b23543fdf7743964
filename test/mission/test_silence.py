"""PointSilence: the seconds without a decision point while watched, against a scripted clock."""

from __future__ import annotations

from marsupial_deploy_ros.mission.silence import PointSilence


def test_warn_after_the_timeout_without_a_point_and_ok_again_when_one_comes() -> None:
    s = PointSilence(("a", "b"))
    s.start(100.0)
    first = s.status(100.5, 2.0, stage=0)
    assert (first.warn, first.silent_for, first.changed) == (False, 0.5, False)
    assert s.status(102.0, 2.0, stage=0).warn is False  # not more than the timeout yet
    late = s.status(102.5, 2.0, stage=0)
    assert late.warn and late.changed and late.silent_for == 2.5
    assert late.message == (
        "no decision point for 2.5s (silence_timeout 2s) at stage 0; "
        "waiting on a/decision_point, b/decision_point"
    )
    assert not s.status(103.0, 2.0, stage=0).changed  # still WARN: no new transition
    s.heard("b", 103.2)
    back = s.status(103.5, 2.0, stage=0)
    assert (back.warn, back.changed) == (False, True)
    assert abs(back.silent_for - 0.3) < 1e-9
    assert s.ago(104.2) == [("a", "never"), ("b", "1.000")]


def test_any_carrier_ends_the_silence_and_a_late_stamp_never_moves_it_back() -> None:
    s = PointSilence(("a", "b"))
    s.start(10.0)
    s.heard("a", 12.0)
    s.heard("b", 11.0)  # a point handled with an older clock reading: the silence still began at 12
    assert s.status(13.0, 5.0, stage=1).silent_for == 1.0


def test_not_watched_inactive_finished_or_without_a_timeout_is_never_warn() -> None:
    s = PointSilence(("a",))
    assert s.status(1e6, 1.0, stage=0).message == "not active"  # never started
    s.heard("a", 5.0)  # heard while inactive: remembered, not watched
    assert s.status(1e6, 1.0, stage=0).silent_for is None
    s.start(0.0)
    assert s.status(1e6, 0.0, stage=0).warn is False  # 0 = never
    done = s.status(1e6, 1.0, stage=3, finished=True)
    assert (done.warn, done.message, done.silent_for) == (False, "mission finished", None)
    assert s.status(1e6, 1.0, stage=3).warn  # watched and not finished: WARN
    s.stop()
    assert s.status(2e6, 1.0, stage=3).warn is False
