"""Uncertain priors: posterior predictives against scipy, Monte Carlo over the hyperprior and hand sums."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import optimize, special, stats

from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.learning import (
    CMPRefit,
    DirichletPmf,
    PoissonGamma,
    UncertainPrior,
    poisson_gamma,
)
from marsupial_deploy_ros.planning.priors import CMP, Prior, parse_prior, prior_from_spec
from marsupial_deploy_ros.planning.ssap import compute_thresholds


@pytest.mark.parametrize(("shape", "rate"), [(8.0, 2.0), (0.5, 0.1), (200.0, 5.0), (3.0, 30.0)])
def test_poisson_gamma_predictive_is_negative_binomial(shape, rate):
    prior = poisson_gamma(shape, rate)
    v, p = prior.support()
    ref = stats.nbinom(shape, rate / (rate + 1.0))
    assert np.max(np.abs(p - ref.pmf(v))) < 1e-12
    assert ref.cdf(v[-1]) > 1 - 1e-14 and (v[0] == 0 or ref.cdf(v[0] - 1) < 1e-14)
    assert prior.mean() == pytest.approx(shape / rate, rel=1e-10)
    # E[clip] of the truncated support against scipy's expectation of the untruncated pmf.
    for lo, hi in [(1.0, 5.0), (0.0, math.inf), (2.5, 2.5 + shape / rate)]:
        want = ref.expect(lambda x, lo=lo, hi=hi: np.clip(x, lo, hi))
        assert float(prior.expect_clip(lo, hi)) == pytest.approx(want, rel=1e-9, abs=1e-9)


def test_poisson_gamma_posterior_is_conjugate_update():
    prior = parse_prior("poisson_gamma:shape=8,rate=2")
    post = prior.posterior([3, 5, np.nan, 7])
    assert isinstance(post, PoissonGamma)
    assert (post.shape, post.rate) == (23.0, 5.0)
    assert post.state == ("poisson_gamma", 23.0, 5.0)
    # Memoised by state: the same object, hence the same thresholds cache entry.
    assert post is prior.posterior([7, 5, 3]) is parse_prior("poisson_gamma:shape=23,rate=5")
    assert prior.posterior([]) is prior
    with pytest.raises(PlanningError, match="integer counts"):
        prior.posterior([1.5])


def test_poisson_gamma_posterior_predictive_monte_carlo():
    """Importance-weighted Monte Carlo over lam ~ Gamma, conditioned on the observations (3 SE)."""
    rng = np.random.default_rng(5)
    shape, rate = 4.0, 1.0
    observed = np.array([6, 9, 7, 8])
    post = poisson_gamma(shape, rate).posterior(observed)
    lam = rng.gamma(shape, 1.0 / rate, 400_000)
    logw = stats.poisson.logpmf(observed[:, None], lam[None, :]).sum(axis=0)
    w = np.exp(logw - logw.max())
    w /= w.sum()
    # E[X_next] = E[lam | data] and P(X_next <= 5) = E[Poisson cdf(5; lam) | data].
    for f, want in [
        (lam, post.mean()),
        (stats.poisson.cdf(5, lam), float(post.dist.cdf(5))),
        # E[clip(X, 4, 10)] = 4 + sum_{k=4..9} P(X > k) for integer X.
        (
            4 + stats.poisson.sf(np.arange(4, 10)[:, None], lam[None, :]).sum(axis=0),
            float(post.expect_clip(4.0, 10.0)),
        ),
    ]:
        est = float(np.dot(w, f))
        se = math.sqrt(float(np.dot(w**2, (f - est) ** 2)))
        assert abs(est - want) < 3 * se + 1e-12


def test_poisson_gamma_marginal_sampling_monte_carlo():
    """Sampling a world (lam from the hyperprior) then a value reproduces the predictive pmf."""
    rng = np.random.default_rng(11)
    prior = poisson_gamma(3.0, 0.5)
    draws = np.array([prior.sample_world(rng).sample(rng) for _ in range(10_000)])
    for k in (0, 2, 6, 12):
        hit = (draws == k).astype(float)
        se = hit.std(ddof=1) / math.sqrt(hit.size)
        assert abs(hit.mean() - float(prior.dist.pmf(k))) < 3 * se
    clip = np.clip(draws, 3.0, 9.0)
    assert abs(clip.mean() - float(prior.expect_clip(3.0, 9.0))) < 3 * clip.std(ddof=1) / math.sqrt(clip.size)


def test_dirichlet_predictive_by_hand():
    prior = parse_prior("dirichlet:support=[0,2,5],concentration=[1,2,3]")
    assert isinstance(prior, DirichletPmf) and isinstance(prior, Prior)
    v, p = prior.support()
    assert v.tolist() == [0.0, 2.0, 5.0]
    assert p.tolist() == pytest.approx([1 / 6, 2 / 6, 3 / 6])
    post = prior.posterior([2, 2, 0, 5, 2])
    # Dirichlet-multinomial predictive: (alpha_k + n_k) / (sum alpha + n) = (2, 5, 4) / 11.
    v, p = post.support()
    assert p.tolist() == pytest.approx([2 / 11, 5 / 11, 4 / 11], abs=1e-15)
    assert float(post.expect_clip(1.0, 4.0)) == pytest.approx((2 * 1 + 5 * 2 + 4 * 4) / 11)
    # A value off the support becomes a new atom with count 1.
    extra = prior.posterior([7])
    assert extra.to_spec() == {"family": "dirichlet", "support": [0, 2, 5, 7], "concentration": [1, 2, 3, 1]}


def test_dirichlet_from_borrowed_histogram_and_pmf():
    a = parse_prior("dirichlet:values=[1,2,2,5],weight=8")
    assert a.to_spec() == {"family": "dirichlet", "support": [1, 2, 5], "concentration": [2, 4, 2]}
    b = prior_from_spec(
        {"family": "dirichlet", "support": [5, 1, 2], "probs": [0.25, 0.25, 0.5], "weight": 8}
    )
    assert b is a
    # Predictive of the borrowed form is the borrowed histogram.
    assert a.support()[1].tolist() == pytest.approx([0.25, 0.5, 0.25])


def test_dirichlet_monte_carlo_over_hyperprior():
    """Posterior predictive by importance weighting over p ~ Dirichlet (3 SE)."""
    rng = np.random.default_rng(3)
    alpha = np.array([0.5, 1.0, 2.0, 0.5])
    prior = DirichletPmf([0, 1, 3, 8], alpha)
    counts = np.array([3, 0, 1, 2])
    observed = np.repeat([0, 1, 3, 8], counts)
    post = prior.posterior(observed)
    ps = rng.dirichlet(alpha, 300_000)
    logw = (counts * np.log(np.maximum(ps, 1e-300))).sum(axis=1)
    w = np.exp(logw - logw.max())
    w /= w.sum()
    _, want = post.support()
    for k in range(4):
        est = float(np.dot(w, ps[:, k]))
        se = math.sqrt(float(np.dot(w**2, (ps[:, k] - est) ** 2)))
        assert abs(est - want[k]) < 3 * se


def test_cmp_refit_is_weighted_maximum_likelihood():
    start = CMP(3.0, 0.7)
    prior = parse_prior("cmp_refit:lam=3,nu=0.7,weight=10")
    assert isinstance(prior, CMPRefit)
    assert prior.fit is prior.start  # no values: the borrowed fit itself
    assert prior.support()[1].tolist() == start.support()[1].tolist()
    seen = [10, 12, 15, 9, 11, 11, 14, 8]
    post = prior.posterior(seen)
    assert post.to_spec()["observed"] == [[8, 1], [9, 1], [10, 1], [11, 2], [12, 1], [14, 1], [15, 1]]
    # Independent: Nelder-Mead on the pooled log-likelihood (weight x E_start[log f] + sum log f).
    v0, p0 = start.support()
    obs = np.asarray(seen, dtype=float)

    def negll(theta):
        lam, nu = math.exp(theta[0]), math.exp(theta[1])
        c = CMP(lam, nu)
        return -(10 * float(np.dot(p0, c.logpmf(v0))) + float(c.logpmf(obs).sum()))

    res = optimize.minimize(
        negll,
        [math.log(3.0), math.log(0.7)],
        method="Nelder-Mead",
        options={"xatol": 1e-9, "fatol": 1e-12, "maxiter": 5000},
    )
    assert post.fit.lam == pytest.approx(math.exp(res.x[0]), rel=1e-4)
    assert post.fit.nu == pytest.approx(math.exp(res.x[1]), rel=1e-4)
    assert negll([math.log(post.fit.lam), math.log(post.fit.nu)]) <= res.fun + 1e-8
    # Moment matching of the sufficient statistics (X, log X!).
    v, p = post.support()
    pooled = (10 * float(np.dot(v0, p0)) + obs.sum()) / (10 + obs.size)
    assert float(np.dot(v, p)) == pytest.approx(pooled, rel=1e-8)
    lf = special.gammaln(obs + 1)
    pooled2 = (10 * float(np.dot(special.gammaln(v0 + 1), p0)) + lf.sum()) / (10 + obs.size)
    assert float(np.dot(special.gammaln(v + 1), p)) == pytest.approx(pooled2, rel=1e-8)
    # The posterior's spec round-trips (what prior_out writes).
    assert prior_from_spec(post.to_spec()) is post


def test_uncertain_priors_plug_into_ssap_thresholds():
    """The predictive is an ordinary discrete Prior: thresholds equal those of the same pmf as a pmf."""
    prior = poisson_gamma(6.0, 1.5).posterior([2, 5, 4])
    v, p = prior.support()
    plain = prior_from_spec({"family": "pmf", "support": v.tolist(), "probs": (p / p.sum()).tolist()})
    a = compute_thresholds(prior, 20, 3)
    b = compute_thresholds(plain, 20, 3)
    assert np.allclose(a.table, b.table, rtol=1e-12, atol=1e-12)
    assert isinstance(prior, UncertainPrior)
    assert hash(prior) == hash(poisson_gamma(17.0, 4.5))


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("poisson_gamma:shape=0,rate=1", r"prior\.shape: must be > 0"),
        ("poisson_gamma:shape=1", r"prior\.rate: missing"),
        ("poisson_gamma:shape=1,rate=1,lam=2", r"prior\.lam: unknown field for family poisson_gamma"),
        ("dirichlet:support=[0,1],concentration=[1]", r"prior\.concentration: has 1 entries"),
        ("dirichlet:support=[0,1],concentration=[1,0]", r"concentration: every entry must be > 0"),
        ("dirichlet:values=[1,2]", r"prior\.weight: missing"),
        ("dirichlet:support=[1,1],concentration=[1,1]", r"support: values must be distinct"),
        ("dirichlet:weight=3", r"needs support \+ concentration"),
        ("dirichlet:support=[0,1,concentration=[1,1]", r"unbalanced brackets"),
        ("cmp_refit:lam=3,nu=9", r"prior\.nu: must be in \(0, 5\]"),
        ("cmp_refit:lam=3,nu=0.5,weight=-1", r"prior\.weight: must be > 0"),
        ("gamma:shape=1", r"unknown family 'gamma'"),
    ],
)
def test_bad_uncertain_specs_name_the_field(text, match):
    with pytest.raises(PlanningError, match=match):
        parse_prior(text)


def test_bad_cmp_refit_observed():
    with pytest.raises(PlanningError, match=r"prior\.observed\[0\]"):
        prior_from_spec({"family": "cmp_refit", "lam": 3, "nu": 1, "observed": [[1.5, 1]]})
