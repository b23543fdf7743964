"""Random horizons: SSAP with a survival factor against a brute-force DP, Monte Carlo and the known-N case."""

from __future__ import annotations

import math

import numpy as np
import pytest

from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.horizon import (
    KNOWN,
    Horizon,
    constant,
    from_distribution,
    horizon_from_spec,
    parse_hazard,
)
from marsupial_deploy_ros.planning.priors import cmp, pmf, poisson
from marsupial_deploy_ros.planning.ssap import compute_thresholds


def brute_force(values, probs, survival, passengers):
    """V[k][r]: optimal expected reward from stage k (reached, value unseen) of len(survival) stages, by
    explicit max over deploy / wait for every value; survival[k] = P(reach k + 1 | reached k)."""
    n = len(survival)
    V = [[0.0] * (passengers + 1) for _ in range(n + 1)]
    for k in range(n - 1, -1, -1):
        s = survival[k] if k < n - 1 else 0.0
        for r in range(1, passengers + 1):
            total = 0.0
            for x, p in zip(values, probs, strict=True):
                wait = s * V[k + 1][r]
                deploy = x + s * V[k + 1][r - 1]
                total += p * max(wait, deploy)
            V[k][r] = total
    return V


def simulate(th, prior, horizon, stages, passengers, trials, seed):
    """Monte Carlo of the threshold policy: returns rewards and whether passengers stayed aboard."""
    rng = np.random.default_rng(seed)
    rewards = np.zeros(trials)
    aboard = np.zeros(trials, dtype=bool)
    for t in range(trials):
        last = horizon.sample_last(rng, stages)
        x = prior.sample(rng, stages)
        r = passengers
        for j in range(last + 1):
            n = stages - j
            if r > 0 and (r >= n or x[j] > th.table[n, r]):
                rewards[t] += x[j]
                r -= 1
        aboard[t] = r > 0
    return rewards, aboard


PRIORS = [
    poisson(4.0),
    pmf([0, 1, 5, 9], [0.4, 0.3, 0.2, 0.1]),
    cmp(3.0, 0.7),
    pmf([5, 6], [0.5, 0.5]),  # support above 0: scaled thresholds fall below it
]


@pytest.mark.parametrize("prior", PRIORS, ids=lambda p: p.to_spec()["family"])
@pytest.mark.parametrize("hazard", [0.0, 0.02, 0.1, 0.5])
def test_thresholds_match_brute_force_dp(prior, hazard):
    stages, passengers = 12, 3
    surv = Horizon((hazard,)).survival(np.ones(stages, dtype=bool))
    th = compute_thresholds(prior, stages, passengers, survival=surv)
    v, p = prior.support()
    V = brute_force(v, p, surv, passengers)
    for k in range(stages):
        n = stages - k
        for r in range(passengers + 1):
            assert th.values[n, r] == pytest.approx(V[k][r], rel=1e-10, abs=1e-10)
            # The threshold is the survival-weighted marginal value of a passenger.
            if 0 < r < n:
                s = surv[k]
                assert th.table[n, r] == pytest.approx(
                    s * (V[k + 1][r] - V[k + 1][r - 1]), rel=1e-10, abs=1e-10
                )


def test_distribution_over_n_matches_brute_force():
    prior = pmf([0, 2, 7], [0.5, 0.3, 0.2])
    horizon = from_distribution([4, 6, 9], [0.2, 0.5, 0.3])
    stages = 9
    surv = horizon.survival(np.ones(stages, dtype=bool))
    reach = horizon.reach(stages)
    assert reach.tolist() == pytest.approx([1, 1, 1, 1, 0.8, 0.8, 0.3, 0.3, 0.3])
    th = compute_thresholds(prior, stages, 2, survival=surv)
    V = brute_force(*prior.support(), surv, 2)
    assert th.expected_value == pytest.approx(V[0][2], rel=1e-12)


@pytest.mark.parametrize("prior", PRIORS[:3], ids=lambda p: p.to_spec()["family"])
def test_known_horizon_reduces_to_todays_thresholds_exactly(prior):
    base = compute_thresholds(prior, 40, 5)
    for surv in (None, 1.0, np.ones(40), KNOWN.survival(np.ones(40, dtype=bool))):
        th = compute_thresholds(prior, 40, 5, survival=surv)
        assert np.array_equal(th.table, base.table)
        assert np.array_equal(th.values, base.values)


@pytest.mark.parametrize("hazard", [0.02, 0.1])
def test_expected_value_monte_carlo(hazard):
    """The closed form values[N, R] against simulated missions with random ends (3 SE)."""
    prior = poisson(4.0)
    stages, passengers = 30, 3
    horizon = constant(hazard)
    th = compute_thresholds(prior, stages, passengers, survival=horizon.survival(np.ones(stages, dtype=bool)))
    rewards, _ = simulate(th, prior, horizon, stages, passengers, 20_000, seed=1)
    se = rewards.std(ddof=1) / math.sqrt(rewards.size)
    assert abs(rewards.mean() - th.expected_value) < 3 * se


def test_hazard_aware_beats_fixed_n_under_a_hazard():
    """The fixed-N thresholds are optimal only for a known N: under h = 0.1 the hazard-aware policy's
    closed-form value is higher, and simulation agrees (paired trials)."""
    prior = poisson(4.0)
    stages, passengers, h = 30, 3, 0.1
    horizon = constant(h)
    aware = compute_thresholds(prior, stages, passengers, survival=1 - h)
    fixed = compute_thresholds(prior, stages, passengers)
    ra, aboard_a = simulate(aware, prior, horizon, stages, passengers, 5000, seed=2)
    rf, aboard_f = simulate(fixed, prior, horizon, stages, passengers, 5000, seed=2)
    d = ra - rf
    assert d.mean() > 3 * d.std(ddof=1) / math.sqrt(d.size)
    assert aboard_a.mean() < aboard_f.mean()


def test_sample_last_matches_reach():
    rng = np.random.default_rng(0)
    horizon = from_distribution([3, 5], [0.25, 0.75])
    last = np.array([horizon.sample_last(rng, 6) for _ in range(20_000)])
    # N = 3 -> last stage 2; N = 5 -> last stage 4; the 6th scheduled stage is never reached.
    assert set(np.unique(last)) == {2, 4}
    frac = (last == 2).mean()
    assert abs(frac - 0.25) < 3 * math.sqrt(0.25 * 0.75 / last.size)


def test_horizon_specs_and_errors():
    assert horizon_from_spec(None) is KNOWN
    assert horizon_from_spec(0.05).hazards == (0.05,)
    assert horizon_from_spec([0.0, 0.1]).hazard(7) == 0.1
    assert parse_hazard("0.05") == Horizon((0.05,))
    assert parse_hazard("0;0.5").hazards == (0.0, 0.5)
    for bad, match in [
        (1.5, r"hazard: must be in \[0, 1\]"),
        (1.0, "must be < 1"),
        ("x", "hazard: must be a number"),
        ({"stages": [2, 3], "probs": [0.5]}, r"hazard\.probs: has 1 entries"),
        ({"stages": [2, 2], "probs": [0.5, 0.5]}, r"hazard\.stages\[1\]: 2 given twice"),
        ({"stages": [2, 3], "probs": [0.5, 0.6]}, "must sum to 1"),
        ({"n": [2]}, "distribution over N"),
        ([], "empty list"),
    ]:
        with pytest.raises(PlanningError, match=match):
            horizon_from_spec(bad)
    with pytest.raises(PlanningError, match="--hazard: not a number"):
        parse_hazard("abc")
    with pytest.raises(PlanningError, match="survival: 3 factors given for 4 stages"):
        compute_thresholds(poisson(2.0), 4, 1, survival=[1, 1, 1])
