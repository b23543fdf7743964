"""Baselines pinned by their decisions and reported numbers: per-carrier SSAP with per-stage priors,
schedule gaps and surprise invalid stages against a brute-force stopping program; random's
probabilities; the partition methods' thresholds; the oracle's options."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pin_helpers import mission_reward, single_carrier_dp

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials, stage_state
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.priors import pmf, poisson
from marsupial_deploy_ros.planning.problem import Problem


def per_stage_problem(valid=None, passengers=(2, 1, 3)):
    rng = np.random.default_rng(7)
    rows = []
    for _c in range(3):
        rows.append(
            tuple(pmf([b, b + 2, b + 9], [0.5, 0.3, 0.2]) for b in rng.choice([0.0, 15.0, 70.0], size=7))
        )
    return Problem(("a", "b", "c"), np.array(passengers), 7, tuple(rows), Conflicts.none(3, 7), valid)


def expected_stopping(problem, state, c):
    """(threshold, expected value) of carrier c from the state's valid stages >= the current one."""
    j = state.stage
    stages = [s for s in range(j, problem.stages) if state.valid[c, s]]
    r = int(state.remaining[c])
    if not stages:
        return math.inf, 0.0
    supports = [tuple(map(list, problem.priors[c][s].support())) for s in stages]
    value, threshold = single_carrier_dp(supports, int(problem.passengers[c]))
    return threshold(0, r), value(0, r)


@pytest.mark.parametrize("gaps", [False, True])
def test_ssap_decisions_and_reports_follow_the_per_stage_program(gaps):
    valid = None
    if gaps:
        valid = np.ones((3, 7), dtype=bool)
        valid[0, [1, 4]] = False
        valid[2, 0] = False
    prob = per_stage_problem(valid)
    for t, obs in enumerate(sample_trials(prob, 4, seed=1)):
        obs = obs.copy()
        if t % 2:
            obs[1, 2] = np.nan  # a surprise: carrier b is not valid at stage 2
        planner = make_planner("ssap")
        dep = np.zeros((3, 7), dtype=bool)
        for j in range(7):
            state = stage_state(prob, obs, dep, j)
            act = planner.decide(prob, state)
            for c in range(3):
                threshold, value = expected_stopping(prob, state, c)
                r = int(state.remaining[c])
                n = int(state.valid[c, j:].sum())
                want = bool(state.valid[c, j] and r > 0 and (r >= n or obs[c, j] > threshold))
                assert bool(act[c]) == want, (t, j, c)
                assert planner.last_info["threshold"][c] == pytest.approx(threshold), (t, j, c)
                assert planner.last_info["expected_reward"][c] == pytest.approx(value), (t, j, c)
            dep[:, j] = act
        assert dep.sum(axis=1).tolist() == prob.passengers.tolist()


def test_ssap_carrier_without_valid_stages_left_reports_nothing_to_gain():
    valid = np.ones((1, 3), dtype=bool)
    prob = Problem.stationary(1, 1, 3, poisson(3.0), valid=valid)
    obs = np.array([[5.0, np.nan, np.nan]])
    planner = make_planner("ssap")
    state = stage_state(prob, obs, np.array([[True, False, False]]), 2)
    assert planner.decide(prob, state).tolist() == [False]
    assert planner.last_info["threshold"][0] == math.inf
    assert planner.last_info["expected_reward"][0] == 0.0


def test_random_reports_its_deploy_probability_and_only_deploys_where_allowed():
    valid = np.array([[True, True, True, True], [False, True, True, True]])
    prob = Problem.stationary(2, [2, 1], 4, poisson(3.0), valid=valid)
    planner = make_planner("random", seed=4)
    state = stage_state(prob, np.full((2, 4), 1.0), np.zeros((2, 4), dtype=bool), 0)
    counts = np.zeros(2)
    for _ in range(400):
        act = planner.decide(prob, state)
        counts += act
        assert planner.last_info["expected_reward"].tolist() == [0.5, pytest.approx(1 / 3)]
    assert counts[1] == 0  # invalid now
    assert 160 < counts[0] < 240  # p = r / n = 2 / 4
    again = [make_planner("random", seed=4).decide(prob, state).tolist() for _ in range(2)]
    assert again[0] == again[1]
    with pytest.raises(PlanningError, match=r"^seed: must be an integer >= 0"):
        make_planner("random", seed=-1)


def test_partition_cayley_moser_thresholds_use_each_partitions_own_priors():
    # One passenger per partition of 3 stages; stage priors differ, so each partition has its own table.
    lo, mid, hi = pmf([0, 4], [0.5, 0.5]), pmf([10, 20], [0.5, 0.5]), pmf([1, 3], [0.5, 0.5])
    priors = ((mid, lo, hi, lo, hi, mid),)
    prob = Problem(("a",), np.array([2]), 6, priors, Conflicts.none(1, 6))
    planner = make_planner("partition_cayley_moser")
    obs = np.array([[12.0, 1.0, 2.0, 3.0, 2.0, 15.0]])
    dep = np.zeros((1, 6), dtype=bool)
    thresholds = []
    for j in range(6):
        state = stage_state(prob, obs, dep, j)
        dep[:, j] = planner.decide(prob, state)
        thresholds.append(float(planner.last_info["threshold"][0]))
    # partition [0, 1, 2]: at 0, E[max(X_1, E X_2)] = E[max(lo, 2)] = 3 -> 12 deploys
    # partition [3, 4, 5]: at 3, E[max(hi, 15)] = 15 -> 3 waits; at 4, E[mid] = 15 -> 2 waits; 5 forced
    assert thresholds[0] == pytest.approx(3.0)
    assert thresholds[3] == pytest.approx(15.0) and thresholds[4] == pytest.approx(15.0)
    assert thresholds[5] == -math.inf
    assert dep[0].tolist() == [True, False, False, False, False, True]


def test_partition_secretary_reports_the_best_seen():
    prob = Problem.stationary(1, 1, 6, poisson(3.0))
    obs = np.array([[3.0, 5.0, 4.0, 6.0, 9.0, 2.0]])
    planner = make_planner("partition_secretary")
    dep = np.zeros((1, 6), dtype=bool)
    seen = []
    for j in range(6):
        dep[:, j] = planner.decide(prob, stage_state(prob, obs, dep, j))
        seen.append(float(planner.last_info["threshold"][0]))
        if dep[0, j]:
            break
    assert seen == [math.inf, math.inf, 5.0, 5.0]  # observe 2 (int(6 / e)), then beat their best
    assert np.flatnonzero(dep[0]).tolist() == [3]


@pytest.mark.parametrize("name", ["partition_secretary", "partition_cayley_moser"])
def test_a_partitions_last_stage_deploys_below_the_rule(name):
    """Two passengers over six stages: the partitions [0, 1, 2] and [3, 4, 5]. The secretary observes
    int(3 / e) = 1 point (best 2) and 1 does not beat it; Cayley-Moser waits at 2 and 1 (below E X = 3);
    yet stage 2 ends the partition: both deploy its 0 there, threshold -inf."""
    prob = Problem.stationary(1, 2, 6, poisson(3.0))
    obs = np.array([[2.0, 1.0, 0.0, 1.0, 9.0, 4.0]])
    planner = make_planner(name)
    dep = np.zeros((1, 6), dtype=bool)
    for j in range(3):
        dep[:, j] = planner.decide(prob, stage_state(prob, obs, dep, j))
    assert dep[0, :3].tolist() == [False, False, True]
    assert planner.last_info["threshold"].tolist() == [-math.inf]


def test_oracle_options_and_labels():
    prob = Problem.stationary(
        2, 1, 3, poisson(3.0), Conflicts.from_overlaps([[[0, 0], [1, 0]], [[0, 1], [1, 1]]], 2, 3)
    )
    obs = np.array([[9.0, 8.0, 1.0], [9.0, 7.0, 1.0]])
    planner = make_planner("oracle")
    res = run_trial(prob, planner, obs)
    # Best: c0 at 0 (9) and c1 at 1 (7), or c1 at 0 and c0 at 1 (8): 9 + 8 = 17 beats 9 + 7.
    assert res.reward == pytest.approx(17.0)
    assert res.deployments.astype(int).tolist() == [[0, 1, 0], [1, 0, 0]]
    assert planner.last_info["exact"] is True and planner.label == "oracle"
    assert make_planner("oracle", time_budget=2.5).time_budget == 2.5
    assert make_planner("oracle").time_budget == 10.0
    assert make_planner("oracle", node_budget=7).node_budget == 7


@pytest.mark.parametrize(
    "name", ["ssap", "random", "oracle", "partition_oracle", "partition_cayley_moser", "partition_secretary"]
)
def test_unknown_options_are_refused(name):
    with pytest.raises(PlanningError, match=rf"^depth: unknown option for {name} \(known: "):
        make_planner(name, depth=2)


def big_oracle_instance():
    """5 carriers x 12 stages, 4 passengers each, 40 random pair overlaps: ~2,000 search nodes."""
    rng = np.random.default_rng(0)
    ov = [[[int(c), int(rng.integers(12))] for c in rng.choice(5, 2, replace=False)] for _ in range(40)]
    prob = Problem.stationary(5, 4, 12, poisson(4.0), Conflicts.from_overlaps(ov, 5, 12))
    obs = rng.poisson(4.0, (5, 12)).astype(float) + rng.random((5, 12))
    return prob, obs


@pytest.mark.parametrize(("budget", "exact"), [(3600.0, True), (0.95, True), (1e-9, False)])
def test_oracle_time_budget(budget, exact):
    # The clock is checked every 1,024 nodes; a search of ~2,000 nodes takes well under a second.
    prob, obs = big_oracle_instance()
    planner = make_planner("oracle", time_budget=budget)
    res = run_trial(prob, planner, obs)
    assert planner.last_info["exact"] is exact
    assert res.label == ("oracle" if exact else "oracle(bound)")
    assert res.deployments.sum(axis=1).tolist() == [4] * 5
    if exact:
        assert planner.last_info["nodes"] > 1024
    best = run_trial(prob, make_planner("oracle"), obs).reward
    assert res.reward <= best + 1e-9


def test_oracle_class_defaults_are_the_registry_defaults():
    from marsupial_deploy_ros.planning.planners.baselines import OraclePlanner

    assert OraclePlanner().node_budget == 200_000 == make_planner("oracle").node_budget
    assert OraclePlanner().time_budget == 10.0


def test_oracle_solve_defaults_are_the_planners():
    import inspect

    from marsupial_deploy_ros.planning.planners.baselines import OraclePlanner, hindsight_solve, oracle_solve

    for solve in (oracle_solve, hindsight_solve):
        params = inspect.signature(solve).parameters
        assert params["node_budget"].default == OraclePlanner().node_budget == 200_000
        assert params["time_budget"].default == OraclePlanner().time_budget == 10.0


def test_partition_cayley_moser_deploys_only_strictly_above_its_threshold():
    # One passenger over two stages: the threshold at stage 0 is E[X] = 1, a support value; a tie goes on.
    prob = Problem.stationary(1, 1, 2, pmf([0, 1, 2], [0.25, 0.5, 0.25]))
    planner = make_planner("partition_cayley_moser")
    for x, deploy in ((1.0, False), (2.0, True)):
        obs = np.array([[x, 0.0]])
        action = planner.decide(prob, stage_state(prob, obs, np.zeros((1, 2), dtype=bool), 0))
        assert action.tolist() == [deploy]
        assert planner.last_info["threshold"].tolist() == [1.0]


def test_oracle_node_budget_is_inclusive():
    """A budget of exactly the nodes an unlimited search visits still finishes it (exact)."""
    from marsupial_deploy_ros.planning.planners.baselines import oracle_solve

    prob, obs = big_oracle_instance()
    full = oracle_solve(prob, obs)
    assert full.exact and full.nodes > 1
    same = oracle_solve(prob, obs, node_budget=full.nodes)
    assert same.exact and same.nodes == full.nodes and same.reward == full.reward
    assert not oracle_solve(prob, obs, node_budget=full.nodes - 1).exact


def test_partition_oracle_takes_valid_observed_stages_only():
    """Hindsight per partition: the best point among the stages that are valid and observed; a high value
    at an invalid stage or a NaN at a valid one is never taken."""
    valid = np.array([[True, False, True, True, True, True]])
    prob = Problem(("a",), np.array([2]), 6, ((poisson(3.0),) * 6,), Conflicts.none(1, 6), valid)
    # the valid observed stages 0, 2, 4, 5 split into the partitions [0, 2] and [4, 5]
    obs = np.array([[1.0, 99.0, 2.0, np.nan, 5.0, 4.0]])
    res = run_trial(prob, make_planner("partition_oracle"), obs)
    assert res.deployments.astype(int).tolist() == [[0, 0, 1, 0, 1, 0]]


def test_planner_constructors_take_only_their_options():
    """Every init field of a registered planner class is an option or set by the registry (name, seed,
    budgets, fixed fields); run-time reports such as last_info are not constructor arguments."""
    import dataclasses

    from marsupial_deploy_ros.planning.planner import PLANNERS, load_planners

    load_planners()
    for entry in PLANNERS.values():
        init = {f.name for f in dataclasses.fields(entry.cls) if f.init}
        extra = init - set(entry.options) - {"name", "seed", "time_budget", entry.iterations, *entry.fixed}
        assert not extra, (entry.name, extra)


def greedy_optimal_clash():
    """c0's 5 (stage 0) overlaps c1's 1 (stage 0); c0's 10 and c1's 0 (stage 1) conflict with nothing.

    One passenger each: the top values, 10 + 1 = 11, are also the best set."""
    prob = Problem.stationary(2, 1, 2, poisson(4.0), Conflicts.from_overlaps([[[0, 0], [1, 0]]], 2, 2))
    return prob, np.array([[5.0, 10.0], [1.0, 0.0]])


def test_oracle_search_starts_from_the_top_values():
    # Search over the conflict points (c0's 5, c1's 1) from the top-values incumbent (11): the root's
    # bound (10 + 1 = 11) does not beat the incumbent, so the search ends at its first node. Without
    # the incumbent it would branch on the 5 and visit more nodes.
    from marsupial_deploy_ros.planning.planners.baselines import oracle_solve

    prob, obs = greedy_optimal_clash()
    res = oracle_solve(prob, obs)
    assert res.exact and res.nodes == 1 and res.reward == 11.0
    assert res.deployments.tolist() == [[False, True], [True, False]]
    # a search stopped at its first node keeps that incumbent: each carrier's top values
    stopped = oracle_solve(prob, obs[:, ::-1], node_budget=0)
    assert not stopped.exact and stopped.nodes == 1
    assert stopped.deployments.tolist() == [[True, False], [False, True]]
    assert stopped.reward == 11.0


@pytest.mark.parametrize("stages", [1, 2])
def test_partition_secretary_with_nothing_to_observe_takes_the_first_point(stages):
    # A partition of 1 or 2 stages observes int(L / e) = 0 points: the first valid value beats -inf.
    prob = Problem.stationary(1, 1, stages, poisson(3.0))
    obs = np.array([[0.0, 7.0][:stages]])
    planner = make_planner("partition_secretary")
    action = planner.decide(prob, stage_state(prob, obs, np.zeros((1, stages), dtype=bool), 0))
    assert action.tolist() == [True]
    assert planner.last_info["threshold"].tolist() == [-math.inf]


def test_partition_secretary_with_every_observed_value_missing_takes_the_first_point_after():
    # Both points of the observation phase (int(6 / e) = 2) miss their value: nothing was seen, so
    # the best seen is -inf and the first valid value after the phase is taken.
    prob = Problem.stationary(1, 1, 6, poisson(3.0))
    obs = np.array([[np.nan, np.nan, 4.0, 6.0, 9.0, 2.0]])
    planner = make_planner("partition_secretary")
    action = planner.decide(prob, stage_state(prob, obs, np.zeros((1, 6), dtype=bool), 2))
    assert action.tolist() == [True]
    assert planner.last_info["threshold"].tolist() == [-math.inf]
    played = run_trial(prob, make_planner("partition_secretary"), obs)
    assert np.flatnonzero(played.deployments[0]).tolist() == [2]


# -- the hindsight search with a path penalty, against enumeration --------------------------------------


def _brute_carrier(gain, status, rows, d):
    """Best sum of gains minus the penalties rows[t][r left after t] over every allowed d-set."""
    import itertools

    n = len(gain)
    best = -math.inf
    for s in itertools.combinations(range(n), d):
        if any(status[t] == 2 for t in s) or any(status[t] == 1 and t not in s for t in range(n)):
            continue
        r, v = d, 0.0
        for t in range(n):
            if t in s:
                r -= 1
                v += gain[t]
            v -= rows[t][r]
        best = max(best, v)
    return best


@pytest.mark.parametrize("seed", range(6))
def test_carrier_dp_is_the_best_penalised_set(seed):
    from marsupial_deploy_ros.planning.planners.baselines import _carrier_dp

    rng = np.random.default_rng(seed)
    n, d = 5, int(rng.integers(1, 4))
    gain = rng.integers(0, 9, n).astype(float).tolist()
    status = rng.choice([0, 0, 0, 1, 2], n).tolist()
    gain = [0.0 if st == 1 else g for g, st in zip(gain, status, strict=True)]
    rows = rng.integers(0, 4, (n, d + 1)).astype(float).tolist()
    value, stages = _carrier_dp(gain, status, rows, d)
    want = _brute_carrier(gain, status, rows, d)
    assert value == want
    if math.isfinite(want):
        assert len(stages) == d and all(status[t] != 2 for t in stages)
        assert {t for t in range(n) if status[t] == 1} <= set(stages)
        r, v = d, 0.0
        for t in range(n):
            r -= t in stages
            v += gain[t] if t in stages else 0.0
            v -= rows[t][r]
        assert v == value


def penalised_instance(seed, per_counted=4.0):
    """2 carriers x 4 stages (2 and 1 passengers), random overlaps, values and a penalty that counts,
    after each stage, the deployed conflict points of the other carrier up to that stage (`per_counted`
    each: a charge, or with a negative one a gain)."""
    from marsupial_deploy_ros.planning.planners.baselines import PathPenalty

    rng = np.random.default_rng(seed)
    C, N = 2, 4
    overlaps = [[[0, int(a)], [1, int(b)]] for a, b in rng.integers(0, N, (3, 2))]
    prob = Problem.stationary(C, [2, 1], N, poisson(3.0), Conflicts.from_overlaps(overlaps, C, N))
    adj = np.asarray(prob.conflicts.adjacency, dtype=bool)
    conflict = adj.any(axis=1)
    counted = tuple(
        tuple(tuple(int(q) for q in np.flatnonzero(conflict) if q // N != c and q % N <= t) for t in range(N))
        for c in range(C)
    )
    k_max = max(len(p) for row in counted for p in row)
    phi = rng.integers(0, 3, (C, N, 3, k_max + 1)) + per_counted * np.arange(k_max + 1)
    obs = rng.integers(0, 10, (C, N)).astype(float)
    return prob, obs, PathPenalty(phi, counted), adj


@pytest.mark.parametrize("per_counted", [4.0, -4.0])
@pytest.mark.parametrize("seed", range(5))
def test_hindsight_search_with_a_penalty_is_the_enumerated_optimum(seed, per_counted):
    # a penalty growing with the counted deployments, and one falling with them: the bound of a node takes
    # each term at its smallest over the k still possible there (deployed ones up to deployed + undecided)
    import itertools

    from marsupial_deploy_ros.planning.planners.baselines import hindsight_solve

    prob, obs, penalty, adj = penalised_instance(seed, per_counted)
    C, N = obs.shape
    best = -math.inf
    for sets in itertools.product(*(itertools.combinations(range(N), int(p)) for p in prob.passengers)):
        dep = np.zeros((C, N), dtype=bool)
        for c, s in enumerate(sets):
            dep[c, list(s)] = True
        charge = 0.0
        for c in range(C):
            r = int(prob.passengers[c])
            for t in range(N):
                r -= int(dep[c, t])
                charge += penalty.phi[c, t, r, int(sum(dep.reshape(-1)[q] for q in penalty.counted[c][t]))]
        best = max(best, mission_reward(obs, dep, adj) - charge)
    res = hindsight_solve(prob, obs, penalty)
    assert res.exact and res.objective == pytest.approx(best) and res.value == pytest.approx(best)
    assert res.deployments.sum(axis=1).tolist() == [2, 1]


def test_the_oracle_takes_every_valid_stage_when_it_must_and_keeps_what_a_trial_cannot_take_aboard():
    prob = Problem.stationary(2, [2, 1], 2, poisson(3.0), Conflicts.from_overlaps([[[0, 0], [1, 0]]], 2, 2))
    res = run_trial(prob, make_planner("oracle"), np.array([[4.0, 2.0], [6.0, 2.0]]))  # 4 + 2 + 2 > 2 + 2 + 3
    assert res.deployments.tolist() == [[True, True], [False, True]]
    too_many = Problem.stationary(1, 2, 3, poisson(3.0), valid=np.array([[True, False, True]]))
    from marsupial_deploy_ros.planning.planners.baselines import PathPenalty, hindsight_solve, oracle_solve

    short = np.array([[4.0, 5.0, np.nan]])  # one point the trial can deploy at, for two passengers
    res = run_trial(too_many, make_planner("oracle"), short)
    assert res.deployments.tolist() == [[True, False, False]] and res.aboard.tolist() == [1]
    assert res.reward == 4.0 == oracle_solve(too_many, short).reward
    # the bound's inner problem still counts every passenger
    with pytest.raises(PlanningError, match=r"^passengers\.0: 2 passengers but only 1 valid stages$"):
        hindsight_solve(too_many, short)
    with pytest.raises(
        PlanningError, match=r"^penalty: the hindsight oracle's passengers aboard take no penalty$"
    ):
        hindsight_solve(too_many, short, PathPenalty(np.zeros((1, 3, 3, 1))), aboard=True)


def test_the_search_reads_the_clock_every_1024_nodes():
    # A budget spent before the search starts still lets it visit its first 1,024 nodes.
    from marsupial_deploy_ros.planning.planners.baselines import oracle_solve

    prob, obs = big_oracle_instance()
    res = oracle_solve(prob, obs, time_budget=1e-9)
    assert not res.exact and res.nodes >= 1024


def test_small_pieces_of_the_hindsight_search_and_the_partitions():
    from marsupial_deploy_ros.planning.planners.baselines import (
        PathPenalty,
        _PartitionOnline,
        hindsight_solve,
        partitions,
        set_reward,
    )

    adj = ~np.eye(2, dtype=bool)
    assert set_reward(np.array([[3.0, 5.0]]), np.zeros((1, 2), dtype=bool), adj) == 0.0
    both = set_reward(np.array([[3.0, 5.0]]), np.ones((1, 2), dtype=bool), adj)
    assert both == pytest.approx(3.0 / 2 + 5.0 / 2)
    assert partitions([1, 2, 3], 0) == [] and partitions([1, 2, 3], -1) == []
    assert partitions([1, 2, 3, 5, 8], 2) == [[1, 2, 3], [5, 8]]
    # a penalty may count only points that share an overlap (or can never deploy)
    conf = Conflicts.from_overlaps([[[0, 0], [1, 0]]], 2, 2)
    prob = Problem.stationary(2, 1, 2, pmf([0, 1], [0.5, 0.5]), conf)
    obs = np.array([[1.0, 2.0], [3.0, 4.0]])
    phi = np.zeros((2, 2, 2, 2))
    with pytest.raises(PlanningError, match=r"^penalty: counted points must share an overlap$"):
        hindsight_solve(prob, obs, PathPenalty(phi, (((1,), ()), ((), ()))))
    res = hindsight_solve(prob, obs, PathPenalty(phi, (((2,), ()), ((), ()))))
    assert res.exact and res.deployments.tolist() == [[False, True], [False, True]]
    with pytest.raises(NotImplementedError):
        _PartitionOnline().decide(prob, prob.initial_state(observed=[1.0, 1.0]))


def test_random_planner_default_seed_is_zero():
    from marsupial_deploy_ros.planning.planners.baselines import RandomPlanner

    assert RandomPlanner().seed == 0 == make_planner("random").seed


def test_the_search_reads_the_clock_at_multiples_of_1024_nodes(monkeypatch):
    """The node count at every clock read (taken from the search's frame) is a multiple of 1,024."""
    import sys
    from types import SimpleNamespace

    from marsupial_deploy_ros.planning.planners import baselines

    seen = []

    def clock():
        seen.append(sys._getframe(1).f_locals["state"]["nodes"])
        return 0.0

    monkeypatch.setattr(baselines, "time", SimpleNamespace(perf_counter=clock))
    prob, obs = big_oracle_instance()
    res = baselines.oracle_solve(prob, obs)
    assert res.exact and res.nodes > 1024
    assert seen == list(range(0, res.nodes + 1, 1024))


def test_a_cut_search_bounds_by_its_feasible_unexplored_nodes_only():
    """c0 must deploy at both its stages; (0, 0) overlaps (1, 0); values c0 (5, 1), c1 (4, 3). With a
    one-node budget the cut leaves two nodes: deploying at (0, 0) (bound 5 + 1 + 4 = 10) and skipping
    it, where c0 cannot carry out its passengers: no bound. The reported bound is 10, above the optimum
    9 (c1 at stage 1: 5 + 1 + 3)."""
    from marsupial_deploy_ros.planning.planners.baselines import hindsight_solve

    prob = Problem.stationary(2, [2, 1], 2, poisson(3.0), Conflicts.from_overlaps([[[0, 0], [1, 0]]], 2, 2))
    obs = np.array([[5.0, 1.0], [4.0, 3.0]])
    assert hindsight_solve(prob, obs).value == pytest.approx(9.0)
    cut = hindsight_solve(prob, obs, node_budget=1)
    assert not cut.exact and cut.value == pytest.approx(10.0)


def test_set_reward_counts_a_deployment_without_a_value_as_zero():
    """A deployed point whose value is NaN (never observed) adds 0, and still counts for its neighbour's
    k: 6 / 2 + 0."""
    from marsupial_deploy_ros.planning.planners.baselines import set_reward

    adj = np.array([[False, True], [True, False]])
    assert set_reward(np.array([6.0, np.nan]), np.array([True, True]), adj) == pytest.approx(3.0)


def test_a_carrier_without_passengers_still_pays_its_counted_penalty():
    # Carrier 0 has no passenger; after each stage it pays 5 for each of carrier 1's deployed points
    # counted there (stage 0 counts (1, 0), stage 1 counts (1, 0) and (1, 1)). Carrier 1 at stage 0:
    # 4 - 5 - 5 = -6; at stage 1: 6 - 5 = 1.
    from marsupial_deploy_ros.planning.planners.baselines import PathPenalty, hindsight_solve

    conf = Conflicts.from_overlaps([[[0, 0], [1, 0]], [[0, 1], [1, 1]]], 2, 2)
    prob = Problem.stationary(2, [0, 1], 2, poisson(3.0), conf)
    phi = np.zeros((2, 2, 2, 3))
    phi[0, :, 0, :] = 5.0 * np.arange(3)
    res = hindsight_solve(
        prob, np.array([[1.0, 1.0], [4.0, 6.0]]), PathPenalty(phi, (((2,), (2, 3)), ((), ())))
    )
    assert res.exact and res.deployments.tolist() == [[False, False], [False, True]]
    assert res.reward == 6.0 and res.objective == 1.0 == res.value


def test_the_oracle_never_deploys_at_a_conflict_point_without_a_value():
    # (0, 0) is scheduled and shares an overlap with (1, 0), but has no value: carrier 0 must deploy
    # at (0, 1) (value 0), and carrier 1 then shares (1, 1): 0/2 + 10/2 = 5 > 0 + 1 (at (1, 0)).
    # Deploying at (0, 0) instead would leave carrier 1 its 10 alone.
    from marsupial_deploy_ros.planning.planners.baselines import oracle_solve

    conf = Conflicts.from_overlaps([[[0, 0], [1, 0]], [[0, 1], [1, 1]]], 2, 2)
    prob = Problem.stationary(2, 1, 2, poisson(3.0), conf)
    obs = np.array([[np.nan, 0.0], [1.0, 10.0]])
    res = oracle_solve(prob, obs)
    assert res.exact and res.deployments.tolist() == [[False, True], [False, True]] and res.reward == 5.0
    assert run_trial(prob, make_planner("oracle"), obs).reward == 5.0


def test_random_gives_probability_zero_to_a_carrier_without_stages_left():
    import warnings

    prob = Problem.stationary(2, 1, 2, poisson(3.0), valid=np.array([[True, False], [True, True]]))
    dep = np.array([[True, False], [False, False]])
    state = stage_state(prob, np.array([[2.0, np.nan], [1.0, 3.0]]), dep, 1)  # carrier 0: done, none left
    planner = make_planner("random")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        action = planner.decide(prob, state)
    assert action.tolist() == [False, True]
    assert planner.last_info["expected_reward"].tolist() == [0.0, 1.0]


def test_an_infeasible_carrier_program_has_no_deployment_set():
    # two points that must deploy and one passenger: no set, as the penalty-free bound says
    from marsupial_deploy_ros.planning.planners.baselines import _carrier_dp

    value, stages = _carrier_dp([1.0, 2.0], [1, 1], [[0.0, 0.0], [0.0, 0.0]], 1)
    assert value == -math.inf and stages == []


@pytest.mark.parametrize("name", ["partition_cayley_moser", "partition_secretary"])
def test_a_partition_end_deploys_while_an_earlier_carrier_may_not(name):
    # Carrier 0 is off the schedule at stage 1; carrier 1 (2 passengers: partitions [0, 1], [2, 3])
    # is at the end of its first partition without a deployment there: it deploys.
    valid = np.array([[True, False, True, True], [True, True, True, True]])
    prob = Problem.stationary(2, [1, 2], 4, poisson(3.0), valid=valid)
    obs = np.array([[0.0, np.nan, 1.0, 1.0], [0.0, 1.0, 1.0, 1.0]])
    planner = make_planner(name)
    action = planner.decide(prob, stage_state(prob, obs, np.zeros((2, 4), dtype=bool), 1))
    assert action.tolist() == [False, True]
    assert planner.last_info["threshold"].tolist() == [math.inf, -math.inf]


@pytest.mark.parametrize("name", ["partition_cayley_moser", "partition_secretary"])
def test_a_fresh_partition_planner_has_its_own_empty_info(name):
    first, second = make_planner(name), make_planner(name)
    assert first.last_info == {} and second.last_info == {} and first.last_info is not second.last_info


def test_a_penalty_charged_only_with_every_passenger_aboard_counts():
    # One passenger over two stages; waiting past stage 0 with the passenger aboard costs 10. Stage 0:
    # 1 - 0 = 1; stage 1: 5 - 10 = -5 (the penalty-free choice).
    from marsupial_deploy_ros.planning.planners.baselines import PathPenalty, hindsight_solve

    prob = Problem.stationary(1, 1, 2, poisson(3.0))
    phi = np.zeros((1, 2, 2, 1))
    phi[0, 0, 1, 0] = 10.0
    res = hindsight_solve(prob, np.array([[1.0, 5.0]]), PathPenalty(phi))
    assert res.exact and res.deployments.tolist() == [[True, False]]
    assert res.reward == 1.0 and res.objective == 1.0 == res.value


def test_the_oracle_takes_its_budgets_by_keyword_only():
    from marsupial_deploy_ros.planning.planners.baselines import oracle_solve

    prob = Problem.stationary(1, 1, 2, poisson(3.0))
    obs = np.array([[1.0, 5.0]])
    assert oracle_solve(problem=prob, observations=obs).deployments.tolist() == [[False, True]]
    with pytest.raises(TypeError):
        oracle_solve(prob, obs, 10)


def test_a_penalty_row_a_carrier_never_reaches_changes_nothing():
    # phi has rows for up to 2 passengers left (carrier 1's); carrier 0 has 1, so its row r = 2 is never
    # charged: the result is the penalty-free search's, ties included (carrier 0's two equal values).
    from marsupial_deploy_ros.planning.planners.baselines import PathPenalty, hindsight_solve

    prob = Problem.stationary(2, [1, 2], 2, poisson(3.0))
    obs = np.array([[5.0, 5.0], [1.0, 2.0]])
    phi = np.zeros((2, 2, 3, 1))
    phi[0, :, 2, 0] = 7.0
    res, free = hindsight_solve(prob, obs, PathPenalty(phi)), hindsight_solve(prob, obs)
    assert res.deployments.tolist() == free.deployments.tolist() == [[True, False], [True, True]]
    assert res.objective == free.objective == 8.0


# -- the oracle of a trial that misses values -----------------------------------------------------------
class Scripted:
    """An online planner that asks for the deployments of a fixed set (C, N); run_trial enforces them."""

    name = "scripted"

    def __init__(self, deployments):
        self.deployments = np.asarray(deployments, dtype=bool)

    def decide(self, problem, state):
        return self.deployments[:, state.stage]


def stepped_sets(prob, obs, last):
    """Every deployment set a planner stepping the trial can end with, by brute force: each
    combination of per-carrier subsets of the deployable points with at most its passengers that
    run_trial plays back unchanged (forced deployments and the horizon's end applied by it)."""
    import itertools

    C, N = obs.shape
    seen = np.asarray(prob.valid) & ~np.isnan(obs) & (np.arange(N)[None, :] <= np.asarray(last)[:, None])
    per = []
    for c in range(C):
        pts = np.flatnonzero(seen[c]).tolist()
        per.append([s for k in range(int(prob.passengers[c]) + 1) for s in itertools.combinations(pts, k)])
    for choice in itertools.product(*per):
        dep = np.zeros((C, N), dtype=bool)
        for c, stages in enumerate(choice):
            dep[c, list(stages)] = True
        if run_trial(prob, Scripted(dep), obs, last).deployments.tolist() == dep.tolist():
            yield dep


def missing_value_trials():
    """Small instances with conflicts, and trials that miss values: horizons that end early (``last``)
    and recorded gaps (NaN at a valid stage of the schedule)."""
    rng = np.random.default_rng(11)
    for _ in range(14):
        C, N = 2, int(rng.integers(3, 5))
        passengers = [int(rng.integers(1, 3)) for _ in range(C)]
        overlaps = []
        for _ in range(int(rng.integers(1, 4))):
            overlaps.append([[0, int(rng.integers(N))], [1, int(rng.integers(N))]])
        prob = Problem.stationary(
            C, passengers, N, pmf([1, 4, 9], [0.4, 0.4, 0.2]), Conflicts.from_overlaps(overlaps, C, N)
        )
        obs = rng.choice([1.0, 4.0, 9.0], size=(C, N))
        obs[rng.random((C, N)) < 0.2] = np.nan
        last = rng.integers(0, N, size=C)
        yield prob, obs, last


def test_the_oracle_of_a_trial_missing_values_is_the_best_set_a_stepped_planner_can_end_with():
    from marsupial_deploy_ros.planning.planners.baselines import oracle_solve

    short = 0
    for prob, obs, last in missing_value_trials():
        sets = list(stepped_sets(prob, obs, last))
        best = max(mission_reward(np.nan_to_num(obs), dep, prob.conflicts.adjacency) for dep in sets)
        res = run_trial(prob, make_planner("oracle"), obs, last)
        assert res.label == "oracle" and res.reward == pytest.approx(best, abs=1e-12)
        assert any(res.deployments.tolist() == dep.tolist() for dep in sets)  # one of those sets
        assert res.aboard.tolist() == (prob.passengers - res.deployments.sum(axis=1)).tolist()
        short += int(res.aboard.sum() > 0)
        reached = np.where(np.arange(prob.stages)[None, :] <= last[:, None], obs, np.nan)
        assert oracle_solve(prob, reached).reward == pytest.approx(best, abs=1e-12)
    assert short >= 5  # many of these trials end with passengers aboard


def test_the_oracle_of_a_trial_missing_values_is_never_below_an_online_planner():
    # Every online planner's deployments are a set the stepped trial can end with, so the oracle,
    # the best of those, is an upper reference on every trial (with conflicts a planner that keeps a
    # passenger aboard can beat one that must deploy it).
    for prob, obs, last in missing_value_trials():
        oracle = run_trial(prob, make_planner("oracle"), obs, last).reward
        for name in ("ssap", "random", "ssap_conflict", "rollout_ssap"):
            online = run_trial(prob, make_planner(name, seed=3), obs, last).reward
            assert online <= oracle + 1e-12, name


def test_the_stepped_carriers_dynamic_program_against_every_playable_set():
    # _stepped_dp: the best sum of gains over the sets a stepped carrier can end with (forced while its
    # passengers left exceed the schedule's valid stages after the point), the search's must-deploy
    # and may-not marks honoured, deploying on a tie; checked against every subset of its points.
    import itertools

    from marsupial_deploy_ros.planning.planners.baselines import _stepped_dp

    def playable(stages, status, can, later, d):
        r = d
        for t in range(len(can)):
            if not can[t]:
                continue
            go = t in stages
            if (go and (status[t] == 2 or r == 0)) or (not go and (status[t] == 1 or r > later[t])):
                return False
            r -= int(go)
        return True

    rng = np.random.default_rng(4)
    for _ in range(300):
        n = int(rng.integers(1, 6))
        scheduled = rng.random(n) < 0.85
        can = (scheduled & (rng.random(n) < 0.75)).tolist()
        later = [int(scheduled[t + 1 :].sum()) for t in range(n)]
        d = int(rng.integers(0, int(scheduled.sum()) + 1))
        status = [int(rng.choice([0, 0, 0, 1, 2])) if can[t] else 2 for t in range(n)]
        gain = [float(rng.choice([0.0, 1.0, 2.5])) if can[t] else 0.0 for t in range(n)]
        value, stages = _stepped_dp(gain, status, can, later, d)
        sets = [
            s
            for k in range(d + 1)
            for s in itertools.combinations([t for t in range(n) if can[t]], k)
            if playable(s, status, can, later, d)
        ]
        if not sets:
            assert value == -math.inf
            continue
        assert value == max(sum(gain[t] for t in s) for s in sets)
        assert tuple(stages) in sets and sum(gain[t] for t in stages) == value
    # on a tie it deploys: one passenger, two points of gain 0 it may pass
    assert _stepped_dp([0.0, 0.0], [0, 0], [True, True], [2, 1], 1) == (0.0, [0])
    # forced at the last point of the schedule, a point it may not take before it: infeasible
    assert _stepped_dp([3.0, 1.0], [0, 2], [True, True], [1, 0], 1) == (3.0, [0])
    assert _stepped_dp([3.0, 1.0], [2, 2], [True, True], [1, 0], 1)[0] == -math.inf
    # a point the trial cannot deploy at is passed whatever is left; passengers stay aboard at the end
    assert _stepped_dp([0.0, 5.0, 0.0], [2, 0, 2], [False, True, False], [2, 1, 0], 2) == (5.0, [1])


def test_a_path_penalty_is_immutable():
    # The bound hands one PathPenalty per trial to the search, which reads phi and counted throughout.
    import dataclasses

    from marsupial_deploy_ros.planning.planners.baselines import PathPenalty

    penalty = PathPenalty(np.zeros((1, 2, 2, 1)))
    with pytest.raises(dataclasses.FrozenInstanceError):
        penalty.counted = ((), ())
def test_the_oracle_planner_checks_its_budgets_itself():
    """node_budget in 0..MAX_NODE_BUDGET (the bound's rule, one home) and time_budget in (0, 3600] s,
    checked by the class (make_planner builds it): the largest budget solves exactly, 0 nodes returns
    the incumbent labelled a bound."""
    from marsupial_deploy_ros.planning.planners.baselines import MAX_NODE_BUDGET, NODE_BUDGET, OraclePlanner

    assert (NODE_BUDGET, MAX_NODE_BUDGET) == (200_000, 20_000_000)
    prob, obs = big_oracle_instance()
    largest = OraclePlanner(node_budget=MAX_NODE_BUDGET, time_budget=3600.0)
    assert run_trial(prob, largest, obs).reward == run_trial(prob, make_planner("oracle"), obs).reward
    assert largest.last_info["exact"] is True and largest.label == "oracle"
    none = OraclePlanner(node_budget=0)
    run_trial(prob, none, obs)
    assert none.last_info["exact"] is False and none.label == "oracle(bound)"
    for options, message in (
        ({"node_budget": 20_000_001}, "node_budget: must be an integer in 0..20000000, got 20000001"),
        ({"node_budget": -1}, "node_budget: must be an integer in 0..20000000, got -1"),
        ({"node_budget": 2.5}, "node_budget: must be an integer in 0..20000000, got 2.5"),
        ({"time_budget": 0}, "time_budget: must be in (0, 3600.0] seconds, got 0"),
        ({"time_budget": 3600.5}, "time_budget: must be in (0, 3600.0] seconds, got 3600.5"),
    ):
        with pytest.raises(PlanningError) as err:
            OraclePlanner(**options)
        assert str(err.value) == message
    with pytest.raises(PlanningError) as made:
        make_planner("oracle", node_budget=MAX_NODE_BUDGET + 1)
    assert str(made.value) == "node_budget: must be an integer in 0..20000000, got 20000001"


def test_a_carrier_without_passengers_still_pays_its_penalty():
    # c0 has no passenger but its path's penalty is a gain of 5 a stage; c1 and c2 clash at stage 0. The
    # optimum spreads them (10 + 7) and adds c0's 10: 27. A bound that left c0's penalty out would prune
    # it and keep the conflict-blind start (10 / 2 + 10 / 2 + 10 = 20).
    from marsupial_deploy_ros.planning.planners.baselines import PathPenalty, hindsight_solve

    clash = Conflicts.from_overlaps([[[1, 0], [2, 0]]], 3, 2)
    prob = Problem.stationary(3, [0, 1, 1], 2, poisson(3.0), clash)
    phi = np.zeros((3, 2, 2, 1))
    phi[0, :, 0, 0] = -5.0
    res = hindsight_solve(prob, np.array([[1.0, 1.0], [10.0, 6.0], [10.0, 7.0]]), PathPenalty(phi))
    assert res.exact and res.deployments.astype(int).tolist() == [[0, 0], [1, 0], [0, 1]]
    assert (res.reward, res.objective, res.value) == (17.0, 27.0, 27.0)


@pytest.mark.parametrize("name", ["partition_secretary", "partition_cayley_moser"])
def test_the_last_stage_of_a_long_partition_is_forced(name):
    # one passenger over 300 stages: one partition; nothing beats the rule, so its last stage (index 299,
    # beyond the small integers Python caches) deploys, threshold -inf
    prob = Problem.stationary(1, 1, 300, poisson(3.0))
    obs = np.zeros((1, 300))
    state = stage_state(prob, obs, np.zeros((1, 300), dtype=bool), 299)
    planner = make_planner(name)
    assert planner.decide(prob, state).tolist() == [True]
    assert planner.last_info["threshold"].tolist() == [-math.inf]


def test_a_penalised_search_cut_by_its_budget_counts_a_chosen_conflict_point_once():
    # Two carriers with one passenger each; their stage-0 points (6 each) conflict, their stage-1
    # points (5.5) do not, and a constant penalty (0.25 per carrier and stage) makes both carriers'
    # completions dynamic programs. Cut after the root, the bound is the largest of the unexplored
    # nodes: deploying carrier 0 at stage 0 gives 6 + (0 - 0.5) + (6 - 0.5) = 11 (the chosen point's
    # value counted once, with the chosen points), skipping it 10.5; the optimum is 11.5 - 1 = 10.5.
    from marsupial_deploy_ros.planning.planners.baselines import PathPenalty, hindsight_solve

    prob = Problem.stationary(2, 1, 2, poisson(3.0), Conflicts.from_overlaps([[[0, 0], [1, 0]]], 2, 2))
    obs = np.array([[6.0, 5.5], [6.0, 5.5]])
    penalty = PathPenalty(np.full((2, 2, 2, 1), 0.25))
    cut = hindsight_solve(prob, obs, penalty, node_budget=1)
    assert not cut.exact
    assert cut.value == 11.0
    full = hindsight_solve(prob, obs, penalty)
    assert full.exact
    assert full.objective == full.value == 10.5
    assert full.reward == 11.5
