"""Pins of the uncertain priors: conjugate updates worked by hand (sequential Normal-Gamma updates,
Gamma and Dirichlet counts), worlds against the same random stream drawn here, windows and stoploss
grids against scipy.stats, the spec checks at their boundaries, the memo's capacity and recency, and
which values each carrier's posterior is conditioned on."""

from __future__ import annotations

import math
import pickle
from collections import OrderedDict

import numpy as np
import pytest
from scipy import integrate, special, stats

from marsupial_deploy_ros.planning import learning
from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError, brief
from marsupial_deploy_ros.planning.learning import (
    NG_BINS,
    CMPRefit,
    DirichletPmf,
    NormalGamma,
    PoissonGamma,
    UncertainPrior,
    check_learning,
    dirichlet,
    is_uncertain,
    nb_stoploss_grid,
    normal_gamma,
    planning_priors,
    poisson_gamma,
    poisson_gamma_reach,
    posterior_knots,
    posterior_prior,
    refit_cmp,
    seen_values,
    uncertain_from_spec,
)
from marsupial_deploy_ros.planning.priors import (
    CMP,
    LOG_LAM_BOUNDS,
    LOG_NU_BOUNDS,
    MAX_SUPPORT,
    Pmf,
    Poisson,
    prior_from_spec,
)
from marsupial_deploy_ros.planning.problem import Problem, StageState
from marsupial_deploy_ros.planning.ssap import stoploss_knots

EPS = 1e-15 / 10  # the tail mass a Poisson-Gamma support leaves out on each side


# -- the memo ---------------------------------------------------------------------------------------


def test_memo_keeps_the_most_recent_posteriors(monkeypatch):
    monkeypatch.setattr(learning, "_MEMO", OrderedDict())
    first = poisson_gamma(1.0, 1.0)
    post = first.posterior([2])  # (3, 2), through the posterior's own memo look-up
    rest = [poisson_gamma(1.0 + k, 1.0) for k in range(1, learning.MEMO_SIZE - 1)]
    assert len(learning._MEMO) == learning.MEMO_SIZE
    # full: every entry is still the same object
    assert poisson_gamma(1.0, 1.0) is first and first.posterior([2]) is post
    assert poisson_gamma(2.0, 1.0) is rest[0]
    # one more: the least recently used (rest[1]) goes, the ones just touched stay
    newest = poisson_gamma(0.5, 1.0)
    assert len(learning._MEMO) == learning.MEMO_SIZE
    assert poisson_gamma(0.5, 1.0) is newest
    assert (
        poisson_gamma(1.0, 1.0) is first
        and first.posterior([2]) is post
        and poisson_gamma(2.0, 1.0) is rest[0]
    )
    again = poisson_gamma(3.0, 1.0)
    assert again is not rest[1] and again == rest[1]
    assert poisson_gamma(4.0, 1.0) is not rest[2]  # evicted by `again`


# -- values a posterior learns from -----------------------------------------------------------------


def test_values_of_every_shape():
    prior = poisson_gamma(2.0, 1.0)
    want = prior.posterior([1, 4, 0])
    assert (want.shape, want.rate) == (7.0, 4.0)
    assert prior.posterior(v for v in (1, 4, 0)) is want  # a generator
    assert prior.posterior(np.array([[1, np.nan], [4, 0]])) is want  # any array, NaN dropped
    assert prior.posterior((0,)).rate == 2.0  # zero is a value
    assert prior.posterior([np.nan, np.nan]) is prior
    for bad in ([1, -1], [np.inf], [-np.inf, 2], [-1e-300]):
        with pytest.raises(PlanningError, match=r"^observed: learning needs finite values >= 0$"):
            prior.posterior(bad)
    with pytest.raises(PlanningError, match=r"^observed: learning needs finite values >= 0$"):
        normal_gamma(3.0, 1.0).posterior([2.0, -0.5])


def test_equality_and_hash_are_by_state():
    a = PoissonGamma(8.0, 2.0)  # built directly: not the memoised object
    b = poisson_gamma(8.0, 2.0)
    assert a is not b and a == b and hash(a) == hash(b) == hash(("poisson_gamma", 8.0, 2.0))
    assert a != PoissonGamma(8.0, 2.5) and a != PoissonGamma(8.5, 2.0)
    assert a != Poisson(4.0) and a != 3 and a != ("poisson_gamma", 8.0, 2.0)
    assert dirichlet([0, 1], [1, 1]) != PoissonGamma(8.0, 2.0)
    assert is_uncertain(a) and not is_uncertain(Poisson(4.0)) and not is_uncertain(None)


def test_the_base_class_names_what_a_family_provides():
    class Bare(UncertainPrior):
        def __init__(self) -> None:
            super().__init__(np.array([1.0]), np.array([1.0]))

    bare = Bare()
    with pytest.raises(NotImplementedError):
        bare.state  # noqa: B018
    with pytest.raises(NotImplementedError):
        bare.posterior([1])
    with pytest.raises(NotImplementedError):
        bare.sample_world(np.random.default_rng(0))


# -- Poisson-Gamma ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("shape", "rate"),
    [(8.0, 2.0), (1e4, 1.0), (0.01, 0.001), (0.7, 0.05), (3.0, 30.0), (5e5, 40.0)],
)
def test_poisson_gamma_support_is_the_smallest_window(shape, rate):
    """The support is lo..hi with P(X > hi) <= EPS < P(X > hi - 1) and, when lo > 0,
    P(X < lo) <= EPS < P(X < lo + 1): each tail as long as it may be, no longer."""
    prior = poisson_gamma(shape, rate)
    v, p = prior.support()
    ref = stats.nbinom(shape, rate / (rate + 1.0))
    lo, hi = int(v[0]), int(v[-1])
    assert v.tolist() == list(range(lo, hi + 1))
    assert ref.sf(hi) <= EPS * (1 + 1e-9) and ref.sf(hi - 1) > EPS * (1 - 1e-9)
    if lo > 0:
        assert ref.cdf(lo - 1) <= EPS * (1 + 1e-9) and ref.cdf(lo) > EPS * (1 - 1e-9)
    np.testing.assert_allclose(p, ref.pmf(v) / ref.pmf(v).sum(), rtol=1e-7, atol=1e-14)
    assert p.sum() == pytest.approx(1.0, abs=1e-14)


def test_a_heavy_tailed_poisson_gamma_window_reaches_far_beyond_its_first_guess():
    """The spec's corner shape 1e-3, rate 1e-9: the upper tail holds more than EPS some 80 times beyond
    the first guess mean + 10 sd + 40, where the window's end is found by doubling and bisection (the
    support then lumped onto MAX_SUPPORT points)."""
    shape, rate = 1e-3, 1e-9
    p = rate / (rate + 1.0)
    guess = math.ceil(shape * (1 - p) / p + 10 * math.sqrt(shape * (1 - p)) / p + 40)
    v, _ = poisson_gamma(shape, rate).support()
    ref = stats.nbinom(shape, p)
    assert v[0] == 0 and v.size == MAX_SUPPORT and v[-1] > 80 * guess
    assert ref.sf(v[-1]) <= EPS * (1 + 1e-9) and ref.sf(v[-1] / 2) > EPS


def test_poisson_gamma_support_from_zero_when_the_guess_reaches_it():
    """The left edge is searched only when mean - 10 sd - 40 > 0; below that the support starts at 0
    (here P(0) ~ 6e-22, kept with its own probability)."""
    v, p = poisson_gamma(1e3, 20.0).support()
    assert v[0] == 0.0 and v[1] == 1.0
    assert p[0] == pytest.approx(stats.nbinom(1e3, 20 / 21).pmf(0), rel=1e-9)


def test_poisson_gamma_wide_support_is_lumped():
    prior = poisson_gamma(1e4, 0.01)  # mean 1e6, sd ~ 1e4: a window of ~2e5 integers
    v, p = prior.support()
    assert v.size <= MAX_SUPPORT and v.size > MAX_SUPPORT - 10
    assert np.all(v == np.round(v)) and np.all(np.diff(v) > 1)
    ref = stats.nbinom(1e4, 0.01 / 1.01)
    assert ref.sf(v[-1]) <= EPS * 1.01 and ref.cdf(v[0] - 1) <= EPS * 1.01
    assert prior.mean() == pytest.approx(1e6, rel=1e-6)
    sd = math.sqrt(1e4 * 1.01) / 0.01
    assert float(np.sqrt(np.dot((v - 1e6) ** 2, p))) == pytest.approx(sd, rel=1e-3)


@pytest.mark.parametrize(
    "rate",
    # windows of 65,535 to 65,539 integers (hi - lo + 1) around MAX_SUPPORT = 65,536, for shape 1e4
    [
        0.025413673370506994,
        0.025413226924038877,
        0.025413003703745878,
        0.025412334054630916,
        0.02541211084218055,
    ],
)
def test_poisson_gamma_support_never_exceeds_max_support(rate):
    v = poisson_gamma(1e4, rate).support()[0]
    width = int(v[-1] - v[0]) + 1  # the window's ends are kept exactly, lumped or not
    assert v.size <= MAX_SUPPORT
    if width <= MAX_SUPPORT:
        assert v.size == width and np.all(np.diff(v) == 1)
    else:
        assert np.all(v == np.round(v)) and np.any(np.diff(v) > 1)
    ref = stats.nbinom(1e4, rate / (rate + 1.0))
    assert ref.sf(v[-1]) <= EPS * 1.01 and ref.cdf(v[0] - 1) <= EPS * 1.01


def test_poisson_gamma_window_from_zero_to_max_support_is_lumped():
    """lo..hi = 0..MAX_SUPPORT holds one integer more than MAX_SUPPORT: lumped onto at most MAX_SUPPORT
    of them, its ends kept (the rate is where the upper end is exactly MAX_SUPPORT, for shape 1)."""
    rate = 0.0005623104546761651
    v, p = poisson_gamma(1.0, rate).support()
    assert (v[0], v[-1]) == (0.0, float(MAX_SUPPORT))
    assert v.size <= MAX_SUPPORT and np.any(np.diff(v) > 1)
    ref = stats.nbinom(1.0, rate / (rate + 1.0))
    assert ref.sf(v[-1]) <= EPS * (1 + 1e-9) and ref.sf(v[-1] - 1) > EPS * (1 - 1e-9)
    assert float(np.dot(v, p)) == pytest.approx(1.0 / rate, rel=1e-4)


def test_poisson_gamma_lazy_attributes_and_copies():
    prior = PoissonGamma(6.0, 1.5)
    assert not hasattr(prior, "no_such_attribute")
    with pytest.raises(AttributeError):
        prior._nothing  # noqa: B018
    assert "_values" not in prior.__dict__
    dist = prior.dist
    assert float(dist.mean()) == pytest.approx(4.0, rel=1e-12) and float(dist.var()) == pytest.approx(
        4.0 * 2.5 / 1.5, rel=1e-12
    )
    assert prior.mean() == pytest.approx(4.0, rel=1e-12)  # builds the support, keeps dist
    assert prior.dist is dist
    copy = pickle.loads(pickle.dumps(prior))
    assert copy == prior and np.array_equal(copy.support()[1], prior.support()[1])
    assert prior.to_spec() == {"family": "poisson_gamma", "shape": 6.0, "rate": 1.5}


def test_poisson_gamma_world_is_a_gamma_draw():
    prior = poisson_gamma(3.0, 0.5)
    for seed in range(5):
        world = prior.sample_world(np.random.default_rng(seed))
        assert type(world) is Poisson
        assert world.lam == np.random.default_rng(seed).gamma(3.0, 2.0)
    tiny = poisson_gamma(0.05, 1.0)  # some draws underflow below 1e-12
    lams = [tiny.sample_world(np.random.default_rng(s)).lam for s in range(20)]
    draws = [np.random.default_rng(s).gamma(0.05, 1.0) for s in range(20)]
    assert lams == [max(d, 1e-12) for d in draws]
    assert 1e-12 in lams and any(d > 1e-12 for d in draws)


def test_poisson_gamma_posterior_limits():
    # the predictive mean may reach 1e7 exactly
    edge = poisson_gamma(1e7, 1.0).posterior([1e7])
    assert (edge.shape, edge.rate) == (2e7, 2.0)
    with pytest.raises(PlanningError, match=r"^prior: mean shape/rate must be <= 1e\+07, got 1\.5e\+07$"):
        poisson_gamma(1e7, 1.0).posterior([2e7])
    # shape and rate up to 1e12
    ok = poisson_gamma(1e12 - 3.0, 2e5).posterior([3])
    assert ok.shape == 1e12
    with pytest.raises(PlanningError, match=r"^prior: shape and rate must be within \[1e-09, 1e12\]$"):
        poisson_gamma(1e12 - 3.0, 2e5).posterior([3, 0.0, 1])
    with pytest.raises(PlanningError, match=r"^prior: shape and rate must be within"):
        poisson_gamma(1.0, 1e12 - 0.5).posterior([0])
    assert poisson_gamma(1.0, 1e12 - 1.0).posterior([0]).rate == 1e12
    with pytest.raises(PlanningError, match=r"^observed: a poisson_gamma prior learns from integer counts$"):
        poisson_gamma(1.0, 1.0).posterior([1, 2.5])


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        ({"shape": 1e7 * 2.0 + 1.0, "rate": 2.0}, r"^prior: mean shape/rate must be <= 1e\+07"),
        ({"shape": 1e12 + 1.0, "rate": 2e5}, r"^prior: shape and rate must be within \[1e-09, 1e12\]"),
        ({"shape": 1e-3, "rate": 1e12 + 1.0}, r"^prior: shape and rate must be within"),
        ({"shape": 1e-3, "rate": 5e-10}, r"^prior: shape and rate must be within"),
        ({"shape": -1.0, "rate": 1.0}, r"^prior\.shape: must be > 0"),
        ({"shape": 1.0, "rate": 0.0}, r"^prior\.rate: must be > 0"),
    ],
)
def test_poisson_gamma_spec_limits(spec, match):
    with pytest.raises(PlanningError, match=match):
        uncertain_from_spec({"family": "poisson_gamma", **spec})


def test_poisson_gamma_shape_below_its_limit_is_refused():
    for shape in (9.99e-10, 1e-300):
        with pytest.raises(PlanningError, match=r"^prior: shape and rate must be within \[1e-09, 1e12\]$"):
            uncertain_from_spec({"family": "poisson_gamma", "shape": shape, "rate": 1.0})
    assert poisson_gamma(1e-9, 1e-9).shape == 1e-9


def test_poisson_gamma_spec_at_its_limits():
    for shape, rate in [(2e7, 2.0), (1e12, 2e5), (1e-3, 1e12), (1e-3, 1e-9), (0.5, 0.5), (1e-9, 1.0)]:
        prior = uncertain_from_spec({"family": "POISSON_GAMMA", "shape": shape, "rate": rate})
        assert (prior.shape, prior.rate) == (shape, rate)
    with pytest.raises(
        PlanningError, match=r"^x\.lam: unknown field for family poisson_gamma \(fields: shape, rate\)$"
    ):
        uncertain_from_spec({"family": "poisson_gamma", "shape": 1, "rate": 1, "lam": 1}, "x")


def test_poisson_gamma_reach_is_the_predictive_of_the_sum():
    prior = poisson_gamma(8.0, 2.0)
    for count, sds in [(3, 6.0), (1, 6.0), (10, 2.0), (0, 6.0)]:
        # the sum of `count` values: NB(shape, rate / (rate + count)), its mean and sd from scipy
        if count:
            ref = stats.nbinom(8.0, 2.0 / (2.0 + count))
            top = math.ceil(ref.mean() + sds * ref.std() + 10.0)
        else:
            top = 10
        assert poisson_gamma_reach(prior, count, sds) == range(top + 1)
    assert poisson_gamma_reach(prior, 3) == poisson_gamma_reach(prior, 3, 6.0)


def test_nb_stoploss_grid_against_scipy():
    shapes, rates = [8.0, 30.0, 20.0], [2.0, 3.0, 4.0]
    x, stop = nb_stoploss_grid(shapes, rates)
    ends = [a / b + 10 * math.sqrt(a * (b + 1)) / b for a, b in zip(shapes, rates, strict=True)]
    assert x.tolist() == list(range(math.ceil(max(ends) + 40.0) + 1))
    assert stop.shape == (3, x.size)
    for i, (a, b) in enumerate(zip(shapes, rates, strict=True)):
        ref = stats.nbinom(a, b / (b + 1.0))
        k = np.arange(0, 2000)
        pk = ref.pmf(k)
        for t in (0, 1, 3, 7, 20, int(x[-1]) - 1, int(x[-1])):
            want = float(np.dot(np.maximum(k - t, 0), pk))
            assert stop[i, t] == pytest.approx(want, rel=1e-9, abs=1e-12)
    assert stop[:, -1].tolist() == [0.0, 0.0, 0.0]
    # a heavy tail (mass beyond the grid) or a grid beyond MAX_SUPPORT: no grid
    assert nb_stoploss_grid([0.01], [0.001]) is None
    assert nb_stoploss_grid([1e6], [0.1]) is None


def test_posterior_knots_mix_lazy_and_built_priors():
    lazy, built = PoissonGamma(11.0, 3.0), PoissonGamma(5.0, 2.0)
    built.support()
    pmf = Pmf([0.0, 2.0, 5.0], [0.2, 0.5, 0.3])
    knots = posterior_knots([lazy, pmf, built])
    x, stop = nb_stoploss_grid([11.0], [3.0])  # the grid of the lazy ones only
    assert np.array_equal(knots[0][0], x) and np.array_equal(knots[0][1], stop[0])
    for i, prior in ((1, pmf), (2, built)):
        want = stoploss_knots(prior)
        assert np.array_equal(knots[i][0], want[0]) and np.array_equal(knots[i][1], want[1])
    assert "_values" not in lazy.__dict__
    # with no grid for the lazy ones (a heavy tail among them), each uses its own support
    other, heavy = PoissonGamma(11.0, 3.0), PoissonGamma(0.01, 0.001)
    knots = posterior_knots([other, heavy])
    for i, prior in ((0, other), (1, heavy)):
        want = stoploss_knots(prior)
        assert np.array_equal(knots[i][0], want[0]) and np.array_equal(knots[i][1], want[1])


# -- Dirichlet --------------------------------------------------------------------------------------


def test_dirichlet_sorts_its_atoms():
    prior = DirichletPmf([5.0, 0.0, 2.0], [3.0, 1.0, 2.0])
    assert prior.atoms == (0.0, 2.0, 5.0) and prior.concentration == (1.0, 2.0, 3.0)
    v, p = prior.support()
    assert v.tolist() == [0.0, 2.0, 5.0] and p.tolist() == pytest.approx([1 / 6, 2 / 6, 3 / 6], rel=1e-15)
    post = prior.posterior([5, 9, 5, 1])
    # counts added atom by atom; 9 and 1 are new atoms with their counts
    assert post.atoms == (0.0, 1.0, 2.0, 5.0, 9.0) and post.concentration == (1.0, 1.0, 2.0, 5.0, 1.0)
    assert post is prior.posterior([1, 5, 9, 5]) is dirichlet([0, 1, 2, 5, 9], [1, 1, 2, 5, 1])
    assert prior.posterior([]) is prior


def test_dirichlet_world_is_a_dirichlet_draw():
    prior = dirichlet([0.0, 3.0, 8.0], [0.5, 2.0, 1.0])
    for seed in range(4):
        world = prior.sample_world(np.random.default_rng(seed))
        want = np.random.default_rng(seed).dirichlet([0.5, 2.0, 1.0])
        v, p = world.support()
        assert v.tolist() == [0.0, 3.0, 8.0] and p == pytest.approx(want, rel=1e-12)
    # tiny concentrations: atoms drawn with probability 0 are left out of the world
    sparse = dirichlet([1.0, 2.0, 3.0, 4.0], [1e-3, 1e-3, 1e-3, 1e-3])
    for seed in range(10):
        want = np.random.default_rng(seed).dirichlet([1e-3] * 4)
        world = sparse.sample_world(np.random.default_rng(seed))
        keep = want > 0
        spec = world.to_spec()
        assert spec["support"] == [v for v, k in zip([1.0, 2.0, 3.0, 4.0], keep, strict=True) if k]
        assert spec["probs"] == pytest.approx(list(want[keep] / want[keep].sum()), rel=1e-12)


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        (
            {"support": [0, 1], "concentration": [1, 1], "weight": 2},
            r"^prior\.weight: not used with concentration",
        ),
        (
            {"support": [0, 1], "concentration": [1, 1, 1]},
            r"^prior\.concentration: has 3 entries but support has 2",
        ),
        ({"support": [0, 1], "concentration": [1, 0]}, r"^prior\.concentration: every entry must be > 0"),
        ({"support": [0, 1], "probs": [0.5, 0.5]}, r"^prior\.weight: missing"),
        ({"values": [1, 2]}, r"^prior\.weight: missing"),
        ({"support": [0, 1], "probs": [0.5, 0.5], "weight": 0}, r"^prior\.weight: must be > 0"),
        ({"values": [1, 2], "weight": 5e-324}, r"^prior\.weight: must be >= 1e-09, got 5e-324$"),
        (
            {"support": [0, 1], "probs": [0.5, 0.5], "weight": 9.999999999999999e-10},
            r"^prior\.weight: must be >= 1e-09",
        ),
        ({"support": [0, 1], "probs": [1.0], "weight": 2}, r"^prior\.probs: has 1 entries but support has 2"),
        (
            {"support": [0, 1], "probs": [0.5, 0.5 + 2e-6], "weight": 2},
            r"^prior\.probs: must sum to 1, got 1\.000002",
        ),
        (
            {"support": [0, 1], "probs": [0.5, 0.5 - 2e-6], "weight": 2},
            r"^prior\.probs: must sum to 1, got 0\.999998",
        ),
        (
            {"support": [0, 1], "concentration": [1, 1], "probs": [0.5, 0.5]},
            r"^prior: a dirichlet prior needs",
        ),
        ({"values": [1], "support": [1], "weight": 1}, r"^prior: a dirichlet prior needs"),
        ({"support": [2, 2], "probs": [0.5, 0.5], "weight": 1}, r"^prior\.support: values must be distinct"),
        ({"support": [0, 1e12 + 1e5], "concentration": [1, 1]}, r"^prior\.support\[1\]: must be <= 1e\+12"),
        ({"values": [1, 2], "weight": 1, "x": 1}, r"^prior\.x: unknown field for family dirichlet"),
    ],
)
def test_dirichlet_spec_errors(spec, match):
    with pytest.raises(PlanningError, match=match):
        uncertain_from_spec({"family": "dirichlet", **spec})


def test_dirichlet_weight_may_be_its_lower_limit():
    # 1e-9 (poisson_gamma's lowest shape and rate) is the smallest weight: its predictive is still the pmf
    a = uncertain_from_spec({"family": "dirichlet", "values": [1, 2, 2, 5], "weight": 1e-9})
    assert a.concentration == pytest.approx((0.25e-9, 0.5e-9, 0.25e-9), rel=1e-12)
    values, probs = a.support()
    assert values.tolist() == [1.0, 2.0, 5.0]
    assert probs.tolist() == pytest.approx([0.25, 0.5, 0.25], rel=1e-12)


def test_dirichlet_spec_forms():
    # probs within 1e-6 of summing to 1 are renormalised; zero-probability atoms are dropped
    a = uncertain_from_spec(
        {"family": "dirichlet", "support": [4, 0, 1], "probs": [0.5, 0.0, 0.5 + 5e-7], "weight": 4}
    )
    assert a.atoms == (1.0, 4.0)
    assert a.concentration == pytest.approx((4 * (0.5 + 5e-7) / (1 + 5e-7), 4 * 0.5 / (1 + 5e-7)), rel=1e-12)
    b = uncertain_from_spec({"family": "dirichlet", "values": [3, 0, 3, 3], "weight": 2})
    assert b.atoms == (0.0, 3.0) and b.concentration == (0.5, 1.5)
    c = uncertain_from_spec({"family": "dirichlet", "support": [1e12, 0], "concentration": [1, 3]})
    assert c.atoms == (0.0, 1e12) and c.concentration == (3.0, 1.0)
    assert c is dirichlet([0, 1e12], [3, 1])


# -- CMP refit --------------------------------------------------------------------------------------


def _moments(prior):
    v, p = prior.support()
    return float(np.dot(v, p)), float(np.dot(special.gammaln(v + 1.0), p))


@pytest.mark.parametrize(
    ("lam", "nu", "weight", "observed"),
    [
        (3.0, 0.7, 10.0, [(8.0, 1), (9.0, 2), (12.0, 1), (15.0, 1)]),
        (2.0, 1.0, 0.5, [(0.0, 3), (1.0, 2), (4.0, 1)]),
        (20.0, 1.5, 3.0, [(5.0, 4), (7.0, 1), (6.0, 2)]),
        (0.5, 1.0, 1.0, [(0.0, 5), (1.0, 2)]),  # lam well below 1
    ],
)
def test_refit_equates_the_pooled_sufficient_statistics(lam, nu, weight, observed):
    start = CMP(lam, nu)
    fit = refit_cmp(start, weight, observed)
    m0 = _moments(start)
    n = sum(k for _, k in observed)
    t1 = (weight * m0[0] + sum(v * k for v, k in observed)) / (weight + n)
    t2 = (weight * m0[1] + sum(math.lgamma(v + 1.0) * k for v, k in observed)) / (weight + n)
    m = _moments(fit)
    assert abs(m[0] - t1) < 1e-8 and abs(m[1] - t2) < 1e-8
    assert refit_cmp(start, weight, []) is start


def test_refit_stays_in_its_box():
    # values far more regular than any CMP with nu <= 5 allows: the fit stops at the box
    start = CMP(3.0, 1.0)
    fit = refit_cmp(start, 1e-3, [(4.0, 200)])
    assert 1e-2 <= fit.nu <= 5.0
    assert 999.0 < fit.lam <= 1e3  # the fit rides the edge lam = 1e3
    assert fit.nu > 4.0
    assert fit.mean() == pytest.approx(4.0, abs=0.3)


def test_cmp_refit_observed_and_spec():
    prior = uncertain_from_spec({"family": "cmp_refit", "lam": 3, "nu": 0.7})
    assert prior.weight == 1.0 and prior.observed == () and prior.fit is prior.start
    assert prior.sample_world(np.random.default_rng(0)) is prior.fit
    assert prior.to_spec() == {"family": "cmp_refit", "lam": 3.0, "nu": 0.7, "weight": 1.0}
    post = prior.posterior([4, 2, 4]).posterior([np.nan, 2, 7])
    assert post.observed == ((2.0, 2), (4.0, 2), (7.0, 1))
    assert post.to_spec()["observed"] == [[2.0, 2], [4.0, 2], [7.0, 1]]
    assert post.state == ("cmp_refit", 3.0, 0.7, 1.0, ((2.0, 2), (4.0, 2), (7.0, 1)))
    assert post is prior.posterior([7, 4, 2, 2, 4])
    assert post.sample_world(np.random.default_rng(0)) is post.fit
    assert prior.posterior([]) is prior
    with pytest.raises(PlanningError, match=r"^observed: a cmp_refit prior learns from integer counts$"):
        prior.posterior([1.5])
    # duplicate values in a spec are merged, in value order
    spec = {"family": "cmp_refit", "lam": 3, "nu": 0.7, "observed": [[4, 1], [2, 2], [4, 1], [7, 1.0]]}
    assert uncertain_from_spec(spec) is post
    assert uncertain_from_spec({**spec, "observed": [[0, 1]], "weight": 2.5}).observed == ((0.0, 1),)
    v, p = post.support()
    fv, fp = post.fit.support()
    assert np.array_equal(v, fv)
    np.testing.assert_allclose(p, fp, rtol=1e-14, atol=0)


@pytest.mark.parametrize(
    "observed",
    [
        "4,1",
        {"4": 1},
        5,
        [[4, 1], "4,1"],
        [[4, 1], {"a": 1}],
        [[4, 1], [4]],
        [[4, 1, 1]],
        [[True, 1]],
        [[4, False]],
        [["4", 1]],
        [[math.inf, 1]],
        [[math.nan, 1]],
        [[-1, 1]],
        [[2.5, 1]],
        [[4, 0]],
        [[4, 1.5]],
        [[4, -1]],
        [(4, 1), 3],
    ],
)
def test_cmp_refit_bad_observed(observed):
    spec = {"family": "cmp_refit", "lam": 3, "nu": 0.7, "observed": observed}
    with pytest.raises(PlanningError, match=r"^prior\.observed(\[\d\])?: must be"):
        uncertain_from_spec(spec)


def test_cmp_refit_bad_observed_names_the_entry():
    spec = {"family": "cmp_refit", "lam": 3, "nu": 0.7, "observed": [[4, 1], [2, 0]]}
    with pytest.raises(PlanningError, match=r"^prior\.observed\[1\]: must be \[value, count\]"):
        uncertain_from_spec(spec)
    with pytest.raises(PlanningError, match=r"^prior\.observed: must be a list of \[value, count\] pairs$"):
        uncertain_from_spec({**spec, "observed": "x"})
    with pytest.raises(PlanningError, match=r"^prior\.lam: must be > 0"):
        uncertain_from_spec({"family": "cmp_refit", "lam": 0, "nu": 0.7})
    with pytest.raises(PlanningError, match=r"^prior\.nu: missing"):
        uncertain_from_spec({"family": "cmp_refit", "lam": 2})
    with pytest.raises(PlanningError, match=r"^prior\.weight: must be > 0"):
        uncertain_from_spec({"family": "cmp_refit", "lam": 2, "nu": 1, "weight": 0})


# -- Normal-Gamma -----------------------------------------------------------------------------------


def _sequential_hyper(mean, var, weight, xs):
    """The Normal-Gamma posterior by one conjugate update per value (mu, kappa, alpha, beta)."""
    mu, kappa, alpha = mean, weight, (weight + 1.0) / 2.0
    beta = alpha * var
    for x in xs:
        beta += kappa * (x - mu) ** 2 / (2.0 * (kappa + 1.0))
        mu = (kappa * mu + x) / (kappa + 1.0)
        kappa += 1.0
        alpha += 0.5
    return mu, kappa, alpha, beta


@pytest.mark.parametrize(
    ("mean", "var", "weight", "xs"),
    [
        (210.0, 210.0, 1.0, [400.0, 310.0, 520.0]),
        (5.0, 30.0, 2.5, [0.0, 1.0, 9.0, 4.0]),
        (3.0, 2.0, 0.5, [3.0, 3.0, 3.0]),  # no spread among the values
        (0.0, 1.0, 1.0, []),
    ],
)
def test_normal_gamma_hyper_equals_sequential_updates(mean, var, weight, xs):
    post = normal_gamma(mean, var, weight).posterior(xs)
    assert post.hyper == pytest.approx(_sequential_hyper(mean, var, weight, xs), rel=1e-12, abs=1e-12)


def test_normal_gamma_predictive_bins():
    """NG_BINS atoms of equal probability, each the conditional mean of its bin of the truncated
    Student-t predictive (df 2 alpha, loc mu, scale sqrt(beta (kappa + 1) / (alpha kappa)))."""
    post = normal_gamma(6.0, 40.0, 1.5).posterior([1.0, 12.0, 3.0])
    mu, kappa, alpha, beta = _sequential_hyper(6.0, 40.0, 1.5, [1.0, 12.0, 3.0])
    df, scale = 2 * alpha, math.sqrt(beta * (kappa + 1) / (alpha * kappa))
    t = stats.t(df)
    f0 = t.cdf(-mu / scale)
    v, p = post.support()
    assert v.size == NG_BINS == 512 and np.all(p == 1.0 / NG_BINS)
    mass = (1 - f0) / NG_BINS
    for k in (0, 1, 200, 510, 511):
        a = -mu / scale if k == 0 else t.ppf(f0 + (1 - f0) * k / NG_BINS)
        b = np.inf if k == NG_BINS - 1 else t.ppf(f0 + (1 - f0) * (k + 1) / NG_BINS)
        z = integrate.quad(lambda s: s * t.pdf(s), a, b, epsabs=1e-13, epsrel=1e-11)[0] / mass
        assert v[k] == pytest.approx(mu + scale * z, rel=1e-8, abs=1e-9)
    assert v[0] >= 0 and np.all(np.diff(v) > 0)


def test_normal_gamma_world_is_a_posterior_draw():
    post = normal_gamma(20.0, 16.0, 2.0).posterior([25.0, 30.0])
    mu_n, kappa, alpha, beta = post.hyper
    for seed in range(3):
        world = post.sample_world(np.random.default_rng(seed))
        rng = np.random.default_rng(seed)
        tau = rng.gamma(alpha, 1.0 / beta)
        mu = rng.normal(mu_n, 1.0 / math.sqrt(kappa * tau))
        sd = 1 / math.sqrt(tau)
        v = np.arange(max(0, math.floor(mu - 10 * sd)), max(1, math.ceil(mu + 10 * sd)) + 1, dtype=float)
        w = stats.norm.pdf(v, mu, sd)
        got_v, got_p = world.support()
        assert np.array_equal(got_v, v) and got_p == pytest.approx(w / w.sum(), rel=1e-9, abs=1e-300)
    # far from 0 with a small spread: the integers around the mean
    far = normal_gamma(1e5, 100.0, 50.0).posterior([1e5 + 3, 1e5 - 2]).sample_world(np.random.default_rng(0))
    fv = far.support()[0]
    assert fv[0] > 9e4 and np.all(np.diff(fv) == 1.0) and fv.size < 1000
    # near zero the grid starts at 0 and has at least the points 0 and 1
    small = normal_gamma(0.0, 1e-6, 1.0).sample_world(np.random.default_rng(1))
    assert small.to_spec()["support"] == [0.0, 1.0] and small.support()[0].tolist() == [0.0]


def test_normal_gamma_wide_world_is_lumped():
    prior = normal_gamma(1e5, 1e8, 1.0)
    world = prior.sample_world(np.random.default_rng(2))
    rng = np.random.default_rng(2)
    mu_n, kappa, alpha, beta = prior.hyper
    tau = rng.gamma(alpha, 1.0 / beta)
    mu = rng.normal(mu_n, 1.0 / math.sqrt(kappa * tau))
    sd = 1 / math.sqrt(tau)
    lo, hi = max(0, math.floor(mu - 10 * sd)), max(1, math.ceil(mu + 10 * sd))
    assert hi - lo > MAX_SUPPORT
    assert np.array_equal(world.support()[0], np.linspace(lo, hi, MAX_SUPPORT))


def test_normal_gamma_spec_and_states():
    prior = NormalGamma(4.0, 9.0, 2.0)
    assert prior.observed == (0.0, 0.0, 0.0) and prior.state == (
        "normal_gamma",
        4.0,
        9.0,
        2.0,
        (0.0, 0.0, 0.0),
    )
    assert prior.to_spec() == {"family": "normal_gamma", "mean": 4.0, "var": 9.0, "weight": 2.0}
    post = prior.posterior([1.0, 3.0])
    assert post.to_spec()["observed"] == [2.0, 4.0, 10.0]
    assert uncertain_from_spec(post.to_spec()) is post
    assert uncertain_from_spec({"family": "normal_gamma", "mean": 4, "var": 9}).weight == 1.0
    # [count, sum, sum of squares]: sum^2 <= count x sumsq (equality: equal values), zeros allowed
    for obs in ([2, 6, 18], [3, 0, 0], [1, 1e6, 1e12], [0, 0, 0]):
        got = uncertain_from_spec({"family": "normal_gamma", "mean": 4, "var": 9, "observed": obs})
        assert got.observed == tuple(float(v) for v in obs)
    for obs in (
        [2, 6, 17.99],
        [2.5, 6, 18],
        [-1, 0, 0],
        [2, -6, 18],
        [2, 6],
        "2,6,18",
        [2, 6, True],
        [2, 6, math.inf],
        {"a": 1},
        [2, "6", 18],
    ):
        with pytest.raises(PlanningError, match=r"^prior\.observed: must be \[count, sum, sum of squares\]"):
            uncertain_from_spec({"family": "normal_gamma", "mean": 4, "var": 9, "observed": obs})
    # the value limits: mean up to 1e12, var up to 1e24
    assert uncertain_from_spec({"family": "normal_gamma", "mean": 1e12, "var": 1e24}).mean0 == 1e12
    for mean, var in ((1e12 * (1 + 1e-15) + 1e-3, 1.0), (1.0, 1e24 * (1 + 1e-12))):
        with pytest.raises(PlanningError, match=r"^prior: mean must be <= 1e\+12 and var <= 1e\+24$"):
            uncertain_from_spec({"family": "normal_gamma", "mean": mean, "var": var})
    assert uncertain_from_spec({"family": "normal_gamma", "mean": 0, "var": 9}).mean0 == 0.0


# -- learning during a mission ----------------------------------------------------------------------


def test_check_learning():
    for mode in ("carrier", "team", "off"):
        assert check_learning(mode) == mode
    for bad in ("Team", "", None, 1, ("team",)):
        with pytest.raises(PlanningError, match=r"^mode: must be one of carrier, team, off, got "):
            check_learning(bad, "mode")
    with pytest.raises(PlanningError, match=r"^learning: must be one of"):
        check_learning("on")


def test_check_learning_quotes_a_bad_mode_briefly():
    for bad in ("x" * 500, list(range(100_000)), "on"):
        with pytest.raises(PlanningError) as err:
            check_learning(bad)
        assert str(err.value) == f"learning: must be one of carrier, team, off, got {brief(bad)}"
        assert len(str(err.value)) <= 110
    with pytest.raises(PlanningError, match=r"^learning: must be one of carrier, team, off, got 'on'$"):
        check_learning("on")


def _problem(priors, learning_mode="carrier", stages=4):
    C = len(priors)
    return Problem(
        tuple(f"c{c}" for c in range(C)),
        (1,) * C,
        stages,
        tuple((p,) * stages for p in priors),
        Conflicts.none(C, stages),
        np.ones((C, stages), dtype=bool),
        learning=learning_mode,
    )


def _state(obs, stage):
    obs = np.asarray(obs, dtype=float)
    seen = obs.copy()
    seen[:, stage + 1 :] = np.nan
    C, N = obs.shape
    return StageState(stage, seen, np.ones((C, N), dtype=bool), np.zeros((C, N), dtype=bool), np.ones(C, int))


OBS = [[1, 2, np.nan, 4], [10, 20, 30, 40], [5, 6, 7, 8]]


def test_seen_values_own_or_team():
    a, b = poisson_gamma(2.0, 1.0), poisson_gamma(2.0, 1.0 + 1e-9)
    carrier = _problem([a, a, b])
    team = _problem([a, a, b], "team")
    st = _state(OBS, 2)
    assert seen_values(carrier, st, 0).tolist() == [1, 2]
    assert seen_values(carrier, st, 1).tolist() == [10, 20, 30]
    # team: the carriers with the same prior object pool their values (NaN dropped)
    assert sorted(seen_values(team, st, 0).tolist()) == [1, 2, 10, 20, 30]
    assert sorted(seen_values(team, st, 1).tolist()) == [1, 2, 10, 20, 30]
    assert seen_values(team, st, 2).tolist() == [5, 6, 7]
    # stage 0 sees its own value; the last stage sees all
    assert seen_values(carrier, _state(OBS, 0), 1).tolist() == [10]
    last = _state(OBS, 3)
    assert seen_values(carrier, last, 2).tolist() == [5, 6, 7, 8]
    done = StageState(4, np.asarray(OBS, dtype=float), last.valid, last.deployed, last.remaining)
    assert seen_values(carrier, done, 1).tolist() == [10, 20, 30, 40]
    # after the last stage every posterior holds every value
    got = planning_priors(carrier, done)
    assert got[0] is a.posterior([1, 2, 4]) and got[1] is a.posterior([10, 20, 30, 40])
    assert got[2] is b.posterior([5, 6, 7, 8])
    assert posterior_prior(team, done, 2) is b.posterior([5, 6, 7, 8])


def test_posterior_prior_and_planning_priors():
    a, b = poisson_gamma(2.0, 1.0), poisson_gamma(3.0, 2.0)
    st = _state(OBS, 1)
    prob = _problem([a, b, a])
    got = planning_priors(prob, st)
    want = (a.posterior([1, 2]), b.posterior([10, 20]), a.posterior([5, 6]))
    assert all(g is w for g, w in zip(got, want, strict=True))
    assert tuple(posterior_prior(prob, st, c) for c in range(3)) == got
    # the carriers' own values also with a stage not yet seen by one carrier (count 0: the prior itself)
    first = _state([[np.nan, 2, 3, 4], [1, 2, 3, 4], [1, 2, 3, 4]], 0)
    assert planning_priors(prob, first)[0] is a
    # team: each carrier pools with the carriers sharing its prior
    team = _problem([a, b, a], "team")
    got = planning_priors(team, st)
    assert got[0] is got[2] is a.posterior([1, 2, 5, 6]) and got[1] is b.posterior([10, 20])
    # off, or certain priors: the problem's own priors apply
    assert planning_priors(_problem([a, b, a], "off"), st) == (None, None, None)
    assert posterior_prior(_problem([a, b, a], "off"), st, 1) is b
    p = Poisson(3.0)
    assert planning_priors(_problem([p, p]), _state(OBS[:2], 1)) == (None, None)
    # a mix: a learning carrier and a certain one
    mixed = _problem([a, p, b])
    got = planning_priors(mixed, st)
    assert got[0] is a.posterior([1, 2]) and got[1] is None and got[2] is b.posterior([5, 6])
    assert posterior_prior(mixed, st, 1) is p
    mixed2 = _problem([p, a])
    got = planning_priors(mixed2, _state(OBS[:2], 1))
    assert got[0] is None and got[1] is a.posterior([10, 20])
    # other families go through each prior's posterior
    d = dirichlet([1.0, 2.0], [1.0, 1.0])
    got = planning_priors(_problem([d, a]), _state(OBS[:2], 1))
    assert got[0] is d.posterior([1, 2]) and got[1] is a.posterior([10, 20])


def test_posterior_prior_uses_the_current_stage_prior():
    # a certain prior per stage: the current stage's (the last one past the end)
    p0, p1 = Poisson(1.0), Poisson(2.0)
    prob = Problem(("a",), (1,), 2, ((p0, p1),), Conflicts.none(1, 2), np.ones((1, 2), dtype=bool))
    st = _state([[1, 2]], 1)
    assert posterior_prior(prob, st, 0) is p1
    assert posterior_prior(prob, _state([[1, 2]], 0), 0) is p0
    done = StageState(2, np.array([[1.0, 2.0]]), st.valid, st.deployed, st.remaining)
    assert posterior_prior(prob, done, 0) is p1
    # four stages: each stage's own prior, the last one's from the last stage on
    row = tuple(Poisson(float(k + 1)) for k in range(4))
    prob = Problem(("a",), (1,), 4, (row,), Conflicts.none(1, 4), np.ones((1, 4), dtype=bool))
    values = [[1, 2, 3, 4]]
    assert [posterior_prior(prob, _state(values, j), 0) for j in range(4)] == list(row)
    st = _state(values, 3)
    for stage in (4, 5):
        after = StageState(stage, st.observed, st.valid, st.deployed, st.remaining)
        assert posterior_prior(prob, after, 0) is row[3]


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (-1.0, r"^observed: learning needs finite values >= 0$"),
        (np.inf, r"^observed: learning needs finite values >= 0$"),
        (2.5, r"^observed: a poisson_gamma prior learns from integer counts$"),
        (-2.0, r"^observed: learning needs finite values >= 0$"),
    ],
)
def test_planning_priors_refuse_bad_values(value, match):
    a = poisson_gamma(2.0, 1.0)
    obs = [[1, value, 3, 4], [1, 2, 3, 4]]
    with pytest.raises(PlanningError, match=match):
        planning_priors(_problem([a, a]), _state(obs, 1))
    # before the bad value is seen, nothing is refused
    assert planning_priors(_problem([a, a]), _state(obs, 0))[0] is a.posterior([1])


@pytest.mark.parametrize(
    ("spec", "shown"),
    [({"family": "gamma"}, "'gamma'"), ({}, "None"), ({"family": 3}, "3"), ({"family": "cmp"}, "'cmp'")],
)
def test_uncertain_from_spec_of_another_family_is_one_line(spec, shown):
    with pytest.raises(PlanningError) as err:
        uncertain_from_spec({**spec, "lam": 1.0}, "x")
    assert str(err.value) == (
        f"x.family: must be one of poisson_gamma, dirichlet, cmp_refit, normal_gamma, got {shown}"
    )


def test_uncertain_from_spec_families_and_fields():
    for spec in (
        {"family": "poisson_gamma", "shape": 1, "rate": 1},
        {"family": "dirichlet", "values": [1], "weight": 1},
        {"family": "cmp_refit", "lam": 1, "nu": 1},
        {"family": "normal_gamma", "mean": 1, "var": 1},
    ):
        prior = prior_from_spec(spec)
        assert prior.family == spec["family"] and prior_from_spec(prior.to_spec()) is prior
    with pytest.raises(PlanningError, match=r"^prior\.shape: unknown field for family cmp_refit"):
        uncertain_from_spec({"family": "cmp_refit", "lam": 1, "nu": 1, "shape": 2})
    with pytest.raises(PlanningError, match=r"^prior\.rate: unknown field for family normal_gamma"):
        uncertain_from_spec({"family": "normal_gamma", "mean": 1, "var": 1, "rate": 2})


def test_forget_posteriors_empties_the_memo(monkeypatch):
    monkeypatch.setattr(learning, "_MEMO", OrderedDict())
    a = poisson_gamma(2.0, 1.0)
    post = a.posterior([3])
    assert poisson_gamma(2.0, 1.0) is a
    learning.forget_posteriors()
    assert len(learning._MEMO) == 0
    fresh = poisson_gamma(2.0, 1.0)
    assert fresh is not a and fresh == a and fresh.posterior([3]) is not post and post.shape == 5.0


def test_a_refit_stops_after_100_steps():
    """A start whose mode (about 1e8) lies beyond the refit's domain, with values near 0: the steps
    along nu's lower edge shrink so slowly that the refit stops at its cap of 100 steps, in the box."""
    start = CMP(220.61961138672027, 0.29247213507449815)
    fit, steps = learning.refit_cmp_counted(start, 0.12594930220654466, [(0.0, 1), (1.0, 7)])
    assert steps == 100
    assert _in_the_box(fit) and fit.nu == pytest.approx(0.01, rel=1e-12)


def test_refit_from_a_held_corner_takes_no_step():
    """All zeros pull lam down and nu up: from the corner (1e-6, 5) no coordinate may move."""
    fit, steps = learning.refit_cmp_counted(CMP(1e-6, 5.0), 1e-3, [(0.0, 50)])
    assert steps == 0
    assert fit.lam == pytest.approx(1e-6, rel=1e-12) and fit.nu == pytest.approx(5.0, rel=1e-12)


def _in_the_box(fit: CMP) -> bool:
    """CMP(lam, nu) within the refit's box, log lam and log nu to 1e-12 (exp and log round)."""
    lam_lo, lam_hi = LOG_LAM_BOUNDS
    nu_lo, nu_hi = LOG_NU_BOUNDS
    a, n = math.log(fit.lam), math.log(fit.nu)
    return lam_lo - 1e-12 <= a <= lam_hi + 1e-12 and nu_lo - 1e-12 <= n <= nu_hi + 1e-12


# CMPs outside the refit's box (built directly: a CMP's lam and nu are only > 0), on each side of each
# bound, with (lam, nu) of their projection into the box
OUTSIDE = [
    ((1e-9, 1.0), (1e-6, 1.0)),
    ((2000.0, 2.0), (1e3, 2.0)),
    ((0.5, 0.005), (0.5, 0.01)),
    ((3.0, 6.0), (3.0, 5.0)),
    ((1e-9, 7.0), (1e-6, 5.0)),
]


@pytest.mark.parametrize(("start", "projected"), OUTSIDE)
def test_a_refit_from_a_start_outside_the_box_lies_in_the_box(start, projected):
    """Whatever the start, with values or without, and from a warm start outside the box too: the fit
    lies in the box. With no values (the start's pseudo-observations alone) it is not the start.
    Where the optimum is one point (values on both sides of the mode), the warm fit is the cold one."""
    start = CMP(*start)
    for weight, observed in (
        (1.0, []),
        (2.0, [(0.0, 50)]),
        (1e-3, [(4.0, 200)]),
        (1.0, [(3.0, 2), (30.0, 1)]),
    ):
        fit, _ = learning.refit_cmp_counted(start, weight, observed)
        assert _in_the_box(fit), (start.lam, start.nu, observed, fit.lam, fit.nu)
        assert fit is not start
        for init in (CMP(*s) for s, _ in OUTSIDE):
            warm, _ = learning.refit_cmp_counted(start, weight, observed, init=init)
            assert _in_the_box(warm), (start.lam, start.nu, observed, init.lam, init.nu)
            if len(observed) == 2:
                assert warm.lam == pytest.approx(fit.lam, rel=1e-6) and warm.nu == pytest.approx(
                    fit.nu, rel=1e-6
                )


@pytest.mark.parametrize(("start", "projected"), OUTSIDE)
def test_with_no_data_the_fit_is_the_start_projected_into_the_box(start, projected):
    """No pseudo-observations (weight 0) and no values: nothing to fit, no step; the fit is the start
    projected into the box, the start itself when it lies there (the box's edges included)."""
    fit, steps = learning.refit_cmp_counted(CMP(*start), 0.0, [])
    assert steps == 0
    assert fit.lam == pytest.approx(projected[0], rel=1e-12) and fit.nu == pytest.approx(
        projected[1], rel=1e-12
    )
    for edge in ((1e-6, 0.01), (1e3, 5.0), (1e-6, 5.0), (1e3, 0.01), (2.0, 1.0)):
        inside = CMP(*edge)
        for weight in (0.0, 1.0):
            assert learning.refit_cmp_counted(inside, weight, []) == (inside, 0)


def test_a_start_outside_the_box_in_the_normal_limit_gives_its_projection():
    """No window to step from (a mode beyond CMP_EXACT_MODE): the fit is the start projected into the
    box, in no step (the start itself when it lies in the box: see the normal-limit test below)."""
    start = CMP(2000.0, 0.1)
    for observed in ([], [(3.0, 1)]):
        fit, steps = learning.refit_cmp_counted(start, 1.0, observed)
        assert steps == 0 and fit is not start
        assert fit.lam == pytest.approx(1e3, rel=1e-12) and fit.nu == 0.1


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        (
            {"lam": 9.99e-7, "nu": 1.0},
            "prior.lam: must be in [1e-06, 1000] for cmp_refit (the refit's box), got 9.99e-07",
        ),
        (
            {"lam": 2.0, "nu": 0.0099},
            "prior.nu: must be in [0.01, 5] for cmp_refit (the refit's box), got 0.0099",
        ),
        (
            {"lam": 1e-9, "nu": 1e-3},
            "prior.lam: must be in [1e-06, 1000] for cmp_refit (the refit's box), got 1e-09",
        ),
        # above the box: the start's own CMP checks
        ({"lam": 1000.5, "nu": 1.0}, "prior.lam: must be <= 1e3 for cmp, got 1000.5"),
        ({"lam": 2.0, "nu": 5.01}, "prior.nu: must be in (0, 5], got 5.01"),
    ],
)
def test_a_cmp_refit_start_outside_the_box_is_refused(spec, message):
    with pytest.raises(PlanningError) as err:
        uncertain_from_spec({"family": "cmp_refit", **spec, "weight": 2.0})
    assert str(err.value) == message
    with pytest.raises(PlanningError) as err:
        prior_from_spec({"family": "cmp_refit", **spec}, "scenario.prior")
    assert str(err.value) == message.replace("prior.", "scenario.prior.", 1)


@pytest.mark.parametrize(("lam", "nu"), [(1e-6, 0.01), (1e3, 5.0), (1e-6, 5.0), (1e3, 0.01)])
def test_a_cmp_refit_start_on_the_box_edges_is_the_prior_before_any_value(lam, nu):
    prior = uncertain_from_spec({"family": "cmp_refit", "lam": lam, "nu": nu, "weight": 2.0})
    assert prior.fit is prior.start and prior.iterations == 0
    assert (prior.start.lam, prior.start.nu) == (lam, nu)
    post = prior.posterior([1, 2])
    assert _in_the_box(post.fit)


def test_posterior_cache_outside_the_stages_and_other_arrays():
    a = poisson_gamma(2.0, 1.0)
    prob = _problem([a, a])
    cache = learning.PosteriorCache(prob)
    obs = np.asarray(OBS[:2], dtype=float)
    done = StageState(4, obs, np.ones((2, 4), dtype=bool), np.zeros((2, 4), dtype=bool), np.ones(2, int))
    assert cache.priors(done) == planning_priors(prob, done) == (a.posterior([1, 2, 4]), a.posterior(obs[1]))
    assert cache.stats(done) is None
    # with the last stage's entry cached, a stage beyond it (its observations the same) is out of range too
    assert cache.stats(_state(OBS[:2], 3)) == ([7.0, 100.0], [3, 4])
    for stage in (5, 6):
        beyond = StageState(stage, obs, done.valid, done.deployed, done.remaining)
        assert cache.stats(beyond) is None
        assert cache.priors(beyond) == planning_priors(prob, beyond) == cache.priors(done)
    # observed as float32 (or a list) is read as float64: the same entries as the float64 state
    st = _state(OBS[:2], 2)
    want = cache.priors(st)
    as32 = StageState(2, st.observed.astype(np.float32), st.valid, st.deployed, st.remaining)
    assert cache.priors(as32) is want
    assert cache.stats(as32) == ([3.0, 60.0], [2, 3])
    # and so is observed held in any other dtype (long double, objects): the same entries
    for dtype in (np.longdouble, object):
        other = StageState(2, st.observed.astype(dtype), st.valid, st.deployed, st.remaining)
        assert cache.priors(other) is want
        assert cache.stats(other) == ([3.0, 60.0], [2, 3])


def test_no_values_give_the_prior_itself_even_unmemoised():
    for prior in (
        PoissonGamma(2.5, 1.5),
        DirichletPmf([0.0, 2.0], [1.0, 3.0]),
        NormalGamma(4.0, 9.0, 2.0),
        CMPRefit(2.5, 0.9, 3.0),
    ):
        assert prior.posterior([]) is prior and prior.posterior([np.nan, np.nan]) is prior


def test_posteriors_never_read_values_after_the_current_stage():
    """A state that still holds later values (not blanked) is learnt from up to its stage only."""
    a, d = poisson_gamma(2.0, 1.0), dirichlet([1.0, 2.0, 4.0, 5.0, 6.0, 7.0, 8.0], [1.0] * 7)
    obs = np.array([[1.0, 2.0, 4.0, 5.0], [5.0, 6.0, 7.0, 8.0]])
    st = StageState(1, obs, np.ones((2, 4), dtype=bool), np.zeros((2, 4), dtype=bool), np.ones(2, int))
    assert seen_values(_problem([a, a]), st, 0).tolist() == [1.0, 2.0]
    got = planning_priors(_problem([a, a]), st)  # the Poisson-Gamma pass over every carrier
    assert got[0] is a.posterior([1, 2]) and got[1] is a.posterior([5, 6])
    got = planning_priors(_problem([d, d]), st)
    assert got[0] is d.posterior([1, 2]) and got[1] is d.posterior([5, 6])
    assert sorted(seen_values(_problem([a, a], "team"), st, 1).tolist()) == [1.0, 2.0, 5.0, 6.0]


def test_one_stage_problem_after_its_stage():
    a = poisson_gamma(2.0, 1.0)
    prob = _problem([a, a], stages=1)
    done = StageState(
        1,
        np.array([[3.0], [4.0]]),
        np.ones((2, 1), dtype=bool),
        np.zeros((2, 1), dtype=bool),
        np.zeros(2, int),
    )
    got = planning_priors(prob, done)
    assert got[0] is a.posterior([3]) and got[1] is a.posterior([4])
    assert posterior_prior(prob, done, 1) is a.posterior([4])
    # with learning: team, both carriers learn from both values
    team = _problem([a, a], "team", stages=1)
    assert seen_values(team, done, 0).tolist() == [3.0, 4.0]
    assert planning_priors(team, done) == (a.posterior([3, 4]),) * 2


# CMP(40.4, 0.165): mode about 40.4^(1 / 0.165) ~ 5e9, in the normal limit (no exact normaliser)
NORMAL_LIMIT = (40.37697563322989, 0.16542309806451722)
UNDER = (CMP(3.0, 0.7), 10.0, [(8.0, 1), (9.0, 1), (10.0, 1), (11.0, 2), (12.0, 1), (15.0, 1)])


def test_a_refit_from_a_start_in_the_normal_limit_is_the_start_itself():
    from marsupial_deploy_ros.planning.priors import CMPTerms

    assert CMPTerms.around(*NORMAL_LIMIT) is None
    start = CMP(*NORMAL_LIMIT)
    fit, steps = learning.refit_cmp_counted(start, 3.5, [(20.0, 1)])
    assert fit is start and steps == 0


def test_a_warm_start_in_the_normal_limit_refits_from_the_start():
    """A warm start outside the refit's domain is dropped: the same fit in the same steps as cold."""
    start, weight, observed = UNDER
    cold, cold_steps = learning.refit_cmp_counted(start, weight, observed)
    warm, warm_steps = learning.refit_cmp_counted(start, weight, observed, init=CMP(*NORMAL_LIMIT))
    assert cold_steps > 1 and warm_steps == cold_steps
    assert (warm.lam, warm.nu) == (cold.lam, cold.nu)


def test_a_normal_gamma_world_across_two_to_the_16_is_its_integers():
    """A small spread around 65,536: the window lo..hi straddles 2^16 (its width is far below
    MAX_SUPPORT, though lo and hi differ in every low bit), so the world is every integer of it."""
    post = normal_gamma(65536.0, 100.0, 50.0).posterior([65539.0, 65534.0])
    fv = post.sample_world(np.random.default_rng(0)).support()[0]
    assert fv[0] < 65536 < fv[-1] and np.all(np.diff(fv) == 1.0) and fv.size < 1000


def test_a_state_is_prepared_once_and_the_next_stage_takes_its_preparation_once(monkeypatch):
    """``preparing`` yields after each refit (carriers x PREPARED_VALUES), for the most likely next
    values of each posterior; a state prepared already yields nothing and returns the same result;
    the next stage's entry takes the prepared posterior of a value it holds (the same object), refits
    one it does not, and drops that stage's preparation (preparing it again refits anew)."""
    monkeypatch.setattr(learning, "PREPARED_VALUES", 3)
    learning.forget_posteriors()
    spec = {"family": "cmp_refit", "lam": 3.0, "nu": 0.9, "weight": 4.0}
    a, b = uncertain_from_spec(spec), uncertain_from_spec({**spec, "lam": 6.0})
    prob = _problem([a, b], stages=3)
    cache = learning.PosteriorCache(prob)
    obs = [[2.0, np.nan, 1.0], [5.0, 40.0, 3.0]]
    first = _state(obs, 0)
    posts = [a.posterior([2.0]), b.posterior([5.0])]
    steps, count = cache.preparing(first), 0
    while True:
        try:
            next(steps)
        except StopIteration as done:
            ready = done.value
            break
        count += 1
    assert count == 2 * 3 and cache.prepare(first) is ready
    assert sum(1 for _ in cache.preparing(first)) == 0 and cache.prepare(first) is ready
    for c, post in enumerate(posts):
        v, p = post.support()
        top = sorted(float(x) for x in v[np.argsort(-p, kind="stable")[:3]])
        assert sorted(ready[c]) == top
        for value, (key, nxt) in ready[c].items():  # its state by hand (posterior() would memoise it)
            seen = sorted({**dict(post.observed), value: dict(post.observed).get(value, 0) + 1}.items())
            assert key == nxt.state == ("cmp_refit", post.lam, post.nu, 4.0, tuple(seen))
    taken = ready[1][max(ready[1])]
    obs[1][1] = max(ready[1])  # carrier 1's next value is prepared; carrier 0 has none
    second = cache.priors(_state(obs, 1))
    assert second[0] is posts[0] and second[1] is taken[1]
    again = cache.prepare(first)
    assert again is not ready and sorted(again[1]) == sorted(ready[1])


def test_a_one_stage_problem_prepares_its_stage_from_the_priors():
    from marsupial_deploy_ros.planning.evaluation import before_start

    prior = uncertain_from_spec({"family": "cmp_refit", "lam": 2.0, "nu": 1.1, "weight": 3.0})
    prob = _problem([prior, poisson_gamma(2.0, 1.0)], stages=1)  # a Poisson-Gamma carrier: no chain
    assert learning.PosteriorCache(prob).prepare(before_start(prob)) == {}
    prob = _problem([prior, prior], stages=1)
    cache = learning.PosteriorCache(prob)
    start = before_start(prob)
    assert cache.priors(start) == (prior, prior) and cache.priors(start)[0] is prior
    ready = cache.prepare(start)
    assert sorted(ready) == [0, 1] and len(ready[0]) > 0


@pytest.mark.parametrize("stages", [1, 2, 3, 4])
def test_every_stage_but_the_last_is_prepared(stages, monkeypatch):
    """From the state before the first stage (-1) to the one before the last: the last stage, and any
    stage outside -1..N-1, has no next stage to prepare."""
    monkeypatch.setattr(learning, "PREPARED_VALUES", 2)
    prior = uncertain_from_spec({"family": "cmp_refit", "lam": 2.0, "nu": 1.1, "weight": 3.0})
    prob = _problem([prior], stages=stages)
    cache = learning.PosteriorCache(prob)
    obs = np.array([1.0, 2.0, 0.0, 3.0][:stages])
    for stage in range(-2, stages + 1):
        seen = np.full((1, stages), np.nan)
        seen[0, : max(stage + 1, 0)] = obs[: max(stage + 1, 0)]
        ones = np.ones((1, stages), dtype=bool)
        state = StageState(stage, seen, ones, ~ones, np.ones(1, int))
        ready = cache.prepare(state)
        assert (len(ready) > 0) == (-1 <= stage < stages - 1), stage


def test_a_normal_gamma_predictive_with_all_its_mass_below_zero_is_the_value_zero():
    # Built directly (the spec refuses a negative mean): Student-t(101 df) located at -100 with scale
    # about 1, so P(T >= 0) is below 1e-12 (scipy: its CDF at 0 rounds to 1): one atom, 0 with mass 1.
    prior = NormalGamma(-100.0, 1.0, 100.0)
    mu, kappa, alpha, beta = prior.hyper
    assert stats.t(2 * alpha).cdf(-mu / math.sqrt(beta * (kappa + 1) / (alpha * kappa))) >= 1 - 1e-12
    values, probs = prior.support()
    assert values.tolist() == [0.0] and probs.tolist() == [1.0]


def test_poisson_gamma_statistics_hold_large_sums_exactly():
    """The incremental (sum, count) of each carrier, along a mission and for a state met out of order,
    are the exact sums of its values (well beyond a few hundred), and the posteriors are
    ``planning_priors``' (the shape limit 1e12 keeps every sum far below 2^53)."""
    a = poisson_gamma(2.0, 1.0)
    prob = _problem([a, a], stages=3)
    obs = [[100.0, 150.0, 7.0], [3.0, np.nan, 9000.0]]
    cache = learning.PosteriorCache(prob)
    want = ([[100.0, 3.0], [250.0, 3.0], [257.0, 9003.0]], [[1, 1], [2, 1], [3, 2]])
    for stage in range(3):
        st = _state(obs, stage)
        assert cache.stats(st) == (want[0][stage], want[1][stage])
        assert (
            cache.priors(st)
            == planning_priors(prob, st)
            == (
                a.posterior([v for v in obs[0][: stage + 1]]),
                a.posterior([v for v in obs[1][: stage + 1] if v == v]),
            )
        )
    late = learning.PosteriorCache(prob)  # the last stage first: from scratch
    assert late.stats(_state(obs, 2)) == ([257.0, 9003.0], [3, 2])
    # a sum that float64 may no longer hold exactly (2^53) leaves the incremental update: the posterior's
    # one-line error (its shape beyond the limit), as planning_priors gives it
    big = _state([[float(2**53), 1.0, 1.0], [1.0, 1.0, 1.0]], 0)
    with pytest.raises(PlanningError, match=r"^prior: mean shape/rate must be <= 1e\+07, got 4\.5036e\+15$"):
        learning.PosteriorCache(prob).stats(big)


def test_nb_stoploss_grid_is_refused_just_above_its_tail_mass():
    """The grid 0..k (k = mean + 10 sd + 40, rounded up) is used only when every predictive leaves at most
    TAIL_EPS / 10 beyond it (scipy's survival function): two shapes either side of that mass."""
    from marsupial_deploy_ros.planning.priors import TAIL_EPS

    b = 0.9
    for a, inside in ((0.001, True), (0.0011, False)):  # tails 0.96e-16 and 1.06e-16 beyond k = 41
        k = math.ceil(a / b + 10.0 * math.sqrt(a * (b + 1.0)) / b + 40.0)
        tail = stats.nbinom.sf(k, a, b / (b + 1.0))
        assert k == 41 and (tail <= TAIL_EPS / 10) == inside
        assert 0.9 * TAIL_EPS / 10 < tail < 1.1 * TAIL_EPS / 10
        grid = nb_stoploss_grid([a], [b])
        assert (grid is not None) == inside
        if inside:
            assert grid[0].tolist() == list(range(k + 1))


def test_dirichlet_specs_of_more_than_256_atoms_are_compared_by_length():
    support = [float(v) for v in range(300)]
    prior = uncertain_from_spec({"family": "dirichlet", "support": support, "concentration": [0.5] * 300})
    assert prior.atoms == tuple(support) and prior.concentration == (0.5,) * 300
    spec = {"family": "dirichlet", "support": support, "probs": [1 / 300] * 300, "weight": 3}
    probs = uncertain_from_spec(spec)
    assert probs.concentration == pytest.approx((3 / 300,) * 300, rel=1e-12)
    with pytest.raises(PlanningError, match=r"^prior\.concentration: has 299 entries but support has 300$"):
        uncertain_from_spec({"family": "dirichlet", "support": support, "concentration": [0.5] * 299})


def test_the_memo_holds_4096_posteriors():
    # MEMO_SIZE posterior objects are kept: the 4097th distinct state drops the least recent one
    learning.forget_posteriors()
    a = PoissonGamma(2.0, 1.0)  # not memoised itself
    first = a.posterior([0])
    for k in range(1, 4096):
        a.posterior([k])
    assert len(learning._MEMO) == 4096 and a.posterior([0]) is first
    a.posterior([4096])  # one more: the least recent (the value 1) is dropped
    assert len(learning._MEMO) == 4096 and a.posterior([0]) is first
    assert ("poisson_gamma", 3.0, 2.0) not in learning._MEMO and ("poisson_gamma", 2.0, 2.0) in learning._MEMO
    learning.forget_posteriors()


def test_a_refit_searches_its_window_again_only_when_a_candidate_leaves_it(monkeypatch):
    """CMP(900, 1) has a window far from 0: the next refit, warm-started from a fit, keeps that fit's
    window (its candidates stay in it) and searches none."""
    from marsupial_deploy_ros.planning.priors import CMPTerms

    searches = []
    real = CMPTerms.around.__func__
    monkeypatch.setattr(CMPTerms, "around", classmethod(lambda cls, *a: searches.append(a) or real(cls, *a)))
    start = CMP(900.0, 1.0)
    first = refit_cmp(start, 4.0, [(880.0, 1)])
    cold = len(searches)
    assert cold > 0 and first.terms.lo > 0
    _, steps = learning.refit_cmp_counted(start, 4.0, [(880.0, 1), (930.0, 1)], first)
    assert steps > 0 and len(searches) == cold


def test_a_zero_gradient_does_not_hold_nu_at_its_upper_bound(monkeypatch):
    """Only a gradient pointing out of the box holds a coordinate at its bound. This warm start lies on
    nu's upper bound (5) where the loss's gradient in -nu is exactly 0 in float64 (the start, weight
    and values found by a search for that), with lam far from its optimum: nu is free there, so the
    first candidate is the Newton step on both coordinates, which leaves the bound; the fit is the
    cold refit's."""
    from marsupial_deploy_ros.planning.priors import CMPTerms

    start, weight, observed = CMP(3.305703899918752, 1.6203612943819066), 0.5, [(2.0, 4), (4.0, 4)]
    warm = CMP(453.4441471805736, 5.0)
    points = []
    real = CMPTerms.log_weights
    monkeypatch.setattr(
        CMPTerms, "log_weights", lambda self, a, nu: points.append((a, nu)) or real(self, a, nu)
    )
    fit, steps = learning.refit_cmp_counted(start, weight, observed, warm)
    at_warm = [i for i, (a, nu) in enumerate(points) if a == math.log(warm.lam) and nu >= 5.0 - 1e-12]
    assert at_warm and steps > 0
    a, nu = points[at_warm[-1] + 1]  # the first line-search candidate
    assert a != math.log(warm.lam) and nu < 5.0 - 1e-3
    monkeypatch.undo()
    cold, _ = learning.refit_cmp_counted(start, weight, observed)
    assert fit.lam == pytest.approx(cold.lam, rel=1e-7)
    assert fit.nu == pytest.approx(cold.nu, rel=1e-7)


@pytest.mark.parametrize(
    ("family", "spec"),
    [
        ("cmp_refit", {"lam": 3.0, "nu": 0.7}),
        ("normal_gamma", {"mean": 4.0, "var": 2.0}),
        ("dirichlet", {"values": [1, 2, 2, 5]}),
    ],
)
def test_every_learning_weight_has_the_smallest_pseudo_count(family, spec):
    # one floor for every weight (and poisson_gamma's shape and rate): below it cmp_refit forgot its start
    # and normal_gamma divided by zero; at it each still learns
    assert learning.MIN_PSEUDO_COUNT == 1e-9
    for weight in (5e-324, 9.999999999999999e-10):
        with pytest.raises(PlanningError) as err:
            uncertain_from_spec({"family": family, **spec, "weight": weight})
        assert str(err.value) == f"prior.weight: must be >= 1e-09, got {weight}"
        assert err.value.__suppress_context__ and err.value.__cause__ is None
    lowest = uncertain_from_spec({"family": family, **spec, "weight": 1e-9})
    weight = sum(lowest.concentration) if family == "dirichlet" else lowest.weight
    assert weight == pytest.approx(1e-9, rel=1e-12)
    values, probs = lowest.posterior([3, 4, 5]).support()
    assert np.all(np.isfinite(values)) and probs.sum() == pytest.approx(1.0)


def test_a_learning_mode_read_at_run_time_takes_the_poisson_gamma_statistics():
    # "carrier" read from a file or built at run time is another string object than the literal: the
    # mode is compared by value, so its Poisson-Gamma posteriors still come from the running sums and
    # counts (PosteriorCache.stats), as with the literal
    from marsupial_deploy_ros.planning.evaluation import stage_state
    from marsupial_deploy_ros.planning.learning import PosteriorCache

    mode = "".join(["car", "rier"])
    for learning_mode in (mode, "carrier"):
        problem = Problem.stationary(2, 1, 3, poisson_gamma(8.0, 2.0), learning=learning_mode)
        obs = np.array([[3.0, 5.0, np.nan], [np.nan, 1.0, 2.0]])
        state = stage_state(problem, obs, np.zeros((2, 3), dtype=bool), 1)
        assert PosteriorCache(problem).stats(state) == ([8.0, 1.0], [2, 1])
