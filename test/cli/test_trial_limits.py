"""Every command's trial counts have the core's one limit (planning.evaluation.MAX_TRIALS): a count
beyond it is one error line naming the option and exit 2, before any work; the scenario's own
observation trials count towards ``evaluate --trials`` as they always did."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
from child_runs import run_main

from marsupial_deploy_ros.cli._common import check_trial_counts
from marsupial_deploy_ros.io.specs import load_scenario
from marsupial_deploy_ros.planning.errors import PlanningError, brief
from marsupial_deploy_ros.planning.evaluation import MAX_TRIALS, sample_trials

EXAMPLE = str(Path(__file__).resolve().parents[2] / "config" / "scenarios" / "example.yaml")

# (argv before the count, the option that takes it, the command the error line names)
COMMANDS = [
    (["evaluate", EXAMPLE, "-a", "ssap"], "--trials", "evaluate"),
    (["bound", EXAMPLE], "--trials", "bound"),
    (["reproduce"], "--trials", "reproduce"),
    (["benchmark", "speed"], "--decisions", "benchmark"),
    (["benchmark", "speed"], "--quality-trials", "benchmark"),
    (["benchmark", "speed"], "--fleet-trials", "benchmark"),
    (["benchmark", "speed"], "--fleet-missions", "benchmark"),
    (["benchmark", "all"], "--quality-trials", "benchmark"),
    (["benchmark", "optimality"], "--trials", "benchmark"),
    (["benchmark", "optimality"], "--fig42-trials", "benchmark"),
    (["benchmark", "optimality"], "--subt-trials", "benchmark"),
    (["benchmark", "learning"], "--permutations", "benchmark"),
    (["benchmark", "learning"], "--synthetic-trials", "benchmark"),
    (["benchmark", "learning"], "--hazard-trials", "benchmark"),
    (["benchmark", "comms"], "--trials", "benchmark"),
]


@pytest.mark.parametrize(
    "count", [MAX_TRIALS + 1, 100_000_000_000, 10**28, 10**400], ids=["limit+1", "1e11", "1e28", "1e400"]
)
@pytest.mark.parametrize(("argv", "option", "command"), COMMANDS)
def test_a_trial_count_beyond_the_limit_is_one_line_and_exit_2(argv, option, command, count, tmp_path, capfd):
    out = tmp_path / "out"
    extra = ["--out", str(out)] if command == "reproduce" else []
    proc = run_main([*argv, *extra, option, str(count)], capfd)
    assert proc.returncode == 2
    shown = brief(count)
    assert proc.stderr.splitlines() == [
        f"marsupial-deploy {command}: error: {option}: must be <= {MAX_TRIALS}, got {shown}"
    ]
    assert not out.exists()  # refused before any work (reproduce creates --out first otherwise)
    if count == 10**400:
        assert "..." in shown and len(shown) <= 60  # quoted, never 401 digits


def test_the_demo_refuses_a_trial_count_beyond_the_limit_before_any_work(tmp_path, capfd):
    from marsupial_deploy_ros.demo import main

    out = tmp_path / "demo"
    for count, shown in ((100_000_000_000, "100000000000"), (-1, "-1")):
        capfd.readouterr()
        assert main(["--out", str(out), "--trials", str(count)]) == 2
        want = "must be <= 1000000" if count > 0 else "must be an integer >= 0"
        assert capfd.readouterr().err.splitlines() == [f"demo: error: --trials: {want}, got {shown}"]
    assert not out.exists()


def test_the_limit_itself_is_accepted_and_unset_counts_are_skipped():
    args = argparse.Namespace(trials=MAX_TRIALS, hazard_trials=None, fig42_trials=0)
    check_trial_counts(args, "trials", "hazard_trials", "fig42_trials")
    args.fig42_trials = MAX_TRIALS + 1
    with pytest.raises(
        PlanningError, match=rf"^--fig42-trials: must be <= {MAX_TRIALS}, got {MAX_TRIALS + 1}$"
    ):
        check_trial_counts(args, "trials", "hazard_trials", "fig42_trials")


TWO_TRIALS = """
carriers: [r1, r2]
passengers: 1
stages: 3
prior: {family: poisson, lam: 4.0}
observations:
  - {r1: [1, 2, 3], r2: [4, 5, 6]}
  - {r1: [7, 8, 9], r2: [3, 2, 1]}
"""


@pytest.mark.parametrize(("trials", "given"), [(None, 2), (1, 1), (2, 2), (4, 2)])
def test_the_scenarios_own_trials_count_towards_trials(trials, given, tmp_path, capfd):
    path = tmp_path / "s.yaml"
    path.write_text(TWO_TRIALS)
    out = tmp_path / "out.json"
    argv = ["evaluate", str(path), "-a", "ssap", "--seed", "3", "--json", str(out)]
    assert run_main(argv + ([] if trials is None else ["--trials", str(trials)]), capfd).returncode == 0
    data = json.loads(out.read_text())
    rows = [[t["observations"][c] for c in ("r1", "r2")] for t in data["trials"]]
    want = [[[1, 2, 3], [4, 5, 6]], [[7, 8, 9], [3, 2, 1]]][:given]
    sampled = [x.tolist() for x in sample_trials(load_scenario(str(path)).problem, len(rows) - given, 3)]
    assert rows == want + [[[int(v) for v in row] for row in x] for x in sampled]
    assert len(rows) == (trials or 2)
    assert np.all(np.isfinite(np.array(rows, dtype=float)))
