"""optimality benchmark: the regret estimator, the paired tables, the CLI entry points (tiny sizes)."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from marsupial_deploy_ros.cli import main
from marsupial_deploy_ros.cli.benchmark import _optimality_args, optimality_settings
from marsupial_deploy_ros.experiments import optimality
from marsupial_deploy_ros.experiments.instances import random_instance
from marsupial_deploy_ros.io.specs import load_scenario
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners.exact import solver_for


def parse(argv):
    parser = argparse.ArgumentParser()
    _optimality_args(parser)
    return optimality_settings(parser.parse_args(argv))


def test_run_with_regret_steps_like_run_trial_and_exact_has_zero_regret():
    prob = random_instance(1)
    solver = solver_for(prob)
    for t, obs in enumerate(sample_trials(prob, 3, seed=4)):
        for name in ("exact", "ssap", "rollout_ssap"):
            reward, regret, secs = optimality.run_with_regret(prob, make_planner(name, seed=t), obs, solver)
            assert reward == pytest.approx(run_trial(prob, make_planner(name, seed=t), obs).reward)
            assert len(secs) == prob.stages and regret >= -1e-9
            if name == "exact":
                assert regret == pytest.approx(0.0, abs=1e-9)


def test_regret_estimates_the_gap_to_the_optimum():
    """Mean summed regret of ssap ~ V* - E[ssap reward] (performance-difference lemma), within noise."""
    prob = random_instance(0)
    solver = solver_for(prob)
    v = solver.initial_value()
    regrets, rewards = [], []
    for obs in sample_trials(prob, 300, seed=8):
        reward, regret, _ = optimality.run_with_regret(prob, make_planner("ssap"), obs, solver)
        regrets.append(regret)
        rewards.append(reward)
    gap = v - np.mean(rewards)
    se = np.std(np.array(rewards) + np.array(regrets), ddof=1) / np.sqrt(len(rewards))
    assert abs(np.mean(regrets) - gap) < 4 * se + 1e-9


def test_tiny_run_writes_markdown_and_json(tmp_path, capsys):
    out, md = tmp_path / "o.json", tmp_path / "o.md"
    args = parse(
        [
            "--instances", "2", "--trials", "2", "--planners", "exact,rollout_ssap:iterations=32,ssap",
            "--mcts-iterations", "50", "--closed-loop", "rollout_ssap:iterations=16",
            "--fig42-overlaps", "2", "--fig42-trials", "2", "--subt-scenario", str(tmp_path / "none.yaml"),
            "--json", str(out), "--markdown", str(md), "--quiet",
        ]
    )  # fmt: skip
    assert optimality.run(args) == 0
    data = json.loads(out.read_text())
    summary = data["optimality"]["summary"]
    assert summary["exact"]["regret_ratio"] == pytest.approx(1.0)
    assert summary["exact"]["reward_ratio"] == pytest.approx(1.0)
    assert 0 < summary["ssap"]["regret_ratio"] <= 1.0 + 1e-12
    assert set(data["fig42"]["2"]["planners"]) == {"mcts_ssap (50 it)", "rollout_ssap:iterations=16"}
    assert "subt" not in data  # absent scenario: skipped gracefully
    bounds = data["optimality"]["bounds"]
    assert np.isfinite(bounds["bound_ratio"]) and np.isfinite(bounds["oracle_ratio"])  # 2 trials: noise only
    assert all("upper_bound" in row["bound"] for row in data["optimality"]["instances"])
    fig = data["fig42"]["2"]
    assert fig["bound"]["trials"] == 2
    for entry in fig["planners"].values():
        assert "fraction_of_bound" in entry
    text = md.read_text()
    assert "| exact |" in text and "Fig. 4.2" in text and "upper bound" in text
    best = max(e["fraction_of_bound"] for e in fig["planners"].values())
    assert "best certified" in text and f"{100 * best:.1f}% (" in text  # the certified fraction, printed
    assert f"({fig['bound']['penalty']})" in text
    assert "| exact |" in capsys.readouterr().out


TINY_TEAM = """\
name: tiny_team
carriers: [r1, r2]
passengers: 1
stages: 4
prior: {family: pmf, support: [1, 4, 9], probs: [0.5, 0.3, 0.2]}
overlaps:
  - [[r1, 1], [r2, 2]]
  - [[r1, 3], [r2, 3]]
"""


def test_subt_part_with_the_binned_bound_and_exact_binned(tmp_path):
    """``--subt-penalty binned`` bounds the SubT part with the binned penalty, and ``exact_binned`` runs
    among the closed-loop planners. With a bin per support value the binned optimum is the optimum:
    the bound is V* on every trial and the optimal policy's controlled reward too, so exact_binned is
    certified at exactly 100% (zero SE), and a conflict-blind planner below it."""
    scenario = tmp_path / "tiny.yaml"
    scenario.write_text(TINY_TEAM)
    out = tmp_path / "o.json"
    args = parse(
        [
            "--skip", "optimality,fig42", "--subt-scenario", str(scenario), "--subt-trials", "6",
            "--subt-penalty", "binned", "--subt-bins", "3", "--mcts-iterations", "20",
            "--closed-loop", "exact_binned:bins=3,ssap", "--json", str(out), "--quiet",
        ]
    )  # fmt: skip
    assert optimality.run(args) == 0
    sampled = json.loads(out.read_text())["subt"]["sampled"]
    bound = sampled["bound"]
    assert bound["penalty"] == "binned@3" and bound["trials"] == 6
    v_star = solver_for(load_scenario(scenario).problem).initial_value()
    assert bound["values"] == pytest.approx([v_star] * 6)
    best = sampled["planners"]["exact_binned:bins=3"]
    assert best["fraction_of_bound"] == pytest.approx(1.0)
    assert best["fraction_of_bound_se"] == pytest.approx(0.0)
    assert sampled["planners"]["ssap"]["fraction_of_bound"] < 1.0
    with pytest.raises(PlanningError, match=r"^subt_bins: must be an integer in"):
        optimality.run(parse(["--subt-penalty", "binned", "--subt-bins", "0"]))
    with pytest.raises(PlanningError, match=r"^subt_penalty: must be one of"):
        optimality.run(parse(["--subt-penalty", "tight"]))


def test_bad_arguments_raise_planning_error():
    with pytest.raises(PlanningError, match=r"^instances: must be >= 1, got 0$"):
        optimality.run(optimality.Settings(instances=0))
    with pytest.raises(PlanningError, match=r"^subt_seeds: must be <= 1000000, got 1000001$"):
        optimality.run(optimality.Settings(subt_seeds=1_000_001))
    with pytest.raises(PlanningError, match=r"^mcts_iterations: must be <= 10000000, got 10000001$"):
        optimality.run(optimality.Settings(mcts_iterations=10_000_001))
    with pytest.raises(PlanningError, match=r"^trials: must be >= 1, got True$"):
        optimality.run(optimality.Settings(trials=True))
    with pytest.raises(PlanningError, match="skip"):
        optimality.run(parse(["--skip", "everything"]))
    with pytest.raises(PlanningError, match="unknown planner"):
        optimality.run(parse(["--planners", "nope", "--skip", "fig42,subt"]))


def test_cli_exit_status_on_bad_input(capsys):
    assert main(["benchmark", "optimality", "--instances", "1000001"]) == 2
    assert "--instances: must be <= 1000000" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main(["benchmark", "optimality", "--instances", "0"])
    assert exit_info.value.code == 2 and "argument --instances: must be >= 1" in capsys.readouterr().err


def test_defaults_are_the_documented_benchmark():
    assert parse([]) == optimality.Settings()
