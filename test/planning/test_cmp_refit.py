"""The CMP refit of a ``cmp_refit`` prior: the maximum-likelihood fit within the CMP box (against an
independent grid + bounded quasi-Newton search), also when the optimum lies on the box's edge, and
its warm start (from the previous stage's fit) giving the cold fit in fewer iterations."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import optimize

from marsupial_deploy_ros.planning.learning import CMPRefit, refit_cmp, refit_cmp_counted, uncertain_from_spec
from marsupial_deploy_ros.planning.priors import CMP, LOG_LAM_BOUNDS, LOG_NU_BOUNDS


def _nll(lam: float, nu: float, start: CMP, weight: float, observed: list) -> float:
    """Pooled negative log-likelihood: weight x E_start[-log f] + sum of -log f over the values; inf
    where CMP(lam, nu) has no exact normaliser."""
    try:
        c = CMP(lam, nu)
    except (OverflowError, ValueError):
        return math.inf
    if c.log_normaliser is None:
        return math.inf
    v0, p0 = start.support()
    vals = np.array([v for v, _ in observed], dtype=float)
    counts = np.array([k for _, k in observed], dtype=float)
    return -(weight * float(np.dot(p0, c.logpmf(v0))) + float(np.dot(counts, c.logpmf(vals))))


def _reference(start: CMP, weight: float, observed: list) -> float:
    """The smallest pooled NLL found by a 16 x 16 grid over the box, polished by L-BFGS-B in it."""

    def f(x: np.ndarray) -> float:
        value = _nll(math.exp(x[0]), math.exp(x[1]), start, weight, observed)
        return value if math.isfinite(value) else 1e30

    grid = [
        np.array([a, b]) for a in np.linspace(*LOG_LAM_BOUNDS, 16) for b in np.linspace(*LOG_NU_BOUNDS, 16)
    ]
    best = min(grid, key=f)
    res = optimize.minimize(f, best, method="L-BFGS-B", bounds=[LOG_LAM_BOUNDS, LOG_NU_BOUNDS])
    return min(f(best), float(res.fun))


CASES = {
    # every value 30: the optimum lies beyond lam's bound, on the box's edge lam = 1e3 (nu ~ 2.03)
    "edge lam": (CMP(3.0, 1.0), 1e-3, [(30.0, 200)]),
    "under-dispersed": (
        CMP(3.0, 0.7),
        10.0,
        [(8.0, 1), (9.0, 1), (10.0, 1), (11.0, 2), (12.0, 1), (15.0, 1)],
    ),
    "all zero": (CMP(3.0, 1.0), 5.0, [(0.0, 50)]),
    "over-dispersed": (CMP(2.0, 0.5), 1.0, [(1.0, 3), (40.0, 2)]),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_refit_is_the_maximum_likelihood_fit_in_the_box(case):
    start, weight, observed = CASES[case]
    fit = refit_cmp(start, weight, observed)
    got = _nll(fit.lam, fit.nu, start, weight, observed)
    want = _reference(start, weight, observed)
    assert got <= want + 1e-9 * max(1.0, abs(want))
    assert math.log(1e-6) - 1e-12 <= math.log(fit.lam) <= math.log(1e3) + 1e-12
    assert 1e-2 - 1e-12 <= fit.nu <= 5.0 + 1e-12


def test_edge_optimum_is_found():
    start, weight, observed = CASES["edge lam"]
    fit = refit_cmp(start, weight, observed)
    assert fit.lam == pytest.approx(1e3, rel=1e-9)
    assert fit.nu == pytest.approx(math.log(1e3) / math.log(30.5), rel=0.02)  # mode lam^(1/nu) ~ 30


def test_warm_started_refit_is_the_cold_fit_in_fewer_iterations():
    """Along a mission, each posterior's refit starts from the fit it updates: the fit is the cold one
    (started from the borrowed fit) within tolerance, in fewer iterations over the mission; the first
    refit starts from the borrowed fit itself, as the cold one does."""
    values = [11, 7, 12, 9, 10, 14, 8, 9, 13, 10, 6, 11]
    spec = {"family": "cmp_refit", "lam": 2.7, "nu": 0.65, "weight": 3.5}
    prior = uncertain_from_spec(spec)
    assert prior.fit is prior.start and prior.iterations == 0  # no values: the borrowed fit
    warm_total = cold_total = 0
    for k, x in enumerate(values):
        prior = prior.posterior([x])
        assert isinstance(prior, CMPRefit)
        cold = CMPRefit(2.7, 0.65, 3.5, prior.observed)  # from the borrowed fit
        assert prior.fit.lam == pytest.approx(cold.fit.lam, rel=1e-8)
        assert prior.fit.nu == pytest.approx(cold.fit.nu, rel=1e-8)
        if k == 0:
            assert prior.iterations == cold.iterations
        warm_total += prior.iterations
        cold_total += cold.iterations
    assert warm_total < cold_total


def test_refit_counted_from_its_own_optimum_takes_at_most_one_step():
    start, weight, observed = CASES["under-dispersed"]
    fit, steps = refit_cmp_counted(start, weight, observed)
    assert steps > 1
    again, more = refit_cmp_counted(start, weight, observed, init=fit)
    assert more <= 1
    assert again.lam == pytest.approx(fit.lam, rel=1e-10) and again.nu == pytest.approx(fit.nu, rel=1e-10)


@pytest.mark.parametrize(
    ("lam", "nu"), [(4.0, 1.0), (3.0, 0.7), (20.0, 1.5), (0.5, 1.0), (1e-6, 5.0), (7.3, 0.33)]
)
def test_a_cmp_cut_from_a_wider_window_is_the_cmp_itself(lam, nu):
    """The window a refit keeps serves the fit: cut from it (no search), the CMP has the same support,
    probabilities and normaliser as one built alone; its log Z is scipy's log-sum-exp over the window."""
    from scipy import special

    from marsupial_deploy_ros.planning.priors import CMPTerms

    alone = CMP(lam, nu)
    wide = CMPTerms(max(0, alone.terms.lo - 37), alone.terms.hi + 41)
    cut = CMP(lam, nu, wide)
    assert cut.terms is wide
    assert np.array_equal(cut.support()[0], alone.support()[0])
    assert np.array_equal(cut.support()[1], alone.support()[1])
    assert cut.log_normaliser == alone.log_normaliser
    x = alone.terms.x
    want = float(special.logsumexp(x * math.log(lam) - nu * special.gammaln(x + 1.0)))
    assert alone.log_normaliser == pytest.approx(want, rel=1e-15, abs=1e-300)


def test_a_window_that_does_not_hold_the_cmp_is_not_used():
    from marsupial_deploy_ros.planning.priors import CMPTerms

    alone = CMP(30.0, 1.0)
    narrow = CMPTerms(alone.terms.lo + 5, alone.terms.hi)
    assert narrow.within(30.0, 1.0) is None
    assert not narrow.covers(math.log(30.0), 1.0, narrow.log_weights(math.log(30.0), 1.0))
    built = CMP(30.0, 1.0, narrow)
    assert np.array_equal(built.support()[0], alone.support()[0]) and built.terms is not narrow


def test_refits_along_a_mission_search_few_windows(monkeypatch):
    """Each refit starts in the window its warm start was fitted in (widened when searched) and searches
    for a new one only when a candidate leaves it: along a mission almost no refit searches one (the
    Newton steps, 46 here, each searched one before)."""
    import marsupial_deploy_ros.planning.priors as priors_module
    from marsupial_deploy_ros.planning.learning import forget_posteriors

    forget_posteriors()
    prior = uncertain_from_spec({"family": "cmp_refit", "lam": 2.7, "nu": 0.65, "weight": 3.5})
    searches = []
    real = priors_module.cmp_window
    monkeypatch.setattr(priors_module, "cmp_window", lambda lam, nu: searches.append(lam) or real(lam, nu))
    steps = 0
    for x in [11, 7, 12, 9, 10, 14, 8, 9, 13, 10, 6, 11]:
        prior = prior.posterior([x])
        steps += prior.iterations
    assert steps > 30 and len(searches) <= 2
