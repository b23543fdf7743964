"""The planner's output parameters are checked at start-up (not when the mission ends): one line
naming the parameter, nothing at the path touched. Before, a blank `prior_out` or `journal` made a
file named ' ', and the posterior's rename at the mission's end would replace a device or a FIFO."""

from __future__ import annotations

import os
import stat

import pytest
from mission_helpers import make_config

from marsupial_deploy_ros.mission.errors import MissionError

PRIOR = "poisson_gamma:shape=8,rate=2"


def refused(**changes) -> str:
    with pytest.raises(MissionError) as err:
        make_config(**changes)
    text = str(err.value)
    assert "\n" not in text
    return text


def test_a_new_or_existing_file_and_a_missing_directory_are_taken(tmp_path):
    old = tmp_path / "old.yaml"
    old.write_text("poisson_gamma: {shape: 1, rate: 1}\n")
    for target in (tmp_path / "new.yaml", old, tmp_path / "later" / "post.yaml"):
        assert make_config(prior=PRIOR, prior_out=str(target)).prior_out == str(target)


def test_a_blank_path_is_refused():
    assert refused(prior=PRIOR, prior_out=" ") == (
        "parameter 'prior_out': must be a path (empty = not written), got ' '"
    )
    assert refused(journal="\t") == "parameter 'journal': must be a path (empty = none), got '\\t'"


@pytest.mark.parametrize("kind", ["fifo", "dir", "inside_file"])
def test_what_a_rename_must_not_replace_is_refused(kind, tmp_path):
    if kind == "fifo":
        target = tmp_path / "f"
        os.mkfifo(target)
        why = "prior_out is a FIFO, not a regular file; not replaced"
    elif kind == "dir":
        target = tmp_path / "d"
        target.mkdir()
        why = "prior_out is a directory, not a regular file; not replaced"
    else:
        (tmp_path / "file").write_text("x")
        target = tmp_path / "file" / "post.yaml"
        why = "cannot read prior_out (Not a directory); not replaced"
    assert refused(prior=PRIOR, prior_out=str(target)) == f"parameter 'prior_out': {target}: {why}"
    if kind == "fifo":
        assert stat.S_ISFIFO(os.lstat(target).st_mode)


def test_a_carrier_not_in_a_large_fleet_is_one_short_line():
    # was: all 3000 ids quoted (a 20 kB line)
    from marsupial_deploy_ros.mission.carrier_mission import CarrierMission

    ids = [f"a{i}" for i in range(3000)]
    config = make_config(carrier_ids=ids, passengers=[1] * len(ids), num_stages=2)
    with pytest.raises(MissionError) as err:
        CarrierMission(config, "zz", 0.0)
    shown = ", ".join(ids[:10])
    assert str(err.value) == f"carrier_id: 'zz' is not one of carrier_ids ({shown}, ... (3000 in all))"
