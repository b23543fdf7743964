"""Information-relaxation bound: zero penalty = oracle, exact without conflicts, never below the optimum."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.experiments.bound import (
    BaseStats,
    MixedPenalty,
    Penalty,
    ValuePenalty,
    controlled_reward,
    trial_bound,
    upper_bound,
)
from marsupial_deploy_ros.experiments.instances import fig42_problem, random_instance, truncated_poisson
from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners.baselines import PathPenalty, hindsight_solve, oracle_solve
from marsupial_deploy_ros.planning.planners.exact import exact_value
from marsupial_deploy_ros.planning.problem import Problem


def _zeros(problem):
    return PathPenalty(np.zeros((len(problem.carriers), problem.stages, int(max(problem.passengers)) + 1, 1)))


def _charged(problem, deployments, path: PathPenalty) -> float:
    """The penalty of a deployment path, counted stage by stage (independent of ``PathPenalty.charge``)."""
    N = problem.stages
    flat = deployments.reshape(-1)
    total = 0.0
    for c in range(len(problem.carriers)):
        r = int(problem.passengers[c])
        for j in range(N):
            r -= int(deployments[c, j])
            k = sum(int(flat[q]) for q in path.counted[c][j]) if path.counted else 0
            assert all(q % N <= j for q in (path.counted[c][j] if path.counted else ()))  # non-anticipative
            total += path.phi[c, j, r, k]
    return total


def _mix(problem, weights) -> MixedPenalty:
    kinds = (Penalty.CONFLICT, Penalty.SHARE, Penalty.SSAP)
    stats = BaseStats.of(problem, trials=50)
    return MixedPenalty(
        tuple(
            (ValuePenalty.for_problem(problem, k, stats=stats), w)
            for k, w in zip(kinds, weights, strict=True)
        )
    )


@pytest.mark.parametrize("seed", [0, 4, 7])
def test_zero_penalty_is_the_hindsight_oracle(seed):
    prob = random_instance(seed)
    zero_mix = _mix(prob, (0.0, 0.0, 0.0))
    for obs in sample_trials(prob, 10, seed=seed):
        res = hindsight_solve(prob, obs, _zeros(prob))
        oracle = oracle_solve(prob, obs)
        assert res.exact and oracle.exact
        assert res.value == pytest.approx(oracle.reward, abs=1e-9)
        assert trial_bound(prob, obs, None) == pytest.approx(oracle.reward)
        # the returned set is feasible and scores the value
        assert (res.deployments.sum(axis=1) == prob.passengers).all()
        assert prob.conflicts.reward(obs, res.deployments) == pytest.approx(res.value)
        none = ValuePenalty.for_problem(prob, Penalty.NONE)
        assert trial_bound(prob, obs, none) == pytest.approx(oracle.reward)
        assert trial_bound(prob, obs, zero_mix) == pytest.approx(oracle.reward)


@pytest.mark.parametrize("instance", [5, 12])
def test_the_search_finds_the_best_penalised_set(instance):
    """Brute force over every feasible deployment set of a tiny instance: the same maximum."""
    from itertools import combinations, product

    prob = random_instance(instance)
    C, N = len(prob.carriers), prob.stages
    sets = []
    for choice in product(*[list(combinations(range(N), int(d))) for d in prob.passengers]):
        dep = np.zeros((C, N), dtype=bool)
        for c, stages in enumerate(choice):
            dep[c, list(stages)] = True
        sets.append(dep)
    for kind, above in (
        (Penalty.CONFLICT, 0.0),
        (Penalty.CONFLICT, 1.0),
        (Penalty.LOSS, 0.0),
        (Penalty.LOSS, 1.0),
        (Penalty.SHARE, 0),
        (Penalty.SSAP, 0),
        ("mix", 0),
    ):
        pen = _mix(prob, (0.5, 0.75, -0.25)) if kind == "mix" else ValuePenalty.for_problem(prob, kind, above)
        for obs in sample_trials(prob, 1, seed=4):
            path, _ = pen.path_penalty(obs)
            best = max(prob.conflicts.reward(obs, dep) - _charged(prob, dep, path) for dep in sets)
            res = hindsight_solve(prob, obs, path)
            assert res.exact and res.value == pytest.approx(best)
            assert res.objective == pytest.approx(res.value)
            assert res.deployments.sum(axis=1).tolist() == list(prob.passengers)


def test_without_conflicts_the_bound_is_the_ssap_optimum_on_every_trial():
    prior = truncated_poisson(3.0)
    prob = Problem.stationary(["a", "b"], 2, 6, prior, Conflicts.none(2, 6))
    optimum = exact_value(prob)
    res = upper_bound(prob, 15, seed=2)
    assert res.exact_trials == 15
    assert np.allclose(res.values, optimum, atol=1e-9)  # perfect penalty: zero variance
    assert res.oracle > optimum
    # the optimal planner's reward, controlled by the same penalty along its own path, is the optimum
    for t, obs in enumerate(sample_trials(prob, 15, seed=2)):
        run = run_trial(prob, make_planner("ssap", seed=t), obs)
        controlled = controlled_reward(res.value_penalty, obs, run.deployments, run.reward)
        assert controlled == pytest.approx(optimum, abs=1e-9)


@pytest.mark.parametrize("kind", [Penalty.CONFLICT, Penalty.LOSS, Penalty.SHARE])
def test_penalty_has_mean_zero_along_a_non_anticipative_policy(kind):
    prob = fig42_problem(10)
    pen = ValuePenalty.for_problem(prob, kind)
    totals = []
    for t, obs in enumerate(sample_trials(prob, 200, seed=5)):
        dep = run_trial(prob, make_planner("ssap_conflict", seed=t), obs).deployments
        path, constant = pen.path_penalty(obs)
        totals.append(constant + _charged(prob, dep, path))
        assert path.charge(dep, prob.passengers) == pytest.approx(totals[-1] - constant)
        assert controlled_reward(pen, obs, dep, 10.0) == pytest.approx(10.0 - totals[-1])
    mean, sem = np.mean(totals), np.std(totals, ddof=1) / np.sqrt(len(totals))
    assert sem > 0 and abs(mean) < 4 * sem


@pytest.mark.parametrize("instance", range(8))
def test_bound_is_never_below_the_exact_optimum(instance):
    prob = random_instance(instance)
    optimum = exact_value(prob)
    runs = [(0, Penalty.CONFLICT), (1, Penalty.CONFLICT), (1, Penalty.LOSS)] + [(2, Penalty.SHARE)] * (
        instance % 2 == 0
    )
    for seed, kind in runs:
        res = upper_bound(prob, 40, seed=seed, penalty=kind)
        assert res.upper_bound + 3 * res.sem >= optimum
        assert res.upper_bound < res.oracle  # and tighter than the plain oracle


def test_auto_picks_on_pilot_bounds_the_oracle_included():
    """The choice is made on the candidates' pilot bounds, the plain oracle among them; the pilots
    have their own seed, so the choice does not depend on the reported trials. The pilot bound is
    controlled by the conflict-free oracle: here the 8 pilots' values are high, and the oracle's raw
    pilot mean is lower than the penalties' by that luck alone (on other trials it is far above)."""
    from marsupial_deploy_ros.experiments import bound

    prob = random_instance(1)
    res = upper_bound(prob, 5, seed=3)
    assert (
        set(res.pilot) == {"conflict", "conflict@1.5", "share", "ssap", "none"} == set(res.as_dict()["pilot"])
    )
    assert set(res.pilot_se) == set(res.pilot) == set(res.as_dict()["pilot_se"])
    assert res.penalty == "conflict"  # share's pilot bound is lower, within the paired comparison's noise
    assert res.pilot["share"] < res.pilot["conflict"]
    pilot = sample_trials(prob, bound.PILOT_TRIALS, bound.PILOT_SEED)
    raw_oracle = np.mean([trial_bound(prob, o, None) for o in pilot])
    raw_conflict = np.mean(
        [trial_bound(prob, o, ValuePenalty.for_problem(prob, Penalty.CONFLICT)) for o in pilot]
    )
    assert raw_oracle < raw_conflict and res.pilot["none"] > res.pilot["conflict"]
    other = upper_bound(prob, 3, seed=11)
    assert other.pilot == res.pilot and other.penalty == res.penalty


def test_the_pilot_estimate_is_the_control_variate_line_at_the_controls_mean():
    """The estimate is mean(v) - beta (mean(y) - known mean); its standard error is the regression
    line's at the known mean (plus the known mean's own error through beta), zero on an exact line."""
    from marsupial_deploy_ros.experiments.bound import pilot_estimate

    y = np.array([10.0, 12.0, 9.0, 15.0, 11.0, 13.0, 8.0, 14.0])
    line = 3.0 + 0.5 * y
    assert pilot_estimate(line, y, 11.0) == pytest.approx((3.0 + 0.5 * 11.0, 0.0))
    assert pilot_estimate(line, y, 11.0, 0.2)[1] == pytest.approx(0.5 * 0.2)
    noise = np.array([1.0, -1.0, 2.0, 0.0, -2.0, 1.0, 0.0, -1.0])
    v = line + noise
    fit = np.polyfit(y, v, 1)
    s2 = np.sum((v - np.polyval(fit, y)) ** 2) / (y.size - 2)
    se = np.sqrt(s2 * (1 / y.size + (11.0 - y.mean()) ** 2 / np.sum((y - y.mean()) ** 2)))
    assert pilot_estimate(v, y, 11.0) == pytest.approx((np.polyval(fit, 11.0), se))
    flat = np.full(8, 5.0)  # no spread in the control: the plain mean and its standard error
    assert pilot_estimate(v, flat, 7.0) == pytest.approx((v.mean(), np.std(v, ddof=1) / np.sqrt(8)))


def test_a_noisy_candidates_lucky_pilots_do_not_win():
    """A candidate whose pilot values scatter about the control variate's line (the plain oracle) has
    the lowest pilot bound here by luck, within the paired comparison's standard error: the earlier
    candidate stays. A lead of more than that standard error wins, and so does a later candidate that
    is both lower and more precise."""
    from marsupial_deploy_ros.experiments.bound import pick_candidate

    y = np.array([10.0, 12.0, 9.0, 15.0, 11.0, 13.0, 8.0, 14.0])
    wobble = np.array([0.1, -0.1, 0.0, 0.1, -0.1, 0.0, 0.1, -0.1])
    precise = 20.0 + 0.5 * (y - 11.0) + wobble
    raw = np.array([3.0, -4.0, 2.0, -3.0, 4.0, -2.0, 3.0, -3.0])
    scatter = raw - np.polyval(np.polyfit(y, raw, 1), y)  # off the line: the control cannot remove it
    for lead, winner in ((0.5, "share"), (6.0, "none")):
        noisy = 20.0 - lead + 0.5 * (y - 11.0) + scatter
        choice, means, errors = pick_candidate({"share": precise, "none": noisy}, y, 11.0)
        assert means["none"] < means["share"] and errors["none"] > 10 * errors["share"]
        assert choice == winner
    # noisy first: a precise candidate with a lower pilot bound replaces it however small its lead
    noisy = 20.0 + 0.5 * (y - 11.0) + scatter
    assert pick_candidate({"none": noisy, "share": precise - 0.01}, y, 11.0)[0] == "share"
    assert pick_candidate({"none": noisy, "share": precise + 0.01}, y, 11.0)[0] == "none"
    # equal candidates: the first
    assert pick_candidate({"a": precise, "b": precise.copy()}, y, 11.0)[0] == "a"


def test_on_the_truncated_subt_team_the_oracles_lucky_pilots_do_not_win():
    """The SubT team cut to 6 stages per carrier (priors coarsened to 6 values): the plain oracle's
    pilot bound is the lowest (below the optimum itself, by the pilots' luck), but its lead over
    ``share`` (lower and more precise than ``conflict``) is within the paired standard error, and
    ``auto`` picks ``share``."""
    from marsupial_deploy_ros.experiments.benchmark import SUBT_TEAM
    from marsupial_deploy_ros.experiments.bound import choose_penalty
    from marsupial_deploy_ros.experiments.instances import truncated_team
    from marsupial_deploy_ros.io.specs import load_scenario

    prob = truncated_team(load_scenario(SUBT_TEAM).problem, 6, support=6)
    pen, means, errors = choose_penalty(prob)
    assert min(means, key=means.get) == "none" and means["none"] < 1615.13  # V* (``exact``)
    assert means["share"] < means["conflict"] and errors["share"] < errors["conflict"]
    assert errors["none"] > 2 * errors["share"]
    assert pen.label == "share"


def test_a_mix_is_the_weighted_sum_of_its_parts_and_a_valid_bound():
    """Any weights (negative ones too) keep the mean zero: the mix's path penalty is the weighted sum
    of its parts', and its bound is never below the exact optimum."""
    prob = random_instance(3)
    weights = (0.6, 0.3, -0.2)
    mix = _mix(prob, weights)
    for t, obs in enumerate(sample_trials(prob, 5, seed=2)):
        dep = run_trial(prob, make_planner("ssap_conflict", seed=t), obs).deployments
        path, constant = mix.path_penalty(obs)
        parts = [(p.path_penalty(obs), w) for p, w in mix.parts]
        assert constant == pytest.approx(sum(w * c for (_, c), w in parts))
        assert path.charge(dep, prob.passengers) == pytest.approx(
            sum(w * pp.charge(dep, prob.passengers) for (pp, _), w in parts)
        )
    assert mix.label == "mix(conflict 0.6, share 0.3, ssap -0.2)"
    optimum = exact_value(prob)
    for seed in (0, 1):
        trials = sample_trials(prob, 40, seed=seed)
        values = [trial_bound(prob, obs, mix) for obs in trials]
        mean, sem = np.mean(values), np.std(values, ddof=1) / np.sqrt(len(values))
        assert mean + 3 * sem >= optimum
    with pytest.raises(PlanningError, match="at most one part"):
        MixedPenalty(((ValuePenalty.for_problem(prob, Penalty.CONFLICT), 1.0),) * 2)


def test_the_pilot_choice_does_not_depend_on_the_clock(monkeypatch):
    """Pilot searches stop on their node budget only: a clock that runs 1000 s per reading (a loaded
    machine) gives the same pilot bounds and choice."""
    from marsupial_deploy_ros.experiments.bound import choose_penalty
    from marsupial_deploy_ros.planning.planners import baselines

    prob = fig42_problem(10)
    calm, calm_means, calm_se = choose_penalty(prob, node_budget=2048)
    clock = iter(range(0, 10**9, 1000))
    monkeypatch.setattr(baselines.time, "perf_counter", lambda: float(next(clock)))
    slow, slow_means, slow_se = choose_penalty(prob, node_budget=2048)
    assert slow.label == calm.label and slow_means == calm_means and slow_se == calm_se


def test_the_reported_searches_do_not_depend_on_the_clock(monkeypatch):
    """The reported trials' searches stop on their node budget only (some are cut here): a clock
    that runs 1000 s per reading gives the same bound."""
    from marsupial_deploy_ros.planning.planners import baselines

    prob = fig42_problem(10)
    trials = sample_trials(prob, 4, seed=1)
    calm = upper_bound(prob, trials, node_budget=2500, penalty=Penalty.CONFLICT)  # the clock is read
    assert 0 < calm.exact_trials < len(trials)  # every 1,024 nodes: some searches run past a reading
    clock = iter(range(0, 10**9, 1000))
    monkeypatch.setattr(baselines.time, "perf_counter", lambda: float(next(clock)))
    slow = upper_bound(prob, trials, node_budget=2500, penalty=Penalty.CONFLICT)
    assert slow.values == calm.values and slow.oracle_values == calm.oracle_values


def test_a_budget_limited_search_still_bounds_the_inner_maximum():
    prob = fig42_problem(10)
    pen = ValuePenalty.for_problem(prob, Penalty.CONFLICT)
    for obs in sample_trials(prob, 3, seed=1):
        path, _ = pen.path_penalty(obs)
        full = hindsight_solve(prob, obs, path)
        cut = hindsight_solve(prob, obs, path, node_budget=20)
        assert full.exact and not cut.exact
        assert cut.value >= full.value - 1e-9 and cut.objective <= full.value + 1e-9


def test_bad_input_is_one_line():
    prob = random_instance(0)
    with pytest.raises(PlanningError, match="trials"):
        upper_bound(prob, 0)
    with pytest.raises(PlanningError, match="seed"):
        upper_bound(prob, 3, seed=-1)
    with pytest.raises(PlanningError, match="penalty"):
        upper_bound(prob, 3, penalty="blind")
    # a huge value is quoted briefly (planning.errors.brief), never whole
    neg = r"-10000000000000000\.\.\.0000000000000000000"
    with pytest.raises(PlanningError, match=rf"^trials: must be >= 1, got {neg}$"):
        upper_bound(prob, -(10**80))
    with pytest.raises(PlanningError, match=r"^penalty: must be one of .*, got 'x+\.\.\.x+'$") as info:
        upper_bound(prob, 3, penalty="x" * 10**5)
    assert len(str(info.value)) < 200


def test_every_penalty_scale_is_a_valid_bound_and_scale_zero_is_the_oracle():
    prob = random_instance(2)
    optimum = exact_value(prob)
    trials = sample_trials(prob, 40, seed=9)
    zero = upper_bound(prob, trials, scale=0.0, penalty=Penalty.CONFLICT)
    assert zero.values == pytest.approx(zero.oracle_values)
    for scale in (0.5, 2.0):
        res = upper_bound(prob, trials, scale=scale, penalty=Penalty.CONFLICT)
        assert res.upper_bound + 3 * res.sem >= optimum and res.as_dict()["penalty_scale"] == scale
    with pytest.raises(PlanningError, match="penalty_scale"):
        upper_bound(prob, 2, scale=float("nan"))


def test_binned_penalty_through_upper_bound_and_controlled_reward():
    """penalty="binned": the mean of binned_hindsight over the trials, every trial solved; without
    binning (a 3-value pmf, 3 bins) the bound is the optimum on every trial and an optimal planner's
    controlled reward is the optimum on every trial too."""
    from marsupial_deploy_ros.experiments.bound import BinnedPenalty
    from marsupial_deploy_ros.planning.planners.binned import binned_hindsight, binned_mission
    from marsupial_deploy_ros.planning.planners.exact import exact_value
    from marsupial_deploy_ros.planning.priors import pmf

    base = fig42_problem(4, 0, carriers=2, passengers=2, stages=5)
    p = Problem.stationary(base.carriers, 2, 5, pmf([0, 2, 5], [0.4, 0.4, 0.2]), base.conflicts)
    trials = sample_trials(p, 8, 21)
    b = upper_bound(p, trials, penalty="binned", bins=3)
    assert b.penalty == "binned@3" and b.exact_trials == 8 and isinstance(b.value_penalty, BinnedPenalty)
    vstar = exact_value(p)
    assert b.values == pytest.approx([vstar] * 8, rel=1e-9)
    assert b.values == pytest.approx([binned_hindsight(binned_mission(p, 3), o) for o in trials])
    for obs in trials:
        r = run_trial(p, make_planner("exact_binned", bins=3), obs)
        assert controlled_reward(b.value_penalty, obs, r.deployments, r.reward) == pytest.approx(vstar)
    with pytest.raises(PlanningError, match=r"^bins: "):
        upper_bound(p, 2, penalty="binned", bins=0)


def test_the_penalty_scale_has_one_range_for_every_penalty():
    """check_penalty_scale: a number within +-MAX_PENALTY_SCALE (inclusive), checked by upper_bound,
    choose_penalty, controlled_reward and the binned penalty (which then asks for 1); a huge integer is
    one line, not an OverflowError."""
    from marsupial_deploy_ros.experiments.bound import (
        MAX_PENALTY_SCALE,
        BinnedPenalty,
        check_penalty_scale,
        choose_penalty,
        controlled_reward,
    )

    assert MAX_PENALTY_SCALE == 100.0
    assert check_penalty_scale(100) == 100.0 and check_penalty_scale(-100.0) == -100.0
    assert check_penalty_scale(np.float64(0.5)) == 0.5 and check_penalty_scale(0) == 0.0
    prob = random_instance(2)
    for bad, shown in (
        (10**400, "100000000000000000...0000000000000000000"),
        (100.5, "100.5"),
        (True, "True"),
    ):
        with pytest.raises(PlanningError) as err:
            upper_bound(prob, 2, scale=bad)
        assert str(err.value) == f"penalty_scale: must be a number in [-100, 100], got {shown}"
    for bad in (float("nan"), float("-inf"), "1", None):
        with pytest.raises(PlanningError, match=r"^penalty_scale: must be a number in \[-100, 100\], got "):
            upper_bound(prob, 2, scale=bad)
    with pytest.raises(
        PlanningError, match=r"^penalty_scale: must be a number in \[-100, 100\], got 1e\+80$"
    ):
        choose_penalty(prob, 1e80)
    with pytest.raises(
        PlanningError, match=r"^penalty_scale: must be a number in \[-100, 100\], got 1e\+80$"
    ):
        BinnedPenalty.check_scale(1e80)
    with pytest.raises(PlanningError, match=r"^penalty_scale: the binned penalty is used at scale 1 only$"):
        BinnedPenalty.check_scale(2.0)
    res = upper_bound(prob, 2, penalty=Penalty.CONFLICT)
    obs = sample_trials(prob, 1, 3)[0]
    dep = np.zeros((len(prob.carriers), prob.stages), dtype=bool)
    with pytest.raises(PlanningError, match=r"^penalty_scale: must be a number in \[-100, 100\], got -101$"):
        controlled_reward(res.value_penalty, obs, dep, 0.0, -101)


def test_the_node_budget_has_one_range():
    """check_node_budget: an integer in 0..MAX_NODE_BUDGET, checked by upper_bound and choose_penalty
    before any trial is solved; the error names the field."""
    from marsupial_deploy_ros.experiments.bound import choose_penalty
    from marsupial_deploy_ros.planning.planners.baselines import MAX_NODE_BUDGET, check_node_budget

    assert check_node_budget(0) == 0 and check_node_budget(np.int64(MAX_NODE_BUDGET)) == MAX_NODE_BUDGET
    problem = fig42_problem(2)
    for bad in (MAX_NODE_BUDGET + 1, -1, 2.5, True, "7"):
        with pytest.raises(PlanningError, match=r"^node_budget: must be an integer in 0\.\.20000000, got "):
            upper_bound(problem, 1, node_budget=bad)
        with pytest.raises(PlanningError, match=r"^node_budget: must be an integer in 0\.\.20000000, got "):
            choose_penalty(problem, 1.0, node_budget=bad)


def test_the_bound_refuses_a_trial_with_fewer_values_than_passengers():
    # The oracle planner keeps what such a trial cannot take aboard; the bound's inner problem and its
    # oracle column count every passenger, so the trial is refused in one line.
    prob = Problem.stationary(
        2, 2, 3, truncated_poisson(3.0, 6), Conflicts.from_overlaps([[[0, 0], [1, 1]]], 2, 3)
    )
    short = np.array([[4.0, np.nan, np.nan], [1.0, 4.0, 4.0]])
    for penalty in ("none", "conflict", "auto", "binned"):
        with pytest.raises(PlanningError, match=r"^passengers\.0: 2 passengers but only 1 valid stages$"):
            upper_bound(prob, [short], penalty=penalty)
    with pytest.raises(PlanningError, match=r"^passengers\.0: 2 passengers but only 1 valid stages$"):
        trial_bound(prob, short, None)
    res = run_trial(prob, make_planner("oracle"), short)
    assert res.aboard.tolist() == [1, 0] and res.reward == oracle_solve(prob, short).reward


def test_every_penalty_bounds_a_trial_that_misses_a_value_with_enough_points_left():
    """A value missing at a valid stage: the point is not deployable and its penalty term is its mean
    (binned: averaged over its bins), for every penalty; the binned bound is the best reward minus
    charge over the sets that deploy every passenger elsewhere (brute force)."""
    import itertools

    from marsupial_deploy_ros.planning.planners.baselines import set_reward
    from marsupial_deploy_ros.planning.planners.binned import binned_path_penalty

    prob = Problem.stationary(
        2, 2, 4, truncated_poisson(3.0, 6), Conflicts.from_overlaps([[[0, 0], [1, 1]]], 2, 4)
    )
    gap = np.array([[4.0, np.nan, 2.0, 5.0], [1.0, 4.0, 4.0, 3.0]])
    oracle = float(hindsight_solve(prob, gap).reward)
    for penalty in ("none", "conflict", "share", "binned"):
        b = upper_bound(prob, [gap], penalty=penalty, bins=3)
        assert b.oracle == oracle and np.isfinite(b.upper_bound)
        assert penalty != "none" or b.upper_bound == oracle
    mission = b.value_penalty.mission()
    adj = np.asarray(prob.conflicts.adjacency, dtype=bool)
    values = []
    pairs = itertools.combinations
    for s0, s1 in itertools.product(pairs([0, 2, 3], 2), pairs(range(4), 2)):
        dep = np.zeros((2, 4), dtype=bool)
        dep[0, list(s0)] = dep[1, list(s1)] = True
        values.append(set_reward(np.nan_to_num(gap), dep, adj) - binned_path_penalty(mission, gap, dep))
    assert b.upper_bound == pytest.approx(max(values), abs=1e-9)
