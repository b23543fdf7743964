"""Closed-loop rollout planners over the conflict-adjusted SSAP base policy (issue 6).

``rollout_ssap`` (one-step policy rollout): at stage j, every candidate joint action is scored by
the mean final mission reward of applying it and then following the *base policy* from j + 1 on,
over S sampled futures that are the SAME for every action (common random numbers). The final
reward counts every deployment, past, current and future, with its conflict penalty x / (1 + k):
a deployment made now can still lose value to a later conflicting one.

Base policy (thesis Sec. 4.2.3): SSAP per carrier, where a value at a point conflicting with k
deployments already made (at earlier stages, and with ``within_stage="sequential"`` also by
lower-index carriers at the same stage) is divided by 1 + k before the threshold test.

Unlike MCTS-SSAP's open-loop tree, the future decisions of a rollout react to the sampled
observations, so "wait" is valued as a closed-loop policy would value it; a rollout policy is never
worse in expectation than its base policy (policy improvement), up to sampling noise.

``lookahead_ssap``: rollout_ssap whose candidate scores are refined by a second decision level:
after the first action, the stage j + 1 decision is itself taken by a rollout over the base policy
(the best next action per sampled next observation, with shared futures). See ``LookaheadPlanner``.

Action search: carriers that cannot deploy (invalid stage, no passenger) or must deploy (r >= n)
are fixed; carriers whose current and future points have no conflicts follow plain SSAP (exactly
optimal for them: nothing couples them to the others). The remaining "free" carriers are
enumerated when 2^free <= ``max_actions``, otherwise searched coordinate-wise: start from the base
policy's action and apply the best single-carrier flip while it improves the estimate, so 20
carriers cost O(free^2) candidates, never 2^20.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.problem import Problem, StageState

DEFAULT_SAMPLES = 256
DEFAULT_MAX_ACTIONS = 64
BATCH_CELLS = 4_000_000  # (actions x samples x points) per simulated batch


# --------------------------------------------------------------------------------------------------
# Context: everything the vectorised simulation needs, built per (problem, schedule, stage)


class _Sampler:
    """Samples one prior; discrete priors by inverse CDF over their support (fast for big batches)."""

    def __init__(self, prior) -> None:
        self.prior = prior
        self.values = self.cdf = None
        if getattr(prior, "discrete", False):
            values, probs = prior.support()
            if 0 < len(values) <= 100_000:
                self.values = np.asarray(values, dtype=np.float64)
                cdf = np.cumsum(np.asarray(probs, dtype=np.float64))
                self.cdf = cdf / cdf[-1]

    def __call__(self, rng: np.random.Generator, size) -> np.ndarray:
        if self.cdf is None:
            return np.asarray(self.prior.sample(rng, size), dtype=np.float64)
        i = np.searchsorted(self.cdf, rng.random(size), side="right")
        return self.values[np.minimum(i, self.values.size - 1)]


@dataclass
class _Static:
    """Per-problem data independent of the stage (adjacency views, samplers, SSAP tables)."""

    problem: Problem
    C: int
    N: int
    adj: np.ndarray  # (P, P) bool
    conflicted: np.ndarray  # point indices with at least one neighbour
    adj_c: np.ndarray  # (|conflicted|, |conflicted|) float32
    stage_q: list  # per stage s: (neighbour point indices q, (|q|, C) float32 counts matrix)
    samplers: dict  # id(prior) -> _Sampler
    tables: dict = field(default_factory=dict)  # valid bytes + stage -> (C, n+1, r+1) table


def _static(problem: Problem) -> _Static:
    C, N = len(problem.carriers), problem.stages
    adj = np.asarray(problem.conflicts.adjacency, dtype=bool)
    conflicted = np.flatnonzero(adj.any(axis=1))
    adj_c = adj[np.ix_(conflicted, conflicted)].astype(np.float32)
    stage_q = []
    for s in range(N):
        pts = np.arange(C) * N + s
        sub = adj[pts]  # (C, P)
        q = np.flatnonzero(sub.any(axis=0))
        stage_q.append((q, sub[:, q].T.astype(np.float32)))
    samplers: dict = {}
    for c in range(C):
        for p in problem.priors[c]:
            if id(p) not in samplers:
                samplers[id(p)] = _Sampler(p)
    return _Static(problem, C, N, adj, conflicted, adj_c, stage_q, samplers)


def _tables(st: _Static, valid: np.ndarray, stage: int) -> np.ndarray:
    """(C, N + 1, R + 1) SSAP thresholds table[c, n, r] for the schedule ``valid`` seen from ``stage``."""
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    problem = st.problem
    key = (valid.tobytes(), stage if not problem.is_stationary else 0)
    hit = st.tables.get(key)
    if hit is not None:
        return hit
    rmax = int(np.max(problem.passengers)) if st.C else 0
    table = np.full((st.C, st.N + 1, rmax + 1), np.inf)
    for c in range(st.C):
        stages = [j for j in range(stage, st.N) if valid[c, j]]
        seq = [problem.priors[c][j] for j in stages]
        passengers = int(problem.passengers[c])
        if not seq or passengers == 0:
            continue
        if all(p is seq[0] for p in seq):
            th = compute_thresholds(seq[0], len(seq), passengers).table
        else:
            th = compute_thresholds(seq, len(seq), passengers).table
        rows, cols = min(th.shape[0], st.N + 1), min(th.shape[1], rmax + 1)
        table[c, :rows, :cols] = th[:rows, :cols]
    if len(st.tables) > 64:
        st.tables.clear()
    st.tables[key] = table
    return table


@dataclass
class _Context:
    """One decision: the stage, the schedule, the history, and the SSAP tables."""

    st: _Static
    stage: int
    valid: np.ndarray  # (C, N)
    nrem: np.ndarray  # (C, N + 1) valid stages >= s
    table: np.ndarray  # (C, N + 1, R + 1)
    observed: np.ndarray  # (C, N) NaN -> 0
    deployed: np.ndarray  # (C, N) bool, stages < stage
    remaining: np.ndarray  # (C,)
    within_stage: str = "simultaneous"

    @property
    def C(self) -> int:
        return self.st.C

    @property
    def N(self) -> int:
        return self.st.N


def make_context(st: _Static, state: StageState, within_stage: str = "simultaneous") -> _Context:
    valid = np.asarray(state.valid, dtype=bool)
    j = int(state.stage)
    nrem = np.zeros((st.C, st.N + 1), dtype=np.int64)
    nrem[:, : st.N] = np.cumsum(valid[:, ::-1], axis=1)[:, ::-1]
    return _Context(
        st,
        j,
        valid,
        nrem,
        _tables(st, valid, j),
        np.nan_to_num(np.asarray(state.observed, dtype=np.float64), nan=0.0),
        np.asarray(state.deployed, dtype=bool),
        np.asarray(state.remaining, dtype=np.int64),
        within_stage,
    )


def sample_futures(
    ctx: _Context, rng: np.random.Generator, samples: int, start: int | None = None
) -> np.ndarray:
    """(S, C*N) values: observed at stages < ``start`` (default stage + 1), sampled from the priors after."""
    st = ctx.st
    start = ctx.stage + 1 if start is None else start
    x = np.empty((samples, st.C * st.N))
    x[:] = ctx.observed.reshape(1, -1)
    groups: dict[int, list[int]] = {}
    for c in range(st.C):
        for s in range(start, st.N):
            if ctx.valid[c, s]:
                groups.setdefault(id(st.problem.priors[c][s]), []).append(c * st.N + s)
    for pid, idx in groups.items():
        x[:, idx] = st.samplers[pid](rng, (samples, len(idx)))
    return x


# --------------------------------------------------------------------------------------------------
# Vectorised base-policy simulation


def base_policy_step(ctx: _Context, s: int, x_s: np.ndarray, dep: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Conflict-adjusted SSAP actions at stage s: x_s (..., C), dep (..., P), r (..., C) -> (..., C) bool."""
    valid_s = ctx.valid[:, s]
    n_s = ctx.nrem[:, s]
    allowed = valid_s & (r > 0)
    q, m = ctx.st.stage_q[s]
    cidx = np.arange(ctx.C)
    th = ctx.table[cidx, n_s, np.minimum(r, ctx.table.shape[2] - 1)]
    if q.size == 0:
        return allowed & ((r >= n_s) | (x_s > th))
    k = dep[..., q].astype(np.float32) @ m
    if ctx.within_stage != "sequential":
        return allowed & ((r >= n_s) | (x_s / (1.0 + k) > th))
    act = np.zeros(allowed.shape, dtype=bool)
    rows = cidx * ctx.N + s
    # same-stage conflicts between carriers at stage s (pairs c' < c)
    same = ctx.st.adj[np.ix_(rows, rows)]
    for c in range(ctx.C):
        kc = k[..., c]
        earlier = np.flatnonzero(same[c, :c])
        if earlier.size:
            kc = kc + act[..., earlier].sum(axis=-1)
        act[..., c] = allowed[..., c] & ((r[..., c] >= n_s[c]) | (x_s[..., c] / (1.0 + kc) > th[..., c]))
    return act


def final_reward(st: _Static, x: np.ndarray, dep: np.ndarray) -> np.ndarray:
    """Mission reward of deployments dep (..., P) with values x (..., P) (broadcastable)."""
    gain = np.where(dep, x, 0.0).sum(axis=-1)
    if st.conflicted.size == 0:
        return gain
    dc = dep[..., st.conflicted]
    xc = np.broadcast_to(x, dep.shape)[..., st.conflicted]
    k = dc.astype(np.float32) @ st.adj_c
    penalty = np.where(dc, xc * (1.0 - 1.0 / (1.0 + k)), 0.0).sum(axis=-1)
    return gain - penalty


def simulate(
    ctx: _Context, actions: np.ndarray, x: np.ndarray, start: int | None = None, dep0=None, r0=None
) -> np.ndarray:
    """Final rewards (A, S): apply ``actions`` (A, C) at stage ``start - 1`` then the base policy.

    x (S, P) values (observed up to ``start - 1``, sampled after); dep0 (P,) or (A, S, P) and
    r0 (C,) or (A, S, C) override the history (default: the context's, then the action applied at
    ctx.stage). Memory is bounded by splitting the samples into chunks.
    """
    A = actions.shape[0]
    S, P = x.shape
    C, N = ctx.C, ctx.N
    j = ctx.stage if start is None else start - 1
    chunk = max(1, BATCH_CELLS // max(1, A * P))
    if S > chunk and dep0 is None:
        return np.concatenate(
            [simulate(ctx, actions, x[i : i + chunk], start) for i in range(0, S, chunk)], axis=1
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
    for s in range(j + 1, N):
        if not ctx.valid[:, s].any():
            continue
        rows_s = np.arange(C) * N + s
        act = base_policy_step(ctx, s, x[None, :, rows_s], dep, r)
        dep[:, :, rows_s] = act
        r -= act
    return final_reward(ctx.st, x[None], dep)


# --------------------------------------------------------------------------------------------------
# Candidate actions


def _fixed_and_free(ctx: _Context) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(base action (C,), fixed mask, free carrier indices) at the context's stage."""
    j, N = ctx.stage, ctx.N
    allowed = ctx.valid[:, j] & (ctx.remaining > 0)
    forced = allowed & (ctx.remaining >= ctx.nrem[:, j])
    x_now = ctx.observed[:, j]
    base = base_policy_step(ctx, j, x_now, ctx.deployed.reshape(-1), ctx.remaining)
    base = (base & allowed) | forced
    fixed = ~allowed | forced
    # carriers whose current and future points have no conflicts: SSAP is optimal for them
    adj = ctx.st.adj
    for c in np.flatnonzero(~fixed):
        pts = c * N + np.arange(j, N)
        if not adj[pts].any():
            fixed[c] = True
    return base, fixed, np.flatnonzero(~fixed)


def _enumerate(base: np.ndarray, free: np.ndarray) -> np.ndarray:
    count = 1 << free.size
    acts = np.repeat(base[None, :], count, axis=0)
    if free.size:
        acts[:, free] = ((np.arange(count)[:, None] >> np.arange(free.size)[None, :]) & 1).astype(bool)
    return acts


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
    within_stage: str = "simultaneous"
    name: str = "rollout_ssap"
    last_info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.within_stage not in ("simultaneous", "sequential"):
            raise PlanningError(
                f"within_stage: must be 'simultaneous' or 'sequential', got {self.within_stage!r}"
            ) from None
        if int(self.samples) < 1:
            raise PlanningError(f"iterations: must be >= 1 samples, got {self.samples}") from None
        if int(self.max_actions) < 2:
            raise PlanningError(f"max_actions: must be >= 2, got {self.max_actions}") from None
        self.rng = np.random.default_rng(self.seed)
        self._st: _Static | None = None

    def _context(self, problem: Problem, state: StageState) -> _Context:
        if self._st is None or self._st.problem is not problem:
            self._st = _static(problem)
        return make_context(self._st, state, self.within_stage)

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
        info = {"threshold": self._thresholds(ctx), "candidates": 1, "samples": 0}
        if free.size == 0:
            action = base
        elif (1 << free.size) <= self.max_actions:
            acts = _enumerate(base, free)
            means, used = self._score(ctx, acts, deadline)
            best = int(np.argmax(means))
            action = acts[best]
            info.update(candidates=len(acts), samples=used, expected_reward=float(means[best]))
        else:
            action, value, count, used = self._coordinate_search(ctx, base, free, deadline)
            info.update(candidates=count, samples=used, expected_reward=value)
        self.last_info = info
        return np.asarray(action, dtype=bool)

    def _coordinate_search(self, ctx, base, free, deadline):
        """Best single-carrier flips from the base action, on one shared set of futures."""
        samples = int(self.samples)
        x = sample_futures(ctx, self.rng, samples)
        current = base.copy()
        current_value = None
        count = 0
        for _ in range(free.size):
            acts = _flips(current, free)
            means = simulate(ctx, acts, x).mean(axis=1)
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

    def _thresholds(self, ctx: _Context) -> np.ndarray:
        j = ctx.stage
        r = np.minimum(ctx.remaining, ctx.table.shape[2] - 1)
        return ctx.table[np.arange(ctx.C), ctx.nrem[:, j], r]


@dataclass
class LookaheadPlanner(RolloutPlanner):
    """lookahead_ssap: two-step lookahead; the second decision is a rollout over the base policy.

    For each candidate first action a and each of S1 sampled stage-(j+1) observations, the stage
    j+1 joint action is chosen (among the enumerated candidates there) by the mean over S2 shared
    futures of the base policy's final reward; a's score is the mean over the S1 observations of the
    chosen second action's estimate, evaluated on an independent set of futures so that picking the
    best second action does not inflate the score. Budget: ``samples`` = S1 (S2 = ``inner``).
    """

    samples: int = 32
    inner: int = 64
    name: str = "lookahead_ssap"

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        start = time.perf_counter()
        ctx = self._context(problem, state)
        j = ctx.stage
        base, _fixed, free = _fixed_and_free(ctx)
        info = {"threshold": self._thresholds(ctx), "candidates": 1, "samples": 0}
        if free.size == 0 or (1 << free.size) > self.max_actions or j + 1 >= ctx.N:
            action = super().decide(problem, state) if free.size else base
            self.last_info = {**self.last_info, **{k: v for k, v in info.items() if k == "threshold"}}
            return action
        acts = _enumerate(base, free)
        means = self._two_step(ctx, acts)
        best = int(np.argmax(means))
        info.update(candidates=len(acts), samples=int(self.samples), expected_reward=float(means[best]))
        info["seconds"] = time.perf_counter() - start
        self.last_info = info
        return acts[best]

    def _two_step(self, ctx: _Context, acts: np.ndarray) -> np.ndarray:
        """Score (A,) of each first action with a rollout-chosen second action."""
        C, N, j = ctx.C, ctx.N, ctx.stage
        P = C * N
        s1, s2 = int(self.samples), int(self.inner)
        A = acts.shape[0]
        rows1 = np.arange(C) * N + j + 1
        # stage j+1 observations (S1, C), futures after j+1: selection set and evaluation set
        x1 = sample_futures(ctx, self.rng, s1)[:, rows1]
        sel = sample_futures(ctx, self.rng, s2, start=j + 2)
        ev = sample_futures(ctx, self.rng, s2, start=j + 2)
        scores = np.zeros(A)
        valid1 = ctx.valid[:, j + 1]
        nrem1 = ctx.nrem[:, j + 1]
        for a in range(A):
            dep = ctx.deployed.reshape(-1).copy()
            dep[np.arange(C) * N + j] = acts[a]
            r = ctx.remaining - acts[a].astype(np.int64)
            allowed = valid1 & (r > 0)
            forced = allowed & (r >= nrem1)
            free1 = np.flatnonzero(allowed & ~forced)
            cand = _enumerate(forced, free1) if (1 << free1.size) <= self.max_actions else None
            if cand is None:  # too many second actions: base policy at j+1 (one-step rollout)
                cand = None
            total = 0.0
            for i in range(s1):
                xs = sel.copy()
                xs[:, rows1] = x1[i]
                if cand is None:
                    b = base_policy_step(ctx, j + 1, x1[i], dep, r)[None]
                else:
                    b = cand
                v_sel = simulate(ctx, b, xs, start=j + 2, dep0=dep, r0=r).mean(axis=1)
                pick = b[int(np.argmax(v_sel))][None]
                xe = ev.copy()
                xe[:, rows1] = x1[i]
                total += float(simulate(ctx, pick, xe, start=j + 2, dep0=dep, r0=r).mean())
            scores[a] = total / s1
        del P
        return scores


def _options(name: str, options: dict, allowed: tuple[str, ...]) -> dict:
    bad = sorted(set(options) - set(allowed))
    if bad:
        raise PlanningError(f"{bad[0]}: unknown option for {name} (known: {', '.join(allowed)})") from None
    return options


def _register() -> None:
    from marsupial_deploy_ros.planning.planner import register_planner

    @register_planner("rollout_ssap")
    def _make_rollout(
        seed: int = 0, iterations: int | None = None, time_budget: float | None = None, **options
    ):
        opts = _options("rollout_ssap", options, ("max_actions", "within_stage"))
        return RolloutPlanner(
            samples=DEFAULT_SAMPLES if iterations is None else int(iterations),
            time_budget=time_budget,
            seed=seed,
            **opts,
        )

    @register_planner("lookahead_ssap")
    def _make_lookahead(
        seed: int = 0, iterations: int | None = None, time_budget: float | None = None, **options
    ):
        opts = _options("lookahead_ssap", options, ("max_actions", "within_stage", "inner"))
        return LookaheadPlanner(
            samples=32 if iterations is None else int(iterations), time_budget=time_budget, seed=seed, **opts
        )


_register()
