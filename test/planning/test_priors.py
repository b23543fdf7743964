"""Priors: supports, E[clip] against direct sums / quadrature, CMP normaliser, validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import integrate, stats

from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.priors import (
    CMP,
    Histogram,
    Normal,
    Poisson,
    Prior,
    cmp,
    cmp_log_normaliser,
    histogram,
    normal,
    parse_prior,
    pmf,
    poisson,
    prior_from_spec,
)

INF = math.inf


def direct_clip(values, probs, lo, hi):
    """E[clip(X, lo, hi)] by an explicit loop (numpy clip semantics: hi wins when lo > hi)."""
    total = 0.0
    for v, p in zip(values, probs, strict=True):
        total += p * min(max(v, lo), hi)
    return total


def direct_cmp(lam, nu, k_max):
    """CMP pmf on 0..k_max by a plain loop in log space (no adaptive window)."""
    logs = [x * math.log(lam) - nu * math.lgamma(x + 1) for x in range(k_max + 1)]
    top = max(logs)
    w = [math.exp(v - top) for v in logs]
    z = sum(w)
    return np.array([v / z for v in w]), top + math.log(z)


BOUNDS = [
    (-INF, INF),
    (2.5, 6.0),
    (-INF, 3.2),
    (5.0, INF),
    (3.0, 3.0),
    (7.0, 3.0),
    (-INF, -INF),
    (INF, INF),
    (100.0, 200.0),
    (-5.0, -1.0),
    (0.0, 0.0),
    (4.0, 4.5),
]


@pytest.mark.parametrize(
    "prior",
    [
        poisson(4.0),
        poisson(0.3),
        poisson(250.0),
        cmp(3.0, 0.6),
        cmp(20.0, 2.5),
        pmf([0, 1.5, 7], [0.2, 0.5, 0.3]),
    ],
    ids=repr,
)
def test_expect_clip_matches_direct_sum(prior):
    v, p = prior.support()
    lo = np.array([b[0] for b in BOUNDS])
    hi = np.array([b[1] for b in BOUNDS])
    got = prior.expect_clip(lo, hi)
    assert got.shape == lo.shape
    for (a, b), g in zip(BOUNDS, got, strict=True):
        want = direct_clip(v, p, a, b)
        assert g == pytest.approx(want, rel=1e-12, abs=1e-10), (a, b)


def test_expect_clip_broadcasts():
    prior = poisson(4.0)
    lo = np.array([[1.0], [2.0]])
    hi = np.array([3.0, 5.0, INF])
    got = prior.expect_clip(lo, hi)
    assert got.shape == (2, 3)
    v, p = prior.support()
    assert got[1, 2] == pytest.approx(direct_clip(v, p, 2.0, INF))
    assert float(prior.expect_clip(2.0, 5.0)) == pytest.approx(direct_clip(v, p, 2.0, 5.0))


def test_poisson_support_and_dist():
    prior = poisson(4.0)
    v, p = prior.support()
    assert p.sum() == pytest.approx(1.0, abs=1e-15)
    np.testing.assert_allclose(p, stats.poisson(4.0).pmf(v), rtol=1e-12)
    assert prior.mean() == pytest.approx(4.0, rel=1e-12)
    assert prior.dist.mean() == pytest.approx(4.0)
    assert prior.discrete
    assert isinstance(prior, Prior)
    assert prior.ppf(0.9) == stats.poisson(4.0).ppf(0.9)


def test_poisson_large_lam_truncates_both_tails():
    prior = poisson(1000.0)
    v, p = prior.support()
    assert v[0] > 0 and p.sum() == pytest.approx(1.0)
    assert prior.mean() == pytest.approx(1000.0, rel=1e-12)


@pytest.mark.parametrize("lam", [0.2, 1.0, 4.0, 37.5])
def test_cmp_with_nu_one_is_poisson(lam):
    c, q = cmp(lam, 1.0), poisson(lam)
    assert c.log_normaliser == pytest.approx(lam, rel=1e-12)  # Z(lam, 1) = e^lam
    vc, pc = c.support()
    np.testing.assert_allclose(pc, stats.poisson(lam).pmf(vc), rtol=1e-10, atol=1e-300)
    grid = np.linspace(0, 3 * lam + 5, 13)
    np.testing.assert_allclose(
        c.expect_clip(grid[:-1], grid[1:]), q.expect_clip(grid[:-1], grid[1:]), rtol=1e-10
    )


@pytest.mark.parametrize(
    ("lam", "nu"), [(3.0, 0.5), (0.5, 5.0), (1e3, 5.0), (1e3, 2.0), (1e3, 1.5), (0.9, 0.05), (12.0, 0.8)]
)
def test_cmp_matches_direct_summation(lam, nu):
    mode = lam ** (1 / nu)
    k_max = int(mode + 60 * math.sqrt(max(mode, 1) / nu) + 200)
    want, log_z = direct_cmp(lam, nu, k_max)
    prior = cmp(lam, nu)
    assert prior.log_normaliser == pytest.approx(log_z, rel=1e-10, abs=1e-10)
    v, p = prior.support()
    np.testing.assert_allclose(p, want[v.astype(int)], rtol=1e-9, atol=1e-18)
    xs = np.arange(k_max + 1)
    assert prior.mean() == pytest.approx(float(xs @ want), rel=1e-10)
    np.testing.assert_allclose(prior.logpmf(v[:5]), np.log(want[v[:5].astype(int)]), rtol=1e-9)


@pytest.mark.parametrize("nu", [0.35, 0.5, 0.8, 1.0, 2.0, 5.0])
def test_cmp_large_lam_is_finite_and_near_asymptotic_mean(nu):
    prior = cmp(1e3, nu)
    v, p = prior.support()
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(p)) and p.sum() == pytest.approx(1.0)
    mode = 1e3 ** (1 / nu)
    if mode > 1e3:  # the asymptotic mean is accurate for a large mode
        assert prior.mean() == pytest.approx(mode - (nu - 1) / (2 * nu), rel=1e-6)
    assert np.isfinite(prior.expect_clip(-INF, INF))


@pytest.mark.parametrize("nu", [0.1, 0.2])
def test_cmp_huge_mode_uses_normal_limit(nu):
    prior = cmp(1e3, nu)
    mode = 1e3 ** (1 / nu)
    assert prior.log_normaliser is None
    assert prior.mean() == pytest.approx(mode, rel=1e-9)
    v, p = prior.support()
    sd = math.sqrt(float(p @ (v - prior.mean()) ** 2))
    assert sd == pytest.approx(math.sqrt(mode / nu), rel=1e-2)


@pytest.mark.parametrize("lam", [0.3, 0.9])
def test_cmp_with_tiny_nu_is_geometric(lam):
    # nu -> 0 with lam < 1: P(x) = (1 - lam) lam^x, mean lam / (1 - lam).
    prior = cmp(lam, 1e-200)
    v, p = prior.support()
    np.testing.assert_allclose(p, (1 - lam) * lam**v, rtol=1e-9, atol=1e-18)
    assert prior.mean() == pytest.approx(lam / (1 - lam), rel=1e-9)


def test_cmp_absurd_tails_are_refused():
    with pytest.raises(PlanningError, match=r"^prior\.nu: CMP\(lam=1, nu=1e-300\) has a tail beyond"):
        cmp(1.0, 1e-300)
    with pytest.raises(PlanningError, match=r"^prior\.nu: .* beyond float range"):
        cmp(1e3, 1e-3)


def test_cmp_log_normaliser_function():
    assert cmp_log_normaliser(4.0, 1.0) == pytest.approx(4.0)
    _, log_z = direct_cmp(2.0, 0.7, 400)
    assert cmp_log_normaliser(2.0, 0.7) == pytest.approx(log_z, rel=1e-12)


def test_histogram_and_pmf():
    h = histogram([1, 2, 2, 5, 2])
    v, p = h.support()
    np.testing.assert_array_equal(v, [1, 2, 5])
    np.testing.assert_allclose(p, [0.2, 0.6, 0.2])
    assert h.mean() == pytest.approx(2.4)
    assert h.dist.pmf(2) == pytest.approx(0.6)
    assert isinstance(h, Histogram)
    q = pmf([7, 0, 1.5], [0.3, 0.2, 0.5])
    v, p = q.support()
    np.testing.assert_array_equal(v, [0, 1.5, 7])
    np.testing.assert_allclose(p, [0.2, 0.5, 0.3])
    assert q.ppf(0.5) == 1.5 and q.ppf(0.71) == 7 and q.ppf(0.2) == 0
    assert q.dist.cdf(1.6) == pytest.approx(0.7)


def test_normal_expect_clip_closed_form_matches_quadrature():
    prior = normal(1.0, 2.0)
    assert not prior.discrete
    f = stats.norm(1.0, 2.0).pdf
    for lo, hi in [(-INF, INF), (0.0, 2.0), (-INF, 0.5), (3.0, INF), (1.0, 1.0), (4.0, -1.0), (-30.0, 40.0)]:
        want, _ = integrate.quad(lambda x, lo=lo, hi=hi: min(max(x, lo), hi) * f(x), -INF, INF, limit=200)
        assert float(prior.expect_clip(lo, hi)) == pytest.approx(want, abs=1e-8), (lo, hi)
    with pytest.raises(PlanningError, match="continuous"):
        prior.support()
    assert prior.ppf(0.5) == pytest.approx(1.0)


@pytest.mark.parametrize(
    "prior",
    [poisson(4.0), cmp(3.0, 0.6), histogram([0, 3, 3, 9]), normal(5, 1)],
    ids=lambda p: type(p).__name__,
)
def test_sample_is_reproducible_and_has_the_right_mean(prior):
    a = prior.sample(np.random.default_rng(3), 20000)
    b = prior.sample(np.random.default_rng(3), 20000)
    np.testing.assert_array_equal(a, b)
    sd = float(np.std(a))
    assert abs(a.mean() - prior.mean()) < 4 * sd / math.sqrt(a.size)
    assert prior.sample(np.random.default_rng(0), (2, 3)).shape == (2, 3)


@settings(max_examples=60, deadline=None)
@given(
    support=st.lists(st.integers(0, 30), min_size=1, max_size=8, unique=True),
    weights=st.lists(st.floats(0.01, 1.0), min_size=8, max_size=8),
    a=st.floats(-5, 40),
    b=st.floats(-5, 40),
    c=st.floats(0, 5),
)
def test_expect_clip_properties(support, weights, a, b, c):
    w = np.array(weights[: len(support)])
    prior = pmf(support, list(w / w.sum()))
    lo, hi = min(a, b), max(a, b)
    e = float(prior.expect_clip(lo, hi))
    assert lo - 1e-9 <= e <= hi + 1e-9
    assert float(prior.expect_clip(lo + c, hi)) >= e - 1e-9  # monotone in lo
    assert float(prior.expect_clip(lo, hi + c)) >= e - 1e-9  # monotone in hi
    v, p = prior.support()
    assert e == pytest.approx(direct_clip(v, p, lo, hi), abs=1e-9)


@pytest.mark.parametrize(
    "prior",
    [poisson(4.0), cmp(3.0, 0.7), histogram([1, 2, 2]), pmf([0, 2], [0.5, 0.5]), normal(1, 2)],
    ids=repr,
)
def test_to_spec_round_trips(prior):
    again = prior_from_spec(prior.to_spec())
    assert type(again) is type(prior)
    assert again.to_spec() == prior.to_spec()
    assert again == prior


def test_parse_prior_forms():
    assert isinstance(parse_prior("poisson:lam=4"), Poisson)
    c = parse_prior("cmp:lam=3,nu=0.7")
    assert isinstance(c, CMP) and (c.lam, c.nu) == (3.0, 0.7)
    n = parse_prior("normal:mean=1,std=2")
    assert isinstance(n, Normal) and (n.mu, n.sigma) == (1.0, 2.0)
    q = parse_prior("pmf:support=0;1;2,probs=0.2;0.3;0.5")
    np.testing.assert_allclose(q.support()[1], [0.2, 0.3, 0.5])
    h = parse_prior("histogram:values=1;2;2;5")
    assert h.mean() == pytest.approx(2.5)


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ({"family": "poisson", "lam": -1}, r"^prior\.lam: must be > 0, got -1$"),
        ({"family": "poisson", "lam": 0}, r"^prior\.lam: must be > 0"),
        ({"family": "poisson"}, r"^prior\.lam: missing$"),
        ({"family": "poisson", "lam": "four"}, r"^prior\.lam: must be a number"),
        ({"family": "poisson", "lam": True}, r"^prior\.lam: must be a number"),
        ({"family": "poisson", "lam": float("nan")}, r"^prior\.lam: must be finite"),
        ({"family": "poisson", "lam": 4, "nu": 1}, r"^prior\.nu: unknown field for family poisson"),
        ({"family": "gamma", "k": 1}, r"^prior\.family: unknown family 'gamma'"),
        ({"lam": 4}, r"^prior\.family: missing"),
        ([1, 2], r"^prior: must be a mapping"),
        ({"family": "cmp", "lam": 3, "nu": 0}, r"^prior\.nu: must be > 0"),
        ({"family": "cmp", "lam": 3, "nu": 5.5}, r"^prior\.nu: must be in \(0, 5\]"),
        ({"family": "cmp", "lam": 2e3, "nu": 1}, r"^prior\.lam: must be <= 1e3"),
        ({"family": "cmp", "lam": 3}, r"^prior\.nu: missing"),
        ({"family": "histogram", "values": []}, r"^prior\.values: must not be empty"),
        ({"family": "histogram", "values": [1, -2]}, r"^prior\.values\[1\]: must be >= 0"),
        ({"family": "histogram", "values": "1,2"}, r"^prior\.values: must be a list"),
        ({"family": "histogram", "values": [1, None]}, r"^prior\.values\[1\]: must be a number"),
        (
            {"family": "pmf", "support": [0, 1], "probs": [0.5]},
            r"^prior\.probs: has 1 entries but support has 2",
        ),
        ({"family": "pmf", "support": [0, 1], "probs": [0.5, 0.6]}, r"^prior\.probs: must sum to 1"),
        (
            {"family": "pmf", "support": [1, 1], "probs": [0.5, 0.5]},
            r"^prior\.support: values must be distinct",
        ),
        ({"family": "pmf", "support": [0, 1]}, r"^prior\.probs: missing"),
        ({"family": "normal", "mean": 1, "std": 0}, r"^prior\.std: must be > 0"),
        ({"family": "normal", "std": 1}, r"^prior\.mean: missing"),
    ],
)
def test_prior_from_spec_errors_name_the_field(spec, message):
    with pytest.raises(PlanningError, match=message) as info:
        prior_from_spec(spec)
    assert "\n" not in str(info.value)
    assert info.value.__suppress_context__


def test_field_prefix_and_parse_errors():
    with pytest.raises(PlanningError, match=r"^prior\.r1\.lam: must be > 0"):
        prior_from_spec({"family": "poisson", "lam": -1}, "prior.r1")
    with pytest.raises(PlanningError, match=r"prior\.lam: not a number: 'x'"):
        parse_prior("poisson:lam=x")
    with pytest.raises(PlanningError, match="expected key=value"):
        parse_prior("poisson:lam")
    with pytest.raises(PlanningError, match="unknown family"):
        parse_prior("weibull:k=1")
    with pytest.raises(PlanningError, match="empty"):
        parse_prior("  ")
