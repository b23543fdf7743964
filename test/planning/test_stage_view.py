"""The stage view: one test per rule (stages left, allowed/forced, the SSAP test, joint actions,
threshold tables and their cache, the sampler), and the planners and the coordinator reading them."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import decide_stage, sample_trials, stage_state
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.priors import normal, pmf, poisson
from marsupial_deploy_ros.planning.problem import Problem, StageState
from marsupial_deploy_ros.planning.ssap import compute_thresholds
from marsupial_deploy_ros.planning.stage_view import (
    StageView,
    deploy_masks,
    enumerate_actions,
    ssap_deploy,
    stages_left,
)


def make(valid=None, passengers=2, carriers=("a", "b", "c"), stages=5):
    return Problem.stationary(list(carriers), passengers, stages, poisson(3.0), valid=valid)


def test_stages_left_counts_valid_stages_from_each_stage():
    valid = np.array([[1, 1, 0, 1], [0, 0, 1, 1]], dtype=bool)
    np.testing.assert_array_equal(stages_left(valid), [[3, 2, 1, 1, 0], [2, 2, 2, 1, 0]])
    for s in range(5):
        np.testing.assert_array_equal(stages_left(valid)[:, s], valid[:, s:].sum(axis=1))


def test_allowed_needs_a_valid_stage_and_a_passenger_forced_needs_r_at_least_n():
    valid_now = np.array([True, True, True, False, True])
    r = np.array([2, 1, 0, 3, 3])
    n = np.array([2, 3, 1, 3, 2])
    allowed, forced = deploy_masks(valid_now, r, n)
    np.testing.assert_array_equal(allowed, [True, True, False, False, True])
    np.testing.assert_array_equal(forced, [True, False, False, False, True])
    # broadcast over rollouts (C, B), as the planners use it
    a2, f2 = deploy_masks(valid_now[:, None], np.stack([r, r - 1], axis=1), n[:, None])
    np.testing.assert_array_equal(a2[:, 0], allowed)
    np.testing.assert_array_equal(f2[:, 1], [False, False, False, False, True])


def test_ssap_test_deploys_iff_allowed_and_forced_or_above_threshold():
    x = np.array([5.0, 5.0, 5.0, 5.0, np.nan, np.nan])
    th = np.array([4.0, 5.0, 9.0, -np.inf, 1.0, 1.0])
    allowed = np.array([True, True, True, False, True, True])
    forced = np.array([False, False, True, False, False, True])
    np.testing.assert_array_equal(
        ssap_deploy(x, th, allowed, forced), [True, False, True, False, False, True]
    )


def test_enumerate_actions_binary_order_over_the_free_carriers():
    base = np.array([True, False, False, True])
    acts = enumerate_actions(base, np.array([1, 2]))
    assert acts.tolist() == [
        [True, False, False, True],
        [True, True, False, True],
        [True, False, True, True],
        [True, True, True, True],
    ]
    assert enumerate_actions(base, np.array([], dtype=int)).tolist() == [base.tolist()]
    with pytest.raises(PlanningError, match="joint actions"):
        enumerate_actions(np.zeros(21, bool), np.arange(21), limit=1 << 20)


def test_enumerate_actions_by_size_is_the_combinations_order_of_the_same_rows():
    # by_size (the exact solvers' tie-break rule): the bit-order rows reordered as
    # itertools.combinations over the free carriers, smaller sets first, base carriers kept
    rng = np.random.default_rng(5)
    for _ in range(60):
        c_count = int(rng.integers(1, 8))
        free = np.sort(rng.choice(c_count, int(rng.integers(0, c_count + 1)), replace=False))
        base = rng.random(c_count) < 0.5
        base[free] = rng.random(free.size) < 0.5  # whatever base says of a free carrier is overridden
        fixed = [c for c in np.flatnonzero(base).tolist() if c not in free]
        want = [
            tuple(sorted(fixed + list(sub)))
            for size in range(free.size + 1)
            for sub in itertools.combinations(free.tolist(), size)
        ]
        rows = enumerate_actions(base, free, by_size=True)
        assert [tuple(np.flatnonzero(r).tolist()) for r in rows] == want
        bits = enumerate_actions(base, free)
        assert rows.dtype == bool and sorted(map(tuple, rows.tolist())) == sorted(map(tuple, bits.tolist()))
    assert enumerate_actions(np.array([True, False, False, False]), np.array([1, 2, 3]), by_size=True)[
        :, 1:
    ].tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, 0, 1], [0, 1, 1], [1, 1, 1]]
    with pytest.raises(
        PlanningError, match=r"^carriers: 3 carriers free to deploy give 8 joint actions \(limit 7\)$"
    ):
        enumerate_actions(np.zeros(3, bool), np.arange(3), limit=7, by_size=True)


def test_view_masks_and_enforce():
    p = make(passengers=2, stages=4)
    s = StageState(
        stage=2,
        observed=np.full((3, 4), 1.0),
        valid=np.array([[1, 1, 1, 1], [1, 1, 0, 1], [1, 1, 1, 1]], dtype=bool),
        deployed=np.zeros((3, 4), bool),
        remaining=np.array([2, 1, 0]),
    )
    v = StageView.of(p, s)
    # a: 2 left, 2 valid stages left -> forced. b: invalid now. c: nothing left.
    np.testing.assert_array_equal(v.n, [2, 1, 2])
    np.testing.assert_array_equal(v.forced, [True, False, False])
    np.testing.assert_array_equal(v.allowed, [True, False, False])
    np.testing.assert_array_equal(v.enforce(np.array([False, True, True])), [True, False, False])
    v = StageView.of(p, StageState(2, s.observed, np.ones((3, 4), bool), s.deployed, np.array([1, 2, 1])))
    np.testing.assert_array_equal(v.forced, [False, True, False])
    np.testing.assert_array_equal(v.allowed, [True, True, True])
    np.testing.assert_array_equal(v.enforce(np.array([False, False, True])), [False, True, True])


def test_view_joint_actions_lie_between_forced_and_allowed():
    p = make(passengers=1, carriers=("a", "b", "c", "d"), stages=3)
    s = StageState(
        stage=1,
        observed=np.ones((4, 3)),
        valid=np.array([[1, 1, 1], [1, 1, 1], [1, 0, 1], [1, 1, 0]], dtype=bool),
        deployed=np.zeros((4, 3), bool),
        remaining=np.array([1, 1, 1, 1]),
    )
    view = StageView.of(p, s)
    # a, b free; c invalid now; d forced (1 left, last valid stage).
    acts = view.joint_actions()
    assert acts.shape == (4, 4)
    np.testing.assert_array_equal(acts[0], [False, False, False, True])
    want = {(a, b, False, True) for a, b in itertools.product([False, True], repeat=2)}
    assert {tuple(map(bool, row)) for row in acts} == want
    for row in acts:
        np.testing.assert_array_equal(view.enforce(row), row)


def test_threshold_table_rows_are_the_carriers_ssap_tables():
    """Stationary carrier: its N-stage table; non-stationary: the table of its valid stages >= stage,
    in stage order, following the actual schedule. Row 0 and unreachable cells: +inf, value 0."""
    a, b = pmf([0, 10], [0.5, 0.5]), pmf([2, 6], [0.5, 0.5])
    base = Problem.stationary(2, [2, 1], 4, a)
    prob = Problem(base.carriers, base.passengers, 4, ((a,) * 4, (a, b, a, b)), base.conflicts)
    valid = np.ones((2, 4), dtype=bool)
    valid[1, 2] = False  # actually invalid: carrier 1's valid stages >= 1 are 1 and 3 (priors b, b)
    table, values = prob.tables.arrays(valid, 1)
    assert table.shape == (2, 5, 3) and not table.flags.writeable
    full = compute_thresholds(a, 4, 2)
    np.testing.assert_array_equal(table[0, 1:], full.table[1:])
    np.testing.assert_array_equal(values[0, 1:], full.values[1:])
    suffix = compute_thresholds([b, b], 2, 1)
    np.testing.assert_array_equal(table[1, 1:3, :2], suffix.table[1:])
    np.testing.assert_array_equal(values[1, 1:3, :2], suffix.values[1:])
    assert np.all(table[:, 0] == np.inf) and np.all(values[:, 0] == 0)
    assert np.all(table[1, 3:] == np.inf) and np.all(table[1, :, 2] == np.inf)
    # the same schedule seen from stage 0 adds carrier 1's stage 0 (prior a) in front
    seen0 = compute_thresholds([a, b, b], 3, 1)
    np.testing.assert_array_equal(prob.tables.arrays(valid, 0)[0][1, 1:4, :2], seen0.table[1:])


def test_one_threshold_cache_per_problem():
    """Problem.thresholds, the stage view and the planners share the problem's cache; a sequence of one
    prior object is computed once and sliced, bit for bit the shorter table."""
    p = Problem.stationary(
        ["a", "b"], 2, 6, poisson(3.0), valid=np.array([[1] * 6, [0, 1, 1, 0, 1, 1]], bool)
    )
    assert p.thresholds(1) is not None and p.tables is p.tables
    short = compute_thresholds(poisson(3.0), 4, 2)
    np.testing.assert_array_equal(p.thresholds(1).table, short.table)
    np.testing.assert_array_equal(p.thresholds(1).values, short.values)
    seen = p.tables.for_priors([p.priors[0][0]] * 6, 2)
    assert p.tables.for_priors([p.priors[0][0]] * 6, 2) is seen  # cached by prior identity
    state = p.initial_state(np.ones(2))
    assert StageView.of(p, state).thresholds is StageView.of(p, state.observe(np.full(2, 5.0))).thresholds


def test_view_threshold_and_value_now():
    p = make(passengers=2, stages=5)
    state = p.initial_state(np.array([1.0, 9.0, 3.0]))
    view = StageView.of(p, state)
    th = compute_thresholds(poisson(3.0), 5, 2)
    np.testing.assert_array_equal(view.threshold_now(), [th.table[5, 2]] * 3)
    np.testing.assert_array_equal(view.value_now(), [th.values[5, 2]] * 3)
    np.testing.assert_array_equal(view.ssap_action(state.values_now()), state.values_now() > th.table[5, 2])


def test_draw_is_the_inverse_cdf_and_sample_keeps_each_priors_own_sampler():
    prior = pmf([1, 2, 7], [0.2, 0.5, 0.3])
    u = np.random.default_rng(3).random((64, 70))
    got = prior.draw(np.random.default_rng(3), (64, 70))
    want = np.array([1.0, 2.0, 7.0])[np.searchsorted([0.2, 0.7, 1.0], u, side="right")]
    np.testing.assert_array_equal(got, want)
    assert float(prior.draw(np.random.default_rng(3))) == want.flat[0]  # scalar draw
    np.testing.assert_array_equal(prior.sample(np.random.default_rng(3), (64, 70)), want)
    lam = poisson(4.0)  # Poisson keeps exact numpy draws for sample, inverse CDF for draw
    np.testing.assert_array_equal(
        lam.sample(np.random.default_rng(0), 9), np.random.default_rng(0).poisson(4.0, 9)
    )
    g = normal(1.0, 2.0)
    np.testing.assert_array_equal(g.draw(np.random.default_rng(0), 5), g.sample(np.random.default_rng(0), 5))


@pytest.mark.parametrize(
    "algorithm",
    ["ssap", "random", "mcts_ssap", "mcts_random", "rollout_ssap", "lookahead_ssap", "ssap_conflict"],
)
def test_planners_act_within_the_view(algorithm):
    """Every planner's raw action, through decide_stage, is the view's enforce of it; SSAP is the view's
    ssap_action."""
    conf = Conflicts.from_overlaps([[(0, 1), (1, 1)], [(1, 3), (2, 2)]], 3, 5)
    valid = np.ones((3, 5), dtype=bool)
    valid[2, 3] = False
    prob = Problem.stationary(3, [2, 1, 2], 5, pmf([0, 3, 8], [0.3, 0.4, 0.3]), conf, valid)
    obs = sample_trials(prob, 1, seed=4)[0]
    planner = make_planner(algorithm, seed=1, iterations=32)
    dep = np.zeros((3, 5), dtype=bool)
    for j in range(5):
        state = stage_state(prob, obs, dep, j)
        view = StageView.of(prob, state)
        act = decide_stage(prob, planner, state)
        assert not np.any(act & ~view.allowed) and np.all(act[view.forced])
        if algorithm == "ssap":
            np.testing.assert_array_equal(act, view.ssap_action(state.values_now()))
            np.testing.assert_array_equal(planner.last_info["threshold"], view.threshold_now())
        dep[:, j] = act
    assert dep.sum(axis=1).tolist() == [2, 1, 2]
