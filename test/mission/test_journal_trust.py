"""Journal trust: exact round trip of non-finite thresholds, strict schema, torn vs damaged lines,
one planner per journal, a torn header."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest
from mission_helpers import feed_stage, make_config

from marsupial_deploy_ros.mission.coordinator import Coordinator
from marsupial_deploy_ros.mission.errors import MissionError


def same(a, b) -> bool:
    """Field-by-field equality of two commands, NaN equal to NaN."""
    for key in ("carrier_id", "stage", "deploy", "value", "threshold", "expected_reward", "algorithm"):
        x, y = getattr(a, key), getattr(b, key)
        if isinstance(x, float) and math.isnan(x):
            if not (isinstance(y, float) and math.isnan(y)):
                return False
        elif x != y or type(x) is not type(y):
            return False
    return True


def test_a_command_resent_after_a_restart_is_identical_to_the_first(tmp_path) -> None:
    """A carrier with no passengers left has threshold inf; the journal must give back inf, not NaN."""
    path = tmp_path / "j.jsonl"
    cfg = make_config(carrier_ids=["c0", "c1"], passengers=[1, 1], num_stages=4)
    coord = Coordinator(cfg, journal_path=str(path))
    first = feed_stage(coord, 0, [100.0, 0.0]) + feed_stage(coord, 1, [3.0, 2.0])
    assert any(c.deploy for c in first if c.carrier_id == "c0" and c.stage == 0)
    assert any(math.isinf(c.threshold) for c in first), [c.threshold for c in first]
    coord.close()
    again = Coordinator(cfg, journal_path=str(path))
    for cmd in first:
        resent = again.command(cmd.carrier_id, cmd.stage)
        assert resent is not None and same(resent, cmd), (resent, cmd)
    # and what goes out on the wire for a re-sent point is the same command
    out = again.on_point(coord_point("c0", 0))
    assert len(out) == 1 and same(out[0], next(c for c in first if (c.carrier_id, c.stage) == ("c0", 0)))
    stages = [line for line in path.read_text().splitlines() if '"kind":"stage"' in line]
    assert any('"inf"' in line for line in stages) and not any("null" in line for line in stages)


def coord_point(cid: str, stage: int):
    from mission_helpers import point

    return point(cid, stage, 1.0)


def _journal_with_two_stages(tmp_path):
    path = tmp_path / "j.jsonl"
    cfg = make_config()
    coord = Coordinator(cfg, journal_path=str(path))
    feed_stage(coord, 0, [1.0, 5.0, 1.0])
    feed_stage(coord, 1, [1.0, 1.0, 1.0])
    coord.close()
    return path, cfg


@pytest.mark.parametrize("garbage", [b"garbage\n", b"\0" * 4096 + b"\n", b"{}\n", b"[1]\n"])
def test_a_damaged_complete_last_line_stops_the_planner(tmp_path, garbage) -> None:
    path, cfg = _journal_with_two_stages(tmp_path)
    lines = path.read_bytes().splitlines(keepends=True)
    path.write_bytes(b"".join(lines[:-1]) + garbage)
    before = path.read_bytes()
    with pytest.raises(MissionError, match=rf"^journal: line {len(lines)} of .*j\.jsonl is damaged"):
        Coordinator(cfg, journal_path=str(path))
    assert path.read_bytes() == before  # nothing cut


def test_only_a_line_without_its_newline_is_torn(tmp_path) -> None:
    path, cfg = _journal_with_two_stages(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data + b"\0" * 4096)  # killed before the newline: torn, never published
    coord = Coordinator(cfg, journal_path=str(path))
    assert coord.stage == 2
    assert any("torn" in r.message for r in coord.drain_reports())
    assert path.read_bytes().startswith(data) and path.read_bytes().endswith(b"\n")


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("deploy", "false", "deploy must be true or false"),
        ("deploy", 0, "deploy must be true or false"),
        ("stage", "1", "stage must be an integer"),
        ("threshold", None, "threshold must be a number"),
        ("threshold", "Infinity", "threshold must be a number"),
        ("carrier_id", 3, "carrier_id must be a string"),
    ],
)
def test_a_field_of_the_wrong_type_stops_the_planner(tmp_path, field, value, message) -> None:
    path, cfg = _journal_with_two_stages(tmp_path)
    lines = path.read_text().splitlines()
    record = json.loads(lines[2])  # stage 1: every carrier "continue"s
    record["commands"][0][field] = value
    lines[2] = json.dumps(record)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(MissionError, match=rf"journal: line 3 of .* is damaged \(commands\[0\]\.{message}"):
        Coordinator(cfg, journal_path=str(path))


def test_deploy_false_as_a_string_is_never_a_deployment(tmp_path) -> None:
    """"deploy": "false" used to be read as bool("false") = True: a re-sent "deploy" for a "continue"."""
    path, cfg = _journal_with_two_stages(tmp_path)
    lines = path.read_text().splitlines()
    record = json.loads(lines[2])
    assert record["commands"][0]["deploy"] is False
    record["commands"][0]["deploy"] = "false"
    lines[2] = json.dumps(record)
    path.write_text("\n".join(lines) + "\n")
    try:
        coord = Coordinator(cfg, journal_path=str(path))
    except MissionError:
        return
    assert not coord.command("c0", 1).deploy, "a continue came back as deploy"


LOCK_HOLDER = """
import sys, time
sys.path.insert(0, sys.argv[2])
from mission_helpers import make_config
from marsupial_deploy_ros.mission.coordinator import Coordinator
coord = Coordinator(make_config(), journal_path=sys.argv[1])
print("locked", flush=True)
time.sleep(60)
"""


def test_a_second_planner_on_the_same_journal_is_refused(tmp_path) -> None:
    path = tmp_path / "j.jsonl"
    import mission_helpers

    helpers = str(__import__("pathlib").Path(mission_helpers.__file__).parent)
    holder = subprocess.Popen(
        [sys.executable, "-c", LOCK_HOLDER, str(path), helpers], stdout=subprocess.PIPE, text=True
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(MissionError, match=rf"in use by another planner \(pid {holder.pid}\b"):
            Coordinator(make_config(), journal_path=str(path))
    finally:
        holder.kill()
        holder.wait()
    coord = Coordinator(make_config(), journal_path=str(path))  # the lock died with its holder
    coord.close()


def test_a_torn_header_is_recoverable(tmp_path) -> None:
    path = tmp_path / "j.jsonl"
    cfg = make_config()
    Coordinator(cfg, journal_path=str(path)).close()
    header = path.read_bytes()
    for cut in (5, len(header) // 2, len(header) - 1):  # killed while writing the header
        path.write_bytes(header[:cut])
        coord = Coordinator(cfg, journal_path=str(path))
        assert coord.stage == 0
        feed_stage(coord, 0, [1.0, 1.0, 1.0])
        coord.close()
        kinds = [json.loads(line)["kind"] for line in path.read_text().splitlines()]
        assert kinds == ["header", "stage"]


def test_a_foreign_unterminated_file_is_not_cut(tmp_path) -> None:
    path = tmp_path / "notes.txt"
    path.write_bytes(b"my notes")
    with pytest.raises(MissionError, match="not a journal header"):
        Coordinator(make_config(), journal_path=str(path))
    assert path.read_bytes() == b"my notes"


@pytest.mark.timeout(60)  # a reader that opens the FIFO blocking waits for ever
def test_a_journal_that_is_a_fifo_is_refused(tmp_path) -> None:
    import os

    path = tmp_path / "j.jsonl"
    os.mkfifo(path)
    with pytest.raises(MissionError, match="FIFO, not a regular file"):
        Coordinator(make_config(), journal_path=str(path))
