"""normal_gamma: the conjugate posterior and its Student-t predictive against a brute-force posterior on
a (mu, tau) grid, the truncated mean against quadrature, memoised states and the spec forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, stats

from marsupial_deploy_ros.experiments.sweep import evaluate
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.learning import NG_BINS, normal_gamma
from marsupial_deploy_ros.planning.priors import parse_prior, prior_from_spec
from marsupial_deploy_ros.planning.problem import Problem

VALUES = [400.0, 310.0, 520.0, 455.0, 380.0]


def brute_predictive(mean0: float, var0: float, weight: float, xs: list[float], qs: np.ndarray):
    """Predictive mean and P(X > q) given X >= 0, integrating prior x likelihood over a (mu, tau) grid."""
    k0, a0 = weight, (weight + 1.0) / 2.0
    b0 = a0 * var0
    x = np.asarray(xs)
    xbar, s = x.mean(), x.std()
    mu = np.linspace(xbar - 8 * s, xbar + 8 * s, 801)
    tau = np.exp(np.linspace(math.log(1e-3 / s**2), math.log(1e2 / s**2), 801))
    M, T = np.meshgrid(mu, tau, indexing="ij")
    logp = (a0 - 1) * np.log(T) - b0 * T + 0.5 * np.log(T) - 0.5 * k0 * T * (M - mean0) ** 2
    logp += 0.5 * x.size * np.log(T) - 0.5 * T * ((x[None, None, :] - M[..., None]) ** 2).sum(-1)
    w = np.exp(logp - logp.max()) * T  # log-spaced tau: d tau = tau d log tau
    w /= w.sum()
    sd = 1.0 / np.sqrt(T)
    kept = (w * stats.norm.sf(0.0, M, sd)).sum()  # the predictive is truncated to values >= 0
    sf = np.array([(w * stats.norm.sf(q, M, sd)).sum() for q in qs]) / kept
    mean = (w * (M * stats.norm.sf(0.0, M, sd) + sd * stats.norm.pdf(M / sd))).sum() / kept
    return float(mean), sf


def test_posterior_predictive_matches_the_brute_force_posterior():
    post = normal_gamma(210.0, 210.0, 1.0).posterior(VALUES)
    qs = np.array([300.0, 450.0, 600.0, 800.0])
    mean, sf = brute_predictive(210.0, 210.0, 1.0, VALUES, qs)
    v, p = post.support()
    ours = np.array([p[v > q].sum() for q in qs])
    # equal-probability atoms: P(X > q) is resolved to 1 / NG_BINS
    np.testing.assert_allclose(ours, sf, atol=1.5 / NG_BINS)
    assert post.mean() == pytest.approx(mean, rel=1e-3)


def test_truncated_mean_is_exact():
    post = normal_gamma(5.0, 30.0, 2.0).posterior([0.0, 1.0, 9.0])
    mu, kappa, alpha, beta = post.hyper
    t = stats.t(2 * alpha, mu, math.sqrt(beta * (kappa + 1) / (alpha * kappa)))
    want = integrate.quad(lambda x: x * t.pdf(x), 0, np.inf)[0] / t.sf(0)
    assert post.mean() == pytest.approx(want, rel=1e-9)
    assert post.support()[0].min() >= 0


def test_posterior_state_is_memoised_and_order_free():
    prior = normal_gamma(210.0, 210.0, 1.0)
    a = prior.posterior(VALUES)
    assert a is prior.posterior(VALUES[::-1]) is prior.posterior(VALUES[:2]).posterior(VALUES[2:])
    assert prior.posterior([]) is prior
    assert prior.posterior([np.nan]) is prior
    assert prior_from_spec(a.to_spec()) is a
    assert a.to_spec()["observed"] == [5.0, sum(VALUES), float(np.dot(VALUES, VALUES))]


def test_spec_forms_and_errors():
    assert parse_prior("normal_gamma:mean=400,var=40000,weight=2") is normal_gamma(400.0, 40000.0, 2.0)
    assert prior_from_spec({"family": "normal_gamma", "mean": 4, "var": 4}) is normal_gamma(4.0, 4.0, 1.0)
    for spec, field in (
        ({"family": "normal_gamma", "mean": 4, "var": 0}, "prior.var"),
        ({"family": "normal_gamma", "mean": -1, "var": 4}, "prior.mean"),
        ({"family": "normal_gamma", "mean": 4, "var": 4, "weight": 0}, "prior.weight"),
        ({"family": "normal_gamma", "mean": 4, "var": 4, "lam": 1}, "prior.lam"),
        ({"family": "normal_gamma", "mean": 4, "var": 4, "observed": [1, 5, 2]}, "prior.observed"),
    ):
        with pytest.raises(PlanningError, match=field):
            prior_from_spec(spec)


def test_a_learning_planner_runs_on_sampled_worlds():
    prior = normal_gamma(4.0, 9.0, 2.0)
    problem = Problem.stationary(2, 1, 5, prior)
    res = evaluate(problem, "ssap", 3, seed=1)
    assert len(res.rewards) == 3 and np.all(res.rewards >= 0)
