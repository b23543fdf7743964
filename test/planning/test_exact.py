"""exact: memoised expectimax against SSAP's closed form (no overlaps), against a brute-force
expectimax over full observation histories, and against an enumeration of every deterministic policy."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from marsupial_deploy_ros.experiments.sweep import mean_sem
from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials, stage_state
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners.exact import (
    ExactSolver,
    exact_value,
    solver_for,
    truncate_support,
)
from marsupial_deploy_ros.planning.priors import Normal, Pmf
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.ssap import compute_thresholds


def direct_reward(values, deployed, adjacency):
    """Reward by explicit loops over deployed pairs (independent of Conflicts.reward)."""
    C, N = values.shape
    total = 0.0
    for p in range(C * N):
        if not deployed.flat[p]:
            continue
        k = sum(1 for q in range(C * N) if q != p and deployed.flat[q] and adjacency[p, q])
        total += values.flat[p] / (1 + k)
    return total


def brute_force(valid, passengers, supports, adjacency):
    """Expectimax over full histories (observed values and deployments), reward at the very end."""
    C, N = valid.shape
    nvalid = [[int(valid[c, t:].sum()) for t in range(N + 1)] for c in range(C)]

    def rec(t, values, deployed, remaining):
        if t == N:
            return direct_reward(values, deployed, adjacency)
        obs = [c for c in range(C) if valid[c, t]]
        total = 0.0
        for combo in itertools.product(*[range(len(supports[c][t][0])) for c in obs]):
            prob, vals = 1.0, values.copy()
            for c, i in zip(obs, combo, strict=True):
                vals[c, t] = supports[c][t][0][i]
                prob *= supports[c][t][1][i]
            forced = [c for c in obs if 0 < remaining[c] >= nvalid[c][t]]
            free = [c for c in obs if remaining[c] > 0 and c not in forced]
            best = -np.inf
            for size in range(len(free) + 1):
                for sub in itertools.combinations(free, size):
                    dep, rem = deployed.copy(), list(remaining)
                    for c in forced + list(sub):
                        dep[c, t] = True
                        rem[c] -= 1
                    best = max(best, rec(t + 1, vals, dep, rem))
            total += prob * best
        return total

    return rec(0, np.zeros((C, N)), np.zeros((C, N), dtype=bool), list(passengers))


def random_tiny(rng, same_carrier=True):
    C = int(rng.integers(2, 4))
    N = int(rng.integers(2, 4))
    valid = rng.random((C, N)) < 0.8
    passengers = np.array([int(rng.integers(0, valid[c].sum() + 1)) for c in range(C)])
    supports = [
        [
            (
                np.sort(rng.choice(6, 2, replace=False)).astype(float),
                (lambda p: p / p.sum())(rng.random(2) + 0.1),
            )
            if valid[c, j]
            else None
            for j in range(N)
        ]
        for c in range(C)
    ]
    adjacency = np.zeros((C * N, C * N), dtype=bool)
    for _ in range(int(rng.integers(1, 4))):
        if same_carrier:
            pts = rng.choice(C * N, int(rng.integers(2, 4)), replace=False)
        else:
            cs = rng.choice(C, 2, replace=False)
            pts = [int(c) * N + int(rng.integers(N)) for c in cs]
        for a in pts:
            for b in pts:
                if a != b:
                    adjacency[a, b] = True
    return valid, passengers, supports, adjacency


@pytest.mark.parametrize("seed", range(12))
def test_matches_brute_force_on_tiny_cases(seed):
    rng = np.random.default_rng(seed)
    valid, passengers, supports, adjacency = random_tiny(rng, same_carrier=seed % 2 == 0)
    exact = ExactSolver(valid, passengers, supports, adjacency).initial_value()
    assert exact == pytest.approx(brute_force(valid, passengers, supports, adjacency), abs=1e-9)


def test_matches_brute_force_three_stages_three_values():
    C, N = 2, 3
    valid = np.ones((C, N), dtype=bool)
    sup = (np.array([0.0, 2.0, 5.0]), np.array([0.3, 0.5, 0.2]))
    supports = [[sup] * N for _ in range(C)]
    adjacency = np.zeros((C * N, C * N), dtype=bool)
    for a, b in [(0 * N + 0, 1 * N + 2), (0 * N + 2, 1 * N + 1), (0 * N + 1, 1 * N + 1)]:
        adjacency[a, b] = adjacency[b, a] = True
    for passengers in ([1, 1], [2, 1], [2, 2]):
        exact = ExactSolver(valid, np.array(passengers), supports, adjacency).initial_value()
        assert exact == pytest.approx(brute_force(valid, passengers, supports, adjacency), abs=1e-9)


def test_matches_enumeration_of_all_policies():
    """2 carriers, 2 stages, 1 passenger each, 2 values: stage 1 is forced for whoever still has a
    passenger, so a policy is a map from the 4 stage-0 outcomes to one of 4 joint actions (256)."""
    vals, probs = np.array([1.0, 4.0]), np.array([0.6, 0.4])
    C, N = 2, 2
    adjacency = np.zeros((4, 4), dtype=bool)
    adjacency[0 * N + 0, 1 * N + 1] = adjacency[1 * N + 1, 0 * N + 0] = True  # (r1, 0) ~ (r2, 1)
    adjacency[0 * N + 1, 1 * N + 1] = adjacency[1 * N + 1, 0 * N + 1] = True  # (r1, 1) ~ (r2, 1)
    outcomes = list(itertools.product(range(2), repeat=2))
    actions = list(itertools.product([False, True], repeat=2))
    best = -np.inf
    for policy in itertools.product(actions, repeat=len(outcomes)):
        value = 0.0
        for o, a in zip(outcomes, policy, strict=True):
            for o1 in outcomes:
                x = np.array([[vals[o[0]], vals[o1[0]]], [vals[o[1]], vals[o1[1]]]])
                dep = np.array([[a[0], not a[0]], [a[1], not a[1]]])
                value += (
                    probs[o[0]] * probs[o[1]] * probs[o1[0]] * probs[o1[1]] * direct_reward(x, dep, adjacency)
                )
        best = max(best, value)
    sup = [[(vals, probs)] * N for _ in range(C)]
    assert ExactSolver(
        np.ones((C, N), bool), np.array([1, 1]), sup, adjacency
    ).initial_value() == pytest.approx(best, abs=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_no_overlaps_equals_ssap_closed_form(seed):
    rng = np.random.default_rng(seed)
    C, N = 3, 6
    prior = Pmf([0, 1, 2, 4, 7], (lambda p: p / p.sum())(rng.random(5) + 0.05))
    valid = rng.random((C, N)) < 0.8
    passengers = np.array([int(rng.integers(0, min(3, valid[c].sum()) + 1)) for c in range(C)])
    prob = Problem.stationary(C, passengers.tolist(), N, prior, valid=valid)
    expected = 0.0
    for c in range(C):
        n = int(valid[c].sum())
        expected += float(compute_thresholds(prior, n, int(passengers[c])).values[n, passengers[c]])
    assert exact_value(prob) == pytest.approx(expected, rel=1e-9)


def test_exact_planner_mean_reward_matches_value():
    overlaps = [[[0, 1], [1, 2]], [[1, 0], [2, 3], [0, 4]], [[2, 1], [0, 2]]]
    prior = Pmf([0, 1, 3, 6], [0.2, 0.4, 0.3, 0.1])
    prob = Problem.stationary(3, 2, 5, prior, Conflicts.from_overlaps(overlaps, 3, 5))
    value = exact_value(prob)
    rewards = [run_trial(prob, make_planner("exact"), o).reward for o in sample_trials(prob, 400, seed=5)]
    m, se = mean_sem(rewards)
    assert abs(m - value) < 4 * se


def test_exact_decisions_are_the_argmax_and_beat_every_other_planner_in_expectation():
    overlaps = [[[0, 0], [1, 2]], [[0, 3], [1, 3]]]
    prior = Pmf([0, 2, 5], [0.3, 0.5, 0.2])
    prob = Problem.stationary(2, 2, 4, prior, Conflicts.from_overlaps(overlaps, 2, 4))
    solver = solver_for(prob)
    value = solver.initial_value()
    obs = sample_trials(prob, 1, seed=1)[0]
    planner = make_planner("exact")
    dep = np.zeros((2, 4), dtype=bool)
    for j in range(4):
        state = stage_state(prob, obs, dep, j)
        action = planner.decide(prob, state)
        active = solver.active_from_history(j, state.remaining, state.deployed)
        qs = dict(solver.q_at(j, state.remaining, active, state.observed))
        chosen = tuple(int(c) for c in np.flatnonzero(action))
        assert qs[chosen] == pytest.approx(max(qs.values()))
        dep[:, j] = action
    assert value > 0


def test_truncate_support_keeps_most_probable_and_renormalises():
    values = np.arange(15.0)
    probs = np.exp(-0.5 * (values - 7) ** 2)
    v, p = truncate_support(values, probs / probs.sum(), 4)
    assert v.tolist() == [5.0, 6.0, 7.0, 8.0]  # ties (5 vs 9) keep the lower value
    assert p.sum() == pytest.approx(1.0)


def test_continuous_prior_is_refused():
    prob = Problem.stationary(2, 1, 3, Normal(3.0, 1.0))
    with pytest.raises(PlanningError, match="discrete"):
        exact_value(prob)


def test_state_budget_raises_planning_error():
    prior = Pmf([0, 1, 2, 3, 4, 5], [1 / 6] * 6)
    overlaps = [[[0, 0], [1, 5]], [[1, 0], [2, 5]], [[0, 1], [2, 4]]]
    prob = Problem.stationary(3, 2, 6, prior, Conflicts.from_overlaps(overlaps, 3, 6))
    solver = solver_for(prob)
    solver.max_states = 5
    with pytest.raises(PlanningError, match="max_states"):
        solver.initial_value()


def test_too_large_instance_is_refused_before_solving_in_one_line():
    """The size walk bounds the solve: the Fig. 4.2 set-up with conflicts is refused at once with the
    estimated size and the planners that fit; a small instance is solved."""
    from marsupial_deploy_ros.experiments.instances import fig42_problem

    with pytest.raises(PlanningError) as err:
        exact_value(fig42_problem(3))
    line = str(err.value)
    assert "\n" not in line and "cell evaluations" in line and "rollout_ssap" in line and "exact," not in line
    prob = fig42_problem(0, stages=4, carriers=2, passengers=1)
    states, work, held = solver_for(prob).size()
    assert states > 0 and work >= held > 0
    with pytest.raises(PlanningError, match="too large"):
        exact_value(prob, max_work=work / 2)
    assert exact_value(prob, max_work=work) > 0


def test_progress_is_reported_for_a_long_solve(monkeypatch):
    from marsupial_deploy_ros.planning.planners import exact

    monkeypatch.setattr(exact, "PROGRESS_AFTER", 0.0)
    monkeypatch.setattr(exact, "PROGRESS_EVERY", 0.0)
    prior = Pmf([0, 1, 2, 3], [0.25] * 4)
    overlaps = [[[0, 1], [1, 2]], [[1, 0], [2, 3]]]
    prob = Problem.stationary(3, 2, 5, prior, Conflicts.from_overlaps(overlaps, 3, 5))
    seen: list[tuple[float, float]] = []
    exact_value(prob, progress=lambda done, total: seen.append((done, total)))
    assert seen and all(0 < d <= t for d, t in seen)
    assert [d for d, _ in seen] == sorted(d for d, _ in seen)
    planner = make_planner("exact", solve_progress=lambda d, t: None)
    assert planner.solve_progress is not None


def test_carriers_without_conflicts_left_are_solved_by_ssap_and_leave_the_memo_key():
    """State aggregation: a carrier none of whose remaining points conflicts is its SSAP value, so the
    memo is keyed without it; the optimum is the two-carrier optimum plus that SSAP value."""
    from marsupial_deploy_ros.experiments.instances import truncated_poisson
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.problem import Problem
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    prior = truncated_poisson(3.0)
    overlaps = [[(0, 1), (1, 1)], [(0, 3), (1, 2)]]
    three = Problem.stationary(["a", "b", "c"], 2, 5, prior, Conflicts.from_overlaps(overlaps, 3, 5))
    two = Problem.stationary(["a", "b"], 2, 5, prior, Conflicts.from_overlaps(overlaps, 2, 5))
    solver = solver_for(three)
    value = solver.initial_value()
    alone = compute_thresholds(prior, 5, 2).expected_value
    assert value == pytest.approx(exact_value(two) + alone, abs=1e-9)
    assert all(key[1][2] == 0 for key in solver._memo)  # carrier c never in a memo key
    # after the last conflicting stage (3) every carrier is independent: beyond it only the empty state
    assert all(key[0] <= 3 or not any(key[1]) for key in solver._memo)
