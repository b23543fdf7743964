"""Closed-loop rollout planners over the conflict-adjusted SSAP base policy.

``rollout_ssap`` (one-step policy rollout): at stage j, every candidate joint action is scored by
the mean final mission reward of applying it and then following the *base policy* from j + 1 on,
over S sampled futures that are the SAME for every action (common random numbers). The final
reward counts every deployment, past, current and future, with its conflict penalty x / (1 + k):
a deployment made now can still lose value to a later conflicting one.

Base policy (thesis Sec. 4.2.3): SSAP per carrier, where a value at a point conflicting with k
deployments already made at earlier stages is divided by 1 + k before the threshold test
(``BasePolicy.THESIS``, the default); ``BasePolicy.MARGINAL`` also subtracts what the deployment takes
from the conflicting deployments already made.

Unlike MCTS-SSAP's open-loop tree, the future decisions of a rollout react to the sampled
observations, so "wait" is valued as a closed-loop policy would value it; a rollout policy is never
worse in expectation than its base policy (policy improvement), up to sampling noise.

``lookahead_ssap``: rollout_ssap whose candidate scores are refined by a second decision level:
after the first action, the stage j + 1 decision is itself taken by a rollout over the base policy
(the best next action per sampled next observation, with shared futures). See ``LookaheadPlanner``.

``rollout_fleet``: rollout_ssap for dense conflicts and large fleets (``FleetRolloutPlanner``). Each
candidate is scored by the better of two base policies on the same futures (a parallel rollout): the
thesis's, and ``BasePolicy.KEPT``, whose thresholds shrink by the conflicts a carrier's later points
can expect (so "wait" is valued with a future that deploys more readily where conflicts thin the later
values) and whose values shrink by the share a point keeps from its later-stage neighbours' expected
deployments (so a point the teammates will contest later is taken less readily). Rollouts stop
``horizon`` stages ahead and value every carrier from there by its SSAP closed form; with many free
carriers, coordinate rounds apply the improving flips of carriers that do not conflict with each other
at once; ``time_budget`` sizes the samples from a timed probe.

Action search: carriers that cannot deploy (invalid stage, no passenger) or must deploy (r >= n)
are fixed; carriers whose current and future points have no conflicts follow plain SSAP (exactly
optimal for them: nothing couples them to the others). The remaining "free" carriers are
enumerated when 2^free <= ``max_actions``, otherwise searched coordinate-wise: start from the base
policy's action and apply the best single-carrier flip while it improves the estimate, so 20
carriers cost O(free^2) candidates, never 2^20.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np
import scipy.sparse as sp

from marsupial_deploy_ros.planning.conflicts import MAX_POINTS
from marsupial_deploy_ros.planning.errors import at_least
from marsupial_deploy_ros.planning.horizon import sample_alive
from marsupial_deploy_ros.planning.planner import register_planner
from marsupial_deploy_ros.planning.priors import PointPriors, Prior
from marsupial_deploy_ros.planning.problem import Problem, StageState
from marsupial_deploy_ros.planning.stage_view import (
    MAX_JOINT_ACTIONS,
    StageView,
    deploy_masks,
    enumerate_actions,
    ssap_deploy,
    stages_left,
)


class BasePolicy(enum.Enum):
    """The value the base policy tests against the SSAP threshold."""

    THESIS = "thesis"  # x / (1 + k), k = conflicting deployments made so far (thesis Sec. 4.2.3)
    MARGINAL = "marginal"  # that, minus what the deployment takes from the conflicting ones
    DISCOUNTED = "discounted"  # THESIS against thresholds scaled by the later points' mean 1 / (1 + e)
    KEPT = "kept"  # DISCOUNTED, the value also scaled by the share it keeps from later conflicting points


DEFAULT_SAMPLES = 256
DEFAULT_MAX_ACTIONS = 64
# max_actions and keep are at most MAX_JOINT_ACTIONS, the most joint actions a decision enumerates (a
# larger max_actions would have enumerate_actions refuse 21 free carriers mid-mission; no decision has
# more candidates to keep). rollout_fleet's coordinate rounds are at most as many as a problem can have
# carriers (MAX_POINTS decision points, one stage each): enough to flip every carrier once, one a round.
MAX_ROUNDS = MAX_POINTS
BATCH_CELLS = 4_000_000  # (actions x samples x points) per simulated batch


# --------------------------------------------------------------------------------------------------
# Context: everything the vectorised simulation needs, built per (problem, schedule, stage)


@dataclass
class _Static:
    """Per-problem data independent of the stage (adjacency views, samplers, SSAP tables)."""

    problem: Problem
    C: int
    N: int
    adj: np.ndarray  # (P, P) bool
    conflicted: np.ndarray  # point indices with at least one neighbour
    adj_c: sp.csr_matrix  # (|conflicted|, |conflicted|) adjacency of the conflicted points
    stage_q: list  # per stage s: (neighbour point indices q, (C, |q|) CSR: which q conflict with c's point)
    stage_q2: list  # per stage s: (neighbours q2 of the q's, (|q|, |q2|) CSR) for the q's own k
    discount: np.ndarray | None = None  # (C, N + 1) mean 1 / (1 + e) of the valid points after s
    kept: np.ndarray | None = None  # (C, N) 1 / (1 + e_later): e_later counts the later-stage neighbours


def _static(problem: Problem) -> _Static:
    C, N = len(problem.carriers), problem.stages
    adj = np.asarray(problem.conflicts.adjacency, dtype=bool)
    conflicted = np.flatnonzero(adj.any(axis=1))
    adj_c = _csr(adj[np.ix_(conflicted, conflicted)])
    stage_q, stage_q2 = [], []
    for s in range(N):
        pts = np.arange(C) * N + s
        sub = adj[pts]  # (C, P)
        q = np.flatnonzero(sub.any(axis=0))
        stage_q.append((q, _csr(sub[:, q])))
        q2 = np.flatnonzero(adj[q].any(axis=0)) if q.size else q
        stage_q2.append((q2, _csr(adj[np.ix_(q, q2)])))
    valid = np.asarray(problem.valid, dtype=bool)
    # conflict discount: e = the expected conflicting deployments at a point, each neighbour deployed at
    # its carrier's mean rate (passengers / valid stages); a point's value is worth about 1 / (1 + e)
    rate = np.asarray(problem.passengers, dtype=float) / np.maximum(valid.sum(axis=1), 1)
    point_rate = np.repeat(rate, N).astype(np.float32)
    e = _csr(adj) @ point_rate
    rows, cols = np.nonzero(adj)
    later = cols % N > rows % N
    e_later = np.bincount(rows[later], weights=point_rate[cols[later]], minlength=C * N)
    kept = 1.0 / (1.0 + e_later.reshape(C, N))
    f = np.where(valid, 1.0 / (1.0 + e.reshape(C, N)), 0.0)
    tail = np.cumsum(f[:, ::-1], axis=1)[:, ::-1]  # sum over t >= s
    count = stages_left(valid)[:, 1:N]  # valid stages >= s + 1
    discount = np.ones((C, N + 1))
    discount[:, : N - 1] = np.where(count > 0, tail[:, 1:] / np.maximum(count, 1), 1.0)
    return _Static(problem, C, N, adj, conflicted, adj_c, stage_q, stage_q2, discount, kept)


def _csr(mask: np.ndarray) -> sp.csr_matrix:
    """A 0/1 matrix in CSR form (float32), for ``_count``."""
    return sp.csr_matrix(np.asarray(mask, dtype=np.float32))


def _count(flags: np.ndarray, mt: sp.csr_matrix) -> np.ndarray:
    """(..., m) float32: ``flags`` (..., n) times the (n, m) matrix whose transpose is ``mt`` (m, n).

    A sparse product: the conflict structure is sparse, and a dense float product would go through
    BLAS, whose threads contend with each other and with other processes on a loaded machine."""
    flat = flags.reshape(-1, flags.shape[-1])
    if flat.dtype == bool:
        flat = flat.astype(np.float32)
    return np.asarray(mt @ flat.T).T.reshape(*flags.shape[:-1], mt.shape[0])


@dataclass
class _Context:
    """One decision: the stage view, the history, and the base policy."""

    st: _Static
    view: StageView
    stage: int
    valid: np.ndarray  # (C, N)
    nrem: np.ndarray  # (C, N + 1) valid stages >= s (the view's stages_left)
    observed: np.ndarray  # (C, N) NaN -> 0
    deployed: np.ndarray  # (C, N) bool, stages < stage
    remaining: np.ndarray  # (C,)
    base: BasePolicy = BasePolicy.THESIS
    windows: dict = field(default_factory=dict)  # stop -> (point indices, adjacency), see _window

    @property
    def table(self) -> np.ndarray:
        """(C, N + 1, R + 1) the view's thresholds (built on first use: a decision that only applies
        the base policy at its own stage reads ``view.threshold_now()`` instead)."""
        return self.view.thresholds

    @property
    def C(self) -> int:
        return self.st.C

    @property
    def N(self) -> int:
        return self.st.N


def make_context(st: _Static, state: StageState, base: BasePolicy = BasePolicy.THESIS) -> _Context:
    view = StageView.of(st.problem, state)
    return _Context(
        st,
        view,
        view.stage,
        view.valid,
        view.stages_left,
        np.nan_to_num(np.asarray(state.observed, dtype=np.float64), nan=0.0),
        np.asarray(state.deployed, dtype=bool),
        view.passengers,
        base,
    )


@dataclass
class _Contexts:
    """Builds a planner's decision contexts; the problem's static data is kept while it is the same."""

    base: BasePolicy = BasePolicy.THESIS
    _st: _Static | None = None

    def __call__(self, problem: Problem, state: StageState) -> _Context:
        if self._st is None or self._st.problem is not problem:
            self._st = _static(problem)
        return make_context(self._st, state, self.base)


def sample_futures(
    ctx: _Context, rng: np.random.Generator, samples: int, start: int | None = None, stop: int | None = None
) -> np.ndarray:
    """(S, C*N) values: observed at stages < ``start`` (default stage + 1), sampled from the priors after
    (a learning planner's posterior predictives, ``view.priors``). With a random horizon each sample
    also draws where each carrier's mission ends; the stages after it hold 0 (nothing more is gained).
    ``stop``: sample the stages before it only (the later ones hold 0; a rollout stopping there)."""
    st = ctx.st
    start = ctx.stage + 1 if start is None else start
    stop = st.N if stop is None else min(int(stop), st.N)
    x = np.empty((samples, st.C * st.N))
    x[:] = ctx.observed.reshape(1, -1)
    override = ctx.view.priors or (None,) * st.C
    idx: list[int] = []
    priors: list[Prior] = []
    for c in range(st.C):
        for s in range(start, stop):
            if ctx.valid[c, s]:
                idx.append(c * st.N + s)
                priors.append(override[c] if override[c] is not None else st.problem.priors[c][s])
    x[:, idx] = PointPriors(priors).draw(rng, samples)
    alive = sample_alive(st.problem.horizons, start - 1, st.N, rng, samples)
    if alive is not None:
        x[~alive.reshape(st.C * st.N, samples).T] = 0.0
    return x


# --------------------------------------------------------------------------------------------------
# Vectorised base-policy simulation


def base_policy_step(ctx: _Context, s: int, x: np.ndarray, dep: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Base-policy actions at stage s: x (..., P) values, dep (..., P), r (..., C) -> (..., C) bool.

    THESIS: deploy iff r >= n or x / (1 + k) > a_{n-r,n} (k = conflicting deployments so far).
    MARGINAL: the value tested is the deployment's marginal gain, x / (1 + k) minus what it takes
    from each conflicting deployment q already made, x_q / (1 + k_q) - x_q / (2 + k_q).
    DISCOUNTED: THESIS with the threshold scaled by the carrier's conflict discount (``_Static``): the
    value of waiting shrinks by the mean 1 / (1 + e) of its later points.
    KEPT: DISCOUNTED with the value tested also scaled by 1 / (1 + e_later), the share the point keeps
    when its later-stage neighbours are deployed at their carriers' mean rates (``_Static.kept``): a
    deployment at a point that later deployments will share is worth less than its value now.
    """
    n_s = ctx.nrem[:, s]
    allowed, forced = deploy_masks(ctx.valid[:, s], r, n_s)
    cidx = np.arange(ctx.C)
    x_s = x[..., cidx * ctx.N + s]
    if s == ctx.stage and r is ctx.remaining:  # the decision's own stage: the view's thresholds now
        th = ctx.view.threshold_now()
    else:
        th = ctx.table[cidx, n_s, np.minimum(r, ctx.table.shape[2] - 1)]
    q, m = ctx.st.stage_q[s]
    if ctx.base in (BasePolicy.DISCOUNTED, BasePolicy.KEPT):
        th = th * ctx.st.discount[:, s]
    if ctx.base is BasePolicy.KEPT:
        x_s = x_s * ctx.st.kept[:, s]
    if q.size == 0:
        return ssap_deploy(x_s, th, allowed, forced)
    dq = dep[..., q]
    k = _count(dq, m)
    gain = x_s / (1.0 + k)
    if ctx.base is BasePolicy.MARGINAL:
        q2, m2 = ctx.st.stage_q2[s]
        kq = _count(dep[..., q2], m2)  # (..., |q|) conflicting deployments of each q
        xq = np.broadcast_to(x, dep.shape)[..., q]
        loss = np.where(dq, xq / ((1.0 + kq) * (2.0 + kq)), 0.0)
        gain = gain - _count(loss, m)
    return ssap_deploy(gain, th, allowed, forced)


def final_reward(st: _Static, x: np.ndarray, dep: np.ndarray) -> np.ndarray:
    """Mission reward of deployments dep (..., P) with values x (..., P) (broadcastable)."""
    gain = np.where(dep, x, 0.0).sum(axis=-1)
    if st.conflicted.size == 0:
        return gain
    dc = dep[..., st.conflicted]
    xc = np.broadcast_to(x, dep.shape)[..., st.conflicted]
    k = _count(dc, st.adj_c)  # the adjacency is symmetric
    penalty = np.where(dc, xc * (1.0 - 1.0 / (1.0 + k)), 0.0).sum(axis=-1)
    return gain - penalty


def simulate(
    ctx: _Context,
    actions: np.ndarray,
    x: np.ndarray,
    start: int | None = None,
    dep0=None,
    r0=None,
    end: int | None = None,
) -> np.ndarray:
    """Final rewards (A, S): apply ``actions`` (A, C) at stage ``start - 1`` then the base policy.

    x (S, P) values (observed up to ``start - 1``, sampled after); dep0 (P,) or (A, S, P) and
    r0 (C,) or (A, S, C) override the history (default: the context's, then the action applied at
    ctx.stage). ``end`` < N stops the base policy before stage ``end``: the reward is then that of the
    deployments made so far plus each carrier's SSAP value from ``end`` on with the passengers it has
    left (``horizon_reward``). Memory is bounded by splitting the samples into chunks.
    """
    A = actions.shape[0]
    S, P = x.shape
    C, N = ctx.C, ctx.N
    j = ctx.stage if start is None else start - 1
    chunk = max(1, BATCH_CELLS // max(1, A * P))
    if S > chunk and dep0 is None:
        return np.concatenate(
            [simulate(ctx, actions, x[i : i + chunk], start, end=end) for i in range(0, S, chunk)], axis=1
        )
    rows = np.arange(C) * N + j
    if dep0 is None:
        dep = np.zeros((A, S, P), dtype=bool)
        dep[:] = ctx.deployed.reshape(1, 1, P)
        dep[:, :, rows] = actions[:, None, :]
        r = np.broadcast_to(ctx.remaining - actions.astype(np.int64), (S, A, C)).transpose(1, 0, 2).copy()
    else:
        dep = np.array(np.broadcast_to(dep0, (A, S, P)))
        dep[:, :, rows] = actions[:, None, :] if actions.ndim == 2 else actions
        r = np.array(np.broadcast_to(r0, (A, S, C))) - (
            actions[:, None, :] if actions.ndim == 2 else actions
        ).astype(np.int64)
    stop = N if end is None else max(j + 1, min(int(end), N))
    for s in range(j + 1, stop):
        if not ctx.valid[:, s].any():
            continue
        rows_s = np.arange(C) * N + s
        act = base_policy_step(ctx, s, x[None], dep, r)
        dep[:, :, rows_s] = act
        r -= act
    if stop >= N:
        return final_reward(ctx.st, x[None], dep)
    return horizon_reward(ctx, x[None], dep, r, stop)


def horizon_reward(ctx: _Context, x: np.ndarray, dep: np.ndarray, r: np.ndarray, stop: int) -> np.ndarray:
    """Reward (...) of deployments ``dep`` (..., P) made before stage ``stop``, plus each carrier's SSAP
    value over its valid stages >= ``stop`` with ``r`` (..., C) passengers left (conflicts after
    ``stop`` ignored). Only the points deployed in the past or at stages ``ctx.stage`` .. ``stop - 1``
    can be deployed, so the conflict penalty is taken over those (``_window``)."""
    idx, adj = _window(ctx, stop)
    d = dep[..., idx]
    xw = np.broadcast_to(x, dep.shape)[..., idx]
    gain = np.where(d, xw, 0.0)
    k = _count(d, adj)  # the adjacency is symmetric
    reward = (gain / (1.0 + k)).sum(axis=-1)
    cidx = np.arange(ctx.C)
    rest = ctx.view.values[cidx, ctx.nrem[cidx, stop], np.minimum(r, ctx.view.values.shape[2] - 1)]
    return reward + rest.sum(axis=-1)


def _window(ctx: _Context, stop: int) -> tuple[np.ndarray, sp.csr_matrix]:
    """(point indices, their CSR adjacency): the past deployments and every point of stages
    ``ctx.stage`` .. ``stop - 1`` (cached on the context)."""
    hit = ctx.windows.get(stop)
    if hit is None:
        C, N, j = ctx.C, ctx.N, ctx.stage
        grid = np.zeros((C, N), dtype=bool)
        grid[:, j:stop] = True
        idx = np.flatnonzero(grid.reshape(-1) | ctx.deployed.reshape(-1))
        hit = (idx, _csr(ctx.st.adj[np.ix_(idx, idx)]))
        ctx.windows[stop] = hit
    return hit


# --------------------------------------------------------------------------------------------------
# Candidate actions


def _base_action(ctx: _Context) -> np.ndarray:
    """(C,) the base policy's action at the context's stage, made feasible."""
    j = ctx.stage
    act = base_policy_step(ctx, j, ctx.observed.reshape(-1), ctx.deployed.reshape(-1), ctx.remaining)
    return ctx.view.enforce(act)


def _fixed_and_free(ctx: _Context) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(base action (C,), fixed mask, free carrier indices) at the context's stage."""
    j, N = ctx.stage, ctx.N
    base = _base_action(ctx)
    fixed = ~ctx.view.allowed | ctx.view.forced
    # carriers whose current and future points have no conflicts: SSAP is optimal for them
    adj = ctx.st.adj
    for c in np.flatnonzero(~fixed):
        pts = c * N + np.arange(j, N)
        if not adj[pts].any():
            fixed[c] = True
    return base, fixed, np.flatnonzero(~fixed)


def _compared(acts: np.ndarray, means: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per carrier, the best scored candidate that deploys it and the best that does not (C,) each;
    NaN where no candidate makes that choice (a fixed carrier). Read-only: ``last_info`` reports it."""
    score = means[:, None]
    deploy = np.where(acts, score, -np.inf).max(axis=0)
    go_on = np.where(~acts, score, -np.inf).max(axis=0)
    return np.where(np.isfinite(deploy), deploy, np.nan), np.where(np.isfinite(go_on), go_on, np.nan)


def _flips(current: np.ndarray, free: np.ndarray) -> np.ndarray:
    acts = np.repeat(current[None, :], free.size + 1, axis=0)
    acts[np.arange(1, free.size + 1), free] ^= True
    return acts


# --------------------------------------------------------------------------------------------------
# Planners


@dataclass
class RolloutPlanner:
    """rollout_ssap: one-step closed-loop policy rollout over conflict-adjusted SSAP (module docstring)."""

    samples: int = DEFAULT_SAMPLES
    time_budget: float | None = None
    seed: int = 0
    max_actions: int = DEFAULT_MAX_ACTIONS
    base: BasePolicy = BasePolicy.THESIS
    name: str = "rollout_ssap"
    last_info: dict = field(default_factory=dict, init=False)
    rng: np.random.Generator = field(init=False, repr=False)
    _context: _Contexts = field(init=False, repr=False)

    def __post_init__(self) -> None:
        at_least("iterations", self.samples, 1, "samples")
        at_least("max_actions", self.max_actions, 2, at_most=MAX_JOINT_ACTIONS)
        self.rng = np.random.default_rng(self.seed)
        self._context = _Contexts(self.base)

    def _score(self, ctx: _Context, actions: np.ndarray, deadline: float | None) -> tuple[np.ndarray, int]:
        """Mean final reward per action with common random numbers; (means (A,), samples used)."""
        if deadline is None:
            x = sample_futures(ctx, self.rng, int(self.samples))
            return simulate(ctx, actions, x).mean(axis=1), int(self.samples)
        batch = max(8, min(int(self.samples), 64))
        total = np.zeros(actions.shape[0])
        used = 0
        while True:
            x = sample_futures(ctx, self.rng, batch)
            total += simulate(ctx, actions, x).sum(axis=1)
            used += batch
            if time.perf_counter() >= deadline:
                return total / used, used

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        start = time.perf_counter()
        ctx = self._context(problem, state)
        base, _fixed, free = _fixed_and_free(ctx)
        deadline = None if self.time_budget is None else start + float(self.time_budget)
        info = {"threshold": ctx.view.threshold_now(), "candidates": 1, "samples": 0}
        if free.size == 0:
            action = base
        elif (1 << free.size) <= self.max_actions:
            acts = enumerate_actions(base, free)
            means, used = self._score(ctx, acts, deadline)
            best = int(np.argmax(means))
            action = acts[best]
            info.update(candidates=len(acts), samples=used, expected_reward=float(means[best]))
            info.update(zip(("deploy_value", "continue_value"), _compared(acts, means), strict=True))
        else:
            action, value, count, used = self._coordinate_search(ctx, base, free, deadline, info)
            info.update(candidates=count, samples=used, expected_reward=value)
        self.last_info = info
        return np.asarray(action, dtype=bool)

    def _coordinate_search(self, ctx, base, free, deadline, info=None):
        """Best single-carrier flips from the base action, on one shared set of futures.

        With a time budget the sample count is set from a timed first batch so that about
        ``free`` rounds fit in the budget (at least 8 samples; never more than ``samples``).
        """
        samples = int(self.samples)
        if deadline is not None:
            probe = min(samples, 8)
            t0 = time.perf_counter()
            simulate(ctx, _flips(base, free), sample_futures(ctx, self.rng, probe))
            per_sample = (time.perf_counter() - t0) / probe
            left = max(0.0, deadline - time.perf_counter())
            samples = int(min(samples, max(8, left / max(per_sample * min(free.size, 4), 1e-9))))
        x = sample_futures(ctx, self.rng, samples)
        current = base.copy()
        current_value = None
        count = 0
        for _ in range(free.size):
            acts = _flips(current, free)
            means = simulate(ctx, acts, x).mean(axis=1)
            if info is not None:
                info.update(zip(("deploy_value", "continue_value"), _compared(acts, means), strict=True))
            count += len(acts)
            current_value = float(means[0])
            best = int(np.argmax(means))
            if best == 0 or means[best] <= means[0]:
                break
            current = acts[best]
            current_value = float(means[best])
            if deadline is not None and time.perf_counter() >= deadline:
                break
        return current, current_value, count, samples


@dataclass
class BasePolicyPlanner:
    """ssap_conflict: the base policy itself (conflict-adjusted SSAP, no search); the rollout's baseline."""

    base: BasePolicy = BasePolicy.THESIS
    name: str = "ssap_conflict"
    last_info: dict = field(default_factory=dict, init=False)
    _context: _Contexts = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._context = _Contexts(self.base)

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        ctx = self._context(problem, state)
        self.last_info = {"threshold": ctx.view.threshold_now()}
        return _base_action(ctx)


@dataclass
class LookaheadPlanner(RolloutPlanner):
    """lookahead_ssap: two-step lookahead whose second decision is itself a rollout over the base policy.

    For each candidate first action a and each of S1 sampled stage-(j+1) observations, the stage
    j+1 joint action b is chosen among all feasible ones by its mean final reward over S2 shared
    futures under the base policy (a one-step rollout at j+1); a's score is the mean, over the S1
    observations, of the chosen b evaluated on an *independent* set of S2 futures, so picking the
    best b does not inflate the score. All (a, b, observation, future) combinations are simulated
    in one numpy batch. Budget: ``samples`` = S1 per round (S2 = ``inner``, default 2 * S1); with
    ``time_budget`` rounds repeat until the time is used and their scores are averaged. Falls back
    to rollout_ssap when the first or second stage has more than ``max_actions`` candidates (large C). With
    ``keep`` > 0 only the ``keep`` first actions with the best one-step rollout score
    (``prune_samples`` shared futures) are looked ahead (0 = all). A round's work is capped:
    when A * B * S1 * S2 * (stages left after j+1) * C exceeds ``max_cells``, S1 and S2 shrink
    alike (so a round on 4 carriers x 10 stages costs about what one on 3 x 7 does).
    """

    samples: int = 32
    inner: int | None = None  # default 2 * samples
    keep: int = 4
    prune_samples: int = 128
    max_cells: int = 1 << 19  # cap on A * B * S1 * S2 * stages left * C per round (0 = none)
    name: str = "lookahead_ssap"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.inner is not None:
            at_least("inner", self.inner, 1, "samples")
        at_least("keep", self.keep, 0, at_most=MAX_JOINT_ACTIONS)
        at_least("prune_samples", self.prune_samples, 1)

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        start = time.perf_counter()
        ctx = self._context(problem, state)
        j = ctx.stage
        base, _fixed, free = _fixed_and_free(ctx)
        if free.size == 0:
            self.last_info = {"threshold": ctx.view.threshold_now(), "candidates": 1, "samples": 0}
            return base
        acts = enumerate_actions(base, free) if (1 << free.size) <= self.max_actions else None
        if acts is not None and self.keep and acts.shape[0] > self.keep:
            # prune the first actions by a one-step rollout score (CRN), keep the best ``keep``
            x = sample_futures(ctx, self.rng, int(self.prune_samples))
            means = simulate(ctx, acts, x).mean(axis=1)
            acts = acts[np.sort(np.argsort(-means, kind="stable")[: int(self.keep)])]
        second = None if acts is None or j + 1 >= ctx.N else self._second_actions(ctx, acts)
        if second is None:
            return super().decide(problem, state)
        deadline = None if self.time_budget is None else start + float(self.time_budget)
        total = np.zeros(acts.shape[0])
        rounds = 0
        while True:
            total += self._two_step(ctx, acts, second)
            rounds += 1
            if deadline is None or time.perf_counter() >= deadline:
                break
        means = total / rounds
        best = int(np.argmax(means))
        self.last_info = {
            "threshold": ctx.view.threshold_now(),
            "candidates": int(acts.shape[0]),
            "samples": int(self.samples) * rounds,
            "expected_reward": float(means[best]),
        }
        return acts[best]

    def _second_actions(self, ctx: _Context, acts: np.ndarray) -> np.ndarray | None:
        """(A, B, C) feasible stage-(j+1) actions after each first action (padded by repetition)."""
        j1 = ctx.stage + 1
        valid1, nrem1 = ctx.valid[:, j1], ctx.nrem[:, j1]
        sets = []
        for a in acts:
            r = ctx.remaining - a.astype(np.int64)
            allowed, forced = deploy_masks(valid1, r, nrem1)
            free1 = np.flatnonzero(allowed & ~forced)
            if (1 << free1.size) > self.max_actions:
                return None
            sets.append(enumerate_actions(forced, free1))
        width = max(len(x) for x in sets)
        out = np.zeros((len(sets), width, ctx.C), dtype=bool)
        for i, x in enumerate(sets):
            out[i, : len(x)] = x
            out[i, len(x) :] = x[0]
        return out

    def _two_step(self, ctx: _Context, acts: np.ndarray, second: np.ndarray) -> np.ndarray:
        """One round: score (A,) of each first action with a rollout-chosen second action."""
        C, N, j = ctx.C, ctx.N, ctx.stage
        P = C * N
        s1 = int(self.samples)
        s2 = 2 * s1 if self.inner is None else int(self.inner)
        A, B = second.shape[:2]
        cells = A * B * s1 * s2 * max(1, N - j - 2) * C
        if self.max_cells and cells > self.max_cells:
            # shrink both sample counts by the same factor to keep a round's work bounded
            f = (self.max_cells / cells) ** 0.5
            s1, s2 = max(4, int(s1 * f)), max(8, int(s2 * f))
        rows0 = np.arange(C) * N + j
        rows1 = rows0 + 1
        x1 = sample_futures(ctx, self.rng, s1)[:, rows1]  # (S1, C) stage j+1 observations

        def futures() -> np.ndarray:  # (S1 * S2, P): block i = observation i + shared later futures
            later = sample_futures(ctx, self.rng, s2, start=j + 2)
            x = np.repeat(later[None], s1, axis=0)
            x[:, :, rows1] = x1[:, None, :]
            return x.reshape(s1 * s2, P)

        dep0 = np.repeat(ctx.deployed.reshape(1, P), A, axis=0)
        dep0[:, rows0] = acts
        r0 = ctx.remaining[None, :] - acts.astype(np.int64)  # (A, C)
        dep_ab = np.repeat(dep0, B, axis=0)[:, None, :]  # (A*B, 1, P)
        r_ab = np.repeat(r0, B, axis=0)[:, None, :]
        sel = simulate(ctx, second.reshape(A * B, C), futures(), start=j + 2, dep0=dep_ab, r0=r_ab)
        pick = sel.reshape(A, B, s1, s2).mean(axis=3).argmax(axis=1)  # (A, S1)
        chosen = second[np.arange(A)[:, None], pick]  # (A, S1, C)
        chosen = np.repeat(chosen, s2, axis=1)  # (A, S1 * S2, C)
        ev = simulate(ctx, chosen, futures(), start=j + 2, dep0=dep0[:, None, :], r0=r0[:, None, :])
        return ev.mean(axis=1)


class Futures(enum.Enum):
    """The base policies that score a candidate: its score is the best of their mean final rewards."""

    THESIS = "thesis"  # BasePolicy.THESIS only (rollout_ssap's)
    DISCOUNTED = "discounted"  # BasePolicy.DISCOUNTED only
    KEPT = "kept"  # BasePolicy.KEPT only
    BEST = "best"  # the better of THESIS and KEPT per candidate (a parallel rollout)

    @property
    def bases(self) -> tuple[BasePolicy, ...]:
        if self is Futures.BEST:
            return (BasePolicy.THESIS, BasePolicy.KEPT)
        return (BasePolicy(self.value),)


@dataclass
class FleetRolloutPlanner:
    """rollout_fleet: one-step rollout sized for fleets (module docstring; docs/planners.md).

    - Candidates are scored by the best of several base policies on the same futures (``futures``;
      a parallel rollout is at least as good as each of its base policies, up to sampling noise).
    - Each rollout runs ``horizon`` stages ahead (0: to the end); after them every carrier is valued
      by its SSAP closed form with the passengers it has left (``simulate(end=...)``).
    - More than ``max_actions`` candidates: coordinate rounds from the base action, each scoring every
      single-carrier flip and applying at once the improving flips of carriers that do not conflict
      with each other inside the horizon (sparse conflicts: 20 carriers need a few rounds, not 20);
      at most ``rounds`` rounds.
    - ``time_budget``: the samples are sized from a timed probe so that the decision fits the budget
      (at least ``min_samples``, at most ``samples``).
    """

    samples: int = 512
    time_budget: float | None = None
    seed: int = 0
    max_actions: int = DEFAULT_MAX_ACTIONS
    futures: Futures = Futures.BEST
    horizon: int = 32
    rounds: int = 4
    min_samples: int = 16
    name: str = "rollout_fleet"
    last_info: dict = field(default_factory=dict, init=False)
    rng: np.random.Generator = field(init=False, repr=False)
    _contexts: dict = field(init=False, repr=False)
    # the name a user sets ``samples`` by (the registry's iterations budget), which its range error
    # names, with the unit "samples" when that is another name
    samples_option: ClassVar[str] = "iterations"

    def __post_init__(self) -> None:
        at_least(self.samples_option, self.samples, 1, "" if self.samples_option == "samples" else "samples")
        at_least("max_actions", self.max_actions, 2, at_most=MAX_JOINT_ACTIONS)
        at_least("horizon", self.horizon, 0, "stages (0 = to the end)")
        at_least("rounds", self.rounds, 1, at_most=MAX_ROUNDS)
        at_least("min_samples", self.min_samples, 1)
        self.rng = np.random.default_rng(self.seed)
        self._contexts = {b: _Contexts(b) for b in self.futures.bases}

    def _end(self, ctx: _Context) -> int | None:
        return None if self.horizon == 0 else ctx.stage + 1 + int(self.horizon)

    def _score(self, ctxs: list[_Context], acts: np.ndarray, x: np.ndarray, end: int | None) -> np.ndarray:
        """(A,) the best over the base policies of the mean final reward (common futures ``x``)."""
        return np.max([simulate(c, acts, x, end=end).mean(axis=1) for c in ctxs], axis=0)

    def _sized(self, ctxs, acts, end, deadline, passes: int) -> np.ndarray:
        """Futures for the decision: ``samples`` of them, or as many as ``passes`` scorings of about
        ``acts``' size fit before ``deadline`` (timed on a probe batch, which is kept)."""
        if deadline is None:
            return sample_futures(ctxs[0], self.rng, int(self.samples), stop=end)
        probe = min(int(self.samples), int(self.min_samples))
        t0 = time.perf_counter()
        x = sample_futures(ctxs[0], self.rng, probe, stop=end)
        self._score(ctxs, acts, x, end)
        per_sample = (time.perf_counter() - t0) / probe
        left = max(0.0, deadline - time.perf_counter())
        more = int(min(int(self.samples), left / max(per_sample * passes, 1e-9))) - probe
        if more > 0:
            x = np.concatenate([x, sample_futures(ctxs[0], self.rng, more, stop=end)])
        return x

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        start = time.perf_counter()
        deadline = None if self.time_budget is None else start + float(self.time_budget)
        ctxs = [make(problem, state) for make in self._contexts.values()]
        ctx = ctxs[0]
        for other in ctxs[1:]:
            other.windows = ctx.windows
        base, _fixed, free = _fixed_and_free(ctx)
        end = self._end(ctx)
        info = {"threshold": ctx.view.threshold_now(), "candidates": 1, "samples": 0, "rounds": 0}
        if free.size == 0:
            self.last_info = info
            return base
        if (1 << free.size) <= self.max_actions:
            acts = enumerate_actions(base, free)
            x = self._sized(ctxs, acts, end, deadline, 1)
            means = self._score(ctxs, acts, x, end)
            best = int(np.argmax(means))
            action, value, count, rounds = acts[best], float(means[best]), len(acts), 1
            info.update(zip(("deploy_value", "continue_value"), _compared(acts, means), strict=True))
        else:
            x = self._sized(ctxs, _flips(base, free), end, deadline, min(int(self.rounds), 3))
            action, value, count, rounds = self._rounds(ctxs, base, free, x, end, deadline)
        info.update(candidates=count, samples=int(x.shape[0]), rounds=rounds, expected_reward=value)
        self.last_info = info
        return np.asarray(action, dtype=bool)

    def _rounds(self, ctxs, base, free, x, end, deadline):
        """Coordinate rounds: score every single flip of ``current``; apply the improving flips of
        carriers that do not conflict with each other before ``end`` (best first); keep the result if
        it scores above ``current`` (else the best single flip)."""
        ctx = ctxs[0]
        stop = ctx.N if end is None else min(end, ctx.N)
        pts = free[:, None] * ctx.N + np.arange(ctx.stage, stop)[None, :]  # (F, stages) points
        touch = ctx.st.adj[pts.reshape(-1)].reshape(free.size, -1, ctx.C, ctx.N)[..., ctx.stage : stop]
        couple = touch.any(axis=(1, 3))[:, free]  # (F, F) carriers whose window points conflict
        current = base.copy()
        value, count, rounds = None, 0, 0
        while rounds < int(self.rounds):
            acts = _flips(current, free)
            means = self._score(ctxs, acts, x, end)
            count += len(acts)
            rounds += 1
            value = float(means[0])
            gain = means[1:] - means[0]
            order = [int(i) for i in np.argsort(-gain, kind="stable") if gain[i] > 0]
            if not order:
                break
            chosen: list[int] = []
            for i in order:
                if not any(couple[i, c] for c in chosen):
                    chosen.append(i)
            if len(chosen) > 1:
                joint = current.copy()
                joint[free[chosen]] ^= True
                both = self._score(ctxs, np.stack([acts[order[0] + 1], joint]), x, end)
                count += 2
                pick = 1 if both[1] > both[0] else 0
                current, value = (joint, acts[order[0] + 1])[1 - pick], float(both[pick])
            else:
                current, value = acts[order[0] + 1], float(means[order[0] + 1])
            if deadline is not None and time.perf_counter() >= deadline:
                break
        return current, value, count, rounds


register_planner("rollout_ssap", RolloutPlanner, iterations="samples")
register_planner("rollout_fleet", FleetRolloutPlanner, iterations="samples")
register_planner("ssap_conflict", BasePolicyPlanner)
register_planner("lookahead_ssap", LookaheadPlanner, iterations="samples")
