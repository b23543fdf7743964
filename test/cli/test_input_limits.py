"""Counts, budgets and grids the commands take have upper limits, checked before any work, and a bad
value is one error line naming the option as typed (never the core's field), exit 2, no traceback."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from child_runs import one_error_line, run_main

from marsupial_deploy_ros.planning.errors import brief
from marsupial_deploy_ros.planning.planners.baselines import MAX_NODE_BUDGET

EXAMPLE = str(Path(__file__).resolve().parents[2] / "config" / "scenarios" / "example.yaml")


def help_text(command: str, capfd) -> str:
    """`marsupial-deploy COMMAND --help`, whitespace folded."""
    from marsupial_deploy_ros.cli import build_parser

    capfd.readouterr()
    with pytest.raises(SystemExit):
        build_parser(command).parse_args([command, "--help"])
    return " ".join(capfd.readouterr().out.split())


@pytest.mark.parametrize("nodes", [MAX_NODE_BUDGET + 1, 10**13, 10**400], ids=["limit+1", "1e13", "1e400"])
def test_a_node_budget_beyond_the_limit_is_one_line(nodes, capfd):
    proc = run_main(["bound", EXAMPLE, "--trials", "2", "--node-budget", str(nodes)], capfd)
    assert one_error_line(proc, "bound") == (
        f"--node-budget: must be an integer in 0..{MAX_NODE_BUDGET}, got {brief(nodes)}"
    )


def test_the_node_budget_limit_is_accepted_and_in_the_help(capfd):
    proc = run_main(["bound", EXAMPLE, "--trials", "1", "--node-budget", str(MAX_NODE_BUDGET)], capfd)
    assert proc.returncode == 0, proc.stderr
    assert f"at most {MAX_NODE_BUDGET}" in help_text("bound", capfd)


@pytest.mark.parametrize(
    ("option", "value", "line"),
    [
        ("--overlaps", "0-1000000000000", "--overlaps: values must be in 0..20000, got '0-1000000000000'"),
        ("--carriers", "2-3000", "--carriers: values must be in 1..2000, got '2-3000'"),
        ("--figures", "9.9", "--figures: unknown figure(s) '9.9' (known: 3.3, 3.4, 4.2, 4.3)"),
        ("--mcts-option", "normalize=x", "--mcts-option: normalize: must be one of deployment, sum, got 'x'"),
        ("--mcts-option", "depth=2", "--mcts-option: depth: unknown option for mcts_ssap (known: "),
        ("--mcts-option", "c=-1", "--mcts-option: exploration: must be in (0, 1000000], got -1.0"),
        ("--mcts-option", "max_children=0", "--mcts-option: max_children: must be in [2, 4096], got 0"),
        ("--mcts-option", "max_children=4097", "--mcts-option: max_children: must be in [2, 4096], got 4097"),
        (
            "--mcts-option",
            "leaves_per_batch=4097",
            "--mcts-option: leaves_per_batch: must be in [1, 4096], got 4097",
        ),
    ],
)
def test_reproduce_checks_every_option_before_it_creates_out(option, value, line, tmp_path, capfd):
    out = tmp_path / "new" / "out"
    proc = run_main(["reproduce", "--out", str(out), option, value], capfd)
    assert one_error_line(proc, "reproduce").startswith(line)
    assert not out.exists() and not out.parent.exists()


def test_reproduce_help_gives_the_grid_limits(capfd):
    text = help_text("reproduce", capfd)
    assert "(each at most 20000)" in text and "each at most 2000)" in text


@pytest.mark.parametrize(
    ("family", "weight", "line"),
    [
        ("poisson", "-1", "--hyperprior: must be a number > 0, got -1.0"),
        ("histogram", "nan", "--hyperprior: must be a number > 0, got nan"),
        ("cmp", "1e400", "--hyperprior: must be a number > 0, got inf"),
        (
            "poisson",
            "1e300",
            "--hyperprior (the learning prior it gives): shape and rate must be within [1e-09, 1e12]",
        ),
        ("poisson", "1e308", "--hyperprior (the learning prior's shape): must be finite, got inf"),
        ("histogram", "5e-324", "--hyperprior (the learning prior's weight): must be >= 1e-09, got 5e-324"),
        ("cmp", "5e-324", "--hyperprior (the learning prior's weight): must be >= 1e-09, got 5e-324"),
        ("cmp", "9.99e-10", "--hyperprior (the learning prior's weight): must be >= 1e-09, got 9.99e-10"),
    ],
)
def test_a_bad_hyperprior_weight_names_the_flag(family, weight, line, tmp_path, capfd):
    values = tmp_path / "v.txt"
    values.write_text("3\n4\n5\n2\n4\n")
    proc = run_main(["fit-prior", str(values), "--family", family, f"--hyperprior={weight}"], capfd)
    assert one_error_line(proc, "fit-prior") == line


@pytest.mark.parametrize(("family", "learning"), [("cmp", "cmp_refit"), ("histogram", "dirichlet")])
def test_the_smallest_hyperprior_weight_is_accepted(family, learning, tmp_path, capfd):
    values = tmp_path / "v.txt"
    values.write_text("3\n4\n5\n2\n4\n")
    out = tmp_path / "prior.json"
    argv = ["fit-prior", str(values), "--family", family, "--hyperprior=1e-9", "--json", str(out)]
    proc = run_main(argv, capfd)
    assert proc.returncode == 0, proc.stderr
    spec = json.loads(out.read_text())
    weight = sum(spec["concentration"]) if learning == "dirichlet" else spec["weight"]
    assert spec["family"] == learning and weight == pytest.approx(1e-9, rel=1e-12)


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (["comms", "--scale-carriers", "100000"], "--scale-stages: 100000 carriers x 200 stages = "),
        (["comms", "--scale-stages", "100000"], "--scale-stages: 20 carriers x 100000 stages = "),
        (["comms", "--losses", "2"], "--losses: must be in [0, 1], got 2.0"),
        (["comms", "--delays", "-1"], "--delays: must be an integer number of stages in 0..1000000, got -1"),
        (["comms", "--skip", "bogus"], "--skip: unknown part 'bogus' (parts: fig42, subt, scale)"),
        (["optimality", "--planners", "bogus"], "--planners: unknown planner 'bogus' (known: "),
        (["optimality", "--planners", "ssap:x"], "--planners: option 'x' of 'ssap' must be key=value"),
        (["optimality", "--closed-loop", "ssap:c=1"], "--closed-loop: c: unknown option for ssap"),
        (["optimality", "--subt-penalty", "nope"], "--subt-penalty: must be one of auto, "),
        (["optimality", "--subt-penalty", "binned", "--subt-bins", "11"], "--subt-bins: must be an integer"),
        (["optimality", "--skip", "bogus"], "--skip: unknown part 'bogus' (optimality, fig42, subt)"),
    ],
)
def test_the_benchmarks_errors_name_the_option_typed(argv, line, capfd):
    proc = run_main(["benchmark", *argv, "--quiet"], capfd)
    assert one_error_line(proc, "benchmark").startswith(line)


def corridor(folder: Path) -> list[str]:
    """A 14 m x 4 m walled corridor scan (x y z text) and one waypoint: subt-recordings' inputs."""
    import numpy as np

    pts = []
    for x in np.arange(-2, 12, 0.2):
        for y in np.arange(-2, 2.01, 0.2):
            pts += [(x, y, -1.0), (x, y, 2.0)]
        for z in np.arange(-1, 2, 0.2):
            pts += [(x, -2, z), (x, 2, z)]
    np.savetxt(folder / "scan.xyz", np.array(pts))
    (folder / "wp.yaml").write_text("artifacts:\n  - type: vent\n    position: [8.0, 0.0, -0.5]\n")
    return ["--scan", str(folder / "scan.xyz"), "--waypoints", str(folder / "wp.yaml"), "--all-waypoints"]


# refused before the scan is read (no --out directory made), then ones that need the scan's extent
RECORDINGS_BEFORE = [
    (["--channels", "1000000000"], "--channels: must be <= 1048576, got 1000000000"),
    (["--horizontal", str(10**13)], f"--horizontal: must be <= 1048576, got {10**13}"),
    (["--horizontal", "100000"], "--horizontal x --channels: 100000 azimuths x 32 channels = 3200000 rays"),
    (
        ["--carriers", "100000"],
        "--stages: 100000 carriers x 19 stages = 1900000 decision points (limit 20000)",
    ),
    (["--stages", "1000000000"], "--stages: 3 carriers x 1000000000 stages = 3000000000 decision points"),
    (["--max-range", "1e12"], "--max-range: must be in (0, 1000] m, got 1000000000000.0"),
    (["--max-range", "inf"], "--max-range: must be in (0, 1000] m, got inf"),
    (
        ["--interval", "1e300"],
        "--interval: 19 stages of 1e+300 s end at 1.9e+301 s, beyond a message stamp's",
    ),
]
RECORDINGS_SCAN = [
    (["--resolution", "1e-6"], "--resolution: a 1e-06 m grid of the scan needs 1.66e+20 cells (limit 4e+08)"),
    (
        ["--scan-spacing", "1e-9"],
        "--scan-spacing: 1e-09 m gives 8e+09 scans along r1's 8 m path (limit 100000)",
    ),
    (["--speed", "1e-300"], "--speed/--stagger: r1's last scan would be at 8e+300 s"),
    (["--stagger", "1e300"], "--speed/--stagger: r2's last scan would be at 1e+300 s"),
]


@pytest.mark.parametrize(("argv", "line"), RECORDINGS_BEFORE + RECORDINGS_SCAN)
def test_subt_recordings_refuses_a_count_or_size_beyond_its_limit(argv, line, tmp_path, capfd):
    # every refusal, before the scan is read or after (its extent), leaves no --out directory behind
    out = tmp_path / "new" / "out"
    proc = run_main(["subt-recordings", *corridor(tmp_path), "--out", str(out), *argv], capfd)
    assert one_error_line(proc, "subt-recordings").startswith(line)
    assert not out.exists() and not out.parent.exists()


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (
            ["--stages", "100000"],
            "--stages: 1 carriers x 100000 stages = 100000 decision points (limit 20000)",
        ),
        (["--max-range", "1e9"], "--max-range: must be in (0, 1000] m, got 1000000000.0"),
        (["--interval", "1e300"], "--interval: 19 stages of 1e+300 s end at 1.9e+301 s"),
    ],
)
def test_frontier_counts_checks_its_sizes_before_reading_the_bag(argv, line, tmp_path, capfd):
    bag = tmp_path / "absent.mcap"
    base = [
        "frontier-counts",
        str(bag),
        "--cloud-topic",
        "c",
        "--odom-topic",
        "o",
        "--out",
        str(tmp_path / "f"),
    ]
    proc = run_main([*base, *argv], capfd)
    assert one_error_line(proc, "frontier-counts").startswith(line)


@pytest.mark.parametrize("command", ["subt-recordings", "subt-compare"])
def test_the_subt_seeds_are_numpy_seeds(command, tmp_path, capfd):
    extra = ["--scan", "s", "--waypoints", "w"] if command == "subt-recordings" else []
    proc = run_main([command, "--out", str(tmp_path / "o"), *extra, "--seed", "-1"], capfd)
    assert proc.returncode == 2 and "--seed: must be an integer >= 0, got -1" in proc.stderr
    assert "Traceback" not in proc.stderr and not (tmp_path / "o").exists()


def test_the_subt_limits_are_the_modules_and_in_the_help(capfd):
    from marsupial_deploy_ros.planning.conflicts import MAX_POINTS
    from marsupial_deploy_ros.subt.lidar import MAX_RANGE, MAX_RAYS

    text = help_text("subt-recordings", capfd)
    assert f"at most {MAX_RAYS} rays per scan" in text and f"at most {MAX_RANGE:g})" in text
    assert f"--stages at most {MAX_POINTS}" in text
