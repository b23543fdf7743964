"""Every command's per-decision budgets have the core's limits (planning.planner.MAX_ITERATIONS,
MAX_TIME_BUDGET), the benchmark's counts the trial limit, and bound's penalty scale its one range
(experiments.bound.MAX_PENALTY_SCALE): a value beyond one is one error line naming the option and exit
2, before any work, never a run that goes on for ever. A hazard mapping whose distribution key is
mistyped is named as a distribution over N."""

from __future__ import annotations

from pathlib import Path

import pytest
from child_runs import one_error_line, run_main

from marsupial_deploy_ros.experiments.bound import MAX_PENALTY_SCALE
from marsupial_deploy_ros.planning.errors import brief
from marsupial_deploy_ros.planning.evaluation import MAX_TRIALS
from marsupial_deploy_ros.planning.planner import MAX_ITERATIONS, MAX_TIME_BUDGET

EXAMPLE = str(Path(__file__).resolve().parents[2] / "config" / "scenarios" / "example.yaml")

# (argv before the budget, the option that takes it, the command the error line names)
ITERATIONS = [
    (["evaluate", EXAMPLE, "-a", "mcts_ssap"], "--iterations", "evaluate"),
    (["evaluate", EXAMPLE, "-a", "rollout_ssap"], "--iterations", "evaluate"),
    (["reproduce"], "--iterations", "reproduce"),
    (["benchmark", "speed"], "--iterations", "benchmark"),
    (["benchmark", "all"], "--iterations", "benchmark"),
    (["benchmark", "optimality"], "--mcts-iterations", "benchmark"),
    (["benchmark", "comms"], "--samples", "benchmark"),
    (["benchmark", "comms"], "--rollout-samples", "benchmark"),
    (["subt-compare"], "--iterations", "subt-compare"),
]


@pytest.mark.parametrize("count", [MAX_ITERATIONS + 1, 10**13, 10**400], ids=["limit+1", "1e13", "1e400"])
@pytest.mark.parametrize(("argv", "option", "command"), ITERATIONS)
def test_an_iteration_budget_beyond_the_limit_is_one_line_and_exit_2(
    argv, option, command, count, tmp_path, capfd
):
    out = tmp_path / "out"
    extra = ["--out", str(out)] if command in ("reproduce", "subt-compare") else []
    proc = run_main([*argv, *extra, option, str(count)], capfd)
    assert one_error_line(proc, command) == f"{option}: must be <= {MAX_ITERATIONS}, got {brief(count)}"
    assert not out.exists()  # refused before any work


@pytest.mark.parametrize("seconds", ["3600.5", "1e80", "7200"])
def test_a_time_budget_beyond_an_hour_is_one_line_and_exit_2(seconds, capfd):
    proc = run_main(["evaluate", EXAMPLE, "-a", "rollout_ssap", "--time-budget", seconds], capfd)
    shown = brief(float(seconds))
    assert one_error_line(proc, "evaluate") == (
        f"--time-budget: must be in (0, {MAX_TIME_BUDGET}] seconds, got {shown}"
    )


def test_the_limits_themselves_are_accepted(capfd):
    # the checks are inclusive: the limit is a budget, not a refusal (ssap ignores both budgets)
    proc = run_main(
        ["evaluate", EXAMPLE, "-a", "ssap", "--trials", "1", "--iterations", str(MAX_ITERATIONS)], capfd
    )
    assert proc.returncode == 0, proc.stderr
    proc = run_main(["evaluate", EXAMPLE, "-a", "ssap", "--trials", "1", "--time-budget", "3600"], capfd)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("option", ["--instances", "--subt-seeds"])
def test_the_optimality_benchmarks_counts_have_the_trial_limit(option, capfd):
    proc = run_main(["benchmark", "optimality", option, str(MAX_TRIALS + 1)], capfd)
    assert one_error_line(proc, "benchmark") == f"{option}: must be <= {MAX_TRIALS}, got {MAX_TRIALS + 1}"


@pytest.mark.parametrize("option", ["--instances", "--mcts-iterations", "--subt-seeds", "--fig42-trials"])
def test_the_optimality_benchmarks_counts_are_whole_numbers_from_1(option, capfd):
    proc = run_main(["benchmark", "optimality", option, "0"], capfd)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.splitlines()[-1] == (
        f"marsupial-deploy benchmark optimality: error: argument {option}: must be >= 1, got 0"
    )


def test_the_comms_benchmarks_scale_part_has_the_problem_size_limit(capfd):
    argv = ["benchmark", "comms", "--skip", "fig42,subt", "--quiet", "--scale-carriers", "100000"]
    proc = run_main(argv, capfd)
    assert one_error_line(proc, "benchmark").startswith("--scale-stages: 100000 carriers x 200 stages = ")


@pytest.mark.parametrize("scale", ["1e80", "-1e80", "100.5", "nan", "inf", "1e400"])
def test_a_penalty_scale_beyond_its_range_is_one_line_and_exit_2(scale, capfd):
    proc = run_main(["bound", EXAMPLE, "--trials", "2", f"--penalty-scale={scale}"], capfd)
    top = f"{MAX_PENALTY_SCALE:g}"
    assert one_error_line(proc, "bound") == (
        f"--penalty-scale: must be a number in [-{top}, {top}], got {brief(float(scale))}"
    )


def test_a_mistyped_hazard_distribution_is_named_as_one(tmp_path, capfd):
    scenario = tmp_path / "hazard.yaml"
    scenario.write_text(
        "carriers: [r1, r2]\npassengers: 1\nstages: 4\nprior: {family: poisson, lam: 3}\n"
        "hazard: {stages: [3, 4], prob: [0.5, 0.5]}\n"
    )
    proc = run_main(["evaluate", str(scenario), "-a", "ssap"], capfd)
    assert one_error_line(proc, "evaluate") == (
        "hazard: a distribution over N is {stages: [N, ...], probs: [p, ...]}, got keys ['prob', 'stages']"
    )


@pytest.mark.parametrize(
    ("argv", "line"),
    [
        (
            ["reproduce", "--overlaps", "0-1000000000000"],
            "--overlaps: values must be in 0..20000, got '0-1000000000000'",
        ),
        (["reproduce", "--carriers", "2-3000"], "--carriers: values must be in 1..2000, got '2-3000'"),
        (
            ["benchmark", "comms", "--overlaps", "5,100000000000"],
            "--overlaps: must be an integer in 0..20000, got 100000000000",
        ),
        (
            ["benchmark", "optimality", "--fig42-overlaps", "100000000000"],
            "--fig42-overlaps: must be an integer in 0..20000, got 100000000000",
        ),
    ],
)
def test_an_overlap_count_beyond_the_limit_is_one_line_not_a_run_for_ever(argv, line, tmp_path, capfd):
    extra = ["--out", str(tmp_path / "out")] if argv[0] == "reproduce" else ["--quiet"]
    proc = run_main([*argv, *extra], capfd)
    assert one_error_line(proc, argv[0]) == line
