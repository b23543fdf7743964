"""Fit a prior to recorded decision-point values (thesis Sec. 3.3.3: Poisson, CMP by MSE, histogram).

The values are a sequence of numbers; reading them from files and recordings is ``io.values``.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import optimize, special

from marsupial_deploy_ros.planning.errors import PlanningError, brief
from marsupial_deploy_ros.planning.priors import (
    CMP,
    CMP_EXACT_MODE,
    LOG_LAM_BOUNDS,
    LOG_NU_BOUNDS,
    Histogram,
    Poisson,
    cmp_log_normaliser,
    prior_from_spec,
)

FIT_FAMILIES = ("poisson", "cmp", "histogram")
CMP_METHODS = ("mse", "mle")
_LARGEST = sys.float_info.max  # a weight above it (an integer) is no float64
# The CMP fit searches priors.LOG_LAM_BOUNDS x LOG_NU_BOUNDS with mode lam^(1/nu) <= CMP_EXACT_MODE.


def check_values(values: Any, field: str = "values", integer: bool = False) -> np.ndarray:
    """(K,) float array of finite values >= 0 (integers if ``integer``); one-line errors name the entry."""
    if isinstance(values, str | bytes) or not isinstance(values, Sequence | np.ndarray):
        raise PlanningError(f"{field}: must be a list of numbers, got {type(values).__name__}") from None
    arr = np.empty(len(values))
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            raise PlanningError(f"{field}[{i}]: must be a number, got {brief(v)}") from None
        try:
            x = float(v)
        except OverflowError:  # an integer beyond float64
            x = math.inf
        if not math.isfinite(x):
            raise PlanningError(f"{field}[{i}]: must be finite, got {brief(v)}") from None
        if x < 0:
            raise PlanningError(f"{field}[{i}]: must be >= 0, got {brief(v)}") from None
        if integer and not x.is_integer():
            raise PlanningError(
                f"{field}[{i}]: Poisson/CMP fits need integer counts, got {brief(v)} (use --family histogram)"
            ) from None
        arr[i] = x
    if arr.size == 0:
        raise PlanningError(f"{field}: no values to fit") from None
    return arr


def fit_poisson(values: Sequence[float]) -> Poisson:
    """Maximum-likelihood Poisson: lam = the sample mean."""
    x = check_values(values, integer=True)
    lam = float(x.mean())
    if lam <= 0:
        raise PlanningError("values: all zero; a Poisson prior needs lam > 0") from None
    return prior_from_spec({"family": "poisson", "lam": lam})  # type: ignore[return-value]


def fit_histogram(values: Sequence[float]) -> Histogram:
    """The empirical distribution of the values (the thesis's SSAP-Hist prior)."""
    x = check_values(values)
    return prior_from_spec({"family": "histogram", "values": x.tolist()})  # type: ignore[return-value]


def _cmp_logpmf(x: np.ndarray, log_lam: float, nu: float) -> np.ndarray:
    lam = math.exp(log_lam)
    return x * log_lam - nu * special.gammaln(x + 1.0) - cmp_log_normaliser(lam, nu)


def _feasible(theta: np.ndarray) -> bool:
    log_lam, log_nu = float(theta[0]), float(theta[1])
    return (
        LOG_LAM_BOUNDS[0] <= log_lam <= LOG_LAM_BOUNDS[1]
        and LOG_NU_BOUNDS[0] <= log_nu <= LOG_NU_BOUNDS[1]
        and log_lam / math.exp(log_nu) <= math.log(CMP_EXACT_MODE)
    )


def _start(x: np.ndarray) -> np.ndarray:
    """Moment-based start: mean ~ lam^(1/nu) - (nu-1)/(2nu), var ~ lam^(1/nu)/nu."""
    mean, var = float(x.mean()), float(x.var())
    nu = min(5.0, max(0.05, mean / var)) if var > 0 else 5.0
    base = max(mean + (nu - 1) / (2 * nu), 1e-3)
    log_lam = min(max(nu * math.log(base), LOG_LAM_BOUNDS[0]), LOG_LAM_BOUNDS[1])
    return np.array([log_lam, math.log(nu)])


def fit_cmp(values: Sequence[float], method: str = "mse") -> CMP:
    """CMP(lam, nu) fitted by ``mse`` (mean-squared error between the CMP pmf and the histogram on
    0..max(values), the thesis's method) or ``mle`` (maximum likelihood)."""
    if method not in CMP_METHODS:
        raise PlanningError(f"method: must be one of {', '.join(CMP_METHODS)}, got {brief(method)}") from None
    x = check_values(values, integer=True)
    if float(x.max()) == 0:
        raise PlanningError("values: all zero; a CMP prior needs lam > 0") from None
    grid = np.arange(0, int(x.max()) + 1, dtype=np.float64)
    freq = np.bincount(x.astype(np.int64), minlength=grid.size) / x.size
    counts = np.bincount(x.astype(np.int64), minlength=grid.size).astype(np.float64)
    seen = counts > 0

    def objective(theta: np.ndarray) -> float:
        if not _feasible(theta):
            return 1e30
        log_lam, nu = float(theta[0]), math.exp(float(theta[1]))
        if method == "mse":
            pmf = np.exp(_cmp_logpmf(grid, log_lam, nu))
            return float(np.mean((pmf - freq) ** 2))
        lp = _cmp_logpmf(grid[seen], log_lam, nu)
        return float(-np.dot(counts[seen], lp) / x.size)

    starts = [_start(x), np.array([math.log(max(float(x.mean()), 1e-3)), 0.0])]
    best: tuple[float, np.ndarray] | None = None
    scale = 1e6 if method == "mse" else 1.0  # keep Nelder-Mead's tolerances meaningful
    for s0 in starts:
        s0 = np.array([np.clip(s0[0], *LOG_LAM_BOUNDS), np.clip(s0[1], *LOG_NU_BOUNDS)])
        if not _feasible(s0):
            continue
        res = optimize.minimize(
            lambda t: objective(t) * scale,
            s0,
            method="Nelder-Mead",
            options={"xatol": 1e-7, "fatol": 1e-12, "maxiter": 4000},
        )
        val = objective(res.x)
        if best is None or val < best[0]:
            best = (val, res.x)
    if best is None or best[0] >= 1e30:
        raise PlanningError("values: the CMP fit found no feasible parameters") from None
    lam, nu = math.exp(float(best[1][0])), math.exp(float(best[1][1]))
    return prior_from_spec({"family": "cmp", "lam": lam, "nu": nu})  # type: ignore[return-value]


def fit_prior(values: Sequence[float], family: str, method: str = "mse"):
    """Dispatch to fit_poisson / fit_cmp / fit_histogram by family name."""
    if family == "poisson":
        return fit_poisson(values)
    if family == "cmp":
        return fit_cmp(values, method)
    if family == "histogram":
        return fit_histogram(values)
    raise PlanningError(f"family: must be one of {', '.join(FIT_FAMILIES)}, got {brief(family)}") from None


def hyperprior_of(prior, weight: float):
    """The uncertain (learning) form of a fitted prior, trusting it like ``weight`` observations:
    Poisson(lam) -> poisson_gamma(shape = weight lam, rate = weight) (predictive mean lam);
    a histogram -> dirichlet with concentration weight x its pmf; CMP(lam, nu) -> cmp_refit."""
    if isinstance(weight, bool) or not isinstance(weight, int | float) or not 0 < weight <= _LARGEST:
        raise PlanningError(f"weight: must be a number > 0, got {brief(weight)}") from None
    if isinstance(prior, Poisson):
        spec = {"family": "poisson_gamma", "shape": weight * prior.lam, "rate": float(weight)}
    elif isinstance(prior, CMP):
        spec = {"family": "cmp_refit", "lam": prior.lam, "nu": prior.nu, "weight": float(weight)}
    elif isinstance(prior, Histogram):
        spec = {"family": "dirichlet", "values": list(prior.values), "weight": float(weight)}
    else:
        raise PlanningError(f"family: no hyperprior form for {type(prior).__name__}") from None
    return prior_from_spec(spec)
