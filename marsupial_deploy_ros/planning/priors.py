"""Prior distributions of the value observed at a decision point (thesis Sec. 3.3: Poisson, CMP, histogram).

Every prior exposes ``expect_clip(lo, hi) = E[clip(X, lo, hi)]``, the one integral the SSAP recurrence
(3.4) needs. For discrete priors it is evaluated from the stop-loss transform S(t) = E[(X - t)^+], a
piecewise-linear function with knots at the support points, tabulated once with cumulative sums:

    E[clip(X, lo, hi)] = H(lo) - S(hi),   H(t) = E[max(X, t)] = t + S(t),  H(-inf) = E[X],  S(+inf) = 0,

so one evaluation is two ``np.interp`` calls, exact on the (tail-truncated) support, with no
``+-inf * 0`` special cases and none of the floor/ceiling ties of (3.6).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike
from scipy import special

from marsupial_deploy_ros.planning.errors import PlanningError, brief

# Probability mass left out on each side when a discrete support is truncated.
TAIL_EPS = 1e-15
# At most this many support points are kept; wider supports are lumped onto an evenly spaced grid.
MAX_SUPPORT = 65_536
# Above this mode the CMP support (sd ~ sqrt(mode / nu)) is described by its normal limit.
CMP_EXACT_MODE = 1e9
# Search box of a CMP fit (fitting) and refit (learning): lam in [1e-6, 1e3], nu in [1e-2, 5].
LOG_LAM_BOUNDS = (math.log(1e-6), math.log(1e3))
LOG_NU_BOUNDS = (math.log(1e-2), math.log(5.0))
# A CMP whose upper tail (40 nats below the mode) reaches beyond this is refused.
CMP_MAX_SUPPORT_VALUE = 1e15
# Largest value a pmf / histogram / normal prior may name (E[clip] keeps ~1e-16 x this absolute accuracy).
MAX_VALUE = 1e12
FAMILIES = ("poisson", "cmp", "histogram", "pmf", "normal")
# Priors with a hyperprior that learn from the values seen (planning.learning).
UNCERTAIN_FAMILIES = ("poisson_gamma", "dirichlet", "cmp_refit", "normal_gamma")


@runtime_checkable
class Prior(Protocol):
    """What the planners need from a prior of one decision point's value."""

    discrete: bool
    dist: Any

    def mean(self) -> float: ...
    def expect_clip(self, lo: ArrayLike, hi: ArrayLike) -> np.ndarray: ...
    def sample(self, rng: np.random.Generator, size: Any = None) -> np.ndarray: ...
    def draw(self, rng: np.random.Generator, size: Any = None) -> np.ndarray: ...
    def ppf(self, q: float) -> float: ...
    def support(self) -> tuple[np.ndarray, np.ndarray]: ...
    def to_spec(self) -> dict: ...


class DiscretePrior:
    """A prior on finitely many sorted values (the truncated support) with probabilities summing to 1.

    Subclasses set the support; this class provides the fast E[clip] and sampling.
    ``draw`` is the inverse-CDF sampler over the (truncated) support, one uniform of ``rng`` per draw:
    the planners sample futures with it. ``sample`` is the distribution's own sampler (the same
    inverse CDF unless a subclass has an exact one, e.g. Poisson).
    """

    discrete = True
    # Buckets of the inverse-CDF look-up table over [0, 1) (a power of two, so u * K is exact).
    _LUT_BUCKETS = 4096

    def __init__(self, values: np.ndarray, probs: np.ndarray) -> None:
        values = np.asarray(values, dtype=np.float64)
        probs = np.asarray(probs, dtype=np.float64)
        keep = probs > 0
        values, probs = values[keep], probs[keep]
        probs = probs / probs.sum()
        self._values = values
        self._probs = probs
        self._cdf = np.cumsum(probs)
        self._cdf[-1] = 1.0
        # Upper-tail sums from the right for accuracy: G_k = P(X > v_k), T_k = E[X; X > v_k].
        rp = probs[::-1]
        tail_p = np.concatenate([np.cumsum(rp)[::-1][1:], [0.0]])
        tail_m = np.concatenate([np.cumsum((values * probs)[::-1])[::-1][1:], [0.0]])
        self._stoploss = np.maximum(tail_m - values * tail_p, 0.0)  # S(v_k)
        self._mean = float(np.dot(values, probs))
        self._dist: Any = None
        self._lut: tuple[np.ndarray, np.ndarray] | None = None

    def share_support(self, other: DiscretePrior) -> None:
        """Become a prior with ``other``'s pmf: its support and tables are taken, not recomputed."""
        self._values, self._probs, self._cdf = other._values, other._probs, other._cdf
        self._stoploss, self._mean = other._stoploss, other._mean
        self._dist = None
        self._lut = None

    # -- Prior protocol ---------------------------------------------------------------------------
    @property
    def dist(self) -> Any:
        """scipy.stats distribution (rv_discrete on the support unless a subclass has an exact one)."""
        if self._dist is None:
            from scipy import stats  # imported lazily: scipy.stats costs ~1 s of CLI start-up

            self._dist = stats.rv_discrete(name=type(self).__name__, values=(self._values, self._probs))
        return self._dist

    def mean(self) -> float:
        """Mean of the (truncated) support, consistent with expect_clip(-inf, inf)."""
        return self._mean

    def support(self) -> tuple[np.ndarray, np.ndarray]:
        """(values, probs), sorted, tail-truncated, probs sum to 1. Do not modify the arrays."""
        return self._values, self._probs

    def stoploss(self, t: ArrayLike) -> np.ndarray:
        """S(t) = E[(X - t)^+], vectorised; S(-inf) = +inf, S(+inf) = 0."""
        t = np.asarray(t, dtype=np.float64)
        v = self._values
        s = np.interp(t, v, self._stoploss)
        below = t < v[0]
        if np.any(below):
            s = np.where(below, self._mean - t, s)
        return s

    def expect_clip(self, lo: ArrayLike, hi: ArrayLike) -> np.ndarray:
        """E[clip(X, lo, hi)] (numpy clip semantics: hi wins if lo > hi), vectorised, lo/hi may be +-inf."""
        lo, hi = np.broadcast_arrays(np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64))
        v = self._values
        # H(lo) = E[max(X, lo)]: mean below the support, lo above it, interpolated between.
        h_lo = np.interp(lo, v, v + self._stoploss)
        h_lo = np.where(lo > v[-1], lo, h_lo)
        s_hi = np.interp(hi, v, self._stoploss)
        s_hi = np.where(hi < v[0], self._mean - hi, s_hi)
        with np.errstate(invalid="ignore"):
            out = h_lo - s_hi
        out = np.where(lo > hi, hi, out)
        # Both bounds -inf (or both +inf): the clip is that constant.
        out = np.where((lo == hi) & np.isinf(lo), lo, out)
        return out

    def sample(self, rng: np.random.Generator, size: Any = None) -> np.ndarray:
        """Draws from the prior (here: ``draw``)."""
        return self.draw(rng, size)

    def draw(self, rng: np.random.Generator, size: Any = None) -> np.ndarray:
        """Inverse-CDF draws over the support: value k for u = rng.random() in [cdf[k-1], cdf[k])."""
        u = rng.random(size)
        if np.ndim(u) == 0:
            idx = np.searchsorted(self._cdf, u, side="right")
        else:
            idx = self._inverse_cdf(u)
        return self._values[np.minimum(idx, self._values.size - 1)]

    def _inverse_cdf(self, u: np.ndarray) -> np.ndarray:
        """searchsorted(cdf, u, "right") by a bucket table: a bucket without a CDF step maps every u
        in it to one index; only the draws in buckets holding a step are searched."""
        if self._lut is None:
            edges = np.arange(self._LUT_BUCKETS + 1) / self._LUT_BUCKETS
            lo = np.searchsorted(self._cdf, edges[:-1], side="right")
            hi = np.searchsorted(self._cdf, np.nextafter(edges[1:], 0.0), side="right")
            self._lut = (lo, lo != hi)
        lut, ambiguous = self._lut
        k = (u * self._LUT_BUCKETS).astype(np.intp)
        idx = lut[k]
        amb = ambiguous[k]
        if amb.any():
            idx[amb] = np.searchsorted(self._cdf, u[amb], side="right")
        return idx

    def ppf(self, q: float) -> float:
        """Smallest support value v with P(X <= v) >= q."""
        idx = int(np.searchsorted(self._cdf, q - 1e-12, side="left"))
        return float(self._values[min(idx, self._values.size - 1)])

    def to_spec(self) -> dict:  # pragma: no cover - subclasses override
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.to_spec()})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, DiscretePrior) and self.to_spec() == other.to_spec()

    def __hash__(self) -> int:
        return hash(repr(self.to_spec()))


def _integer_grid(lo: int, hi: int) -> tuple[np.ndarray, float]:
    """(x, log_step): the integers lo..hi, or at most MAX_SUPPORT evenly spaced ones when wider (each
    standing for ``exp(log_step)`` integers of a lumped window)."""
    if hi - lo + 1 <= MAX_SUPPORT:
        return np.arange(lo, hi + 1, dtype=np.float64), 0.0
    x = np.unique(np.round(np.linspace(float(lo), float(hi), MAX_SUPPORT)))
    return x, math.log((hi - lo) / (x.size - 1))


def _integer_window_probs(logpmf, lo: int, hi: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Support lo..hi (lumped onto at most MAX_SUPPORT evenly spaced integers), normalised in log space.

    Returns (values, probs, log of the sum of the unnormalised pmf over lo..hi, estimated when lumped).
    """
    x, log_step = _integer_grid(lo, hi)
    logp = logpmf(x)
    log_z = float(special.logsumexp(logp))
    p = np.exp(logp - log_z)
    keep = p > 0
    return x[keep], p[keep], log_z + log_step


class Poisson(DiscretePrior):
    """Poisson(lam) on 0, 1, 2, ... (thesis (3.5)); support truncated to mass 1 - 2e-15."""

    def __init__(self, lam: float) -> None:
        self.lam = float(lam)
        log_lam, sd = math.log(self.lam), math.sqrt(self.lam)
        lo = max(0, math.floor(self.lam - 9 * sd - 40))
        hi = math.ceil(self.lam + 9 * sd + 40)

        def logpmf(x: np.ndarray) -> np.ndarray:
            return x * log_lam - self.lam - special.gammaln(x + 1.0)

        x, p, _ = _integer_window_probs(logpmf, lo, hi)
        # Cut each tail where it holds < TAIL_EPS.
        cdf = np.cumsum(p)
        sf = np.cumsum(p[::-1])[::-1]
        keep = (cdf >= TAIL_EPS) & (sf >= TAIL_EPS)
        super().__init__(x[keep], p[keep])

    @property
    def dist(self) -> Any:
        """scipy.stats.poisson(lam) (exact, untruncated)."""
        if self._dist is None:
            from scipy import stats

            self._dist = stats.poisson(self.lam)
        return self._dist

    def sample(self, rng: np.random.Generator, size: Any = None) -> np.ndarray:
        """Exact Poisson draws (untruncated); ``draw`` samples the truncated support by inverse CDF."""
        return np.asarray(rng.poisson(self.lam, size), dtype=np.float64)

    def to_spec(self) -> dict:
        return {"family": "poisson", "lam": self.lam}


def cmp_window(lam: float, nu: float):
    """(lo, hi, unnormalised log-pmf) of CMP(lam, nu) holding all but ~1e-17 of the mass; None when the mode
    lam^(1/nu) exceeds CMP_EXACT_MODE (the normal limit is used there)."""
    log_lam = math.log(lam)
    log_mode = log_lam / nu
    if log_mode > math.log(CMP_EXACT_MODE):
        return None

    def logpmf(x: np.ndarray) -> np.ndarray:
        return x * log_lam - nu * special.gammaln(x + 1.0)

    def at(x: int) -> float:
        return float(logpmf(np.array([float(x)]))[0])

    mode = math.floor(math.exp(log_mode)) if log_lam > 0 else 0
    top = at(mode)
    base = max(10, int(min(10 * math.sqrt(max(mode, 1) / nu), 1e7)))  # first guess: 10 sd; doubled below
    step = base
    lo = max(0, mode - step)
    while lo > 0 and at(lo) > top - 40:
        step *= 2
        lo = max(0, mode - step)
    step = base
    hi = mode + step
    while at(hi) > top - 40 and hi <= CMP_MAX_SUPPORT_VALUE:
        step *= 2
        hi = mode + step
    # Shrink to the interval where the (concave) log-pmf is above top - 40, by bisection on each side,
    # so that a generous first guess never forces lumping of a narrow distribution.
    cut = top - 40

    def edge(inside: int, outside: int) -> int:
        while abs(outside - inside) > 1:
            mid = (inside + outside) // 2
            if at(mid) > cut:
                inside = mid
            else:
                outside = mid
        return outside

    if lo < mode and at(lo) <= cut:
        lo = edge(mode, lo)
    if at(hi) <= cut:
        hi = edge(mode, hi)
    return lo, hi, logpmf


# Nats below its largest log-weight at which a CMP window's edge must lie to hold the distribution.
CMP_EDGE_NATS = 40.0


class CMPTerms:
    """The integers of a CMP window with their log x!: the one home of the CMP normaliser.

    Under CMP(lam, nu) the integer x has log-weight x log lam - nu log x!; ``normalise`` turns the
    log-weights over the window into probabilities and log Z (a log-sum-exp). One window serves every
    (lam, nu) it ``covers``, so a refit's steps share one array of x and log x!. A window wider than
    MAX_SUPPORT is lumped onto an evenly spaced grid (``_integer_grid``); Z is then estimated.
    """

    def __init__(self, lo: int, hi: int, stats: np.ndarray | None = None) -> None:
        """``stats``: the rows below for the integers lo..hi (cut from a wider window), not computed."""
        self.lo, self.hi = int(lo), int(hi)
        if stats is None:
            x, self.log_step = _integer_grid(self.lo, self.hi)
            stats = np.stack([x, special.gammaln(x + 1.0)])
        else:
            self.log_step = 0.0
        self.lumped = self.log_step != 0.0
        # rows: x and log x! (the CMP's sufficient statistics) at each point of the window
        self.stats = stats

    @classmethod
    def around(cls, lam: float, nu: float) -> CMPTerms | None:
        """The terms of ``cmp_window(lam, nu)``; None in the normal limit (may raise OverflowError)."""
        window = cmp_window(lam, nu)
        return None if window is None else cls(window[0], window[1])

    def widened(self) -> CMPTerms:
        """This window with half its width more on each side (within MAX_SUPPORT and >= 0), so the
        (lam, nu) near the one it was made for are covered too (a refit's next candidates)."""
        pad = (self.hi - self.lo) // 2 + 1
        if self.lumped or self.hi - self.lo + 1 + 2 * pad > MAX_SUPPORT:
            return self
        return CMPTerms(max(0, self.lo - pad), self.hi + pad)

    @property
    def x(self) -> np.ndarray:
        return self.stats[0]

    def log_weights(self, log_lam: float, nu: float) -> np.ndarray:
        """x log lam - nu log x! at every x of the window."""
        return self.stats[0] * log_lam - nu * self.stats[1]

    def _cut(self, log_lam: float, nu: float, logw: np.ndarray) -> float | None:
        """``cmp_window``'s cut: the log-weight at the mode floor(lam^(1/nu)) less CMP_EDGE_NATS; None
        when the mode lies outside this window (or the window is lumped, or in the normal limit)."""
        log_mode = log_lam / nu
        if self.lumped or log_mode > math.log(CMP_EXACT_MODE):
            return None
        mode = math.floor(math.exp(log_mode)) if log_lam > 0 else 0
        if not self.lo <= mode <= self.hi:
            return None
        return float(logw[mode - self.lo]) - CMP_EDGE_NATS

    def covers(self, log_lam: float, nu: float, logw: np.ndarray) -> bool:
        """Whether this window holds ``cmp_window(lam, nu)`` (its log-weights ``logw`` at or below the
        cut at both ends, or the window starts at 0): the log-weight is concave in x, so the window
        then holds all but < 1e-17 of CMP(lam, nu), and ``within`` finds that CMP's own window."""
        cut = self._cut(log_lam, nu, logw)
        return cut is not None and (self.lo == 0 or float(logw[0]) <= cut) and float(logw[-1]) <= cut

    def within(self, lam: float, nu: float) -> CMPTerms | None:
        """The terms of ``cmp_window(lam, nu)`` cut from this window without searching (the interval
        where the log-weight is above the cut, and one integer more on each side); None when this
        window does not hold it."""
        log_lam = math.log(lam)
        logw = self.log_weights(log_lam, nu)
        cut = self._cut(log_lam, nu, logw)
        if cut is None:
            return None
        inside = np.flatnonzero(logw > cut)
        lo, hi = self.lo + int(inside[0]), self.lo + int(inside[-1]) + 1
        lo = lo - 1 if lo > 0 else 0
        if lo < self.lo or hi > self.hi:
            return None
        return CMPTerms(lo, hi, self.stats[:, lo - self.lo : hi - self.lo + 1])

    def normalise(self, logw: np.ndarray) -> tuple[np.ndarray, float]:
        """(probs over the window, log Z): one exp of the log-weights less their largest, whose own
        term (1) is kept out of the sum for log1p's accuracy when the others are small."""
        i = int(logw.argmax())
        top = float(logw[i])
        w = np.exp(logw - top)
        w[i] = 0.0
        rest = float(w.sum())
        w[i] = 1.0
        return w / (1.0 + rest), top + math.log1p(rest) + self.log_step


def cmp_log_normaliser(lam: float, nu: float) -> float:
    """log Z(lam, nu) = log sum_x lam^x / (x!)^nu, by log-sum-exp over the adaptive window."""
    terms = CMPTerms.around(lam, nu)
    if terms is None:
        raise PlanningError(f"prior: CMP(lam={lam:g}, nu={nu:g}) mode beyond {CMP_EXACT_MODE:g}") from None
    return terms.normalise(terms.log_weights(math.log(lam), nu))[1]


class CMP(DiscretePrior):
    """Conway–Maxwell–Poisson(lam, nu): P(x) ∝ lam^x / (x!)^nu (thesis (3.7)).

    The normaliser Z(lam, nu) is a log-sum-exp over a window around the mode floor(lam^(1/nu)) that is
    widened until both edges are 40 nats below the mode (the log-pmf is concave, so the tails beyond
    hold < 1e-17). Windows wider than MAX_SUPPORT are lumped onto an evenly spaced integer grid; a mode
    beyond 1e9 (e.g. lam = 1e3, nu < 1/3) uses the asymptotic normal limit (mean lam^(1/nu) - (nu-1)/(2 nu),
    variance lam^(1/nu) / nu) on that grid, since log-pmf differences are not representable in float64.
    """

    def __init__(self, lam: float, nu: float, terms: CMPTerms | None = None) -> None:
        """``terms``: a window holding CMP(lam, nu)'s, which is then cut from it (``CMPTerms.within``)
        instead of searched for; the prior is the same."""
        self.lam = float(lam)
        self.nu = float(nu)
        own = None if terms is None else terms.within(self.lam, self.nu)
        if own is None:
            own = terms = CMPTerms.around(self.lam, self.nu)
        # a window holding this CMP (``terms`` when given): where a refit warm-started here begins
        self.terms: CMPTerms | None = terms
        self.log_normaliser: float | None = None  # log Z(lam, nu); None in the normal limit
        if own is None:
            mode = self.lam ** (1.0 / self.nu)
            mu = mode - (self.nu - 1) / (2 * self.nu)
            sd = math.sqrt(mode / self.nu)
            lo, hi = max(0.0, float(math.floor(mu - 12 * sd))), float(math.ceil(mu + 12 * sd))
            x = np.unique(np.round(np.linspace(lo, hi, MAX_SUPPORT)))
            logp = -0.5 * ((x - mu) / sd) ** 2
            p = np.exp(logp - special.logsumexp(logp))
        else:
            p, self.log_normaliser = own.normalise(own.log_weights(math.log(self.lam), self.nu))
            x = own.x
        super().__init__(x, p)

    def logpmf(self, x: ArrayLike) -> np.ndarray:
        """log P(X = x) for integers x >= 0 (exact normaliser; needs the non-normal-limit regime)."""
        x = np.asarray(x, dtype=np.float64)
        if self.log_normaliser is None:
            return np.asarray(self.dist.logpmf(x), dtype=np.float64)
        return x * math.log(self.lam) - self.nu * special.gammaln(x + 1.0) - self.log_normaliser

    def to_spec(self) -> dict:
        return {"family": "cmp", "lam": self.lam, "nu": self.nu}


class Pmf(DiscretePrior):
    """An explicit pmf on finitely many non-negative values."""

    def __init__(self, support: Sequence[float], probs: Sequence[float]) -> None:
        s = np.asarray(support, dtype=np.float64)
        p = np.asarray(probs, dtype=np.float64)
        order = np.argsort(s, kind="stable")
        self._spec_support = [float(v) for v in s]
        self._spec_probs = [float(v) for v in p]
        super().__init__(s[order], p[order])

    def to_spec(self) -> dict:
        return {"family": "pmf", "support": list(self._spec_support), "probs": list(self._spec_probs)}


class Histogram(DiscretePrior):
    """The empirical distribution of recorded values (thesis Sec. 3.3.3: SSAP-Hist)."""

    def __init__(self, values: Sequence[float]) -> None:
        v = np.asarray(values, dtype=np.float64)
        self.values = tuple(float(x) for x in v)
        uniq, counts = np.unique(v, return_counts=True)
        super().__init__(uniq, counts / counts.sum())

    def to_spec(self) -> dict:
        return {"family": "histogram", "values": list(self.values)}


class Normal:
    """Normal(mean, std), e.g. a Gaussian-process prediction at the next location (thesis Sec. 4.3.4)."""

    discrete = False

    def __init__(self, mean: float, std: float) -> None:
        self.mu = float(mean)
        self.sigma = float(std)
        self._dist: Any = None

    @property
    def dist(self) -> Any:
        """scipy.stats.norm(mean, std)."""
        if self._dist is None:
            from scipy import stats

            self._dist = stats.norm(self.mu, self.sigma)
        return self._dist

    def mean(self) -> float:
        return self.mu

    def expect_clip(self, lo: ArrayLike, hi: ArrayLike) -> np.ndarray:
        """Closed form: E[max(X, lo)] - E[(X - hi)^+], with hi winning if lo > hi."""
        lo, hi = np.broadcast_arrays(np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64))
        mu, sg = self.mu, self.sigma
        with np.errstate(invalid="ignore"):
            z_lo = (lo - mu) / sg
            h_lo = mu + np.where(np.isneginf(lo), 0.0, (lo - mu) * special.ndtr(z_lo) + sg * _phi(z_lo))
            h_lo = np.where(np.isposinf(lo), lo, h_lo)
            z_hi = (mu - hi) / sg
            s_hi = np.where(np.isposinf(hi), 0.0, (mu - hi) * special.ndtr(z_hi) + sg * _phi(z_hi))
            s_hi = np.where(np.isneginf(hi), np.inf, s_hi)
            out = h_lo - s_hi
        out = np.where(lo > hi, hi, out)
        out = np.where((lo == hi) & np.isinf(lo), lo, out)
        return out

    def sample(self, rng: np.random.Generator, size: Any = None) -> np.ndarray:
        return rng.normal(self.mu, self.sigma, size)

    def draw(self, rng: np.random.Generator, size: Any = None) -> np.ndarray:
        """The planners' sampler: a continuous prior has no support to invert, so ``sample``."""
        return self.sample(rng, size)

    def ppf(self, q: float) -> float:
        return self.mu + self.sigma * float(special.ndtri(q))

    def support(self) -> tuple[np.ndarray, np.ndarray]:
        raise PlanningError("prior: a normal prior is continuous and has no discrete support") from None

    def to_spec(self) -> dict:
        return {"family": "normal", "mean": self.mu, "std": self.sigma}

    def __repr__(self) -> str:
        return f"Normal({self.to_spec()})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Normal) and self.to_spec() == other.to_spec()

    def __hash__(self) -> int:
        return hash(repr(self.to_spec()))


def _phi(z: np.ndarray) -> np.ndarray:
    """Standard normal density; +-inf and NaN (from infinite bounds, masked by the caller) give 0."""
    z = np.clip(np.nan_to_num(z, nan=0.0), -40.0, 40.0)
    return np.exp(-0.5 * z * z) / math.sqrt(2 * math.pi)


# -- constructors with validation ------------------------------------------------------------------


def _number(spec: Mapping, key: str, field: str, *, positive: bool = False, nonneg: bool = False) -> float:
    if key not in spec:
        raise PlanningError(f"{field}.{key}: missing") from None
    value = spec[key]
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise PlanningError(f"{field}.{key}: must be a number, got {brief(value)}") from None
    value = float(value)
    if not math.isfinite(value):
        raise PlanningError(f"{field}.{key}: must be finite, got {value}") from None
    if positive and value <= 0:
        raise PlanningError(f"{field}.{key}: must be > 0, got {value:g}") from None
    if nonneg and value < 0:
        raise PlanningError(f"{field}.{key}: must be >= 0, got {value:g}") from None
    return value


def _number_list(spec: Mapping, key: str, field: str) -> np.ndarray:
    if key not in spec:
        raise PlanningError(f"{field}.{key}: missing") from None
    value = spec[key]
    if isinstance(value, str | bytes | Mapping) or not isinstance(value, Sequence | np.ndarray):
        raise PlanningError(f"{field}.{key}: must be a list of numbers, got {type(value).__name__}") from None
    if len(value) == 0:
        raise PlanningError(f"{field}.{key}: must not be empty") from None
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            raise PlanningError(f"{field}.{key}[{i}]: must be a number, got {brief(v)}") from None
        if not math.isfinite(float(v)):
            raise PlanningError(f"{field}.{key}[{i}]: must be finite, got {brief(v)}") from None
        if float(v) < 0:
            raise PlanningError(f"{field}.{key}[{i}]: must be >= 0, got {brief(v)}") from None
        if float(v) > MAX_VALUE:
            raise PlanningError(f"{field}.{key}[{i}]: must be <= {MAX_VALUE:g}, got {brief(v)}") from None
    return np.asarray(value, dtype=np.float64)


_FIELDS = {
    "poisson": ("lam",),
    "cmp": ("lam", "nu"),
    "histogram": ("values",),
    "pmf": ("support", "probs"),
    "normal": ("mean", "std"),
}


def check_spec_fields(spec: Mapping, family: str, fields: Sequence[str], field: str) -> None:
    """Refuse a key of a prior spec that is neither ``family`` nor one of its family's ``fields``."""
    for key in spec:
        if key != "family" and key not in fields:
            raise PlanningError(
                f"{field}.{key}: unknown field for family {family} (fields: {', '.join(fields)})"
            ) from None


def prior_from_spec(spec: Any, field: str = "prior") -> Prior:
    """Build a prior from ``{family: poisson, lam: 4}`` etc.; a bad field raises a one-line PlanningError."""
    if isinstance(spec, Prior) and not isinstance(spec, Mapping):
        return spec
    if not isinstance(spec, Mapping):
        raise PlanningError(
            f"{field}: must be a mapping with a 'family', got {type(spec).__name__}"
        ) from None
    known = ", ".join(FAMILIES + UNCERTAIN_FAMILIES)
    if "family" not in spec:
        raise PlanningError(f"{field}.family: missing (one of {known})") from None
    family = spec["family"]
    if isinstance(family, str) and family.lower() in UNCERTAIN_FAMILIES:
        from marsupial_deploy_ros.planning.learning import uncertain_from_spec

        return uncertain_from_spec(spec, field)
    if not isinstance(family, str) or family.lower() not in _FIELDS:
        raise PlanningError(f"{field}.family: unknown family {brief(family)} (one of {known})") from None
    family = family.lower()
    check_spec_fields(spec, family, _FIELDS[family], field)
    if family == "poisson":
        lam = _number(spec, "lam", field, positive=True)
        if lam > 1e7:
            raise PlanningError(f"{field}.lam: must be <= 1e7, got {lam:g}") from None
        return Poisson(lam)
    if family == "cmp":
        lam = _number(spec, "lam", field, positive=True)
        nu = _number(spec, "nu", field, positive=True)
        if nu > 5:
            raise PlanningError(f"{field}.nu: must be in (0, 5], got {nu:g}") from None
        if lam > 1e3:
            raise PlanningError(f"{field}.lam: must be <= 1e3 for cmp, got {lam:g}") from None
        if lam >= 1 and math.log(lam) / nu > 700:
            raise PlanningError(
                f"{field}.nu: CMP(lam={lam:g}, nu={nu:g}) has mode lam^(1/nu) beyond float range"
            ) from None
        try:
            window = cmp_window(lam, nu)
        except OverflowError:
            window = False
        if window is False or (window is not None and window[1] > CMP_MAX_SUPPORT_VALUE):
            raise PlanningError(
                f"{field}.nu: CMP(lam={lam:g}, nu={nu:g}) has a tail beyond {CMP_MAX_SUPPORT_VALUE:g}"
            ) from None
        return CMP(lam, nu)
    if family == "histogram":
        return Histogram(_number_list(spec, "values", field))
    if family == "pmf":
        support = _number_list(spec, "support", field)
        if "probs" not in spec:
            raise PlanningError(f"{field}.probs: missing") from None
        probs = _number_list(spec, "probs", field)
        if probs.size != support.size:
            raise PlanningError(
                f"{field}.probs: has {probs.size} entries but support has {support.size}"
            ) from None
        if np.unique(support).size != support.size:
            raise PlanningError(f"{field}.support: values must be distinct") from None
        total = float(probs.sum())
        if abs(total - 1.0) > 1e-6:
            raise PlanningError(f"{field}.probs: must sum to 1, got {total:.9g}") from None
        return Pmf(support, probs)
    mean = _number(spec, "mean", field)
    std = _number(spec, "std", field, positive=True)
    if abs(mean) > MAX_VALUE or std > MAX_VALUE:
        raise PlanningError(f"{field}: normal mean and std must be within {MAX_VALUE:g} in size") from None
    return Normal(mean, std)


def poisson(lam: float) -> Poisson:
    """Validated Poisson(lam)."""
    return prior_from_spec({"family": "poisson", "lam": lam})  # type: ignore[return-value]


def cmp(lam: float, nu: float) -> CMP:
    """Validated CMP(lam, nu)."""
    return prior_from_spec({"family": "cmp", "lam": lam, "nu": nu})  # type: ignore[return-value]


def histogram(values: Sequence[float]) -> Histogram:
    """Validated empirical histogram of values."""
    return prior_from_spec({"family": "histogram", "values": list(values)})  # type: ignore[return-value]


def pmf(support: Sequence[float], probs: Sequence[float]) -> Pmf:
    """Validated explicit pmf."""
    return prior_from_spec({"family": "pmf", "support": list(support), "probs": list(probs)})  # type: ignore[return-value]


def normal(mean: float, std: float) -> Normal:
    """Validated Normal(mean, std)."""
    return prior_from_spec({"family": "normal", "mean": mean, "std": std})  # type: ignore[return-value]


class PointPriors:
    """The priors of a list of decision points, grouped by prior object: the one place that draws the
    values of many points at once (trials, and the futures the planners simulate).

    Points sharing a prior object are drawn in one call, groups in the order of their first point, so a
    seed gives the same values wherever the same points are drawn.
    """

    def __init__(self, priors: Sequence[Prior]) -> None:
        groups: dict[int, tuple[Prior, list[int]]] = {}
        for m, p in enumerate(priors):
            groups.setdefault(id(p), (p, []))[1].append(m)
        self.size = len(priors)
        self.groups = [(p, np.asarray(ix, dtype=np.intp)) for p, ix in groups.values()]

    def draw(self, rng: np.random.Generator, samples: int) -> np.ndarray:
        """(samples, points) values by each prior's ``draw`` (the planners' sampler)."""
        out = np.empty((samples, self.size))
        for p, ix in self.groups:
            out[:, ix] = p.draw(rng, (samples, ix.size))
        return out

    def sample_trial(self, rng: np.random.Generator) -> np.ndarray:
        """(points,) values of one trial by each prior's own ``sample``; an uncertain prior
        (planning.learning) first draws the trial's world from its hyperprior, shared by its points."""
        out = np.empty(self.size)
        for p, ix in self.groups:
            world = p.sample_world(rng) if hasattr(p, "sample_world") else p
            out[ix] = np.asarray(world.sample(rng, ix.size), dtype=np.float64)
        return out


# Compact-form keys whose value is a list ("0;1;2" or "[0,1,2]").
LIST_KEYS = ("values", "support", "probs", "concentration")


def _split_items(text: str) -> list[str]:
    """Split ``a=1,b=[1,2],c=3`` at the commas outside brackets."""
    items, depth, cur = [], 0, []
    for ch in text:
        if ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        if ch == "," and depth == 0:
            items.append("".join(cur))
            cur = []
        else:
            cur.append(ch)
    items.append("".join(cur))
    return items


def parse_prior(text: str, field: str = "prior") -> Prior:
    """Parse ``"poisson:lam=4"``, ``"cmp:lam=3,nu=0.7"``, ``"normal:mean=1,std=2"``,
    ``"pmf:support=0;1;2,probs=0.2;0.3;0.5"``, ``"histogram:values=1;2;2;5"``, the uncertain forms
    ``"poisson_gamma:shape=8,rate=2"``, ``"dirichlet:support=[0,1,2],concentration=[1,1,1]"``,
    ``"dirichlet:values=[1,2,2,5],weight=10"``, ``"cmp_refit:lam=3,nu=0.7,weight=10"``,
    ``"normal_gamma:mean=400,var=40000,weight=1"``. Lists are ``a;b;c`` or ``[a,b,c]``. A YAML/JSON
    mapping or the name of a spec file is user input, read by ``io.specs.prior_from_text``."""
    if not isinstance(text, str) or not text.strip():
        raise PlanningError(f"{field}: empty prior text") from None
    text = text.strip()
    family, _, rest = text.partition(":")
    spec: dict[str, Any] = {"family": family.strip()}
    if rest.strip():
        if rest.count("[") != rest.count("]"):
            raise PlanningError(f"{field}: unbalanced brackets in {brief(text)}") from None
        for item in _split_items(rest):
            key, eq, value = item.partition("=")
            key = key.strip()
            if not eq or not key:
                raise PlanningError(
                    f"{field}: expected key=value, got {brief(item.strip())} in {brief(text)}"
                ) from None
            if key in spec:
                raise PlanningError(f"{field}: {brief(key)} given twice in {brief(text)}") from None
            if key in LIST_KEYS:
                value = value.strip()
                if value.startswith("[") and value.endswith("]"):
                    value = value[1:-1].replace(",", ";")
                parts = [p for p in value.replace(" ", ";").split(";") if p.strip()]
                spec[key] = [_parse_float(p, f"{field}.{key}") for p in parts]
            else:
                spec[key] = _parse_float(value, f"{field}.{key}")
    return prior_from_spec(spec, field)


def _parse_float(text: str, field: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise PlanningError(f"{field}: not a number: {brief(text.strip())}") from None
