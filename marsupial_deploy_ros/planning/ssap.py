"""SSAP deployment thresholds for one carrier (thesis Sec. 3.2, recurrence (3.4), Alg. 1).

With n valid stages remaining, the thresholds -inf = a_{0,n} <= a_{1,n} <= ... <= a_{n,n} = +inf split
the line into n intervals; a value in (a_{i-1,n}, a_{i,n}] is assigned the i-th smallest p. With r
passengers left the p's are n - r zeros and r ones, so the carrier deploys iff x > a_{n-r,n} (or r >= n).
The recurrence (3.4) is

    a_{i,n+1} = E[clip(X, a_{i-1,n}, a_{i,n})],

X the value at the stage that has n stages remaining (the first stage of the n-stage sub-problem).
Only the R thresholds nearest the top are needed, so we store table[n, r] = a_{n-r,n}:

    table[n+1, r] = E[clip(X_n, table[n, r], table[n, r-1])],   table[n, 0] = +inf,  table[n, r>=n] = -inf,

one vectorised E[clip] over r = 1..R per n: O(N R) work in N numpy steps. a_{i,n+1} is also the
expected value the i-th smallest p receives in the n-stage problem, so the optimal expected reward
with n stages and r passengers is sum_{r'=1..r} table[n+1, r'] (Hardy: the r largest p's).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

try:  # the compiled np.interp without its Python-level argument checks (hot loop)
    from numpy._core.multiarray import interp as _interp
except ImportError:  # pragma: no cover - older numpy
    _interp = np.interp

from marsupial_deploy_ros.planning.errors import PlanningError, brief
from marsupial_deploy_ros.planning.priors import DiscretePrior, Prior


@dataclass(frozen=True, eq=False)
class Thresholds:
    """SSAP thresholds and optimal values of one carrier.

    table[n, r]: the value to beat with n valid stages remaining (the current one included) and r
    passengers left: a_{n-r,n}; -inf where r >= n (forced), +inf where r == 0. Shape (N+1, R+1).
    values[n, r]: expected reward of the optimal policy from n stages remaining and r passengers, before
    the current value is seen; for r > n it equals values[n, n] (every remaining stage deploys).
    """

    table: np.ndarray
    values: np.ndarray

    @property
    def stages(self) -> int:
        """N, the largest n in the table."""
        return self.table.shape[0] - 1

    @property
    def passengers(self) -> int:
        """R, the largest r in the table."""
        return self.table.shape[1] - 1

    @property
    def expected_value(self) -> float:
        """Optimal expected reward of the whole problem: values[N, R]."""
        return float(self.values[-1, -1])

    def threshold(self, n: ArrayLike, r: ArrayLike) -> np.ndarray:
        """table[n, r], vectorised (n, r clipped into the table)."""
        n = np.clip(np.asarray(n, dtype=np.int64), 0, self.stages)
        r = np.clip(np.asarray(r, dtype=np.int64), 0, self.passengers)
        return self.table[n, r]

    def deploy(self, x: ArrayLike, n: ArrayLike, r: ArrayLike) -> bool | np.ndarray:
        """Deploy iff r > 0 and (r >= n or x > table[n, r]); NaN x never deploys unless forced."""
        from marsupial_deploy_ros.planning.stage_view import deploy_masks, ssap_deploy  # the one SSAP test

        x = np.asarray(x, dtype=np.float64)
        n_a = np.asarray(n, dtype=np.int64)
        r_a = np.asarray(r, dtype=np.int64)
        allowed, forced = deploy_masks(np.True_, r_a, n_a)
        out = np.asarray(ssap_deploy(x, self.threshold(n_a, r_a), allowed, forced))
        if out.ndim == 0:
            return bool(out)
        return out

    def as_dict(self) -> dict:
        """{"expected_value", "thresholds": {"<n>": [table[n, 1..R]]}} with None for +-inf (CLI JSON)."""
        return {
            "expected_value": self.expected_value,
            "thresholds": {
                str(n): [None if not np.isfinite(v) else float(v) for v in self.table[n, 1:]]
                for n in range(1, self.stages + 1)
            },
        }


# (N + 2) * (R + 1) float64 cells at most (400 MB).
MAX_TABLE_CELLS = 50_000_000


def _support_range(priors: Sequence[DiscretePrior]) -> tuple[float, float]:
    """Common range of all supports (finite thresholds of discrete stages stay inside it)."""
    lo = min(float(p.support()[0][0]) for p in priors)
    hi = max(float(p.support()[0][-1]) for p in priors)
    return lo, hi


class _FastClip:
    """E[clip(X, lo, hi)] of a discrete prior for lo, hi inside [lo_all, hi_all] or +-inf: two interps."""

    def __init__(self, prior: DiscretePrior, lo_all: float, hi_all: float) -> None:
        v, _ = prior.support()
        s = prior.stoploss(v)
        mean = prior.mean()
        xs, hs, ss = v, v + s, s
        if lo_all < v[0]:  # below the support: H = mean (constant), S = mean - t (linear)
            xs = np.concatenate([[lo_all], xs])
            hs = np.concatenate([[mean], hs])
            ss = np.concatenate([[mean - lo_all], ss])
        if hi_all > v[-1]:  # above: H = t, S = 0
            xs = np.concatenate([xs, [hi_all]])
            hs = np.concatenate([hs, [hi_all]])
            ss = np.concatenate([ss, [0.0]])
        self.xs, self.hs, self.ss = xs, hs, ss

    def __call__(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        # interp clamps: H(-inf) -> H(lo_all) = mean, S(+inf) -> S(hi_all) = 0, exactly what we want.
        return _interp(lo, self.xs, self.hs) - _interp(hi, self.xs, self.ss)


def _tail(
    table: np.ndarray, by_remaining: list, fast: dict, start: int, stop: int, scale: _Scale | None = None
) -> None:
    """Rows n = start..stop (no -inf left): table[n+1, 1:] = E[clip(X_n, table[n, 1:], table[n, :-1])].

    The hot loop: one interp per row for discrete priors (lo + S(lo) - S(hi)), pre-made row views.
    With ``scale`` (a random horizon) each new row is kept unscaled for the values and then scaled.
    """
    if scale is not None:
        for n in range(start, stop + 1):
            p = by_remaining[n]
            clip = fast.get(id(p))
            f = clip if clip is not None else p.expect_clip
            prev = table[n]
            table[n + 1, 1:] = f(prev[1:], prev[:-1])
            scale(n + 1)
        return
    rows = list(table)
    lo = list(table[:, 1:])
    add, sub = np.add, np.subtract
    d = np.empty(table.shape[1] - 1)
    first = by_remaining[start]
    if all(p is first for p in by_remaining[start : stop + 1]) and id(first) in fast:
        clip = fast[id(first)]
        xs, ss = clip.xs, clip.ss
        for n in range(start, stop + 1):
            s = _interp(rows[n], xs, ss)
            sub(s[1:], s[:-1], out=d)
            add(lo[n], d, out=lo[n + 1])
        return
    for n in range(start, stop + 1):
        p = by_remaining[n]
        clip = fast.get(id(p))
        if clip is not None:
            s = _interp(rows[n], clip.xs, clip.ss)
            sub(s[1:], s[:-1], out=d)
            add(lo[n], d, out=lo[n + 1])
        else:
            prev = rows[n]
            lo[n + 1][:] = p.expect_clip(prev[1:], prev[:-1])


class _Scale:
    """The survival factor of a random horizon: keeps row m unscaled (for the values), then scales it."""

    def __init__(self, table: np.ndarray, survival_by_remaining: np.ndarray) -> None:
        self.table = table
        self.s = survival_by_remaining
        self.unscaled = np.zeros_like(table)

    def __call__(self, m: int) -> None:
        row = self.table[m, 1:]
        self.unscaled[m, 1:] = row
        if m < self.s.size:
            finite = np.isfinite(row)
            row[finite] *= self.s[m]


def _survival(survival: float | Sequence[float] | np.ndarray | None, n_max: int) -> np.ndarray | None:
    """(n_max + 2,) survival by stages remaining, or None for a known horizon (every factor 1)."""
    if survival is None:
        return None
    arr = np.asarray(survival, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(n_max, float(arr))
    if arr.shape != (n_max,):
        raise PlanningError(f"survival: {arr.size} factors given for {n_max} stages") from None
    if np.any(~np.isfinite(arr) | (arr < 0) | (arr > 1)):
        raise PlanningError("survival: factors must be in [0, 1]") from None
    if np.all(arr == 1.0):
        return None
    # by remaining: the stage with m stages remaining is stage n_max - m of the sequence; row m of the
    # table is used there and is scaled by that stage's survival to the next one.
    out = np.ones(n_max + 2)
    out[1 : n_max + 1] = arr[::-1]
    return out


def compute_thresholds(
    prior: Prior | Sequence[Prior],
    stages: int,
    passengers: int,
    survival: float | Sequence[float] | np.ndarray | None = None,
) -> Thresholds:
    """SSAP thresholds by recurrence (3.4) for ``stages`` valid stages and ``passengers`` passengers.

    ``prior`` is one prior for every stage, or a sequence of ``stages`` priors in stage order
    (non-stationary SSAP: stage k of the sequence has stages - k stages remaining). ``survival``
    (a random horizon, planning.horizon) is the probability of reaching the next stage from each
    stage (one number, or one per stage in stage order); values[n, r] then is the expected reward
    from a stage that was reached. None or all ones is the known horizon, computed unchanged.
    """
    if isinstance(stages, bool) or not isinstance(stages, int | np.integer) or stages < 0:
        raise PlanningError(f"stages: must be an integer >= 0, got {brief(stages)}") from None
    if isinstance(passengers, bool) or not isinstance(passengers, int | np.integer) or passengers < 0:
        raise PlanningError(f"passengers: must be an integer >= 0, got {brief(passengers)}") from None
    n_max, r_max = int(stages), int(passengers)
    if (n_max + 2) * (r_max + 1) > MAX_TABLE_CELLS:
        raise PlanningError(
            f"stages: a {brief(n_max)} x {brief(r_max)} threshold table is too large "
            f"(limit {MAX_TABLE_CELLS} cells)"
        ) from None
    if isinstance(prior, Sequence | np.ndarray) and not isinstance(prior, str):
        seq = list(prior)
        if len(seq) != n_max:
            raise PlanningError(f"prior: {len(seq)} per-stage priors given for {n_max} stages") from None
    else:
        seq = [prior] * n_max  # type: ignore[list-item]
    # by_remaining[n] = the prior of the stage with n stages remaining (n = 1..N).
    by_remaining = [None, *reversed(seq)]

    uniq = {id(p): p for p in seq}
    fast: dict[int, object] = {}
    dps = [p for p in uniq.values() if isinstance(p, DiscretePrior)]
    # The interp fast path needs every threshold inside the knots' range, which holds when every stage
    # is discrete; with a continuous stage in the sequence all stages use their exact expect_clip.
    surv = _survival(survival, n_max)
    if dps and len(dps) == len(uniq):
        lo_all, hi_all = _support_range(dps)
        if surv is not None:  # scaled thresholds lie in [0, hi_all] for supports >= 0
            lo_all = min(lo_all, 0.0)
        for p in dps:
            fast[id(p)] = _FastClip(p, lo_all, hi_all)

    # Rows 0..N+1: row N+1 is only needed for values[N, .].
    table = np.full((n_max + 2, r_max + 1), -np.inf)
    table[:, 0] = np.inf
    scale = _Scale(table, surv) if surv is not None else None
    head = min(n_max, r_max)  # rows n <= R still hold -inf (forced) entries
    for n in range(1, head + 1):
        p = by_remaining[n]
        clip = fast.get(id(p))
        f = clip if clip is not None else p.expect_clip  # type: ignore[union-attr]
        prev, nxt = table[n], table[n + 1]
        nxt[1 : n + 1] = f(prev[1 : n + 1], prev[:n])  # r >= n + 1 stay -inf (forced)
        if scale is not None:
            scale(n + 1)
    if n_max > head:
        _tail(table, by_remaining, fast, head + 1, n_max, scale)
    # values[n, r] = sum_{r'=1..min(r, n)} table[n+1, r'] (-inf entries, r' > n, count 0); with a
    # random horizon the unscaled rows (the reward from the n-stage sub-problem, once reached).
    src = table if scale is None else scale.unscaled
    values = np.zeros((n_max + 1, r_max + 1))
    top = src[1 : head + 2, 1:]
    values[: head + 1, 1:] = np.cumsum(np.where(np.isfinite(top), top, 0.0), axis=1)
    if n_max > head:
        np.cumsum(src[head + 2 :, 1:], axis=1, out=values[head + 1 :, 1:])
    out = table[: n_max + 1]
    out.flags.writeable = False
    values.flags.writeable = False
    return Thresholds(table=out, values=values)


def stoploss_knots(prior: DiscretePrior) -> tuple[np.ndarray, np.ndarray]:
    """(xs, ss): the stoploss S(t) = E[(X - t)^+] of a discrete prior at sorted knots xs (its support,
    with a knot at 0 prepended when the support lies above it), S linear between the knots."""
    v, _ = prior.support()
    s = prior.stoploss(v)
    if v[0] > 0:  # below the support S(t) = mean - t: the knot at 0 holds the mean
        return np.concatenate([[0.0], v]), np.concatenate([[float(s[0]) + float(v[0])], s])
    return v, s


def batch_thresholds(
    knots: Sequence[tuple[np.ndarray, np.ndarray]],
    stages: int,
    passengers: int,
    survival: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Recurrence (3.4) for C discrete priors at once, each the prior of every stage of its carrier.

    ``knots[c]`` = (xs, ss): prior c's stoploss at sorted knots (``stoploss_knots``) whose first knot
    is <= 0 and <= its support, so every threshold lies within the knots. ``survival`` (C,): a
    per-carrier survival factor of a random horizon (None = known horizons). Returns (table, values),
    each (C, stages + 1, passengers + 1), equal up to rounding to ``compute_thresholds(prior_c, stages,
    passengers, survival_c)``: one interpolation per row serves every carrier (the knots of carrier c
    are shifted to a range of their own, the queries clipped into it), so a decision that needs the
    tables of several changing posteriors costs one small recurrence, not one per carrier.
    """
    C, n_max, r_max = len(knots), int(stages), int(passengers)
    lo = np.empty(C)
    hi = np.empty(C)
    shift = np.empty(C)
    base = 0.0
    for c, (xs, _) in enumerate(knots):
        lo[c], hi[c] = xs[0], xs[-1]
        shift[c] = base - xs[0]
        base += float(xs[-1] - xs[0]) + 1.0
    xs_all = np.concatenate([xs + shift[c] for c, (xs, _) in enumerate(knots)])
    ss_all = np.concatenate([ss for _, ss in knots])
    # rows 0..N+1 (row N+1 only for the values), layout (row, r, carrier): every slice contiguous
    table = np.full((n_max + 2, r_max + 1, C), -np.inf)
    table[:, 0] = np.inf
    unscaled = table if survival is None else table.copy()
    factor = None if survival is None else np.asarray(survival, dtype=np.float64).reshape(C)
    u = np.empty((r_max + 1, C))
    w = np.empty((r_max + 1, C))
    for n in range(1, n_max + 1):
        nxt = unscaled[n + 1]
        if n > r_max:  # no forced entry left: every threshold lies within its carrier's knots
            row = table[n, 1:]
            s = _interp(np.add(row, shift, out=w[1:]), xs_all, ss_all)
            np.add(row, s, out=nxt[1:])  # H(lo) = lo + S(lo); S(hi) = S(+inf) = 0 for r = 1
            np.subtract(nxt[2:], s[:-1], out=nxt[2:])  # E[clip(X, lo, hi)] = H(lo) - S(hi)
        else:
            np.minimum(
                np.maximum(table[n], lo, out=u), hi, out=u
            )  # -inf -> first knot (H = mean), +inf -> S = 0
            np.add(u, shift, out=w)
            s = _interp(w, xs_all, ss_all)
            np.add(u, s, out=w)  # H(lo) = lo + S(lo)
            np.subtract(w[1:], s[:-1], out=nxt[1:])  # E[clip(X, lo, hi)] = H(lo) - S(hi)
            if n < r_max:
                nxt[n + 1 :] = -np.inf  # r >= n + 1: forced
        if factor is not None:
            row = table[n + 1]
            row[1:] = nxt[1:]
            if n + 1 <= n_max:
                np.multiply(row, factor, out=row, where=np.isfinite(row))
    top = unscaled[1:, 1:]
    values = np.zeros((n_max + 1, r_max + 1, C))
    np.cumsum(np.where(np.isfinite(top), top, 0.0), axis=1, out=values[:, 1:])
    return table[: n_max + 1].transpose(2, 0, 1), values.transpose(2, 0, 1)


def policy_deploy(thresholds: Thresholds, x: ArrayLike, n: ArrayLike, r: ArrayLike) -> bool | np.ndarray:
    """The SSAP policy (same as ``thresholds.deploy``)."""
    return thresholds.deploy(x, n, r)
