"""Uncertain priors: a hyperprior over the value distribution, updated by the values seen so far.

Each uncertain prior *is* an ordinary discrete Prior, namely its posterior predictive, so the SSAP
recurrence, the samplers and every planner use it unchanged; ``posterior(values)`` returns the same
family conditioned on more values. The posterior state (``state``) is hashable, and equal states give
the same object (memoised), so threshold tables cache by posterior state.

- ``poisson_gamma``: X | lam ~ Poisson(lam), lam ~ Gamma(shape, rate). Predictive: negative binomial
  with n = shape, p = rate / (rate + 1); posterior: Gamma(shape + sum x, rate + count).
- ``dirichlet``: X ~ pmf p on a support, p ~ Dirichlet(concentration). Predictive: concentration
  normalised; posterior: concentration + counts. A value off the support becomes a new atom (the
  Dirichlet-process posterior with the declared pmf, times its total concentration, as base measure).
  Built from ``support`` + ``concentration``, or from a borrowed ``values`` list / ``support`` + ``probs``
  with a pseudo-count ``weight`` (concentration = weight x borrowed pmf).
- ``normal_gamma``: X ~ Normal(mu, 1/tau), (mu, tau) ~ Normal-Gamma from a start (mean, var) with a
  pseudo-count ``weight``. Predictive: Student-t truncated to >= 0, as equal-probability atoms;
  posterior: the conjugate update by the values' count, sum and sum of squares.
- ``cmp_refit``: CMP refitted by maximum likelihood to the values seen so far plus ``weight`` pseudo-
  observations drawn from the starting CMP(lam, nu) (a borrowed fit), within the CMP fit's box (lam in
  [1e-6, 1e3], nu in [1e-2, 5]; a spec's start outside it is refused); with no values it is that start.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter, OrderedDict
from collections.abc import Callable, Generator, Iterable, Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from scipy import special

from marsupial_deploy_ros.planning.errors import PlanningError, at_least, brief
from marsupial_deploy_ros.planning.priors import (
    CMP,
    LOG_LAM_BOUNDS,
    LOG_NU_BOUNDS,
    MAX_SUPPORT,
    MAX_VALUE,
    TAIL_EPS,
    UNCERTAIN_FAMILIES,
    DiscretePrior,
    Poisson,
    Prior,
    _integer_window_probs,
    _number,
    _number_list,
    check_spec_fields,
    prior_from_spec,
)

if TYPE_CHECKING:
    from marsupial_deploy_ros.planning.problem import Problem, StageState

__all__ = ["UNCERTAIN_FAMILIES", "CMPRefit", "DirichletPmf", "NormalGamma", "PoissonGamma", "UncertainPrior"]
LEARNING_MODES = ("carrier", "team", "off")
UNCERTAIN_FIELDS = {
    "poisson_gamma": ("shape", "rate"),
    "dirichlet": ("support", "concentration", "probs", "values", "weight"),
    "cmp_refit": ("lam", "nu", "weight", "observed"),
    "normal_gamma": ("mean", "var", "weight", "observed"),
}
# Posterior objects kept (each holds its predictive support).
MEMO_SIZE = 4096
# Largest predictive mean of a Poisson-Gamma prior (as for a Poisson's lam).
MAX_MEAN = 1e7
# The smallest pseudo-count: every learning prior's weight (dirichlet, cmp_refit, normal_gamma) and
# poisson_gamma's shape and rate. Below it a borrowed pmf vanishes, a refit forgets its start and
# normal_gamma's predictive scale divides by zero.
MIN_PSEUDO_COUNT = 1e-9

_MEMO: OrderedDict[tuple, UncertainPrior] = OrderedDict()
T = TypeVar("T")


def _memo(key: tuple, build) -> Any:
    hit = _MEMO.get(key)
    if hit is not None:
        _MEMO.move_to_end(key)
        return hit
    obj = build()
    _MEMO[key] = obj
    if len(_MEMO) > MEMO_SIZE:
        _MEMO.popitem(last=False)
    return obj


def adopt(key: tuple, posterior: UncertainPrior) -> UncertainPrior:
    """The memo's object for ``key``, entering ``posterior`` (built for that key) when it has none:
    what the posterior call that ``key`` stands for returns."""
    return _memo(key, lambda: posterior)


def use_memo(memo: OrderedDict[tuple, UncertainPrior]) -> OrderedDict[tuple, UncertainPrior]:
    """Make ``memo`` the memo of posterior objects and return the one it replaces (a benchmark keeps
    one per run it times, so that no run reuses another's refits)."""
    global _MEMO
    old, _MEMO = _MEMO, memo
    return old


def forget_posteriors() -> None:
    """Empty the memo of posterior objects (a benchmark's fresh start: no refit of one run serves the
    next); objects still held elsewhere stay valid."""
    _MEMO.clear()


def completed(steps: Generator[None, None, T]) -> T:
    """The result of a computation done in steps (a generator yielding between them), run to its end."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value


def _values(values: Iterable[float]) -> np.ndarray:
    """Finite values >= 0 (NaN = invalid stage, dropped)."""
    x = np.asarray(list(values) if not isinstance(values, np.ndarray) else values, dtype=np.float64)
    x = x.reshape(-1)
    x = x[~np.isnan(x)]
    if np.any(~np.isfinite(x) | (x < 0)):
        raise PlanningError("observed: learning needs finite values >= 0") from None
    return x


class UncertainPrior(DiscretePrior):
    """A discrete prior with a hyperprior: the pmf is the posterior predictive given ``observed`` values."""

    family: str = ""

    @property
    def state(self) -> tuple:
        """Hashable posterior state; equal states have equal predictives."""
        raise NotImplementedError

    def posterior(self, values: Iterable[float]) -> UncertainPrior:
        """The posterior given these further values (NaN entries ignored); ``self`` when there are none."""
        raise NotImplementedError

    def sample_world(self, rng: np.random.Generator) -> DiscretePrior:
        """A value distribution drawn from the (hyper)posterior: the world one trial is played in."""
        raise NotImplementedError

    def __eq__(self, other: object) -> bool:
        return isinstance(other, UncertainPrior) and self.state == other.state

    def __hash__(self) -> int:
        return hash(self.state)


# -- Poisson with a Gamma hyperprior ---------------------------------------------------------------


def _nbinom_window(a: float, p: float) -> tuple[int, int]:
    """Integers lo..hi outside which NB(n=a, p) holds < TAIL_EPS / 10 on each side (CDF via betainc)."""
    q = 1.0 - p
    mean = a * q / p
    sd = math.sqrt(a * q) / p
    eps = TAIL_EPS / 10

    def sf(k: float) -> float:  # P(X > k)
        return float(special.betainc(k + 1.0, a, q))

    def cdf(k: float) -> float:  # P(X <= k)
        return float(special.betainc(a, k + 1.0, p))

    hi = math.ceil(mean + 10 * sd + 40)
    while sf(hi) > eps:
        hi = 2 * hi + 1
    lo = max(0, math.floor(mean - 10 * sd - 40))
    # Bisection: smallest hi with sf(hi) <= eps, largest lo with cdf(lo - 1) <= eps.
    inside = max(lo, math.floor(mean))
    out = hi
    while out - inside > 1:
        mid = (inside + out) // 2
        if sf(mid) > eps:
            inside = mid
        else:
            out = mid
    hi = out
    if lo > 0:
        inside, out = math.floor(mean), lo
        while inside - out > 1:
            mid = (inside + out) // 2
            if cdf(mid - 1) > eps:
                inside = mid
            else:
                out = mid
        lo = out
    return lo, hi


def _nb_logpmf(x: np.ndarray, a: Any, log_q: Any) -> np.ndarray:
    """log NB(n=a, p) pmf at x up to the factor p^a (which cancels in the normalisation); broadcasts."""
    return special.gammaln(x + a) - special.gammaln(x + 1.0) + x * log_q


# DiscretePrior's arrays, which a PoissonGamma builds on first use.
_LAZY_SUPPORT = frozenset({"_values", "_probs", "_cdf", "_stoploss", "_mean"})


class PoissonGamma(UncertainPrior):
    """Poisson(lam) with lam ~ Gamma(shape, rate): the predictive is NB(n=shape, p=rate/(rate+1))."""

    family = "poisson_gamma"

    def __init__(self, shape: float, rate: float) -> None:
        self.shape = float(shape)
        self.rate = float(rate)
        self._dist: Any = None
        self._lut = None

    def __getattr__(self, name: str) -> Any:
        """The predictive's support is built on first use: a learning planner that only needs the
        posterior's thresholds (``posterior_knots``) never builds it."""
        if name in _LAZY_SUPPORT and "shape" in self.__dict__:
            self._build_support()
            return self.__dict__[name]
        raise AttributeError(name)

    def _build_support(self) -> None:
        a, p = self.shape, self.rate / (self.rate + 1.0)
        lo, hi = _nbinom_window(a, p)
        log_q = math.log1p(-p)

        def logpmf(x: np.ndarray) -> np.ndarray:
            return _nb_logpmf(x, a, log_q)

        if hi - lo + 1 <= MAX_SUPPORT:  # the common case, without logsumexp's per-call overhead
            x = np.arange(lo, hi + 1, dtype=np.float64)
            logp = logpmf(x)
            probs = np.exp(logp - logp.max())
            probs /= probs.sum()
        else:
            x, probs, _ = _integer_window_probs(logpmf, lo, hi)
        dist, lut = self._dist, self._lut
        DiscretePrior.__init__(self, x, probs)
        self._dist, self._lut = dist, lut

    @property
    def state(self) -> tuple:
        return (self.family, self.shape, self.rate)

    @property
    def dist(self) -> Any:
        """scipy.stats.nbinom(shape, rate / (rate + 1)) (exact, untruncated)."""
        if self._dist is None:
            from scipy import stats

            self._dist = stats.nbinom(self.shape, self.rate / (self.rate + 1.0))
        return self._dist

    def posterior(self, values: Iterable[float]) -> PoissonGamma:
        x = _values(values)
        if x.size == 0:
            return self
        if np.any(x != np.round(x)):
            raise PlanningError("observed: a poisson_gamma prior learns from integer counts") from None
        return self._after(float(x.sum()), float(x.size))

    def _after(self, total: float, count: float) -> PoissonGamma:
        """The posterior after ``count`` values summing to ``total`` (memoised by its state)."""
        shape, rate = self.shape + total, self.rate + count
        key = (self.family, shape, rate)
        hit = _MEMO.get(key)
        if hit is not None:
            _MEMO.move_to_end(key)
            return hit  # type: ignore[return-value]
        if shape <= 1e12 and rate <= 1e12 and shape <= MAX_MEAN * rate:  # within uncertain_from_spec's limits
            return _memo(key, lambda: PoissonGamma(shape, rate))
        return poisson_gamma(shape, rate)  # its one-line error

    def sample_world(self, rng: np.random.Generator) -> Poisson:
        lam = max(float(rng.gamma(self.shape, 1.0 / self.rate)), 1e-12)
        return Poisson(lam)

    def to_spec(self) -> dict:
        return {"family": self.family, "shape": self.shape, "rate": self.rate}


def poisson_gamma(shape: float, rate: float) -> PoissonGamma:
    """Validated, memoised Poisson-Gamma prior."""
    spec = {"family": "poisson_gamma", "shape": shape, "rate": rate}
    return uncertain_from_spec(spec)  # type: ignore[return-value]


# -- pmf with a Dirichlet hyperprior ---------------------------------------------------------------


class DirichletPmf(UncertainPrior):
    """A pmf on ``support`` with probabilities ~ Dirichlet(``concentration``); predictive = alpha / sum."""

    family = "dirichlet"

    def __init__(self, support: Sequence[float], concentration: Sequence[float]) -> None:
        s = np.asarray(support, dtype=np.float64)
        a = np.asarray(concentration, dtype=np.float64)
        order = np.argsort(s, kind="stable")
        self.atoms = tuple(float(v) for v in s[order])
        self.concentration = tuple(float(v) for v in a[order])
        super().__init__(s[order], a[order] / a.sum())

    @property
    def state(self) -> tuple:
        return (self.family, self.atoms, self.concentration)

    def posterior(self, values: Iterable[float]) -> DirichletPmf:
        x = _values(values)
        if x.size == 0:
            return self
        alpha = dict(zip(self.atoms, self.concentration, strict=True))
        for v, k in Counter(float(v) for v in x).items():
            alpha[v] = alpha.get(v, 0.0) + float(k)
        atoms = sorted(alpha)
        key = (self.family, tuple(atoms), tuple(alpha[v] for v in atoms))
        return _memo(key, lambda: DirichletPmf(atoms, [alpha[v] for v in atoms]))

    def sample_world(self, rng: np.random.Generator) -> DiscretePrior:
        from marsupial_deploy_ros.planning.priors import Pmf

        p = rng.dirichlet(np.asarray(self.concentration))
        keep = p > 0
        return Pmf(np.asarray(self.atoms)[keep], p[keep] / p[keep].sum())

    def to_spec(self) -> dict:
        return {"family": self.family, "support": list(self.atoms), "concentration": list(self.concentration)}


def dirichlet(support: Sequence[float], concentration: Sequence[float]) -> DirichletPmf:
    """Validated, memoised Dirichlet pmf prior."""
    spec = {"family": "dirichlet", "support": list(support), "concentration": list(concentration)}
    return uncertain_from_spec(spec)  # type: ignore[return-value]


# -- CMP refitted to the values seen so far --------------------------------------------------------


def _cmp_moments(prior: CMP) -> tuple[float, float]:
    """(E[X], E[log X!]) of a CMP (its sufficient statistics)."""
    v, p = prior.support()
    return float(np.dot(v, p)), float(np.dot(special.gammaln(v + 1.0), p))


# Largest value a refitted CMP's window may reach (its domain), and its log.
REFIT_MAX_VALUE = 1e7
_LOG_REFIT_MAX = math.log(REFIT_MAX_VALUE)


def _outside_box(lam: float, nu: float) -> str | None:
    """The parameter of CMP(lam, nu) outside the CMP fit's box (``priors.LOG_LAM_BOUNDS`` for log lam,
    ``LOG_NU_BOUNDS`` for log nu: lam in [1e-6, 1e3], nu in [1e-2, 5], edges included), ``lam``
    first; None when it lies in the box."""
    for name, value, (low, high) in (("lam", lam, LOG_LAM_BOUNDS), ("nu", nu, LOG_NU_BOUNDS)):
        if not low <= math.log(value) <= high:
            return name
    return None


def refit_cmp(
    start: CMP, weight: float, observed: Sequence[tuple[float, int]], init: CMP | None = None
) -> CMP:
    """Maximum-likelihood CMP for ``observed`` (value, count) pairs plus ``weight`` pseudo-observations
    from ``start`` (``refit_cmp_counted`` with its iteration count dropped)."""
    return refit_cmp_counted(start, weight, observed, init)[0]


def refit_cmp_counted(
    start: CMP, weight: float, observed: Sequence[tuple[float, int]], init: CMP | None = None
) -> tuple[CMP, int]:
    """(fit, iterations): the maximum-likelihood CMP for ``observed`` (value, count) pairs plus ``weight``
    (>= 0) pseudo-observations from ``start``, i.e. the CMP whose E[X] and E[log X!] equal the pooled
    ones (exponential family), within the CMP fit's box of (lam, nu) (``priors.LOG_LAM_BOUNDS`` and
    ``LOG_NU_BOUNDS``). The negative log-likelihood is convex in the natural parameters (log lam,
    -nu), so projected Newton steps (a projected gradient step where Newton's does not descend) from
    ``init`` (default ``start``; a warm start: the previous fit), projected into the box first when it
    lies outside, reach the optimum, on the box's edge when it lies beyond. ``iterations`` counts the
    steps taken. The fit lies in the box whatever the start: with no values it is ``start`` itself
    when ``start`` lies in the box (the optimum of its own statistics); where no step is taken (no
    data at all, a start in the normal limit with no window to step from, a first step refused) it
    is the start, projected into the box when it lies outside.

    The data enter through their sufficient statistics only (the pooled means of x and log x!); a step
    needs log Z and the first two moments of (x, log x!) under the candidate CMP, from one window of
    integers (``priors.CMPTerms``) kept while it holds the candidates (searched again when one leaves
    it); a candidate whose window is not exact or reaches beyond REFIT_MAX_VALUE is outside the
    refit's domain."""
    from marsupial_deploy_ros.planning.priors import CMPTerms

    inside = _outside_box(start.lam, start.nu) is None
    if not observed and inside:
        return start, 0
    vals = np.array([v for v, _ in observed], dtype=np.float64)
    cnt = np.array([k for _, k in observed], dtype=np.float64)
    m_start = _cmp_moments(start)
    total = weight + float(cnt.sum())
    # the box in theta = (log lam, -nu)
    lo = (LOG_LAM_BOUNDS[0], -math.exp(LOG_NU_BOUNDS[1]))
    hi = (LOG_LAM_BOUNDS[1], -math.exp(LOG_NU_BOUNDS[0]))

    def clip(a: float, b: float) -> tuple[float, float]:
        return min(max(a, lo[0]), hi[0]), min(max(b, lo[1]), hi[1])

    # the start, projected into the box when it lies outside
    s0, s1 = math.log(start.lam), -start.nu
    if not inside:
        s0, s1 = clip(s0, s1)

    def at_start() -> tuple[CMP, int]:
        """The fit where no step is taken: the start, or its projection into the box."""
        return (start if inside else CMP(math.exp(s0), -s1)), 0

    if not total > 0.0:
        return at_start()  # no data: nothing to fit
    t1 = (weight * m_start[0] + float(np.dot(cnt, vals))) / total
    t2 = (weight * m_start[1] + float(np.dot(cnt, special.gammaln(vals + 1.0)))) / total
    terms: CMPTerms | None = None if init is None else init.terms

    def loss(
        a: float, b: float, anywhere: bool = False, ceiling: float = math.inf
    ) -> tuple[float, ...] | None:
        """(value, gradient (2), Hessian (00, 01, 11)) of the negative mean log-likelihood
        log Z - theta . (t1, t2) at theta = (a, b); None outside the domain (``anywhere``: any window
        with an exact normaliser will do) and, before any window search, where the value is surely
        above ``ceiling`` (log Z >= the log-weight at the mode: a candidate the line search would
        refuse, told without building its window)."""
        nonlocal terms
        logw = None if terms is None else terms.log_weights(a, -b)
        if logw is None or not terms.covers(a, -b, logw):  # type: ignore[union-attr]
            if a / -b > _LOG_REFIT_MAX and not anywhere:
                return None  # the mode lam^(1/nu), inside the window, is beyond the domain: no search
            if ceiling < math.inf:
                mode = math.floor(math.exp(a / -b)) if a > 0 else 0
                least = a * (mode - t1) + b * (math.lgamma(mode + 1.0) - t2)
                if least > ceiling + 1e-9 * (1.0 + abs(least)):
                    return None
            try:
                found = CMPTerms.around(math.exp(a), -b)
            except OverflowError:
                return None
            if found is None or (found.hi > REFIT_MAX_VALUE and not anywhere):
                return None
            terms = found.widened()
            logw = terms.log_weights(a, -b)
        p, log_z = terms.normalise(logw)
        s = terms.stats
        m0, m1 = (s @ p).tolist()
        (c00, c01), (_, c11) = ((s * p) @ s.T).tolist()
        return (
            log_z - (a * t1 + b * t2),
            m0 - t1,
            m1 - t2,
            c00 - m0 * m0,
            c01 - m0 * m1,
            c11 - m1 * m1,
        )

    def free(a: float, b: float, g0: float, g1: float) -> tuple[bool, bool]:
        """The coordinates not held at a bound by a gradient pointing out of the box."""
        return (
            not ((a <= lo[0] and g0 > 0) or (a >= hi[0] and g0 < 0)),
            not ((b <= lo[1] and g1 > 0) or (b >= hi[1] and g1 < 0)),
        )

    a, b = s0, s1
    here = None
    if init is not None:
        warm = clip(math.log(init.lam), -init.nu)
        here = loss(*warm)
        if here is not None:
            a, b = warm
    if here is None:
        here = loss(a, b, anywhere=True)
        if here is None:  # the start in the normal limit: nothing to step from
            return at_start()
    f, g0, g1, h00, h01, h11 = here
    steps = 0
    for _ in range(100):
        on0, on1 = free(a, b, g0, g1)
        if not (on0 or on1):
            break
        d0, d1 = (g0 if on0 else 0.0), (g1 if on1 else 0.0)  # the projected gradient
        # Newton's step on the free coordinates (the Hessian regularised by 1e-12)
        e00, e11 = h00 + 1e-12, h11 + 1e-12
        det = e00 * e11 - h01 * h01 if on0 and on1 else e00 if on0 else e11
        if det == 0.0 or not math.isfinite(det):
            n0, n1 = d0, d1
        elif on0 and on1:
            n0, n1 = (e11 * g0 - h01 * g1) / det, (e00 * g1 - h01 * g0) / det
        else:
            n0, n1 = (g0 / det, 0.0) if on0 else (0.0, g1 / det)
        if max(abs(d0), abs(d1)) < 1e-9 and 0.5 * (d0 * n0 + d1 * n1) < 1e-14:
            break  # Newton's predicted decrease is below what a step could confirm: converged
        found = None
        for (s0, s1), size in (((n0, n1), 1.0), ((d0, d1), 1.0 / max(h00 + h11, 1e-12))):
            while found is None and size > 1e-9:
                cand = clip(a - size * s0, b - size * s1)
                res = loss(*cand, ceiling=f + 1e-12)
                if res is not None and math.isfinite(res[0]) and res[0] <= f + 1e-12:
                    found = cand, res
                size /= 2
        if found is None:
            break
        (a, b), (f2, g0, g1, h00, h01, h11) = found
        steps += 1
        p0, p1 = free(a, b, g0, g1)
        converged = abs(f - f2) < 1e-13 and max(abs(g0) if p0 else 0.0, abs(g1) if p1 else 0.0) < 1e-9
        f = f2
        if converged:
            break
    return CMP(math.exp(a), -b, terms), steps


class CMPRefit(UncertainPrior):
    """CMP refitted to the values seen so far plus ``weight`` pseudo-observations of the start CMP (the
    borrowed fit, also where learning starts: the prior before any value, and the first refit's
    starting point; ``uncertain_from_spec`` takes a start in the box of ``refit_cmp_counted`` only,
    whose fit lies in that box whatever the start). ``init``: where the refit's optimiser starts (a
    posterior starts from the fit it updates, a warm start); ``iterations``: the steps its refit
    took; ``start``: CMP(lam, nu) when it is built already (a posterior shares its prior's). The
    predictive is the fit (its support and tables)."""

    family = "cmp_refit"

    def __init__(
        self,
        lam: float,
        nu: float,
        weight: float,
        observed: Sequence[tuple[float, int]] = (),
        init: CMP | None = None,
        start: CMP | None = None,
    ) -> None:
        self.lam = float(lam)
        self.nu = float(nu)
        self.weight = float(weight)
        self.observed = tuple((float(v), int(k)) for v, k in sorted(observed))
        self.start = CMP(self.lam, self.nu) if start is None else start
        self.fit, self.iterations = refit_cmp_counted(self.start, self.weight, self.observed, init)
        self.share_support(self.fit)

    @property
    def state(self) -> tuple:
        return (self.family, self.lam, self.nu, self.weight, self.observed)

    def posterior(self, values: Iterable[float]) -> CMPRefit:
        x = _values(values)
        if x.size == 0:
            return self
        if np.any(x != np.round(x)):
            raise PlanningError("observed: a cmp_refit prior learns from integer counts") from None
        return _memo(*self._after(x))

    def _after(self, x: np.ndarray) -> tuple[tuple, Callable[[], CMPRefit]]:
        """(memo key, builder) of the posterior given the integer values ``x``: its refit starts from
        this fit."""
        counts = Counter(dict(self.observed))
        counts.update(float(v) for v in x)
        obs = tuple(sorted((v, int(k)) for v, k in counts.items()))
        key = (self.family, self.lam, self.nu, self.weight, obs)
        return key, lambda: CMPRefit(self.lam, self.nu, self.weight, obs, self.fit, self.start)

    def next_posteriors(self, limit: int) -> dict[float, tuple[tuple, CMPRefit]]:
        """Value -> (memo key, ``posterior([value])`` built as it would be): for the ``limit`` most
        likely values of the predictive, the memo's object where it holds one, else a new one kept
        out of the memo (``adopt`` enters it when it is used), so preparing changes no later
        ``posterior`` call."""
        return dict(self.iter_next_posteriors(limit))

    def iter_next_posteriors(self, limit: int) -> Iterator[tuple[float, tuple[tuple, CMPRefit]]]:
        """The items of ``next_posteriors(limit)`` in value order, each refitted when it is reached (a
        caller may stop between two refits)."""
        for value in self.likeliest_values(limit):
            yield value, self.prepared([value])

    def likeliest_values(self, limit: int) -> list[float]:
        """The ``limit`` most likely values of the predictive (of equal ones, the larger), in value order."""
        v, p = self.support()
        if v.size > limit:
            v = np.sort(v[np.argsort(p, kind="stable")[::-1][:limit]])
        return v.tolist()

    def prepared(self, values: Sequence[float]) -> tuple[tuple, CMPRefit]:
        """(memo key, ``posterior(values)`` built as it would be) for integer ``values`` (at least
        one): the memo's object where it holds one, else a new one kept out of the memo (``adopt``
        enters it when it is used), so preparing changes no later ``posterior`` call."""
        key, build = self._after(np.array(values, dtype=np.float64))
        hit = _MEMO.get(key)
        return key, hit if hit is not None else build()

    def sample_world(self, rng: np.random.Generator) -> DiscretePrior:
        """The refit has no hyperprior to draw from: every world is the current fit."""
        return self.fit

    def to_spec(self) -> dict:
        out: dict[str, Any] = {"family": self.family, "lam": self.lam, "nu": self.nu, "weight": self.weight}
        if self.observed:
            out["observed"] = [[v, k] for v, k in self.observed]
        return out


# -- Normal with a Normal-Gamma hyperprior (location and scale learnt) ------------------------------

# Equal-probability bins of a normal_gamma predictive (each an atom at the bin's conditional mean).
NG_BINS = 512


def _t_atoms(df: float, loc: float, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Student-t(df > 1, loc, scale) truncated to [0, inf) as NG_BINS atoms of equal probability, each
    at the conditional mean of its bin (so the truncated mean is exact): E[T; a < T < b] uses the
    antiderivative -(df + t^2) / (df - 1) f(t) of t f(t)."""
    from scipy import stats

    dist = stats.t(df)
    z0 = -loc / scale
    f0 = float(dist.cdf(z0))
    if f0 >= 1.0 - 1e-12:  # (almost) all mass below 0: the value 0
        return np.zeros(1), np.ones(1)
    edges = dist.ppf(f0 + (1.0 - f0) * np.linspace(0.0, 1.0, NG_BINS + 1))
    edges[0], edges[-1] = z0, np.inf
    finite = np.isfinite(edges)
    anti = np.zeros_like(edges)
    anti[finite] = -(df + edges[finite] ** 2) / (df - 1.0) * dist.pdf(edges[finite])
    mass = (1.0 - f0) / NG_BINS
    z = (anti[1:] - anti[:-1]) / mass
    x = np.clip(loc + scale * z, 0.0, None)
    return x, np.full(x.size, 1.0 / x.size)


class NormalGamma(UncertainPrior):
    """X ~ Normal(mu, 1/tau) with (mu, tau) ~ Normal-Gamma: the mean and the spread are both learnt,
    so a start with the wrong location *and* the wrong dispersion (a Poisson fit to over-dispersed
    data) is left behind as values arrive.

    The start gives the prior mean ``mean``, a prior guess ``var`` of the variance and a pseudo-count
    ``weight`` w: kappa0 = w (w observations' worth for the mean), alpha0 = (w + 1) / 2 and
    beta0 = alpha0 var (the precision's prior mean is 1 / var). The predictive is Student-t with
    2 alpha_n degrees of freedom, location mu_n and scale sqrt(beta_n (kappa_n + 1) / (alpha_n kappa_n)),
    truncated to values >= 0 and held as NG_BINS equal-probability atoms. The posterior state is the
    start and the sufficient statistics (count, sum, sum of squares) of the values seen.
    """

    family = "normal_gamma"

    def __init__(
        self, mean: float, var: float, weight: float, observed: tuple[float, float, float] = (0, 0.0, 0.0)
    ) -> None:
        self.mean0, self.var0, self.weight = float(mean), float(var), float(weight)
        self.observed = (float(observed[0]), float(observed[1]), float(observed[2]))
        mu, kappa, alpha, beta = self.hyper
        x, p = _t_atoms(2.0 * alpha, mu, math.sqrt(beta * (kappa + 1.0) / (alpha * kappa)))
        super().__init__(x, p)

    @property
    def hyper(self) -> tuple[float, float, float, float]:
        """Posterior (mu_n, kappa_n, alpha_n, beta_n)."""
        k0, a0 = self.weight, (self.weight + 1.0) / 2.0
        b0 = a0 * self.var0
        n, s1, s2 = self.observed
        if n == 0:
            return self.mean0, k0, a0, b0
        xbar = s1 / n
        ss = max(s2 - n * xbar * xbar, 0.0)
        kn = k0 + n
        return (
            (k0 * self.mean0 + s1) / kn,
            kn,
            a0 + n / 2.0,
            b0 + 0.5 * ss + k0 * n * (xbar - self.mean0) ** 2 / (2.0 * kn),
        )

    @property
    def state(self) -> tuple:
        return (self.family, self.mean0, self.var0, self.weight, self.observed)

    def posterior(self, values: Iterable[float]) -> NormalGamma:
        x = _values(values)
        if x.size == 0:
            return self
        n, s1, s2 = self.observed
        obs = (n + x.size, s1 + float(x.sum()), s2 + float(np.dot(x, x)))
        key = (self.family, self.mean0, self.var0, self.weight, obs)
        return _memo(key, lambda: NormalGamma(self.mean0, self.var0, self.weight, obs))

    def sample_world(self, rng: np.random.Generator) -> DiscretePrior:
        """Normal(mu, 1/tau) with (mu, tau) drawn from the posterior, on integers >= 0."""
        from marsupial_deploy_ros.planning.priors import Pmf

        mu_n, kappa, alpha, beta = self.hyper
        tau = float(rng.gamma(alpha, 1.0 / beta))
        mu = float(rng.normal(mu_n, 1.0 / math.sqrt(kappa * tau)))
        sd = 1.0 / math.sqrt(tau)
        lo, hi = max(0, math.floor(mu - 10 * sd)), max(1, math.ceil(mu + 10 * sd))
        v = (
            np.arange(lo, hi + 1, dtype=np.float64)
            if hi - lo <= MAX_SUPPORT
            else np.linspace(lo, hi, MAX_SUPPORT)
        )
        logp = -0.5 * ((v - mu) / sd) ** 2
        p = np.exp(logp - logp.max())
        return Pmf(v, p / p.sum())

    def to_spec(self) -> dict:
        out: dict[str, Any] = {
            "family": self.family,
            "mean": self.mean0,
            "var": self.var0,
            "weight": self.weight,
        }
        if self.observed[0]:
            out["observed"] = list(self.observed)
        return out


def normal_gamma(mean: float, var: float, weight: float = 1.0) -> NormalGamma:
    """Validated, memoised Normal-Gamma prior."""
    spec = {"family": "normal_gamma", "mean": mean, "var": var, "weight": weight}
    return uncertain_from_spec(spec)  # type: ignore[return-value]


# -- construction from a spec ----------------------------------------------------------------------


def uncertain_from_spec(spec: Mapping, field: str = "prior") -> UncertainPrior:
    """Build an uncertain prior from its spec mapping (family one of UNCERTAIN_FAMILIES, any case);
    memoised. A bad field, another family or none raises a one-line PlanningError naming the field."""
    family = spec.get("family")
    if not isinstance(family, str) or family.lower() not in UNCERTAIN_FIELDS:
        raise PlanningError(
            f"{field}.family: must be one of {', '.join(UNCERTAIN_FAMILIES)}, got {brief(family)}"
        ) from None
    family = family.lower()
    check_spec_fields(spec, family, UNCERTAIN_FIELDS[family], field)
    if family == "poisson_gamma":
        shape = _number(spec, "shape", field, positive=True)
        rate = _number(spec, "rate", field, positive=True)
        if shape / rate > MAX_MEAN:
            raise PlanningError(
                f"{field}: mean shape/rate must be <= {MAX_MEAN:g}, got {shape / rate:g}"
            ) from None
        if shape > 1e12 or rate > 1e12 or shape < MIN_PSEUDO_COUNT or rate < MIN_PSEUDO_COUNT:
            raise PlanningError(
                f"{field}: shape and rate must be within [{MIN_PSEUDO_COUNT:g}, 1e12]"
            ) from None
        key = (family, shape, rate)
        return _memo(key, lambda: PoissonGamma(shape, rate))
    if family == "dirichlet":
        return _dirichlet_from_spec(spec, field)
    if family == "normal_gamma":
        return _normal_gamma_from_spec(spec, field)
    lam = _number(spec, "lam", field, positive=True)
    nu = _number(spec, "nu", field, positive=True)
    weight = _weight(spec, field)
    start = prior_from_spec({"family": "cmp", "lam": lam, "nu": nu}, field)
    del start  # validated there
    outside = _outside_box(lam, nu)
    if outside is not None:
        low, high = LOG_LAM_BOUNDS if outside == "lam" else LOG_NU_BOUNDS
        raise PlanningError(
            f"{field}.{outside}: must be in [{math.exp(low):g}, {math.exp(high):g}] for cmp_refit "
            f"(the refit's box), got {lam if outside == 'lam' else nu:g}"
        ) from None
    observed: list[tuple[float, int]] = []
    if "observed" in spec:
        items = spec["observed"]
        if isinstance(items, str | bytes | Mapping) or not isinstance(items, Sequence):
            raise PlanningError(f"{field}.observed: must be a list of [value, count] pairs") from None
        for i, item in enumerate(items):
            if (
                isinstance(item, str | bytes | Mapping)
                or not isinstance(item, Sequence)
                or len(item) != 2
                or any(isinstance(v, bool) or not isinstance(v, int | float) for v in item)
                or not math.isfinite(float(item[0]))
                or float(item[0]) < 0
                or not float(item[0]).is_integer()
                or float(item[1]) < 1
                or not float(item[1]).is_integer()
            ):
                raise PlanningError(
                    f"{field}.observed[{i}]: must be [value, count] with an integer value >= 0 and count >= 1"
                ) from None
            observed.append((float(item[0]), int(item[1])))
        merged = Counter()
        for v, k in observed:
            merged[v] += k
        observed = sorted(merged.items())
    obs = tuple(observed)
    key = (family, lam, nu, weight, obs)
    return _memo(key, lambda: CMPRefit(lam, nu, weight, obs))


def _weight(spec: Mapping, field: str) -> float:
    """A learning prior's ``weight`` (1 when not given): a finite number >= MIN_PSEUDO_COUNT."""
    if "weight" not in spec:
        return 1.0
    weight = _number(spec, "weight", field, positive=True)
    at_least(f"{field}.weight", weight, MIN_PSEUDO_COUNT)
    return weight


def _normal_gamma_from_spec(spec: Mapping, field: str) -> NormalGamma:
    mean = _number(spec, "mean", field, nonneg=True)
    var = _number(spec, "var", field, positive=True)
    weight = _weight(spec, field)
    if mean > MAX_VALUE or var > MAX_VALUE**2:
        raise PlanningError(f"{field}: mean must be <= {MAX_VALUE:g} and var <= {MAX_VALUE**2:g}") from None
    obs: tuple[float, float, float] = (0.0, 0.0, 0.0)
    if "observed" in spec:
        items = spec["observed"]
        if (
            isinstance(items, str | bytes | Mapping)
            or not isinstance(items, Sequence)
            or len(items) != 3
            or any(
                isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) for v in items
            )
            or not float(items[0]).is_integer()
            or min(float(v) for v in items) < 0
            or float(items[1]) ** 2 > float(items[0]) * float(items[2]) * (1 + 1e-9) + 1e-9
        ):
            raise PlanningError(
                f"{field}.observed: must be [count, sum, sum of squares] of values >= 0 (count an integer)"
            ) from None
        obs = (float(items[0]), float(items[1]), float(items[2]))
    key = ("normal_gamma", mean, var, weight, obs)
    return _memo(key, lambda: NormalGamma(mean, var, weight, obs))


def _dirichlet_from_spec(spec: Mapping, field: str) -> DirichletPmf:
    has = {k for k in ("support", "concentration", "probs", "values") if k in spec}
    if has == {"support", "concentration"}:
        if "weight" in spec:
            raise PlanningError(f"{field}.weight: not used with concentration (give probs instead)") from None
        support = _number_list(spec, "support", field)
        alpha = _number_list(spec, "concentration", field)
        if alpha.size != support.size:
            raise PlanningError(
                f"{field}.concentration: has {alpha.size} entries but support has {support.size}"
            ) from None
        if np.any(alpha <= 0):
            raise PlanningError(f"{field}.concentration: every entry must be > 0") from None
    elif has in ({"support", "probs"}, {"values"}):
        if "weight" not in spec:
            raise PlanningError(f"{field}.weight: missing (the pseudo-count of the borrowed pmf)") from None
        weight = _weight(spec, field)
        if has == {"values"}:
            values = _number_list(spec, "values", field)
            support, counts = np.unique(values, return_counts=True)
            probs = counts / counts.sum()
        else:
            support = _number_list(spec, "support", field)
            probs = _number_list(spec, "probs", field)
            if probs.size != support.size:
                raise PlanningError(
                    f"{field}.probs: has {probs.size} entries but support has {support.size}"
                ) from None
            if abs(float(probs.sum()) - 1.0) > 1e-6:
                raise PlanningError(f"{field}.probs: must sum to 1, got {float(probs.sum()):.9g}") from None
            keep = probs > 0
            support, probs = support[keep], probs[keep] / probs[keep].sum()
        alpha = weight * probs
    else:
        raise PlanningError(
            f"{field}: a dirichlet prior needs support + concentration, support + probs + weight, "
            "or values + weight"
        ) from None
    if np.unique(support).size != support.size:
        raise PlanningError(f"{field}.support: values must be distinct") from None
    if float(support.max()) > MAX_VALUE:
        raise PlanningError(f"{field}.support: values must be <= {MAX_VALUE:g}") from None
    order = np.argsort(support, kind="stable")
    atoms = tuple(float(v) for v in support[order])
    conc = tuple(float(v) for v in alpha[order])
    return _memo(("dirichlet", atoms, conc), lambda: DirichletPmf(atoms, conc))


def is_uncertain(prior: Any) -> bool:
    """True for a prior that learns (has a posterior)."""
    return isinstance(prior, UncertainPrior)


# -- learning during a mission ---------------------------------------------------------------------


def check_learning(mode: Any, field: str = "learning") -> str:
    """One of LEARNING_MODES (``carrier``: each carrier learns from its own values; ``team``: from all)."""
    if not isinstance(mode, str) or mode not in LEARNING_MODES:
        modes = ", ".join(LEARNING_MODES)
        raise PlanningError(f"{field}: must be one of {modes}, got {brief(mode)}") from None
    return mode


def seen_values(problem: Problem, state: StageState, carrier: int) -> np.ndarray:
    """The values the carrier's posterior is conditioned on at ``state.stage`` (the current one included):
    its own valid values, or every carrier's with ``learning: team`` whose prior is the same object."""
    j = state.stage
    upto = min(j + 1, state.stages)
    if problem.learning == "team":
        mine = problem.priors[carrier][0]
        rows = [c for c in range(problem.n_carriers) if problem.priors[c][0] is mine]
        x = state.observed[rows, :upto].reshape(-1)
    else:
        x = state.observed[carrier, :upto]
    return x[~np.isnan(x)]


def posterior_prior(problem: Problem, state: StageState, carrier: int) -> Prior:
    """The prior a learning planner uses for the carrier's future stages at ``state.stage``: the posterior
    predictive given the values seen so far (the prior itself when it is certain or learning is off)."""
    prior = problem.priors[carrier][min(state.stage, problem.stages - 1)]
    if problem.learning == "off" or not isinstance(prior, UncertainPrior):
        return prior
    return prior.posterior(seen_values(problem, state, carrier))


def planning_priors(problem: Problem, state: StageState) -> tuple[Prior | None, ...]:
    """Per carrier, the prior its future stages are planned with at ``state.stage``: the posterior
    predictive when it learns, None when the problem's own (per-stage) priors apply."""
    if not problem.learns:
        return (None,) * problem.n_carriers
    if _poisson_gamma_fast(problem):
        return _poisson_gamma_posteriors(problem, state)
    out: list[Prior | None] = []
    for c in range(problem.n_carriers):
        prior = problem.priors[c][0]
        out.append(posterior_prior(problem, state, c) if isinstance(prior, UncertainPrior) else None)
    return tuple(out)


def _poisson_gamma_fast(problem: Problem) -> bool:
    """True when every carrier learns a Poisson-Gamma prior from its own values."""
    return (
        problem.learns
        and problem.learning == "carrier"
        and isinstance(problem.priors[0][0], PoissonGamma)
        and (problem.is_stationary or all(isinstance(row[0], PoissonGamma) for row in problem.priors))
    )


def _poisson_gamma_posteriors(problem: Problem, state: StageState) -> tuple[Prior, ...]:
    """``posterior_prior`` of every carrier at once when each learns a Poisson-Gamma prior from its own
    values: the sufficient statistics (sum, count) of all carriers in one pass over the observations."""
    j = state.stage
    obs = np.asarray(state.observed, dtype=np.float64)[:, : min(j + 1, state.stages)]
    seen = obs == obs  # not NaN
    x = np.where(seen, obs, 0.0)
    totals = x.sum(axis=1).tolist()
    if not ((x == np.abs(np.rint(x))).all() and math.isfinite(sum(totals))):  # integers >= 0, finite
        if np.any(~np.isfinite(x) | (x < 0)):
            raise PlanningError("observed: learning needs finite values >= 0") from None
        raise PlanningError("observed: a poisson_gamma prior learns from integer counts") from None
    counts = seen.sum(axis=1).tolist()
    stage = min(j, problem.stages - 1)
    out: list[Prior] = []
    for c, row in enumerate(problem.priors):
        prior = row[stage]
        out.append(prior._after(totals[c], float(counts[c])) if counts[c] else prior)  # type: ignore[union-attr]
    return tuple(out)


# Largest sum of values the incremental statistics hold (integers are exact in float64 below 2^53).
_EXACT_SUM = float(2**53)
# States a PosteriorCache keeps before it starts afresh (a mission needs the previous stage's only).
CACHED_STATES = 1024
# Next values a carrier's refitted posterior is prepared for (the predictive's most likely ones).
PREPARED_VALUES = 256
# What PosteriorCache.prepare returns: carrier -> next value -> (memo key, posterior given it).
# With ``learning: team`` a shared posterior's entry is ("team", its first carrier) -> the stage's
# values (sorted) -> (memo key, posterior given them).
Prepared = dict[Any, dict[Any, tuple[tuple, Any]]]
# Multisets of the next stage's values a shared refitted posterior is prepared for (the likeliest),
# and the most a preparation enumerates to find them.
PREPARED_MULTISETS = 256
MULTISET_CANDIDATES = 5000
# What PosteriorCache.prepare_last returns: the missing value (None: no value) -> (memo key, posterior).
LastPrepared = dict[float | None, tuple[tuple, Any]]


class PosteriorCache:
    """``planning_priors`` of one problem's states, by the values seen so far (``Problem.tables`` holds
    one). When each carrier learns a Poisson-Gamma prior from its own values, an entry also keeps the
    sufficient statistics (sum, count) of every carrier, so the next stage of the same mission (the same
    values plus one column) updates them in O(1) per carrier instead of re-reading the history; the
    statistics are exact integers, so the posteriors are those ``planning_priors`` returns (same state).
    When every learning carrier refits a CMP (``cmp_refit``), the next stage's posterior is the
    previous stage's conditioned on the new values it learns from (its own, or with ``learning: team``
    those of every carrier sharing its prior, which share one posterior object): the same state, its
    refit started from the previous fit (a warm start). Other states (another family, a value the
    update does not take, a stage whose previous one is not cached) are computed by
    ``planning_priors`` and cached the same way.

    ``prepare`` (between decision points) builds the refitted posteriors of the next stage for each
    likely value of a carrier learning alone, and for each likely multiset of the next stage's values
    of a shared posterior; ``prepare_last``, for each likely value of the one point a stage still
    waits for. The next stage's entry takes them instead of refitting (and drops the others): the
    same objects ``posterior`` returns, so decisions do not depend on whether they were called."""

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self._fast = _poisson_gamma_fast(problem)
        self._chain = (
            problem.learns
            and problem.learning in ("carrier", "team")
            and all(isinstance(row[0], CMPRefit) or not is_uncertain(row[0]) for row in problem.priors)
        )
        # per carrier, the carriers whose values its posterior learns from (``seen_values``)
        mine = [row[0] for row in problem.priors]
        self._sharing = tuple(
            tuple(k for k, other in enumerate(mine) if other is prior) if problem.learning == "team" else (c,)
            for c, prior in enumerate(mine)
        )
        # observed[:, :stage + 1] bytes -> [priors, totals, counts]; totals None off the fast path
        self._entries: dict[bytes, list] = {}
        # prepare_last's: (stage, observed[:, :stage] bytes, missing carrier, the stage's values, options)
        self._last: tuple | None = None
        # prepared posteriors a decision has passed (freeing hundreds of them takes a millisecond)
        self._spent: list = []
        # chained posteriors conditioned on a stage's values: [refitted then, taken prepared]
        self.updates = [0, 0]

    def priors(self, state: StageState) -> tuple[Prior | None, ...]:
        """``planning_priors(problem, state)``, from the cache or the previous stage's entry."""
        entry = self._entry(state)
        if entry is None:
            return planning_priors(self.problem, state)
        if entry[0] is None:
            entry[0] = tuple(
                row[0]._after(total, float(count)) if count else row[0]
                for row, total, count in zip(self.problem.priors, entry[1], entry[2], strict=True)
            )
        return entry[0]

    def prepare(self, state: StageState) -> dict[int, dict[float, tuple[tuple, UncertainPrior]]]:
        """Per carrier whose posterior at ``state`` refits a CMP from its own values: value -> (memo key,
        its posterior given that value at the next stage) for its PREPARED_VALUES most likely next
        values (``CMPRefit.next_posteriors``); per posterior shared with ``learning: team``, under
        ("team", its first carrier): the sorted values of the carriers scheduled at the next stage
        -> (memo key, the posterior given them) for the PREPARED_MULTISETS likeliest of them
        (``likeliest_multisets`` of its predictive); kept with the state's entry (built once).
        Empty when the posteriors do not chain (another family) or no stage follows.
        ``state.stage`` -1 is the state before the first stage (nothing seen: the priors themselves)."""
        return completed(self.preparing(state))

    def preparing(self, state: StageState) -> Generator[None, None, Prepared]:
        """``prepare`` in steps: yields after each refit and returns its result; the result is kept
        with the state's entry only after the last refit (a caller that stops early keeps none)."""
        self._spent.clear()
        if not self._chain or not -1 <= int(state.stage) < state.stages - 1:
            return {}
        entry = self._entry(state)
        if entry is None:
            return {}
        if len(entry) < 4:
            ready: Prepared = {}
            for c, post in enumerate(entry[0]):
                if not isinstance(post, CMPRefit):
                    continue
                sharing = self._sharing[c]
                if len(sharing) == 1:
                    options = ready[c] = {}
                    for value, item in post.iter_next_posteriors(PREPARED_VALUES):
                        options[value] = item
                        yield
                elif sharing[0] == c:
                    scheduled = np.asarray(state.valid, dtype=bool)[list(sharing), state.stage + 1]
                    g = int(np.count_nonzero(scheduled))  # the values the next stage brings
                    team = ready[("team", c)] = {}
                    for values in likeliest_multisets(post, g, PREPARED_MULTISETS):
                        team[values] = post.prepared(values)
                        yield
            entry.append(ready)
        return entry[3]

    def sharing(self, carrier: int) -> tuple[int, ...]:
        """The carriers whose values the carrier's posterior learns from (it among them): itself, or
        with ``learning: team`` every carrier holding its prior object (``seen_values``)."""
        return self._sharing[carrier]

    def prepare_last(self, state: StageState, missing: int) -> LastPrepared:
        """With ``learning: team``, when every value of stage ``state.stage`` is in but carrier
        ``missing``'s (NaN in ``state.observed``): value of that carrier (None: no value) -> (memo key,
        the posterior the carriers sharing its prior plan with at that stage given it), for the
        PREPARED_VALUES most likely values of the posterior before the stage; built as the decision
        builds it (conditioned on the stage's values, its refit started from the previous stage's fit),
        the memo's object where it holds one. The decision at that stage takes the object of the
        value that came, when the other values are those seen here (kept until then; the last call
        only). Empty when the posteriors do not chain, the carrier learns alone or a value the update
        does not take is among the others (the decision reports it)."""
        return completed(self.preparing_last(state, missing))

    def preparing_last(self, state: StageState, missing: int) -> Generator[None, None, LastPrepared]:
        """``prepare_last`` in steps: yields after each refit; kept only after the last one."""
        self._spent.clear()
        j = int(state.stage)
        C = self.problem.n_carriers
        if (
            not (self._chain and 0 <= j < state.stages and 0 <= missing < C)
            or len(self._sharing[missing]) < 2
        ):
            return {}
        obs = np.array(state.observed, dtype=np.float64)
        obs[missing, j] = np.nan
        prev = self._entry(_at_stage(state, j - 1, obs))
        post = None if prev is None else prev[0][missing]
        if not isinstance(post, CMPRefit):
            return {}
        column = obs[:, j].tolist()
        known = [column[k] for k in self._sharing[missing] if column[k] == column[k]]
        if not all(0.0 <= v < _EXACT_SUM and v == math.floor(v) for v in known):
            return {}
        options: LastPrepared = {}
        for value in [None, *post.likeliest_values(PREPARED_VALUES)]:
            x = known if value is None else [*known, value]
            if not x:
                continue  # no value at the stage: the posterior before it
            options[value] = post.prepared(x)
            yield
        self._last = (j, obs[:, :j].tobytes(), missing, column, options)
        return options

    def stats(self, state: StageState) -> tuple[list[float], list[int]] | None:
        """Per carrier, the sum and the count of the values its Poisson-Gamma posterior has learnt from
        at ``state`` (its posterior: ``prior._after(sum, count)``), without forming the posteriors;
        None off that case. Raises ``planning_priors``' errors."""
        entry = self._entry(state) if self._fast else None
        return None if entry is None or entry[1] is None else (entry[1], entry[2])

    def _entry(self, state: StageState) -> list | None:
        """[priors or None (not formed yet), totals, counts] of the state; None for a stage out of range.
        Stage -1 (before the first stage, when the posteriors chain) holds the learning carriers' priors."""
        j = int(state.stage)
        obs = state.observed
        if type(obs) is not np.ndarray or obs.dtype != np.float64:
            obs = np.asarray(obs, dtype=np.float64)
        if not -1 <= j < obs.shape[1] or (j < 0 and not self._chain):
            return None
        key = obs[:, : j + 1].tobytes()
        hit = self._entries.get(key)
        if hit is not None:
            return hit
        if j < 0:
            first = tuple(row[0] if is_uncertain(row[0]) else None for row in self.problem.priors)
            entry: list | None = [first, None, None]
        else:
            entry = self._update(j, obs) if self._fast else self._chained(j, obs) if self._chain else None
        if entry is None:
            priors = planning_priors(self.problem, state)
            entry = self._from_scratch(j, obs, priors) if self._fast else [priors, None, None]
        if len(self._entries) >= CACHED_STATES:
            self._entries.clear()
        self._entries[key] = entry
        return entry

    def _chained(self, j: int, obs: np.ndarray) -> list | None:
        """The entry at stage j from the one at j - 1 (stage -1: before the first): each learning
        carrier's posterior conditioned on its value at stage j (None when that entry is missing)."""
        prev = self._entries.get(obs[:, :j].tobytes())
        if prev is None:
            return None
        out = list(prev[0])
        ready = prev.pop() if len(prev) > 3 else {}  # used once: the mission has moved on
        if ready:
            self._spent.append(ready)  # freed by the next preparation, off the decision's path
        column = obs[:, j].tolist()
        late = None  # prepare_last's (missing carrier, posterior) for the values that came
        last = self._last
        if last is not None and last[0] == j and last[1] == obs[:, :j].tobytes():
            self._spent.append(last)
            self._last = None  # used once
            m = last[2]
            if all(
                a == b or (a != a and b != b)
                for k, (a, b) in enumerate(zip(column, last[3], strict=True))
                if k != m
            ):
                found = last[4].get(column[m] if column[m] == column[m] else None)
                late = None if found is None else (m, found)
        done: dict[int, UncertainPrior] = {}  # first carrier of a shared posterior -> its update
        for c, post in enumerate(prev[0]):
            if post is None:
                continue
            sharing = self._sharing[c]
            if sharing[0] in done:
                out[c] = done[sharing[0]]
                continue
            x = [column[k] for k in sharing if column[k] == column[k]]  # the values seen at stage j
            hit = None
            if len(sharing) == 1 and len(x) == 1:
                hit = ready.get(c, {}).get(x[0])
            elif len(sharing) > 1:  # prepared for the stage's values, or for its last point's
                hit = ready.get(("team", sharing[0]), {}).get(tuple(sorted(x)))
                if hit is None and late is not None and late[0] in sharing:
                    hit = late[1]
            if x:
                self.updates[hit is not None] += 1
            out[c] = done[sharing[0]] = post if not x else post.posterior(x) if hit is None else adopt(*hit)
        return [tuple(out), None, None]

    @staticmethod
    def _from_scratch(j: int, obs: np.ndarray, priors: tuple) -> list:
        """The entry of ``planning_priors``' result with the statistics for the next stage's update."""
        x = obs[:, : j + 1]
        seen = x == x
        totals = np.where(seen, x, 0.0).sum(axis=1).tolist()
        if max(totals, default=0.0) >= _EXACT_SUM:
            return [priors, None, None]
        return [priors, totals, seen.sum(axis=1).tolist()]

    def _update(self, j: int, obs: np.ndarray) -> list | None:
        """The entry at stage j from the one at j - 1 (no values before stage 0) and column j; None
        when that entry is missing or a value needs ``planning_priors`` (its checks and errors)."""
        if j == 0:
            C = obs.shape[0]
            prev: list | None = [None, [0.0] * C, [0] * C]
        else:
            prev = self._entries.get(obs[:, :j].tobytes())
        if prev is None or prev[1] is None:
            return None
        totals, counts = list(prev[1]), list(prev[2])
        for c, v in enumerate(obs[:, j].tolist()):
            if v != v:  # NaN: no value at this stage
                continue
            total = totals[c] + v
            if not (0.0 <= v and total < _EXACT_SUM and v == math.floor(v)):
                return None
            totals[c] = total
            counts[c] += 1
        return [None, totals, counts]


def likeliest_multisets(prior: DiscretePrior, size: int, count: int) -> list[tuple[float, ...]]:
    """The ``count`` likeliest multisets of ``size`` independent values of ``prior`` (each a sorted
    tuple; ties by the order of enumeration), drawn from its likeliest values, as many as keep
    the multisets enumerated within MULTISET_CANDIDATES; [] for ``size`` 0."""
    if size <= 0 or count <= 0:
        return []
    v, p = prior.support()
    order = np.argsort(p, kind="stable")[::-1]
    top = 1
    while top < v.size and math.comb(top + size, size) <= MULTISET_CANDIDATES:
        top += 1
    idx = np.array(list(itertools.combinations_with_replacement(range(top), size)), dtype=np.int64)
    logp = np.log(p[order[:top]])  # a support's probabilities are > 0
    # log prod(count!) of a sorted row: the sum of log(rank within its run of equal values)
    run = np.ones(idx.shape[0])
    log_counts = np.zeros(idx.shape[0])
    for i in range(1, size):
        run = np.where(idx[:, i] == idx[:, i - 1], run + 1.0, 1.0)
        log_counts += np.log(run)
    score = logp[idx].sum(axis=1) - log_counts
    best = np.argsort(-score, kind="stable")[:count]
    values = v[order[:top]]
    return [tuple(sorted(values[row].tolist())) for row in idx[best]]


def _at_stage(state: StageState, stage: int, observed: np.ndarray) -> StageState:
    """``state`` at another stage with other observations (the cache reads only these two)."""
    import dataclasses

    return dataclasses.replace(state, stage=stage, observed=observed)


def posterior_knots(priors: Sequence[DiscretePrior]) -> list[tuple[np.ndarray, np.ndarray]]:
    """Stoploss knots (``ssap.stoploss_knots``) of each prior for ``ssap.batch_thresholds``; the
    Poisson-Gamma predictives whose support is not built yet come from ``nb_stoploss_grid`` (their
    supports are never built)."""
    from marsupial_deploy_ros.planning.ssap import stoploss_knots

    out: list = [None] * len(priors)
    lazy = [i for i, p in enumerate(priors) if isinstance(p, PoissonGamma) and "_values" not in p.__dict__]
    if lazy:
        grid = nb_stoploss_grid(
            [priors[i].shape for i in lazy],  # type: ignore[attr-defined]
            [priors[i].rate for i in lazy],  # type: ignore[attr-defined]
        )
        if grid is not None:
            x, stop = grid
            for row, i in enumerate(lazy):
                out[i] = (x, stop[row])
    return [kn if kn is not None else stoploss_knots(priors[i]) for i, kn in enumerate(out)]


def nb_stoploss_grid(shapes: Sequence[float], rates: Sequence[float]) -> tuple[np.ndarray, np.ndarray] | None:
    """(x, S): the stoploss S[i, k] = E[(X_i - x_k)^+] of the predictive of each Poisson-Gamma(shape_i,
    rate_i) on one integer grid x = 0..K holding all but < TAIL_EPS / 10 of every one's mass (the
    support ``PoissonGamma`` truncates to, up to that mass); None when no such grid of at most
    MAX_SUPPORT points is found (then use each prior's own support)."""
    # mean + 10 sd + 40 of each NB(a, p = b / (b + 1)): mean a / b, sd sqrt(a (b + 1)) / b
    ends = [a / b + 10.0 * math.sqrt(a * (b + 1.0)) / b for a, b in zip(shapes, rates, strict=True)]
    k = math.ceil(max(ends) + 40.0)
    a, b = np.asarray(shapes, dtype=np.float64), np.asarray(rates, dtype=np.float64)
    p = b / (b + 1.0)
    if k + 1 > MAX_SUPPORT or float(np.max(special.betainc(k + 1.0, a, 1.0 - p))) > TAIL_EPS / 10:
        return None
    x = np.arange(k + 1.0)
    logp = _nb_logpmf(x, a[:, None], np.log1p(-p)[:, None])
    pmf = np.exp(logp - logp.max(axis=1, keepdims=True))
    pmf /= pmf.sum(axis=1, keepdims=True)
    tail_p = np.zeros_like(pmf)  # P(X > k)
    tail_m = np.zeros_like(pmf)  # E[X; X > k]
    tail_p[:, :-1] = np.cumsum(pmf[:, :0:-1], axis=1)[:, ::-1]
    tail_m[:, :-1] = np.cumsum((pmf * x)[:, :0:-1], axis=1)[:, ::-1]
    return x, np.maximum(tail_m - x * tail_p, 0.0)


def poisson_gamma_reach(prior: PoissonGamma, count: int, sds: float = 6.0) -> range:
    """The sums of ``count`` values a mission is likely to see from this prior: 0..mean + sds sd + 10
    of their prior predictive NB(shape, rate / (rate + count))."""
    a, b = prior.shape, prior.rate
    mean = a * count / b
    sd = math.sqrt(a * count * (b + count)) / b
    return range(math.ceil(mean + sds * sd + 10.0) + 1)
