"""SSAP thresholds pinned against a brute-force optimal-stopping program where the fast paths of the
recurrence are most fragile: per-stage priors whose thresholds fall below or above other stages'
supports, rows after the forced head, repeated and alternating priors, the table's edges and limits."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from pin_helpers import discounted_stopping, single_carrier_dp

from marsupial_deploy_ros.planning import ssap
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.priors import normal, pmf, poisson
from marsupial_deploy_ros.planning.ssap import compute_thresholds, policy_deploy


def assert_matches_dp(th, seq, passengers):
    """table[n, r] and values[n, r] against the DP of the stage sequence (stage k has N - k left)."""
    n_max = len(seq)
    supports = [tuple(map(list, p.support())) for p in seq]
    value, threshold = single_carrier_dp(supports, passengers)
    for n in range(1, n_max + 1):
        for r in range(passengers + 1):
            want = threshold(n_max - n, r)
            got = th.table[n, r]
            if math.isinf(want):
                assert got == want, (n, r)
            else:
                assert got == pytest.approx(want, rel=1e-10, abs=1e-9), (n, r)
            assert th.values[n, r] == pytest.approx(value(n_max - n, r), rel=1e-10, abs=1e-9), (n, r)


def shifted(base, offset, weights=(0.5, 0.3, 0.2)):
    return pmf([offset + v for v in base], list(weights))


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize(("stages", "passengers"), [(9, 3), (4, 4), (7, 1), (3, 5)])
def test_disjoint_stage_supports_match_the_dp(seed, stages, passengers):
    # Each stage's support sits at 0, 40 or 200: most thresholds lie outside most supports.
    rng = np.random.default_rng(seed)
    seq = [shifted([0, 3, 11], float(rng.choice([0, 40, 200]))) for _ in range(stages)]
    assert_matches_dp(compute_thresholds(seq, stages, passengers), seq, passengers)


def test_a_repeated_prior_object_after_the_head_takes_the_shared_fast_path():
    low, high = shifted([0, 1, 2], 0.0), shifted([0, 5, 9], 100.0)
    # rows n > R all use `low` (one object), the head's rows use `high` (below / above each other).
    seq = [low] * 6 + [high] * 2
    assert_matches_dp(compute_thresholds(seq, 8, 2), seq, 2)
    seq = [high] * 6 + [low] * 2
    assert_matches_dp(compute_thresholds(seq, 8, 2), seq, 2)
    # only the first stage differs: its row (all 8 stages left) is the last the fast-path check covers
    seq = [high] + [low] * 7
    assert_matches_dp(compute_thresholds(seq, 8, 2), seq, 2)


def test_equal_priors_that_are_different_objects_agree_with_one_shared_object():
    seq = [pmf([0, 4, 9], [0.2, 0.5, 0.3]) for _ in range(7)]
    one = compute_thresholds(seq[0], 7, 2)
    many = compute_thresholds(seq, 7, 2)
    np.testing.assert_allclose(many.table, one.table, rtol=1e-12)
    np.testing.assert_allclose(many.values, one.values, rtol=1e-12)
    assert_matches_dp(many, seq, 2)


def test_a_continuous_stage_switches_every_stage_to_exact_clips():
    # The normal stage's thresholds are far below the pmf supports (the interp knots would clamp).
    last = pmf([60, 63], [0.5, 0.5])
    seq = [shifted([0, 3, 11], 50.0), shifted([0, 3, 11], 80.0), normal(-30.0, 1.0), last]
    th = compute_thresholds(seq, 4, 1)
    # Last stage alone: E = 61.5; with 2 left the normal stage (always below 61.5) waits: threshold 61.5.
    assert th.table[1, 1] == -math.inf
    assert th.table[2, 1] == pytest.approx(0.5 * 60 + 0.5 * 63)
    assert th.table[3, 1] == pytest.approx(61.5)  # E[max(N(-30, 1), 61.5)]
    # With 4 left: E[max(X_80, 61.5)] = X_80 always, = 80 + 0.3 * 3 + 0.2 * 11.
    assert th.table[4, 1] == pytest.approx(80 + 0.9 + 2.2)
    # Stage 0 (at most 61) never beats 83.1: the optimal value is 83.1.
    assert th.values[4, 1] == pytest.approx(83.1) == th.expected_value
    assert th.values[2, 1] == pytest.approx(61.5)


def test_table_edges_and_clipping():
    th = compute_thresholds(poisson(4.0), 5, 2)
    assert th.stages == 5 and th.passengers == 2
    assert th.threshold(99, 99) == th.table[5, 2]
    assert th.threshold(-3, -3) == th.table[0, 0]
    np.testing.assert_array_equal(th.threshold([5, 1], [1, 1]), [th.table[5, 1], -math.inf])
    # values for r > n equal values[n, n]: every remaining stage deploys
    assert th.values[1, 2] == pytest.approx(th.values[1, 1]) == pytest.approx(4.0)
    assert th.expected_value == th.values[5, 2]
    assert not th.table.flags.writeable and not th.values.flags.writeable


def test_deploy_rule_scalars_arrays_and_the_policy_alias():
    th = compute_thresholds(pmf([0, 10], [0.5, 0.5]), 3, 1)
    t = th.table[3, 1]  # E[max(X, 5)] = 7.5
    assert t == pytest.approx(7.5)
    assert th.deploy(7.6, 3, 1) is True and th.deploy(7.5, 3, 1) is False
    assert th.deploy(0.0, 1, 1) is True  # forced: r >= n
    assert th.deploy(1e9, 3, 0) is False
    x = np.array([7.6, 7.5, np.nan, np.nan, 9.0])
    n = np.array([3, 3, 3, 1, 2])
    r = np.array([1, 1, 1, 1, 0])
    want = [True, False, False, True, False]
    assert th.deploy(x, n, r).tolist() == want
    assert policy_deploy(th, x, n, r).tolist() == want
    assert policy_deploy(th, 7.6, 3, 1) is True


def test_as_dict_lists_rows_one_to_n():
    th = compute_thresholds(pmf([0, 10], [0.5, 0.5]), 3, 2)
    d = th.as_dict()
    assert d["expected_value"] == pytest.approx(th.values[3, 2])
    assert list(d["thresholds"]) == ["1", "2", "3"]
    assert d["thresholds"]["1"] == [None, None]
    assert d["thresholds"]["2"] == [pytest.approx(5.0), None]
    assert d["thresholds"]["3"] == [pytest.approx(7.5), pytest.approx(10.0 - 7.5)]  # V(2, 2) - V(2, 1)


def test_size_limit_is_inclusive(monkeypatch):
    monkeypatch.setattr(ssap, "MAX_TABLE_CELLS", 12)
    compute_thresholds(poisson(2.0), 4, 1)  # (4 + 2) * (1 + 1) = 12 cells: allowed
    too_large = r"^stages: a 5 x 1 threshold table is too large \(limit 12 cells\)$"
    with pytest.raises(PlanningError, match=too_large):
        compute_thresholds(poisson(2.0), 5, 1)


@pytest.mark.parametrize("bad", [True, 2.0, -1, "3"])
def test_stage_and_passenger_counts_are_checked(bad):
    with pytest.raises(PlanningError, match=r"^stages: must be an integer >= 0"):
        compute_thresholds(poisson(2.0), bad, 1)
    with pytest.raises(PlanningError, match=r"^passengers: must be an integer >= 0"):
        compute_thresholds(poisson(2.0), 3, bad)


def test_numpy_integers_are_counts():
    th = compute_thresholds(poisson(2.0), np.int64(3), np.int32(1))
    assert th.table.shape == (4, 2)
    with pytest.raises(PlanningError, match=r"^prior: 2 per-stage priors given for 3 stages$"):
        compute_thresholds(np.array([poisson(2.0), poisson(3.0)], dtype=object), 3, 1)


@pytest.mark.parametrize("per_stage", [False, True])
def test_survival_discounts_each_stage_by_its_own_factor(per_stage):
    """A random horizon's survival factors (stage order, 1 allowed) give the discounted optimal-stopping
    thresholds and values, read at n = stages - k stages remaining."""
    stages, passengers = 5, 2
    survival = (1.0, 0.9, 0.5, 0.8, 1.0)
    base = [pmf([0.0, 2.0, 7.0], [0.5, 0.3, 0.2]), pmf([1.0, 3.0], [0.6, 0.4])]
    priors = [base[k % 2] for k in range(stages)] if per_stage else [base[0]] * stages
    supports = [tuple(map(list, p.support())) for p in priors]
    value, threshold = discounted_stopping(supports, passengers, survival)
    th = compute_thresholds(priors if per_stage else priors[0], stages, passengers, survival=survival)
    for k in range(stages):
        n = stages - k
        for r in range(1, passengers + 1):
            assert th.values[n, r] == pytest.approx(value(k, r))
            if r < n:
                assert th.table[n, r] == pytest.approx(threshold(k, r))
    with pytest.raises(PlanningError, match=r"^survival: factors must be in \[0, 1\]$"):
        compute_thresholds(priors[0], stages, passengers, survival=(1.0, 1.1, 1.0, 1.0, 1.0))
    with pytest.raises(PlanningError, match=r"^survival: 2 factors given for 5 stages$"):
        compute_thresholds(priors[0], stages, passengers, survival=(0.5, 0.5))


def test_survival_thresholds_below_the_support_are_exact():
    # A strong hazard scales the thresholds far below the smallest value (10): the fast path must
    # extend its knots down to 0, where S(t) = mean - t is still linear.
    stages, passengers = 5, 2
    survival = (0.1, 0.2, 0.1, 0.3, 1.0)
    prior = pmf([10.0, 20.0], [0.5, 0.5])
    value, threshold = discounted_stopping([([10.0, 20.0], [0.5, 0.5])] * stages, passengers, survival)
    th = compute_thresholds(prior, stages, passengers, survival=survival)
    for k in range(stages):
        n = stages - k
        for r in range(1, min(passengers, n - 1) + 1):
            assert th.table[n, r] < 10.0
            assert th.table[n, r] == pytest.approx(threshold(k, r)), (n, r)
            assert th.values[n, r] == pytest.approx(value(k, r)), (n, r)


def test_threshold_lookups_clip_into_the_table():
    th = compute_thresholds(poisson(3.0), 4, 2)
    assert th.threshold(-1, 1) == th.table[0, 1] and th.threshold(9, 1) == th.table[4, 1]
    assert th.threshold(3, -2) == th.table[3, 0] and th.threshold(3, 7) == th.table[3, 2]
    np.testing.assert_array_equal(th.threshold(np.array([-3, 2, 8]), 1), th.table[[0, 2, 4], 1])


@pytest.mark.parametrize("survival", [0.5, [0.5]])
def test_one_stage_with_survival_is_the_forced_mean(survival):
    # One stage: the carrier deploys there whatever it sees (forced) and, once reached, expects the
    # mean; the survival factor to a next stage that does not exist changes nothing.
    prior = pmf([1.0, 4.0, 9.0], [0.5, 0.3, 0.2])
    th = compute_thresholds(prior, 1, 1, survival=survival)
    assert th.table.shape == (2, 2) and th.table[1, 1] == -math.inf and th.table[1, 0] == math.inf
    assert th.values[1, 1] == pytest.approx(prior.mean()) and th.expected_value == pytest.approx(prior.mean())
    two = compute_thresholds(prior, 2, 1, survival=0.5)  # two stages: the first stage's value is scaled
    assert two.table[2, 1] == pytest.approx(0.5 * prior.mean())


def test_the_table_size_limit_is_fifty_million_cells_inclusive():
    # (stages + 2) * (passengers + 1) cells: 50,000,000 pass the size check (the sequence check after it
    # then names the priors), 50,000,001 = 3 x 16,666,667 are refused first, naming the limit.
    with pytest.raises(PlanningError, match=r"^prior: 1 per-stage priors given for 4999998 stages$"):
        compute_thresholds([poisson(1.0)], 4_999_998, 9)  # 5,000,000 x 10
    too_large = r"^stages: a 16666665 x 2 threshold table is too large \(limit 50000000 cells\)$"
    with pytest.raises(PlanningError, match=too_large):
        compute_thresholds([poisson(1.0)], 16_666_665, 2)


def test_a_huge_integer_is_quoted_briefly():
    big = "100000000000000000...0000000000000000000"  # 10**80 through planning.errors.brief
    neg = "-10000000000000000...0000000000000000000"  # -10**80
    too_large = rf"^stages: a {re.escape(big)} x 2 threshold table is too large \(limit 50000000 cells\)$"
    with pytest.raises(PlanningError, match=too_large):
        compute_thresholds(poisson(1.0), 10**80, 2)
    with pytest.raises(PlanningError, match=rf"^stages: a 3 x {re.escape(big)} threshold table is too large"):
        compute_thresholds(poisson(1.0), 3, 10**80)
    with pytest.raises(PlanningError, match=rf"^stages: must be an integer >= 0, got {re.escape(neg)}$"):
        compute_thresholds(poisson(1.0), -(10**80), 2)
    with pytest.raises(PlanningError, match=rf"^passengers: must be an integer >= 0, got {re.escape(neg)}$"):
        compute_thresholds(poisson(1.0), 3, -(10**80))


@pytest.mark.parametrize(
    "survival",
    [
        (0.5, math.nan, 0.5),
        (0.5, -0.5, 1.0),
        -0.5,
        (1.0, -1e-9, 1.0),
        math.nan,
        -math.inf,
        (0.5, -math.inf, 1.0),
    ],
)
def test_a_survival_factor_outside_zero_to_one_or_nan_is_refused(survival):
    with pytest.raises(PlanningError, match=r"^survival: factors must be in \[0, 1\]$"):
        compute_thresholds(poisson(2.0), 3, 1, survival=survival)


def test_batch_thresholds_with_first_knots_below_zero_equal_each_carriers_table():
    # Knots may start below 0 (the stoploss is mean - t below the support): each carrier's knots are
    # shifted to a range of their own, so two such carriers still get their own tables.
    from marsupial_deploy_ros.planning.ssap import batch_thresholds

    a, b = pmf([1.0, 4.0], [0.6, 0.4]), pmf([2.0, 3.0, 7.0], [0.2, 0.5, 0.3])
    knots = []
    for prior, first in ((a, -2.0), (b, -5.0)):
        v, p = prior.support()
        s = np.array([float(np.sum(p * np.maximum(v - t, 0.0))) for t in v])  # E[(X - t)^+] by hand
        mean = float(np.sum(p * v))
        knots.append((np.concatenate([[first], v]), np.concatenate([[mean - first], s])))
    table, values = batch_thresholds(knots, 6, 3)
    for c, prior in enumerate((a, b)):
        want = compute_thresholds(prior, 6, 3)
        finite = np.isfinite(want.table)
        assert np.array_equal(np.isfinite(table[c]), finite) and np.array_equal(table[c] > 0, want.table > 0)
        np.testing.assert_allclose(table[c][finite], want.table[finite], rtol=1e-12)
        np.testing.assert_allclose(values[c], want.values, rtol=1e-12, atol=1e-12)


def test_batch_thresholds_below_a_support_above_zero_hold_the_mean():
    # A support starting in (0, 1] still gets its knot at 0: a hazard scales the thresholds below the
    # support's first value, where H(t) = t + S(t) is the mean, not t + S(first value).
    from marsupial_deploy_ros.planning.ssap import batch_thresholds, stoploss_knots

    prior = pmf([0.5, 2.0], [0.5, 0.5])
    assert stoploss_knots(prior)[0].tolist() == [0.0, 0.5, 2.0]
    table, values = batch_thresholds([stoploss_knots(prior)], 5, 1, np.array([0.1]))
    want = compute_thresholds(prior, 5, 1, survival=0.1)
    assert 0 < want.table[2, 1] < 0.5  # a threshold below the support
    np.testing.assert_allclose(table[0], want.table, rtol=1e-12)
    np.testing.assert_allclose(values[0], want.values, rtol=1e-12)


def test_survival_thresholds_below_one_are_exact():
    # A very strong hazard scales the thresholds below 1 (the support starts at 2): the fast path's
    # knots reach down to 0, not only to 1.
    stages, passengers = 5, 2
    survival = (0.02, 0.05, 0.03, 0.04, 1.0)
    support = ([2.0, 5.0], [0.5, 0.5])
    value, threshold = discounted_stopping([support] * stages, passengers, survival)
    th = compute_thresholds(pmf(*support), stages, passengers, survival=survival)
    below_one = 0
    for k in range(stages):
        n = stages - k
        for r in range(1, min(passengers, n - 1) + 1):
            below_one += th.table[n, r] < 1.0
            assert th.table[n, r] == pytest.approx(threshold(k, r)), (n, r)
            assert th.values[n, r] == pytest.approx(value(k, r)), (n, r)
    assert below_one >= 3
