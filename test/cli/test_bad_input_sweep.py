"""Bad input that a sweep of every option found: each is one error line naming the option, the field or
the file, with exit status 2, never a traceback nor a silent zero exit."""

from __future__ import annotations

from pathlib import Path

import pytest
from child_runs import one_error_line, run_main

EXAMPLE = str(Path(__file__).resolve().parents[2] / "config" / "scenarios" / "example.yaml")
LONG_NAME = "x" * 300  # one path component beyond every file system's 255 bytes


def argparse_error(run, command: str) -> str:
    """The error line of a run refused by argparse (its usage lines, then one error line), exit 2."""
    assert run.returncode == 2 and "Traceback" not in run.stderr, run.stderr
    last = run.stderr.strip().splitlines()[-1]
    prefix = f"marsupial-deploy {command}: error: "
    assert last.startswith(prefix), run.stderr
    return last[len(prefix) :]


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (["evaluate", "", "-a", "ssap"], "argument SCENARIO: must be a path, got ''"),
        (["bound", " ", "--trials", "1"], "argument SCENARIO: must be a path, got ' '"),
        (["fit-prior", "", "--family", "poisson"], "argument FILE: must be a path, got ''"),
        (
            ["thresholds", "--prior", "poisson:lam=4", "--stages", "3", "--passengers", "1", "--json", ""],
            "argument --json: must be a path, got ''",
        ),
        (["subt-compare", "--out", ""], "argument --out: must be a path, got ''"),
        (["reproduce", "--out", "\t"], "argument --out: must be a path, got '\\t'"),
    ],
)
def test_an_empty_or_blank_path_is_refused_naming_its_argument(argv, line, capfd):
    # was: '' read as the current directory ("." is a directory), or --json '' taken as not given (exit 0)
    assert argparse_error(run_main(argv, capfd), argv[0]) == line


def test_a_control_character_in_a_yaml_file_is_one_line(tmp_path, capfd):
    bad = tmp_path / "nul.yaml"
    bad.write_bytes(b"carriers: [a]\x00\n")
    line = one_error_line(run_main(["evaluate", str(bad), "-a", "ssap"], capfd), "evaluate")
    assert line == f"{bad}: invalid YAML at character 13: unacceptable character #x0000"


def test_a_control_character_in_an_inline_yaml_text_is_one_line(capfd):
    argv = [
        "thresholds",
        "--prior",
        "poisson:lam=4",
        "--stages",
        "3",
        "--passengers",
        "1",
        "--hazard",
        "[0.1\x01]",
    ]
    line = one_error_line(run_main(argv, capfd), "thresholds")
    assert line.startswith("--hazard: ") and "unacceptable character #x0001" in line


@pytest.mark.parametrize(
    "argv",
    [
        ["fit-prior", LONG_NAME, "--family", "poisson"],  # the CSV column split asks whether the path exists
        ["evaluate", LONG_NAME + ".yaml", "-a", "ssap"],
        ["subt-compare", "--out", LONG_NAME + "/sub"],
    ],
)
def test_a_path_name_too_long_is_one_line_naming_it(argv, capfd, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    line = one_error_line(run_main(argv, capfd), argv[0])
    assert line.lstrip("'").startswith("x" * 20) and "File name too long" in line, line


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (["--prior", "", "--stages", "3", "--passengers", "1"], "--prior: empty prior text"),
        (
            ["--prior", "poisson:lam=4", "--stages", "0", "--passengers", "1"],
            "--passengers: 1 passengers but only 0 --stages",
        ),
        (
            ["--prior", "poisson:lam=4", "--stages", str(10**30), "--passengers", "1"],
            f"--stages: a {10**30} x 1 threshold table is too large (limit 50000000 cells)",
        ),
    ],
)
def test_thresholds_errors_name_the_option_typed(argv, line, capfd):
    assert one_error_line(run_main(["thresholds", *argv], capfd), "thresholds") == line


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        # --bins is checked even when --penalty does not use it (was: exit 0, the value ignored)
        (
            ["--bins", str(10**30)],
            "--bins: must be an integer in [1, 10] (the exact solver's support limit), got",
        ),
        (["--penalty", "binned", "--bins", "11"], "--bins: must be an integer in [1, 10]"),
        (
            ["--penalty", "x"],
            "--penalty: must be one of auto, conflict, loss, share, ssap, none, binned, got 'x'",
        ),
    ],
)
def test_bound_errors_name_the_option_typed(argv, line, capfd):
    run = run_main(["bound", EXAMPLE, "--trials", "1", "--node-budget", "10", *argv], capfd)
    assert one_error_line(run, "bound").startswith(line)


def test_evaluate_names_the_algorithm_option(capfd):
    line = one_error_line(run_main(["evaluate", EXAMPLE, "-a", "nope"], capfd), "evaluate")
    assert line.startswith("--algorithm: unknown planner 'nope' (known: ")


@pytest.mark.parametrize(
    ("argv", "option"),
    [
        (["benchmark", "optimality", "--skip", "optimality,fig42,subt", "--json", "{dir}"], "--json"),
        (
            ["benchmark", "optimality", "--skip", "optimality,fig42,subt", "--markdown", "{file}/x.md"],
            "--markdown",
        ),
        (["benchmark", "learning", "--parts", "synthetic", "--out", "{dir}"], "--out"),
        (["evaluate", EXAMPLE, "-a", "ssap", "--json", "{missing}/x.json"], "--json"),
        (["bound", EXAMPLE, "--json", "{dir}"], "--json"),
    ],
)
def test_an_output_file_that_cannot_be_written_is_refused_before_any_work(argv, option, tmp_path, capfd):
    # was: the whole run, then a traceback from the write (benchmark optimality, learning --out)
    (tmp_path / "file").write_text("x")
    paths = {"dir": str(tmp_path), "file": str(tmp_path / "file"), "missing": str(tmp_path / "no")}
    argv = [a.format(**paths) for a in argv]
    line = one_error_line(run_main(argv, capfd), argv[0])
    assert line.startswith(f"{option}: cannot write "), line


def test_a_recording_output_never_deletes_what_is_not_a_recording(tmp_path, capfd):
    """frontier-counts --out (the DecisionPoint writer) on a FIFO or a directory of other files: one
    line, nothing deleted (was: the path unlinked or its tree removed, /dev/null included)."""
    import os

    fifo = tmp_path / "fifo.mcap"
    os.mkfifo(fifo)
    folder = tmp_path / "folder"
    folder.mkdir()
    (folder / "precious.txt").write_text("keep")
    base = ["frontier-counts", str(tmp_path / "absent.mcap"), "--cloud-topic", "c", "--odom-topic", "o"]
    line = one_error_line(run_main([*base, "--out", str(fifo)], capfd), "frontier-counts")
    assert line == f"{fifo}: is a FIFO, not a recording; not replaced"
    line = one_error_line(run_main([*base, "--out", str(folder)], capfd), "frontier-counts")
    assert line == f"{folder}: is a directory holding other files than a rosbag2 recording; not replaced"
    assert fifo.is_fifo() and (folder / "precious.txt").read_text() == "keep"


def test_the_recording_writer_replaces_only_a_file_a_link_or_a_recording(tmp_path):
    from marsupial_deploy_ros.io.bags import write_decision_points
    from marsupial_deploy_ros.io.errors import RecordingError
    from marsupial_deploy_ros.io.messages import DecisionPointRecord

    record = DecisionPointRecord(carrier_id="r1", stage=0, value=1.0, valid=True, stamp_ns=1)
    old = tmp_path / "old.mcap"
    old.write_text("not yet a recording")
    write_decision_points(old, [record])  # a file is replaced
    bag = write_decision_points(tmp_path / "bag", [record])  # a rosbag2 directory ...
    write_decision_points(bag, [record])  # ... is replaced by a new one
    target = tmp_path / "target.mcap"
    target.write_text("the link's target")
    link = tmp_path / "link.mcap"
    link.symlink_to(target)
    write_decision_points(link, [record])  # the link itself is replaced, never its target
    assert target.read_text() == "the link's target" and not link.is_symlink()
    (bag / "notes.txt").write_text("mine")
    with pytest.raises(RecordingError, match=r"holding other files than a rosbag2 recording; not replaced$"):
        write_decision_points(bag, [record])
    assert (bag / "notes.txt").read_text() == "mine"


def test_a_plot_format_matplotlib_cannot_draw_is_refused_before_the_run(tmp_path, capfd):
    # was: the whole benchmark, then matplotlib's ValueError as a traceback
    run = run_main(["benchmark", "comms", "--plot", str(tmp_path / "plot.yaml"), "--quiet"], capfd)
    line = one_error_line(run, "benchmark")
    assert line.startswith("--plot: cannot draw a .yaml image (formats: ") and "png" in line


def test_an_unknown_figure_is_quoted_briefly(capfd):
    line = one_error_line(run_main(["reproduce", "--figures", "x" * 5000], capfd), "reproduce")
    assert line.startswith("--figures: unknown figure(s) 'xxx") and len(line) < 200


def test_the_learning_tables_keep_a_non_utf8_path_of_the_command_line(tmp_path, capfd, monkeypatch):
    import os
    import sys

    out = os.fsdecode(os.fsencode(str(tmp_path)) + b"/\xff.md")  # as Python gives such an argv
    argv = ["benchmark", "learning", "--parts", "synthetic", "--synthetic-trials", "2", "--out", out]
    monkeypatch.setattr(sys, "argv", ["marsupial-deploy", *argv])
    run = run_main(argv, capfd)
    assert run.returncode == 0, run.stderr  # was: UnicodeEncodeError writing the tables
    assert b"\xff.md" in (tmp_path / os.fsdecode(b"\xff.md")).read_bytes()


FRONTIER = ["frontier-counts", "--cloud-topic", "/r1/lidar/points", "--odom-topic", "/r1/odom"]


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (["--radius", "inf"], "--radius: must be a finite number > 0, got inf"),
        (
            ["--radius", "1e3"],
            "--radius: a 1000 m value radius counts in 6.44e+10 cells per value on a 0.5 m",
        ),
        (["--sensor-height", "nan"], "--sensor-height: must be a finite number, got nan"),
        (["--counter-resolution", "inf"], "--counter-resolution: must be a finite number > 0, got inf"),
        (["--passengers", str(10**30)], "--passengers: must be <= 1000000, got 1000000000000000000"),
        (["--carrier-id", "a,,b"], "--carrier-id: carrier id 'a,,b' is not a ROS name token"),
        (["--carrier-id", ""], "--carrier-id: empty carrier id"),
    ],
)
def test_frontier_counts_refuses_a_value_it_cannot_count_with(argv, line, tmp_path, capfd):
    # was: numpy's OverflowError / ValueError / a 60 GiB allocation as a traceback, or an empty carrier id
    # written into the recording's topics; all refused before the bag is read
    bag = tmp_path / "absent.mcap"
    bag.write_bytes(b"")
    run = run_main([FRONTIER[0], str(bag), *FRONTIER[1:], "--out", str(tmp_path / "o.mcap"), *argv], capfd)
    assert one_error_line(run, "frontier-counts").startswith(line)


@pytest.mark.parametrize(
    ("content", "why"),
    [
        (b"", "seems to be empty"),
        (b"\x89MCAP0\r\n" + b"\x00" * 40, "Unexpected record"),
        (b"garbage" * 100, "File magic is invalid"),
    ],
)
def test_a_damaged_raw_bag_is_one_line(content, why, tmp_path, capfd):
    # was: rosbags' AnyReaderError as a traceback (the reader opens its file on entering its context)
    bag = tmp_path / "raw.mcap"
    bag.write_bytes(content)
    run = run_main([FRONTIER[0], str(bag), *FRONTIER[1:], "--out", str(tmp_path / "o.mcap")], capfd)
    line = one_error_line(run, "frontier-counts")
    assert line.startswith(f"bag: cannot open {bag} (") and why in line


def test_fit_prior_refuses_a_column_of_a_yaml_file(capfd):
    # was: --column silently ignored (exit 0), as it is refused for a recording
    run = run_main(["fit-prior", EXAMPLE, "--family", "poisson", "--column", "r1"], capfd)
    assert one_error_line(run, "fit-prior") == f"{EXAMPLE}: a YAML/JSON file has no columns (drop --column)"


@pytest.mark.parametrize(
    ("name", "content", "line"),
    [
        ("empty.xyz", b"", "has no (x, y, z) points"),  # was: numpy's UserWarning lines before it
        ("bad.pcd.zip", b"garbage", "cannot read"),  # was: zipfile.BadZipFile as a traceback
    ],
)
def test_a_damaged_or_empty_scan_is_one_line(name, content, line, tmp_path):
    import warnings

    from marsupial_deploy_ros.subt.errors import SubtError
    from marsupial_deploy_ros.subt.grid import load_scan

    scan = tmp_path / name
    scan.write_bytes(content)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning line either
        with pytest.raises(SubtError) as err:
            load_scan(scan)
    assert str(err.value).startswith("scan: ") and str(scan) in str(err.value) and line in str(err.value)


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (["--passengers", "1", str(10**30)], "--passengers: must be <= 1000000, got 1000000000000000000"),
        (["--team-passengers", str(10**30)], "--team-passengers: must be <= 1000000, got 100000000000"),
    ],
)
def test_subt_compare_refuses_a_passenger_count_beyond_the_limit(argv, line, tmp_path, capfd):
    # was: a run with 10**30 passengers and exit 0
    run = run_main(["subt-compare", "--out", str(tmp_path / "o"), *argv], capfd)
    assert one_error_line(run, "subt-compare").startswith(line)


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        # were: numpy RuntimeWarning lines before the error; an OverflowError traceback
        (["--resolution", "inf"], "--resolution: must be a finite number > 0, got inf"),
        (["--counter-resolution", "1e-320"], "--radius: a 10 m value radius counts in inf cells"),
    ],
)
def test_subt_recordings_refuses_a_resolution_it_cannot_grid(argv, line, tmp_path, capfd):
    from test_input_limits import corridor

    run = run_main(["subt-recordings", *corridor(tmp_path), "--out", str(tmp_path / "out"), *argv], capfd)
    assert one_error_line(run, "subt-recordings").startswith(line)


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (
            ["benchmark", "comms", "--losses", ","],
            "argument --losses: must be comma-separated numbers (at least one), got ','",
        ),
        (
            ["benchmark", "comms", "--delays", ""],
            "argument --delays: must be comma-separated integers (at least one), got ''",
        ),
        (
            ["benchmark", "comms", "--overlaps", " "],
            "argument --overlaps: must be comma-separated integers (at least one), got ' '",
        ),
        (
            ["benchmark", "optimality", "--fig42-overlaps", ","],
            "argument --fig42-overlaps: must be comma-separated integers (at least one), got ','",
        ),
    ],
)
def test_an_empty_number_list_is_refused_naming_its_option(argv, line, capfd):
    # was: an empty list ran nothing of that part, with exit 0
    assert argparse_error(run_main(argv, capfd), " ".join(argv[:2])) == line


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (
            ["benchmark", "optimality", "--planners", ","],
            "--planners: must name at least one planner, got ','",
        ),
        (
            ["benchmark", "optimality", "--closed-loop", " "],
            "--closed-loop: must name at least one planner, got ' '",
        ),
        (["benchmark", "learning", "--parts", ""], "--parts: must name at least one part, got ''"),
    ],
)
def test_an_empty_name_list_is_refused_naming_its_option(argv, line, capfd):
    # was: no planner or no part ran, with exit 0
    assert one_error_line(run_main(argv, capfd), "benchmark") == line
