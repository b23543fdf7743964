"""decision_point_replay checks its `output` before the replay (no ROS graph): one line naming the
parameter; nothing at the path is touched. Before, the whole replay ran and the commands were lost."""

from __future__ import annotations

import os
import stat

import pytest

from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.nodes.decision_point_replay import replay_config


def config(output: str):
    return replay_config({"bag": "demo_synthetic.mcap", "output": output})


def test_a_new_file_an_old_recording_or_none_is_taken(tmp_path):
    assert config("").output == ""
    assert config(str(tmp_path / "new" / "out.mcap")).output.endswith("out.mcap")
    old = tmp_path / "old.mcap"
    old.write_bytes(b"an earlier output")
    assert config(str(old)).output == str(old)


@pytest.mark.parametrize(
    ("make", "line"),
    [
        ("blank", "parameter 'output': must be a path (empty = not written), got ' '"),
        ("dir", "is a directory holding other files than a rosbag2 recording; not replaced"),
        ("fifo", "is a FIFO, not a recording; not replaced"),
        ("inside_file", "cannot write a recording here (Not a directory)"),
    ],
)
def test_an_output_that_cannot_be_written_is_refused_before_the_replay(make, line, tmp_path):
    if make == "blank":
        out = " "
    elif make == "dir":
        (tmp_path / "d").mkdir()
        (tmp_path / "d" / "notes.txt").write_text("keep")
        out = str(tmp_path / "d")
    elif make == "fifo":
        out = str(tmp_path / "f")
        os.mkfifo(out)
    else:
        (tmp_path / "file").write_text("x")
        out = str(tmp_path / "file" / "out.mcap")
    with pytest.raises(MissionError) as err:
        config(out)
    text = str(err.value)
    assert text.startswith("parameter 'output': ") and text.endswith(line) and "\n" not in text
    if make == "dir":
        assert (tmp_path / "d" / "notes.txt").read_text() == "keep"
    if make == "fifo":
        assert stat.S_ISFIFO(os.lstat(out).st_mode)
