"""Priors pinned at their limits and corners: every validation bound on both sides, the stop-loss
transform and E[clip] outside the support and at crossed or infinite bounds, quantiles at exact CDF
steps, sampling frequencies, lumped and normal-limit CMP supports, and the normal closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pin_helpers import BIG, NEG, message
from scipy import stats

from marsupial_deploy_ros.planning import priors as priors_module
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.priors import (
    CMP,
    MAX_SUPPORT,
    MAX_VALUE,
    Histogram,
    Normal,
    Pmf,
    Poisson,
    cmp,
    histogram,
    normal,
    parse_prior,
    pmf,
    poisson,
    prior_from_spec,
)

INF = math.inf


def brute_clip(values, probs, lo, hi):
    if lo > hi:
        return hi
    return float(sum(p * min(max(v, lo), hi) for v, p in zip(values, probs, strict=True)))


PMF = pmf([2, 5, 9], [0.2, 0.5, 0.3])


@pytest.mark.parametrize(
    ("lo", "hi"),
    [(-INF, INF), (-INF, 1.0), (-INF, 3.0), (0.0, 20.0), (3.0, 7.0), (10.0, 30.0), (6.0, 4.0), (20.0, -5.0),
     (5.0, 5.0), (-3.0, 1.0)],
)
def test_expect_clip_against_the_sum(lo, hi):
    v, p = PMF.support()
    assert float(PMF.expect_clip(lo, hi)) == pytest.approx(brute_clip(v, p, lo, hi), rel=1e-12)


def test_expect_clip_with_equal_infinite_bounds_is_that_bound():
    assert float(PMF.expect_clip(INF, INF)) == INF
    assert float(PMF.expect_clip(-INF, -INF)) == -INF
    assert float(normal(1.0, 2.0).expect_clip(INF, INF)) == INF
    assert float(normal(1.0, 2.0).expect_clip(-INF, -INF)) == -INF


def test_stoploss_inside_below_and_above_the_support():
    # S(t) = E[(X - t)^+]
    got = PMF.stoploss(np.array([-4.0, 2.0, 3.5, 9.0, 12.0]))
    want = [PMF.mean() + 4.0, 0.5 * 3 + 0.3 * 7, 0.5 * 1.5 + 0.3 * 5.5, 0.0, 0.0]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    assert PMF.mean() == pytest.approx(0.4 + 2.5 + 2.7)


def test_quantiles_at_exact_cdf_steps():
    q = pmf([1, 2, 3], [0.2, 0.3, 0.5])
    assert q.ppf(0.0) == 1.0
    assert q.ppf(0.2) == 1.0  # P(X <= 1) = 0.2 >= 0.2
    assert q.ppf(0.2000001) == 2.0
    assert q.ppf(0.5) == 2.0
    assert q.ppf(0.51) == 3.0
    assert q.ppf(1.0) == 3.0
    assert normal(3.0, 2.0).ppf(0.975) == pytest.approx(3.0 + 2.0 * 1.959963984540054)


def test_sampling_frequencies_and_reproducibility():
    q = pmf([1, 2, 3], [0.2, 0.3, 0.5])
    x = q.sample(np.random.default_rng(1), 40_000)
    assert set(np.unique(x)) == {1.0, 2.0, 3.0}
    freq = [(x == v).mean() for v in (1, 2, 3)]
    np.testing.assert_allclose(freq, [0.2, 0.3, 0.5], atol=0.01)
    a, b = q.sample(np.random.default_rng(7), 5), q.sample(np.random.default_rng(7), 5)
    np.testing.assert_array_equal(a, b)
    assert q.sample(np.random.default_rng(0), (2, 3)).shape == (2, 3)
    lam = poisson(3.0).sample(np.random.default_rng(2), 40_000)
    assert lam.dtype == np.float64 and abs(lam.mean() - 3.0) < 0.05
    n = normal(-2.0, 0.5).sample(np.random.default_rng(3), 40_000)
    assert abs(n.mean() + 2.0) < 0.02 and abs(n.std() - 0.5) < 0.02


def test_zero_probabilities_are_dropped_and_probabilities_renormalised():
    q = Pmf([0, 1, 2], [0.0, 2.0, 6.0])
    v, p = q.support()
    assert v.tolist() == [1.0, 2.0] and p.tolist() == [0.25, 0.75]
    assert q.dist.pmf(2.0) == pytest.approx(0.75)
    assert q.ppf(0.25) == 1.0


def test_unsorted_pmf_keeps_its_spec_and_sorts_its_support():
    q = pmf([5, 1, 3], [0.5, 0.2, 0.3])
    assert q.support()[0].tolist() == [1.0, 3.0, 5.0]
    assert q.support()[1].tolist() == pytest.approx([0.2, 0.3, 0.5])
    assert q.to_spec() == {"family": "pmf", "support": [5.0, 1.0, 3.0], "probs": [0.5, 0.2, 0.3]}
    assert q == pmf([5, 1, 3], [0.5, 0.2, 0.3]) and hash(q) == hash(pmf([5, 1, 3], [0.5, 0.2, 0.3]))
    assert q != pmf([1, 3, 5], [0.2, 0.3, 0.5])  # same distribution, another spec
    assert q != Normal(1.0, 1.0) and Normal(1.0, 1.0) != q
    assert hash(Normal(1.0, 2.0)) == hash(normal(1.0, 2.0))
    assert repr(q).startswith("Pmf(")


def test_histogram_is_the_empirical_distribution():
    h = histogram([4, 1, 4, 4, 2])
    assert isinstance(h, Histogram)
    assert h.support()[0].tolist() == [1.0, 2.0, 4.0]
    assert h.support()[1].tolist() == pytest.approx([0.2, 0.2, 0.6])
    assert h.values == (4.0, 1.0, 4.0, 4.0, 2.0)
    assert h.mean() == pytest.approx(3.0)


def test_poisson_support_is_cut_where_the_tails_are_negligible():
    p = poisson(0.5)
    v, probs = p.support()
    assert v[0] == 0.0  # nothing cut at the bottom
    assert stats.poisson(0.5).sf(v[-1]) < 1e-14
    assert probs[-1] >= 1e-17
    big = poisson(5e5)
    bv, _ = big.support()
    assert stats.poisson(5e5).cdf(bv[0] - 1) < 1e-14 and bv[0] > 4.9e5
    assert isinstance(p.dist, type(stats.poisson(1.0))) and p.dist.mean() == 0.5


def test_cmp_supports_lumped_and_in_the_normal_limit():
    wide = cmp(1000.0, 0.4)  # mode 1000^2.5 = 3.2e7, sd ~ 9e3: lumped onto a grid
    v, p = wide.support()
    assert v.size <= MAX_SUPPORT and p.sum() == pytest.approx(1.0)
    mode = 1000.0**2.5
    assert wide.mean() == pytest.approx(mode - (0.4 - 1) / 0.8, rel=1e-4)
    sd = math.sqrt(float(((v - wide.mean()) ** 2) @ p))
    assert sd == pytest.approx(math.sqrt(mode / 0.4), rel=0.02)
    assert wide.log_normaliser is not None
    limit = CMP(1000.0, 0.3)  # mode 1000^(10/3) = 1e10 > 1e9: the normal limit
    assert limit.log_normaliser is None
    m = 1000.0 ** (1 / 0.3)
    assert limit.mean() == pytest.approx(m - (0.3 - 1) / 0.6, rel=1e-6)
    lv, lp = limit.support()
    mid = lv[lv.size // 2 : lv.size // 2 + 1]
    assert float(limit.logpmf(mid)[0]) == pytest.approx(math.log(lp[lv.size // 2]), rel=1e-9)
    exact = cmp(3.0, 0.7)
    x = np.arange(0, 200)
    assert np.exp(exact.logpmf(x)).sum() == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize(
    ("spec", "ok"),
    [
        ({"family": "poisson", "lam": 1e7}, True),
        ({"family": "poisson", "lam": 1.0000001e7}, False),
        ({"family": "cmp", "lam": 3, "nu": 5}, True),
        ({"family": "cmp", "lam": 3, "nu": 5.0001}, False),
        ({"family": "cmp", "lam": 1000, "nu": 1}, True),
        ({"family": "cmp", "lam": 1000.001, "nu": 1}, False),
        ({"family": "cmp", "lam": 1000, "nu": 0.005}, False),  # log(lam) / nu > 700
        ({"family": "pmf", "support": [0, 1], "probs": [0.5, 0.5000009]}, True),
        ({"family": "pmf", "support": [0, 1], "probs": [0.5, 0.500002]}, False),
        ({"family": "histogram", "values": [0, MAX_VALUE]}, True),
        ({"family": "histogram", "values": [0, MAX_VALUE * 1.0000001]}, False),
        ({"family": "normal", "mean": -MAX_VALUE, "std": MAX_VALUE}, True),
        ({"family": "normal", "mean": -MAX_VALUE * 1.01, "std": 1}, False),
        ({"family": "normal", "mean": 0, "std": MAX_VALUE * 1.01}, False),
        ({"family": "normal", "mean": -3, "std": 1}, True),
        ({"family": "histogram", "values": [0, float("inf")]}, False),
        ({"family": "histogram", "values": [0]}, True),
        ({"family": "POISSON", "lam": 2}, True),
    ],
)
def test_validation_bounds(spec, ok):
    if ok:
        prior_from_spec(spec)
    else:
        with pytest.raises(PlanningError, match=r"^prior[.:]"):
            prior_from_spec(spec)


def test_cmp_tail_beyond_the_value_limit_is_refused(monkeypatch):
    monkeypatch.setattr(priors_module, "CMP_MAX_SUPPORT_VALUE", 50.0)
    with pytest.raises(PlanningError, match=r"^prior\.nu: CMP\(lam=30, nu=1\) has a tail beyond 50$"):
        prior_from_spec({"family": "cmp", "lam": 30, "nu": 1})
    prior_from_spec({"family": "cmp", "lam": 3, "nu": 1})


def test_objects_and_helpers_pass_through():
    p = poisson(2.0)
    assert prior_from_spec(p) is p
    assert isinstance(poisson(2.0), Poisson) and isinstance(cmp(2.0, 1.0), CMP)
    with pytest.raises(PlanningError, match=r"^prior: must be a mapping with a 'family', got str$"):
        prior_from_spec("poisson")
    with pytest.raises(PlanningError, match=r"^prior\.family: unknown family 3"):
        prior_from_spec({"family": 3})
    with pytest.raises(PlanningError, match=r"^prior: a normal prior is continuous"):
        normal(0.0, 1.0).support()


def test_parse_prior_lists_spaces_and_errors():
    h = parse_prior("histogram:values=1 2;2 5")
    assert h.support()[0].tolist() == [1.0, 2.0, 5.0]
    assert parse_prior("  poisson : lam = 3 ").to_spec() == {"family": "poisson", "lam": 3.0}
    with pytest.raises(PlanningError, match=r"^prior\.lam: missing$"):
        parse_prior("poisson:")
    with pytest.raises(PlanningError, match=r"^scenario\.prior: expected key=value, got '=3'"):
        parse_prior("poisson:=3", "scenario.prior")
    with pytest.raises(PlanningError, match=r"^prior: empty prior text$"):
        parse_prior(None)  # type: ignore[arg-type]


def test_normal_clip_closed_form_and_its_infinite_bounds():
    n = normal(1.0, 2.0)
    grid = np.linspace(1.0 - 16.0, 1.0 + 16.0, 400_001)
    dens = stats.norm(1.0, 2.0).pdf(grid)
    dens /= dens.sum()
    for lo, hi in ((-INF, INF), (0.0, 3.0), (2.5, INF), (-INF, -1.0), (4.0, 2.0)):
        want = float(np.clip(grid, lo, hi) @ dens) if lo <= hi else hi
        assert float(n.expect_clip(lo, hi)) == pytest.approx(want, abs=1e-6), (lo, hi)
    assert float(n.expect_clip(-INF, INF)) == pytest.approx(1.0, abs=1e-12)
    assert n.dist.std() == 2.0 and not n.discrete
    assert repr(n) == "Normal({'family': 'normal', 'mean': 1.0, 'std': 2.0})"


def test_cmp_limits_at_their_documented_values():
    """A mode of exactly 1e9 (lam = 1e3, nu = 1/3) is still summed exactly; just above it the normal
    limit takes over (no normaliser). A window wider than 65,536 integers is lumped onto exactly
    65,536 distinct grid points."""
    assert CMP(1e3, 1 / 3).log_normaliser is not None
    assert CMP(1e9, 1.0).log_normaliser is not None
    assert CMP(1e3, 0.33).log_normaliser is None
    values, probs = CMP(1e3, 0.4).support()  # window of ~1.6e5 integers around the mode 3.2e7
    assert values.size == 65_536 and np.unique(values).size == 65_536
    assert probs.sum() == pytest.approx(1.0)


# -- the one sampler of many points: grouping, order, and its users ------------------------------------


def test_point_priors_draw_each_prior_object_once_in_order_of_its_first_point():
    from marsupial_deploy_ros.planning.priors import PointPriors

    a, b = pmf([0, 1, 2], [0.2, 0.3, 0.5]), poisson(3.0)
    points = PointPriors([a, b, a, a, b])
    assert [(p, ix.tolist()) for p, ix in points.groups] == [(a, [0, 2, 3]), (b, [1, 4])]
    got = points.draw(np.random.default_rng(5), 7)
    rng = np.random.default_rng(5)
    want = np.empty((7, 5))
    want[:, [0, 2, 3]] = a.draw(rng, (7, 3))
    want[:, [1, 4]] = b.draw(rng, (7, 2))
    np.testing.assert_array_equal(got, want)
    one = points.sample_trial(np.random.default_rng(5))
    rng = np.random.default_rng(5)
    np.testing.assert_array_equal(one[[0, 2, 3]], a.sample(rng, 3))
    np.testing.assert_array_equal(one[[1, 4]], b.sample(rng, 2))
    assert PointPriors([]).draw(np.random.default_rng(0), 3).shape == (3, 0)


def test_an_uncertain_prior_draws_one_world_per_trial_for_all_its_points():
    from marsupial_deploy_ros.planning.learning import poisson_gamma
    from marsupial_deploy_ros.planning.priors import PointPriors

    shared = poisson_gamma(2.0, 0.5)
    trial = PointPriors([shared, shared, poisson(1.0)]).sample_trial(np.random.default_rng(9))
    rng = np.random.default_rng(9)
    world = shared.sample_world(rng)
    np.testing.assert_array_equal(trial[:2], world.sample(rng, 2))
    np.testing.assert_array_equal(trial[2:], poisson(1.0).sample(rng, 1))


def test_trials_and_planner_futures_draw_through_the_point_sampler():
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.evaluation import sample_trials, stage_state
    from marsupial_deploy_ros.planning.planners import decentralized, rollout
    from marsupial_deploy_ros.planning.priors import PointPriors
    from marsupial_deploy_ros.planning.problem import Problem

    lo, hi = pmf([0, 4], [0.5, 0.5]), poisson(6.0)
    valid = np.ones((2, 4), dtype=bool)
    valid[1, 2] = False
    rows = ((lo, hi, lo, hi), (hi, hi, lo, lo))
    prob = Problem(("a", "b"), np.array([1, 1]), 4, rows, Conflicts.none(2, 4), valid)
    flat = [p for row in prob.priors for p in row]
    trial = sample_trials(prob, 1, 4)[0]
    want = PointPriors(flat).sample_trial(np.random.default_rng(4)).reshape(2, 4)
    want[~valid] = np.nan
    np.testing.assert_array_equal(trial, want)
    # the rollout's futures after stage 0 (valid points only) and dec_rollout's points
    state = stage_state(prob, trial, np.zeros((2, 4), dtype=bool), 0)
    ctx = rollout._Contexts()(prob, state)
    futures = rollout.sample_futures(ctx, np.random.default_rng(1), 6)
    later = [(c, s) for c in range(2) for s in range(1, 4) if valid[c, s]]
    drawn = PointPriors([prob.priors[c][s] for c, s in later]).draw(np.random.default_rng(1), 6)
    np.testing.assert_array_equal(futures[:, [c * 4 + s for c, s in later]], drawn)
    np.testing.assert_array_equal(futures[:, [0, 4]], np.broadcast_to(trial[:, 0], (6, 2)))
    cs, ss = zip(*later, strict=True)
    got = decentralized.draw_values(prob, np.random.default_rng(1), cs, ss, 6)
    np.testing.assert_array_equal(got, drawn)


def test_a_lumped_cmp_keeps_its_exact_normaliser():
    # The window of ~1.6e5 integers is lumped onto a 65,536-point grid; log Z is the grid's sum scaled
    # by its mean spacing, which a sum over every integer of the window (written here) confirms.
    from scipy import special

    lam, nu = 1000.0, 0.4
    prior = CMP(lam, nu)
    lo_i, hi_i, _ = priors_module.cmp_window(lam, nu)
    x = np.arange(lo_i, hi_i + 1, dtype=np.float64)
    assert x.size > MAX_SUPPORT
    log_z = float(special.logsumexp(x * math.log(lam) - nu * special.gammaln(x + 1.0)))
    assert prior.log_normaliser == pytest.approx(log_z, abs=1e-3)
    assert np.exp(prior.logpmf(x)).sum() == pytest.approx(1.0, abs=1e-3)


@pytest.mark.parametrize("lam", [0, -2.5])
def test_a_cmp_rate_must_be_positive(lam):
    with pytest.raises(PlanningError, match=r"^prior\.lam: must be > 0"):
        prior_from_spec({"family": "cmp", "lam": lam, "nu": 1.0})


@pytest.mark.parametrize(("lam", "nu"), [(100.0, 1.0), (30.0, 0.7), (5.0, 2.0), (900.0, 0.5)])
def test_cmp_window_is_the_interval_40_nats_below_the_mode(lam, nu):
    lo, hi, logpmf = priors_module.cmp_window(lam, nu)
    x = np.arange(0, hi + 2, dtype=np.float64)
    logp = logpmf(x)
    cut = float(logp.max()) - 40
    above = np.flatnonzero(logp > cut)
    assert hi == above[-1] + 1  # the first point at or below the cut
    assert lo == (0 if above[0] == 0 else above[0] - 1)


def test_cmp_normal_limit_mean_and_the_float_range_limit():
    # The normal limit's mean is mode - (nu - 1) / (2 nu), to well under one value of the support.
    limit = CMP(1000.0, 0.3)
    assert limit.mean() == pytest.approx(1000.0 ** (1 / 0.3) - (0.3 - 1) / 0.6, abs=0.01)
    # log(lam) / nu above 700 (the mode beyond float range) is refused, however little above
    nu = math.log(1000.0) / 700.5
    with pytest.raises(PlanningError, match=r"^prior\.nu: CMP\(lam=1000, nu=0\.00986118\) has mode"):
        prior_from_spec({"family": "cmp", "lam": 1000.0, "nu": nu})


def test_a_single_draw_is_the_inverse_cdf_of_one_uniform():
    # draw(rng) without a size reads one uniform u and returns the first support value whose CDF
    # exceeds u (a CDF step itself goes to the next value); the same u as a size-1 draw.
    values, probs = [0.0, 2.0, 7.0], [0.25, 0.5, 0.25]
    prior = pmf(values, probs)
    cdf = np.cumsum(probs)
    for seed in range(40):
        u = np.random.default_rng(seed).random()
        want = values[int(np.searchsorted(cdf, u, side="right"))]
        got = prior.draw(np.random.default_rng(seed))
        assert np.ndim(got) == 0 and float(got) == want
        assert float(prior.draw(np.random.default_rng(seed), 1)[0]) == want

    class StepRng:  # u exactly at a CDF step: the value after the step
        def random(self, size=None):
            return 0.25 if size is None else np.full(size, 0.25)

    assert float(prior.draw(StepRng())) == 2.0 and prior.draw(StepRng(), 3).tolist() == [2.0] * 3


def test_a_normal_prior_draws_its_own_samples():
    n = normal(3.0, 0.5)
    want = np.random.default_rng(5).normal(3.0, 0.5, (2, 3))
    np.testing.assert_array_equal(n.draw(np.random.default_rng(5), (2, 3)), want)


def test_list_and_sign_checks_name_the_field():
    with pytest.raises(PlanningError, match=r"^p\.support: missing$"):
        prior_from_spec({"family": "pmf", "probs": [1.0]}, "p")
    with pytest.raises(PlanningError, match=r"^prior\.values\[0\]: must be finite, got inf$"):
        prior_from_spec({"family": "histogram", "values": [math.inf]})
    with pytest.raises(PlanningError, match=r"^prior\.values\[1\]: must be <= "):
        prior_from_spec({"family": "histogram", "values": [1.0, MAX_VALUE * 2]})
    assert prior_from_spec({"family": "histogram", "values": [0.0, MAX_VALUE]}).mean() == MAX_VALUE / 2
    # a non-negative field (normal_gamma's mean): 0 passes, a negative one is refused naming it
    assert prior_from_spec({"family": "normal_gamma", "mean": 0.0, "var": 4.0}).mean0 == 0.0
    with pytest.raises(PlanningError, match=r"^prior\.mean: must be >= 0, got -0\.5$"):
        prior_from_spec({"family": "normal_gamma", "mean": -0.5, "var": 4.0})


def test_an_uncertain_family_goes_to_its_own_constructor():
    from marsupial_deploy_ros.planning.learning import PoissonGamma, poisson_gamma

    got = prior_from_spec({"family": "POISSON_GAMMA", "shape": 8, "rate": 2})
    assert isinstance(got, PoissonGamma) and (got.shape, got.rate) == (8.0, 2.0)
    assert got is poisson_gamma(8.0, 2.0)  # memoised
    with pytest.raises(PlanningError, match=r"^q\.rate: must be > 0"):
        prior_from_spec({"family": "poisson_gamma", "shape": 8, "rate": 0}, "q")


def test_a_cmp_window_overflow_is_refused_naming_nu(monkeypatch):
    def overflow(lam, nu):
        raise OverflowError("math range error")

    monkeypatch.setattr(priors_module, "cmp_window", overflow)
    with pytest.raises(PlanningError, match=r"^prior\.nu: CMP\(lam=3, nu=0\.7\) has a tail beyond "):
        prior_from_spec({"family": "cmp", "lam": 3, "nu": 0.7})


def test_compact_lists_in_brackets_keep_their_commas_inside():
    d = parse_prior("dirichlet:support=[0,1,2],concentration=[1, 2,3]")
    want = {"family": "dirichlet", "support": [0.0, 1.0, 2.0], "concentration": [1.0, 2.0, 3.0]}
    assert d.to_spec() == want
    q = parse_prior("pmf:support=[0,5],probs=0.25;0.75")
    assert q.support()[0].tolist() == [0.0, 5.0] and q.support()[1].tolist() == [0.25, 0.75]
    with pytest.raises(PlanningError, match=r"^prior: unbalanced brackets in 'pmf:support=\[0,5,probs=1'$"):
        parse_prior("pmf:support=[0,5,probs=1")
    with pytest.raises(PlanningError, match=r"^prior: 'lam' given twice in 'poisson:lam=1,lam=2'$"):
        parse_prior("poisson:lam=1,lam=2")


def test_cmp_value_limit_is_inclusive(monkeypatch):
    # A window ending exactly at CMP_MAX_SUPPORT_VALUE passes; one integer beyond it is refused.
    real = priors_module.cmp_window

    def ending_at(end):
        def window(lam, nu):
            lo, _, logpmf = real(lam, nu)
            return lo, end, logpmf

        return window

    monkeypatch.setattr(priors_module, "cmp_window", ending_at(10**15))
    assert isinstance(prior_from_spec({"family": "cmp", "lam": 3, "nu": 1}), CMP)
    monkeypatch.setattr(priors_module, "cmp_window", ending_at(10**15 + 1))
    with pytest.raises(PlanningError, match=r"^prior\.nu: CMP\(lam=3, nu=1\) has a tail beyond 1e\+15$"):
        prior_from_spec({"family": "cmp", "lam": 3, "nu": 1})


@pytest.mark.parametrize("lam", [1.0, 1.5])
def test_cmp_float_range_limit_below_a_rate_of_two(lam):
    # log(lam) / nu > 700 is refused for any rate >= 1 (at lam = 1 the mode is 1: accepted)
    nu = 1e-4
    if lam == 1.0:
        assert prior_from_spec({"family": "cmp", "lam": lam, "nu": nu}).mean() > 0
        return
    with pytest.raises(PlanningError, match=r"^prior\.nu: CMP\(lam=1\.5, nu=0\.0001\) has mode lam\^"):
        prior_from_spec({"family": "cmp", "lam": lam, "nu": nu})


def test_the_cmp_search_box_is_the_documented_one():
    # The fit's and refit's box: lam in [1e-6, 1e3], nu in [1e-2, 5]; its upper corners are the largest
    # CMP that prior_from_spec accepts (lam <= 1e3, nu <= 5).
    lam_lo, lam_hi = (math.exp(b) for b in priors_module.LOG_LAM_BOUNDS)
    nu_lo, nu_hi = (math.exp(b) for b in priors_module.LOG_NU_BOUNDS)
    assert lam_lo == pytest.approx(1e-6, rel=1e-12) and lam_hi == pytest.approx(1e3, rel=1e-12)
    assert nu_lo == pytest.approx(1e-2, rel=1e-12) and nu_hi == pytest.approx(5.0, rel=1e-12)
    assert isinstance(prior_from_spec({"family": "cmp", "lam": 1e3, "nu": 5.0}), CMP)


def _cmp_logw_by_hand(lam: float, nu: float, lo: int, hi: int) -> np.ndarray:
    return np.array([x * math.log(lam) - nu * math.lgamma(x + 1.0) for x in range(lo, hi + 1)])


@pytest.mark.parametrize(
    ("lam", "nu"), [(4.0, 1.0), (30.0, 1.0), (0.5, 0.3), (3.3, 0.9), (2.0, 3.0), (1.0, 1.0), (27000.0, 3.0)]
)
def test_cmp_terms_cut_from_a_wider_window_are_the_window_by_hand(lam, nu):
    # within(): the integers whose log-weight x log lam - nu log x! is above the mode's less 40 nats,
    # one more on each side (not below 0), each with its log x!; the prior cut from it is CMP(lam, nu).
    from marsupial_deploy_ros.planning.priors import CMP, CMPTerms

    wide = CMPTerms(0, 400)
    terms = wide.within(lam, nu)
    logw = _cmp_logw_by_hand(lam, nu, 0, 400)
    mode = math.floor(lam ** (1.0 / nu)) if lam > 1 else 0
    inside = np.flatnonzero(logw > logw[mode] - 40.0)
    assert (terms.lo, terms.hi) == (max(0, int(inside[0]) - 1), int(inside[-1]) + 1)
    assert terms.x.tolist() == list(range(terms.lo, terms.hi + 1)) and not terms.lumped
    np.testing.assert_allclose(terms.stats[1], [math.lgamma(x + 1.0) for x in range(terms.lo, terms.hi + 1)])
    assert terms.log_step == 0.0
    cut, own = CMP(lam, nu, terms=wide), CMP(lam, nu)
    assert cut.support()[0].tolist() == own.support()[0].tolist()
    np.testing.assert_allclose(cut.support()[1], own.support()[1], rtol=1e-13, atol=1e-300)
    assert cut.log_normaliser == pytest.approx(own.log_normaliser, rel=1e-14, abs=1e-14)
    assert cut.terms is wide and own.terms is not wide


def test_cmp_terms_within_refuses_what_the_window_cannot_hold():
    # CMP(27000, 3): mode 30, its 40-nat window 6..62 (by hand, as above).
    from marsupial_deploy_ros.planning.priors import CMPTerms

    window = CMPTerms(5, 80)
    assert (window.within(27000.0, 3.0).lo, window.within(27000.0, 3.0).hi) == (6, 62)
    assert window.within(27.0, 3.0) is None  # mode 3 below the window
    assert window.within(1e6, 3.0) is None  # mode 100 above it
    assert window.within(8000.0, 3.0) is None  # mode 19 inside, the cut's lower edge (1) outside
    assert window.within(91125.0, 3.0) is None  # mode 44 inside, the cut's upper edge (84) outside
    lumped = CMPTerms(0, 3 * priors_module.MAX_SUPPORT)
    assert lumped.lumped and lumped.within(100.0, 1.0) is None
    assert CMPTerms(0, 400).within(1e10, 1.0) is None  # a mode beyond CMP_EXACT_MODE: the normal limit


def test_cmp_terms_cover_when_both_ends_lie_forty_nats_below_the_top():
    # covers(): the mode floor(lam^(1/nu)) inside the window and both ends at or below its log-weight
    # less 40 nats (a window starting at 0 needs only its upper end there).
    from marsupial_deploy_ros.planning.priors import CMPTerms

    t = CMPTerms(5, 80)
    for lam, mode, covered in [(27000.0, 30, True), (8000.0, 19, False), (91125.0, 44, False)]:
        logw = _cmp_logw_by_hand(lam, 3.0, 5, 80)
        cut = logw[mode - 5] - 40.0
        assert bool(logw[0] <= cut and logw[-1] <= cut) is covered, lam
        assert t.covers(math.log(lam), 3.0, t.log_weights(math.log(lam), 3.0)) is covered, lam
    assert not t.covers(math.log(1e6), 3.0, t.log_weights(math.log(1e6), 3.0))  # mode 100 outside
    at0 = CMPTerms(0, 40)
    logw = _cmp_logw_by_hand(2.0, 1.0, 0, 40)
    assert logw[0] > logw[2] - 40 > logw[-1]
    assert at0.covers(math.log(2.0), 1.0, at0.log_weights(math.log(2.0), 1.0))
    lumped = CMPTerms(0, 3 * priors_module.MAX_SUPPORT)
    assert not lumped.covers(math.log(100.0), 1.0, lumped.log_weights(math.log(100.0), 1.0))


def test_cmp_terms_widen_by_half_their_width_on_each_side_within_the_limits():
    from marsupial_deploy_ros.planning.priors import CMPTerms

    w = CMPTerms(40, 60).widened()  # width 20: pad 11
    assert (w.lo, w.hi) == (29, 71)
    w = CMPTerms(3, 11).widened()  # pad 5, not below 0
    assert (w.lo, w.hi) == (0, 16)
    big = CMPTerms(0, 40_000)  # 40,001 + 2 * 20,001 > MAX_SUPPORT: kept
    assert big.widened() is big
    fits = CMPTerms(0, 21_000)  # 21,001 + 2 * 10,501 = 42,003 <= MAX_SUPPORT
    assert (fits.widened().lo, fits.widened().hi) == (0, 31_501)
    lumped = CMPTerms(0, 3 * priors_module.MAX_SUPPORT)
    assert lumped.widened() is lumped


def test_cmp_terms_normalise_is_a_log_sum_exp():
    from scipy.special import logsumexp

    from marsupial_deploy_ros.planning.priors import CMPTerms

    for lam, nu in [(4.0, 1.0), (30.0, 0.5), (0.2, 2.0)]:
        t = CMPTerms(0, 300)
        logw = _cmp_logw_by_hand(lam, nu, 0, 300)
        probs, log_z = t.normalise(t.log_weights(math.log(lam), nu))
        assert log_z == pytest.approx(float(logsumexp(logw)), rel=1e-14, abs=1e-14)
        np.testing.assert_allclose(probs, np.exp(logw - logsumexp(logw)), rtol=1e-12, atol=1e-300)
        assert probs.sum() == pytest.approx(1.0, abs=1e-14)
    lumped = CMPTerms(0, 3 * priors_module.MAX_SUPPORT)
    logw = np.zeros(lumped.x.size)  # equal weights: log Z = log(points) + log of the integers per point
    assert lumped.normalise(logw)[1] == pytest.approx(math.log(lumped.x.size) + lumped.log_step, rel=1e-14)
    assert lumped.log_step == pytest.approx(math.log(3 * priors_module.MAX_SUPPORT / (lumped.x.size - 1)))


def test_cmp_log_normaliser_refuses_the_normal_limit_with_one_line():
    from marsupial_deploy_ros.planning.priors import cmp_log_normaliser

    with pytest.raises(PlanningError, match=r"^prior: CMP\(lam=1e\+10, nu=1\) mode beyond 1e\+09$"):
        cmp_log_normaliser(1e10, 1.0)
    assert cmp_log_normaliser(4.0, 1.0) == pytest.approx(4.0, rel=1e-14)  # Poisson: log e^lam


def test_a_prior_sharing_another_ones_support_is_that_prior():
    from marsupial_deploy_ros.planning.priors import pmf

    a, b = pmf([1.0, 2.0, 6.0], [0.2, 0.5, 0.3]), pmf([5.0, 9.0], [0.5, 0.5])
    b.draw(np.random.default_rng(0), 10)  # b's own look-up table and distribution are built
    b.dist  # noqa: B018
    b.share_support(a)
    assert b.support()[0].tolist() == [1.0, 2.0, 6.0] and b.support()[1].tolist() == [0.2, 0.5, 0.3]
    assert b.mean() == pytest.approx(0.2 + 1.0 + 1.8)
    assert b.draw(np.random.default_rng(3), 50).tolist() == a.draw(np.random.default_rng(3), 50).tolist()
    assert b.dist.mean() == pytest.approx(3.0)
    assert b.stoploss(np.array([2.0])).tolist() == a.stoploss(np.array([2.0])).tolist()


@pytest.mark.parametrize("start", [0, 1, 2, 3])
def test_cmp_terms_cut_the_same_window_from_windows_starting_anywhere_below_it(start):
    # CMP(13824, 3): mode 24, log-weights above the mode's less 40 nats on 4..52, so its window is 3..53
    # (by hand below) whatever integer the holding window starts at; one starting at 4 cannot hold it.
    from marsupial_deploy_ros.planning.priors import CMPTerms

    logw = _cmp_logw_by_hand(13824.0, 3.0, 0, 90)
    inside = np.flatnonzero(logw > logw[24] - 40.0)
    assert (int(inside[0]), int(inside[-1])) == (4, 52)
    cut = CMPTerms(start, 90).within(13824.0, 3.0)
    assert (cut.lo, cut.hi) == (3, 53) and cut.x.tolist() == list(range(3, 54))
    assert CMPTerms(4, 90).within(13824.0, 3.0) is None


def test_cmp_terms_are_lumped_beyond_max_support_integers():
    from marsupial_deploy_ros.planning.priors import MAX_SUPPORT, CMPTerms

    whole = CMPTerms(7, 7 + MAX_SUPPORT - 1)  # exactly MAX_SUPPORT integers: every one
    assert not whole.lumped and whole.x.size == MAX_SUPPORT and whole.log_step == 0.0
    lumped = CMPTerms(7, 7 + MAX_SUPPORT)  # one more: lumped onto at most MAX_SUPPORT points
    assert lumped.lumped and lumped.x.size <= MAX_SUPPORT
    assert lumped.x[0] == 7 and lumped.x[-1] == 7 + MAX_SUPPORT
    assert lumped.log_step == pytest.approx(math.log(MAX_SUPPORT / (lumped.x.size - 1)))


def test_quantiles_and_draws_of_a_pmf_follow_its_cdf_by_hand():
    from marsupial_deploy_ros.planning.priors import pmf

    prior = pmf([0.0, 1.0, 2.0, 5.0], [0.2, 0.3, 0.1, 0.4])  # CDF 0.2, 0.5, 0.6, 1.0

    def by_hand(u: float) -> float:
        return next(v for v, c in ((0.0, 0.2), (1.0, 0.5), (2.0, 0.6), (5.0, 1.0)) if u < c)

    u = np.random.default_rng(7).random(400)
    assert prior.draw(np.random.default_rng(7), 400).tolist() == [by_hand(x) for x in u]
    assert [prior.ppf(q) for q in (0.1, 0.3, 0.55, 0.9)] == [0.0, 1.0, 2.0, 5.0]


def test_cmp_terms_widen_only_within_max_support_at_its_edge():
    from marsupial_deploy_ros.planning.priors import MAX_SUPPORT, CMPTerms

    width = (MAX_SUPPORT - 2) // 2  # pad = width // 2 + 1: widened width = width + 1 + 2 * pad
    for hi in range(width - 3, width + 3):
        t = CMPTerms(40_000, 40_000 + hi)
        pad = hi // 2 + 1
        wider = t.widened()
        if hi + 1 + 2 * pad > MAX_SUPPORT:
            assert wider is t, hi
        else:
            assert (wider.lo, wider.hi) == (40_000 - pad, 40_000 + hi + pad), hi


def test_an_integer_window_is_normalised_with_the_log_of_its_sum():
    # The unnormalised Poisson weights lam^x / x! over 0..60 sum to e^lam (up to a tail below 1e-40):
    # log Z = lam. A window of 2 (MAX_SUPPORT - 1) + 1 integers is lumped onto every second one, each
    # standing for 2 integers: a flat log-weight gives log Z = log(MAX_SUPPORT) + log 2.
    from scipy import special

    from marsupial_deploy_ros.planning.priors import _integer_window_probs

    lam = 3.0
    x, p, log_z = _integer_window_probs(lambda x: x * math.log(lam) - special.gammaln(x + 1.0), 0, 60)
    assert x.tolist() == list(range(61))
    np.testing.assert_allclose(p, [math.exp(-lam) * lam**k / math.factorial(k) for k in range(61)],
                               rtol=1e-12, atol=1e-300)
    assert log_z == pytest.approx(lam, rel=1e-14)
    hi = 2 * (MAX_SUPPORT - 1)
    x, p, log_z = _integer_window_probs(lambda x: np.zeros_like(x), 0, hi)
    assert x.tolist() == list(range(0, hi + 1, 2))
    np.testing.assert_allclose(p, 1.0 / MAX_SUPPORT, rtol=1e-12)
    assert log_z == pytest.approx(math.log(MAX_SUPPORT) + math.log(2.0), rel=1e-14)


def test_a_cmp_is_refused_exactly_when_its_upper_edge_passes_the_value_limit(monkeypatch):
    # CMP(30, 1) = Poisson(30): by hand, its log-weight falls 40 nats below the mode's (x = 30) first at
    # x = 91. For every limit from the mode to past that edge the prior is refused iff 91 > limit (the
    # upper search steps through 84 = 30 + 54 on its way, a limit it must not stop at).
    logw = [x * math.log(30.0) - math.lgamma(x + 1.0) for x in range(200)]
    edge = next(x for x in range(31, 200) if logw[x] <= logw[30] - 40.0)
    assert edge == 91
    for limit in range(30, 100):
        monkeypatch.setattr(priors_module, "CMP_MAX_SUPPORT_VALUE", float(limit))
        if edge > limit:
            with pytest.raises(PlanningError, match=r"^prior\.nu: CMP\(lam=30, nu=1\) has a tail beyond "):
                prior_from_spec({"family": "cmp", "lam": 30, "nu": 1})
        else:
            assert priors_module.cmp_window(30.0, 1.0)[1] == edge
            assert isinstance(prior_from_spec({"family": "cmp", "lam": 30, "nu": 1}), CMP)


def test_a_cmp_window_far_wider_than_its_first_guess_ends_forty_nats_below_the_mode():
    # CMP(lam, 1e-6) with lam = 1e8^(1e-6): mode floor(lam^(1/nu)) = 99,999,999 and sd ~ sqrt(mode / nu)
    # = 1e7, so the first guess (10 sd, capped at 1e7 integers) is one sd on each side: the window is
    # widened on both sides, then cut where the (concave) log-weight first lies 40 nats below the mode's.
    nu = 1e-6
    lam = math.exp(nu * math.log(1e8))
    mode = math.floor(lam ** (1.0 / nu))
    assert mode == 99_999_999

    def logw(x: int) -> float:
        return x * math.log(lam) - nu * math.lgamma(x + 1.0)

    cut = logw(mode) - 40.0
    lo, hi, _ = priors_module.cmp_window(lam, nu)
    assert logw(lo) <= cut < logw(lo + 1) and logw(hi) <= cut < logw(hi - 1)
    assert 0 < lo < mode - 7 * 10**7 and hi > mode + 10**8
    values = prior_from_spec({"family": "cmp", "lam": lam, "nu": nu}).support()[0]
    assert (values[0], values[-1]) == (lo, hi)


@pytest.mark.parametrize(
    ("lam", "nu"),
    [
        # Poisson(113): the first upper guess 113 + 106 = 219 lies 39.2 nats below the mode, not 40
        (113.0, 1.0),
        # mode ~4.0e7, sd ~ 6.3e6: the lower search's third point, mode - 4e7, lies 39.3 nats below it
        (math.exp(1e-6 * math.log(40_119_266.0)), 1e-6),
    ],
)
def test_a_cmp_window_searched_to_within_a_nat_of_its_cut_ends_below_the_cut(lam, nu):
    # Each edge is the first integer at or below the mode's log-weight less 40 nats (by hand, with
    # lgamma), or 0 when the log-weight never falls that low below the mode.
    def logw(x: int) -> float:
        return x * math.log(lam) - nu * math.lgamma(x + 1.0)

    mode = math.floor(lam ** (1.0 / nu)) if lam > 1 else 0
    cut = logw(mode) - 40.0
    lo, hi, _ = priors_module.cmp_window(lam, nu)
    assert logw(hi) <= cut < logw(hi - 1)
    assert (lo == 0 and logw(0) > cut) or logw(lo) <= cut < logw(lo + 1)


def test_the_upper_cmp_search_stops_past_the_value_limit(monkeypatch):
    # A tail beyond the limit is not searched out: the window ends at the first point tried past it.
    # CMP(30, 1): mode 30, first guess 30 + int(10 sqrt(30)) = 84, 33 nats below the mode (its 40-nat
    # edge is 91); with the limit at 50 the search stops there.
    monkeypatch.setattr(priors_module, "CMP_MAX_SUPPORT_VALUE", 50.0)
    assert priors_module.cmp_window(30.0, 1.0)[:2] == (0, 84)
    monkeypatch.setattr(priors_module, "CMP_MAX_SUPPORT_VALUE", 84.0)  # inclusive: searched on from 84
    assert priors_module.cmp_window(30.0, 1.0)[:2] == (0, 91)


def test_a_window_whose_last_log_weight_is_exactly_the_cut_covers_its_cmp():
    # CMP(1, nu) with nu = 40 / log 20!: the log-weight -nu log x! is 0 at the mode 0 and exactly
    # -40.0 at x = 20 (by hand), so 0..20 is its window and holds it ("at or below the cut"); 0..19
    # does not.
    from marsupial_deploy_ros.planning.priors import CMPTerms

    nu = 40.0 / math.lgamma(21.0)
    assert -nu * math.lgamma(21.0) == -40.0
    assert priors_module.cmp_window(1.0, nu)[:2] == (0, 20)
    for hi, covered in ((20, True), (19, False), (30, True)):
        t = CMPTerms(0, hi)
        assert t.covers(0.0, nu, t.log_weights(0.0, nu)) is covered, hi
    got = CMPTerms(0, 20).within(1.0, nu)
    assert (got.lo, got.hi) == (0, 20)


def test_the_cmp_float_range_limit_is_700_nats_of_mode():
    # log(lam) / nu up to 700 (a mode lam^(1/nu) up to e^700 ~ 1.01e304, in the normal limit) is
    # accepted; just above it, refused.
    log_lam = math.log(1000.0)
    for ratio, ok in ((699.5, True), (700.0, True), (700.01, False), (700.5, False)):
        nu = log_lam / ratio
        assert log_lam / nu == ratio
        spec = {"family": "cmp", "lam": 1000.0, "nu": nu}
        if ok:
            prior = prior_from_spec(spec)
            assert prior.log_normaliser is None
            assert prior.mean() == pytest.approx(math.exp(ratio), rel=1e-9)
        else:
            with pytest.raises(PlanningError, match=r"^prior\.nu: CMP\(lam=1000, nu=.*\) has mode lam\^"):
                prior_from_spec(spec)


def test_a_lower_bound_of_plus_infinity_above_the_upper_one_gives_the_upper_one():
    # numpy clip semantics: hi wins when lo > hi, an infinite lo too; both bounds at one infinity
    # give that infinity.
    for prior in (PMF, normal(1.0, 2.0)):
        assert float(prior.expect_clip(INF, 3.0)) == 3.0
        assert float(prior.expect_clip(INF, -INF)) == -INF
        assert float(prior.expect_clip(INF, INF)) == INF


def test_spec_keys_are_compared_by_value():
    # keys read from JSON or built at run time are other string objects than the literal "family"
    import json

    assert prior_from_spec(json.loads('{"family": "poisson", "lam": 2}')).to_spec() == poisson(2.0).to_spec()
    key = "".join(["fam", "ily"])
    assert prior_from_spec({key: "cmp", "lam": 2.0, "nu": 1.5}).to_spec() == cmp(2.0, 1.5).to_spec()


def test_a_cmp_window_below_a_rate_of_one_is_cut_at_the_log_weight_of_zero():
    # lam < 1: the mode is 0 (log-weight 0), so the cut is -40. CMP(0.3, 0.3) by hand: its log-weight
    # x log 0.3 - 0.3 log x! is above -40 up to 21 and at 22 between -40 + log 0.3 and -40.
    from marsupial_deploy_ros.planning.priors import CMPTerms

    logw = _cmp_logw_by_hand(0.3, 0.3, 0, 60)
    assert logw[21] > -40.0 and -40.0 + math.log(0.3) < logw[22] <= -40.0
    cut = CMPTerms(0, 400).within(0.3, 0.3)
    assert (cut.lo, cut.hi) == (0, 22) == priors_module.cmp_window(0.3, 0.3)[:2]
    for hi, covered in ((22, True), (21, False)):
        t = CMPTerms(0, hi)
        assert t.covers(math.log(0.3), 0.3, t.log_weights(math.log(0.3), 0.3)) is covered, hi


@pytest.mark.parametrize("lam", [300.0, 5e5, 1e7])
def test_a_poisson_support_is_cut_where_each_tail_reaches_tail_eps(lam):
    # The first kept value is the first whose cumulative mass reaches TAIL_EPS = 1e-15 (scipy's exact
    # Poisson, 1% apart for the window's own sums), the last the last whose upper tail does.
    values = poisson(lam).support()[0]
    exact = stats.poisson(lam)
    assert exact.cdf(values[0] - 1) < 1.01e-15 and exact.cdf(values[0]) > 0.99e-15
    assert exact.sf(values[-1]) < 1.01e-15 and exact.sf(values[-1] - 1) > 0.99e-15


def test_a_huge_integer_in_a_list_of_values_is_quoted_briefly():
    from marsupial_deploy_ros.planning.priors import MAX_VALUE, prior_from_spec

    too_big = message(prior_from_spec, {"family": "histogram", "values": [1, 10**80]})
    assert too_big == f"prior.values[1]: must be <= {MAX_VALUE:g}, got {BIG}"
    negative = message(prior_from_spec, {"family": "pmf", "support": [-(10**80)], "probs": [1.0]})
    assert negative == f"prior.support[0]: must be >= 0, got {NEG}"


def test_vector_draws_are_the_inverse_cdf_of_each_draw_alone():
    # the bucket table serves a draw in a bucket without a CDF step; a bucket holding a step (here
    # most: fifty steps) is searched, so every vector draw equals the exact inverse CDF of its u
    prior = pmf(list(range(50)), [0.02] * 50)
    vector = prior.draw(np.random.default_rng(7), 4000)
    one_rng = np.random.default_rng(7)
    alone = np.array([prior.draw(one_rng) for _ in range(4000)])
    assert np.array_equal(vector, alone)


def test_normals_are_equal_only_with_equal_parameters():
    assert normal(1.0, 2.0) == normal(1.0, 2.0)
    assert normal(1.0, 2.0) != normal(1.0, 3.0) and normal(1.0, 2.0) != normal(0.0, 2.0)
    assert normal(1.0, 2.0) != poisson(1.0)
