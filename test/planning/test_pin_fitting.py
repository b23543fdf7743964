"""Pins of the prior fits: the value checks entry by entry, the CMP search box at its edges, the
moment-based start worked by hand, the fits' optimality against independent objectives, and the
hyperprior forms of each fitted family."""

from __future__ import annotations

import math
import sys

import numpy as np
import pytest
from pin_helpers import BIG, NEG, message
from scipy import special

from marsupial_deploy_ros.planning import fitting
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.fitting import (
    check_values,
    fit_cmp,
    fit_histogram,
    fit_poisson,
    fit_prior,
    hyperprior_of,
)
from marsupial_deploy_ros.planning.learning import CMPRefit, DirichletPmf, PoissonGamma, poisson_gamma
from marsupial_deploy_ros.planning.priors import CMP, Histogram, Poisson, cmp, pmf


def test_check_values_accepts_numbers_of_every_kind():
    arr = check_values((0, 1.5, np.int64(3), np.float32(2.5)))
    assert arr.dtype == np.float64 and arr.tolist() == [0.0, 1.5, 3.0, 2.5]
    assert check_values(np.array([2, 0]), integer=True).tolist() == [2.0, 0.0]
    assert check_values([4.0], integer=True).tolist() == [4.0]


@pytest.mark.parametrize(
    ("values", "kwargs", "match"),
    [
        ("12", {}, r"^values: must be a list of numbers, got str$"),
        (b"12", {}, r"^values: must be a list of numbers, got bytes$"),
        ({1: 2}, {}, r"^values: must be a list of numbers, got dict$"),
        (3, {}, r"^values: must be a list of numbers, got int$"),
        ([1, True], {}, r"^values\[1\]: must be a number, got True$"),
        ([1, "2"], {}, r"^values\[1\]: must be a number, got '2'$"),
        ([1, None], {}, r"^values\[1\]: must be a number, got None$"),
        ([math.inf], {}, r"^values\[0\]: must be finite, got inf$"),
        ([1, math.nan], {}, r"^values\[1\]: must be finite, got nan$"),
        ([2, -1], {}, r"^values\[1\]: must be >= 0, got -1$"),
        ([-1e-300], {}, r"^values\[0\]: must be >= 0"),
        ([1, 2.5], {"integer": True}, r"^values\[1\]: Poisson/CMP fits need integer counts, got 2.5"),
        ([], {}, r"^values: no values to fit$"),
        (np.array([]), {}, r"^values: no values to fit$"),
        ([-1], {"field": "x"}, r"^x\[0\]: must be >= 0"),
        ("a", {"field": "x"}, r"^x: must be a list"),
    ],
)
def test_check_values_errors_name_the_entry(values, kwargs, match):
    with pytest.raises(PlanningError, match=match):
        check_values(values, **kwargs)


def test_check_values_accepts_zero_and_non_integers_unless_asked():
    assert check_values([0.0, 2.5]).tolist() == [0.0, 2.5]


def test_fit_poisson_and_histogram_values():
    p = fit_poisson([0, 1, 1, 4])
    assert type(p) is Poisson and p.lam == 1.5
    assert fit_poisson([0, 0, 1]).lam == pytest.approx(1 / 3, rel=1e-15)
    with pytest.raises(PlanningError, match=r"^values: all zero; a Poisson prior needs lam > 0$"):
        fit_poisson([0])
    h = fit_histogram([2.5, 0, 2.5, 7])
    assert type(h) is Histogram and h.values == (2.5, 0.0, 2.5, 7.0)
    v, q = h.support()
    assert v.tolist() == [0.0, 2.5, 7.0] and q.tolist() == [0.25, 0.5, 0.25]
    assert fit_histogram([0]).support()[0].tolist() == [0.0]


def test_search_box_edges():
    lo_lam, hi_lam = math.log(1e-6), math.log(1e3)
    lo_nu, hi_nu = math.log(1e-2), math.log(5.0)
    assert fitting.LOG_LAM_BOUNDS == (lo_lam, hi_lam) and fitting.LOG_NU_BOUNDS == (lo_nu, hi_nu)
    feasible = fitting._feasible
    for theta in [(lo_lam, 0.0), (hi_lam, 0.0), (0.0, lo_nu), (0.0, hi_nu), (hi_lam, hi_nu)]:
        assert feasible(np.array(theta)), theta
    for theta in [(lo_lam - 1e-9, 0.0), (hi_lam + 1e-9, 0.0), (0.0, lo_nu - 1e-9), (0.0, hi_nu + 1e-9)]:
        assert not feasible(np.array(theta)), theta
    # the mode lam^(1/nu) at most 1e9: with nu = 0.05, log lam <= 0.05 log 1e9 = 1.036
    nu = math.log(0.05)
    assert feasible(np.array([0.05 * math.log(1e9) - 1e-9, nu]))
    assert not feasible(np.array([0.05 * math.log(1e9) + 1e-9, nu]))


def _start_by_hand(x):
    mean, var = float(np.mean(x)), float(np.var(x))
    nu = 5.0 if var == 0 else min(5.0, max(0.05, mean / var))
    base = max(mean + (nu - 1) / (2 * nu), 1e-3)
    return nu * math.log(base), nu


@pytest.mark.parametrize(
    ("x", "nu"),
    [
        ([1, 2, 3, 6], 3 / 3.5),  # mean 3, var 3.5
        ([4, 4], 5.0),  # no spread: the upper limit
        ([10, 10, 10, 11], 5.0),  # mean / var = 54.7: clipped to 5
        ([0] * 99 + [100], 0.05),  # mean / var = 0.0101: clipped to 0.05 (and the base to 1e-3)
        ([0, 0, 0, 1], 0.25 / 0.1875),
    ],
)
def test_moment_start_by_hand(x, nu):
    log_lam, want_nu = _start_by_hand(x)
    assert want_nu == pytest.approx(nu, rel=1e-12)
    got = fitting._start(np.asarray(x, dtype=float))
    assert got[1] == pytest.approx(math.log(nu), rel=1e-12, abs=1e-15)
    assert got[0] == pytest.approx(min(max(log_lam, math.log(1e-6)), math.log(1e3)), rel=1e-12, abs=1e-15)


def test_moment_start_clips_log_lam_to_the_box():
    got = fitting._start(np.array([40.0, 40.0]))  # nu = 5, base 40.4: 5 log 40.4 = 18.5 > log 1e3
    assert got.tolist() == pytest.approx([math.log(1e3), math.log(5.0)], rel=1e-15)
    assert fitting._start(np.array([0.0] * 99 + [100.0]))[0] == pytest.approx(
        0.05 * math.log(1e-3), rel=1e-12
    )


def _cmp_log_pmf(lam, nu, x):
    ks = np.arange(0, 400)
    logs = ks * math.log(lam) - nu * special.gammaln(ks + 1.0)
    return x * math.log(lam) - nu * special.gammaln(x + 1.0) - special.logsumexp(logs)


def test_mle_fit_matches_the_sample_moments():
    """The CMP maximum-likelihood fit (inside the box) equates E[X] and E[log X!] with the sample's."""
    values = np.array([3, 5, 4, 9, 2, 4, 6, 4, 5, 3, 7, 4, 1, 5, 4, 6])
    fit = fit_cmp(values, "mle")
    v = np.arange(0, 400)
    p = np.exp(_cmp_log_pmf(fit.lam, fit.nu, v))
    assert float(np.dot(v, p)) == pytest.approx(values.mean(), rel=1e-5)
    assert float(np.dot(special.gammaln(v + 1.0), p)) == pytest.approx(
        special.gammaln(values + 1.0).mean(), rel=1e-5
    )
    assert fit_prior(values.tolist(), "cmp", "mle").lam == fit.lam


def test_mse_fit_is_a_local_minimum_of_the_mse():
    values = np.array([0, 1, 1, 2, 2, 2, 3, 3, 4, 6, 2, 1, 0, 2, 3])
    grid = np.arange(0, values.max() + 1)
    freq = np.bincount(values, minlength=grid.size) / values.size

    def mse(lam, nu):
        return float(np.mean((np.exp(_cmp_log_pmf(lam, nu, grid)) - freq) ** 2))

    fit = fit_cmp(values)  # mse is the default, for fit_prior too
    again = fit_prior(values, "cmp")
    assert (again.lam, again.nu) == (fit.lam, fit.nu)
    best = mse(fit.lam, fit.nu)
    for dl, dn in [(1e-3, 0), (-1e-3, 0), (0, 1e-3), (0, -1e-3), (1e-3, 1e-3), (-1e-3, -1e-3)]:
        assert best <= mse(fit.lam * math.exp(dl), fit.nu * math.exp(dn)) + 1e-15


def test_cmp_fit_with_one_value_seen_stays_feasible():
    fit = fit_cmp([3, 3, 3, 3], "mle")
    assert type(fit) is CMP
    assert math.log(1e-6) <= math.log(fit.lam) <= math.log(1e3) and 1e-2 <= fit.nu <= 5.0
    assert fit.mean() == pytest.approx(3.0, rel=0.1)
    with pytest.raises(PlanningError, match=r"^values: all zero; a CMP prior needs lam > 0$"):
        fit_cmp([0, 0])
    with pytest.raises(PlanningError, match=r"^method: must be one of mse, mle, got 'MSE'$"):
        fit_cmp([1, 2], "MSE")
    with pytest.raises(PlanningError, match=r"^values\[0\]: Poisson/CMP fits need integer"):
        fit_cmp([0.5, 2])


def test_fit_prior_dispatch():
    assert type(fit_prior([1, 3], "poisson")) is Poisson and fit_prior([1, 3], "poisson").lam == 2.0
    assert type(fit_prior([1.5, 3], "histogram")) is Histogram
    with pytest.raises(
        PlanningError, match=r"^family: must be one of poisson, cmp, histogram, got 'Poisson'$"
    ):
        fit_prior([1, 3], "Poisson")


def test_hyperprior_forms():
    pg = hyperprior_of(Poisson(2.5), 4)
    assert type(pg) is PoissonGamma and (pg.shape, pg.rate) == (10.0, 4.0)
    assert pg is poisson_gamma(10.0, 4.0)
    assert pg.mean() == pytest.approx(2.5, rel=1e-12)
    cr = hyperprior_of(cmp(3.0, 0.7), 2.5)
    assert type(cr) is CMPRefit and (cr.lam, cr.nu, cr.weight, cr.observed) == (3.0, 0.7, 2.5, ())
    d = hyperprior_of(Histogram([1, 2, 2, 5]), 8)
    assert type(d) is DirichletPmf
    assert d.atoms == (1.0, 2.0, 5.0) and d.concentration == (2.0, 4.0, 2.0)
    assert hyperprior_of(Poisson(2.0), 0.5).rate == 0.5
    with pytest.raises(PlanningError, match=r"^family: no hyperprior form for Pmf$"):
        hyperprior_of(pmf([1, 2], [0.5, 0.5]), 1)


@pytest.mark.parametrize("weight", [0, -1, True, False, "2", None, math.nan, math.inf, -math.inf])
def test_hyperprior_weight_errors(weight):
    with pytest.raises(PlanningError, match=r"^weight: must be a number > 0, got "):
        hyperprior_of(Poisson(2.0), weight)


class _Spy:
    """Records each Nelder-Mead call of the CMP fit; ``replace`` maps a call index to the point it
    should report instead of its own result (to see which start the fit keeps)."""

    def __init__(self, monkeypatch, replace=None):
        self.calls: list[dict] = []
        self.replace = replace or {}
        real = fitting.optimize.minimize

        def minimize(fun, x0, **kwargs):
            res = real(fun, x0, **kwargs)
            i = len(self.calls)
            self.calls.append({"fun": fun, "x0": np.array(x0), "kwargs": kwargs, "x": res.x.copy()})
            if i in self.replace:
                res.x = np.asarray(self.replace[i](self.calls), dtype=float)
            return res

        monkeypatch.setattr(fitting.optimize, "minimize", minimize)


VALUES = [0, 1, 1, 2, 2, 2, 3, 3, 4, 6, 2, 1, 0, 2, 3]


@pytest.mark.parametrize("method", ["mse", "mle"])
def test_cmp_fit_search_settings(monkeypatch, method):
    """Two Nelder-Mead searches (the moment start, then Poisson's), on the objective scaled by 1e6 for
    the mse (so that fatol = 1e-12 still means something) and unscaled for the mle."""
    spy = _Spy(monkeypatch)
    fit_cmp(VALUES, method)
    assert len(spy.calls) == 2
    x = np.asarray(VALUES, dtype=float)
    start = fitting._start(x)
    assert spy.calls[0]["x0"].tolist() == start.tolist()
    assert spy.calls[1]["x0"].tolist() == [math.log(x.mean()), 0.0]
    for call in spy.calls:
        assert call["kwargs"] == {
            "method": "Nelder-Mead",
            "options": {"xatol": 1e-7, "fatol": 1e-12, "maxiter": 4000},
        }
    grid = np.arange(0, x.max() + 1)
    counts = np.bincount(x.astype(int), minlength=grid.size)
    for theta in ([0.5, 0.1], [1.0, -0.3], [2.0, 0.4]):
        lam, nu = math.exp(theta[0]), math.exp(theta[1])
        lp = _cmp_log_pmf(lam, nu, grid)
        if method == "mse":
            want = 1e6 * float(np.mean((np.exp(lp) - counts / x.size) ** 2))
        else:
            want = -float(np.dot(counts, lp)) / x.size
        assert spy.calls[0]["fun"](np.array(theta)) == pytest.approx(want, rel=1e-9)
    # outside the box the objective is a wall
    assert spy.calls[0]["fun"](np.array([math.log(1e4), 0.0])) >= 1e30


@pytest.mark.parametrize("better", [0, 1])
def test_cmp_fit_keeps_the_better_start(monkeypatch, better):
    # the other search reports its start point, which is worse than the search's own result
    spy = _Spy(monkeypatch, replace={1 - better: lambda calls: calls[-1]["x0"]})
    fit = fit_cmp(VALUES, "mle")
    want = spy.calls[better]["x"]
    assert (math.log(fit.lam), math.log(fit.nu)) == pytest.approx(tuple(want), rel=1e-12, abs=1e-12)


def test_cmp_fit_starts_are_clipped_to_the_box(monkeypatch):
    spy = _Spy(monkeypatch)
    fit = fit_cmp([1500, 2500, 2100, 1900], "mle")
    # the Poisson start log(mean) = log 2000 lies beyond log 1e3: it starts on the edge
    assert spy.calls[1]["x0"].tolist() == [math.log(1e3), 0.0]
    assert spy.calls[0]["x0"].tolist() == fitting._start(np.array([1500.0, 2500, 2100, 1900])).tolist()
    assert fit.mean() == pytest.approx(2000.0, rel=0.01)


def test_fit_prior_reads_the_family_by_value():
    """A family name built at run time (not the interned literal) selects the same fit."""
    family = "".join(["histo", "gram"])
    assert family == "histogram" and family is not "histogram"  # noqa: F632
    assert type(fit_prior([1.5, 3], family)) is Histogram
    assert type(fit_prior([1, 3], "".join(["pois", "son"]))) is Poisson
    assert type(fit_prior([1, 3, 3, 5], "".join(["c", "mp"]))) is CMP


@pytest.mark.parametrize("values", [[0, 0, 1], [0, 0, 0, 2, 0, 0, 0, 0, 0, 0]])
def test_the_poisson_start_of_a_mean_below_one(monkeypatch, values):
    """The second search starts at (log mean, 0) also for a mean below 1 (the floor is 1e-3)."""
    spy = _Spy(monkeypatch)
    fit_cmp(values, "mle")
    assert spy.calls[1]["x0"].tolist() == pytest.approx([math.log(np.mean(values)), 0.0], rel=1e-15)


def test_values_and_weights_beyond_float64_and_huge_quotations_are_one_line():
    # an integer beyond float64 is not finite (no OverflowError), and every quotation is brief
    assert message(check_values, [10**400]) == f"values[0]: must be finite, got {BIG}"
    assert message(check_values, [1, -(10**400)]) == f"values[1]: must be finite, got {NEG}"
    assert message(check_values, [np.int64(-3)]) == "values[0]: must be >= 0, got -3"
    assert message(check_values, [np.float64(2.5)], integer=True).startswith(
        "values[0]: Poisson/CMP fits need integer counts, got 2.5 (use"
    )
    assert message(check_values, ["x" * 10**5]).startswith("values[0]: must be a number, got 'xxx")
    assert len(message(check_values, ["x" * 10**5])) < 100
    assert check_values([sys.float_info.max]).tolist() == [sys.float_info.max]
    assert message(hyperprior_of, Poisson(2.0), 10**400) == f"weight: must be a number > 0, got {BIG}"
    assert message(hyperprior_of, Poisson(2.0), -(10**400)) == f"weight: must be a number > 0, got {NEG}"
    # the largest float passes the weight's check; the prior's own range then refuses its shape
    assert message(hyperprior_of, Poisson(2.0), sys.float_info.max).startswith("prior.shape: ")
    assert hyperprior_of(Poisson(2.0), 1e11).rate == 1e11
    assert message(fit_cmp, [1, 2], "m" * 10**5).startswith("method: must be one of mse, mle, got 'mmm")
    assert len(message(fit_prior, [1, 2], "f" * 10**5)) < 120
