"""exact_binned: the bins, the planner (the binned optimum earned on real values) and the upper bound
(the binned optimum's value function as the penalty: never below the real optimum, exact without
binning, mean-zero along real planners)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from marsupial_deploy_ros.experiments.instances import fig42_problem
from marsupial_deploy_ros.experiments.sweep import mean_sem
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners.baselines import set_reward
from marsupial_deploy_ros.planning.planners.binned import (
    BinnedMission,
    Bins,
    binned_hindsight,
    binned_mission,
    binned_path_penalty,
    check_bins,
)
from marsupial_deploy_ros.planning.planners.exact import exact_value
from marsupial_deploy_ros.planning.priors import pmf
from marsupial_deploy_ros.planning.problem import Problem

SIX = pmf([0, 1, 2, 4, 6, 9], [0.25, 0.2, 0.2, 0.15, 0.12, 0.08])


def problem(prior=SIX, carriers=3, passengers=2, stages=6, overlaps=6, seed=0) -> Problem:
    base = fig42_problem(overlaps, seed, carriers=carriers, passengers=passengers, stages=stages)
    return Problem.stationary(base.carriers, passengers, stages, prior, base.conflicts)


def test_bins_are_consecutive_equal_mass_at_their_means():
    b = Bins.of(SIX, 3)
    # mass middles 0.125, 0.35, 0.55, 0.725, 0.86, 0.96 -> bins 0, 1, 1, 2, 2, 2
    assert b.bin_of.tolist() == [0, 1, 1, 2, 2, 2]
    assert b.masses == pytest.approx([0.25, 0.4, 0.35])
    assert b.means == pytest.approx([0.0, 1.5, (4 * 0.15 + 6 * 0.12 + 9 * 0.08) / 0.35])
    assert float(b.masses @ b.means) == pytest.approx(SIX.mean())  # the mean is kept
    assert Bins.of(SIX, 10).means.tolist() == [0, 1, 2, 4, 6, 9]  # no binning: the support itself
    assert Bins.of(SIX, 1).means == pytest.approx([SIX.mean()])
    # a value between support values goes with the support value below it; below the support, bin 0
    assert [b.index(x) for x in (0, 1.5, 3.9, 4, 100, -5)] == [0, 1, 1, 2, 2, 0]


@pytest.mark.parametrize("bad", [0, -1, 2.5, True, "4", None, 11, 10**30])
def test_bins_option_is_checked_in_one_line(bad):
    with pytest.raises(PlanningError, match=r"^bins: ") as info:
        check_bins(bad)
    assert "\n" not in str(info.value) and len(str(info.value)) < 200
    if not isinstance(bad, str):  # make_planner reads option strings as their field's type
        with pytest.raises(PlanningError, match=r"^bins: "):
            make_planner("exact_binned", bins=bad)


def test_refuses_learning_hazard_and_continuous_priors():
    from marsupial_deploy_ros.planning.learning import poisson_gamma
    from marsupial_deploy_ros.planning.priors import normal

    p = problem()
    with pytest.raises(PlanningError, match=r"^prior: exact_binned needs fixed priors"):
        BinnedMission.of(Problem.stationary(p.carriers, 2, 6, poisson_gamma(8, 2), p.conflicts), 4)
    with pytest.raises(PlanningError, match=r"^prior: exact_binned needs discrete priors"):
        BinnedMission.of(Problem.stationary(p.carriers, 2, 6, normal(4, 1), p.conflicts), 4)
    with pytest.raises(PlanningError, match=r"^hazard: "):
        BinnedMission.of(Problem.stationary(p.carriers, 2, 6, SIX, p.conflicts, hazard=0.1), 4)


def test_without_binning_it_is_exact_and_the_bound_is_the_optimum_on_every_trial():
    p = problem()
    vstar = exact_value(p)
    trials = sample_trials(p, 12, 3)
    for obs in trials:
        a = run_trial(p, make_planner("exact_binned", bins=6), obs)
        b = run_trial(p, make_planner("exact"), obs)
        assert np.array_equal(a.deployments, b.deployments)
    m = binned_mission(p, 6)
    assert [binned_hindsight(m, o) for o in trials] == pytest.approx([vstar] * len(trials), rel=1e-9)


def test_the_binned_optimum_is_earned_on_real_values():
    """A policy that sees only bins earns the binned mission's optimum in expectation (a lower bound
    on the real optimum): 300 trials, within 3 SE."""
    p = problem(stages=5, overlaps=4)
    m = binned_mission(p, 3)
    target = exact_value(m.coarse)
    assert target <= exact_value(p) + 1e-9
    rewards = [run_trial(p, make_planner("exact_binned", bins=3), o).reward for o in sample_trials(p, 300, 8)]
    mean, sem = mean_sem(rewards)
    assert abs(mean - target) < 3 * sem + 1e-9


@pytest.mark.parametrize("seed", [0, 1])
def test_bound_is_never_below_the_optimum(seed):
    """The real optimum of a 6-value prior against the bound from 2 and 3 bins: 50 trials, 3 SE."""
    p = problem(stages=4, overlaps=4, seed=seed)
    vstar = exact_value(p)
    trials = sample_trials(p, 50, 100 + seed)
    for bins in (2, 3):
        m = binned_mission(p, bins)
        mean, sem = mean_sem([binned_hindsight(m, o) for o in trials])
        assert mean + 3 * sem >= vstar
        oracle = np.mean([run_trial(p, make_planner("oracle"), o).reward for o in trials])
        assert mean < oracle  # tighter than the plain hindsight oracle here


def test_penalty_has_mean_zero_along_real_planners_and_is_the_bound_s_charge():
    p = problem()
    m = binned_mission(p, 3)
    adj = np.asarray(p.conflicts.adjacency, dtype=bool)
    trials = sample_trials(p, 150, 11)
    for name in ("ssap_conflict", "random"):
        charges = [
            binned_path_penalty(m, o, run_trial(p, make_planner(name, seed=i), o).deployments)
            for i, o in enumerate(trials)
        ]
        mean, sem = mean_sem(charges)
        assert abs(mean) < 3 * sem
    # the bound is the largest reward minus charge: no deployment set beats it, one attains it
    obs = trials[0]
    best = binned_hindsight(m, obs)
    some = run_trial(p, make_planner("ssap_conflict"), obs).deployments
    assert set_reward(obs, some, adj) - binned_path_penalty(m, obs, some) <= best + 1e-9
    with pytest.raises(PlanningError, match=r"^deployments: carrier r1 keeps 2 passengers aboard; the "):
        binned_path_penalty(m, obs, np.zeros_like(some))
    too_many = r"^deployments: stage 2 deploys \[0, 1, 2\], not a feasible action$"
    with pytest.raises(PlanningError, match=too_many):
        binned_path_penalty(m, obs, np.ones_like(some))  # more than the passengers


def test_bound_attains_its_value_on_a_brute_forced_tiny_instance():
    """Two carriers x 3 stages, one passenger each: the bound equals the largest reward minus charge
    over every feasible deployment set."""
    import itertools

    p = problem(carriers=2, passengers=1, stages=3, overlaps=2)
    m = binned_mission(p, 2)
    adj = np.asarray(p.conflicts.adjacency, dtype=bool)
    for obs in sample_trials(p, 5, 2):
        values = []
        for j0, j1 in itertools.product(range(3), range(3)):
            dep = np.zeros((2, 3), dtype=bool)
            dep[0, j0] = dep[1, j1] = True
            values.append(set_reward(obs, dep, adj) - binned_path_penalty(m, obs, dep))
        assert binned_hindsight(m, obs) == pytest.approx(max(values), abs=1e-9)


def test_planner_plays_values_off_the_support():
    """A real value not in the prior's support is seen through the nearest bin below it."""
    p = problem()
    obs = sample_trials(p, 1, 4)[0] + 0.5
    r = run_trial(p, make_planner("exact_binned", bins=3), obs)
    assert r.deployments.sum(axis=1).tolist() == [2, 2, 2]
    assert math.isfinite(r.reward)


def _gapped(p: Problem, obs: np.ndarray, rng: np.random.Generator, rate: float = 0.3) -> np.ndarray:
    """``obs`` missing (NaN) some values at valid stages, each carrier keeping a point per passenger."""
    out = obs.copy()
    for c in range(len(p.carriers)):
        for j in rng.permutation(p.stages):
            if rng.random() < rate and np.isfinite(out[c]).sum() > p.passengers[c]:
                out[c, j] = np.nan
    return out


def test_a_trial_missing_values_is_bounded_as_by_the_per_carrier_penalty():
    """A missing value cannot be deployed at and is averaged over its bins: without conflicts and
    binning the joint value function is the per-carrier one, so the bound and the charge of a
    planner's path are the SSAP penalty's on every gapped trial (a stage missing all its values pays
    nothing, as a carrier missing its value does there)."""
    from marsupial_deploy_ros.experiments.bound import (
        BinnedPenalty,
        ValuePenalty,
        controlled_reward,
        trial_bound,
    )
    from marsupial_deploy_ros.planning.conflicts import Conflicts

    p = Problem.stationary(3, 2, 5, pmf([0, 2, 5], [0.5, 0.3, 0.2]), Conflicts.none(3, 5))
    ssap, binned = ValuePenalty.for_problem(p, "ssap"), BinnedPenalty(p, 3)
    rng = np.random.default_rng(5)
    gaps = aboard = 0
    for obs in sample_trials(p, 30, 8):
        o = _gapped(p, obs, rng)
        gaps += int(np.isnan(o).sum())
        assert binned_hindsight(binned.mission(), o) == pytest.approx(trial_bound(p, o, ssap), abs=1e-9)
        res = run_trial(p, make_planner("ssap"), o)
        if res.aboard.any():  # forced where the trial misses the value: outside the binned solver's states
            c = int(np.flatnonzero(res.aboard)[0])
            want = rf"^deployments: carrier {p.carriers[c]} keeps {res.aboard[c]} passengers aboard; the "
            with pytest.raises(PlanningError, match=want):
                controlled_reward(binned, o, res.deployments, res.reward)
            aboard += 1
            continue
        assert controlled_reward(binned, o, res.deployments, res.reward) == pytest.approx(
            controlled_reward(ssap, o, res.deployments, res.reward), abs=1e-9
        )
    assert gaps > 40 and 0 < aboard < 15


def test_the_penalty_of_a_trial_missing_values_has_mean_zero_exactly():
    """Every trial of a binned mission with conflicts, one value always missing: along real planners'
    paths the charge has mean zero (exactly, over the trials' probabilities), and no path's reward
    minus charge is above the trial's bound."""
    import itertools

    prior = pmf([0, 1, 3], [0.3, 0.4, 0.3])
    p = problem(prior, carriers=2, passengers=1, stages=3, overlaps=3)
    assert np.asarray(p.conflicts.adjacency).any()
    m = binned_mission(p, 2)
    assert len(m.point_bins[0][0].means) == 2  # binned: two of the three values share a bin
    adj = np.asarray(p.conflicts.adjacency, dtype=bool)
    points = [(0, 0), (0, 2), (1, 0), (1, 1), (1, 2)]  # carrier 0 misses stage 1
    values, probs = prior.support()
    mean = {"ssap_conflict": 0.0, "exact_binned": 0.0}
    for combo in itertools.product(range(len(values)), repeat=len(points)):
        obs = np.full((2, 3), np.nan)
        for (c, j), i in zip(points, combo, strict=True):
            obs[c, j] = values[i]
        weight = math.prod(probs[i] for i in combo)
        best = binned_hindsight(m, obs)
        for name in mean:
            planner = make_planner(name, bins=2) if name == "exact_binned" else make_planner(name)
            dep = run_trial(p, planner, obs).deployments
            charge = binned_path_penalty(m, obs, dep)
            assert set_reward(np.nan_to_num(obs), dep, adj) - charge <= best + 1e-9
            mean[name] += weight * charge
    assert mean == pytest.approx({"ssap_conflict": 0.0, "exact_binned": 0.0}, abs=1e-12)
    at_gap = np.zeros((2, 3), dtype=bool)
    at_gap[0, 1] = at_gap[1, 0] = True
    with pytest.raises(PlanningError, match=r"^deployments: stage 1 deploys \[0\], not a feasible action$"):
        binned_path_penalty(m, obs, at_gap)
