"""User values quoted in error messages outside the planning core go through planning.errors.brief: a
huge value gives a short one-line message, never its whole repr()."""

from __future__ import annotations

from pathlib import Path

import pytest

from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.mission.release import ReleaseSettings
from marsupial_deploy_ros.planning.errors import PlanningError

HUGE = "x" * 100_000
QUOTED = "'" + "x" * 27 + "..." + "x" * 28 + "'"  # brief(HUGE)


def one_line(exc: BaseException) -> str:
    text = str(exc)
    assert "\n" not in text and len(text) < 200, text[:300]
    return text


def test_a_huge_csv_cell_is_quoted_briefly(tmp_path: Path):
    from marsupial_deploy_ros.io.values import values_from_csv

    path = tmp_path / "values.csv"
    path.write_text(f"v\n1\n{HUGE}\n")
    with pytest.raises(PlanningError) as err:
        values_from_csv(path)
    assert one_line(err.value).endswith(f" line 3: not a number: {QUOTED}")


def test_a_huge_scheduler_address_is_quoted_briefly():
    from marsupial_deploy_ros.experiments.sweep import executor_for

    with pytest.raises(PlanningError) as err, executor_for(1, HUGE):
        pass
    assert one_line(err.value) == f"--scheduler: expected an address like tcp://host:8786, got {QUOTED}"


def test_release_settings_quote_their_values_briefly():
    with pytest.raises(MissionError) as err:
        ReleaseSettings(("p1",), on_no_answer=HUGE)
    assert one_line(err.value) == f"on_no_answer: must be deploy or skip, got {QUOTED}"
    with pytest.raises(MissionError) as err:
        ReleaseSettings((*(f"p{i}" for i in range(10_000)), "p0"))
    assert one_line(err.value) == "passengers: names must be distinct, got ['p0', 'p1', 'p2', 'p3', ...]"


def test_a_bad_storage_is_quoted_briefly(tmp_path: Path):
    from marsupial_deploy_ros.io.bags import write_messages
    from marsupial_deploy_ros.io.errors import RecordingError

    with pytest.raises(RecordingError) as err:
        write_messages(tmp_path / "out.mcap", [], storage=HUGE)
    assert one_line(err.value) == f"storage: must be 'mcap' or 'sqlite3', got {QUOTED}"


def test_thresholds_observed_is_quoted_briefly(capfd):
    from marsupial_deploy_ros.cli import main

    argv = ["thresholds", "--stages", "3", "--passengers", "1", "--prior", "poisson_gamma:shape=8,rate=2"]
    assert main([*argv, "--observed", "1;" + HUGE]) == 2
    err = capfd.readouterr().err.strip()
    quoted = "'1;" + "x" * 25 + "..." + "x" * 28 + "'"
    assert err == f"marsupial-deploy thresholds: error: --observed: not a list of numbers: {quoted}"
