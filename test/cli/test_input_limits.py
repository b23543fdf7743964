"""Counts, budgets and grids the commands take have upper limits, checked before any work, and a bad
value is one error line naming the option as typed (never the core's field), exit 2, no traceback."""

from __future__ import annotations

from pathlib import Path

import pytest
from child_runs import run_main

from marsupial_deploy_ros.experiments.bound import MAX_NODE_BUDGET
from marsupial_deploy_ros.planning.errors import brief

EXAMPLE = str(Path(__file__).resolve().parents[2] / "config" / "scenarios" / "example.yaml")


def help_text(command: str, capfd) -> str:
    """`marsupial-deploy COMMAND --help`, whitespace folded."""
    from marsupial_deploy_ros.cli import build_parser

    capfd.readouterr()
    with pytest.raises(SystemExit):
        build_parser(command).parse_args([command, "--help"])
    return " ".join(capfd.readouterr().out.split())


def one_error_line(proc, command: str) -> str:
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, lines
    prefix = f"marsupial-deploy {command}: error: "
    assert lines[0].startswith(prefix)
    return lines[0][len(prefix) :]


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
        ("--figures", "9.9", "--figures: unknown figure(s) 9.9 (known: 3.3, 3.4, 4.2, 4.3)"),
        ("--mcts-option", "normalize=x", "--mcts-option: normalize: must be one of deployment, sum, got 'x'"),
        ("--mcts-option", "depth=2", "--mcts-option: depth: unknown option for mcts_ssap (known: "),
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
            "--hyperprior (the learning prior it gives): shape and rate must be within [1e-9, 1e12]",
        ),
        ("poisson", "1e308", "--hyperprior (the learning prior's shape): must be finite, got inf"),
    ],
)
def test_a_bad_hyperprior_weight_names_the_flag(family, weight, line, tmp_path, capfd):
    values = tmp_path / "v.txt"
    values.write_text("3\n4\n5\n2\n4\n")
    proc = run_main(["fit-prior", str(values), "--family", family, f"--hyperprior={weight}"], capfd)
    assert one_error_line(proc, "fit-prior") == line


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (["comms", "--scale-carriers", "100000"], "--scale-stages: 100000 carriers x 200 stages = "),
        (["comms", "--scale-stages", "100000"], "--scale-stages: 20 carriers x 100000 stages = "),
        (["comms", "--losses", "2"], "--losses: must be in [0, 1], got 2.0"),
        (["comms", "--delays", "-1"], "--delays: must be an integer number of stages >= 0, got -1"),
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
