"""demo: what the closed-loop planner compared, the sampled planner table and the picture (no ROS)."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros import demo
from marsupial_deploy_ros.experiments.sweep import evaluate
from marsupial_deploy_ros.io.specs import load_scenario


@pytest.fixture(scope="module")
def synthetic():
    _, path = demo.shipped_recording(demo.SYNTHETIC_NAME)
    scenario = load_scenario(path)
    return scenario.problem, scenario.trials[0]


@pytest.fixture(scope="module")
def subt():
    _, path = demo.shipped_recording("subt_alpha_team")
    scenario = load_scenario(path)
    return scenario.problem, scenario.trials[0]


@pytest.fixture(scope="module")
def table(synthetic):
    return demo.sampled(synthetic[0], "rollout_ssap", trials=2, seed=0, iterations=0)


@pytest.mark.parametrize("case", ["synthetic", "subt"])
def test_explain_steps_like_evaluate_and_its_estimates_explain_the_decisions(case, request):
    problem, obs = request.getfixturevalue(case)
    why = demo.explain(problem, obs, "rollout_ssap", seed=0, iterations=0)
    same = evaluate(problem, "rollout_ssap", [obs], seed=0).trials[0].deployments
    assert np.array_equal(why["deployments"], same)
    dv, cv = why["deploy_value"], why["continue_value"]
    both = np.isfinite(dv) & np.isfinite(cv)
    assert both.any()  # conflicts: the planner compared deploy and continue somewhere
    deployed = why["deployments"]
    # the side it chose is the one it estimated at least as high
    assert np.all(dv[both & deployed] >= cv[both & deployed])
    assert np.all(cv[both & ~deployed] >= dv[both & ~deployed])
    # nothing is reported where the carrier could not deploy (invalid stage)
    assert np.all(np.isnan(dv[~problem.valid])) and np.all(np.isnan(why["threshold"][~problem.valid]))


def test_sampled_table_is_paired_on_the_same_missions(synthetic, table):
    problem, _ = synthetic
    assert list(table) == list(demo.comparison_planners("rollout_ssap"))
    assert table["rollout_ssap"]["diff"] == 0.0
    assert table["oracle"]["diff"] >= 0.0  # the hindsight oracle is never worse on the same mission
    ssap = evaluate(problem, "ssap", 2, seed=demo.SAMPLED_SEED_OFFSET)  # sampled with seed + offset
    assert table["ssap"]["mean"] == pytest.approx(ssap.mean_reward)


def test_planner_table_and_picture(synthetic, table, tmp_path):
    problem, obs = synthetic
    why = demo.explain(problem, obs, "rollout_ssap", seed=0, iterations=0)
    mission = demo.baselines(
        type("S", (), {"problem": problem})(), obs, seed=0, algorithm="rollout_ssap", iterations=0
    )
    samples = table
    reward = mission["rollout_ssap"]["reward"]
    text = demo.format_planners("rollout_ssap", reward, why["deployments"], mission, samples, 2)
    assert "sampled (2 trials)" in text and "paired vs rollout_ssap" in text
    assert text.count("±") == 2 * len(mission) - 1  # mean ± SEM per planner, paired diff but for itself
    out = tmp_path / "demo.png"
    demo.plot(out, problem, obs, why["deployments"], why, "synthetic")
    assert out.stat().st_size > 10_000


def test_drawn_thresholds_are_the_packages_ssap_thresholds(synthetic):
    # The picture's threshold bars come from the planner's report, i.e. the stage view's table: the SSAP
    # recurrence for the carrier's valid stages left and passengers left, computed here independently.
    from marsupial_deploy_ros.planning.evaluation import stage_state
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    problem, obs = synthetic
    why = demo.explain(problem, obs, "rollout_ssap", seed=0, iterations=0)
    deployed = why["deployments"]
    checked = 0
    for j in range(problem.stages):
        state = stage_state(problem, obs, deployed, j)
        for c in range(problem.n_carriers):
            if not (state.valid[c, j] and state.remaining[c] > 0):
                continue
            later = [s for s in range(j, problem.stages) if problem.valid[c, s]]
            r = int(state.remaining[c])
            table = compute_thresholds([problem.priors[c][s] for s in later], len(later), r).table
            assert why["threshold"][c, j] == pytest.approx(table[len(later), r], rel=1e-12), (c, j)
            checked += 1
    assert checked > 0
