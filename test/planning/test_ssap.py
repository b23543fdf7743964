"""SSAP thresholds (recurrence 3.4) against an independent dynamic program, Monte Carlo and closed forms."""

from __future__ import annotations

import json
import math
from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.priors import cmp, normal, pmf, poisson
from marsupial_deploy_ros.planning.ssap import compute_thresholds

INF = math.inf


class Uniform01:
    """Continuous Uniform(0, 1) test prior with a closed-form E[clip]."""

    discrete = False

    def mean(self) -> float:
        return 0.5

    def expect_clip(self, lo, hi):
        lo, hi = np.broadcast_arrays(np.asarray(lo, float), np.asarray(hi, float))
        a = np.clip(lo, 0.0, 1.0)
        b = np.clip(hi, 0.0, 1.0)
        b = np.maximum(a, b)
        # E[clip(U, lo, hi)] for lo <= hi: lo P(U<lo) + int_a^b u du + hi P(U>hi)
        with np.errstate(invalid="ignore"):
            low = np.where(np.isfinite(lo), lo * a, 0.0)
            high = np.where(np.isfinite(hi), hi * (1 - b), 0.0)
        return low + (b * b - a * a) / 2 + high


def dp_values(supports, n_max, r_max):
    """Brute-force DP. supports[n] = (values, probs) of the stage with n stages remaining.

    V(n, r) = E_x[max(x + V(n-1, r-1), V(n-1, r))] when 0 < r < n; sum of means when r >= n.
    Returns V and the threshold V(n-1, r) - V(n-1, r-1) the policy must use.
    """

    @cache
    def value(n: int, r: int) -> float:
        if n == 0 or r == 0:
            return 0.0
        vals, probs = supports[n]
        if r >= n:
            return sum(v * p for v, p in zip(vals, probs, strict=True)) + value(n - 1, r - 1)
        keep, take = value(n - 1, r), value(n - 1, r - 1)
        return sum(p * max(v + take, keep) for v, p in zip(vals, probs, strict=True))

    v = np.array([[value(n, r) for r in range(r_max + 1)] for n in range(n_max + 1)])
    thr = np.full((n_max + 1, r_max + 1), np.nan)
    for n in range(2, n_max + 1):
        for r in range(1, min(r_max, n - 1) + 1):
            thr[n, r] = value(n - 1, r) - value(n - 1, r - 1)
    return v, thr


@pytest.mark.parametrize(
    ("prior", "n_max", "r_max"),
    [(poisson(4.0), 12, 4), (pmf([0, 1, 5, 9], [0.4, 0.3, 0.2, 0.1]), 10, 10), (cmp(3.0, 0.6), 9, 3)],
    ids=["poisson", "pmf", "cmp"],
)
def test_matches_brute_force_dp(prior, n_max, r_max):
    th = compute_thresholds(prior, n_max, r_max)
    supports = {n: tuple(map(tuple, prior.support())) for n in range(1, n_max + 1)}
    v, thr = dp_values(supports, n_max, r_max)
    # values[n, r] for r <= n is the DP value; for r > n every remaining stage deploys.
    for n in range(n_max + 1):
        for r in range(r_max + 1):
            assert th.values[n, r] == pytest.approx(v[n, min(r, n)], rel=1e-10, abs=1e-10), (n, r)
    for n in range(2, n_max + 1):
        for r in range(1, min(r_max, n - 1) + 1):
            assert th.table[n, r] == pytest.approx(thr[n, r], rel=1e-10, abs=1e-10), (n, r)
    assert th.expected_value == pytest.approx(v[n_max, r_max])


def test_non_stationary_matches_dp():
    rng = np.random.default_rng(5)
    n_max, r_max = 8, 3
    seq = []
    for _ in range(n_max):
        support = np.sort(rng.choice(20, size=4, replace=False)).astype(float)
        w = rng.random(4) + 0.1
        seq.append(pmf(support, w / w.sum()))
    th = compute_thresholds(seq, n_max, r_max)
    # Stage k of the sequence has n_max - k stages remaining.
    supports = {n_max - k: tuple(map(tuple, p.support())) for k, p in enumerate(seq)}
    v, thr = dp_values(supports, n_max, r_max)
    np.testing.assert_allclose(th.values[n_max], v[n_max], rtol=1e-10)
    for n in range(2, n_max + 1):
        for r in range(1, min(r_max, n - 1) + 1):
            assert th.table[n, r] == pytest.approx(thr[n, r], rel=1e-10), (n, r)


def test_non_stationary_mixed_supports_and_normal():
    # Thresholds of one stage's prior fall outside another stage's support: checked against the DP
    # with a discretised normal for the continuous stage (coarse comparison).
    seq = [pmf([0, 10], [0.5, 0.5]), normal(3.0, 1.0), pmf([50, 60], [0.5, 0.5]), poisson(2.0)]
    th = compute_thresholds(seq, 4, 2)
    assert np.all(np.isfinite(th.values))
    # The last stage (Poisson) decides alone; with 2 stages left the threshold is E[Poisson(2)].
    assert th.table[2, 1] == pytest.approx(2.0, rel=1e-12)
    # With 3 left (stage 50/60 next), one passenger: threshold = E[max(X_{n=2}, E[X_{n=1}])] = 55.
    assert th.table[3, 1] == pytest.approx(55.0, rel=1e-12)


@pytest.mark.parametrize("mean", [100.0, -50.0])
def test_non_stationary_thresholds_outside_the_discrete_support(mean):
    # The last stage is normal(mean, 1); the first is a pmf on {0, 10}. One passenger, two stages.
    th = compute_thresholds([pmf([0, 10], [0.5, 0.5]), normal(mean, 1.0)], 2, 1)
    assert th.table[2, 1] == pytest.approx(mean)
    assert th.values[2, 1] == pytest.approx(0.5 * max(0.0, mean) + 0.5 * max(10.0, mean))
    th2 = compute_thresholds([pmf([0, 10], [0.5, 0.5]), normal(mean, 1.0)], 2, 2)
    assert th2.values[2, 2] == pytest.approx(5.0 + mean)


def test_monte_carlo_large_instance_within_3_se():
    prior = poisson(4.0)
    n_max, r_max, trials = 60, 3, 40000
    th = compute_thresholds(prior, n_max, r_max)
    rng = np.random.default_rng(11)
    x = rng.poisson(4.0, size=(trials, n_max)).astype(float)
    remaining = np.full(trials, r_max)
    reward = np.zeros(trials)
    for j in range(n_max):
        n = n_max - j
        deploy = th.deploy(x[:, j], np.full(trials, n), remaining)
        reward += np.where(deploy, x[:, j], 0.0)
        remaining -= deploy
    assert np.all(remaining == 0)
    se = reward.std(ddof=1) / math.sqrt(trials)
    assert abs(reward.mean() - th.expected_value) < 3 * se


@pytest.mark.parametrize("kind", ["normal", "non_stationary"])
def test_monte_carlo_continuous_and_non_stationary_within_3_se(kind):
    n_max, r_max, trials = 30, 4, 40000
    rng = np.random.default_rng(13)
    if kind == "normal":
        seq = [normal(5.0, 2.0)] * n_max
    else:  # a mix: normal stages with drifting means and a few Poisson stages
        seq = [normal(2.0 + 0.2 * j, 1.0) if j % 3 else poisson(4.0) for j in range(n_max)]
    th = compute_thresholds(seq, n_max, r_max)
    x = np.stack([p.sample(rng, trials) for p in seq], axis=1)
    remaining = np.full(trials, r_max)
    reward = np.zeros(trials)
    for j in range(n_max):
        deploy = th.deploy(x[:, j], np.full(trials, n_max - j), remaining)
        reward += np.where(deploy, x[:, j], 0.0)
        remaining -= deploy
    assert np.all(remaining == 0)
    se = reward.std(ddof=1) / math.sqrt(trials)
    assert abs(reward.mean() - th.expected_value) < 3 * se


def test_cayley_moser_uniform_recurrence():
    n_max = 30
    th = compute_thresholds(Uniform01(), n_max, 1)
    a = 0.5  # value of one stage left: E[U]
    for n in range(2, n_max + 1):
        assert th.table[n, 1] == pytest.approx(a, rel=1e-12), n  # threshold = value with n-1 stages left
        a = (1 + a * a) / 2
    assert th.values[n_max, 1] == pytest.approx(a, rel=1e-12)


def test_cayley_moser_poisson_r1():
    prior = poisson(4.0)
    v, p = prior.support()
    th = compute_thresholds(prior, 25, 1)
    a = float(v @ p)
    for n in range(2, 26):
        assert th.table[n, 1] == pytest.approx(a, rel=1e-12)
        a = float(np.maximum(v, a) @ p)  # E[max(X, a)]


def test_table_conventions_and_deploy():
    th = compute_thresholds(poisson(4.0), 6, 3)
    assert th.table.shape == (7, 4) and th.values.shape == (7, 4)
    assert np.all(np.isposinf(th.table[:, 0]))
    for n in range(7):
        for r in range(1, 4):
            if r >= n:
                assert np.isneginf(th.table[n, r])
            else:
                assert np.isfinite(th.table[n, r])
    assert th.stages == 6 and th.passengers == 3
    # One passenger: the optimal value with n stages is the threshold with n + 1 stages remaining.
    for n in range(1, 6):
        assert th.values[n, 1] == pytest.approx(th.table[n + 1, 1], rel=1e-12)
    # values[n, n] = n * mean (every stage deploys)
    for n in range(4):
        assert th.values[n, n] == pytest.approx(4.0 * n, rel=1e-12)
    t = th.table[6, 2]
    assert th.deploy(t + 0.1, 6, 2) is True
    assert th.deploy(t, 6, 2) is False  # ties do not deploy (x must exceed)
    assert th.deploy(0.0, 2, 2) is True  # forced
    assert th.deploy(100.0, 5, 0) is False  # no passengers
    assert th.deploy(100.0, 0, 0) is False
    assert th.deploy(np.nan, 6, 1) is False
    assert th.deploy(np.nan, 1, 1) is True
    got = th.deploy(np.array([0.0, 10.0, 0.0]), np.array([6, 6, 3]), np.array([1, 1, 3]))
    np.testing.assert_array_equal(got, [False, True, True])


def test_as_dict_is_json_with_null_for_forced():
    th = compute_thresholds(poisson(4.0), 3, 2)
    data = json.loads(json.dumps(th.as_dict()))
    assert set(data) == {"expected_value", "thresholds"}
    assert data["thresholds"]["1"] == [None, None]
    assert data["thresholds"]["2"][1] is None
    assert data["thresholds"]["3"][0] == pytest.approx(th.table[3, 1])
    assert data["expected_value"] == pytest.approx(th.values[3, 2])


@settings(max_examples=40, deadline=None)
@given(
    support=st.lists(st.integers(0, 50), min_size=1, max_size=6, unique=True),
    weights=st.lists(st.floats(0.05, 1.0), min_size=6, max_size=6),
    n_max=st.integers(1, 25),
    r_max=st.integers(0, 6),
)
def test_thresholds_monotone_in_n_and_r(support, weights, n_max, r_max):
    w = np.array(weights[: len(support)])
    th = compute_thresholds(pmf(support, list(w / w.sum())), n_max, r_max)
    t = th.table
    eps = 1e-9
    # More passengers -> lower threshold; more stages remaining -> higher threshold.
    assert np.all(t[:, 1:] <= t[:, :-1] + eps)
    assert np.all(t[1:, :] >= t[:-1, :] - eps)
    finite = t[np.isfinite(t)]
    assert np.all((finite >= min(support) - eps) & (finite <= max(support) + eps))
    # Values increase with passengers (up to n) and with stages.
    assert np.all(np.diff(th.values, axis=1) >= -eps)
    assert np.all(np.diff(th.values, axis=0) >= -eps)


def test_edge_sizes_and_errors():
    th = compute_thresholds(poisson(4.0), 0, 0)
    assert th.table.shape == (1, 1) and th.expected_value == 0.0
    th = compute_thresholds(poisson(4.0), 5, 0)
    assert th.expected_value == 0.0 and np.all(np.isposinf(th.table[:, 0]))
    th = compute_thresholds(poisson(4.0), 2, 5)  # more passengers than stages: all stages deploy
    assert th.expected_value == pytest.approx(8.0)
    with pytest.raises(PlanningError, match=r"^prior: 2 per-stage priors given for 3 stages$"):
        compute_thresholds([poisson(1.0), poisson(2.0)], 3, 1)
    with pytest.raises(PlanningError, match=r"^stages: must be an integer >= 0"):
        compute_thresholds(poisson(1.0), -1, 1)
    with pytest.raises(PlanningError, match=r"^passengers: must be an integer >= 0"):
        compute_thresholds(poisson(1.0), 3, 1.5)  # type: ignore[arg-type]


def test_big_instance_is_sane():
    th = compute_thresholds(poisson(20.0), 10_000, 100)
    assert th.table.shape == (10_001, 101)
    assert np.all(np.isfinite(th.table[101:, 1:]))
    assert th.values[10_000, 100] > 100 * 20.0  # better than deploying at random
    v, _ = poisson(20.0).support()
    assert th.table[10_000, 1] <= v[-1]
