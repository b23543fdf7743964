"""Fitting priors to values, and reading values from lists, CSV, YAML/JSON and recordings."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import special

from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.fitting import (
    fit_cmp,
    fit_histogram,
    fit_poisson,
    fit_prior,
)
from marsupial_deploy_ros.planning.priors import CMP, Histogram, Poisson, cmp


def cmp_pmf_direct(lam, nu, k_max):
    logs = np.array([x * math.log(lam) - nu * math.lgamma(x + 1) for x in range(k_max + 1)])
    w = np.exp(logs - logs.max())
    big = np.array([x * math.log(lam) - nu * math.lgamma(x + 1) for x in range(k_max + 1, 4 * k_max + 200)])
    z = w.sum() + np.exp(big - logs.max()).sum()
    return w / z


def mse(lam, nu, values):
    k = int(max(values))
    freq = np.bincount(np.asarray(values, dtype=int), minlength=k + 1) / len(values)
    return float(np.mean((cmp_pmf_direct(lam, nu, k) - freq) ** 2))


def loglik(lam, nu, values):
    x = np.asarray(values, dtype=float)
    logs = np.array([v * math.log(lam) - nu * math.lgamma(v + 1) for v in range(int(x.max()) * 4 + 200)])
    log_z = float(special.logsumexp(logs))
    return float(np.sum(x * math.log(lam) - nu * special.gammaln(x + 1) - log_z))


def test_fit_poisson_is_the_mean():
    p = fit_poisson([1, 2, 3, 6])
    assert isinstance(p, Poisson) and p.lam == pytest.approx(3.0)
    with pytest.raises(PlanningError, match="all zero"):
        fit_poisson([0, 0])
    with pytest.raises(PlanningError, match=r"values\[1\]: Poisson/CMP fits need integer counts"):
        fit_poisson([1, 2.5])


def test_fit_histogram():
    h = fit_histogram([3, 1, 3])
    assert isinstance(h, Histogram)
    np.testing.assert_allclose(h.support()[1], [1 / 3, 2 / 3])
    with pytest.raises(PlanningError, match=r"values\[0\]: must be >= 0"):
        fit_histogram([-1])
    with pytest.raises(PlanningError, match="no values to fit"):
        fit_histogram([])


@pytest.mark.parametrize(("lam", "nu"), [(3.0, 0.6), (50.0, 2.0), (4.0, 1.0)])
def test_fit_cmp_recovers_parameters(lam, nu):
    values = cmp(lam, nu).sample(np.random.default_rng(7), 5000)
    for method in ("mle", "mse"):
        fit = fit_cmp(values, method)
        assert isinstance(fit, CMP)
        # Means agree closely; parameters within sampling error (lam and nu trade off along a ridge).
        assert fit.mean() == pytest.approx(values.mean(), rel=0.03)
        assert fit.nu == pytest.approx(nu, rel=0.15), method
        assert math.log(fit.lam) == pytest.approx(math.log(lam), rel=0.15, abs=0.15), method


def test_fit_cmp_optimises_its_objective():
    values = cmp(6.0, 0.8).sample(np.random.default_rng(1), 800)
    f_mse = fit_cmp(values, "mse")
    f_mle = fit_cmp(values, "mle")
    # Each fit is at least as good as the truth and as the other fit, measured by independent code.
    assert mse(f_mse.lam, f_mse.nu, values) <= mse(6.0, 0.8, values) + 1e-12
    assert mse(f_mse.lam, f_mse.nu, values) <= mse(f_mle.lam, f_mle.nu, values) + 1e-12
    assert loglik(f_mle.lam, f_mle.nu, values) >= loglik(6.0, 0.8, values) - 1e-6
    assert loglik(f_mle.lam, f_mle.nu, values) >= loglik(f_mse.lam, f_mse.nu, values) - 1e-6


def test_fit_cmp_on_poisson_data_has_nu_near_one():
    values = np.random.default_rng(3).poisson(5.0, 4000)
    fit = fit_cmp(values, "mle")
    assert fit.nu == pytest.approx(1.0, abs=0.08)


def test_fit_errors():
    with pytest.raises(PlanningError, match=r"^method: must be one of mse, mle"):
        fit_cmp([1, 2], "lsq")
    with pytest.raises(PlanningError, match=r"^family: must be one of poisson, cmp, histogram"):
        fit_prior([1, 2], "normal")
    with pytest.raises(PlanningError, match="all zero"):
        fit_cmp([0, 0, 0])
    assert isinstance(fit_prior([1, 2], "histogram"), Histogram)
