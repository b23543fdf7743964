"""A planner option out of range on the command line: exit 2, one error line naming the option."""

from __future__ import annotations

import pytest
from child_runs import run_main

SCENARIO = """
carriers: [r1, r2]
passengers: 1
stages: 4
prior: {family: poisson, lam: 4.0}
"""


def test_evaluate_refuses_a_non_number_iteration_budget(tmp_path, capfd):
    path = tmp_path / "s.yaml"
    path.write_text(SCENARIO)
    proc = run_main(["evaluate", str(path), "-a", "rollout_ssap", "--iterations", "abc"], capfd)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    errors = [line for line in proc.stderr.splitlines() if "error" in line]
    assert errors == [
        "marsupial-deploy evaluate: error: argument --iterations: must be an integer, got 'abc'"
    ]


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("rollout_ssap:iterations=abc", "iterations: must be >= 1, got 'abc'"),
        ("rollout_ssap:time_budget=soon", "time_budget: must be in (0, 3600.0] seconds, got 'soon'"),
        ("rollout_fleet:rounds=0", "rounds: must be in [1, 20000], got 0"),
        ("rollout_fleet:rounds=20001", "rounds: must be in [1, 20000], got 20001"),
        ("rollout_nested:keep=1048577", "keep: must be in [1, 1048576], got 1048577"),
        ("oracle:node_budget=1e12", "node_budget: must be an integer in 0..20000000, got 1000000000000"),
        ("mcts_ssap:leaves_per_batch=4097", "leaves_per_batch: must be in [1, 4096], got 4097"),
        ("rollout_nested:first_share=2", "first_share: must be in (0, 1], got 2.0"),
    ],
)
def test_a_planner_spec_out_of_range_is_one_line_naming_the_option(spec, message, capfd):
    argv = ["benchmark", "optimality", "--instances", "1", "--trials", "1", "--planners", spec]
    proc = run_main(argv, capfd)
    assert proc.returncode == 2
    # the option typed, then the planner option within it
    assert proc.stderr.strip().splitlines() == [f"marsupial-deploy benchmark: error: --planners: {message}"]
