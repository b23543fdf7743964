"""MCTS-SSAP (thesis Alg. 2): open-loop search over feasible joint actions with an SSAP rollout.

Tree: the root is the current stage j; a node at depth d chooses the joint action of stage j + d.
Children are the feasible joint actions (``stage_view``: valid stage, passengers left, forced when
r >= n). When a node has more than ``max_children`` feasible joint actions (e.g. 20 carriers: up to
2^20), it gets a fixed sampled candidate set instead: the forced-only action, (at the root) the
per-carrier SSAP action, and distinct uniformly random feasible actions up to ``max_children``; nothing
enumerates the full joint action space. Children are expanded one at a time in a seeded random order.

Selection: UCT (4.2) ``mean + c * sqrt(ln t(n) / t(n'))`` with c = 0.05 * sqrt(2). Rewards are
normalised by the prior's 90th percentile q90 (thesis 4.3.2.1, "approximately in [0, 1]"):
``Normalize.DEPLOYMENT`` divides the mission reward by q90 * total passengers (the mean normalised
reward per deployment, the reading that lands in [0, 1]); ``Normalize.SUM`` by q90 only (range about
[0, C*D], i.e. an exploration constant C*D times smaller). The root child returned is the best by mean
(``Final.MEAN``, Alg. 2 line 11) or the most scored one (``Final.VISITS``).

Rollout: future values are sampled from the priors; the joint actions of the tree path are applied,
then the rollout policy, an object passed in: ``SSAPRollout`` (per carrier, deploy iff r >= n or
x / (1 + k) > a_{n-r,n}, k = the deployments already chosen on this trajectory, at earlier stages,
that conflict with the point) or ``RandomRollout`` (uniform random feasible). The trajectory is scored
with the conflict reward.

Batching: each round selects ``leaves_per_batch`` leaves with pending-visit bookkeeping (a pending
child counts as visited at its parent's mean, so the batch spreads over the tree) and runs
``rollouts_per_leaf`` rollouts from each, all in one numpy call (futures sampled at once, thresholds
gathered from the stage view's (C, n, r) table, conflict counts from a sparse adjacency). One rollout
= one iteration of the budget. ``rollouts_per_leaf=None`` scales the batch to the budget
(``rollouts_per_leaf_for``) so that every budget expands about 625 leaves or more.

Open-loop caveat (thesis 4.2.4): tree nodes impose fixed future actions whatever the sampled values,
so node values fall below the closed-loop SSAP rollout's as the tree deepens, and with no conflicts
more search can lose to plain SSAP. That is the algorithm; the closed-loop planners are in rollout.py.
"""

from __future__ import annotations

import enum
import math
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import scipy.sparse as sp

from marsupial_deploy_ros.planning.errors import at_least, positive
from marsupial_deploy_ros.planning.evaluation import check_seed
from marsupial_deploy_ros.planning.horizon import sample_alive
from marsupial_deploy_ros.planning.planner import register_planner
from marsupial_deploy_ros.planning.priors import PointPriors, Prior
from marsupial_deploy_ros.planning.problem import Problem, StageState
from marsupial_deploy_ros.planning.stage_view import StageView, deploy_masks, enumerate_actions, ssap_deploy

DEFAULT_C = 0.05 * math.sqrt(2.0)
MAX_EXPLORATION = 1_000_000  # the one limit of `exploration` (the deploy_planner node's parameter too)
# The most children a node holds. A node's statistics are allocated for all of them when it is made (one
# node per expanded leaf), so this bounds a decision's memory per leaf: about 0.4 MB at 22 carriers (2^20,
# the joint actions enumerate_actions lists at most, took 10 GB for 200 iterations); the default
# budget expands about 625 leaves (LEAVES_TARGET), far fewer than 4096 children per node.
MAX_CHILDREN = 1 << 12
# The most leaves one batch selects (128 times the default 32): a batch's leaves x rollouts_per_leaf
# rollouts are simulated in one numpy call, and with a time budget the batches are sized by the time
# left, so more leaves only cost memory (and select more of the tree before any of them is scored).
MAX_LEAVES_PER_BATCH = 1 << 12
DEFAULT_ITERATIONS = 10_000
# Budget-scaled batch shape: rollouts per leaf = clip(iterations // LEAVES_TARGET, 1, MAX_ROLLOUTS_PER_LEAF),
# i.e. at least ~LEAVES_TARGET expanded leaves per decision; 16 per leaf with a wall-clock budget.
LEAVES_TARGET = 625
MAX_ROLLOUTS_PER_LEAF = 16


class Normalize(enum.Enum):
    """What a rollout's mission reward is divided by (thesis 4.3.2.1)."""

    DEPLOYMENT = "deployment"  # q90 x total passengers: about [0, 1]
    SUM = "sum"  # q90 only: about [0, C*D]


class Final(enum.Enum):
    """Which root child the search returns."""

    MEAN = "mean"  # best mean (thesis Alg. 2 line 11)
    VISITS = "visits"  # most scored rollouts (the robust child)


# --------------------------------------------------------------------------------------------------
# Problem data and the context of one decision


@dataclass
class _ProblemData:
    """What a problem gives every decision: conflict views, the reward normaliser, future groups."""

    problem: Problem
    normalize: Normalize
    adj: sp.csr_matrix | None  # (C*N, C*N) float32 adjacency or None without conflicts
    stage_q: list  # per stage s: (Q_s indices, M_s (C, |Q_s|) float32) for conflict counts at s
    norm: float  # reward normaliser: prior 90th percentile (x total passengers for DEPLOYMENT)
    groups: dict = field(default_factory=dict)  # stage -> [(prior, flat future point indices)]

    @classmethod
    def of(cls, problem: Problem, normalize: Normalize) -> _ProblemData:
        C, N = problem.n_carriers, problem.stages
        adjacency = np.asarray(problem.conflicts.adjacency, dtype=bool)
        if adjacency.any():
            adj = sp.csr_matrix(adjacency.astype(np.float32))
            stage_q = []
            for s in range(N):
                pts = np.arange(C) * N + s
                sub = adjacency[pts]
                q = np.flatnonzero(sub.any(axis=0))
                stage_q.append((q, sp.csr_matrix(sub[:, q].astype(np.float32))) if q.size else (q, None))
        else:
            adj, stage_q = None, [(np.zeros(0, int), None)] * N
        distinct: dict[int, Prior] = {}
        for c in range(C):
            for p in problem.priors[c]:
                distinct.setdefault(id(p), p)
        q90 = [float(p.ppf(0.9)) for p in distinct.values()]
        norm = float(np.mean(q90)) if q90 else 1.0
        if not np.isfinite(norm) or norm <= 0:
            norm = 1.0
        if normalize is Normalize.DEPLOYMENT:
            norm *= max(1, int(np.sum(problem.passengers)))
        return cls(problem, normalize, adj, stage_q, norm)

    def future_groups(self, stage: int, priors: tuple = ()) -> list[tuple[Prior, np.ndarray]]:
        """[(prior, flat indices of the points after ``stage`` with that prior)] (latest stage cached);
        ``priors`` (per carrier, None = its own) are a learning planner's posterior predictives."""
        key = (stage, tuple(id(p) for p in priors))
        if key not in self.groups:
            problem = self.problem
            C, N = problem.n_carriers, problem.stages
            own = priors or (None,) * C
            later = range(stage + 1, N)
            pts = np.array([c * N + s for c in range(C) for s in later], dtype=np.int64)
            points = PointPriors(
                [problem.priors[c][s] if own[c] is None else own[c] for c in range(C) for s in later]
            )
            self.groups = {key: [(p, pts[ix]) for p, ix in points.groups]}
        return self.groups[key]


@dataclass
class _Context:
    """One decision: the stage view and the problem data a rollout reads."""

    C: int
    N: int
    stage: int
    valid: np.ndarray  # (C, N) bool schedule (column `stage` = actual validity)
    nrem: np.ndarray  # (C, N + 1) valid stages remaining from s (the view's stages_left)
    table: np.ndarray  # (C, N + 1, R + 1) SSAP thresholds (the view's)
    adj: sp.csr_matrix | None
    stage_q: list
    groups: list  # [(prior, flat future point indices)] for sampling
    norm: float
    observed: np.ndarray  # (C, N) with NaN -> 0
    view: StageView
    child_cache: dict = field(default_factory=dict)  # (stage, r) -> enumerated joint actions


def _build_context(problem: Problem, state: StageState, data: _ProblemData) -> _Context:
    view = StageView.of(problem, state)
    j = view.stage
    observed = np.nan_to_num(np.asarray(state.observed, dtype=np.float64), nan=0.0)
    return _Context(
        problem.n_carriers,
        problem.stages,
        j,
        view.valid,
        view.stages_left,
        view.thresholds,
        data.adj,
        data.stage_q,
        data.future_groups(j, view.priors),
        data.norm,
        observed,
        view,
    )


# --------------------------------------------------------------------------------------------------
# Rollout policies and vectorised rollouts


class RolloutPolicy(Protocol):
    """Decides the rollout's stage-s actions (C, B) for B rollouts at once."""

    def act(
        self,
        ctx: _Context,
        s: int,
        x: np.ndarray,
        dep: np.ndarray,
        r: np.ndarray,
        allowed: np.ndarray,
        forced: np.ndarray,
        rng: np.random.Generator,
    ) -> np.ndarray: ...


class SSAPRollout:
    """Per-carrier SSAP on the conflict-adjusted value x / (1 + k) (the thesis's rollout policy)."""

    def act(self, ctx, s, x, dep, r, allowed, forced, rng) -> np.ndarray:
        xs = x[np.arange(ctx.C) * ctx.N + s]
        q, m = ctx.stage_q[s]
        if m is not None:
            xs = xs / (1.0 + m @ dep[q].astype(np.float32))
        n_s = ctx.nrem[:, s][:, None]
        return ssap_deploy(xs, ctx.table[np.arange(ctx.C)[:, None], n_s, r], allowed, forced)


class RandomRollout:
    """Uniformly random feasible actions: each free carrier deploys with probability 1/2."""

    def act(self, ctx, s, x, dep, r, allowed, forced, rng) -> np.ndarray:
        return allowed & (forced | (rng.random((ctx.C, r.shape[1])) < 0.5))


def sample_futures(ctx: _Context, rng: np.random.Generator, batch: int) -> np.ndarray:
    """(C*N, B) values, point-major: observed at stages <= j, sampled from the priors after j (a learning
    planner's posterior predictives); with a random horizon each rollout also draws where each
    carrier's mission ends, and the stages after it hold 0 (nothing more is gained there)."""
    x = np.empty((ctx.C * ctx.N, batch))
    x[:] = ctx.observed.reshape(-1, 1)
    for prior, idx in ctx.groups:
        x[idx] = prior.draw(rng, (idx.size, batch))
    horizons = ctx.view.problem.horizons
    alive = sample_alive(horizons, ctx.stage, ctx.N, rng, batch)
    if alive is not None:
        x[~alive.reshape(ctx.C * ctx.N, batch)] = 0.0
    return x


def rollout_batch(
    ctx: _Context,
    rng: np.random.Generator,
    imposed: np.ndarray,
    depth: np.ndarray,
    remaining: np.ndarray,
    deployed0: np.ndarray,
    policy: RolloutPolicy,
    x: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Run B rollouts from stage j; rollout b applies ``imposed[d, :, b]`` at stage j + d, d < depth[b].

    Arrays are point-major (point p = c * N + s first, rollout last) so per-stage rows are contiguous.
    ``x`` (C*N, B) values (sampled when None); ``deployed0`` (C, N) = past deployments.
    Returns (per-carrier reward (B, C), x (C*N, B)).
    """
    B, C, N, j = depth.shape[0], ctx.C, ctx.N, ctx.stage
    if x is None:
        x = sample_futures(ctx, rng, B)
    dep = np.empty((C * N, B), dtype=bool)
    dep[:] = np.asarray(deployed0, dtype=bool).reshape(-1, 1)
    dep[(np.arange(C)[:, None] * N + np.arange(j, N)[None, :]).reshape(-1)] = False
    r = np.empty((C, B), dtype=np.int64)
    r[:] = np.asarray(remaining, dtype=np.int64).reshape(C, 1)
    rows0 = np.arange(C) * N
    for s in range(j, N):
        d = s - j
        valid_s = ctx.valid[:, s]
        if not valid_s.any():
            continue
        rows = rows0 + s
        allowed, forced = deploy_masks(valid_s[:, None], r, ctx.nrem[:, s][:, None])
        act = policy.act(ctx, s, x, dep, r, allowed, forced, rng)
        if d < imposed.shape[0]:
            use = depth > d
            if use.all():
                act = imposed[d]
            elif use.any():
                act = np.where(use[None, :], imposed[d], act)
        dep[rows] = act
        r -= act
    if ctx.adj is not None:
        k_all = ctx.adj @ dep.astype(np.float32)
        gain = np.where(dep, x / (1.0 + k_all), 0.0)
    else:
        gain = np.where(dep, x, 0.0)
    return gain.reshape(C, N, B).sum(axis=1).T, x


# --------------------------------------------------------------------------------------------------
# Tree


def _feasible_children(
    ctx: _Context, stage: int, r: np.ndarray, rng: np.random.Generator, max_children: int, extra=None
) -> tuple[np.ndarray, tuple | None]:
    """Feasible joint actions at ``stage`` with ``r`` passengers left.

    Returns (actions (A, C) bool, None) when there are at most ``max_children`` of them (all
    enumerated), else (first candidates, (forced, free, seen)) for lazily sampled children: the
    forced-only action, ``extra`` (if given), then distinct uniformly random feasible actions drawn
    one at a time as the node expands (see ``_Node.sample_child``).
    """
    key = (stage, r.tobytes())
    if extra is None and key in ctx.child_cache:
        return ctx.child_cache[key], None
    allowed, forced = deploy_masks(ctx.valid[:, stage], r, ctx.nrem[:, stage])
    free = np.flatnonzero(allowed & ~forced)
    f = free.size
    if f <= 20 and (1 << f) <= max_children:
        acts = enumerate_actions(forced, free)
        acts.setflags(write=False)
        ctx.child_cache[key] = acts
        return acts, None
    cand = [forced.copy()]
    if extra is not None:
        e = (np.asarray(extra, dtype=bool) & allowed) | forced
        if e.tobytes() != cand[0].tobytes():
            cand.append(e)
    return np.array(cand, dtype=bool), (forced, free, {c.tobytes() for c in cand})


class _Node:
    """A tree node: the joint actions of ``stage`` and per-child statistics.

    N and W include pending (virtual) visits of the batch being selected: a pending child counts
    as visited at an estimate (its mean, or its parent's mean), so the batch spreads over the tree.
    S counts scored (real) visits only. Sampled nodes (too many joint actions) grow their action
    list by one distinct random feasible action per expansion, up to ``max_children``.
    """

    __slots__ = (
        "N",
        "S",
        "W",
        "actions",
        "cap",
        "children",
        "lazy",
        "next",
        "order",
        "r",
        "stage",
        "terminal",
        "total",
    )

    def __init__(self, ctx: _Context, stage: int, r: np.ndarray, rng, max_children: int, extra=None):
        self.stage = stage
        self.r = r
        self.terminal = stage >= ctx.N
        if self.terminal:
            self.actions, self.lazy = np.zeros((0, ctx.C), dtype=bool), None
        else:
            self.actions, self.lazy = _feasible_children(ctx, stage, r, rng, max_children, extra)
        if self.lazy is None:
            a = self.actions.shape[0]
            key = (stage, r.tobytes(), "order")
            order = ctx.child_cache.get(key)
            if order is None:  # one random expansion order per (stage, r) and decision
                order = rng.permutation(a) if a > 1 else np.zeros(a, dtype=np.int64)
                ctx.child_cache[key] = order
            self.order = order
        else:
            a = max_children
            self.actions = np.concatenate([self.actions, np.zeros((a - len(self.actions), ctx.C), bool)])
            self.order = np.arange(a)
            self.lazy = (*self.lazy, len(self.lazy[2]))  # (forced, free, seen, filled)
        self.cap = a
        self.N = np.zeros(a)
        self.S = np.zeros(a)
        self.W = np.zeros(a)
        self.children: list[_Node | None] = [None] * a
        self.next = 0
        self.total = 0.0

    def sample_child(self, i: int, rng) -> bool:
        """Make sure sampled row ``i`` holds a distinct feasible action; False when none is found
        (the node then keeps the ``i`` children it has)."""
        forced, free, seen, filled = self.lazy
        if i < filled:
            return True
        for _ in range(64):
            a = forced.copy()
            a[free] = rng.random(free.size) < 0.5
            key = a.tobytes()
            if key not in seen:
                seen.add(key)
                self.actions[i] = a
                self.lazy = (forced, free, seen, filled + 1)
                return True
        self.cap = i
        self.actions = self.actions[:i]
        self.N, self.S, self.W = self.N[:i], self.S[:i], self.W[:i]
        self.children = self.children[:i]
        return False


def _select(
    root: _Node, ctx: _Context, rng, c: float, max_children: int, m: int
) -> list[tuple[_Node, int, float]]:
    """UCT descent adding ``m`` pending visits; expands one untried child; stops at an unscored child.

    Returns the path as (node, child index, virtual value added per pending visit).
    """
    node = root
    path: list[tuple[_Node, int, float]] = []
    while not node.terminal and node.cap:
        if node.next < node.cap and (node.lazy is None or node.sample_child(node.next, rng)):
            i = int(node.order[node.next])
            node.next += 1
            node.children[i] = _Node(ctx, node.stage + 1, node.r - node.actions[i], rng, max_children)
            est = node.W.sum() / node.total if node.total > 0 else 0.0
        else:
            score = node.W / node.N + c * np.sqrt(math.log(node.total) / node.N)
            i = int(score.argmax())
            est = node.W[i] / node.N[i]
        node.N[i] += m
        node.W[i] += m * est
        node.total += m
        path.append((node, i, est))
        if node.S[i] == 0:
            return path
        node = node.children[i]
    return path


def rollouts_per_leaf_for(iterations: int | None) -> int:
    """Default rollouts per leaf: ``clip(iterations // 625, 1, 16)`` (16 with a wall-clock budget).

    The tree expands one leaf per ``rollouts_per_leaf`` iterations, so the scaling keeps at least
    ~625 expanded leaves for any budget and the 32 x 16 batch shape from 10,000 iterations on.
    """
    if iterations is None:
        return MAX_ROLLOUTS_PER_LEAF
    return int(min(MAX_ROLLOUTS_PER_LEAF, max(1, int(iterations) // LEAVES_TARGET)))


@dataclass
class MCTSSearch:
    """What every MCTS-SSAP planner has: the rollout policy, the budget, UCT and the normalisation."""

    rollout: RolloutPolicy = field(default_factory=SSAPRollout)
    seed: int = 0
    iterations: int | None = None  # rollouts per decision (DEFAULT_ITERATIONS without a time budget)
    time_budget: float | None = None
    exploration: float = DEFAULT_C
    max_children: int = 256
    normalize: Normalize = Normalize.DEPLOYMENT
    last_info: dict = field(default_factory=dict, init=False)
    _rng: np.random.Generator = field(init=False, repr=False)
    _data: _ProblemData | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.iterations is None and self.time_budget is None:
            self.iterations = DEFAULT_ITERATIONS
        if self.iterations is not None:
            at_least("iterations", self.iterations, 1)
        if self.time_budget is not None:
            positive("time_budget", self.time_budget, "seconds")
        positive("exploration", self.exploration, at_most=MAX_EXPLORATION)
        # a sampled node holds forced-only + SSAP
        at_least("max_children", self.max_children, 2, at_most=MAX_CHILDREN)
        check_seed(self.seed)
        self._rng = np.random.default_rng(self.seed)

    def problem_data(self, problem: Problem) -> _ProblemData:
        """The problem's data for this planner's normalisation (rebuilt when the problem changes)."""
        if self._data is None or self._data.problem is not problem:
            self._data = _ProblemData.of(problem, self.normalize)
        return self._data


@dataclass
class MCTSPlanner(MCTSSearch):
    """Batched MCTS-SSAP / MCTS-random (see module docstring)."""

    leaves_per_batch: int = 32
    rollouts_per_leaf: int | None = None  # None: scaled to the iteration budget (rollouts_per_leaf_for)
    final: Final = Final.MEAN
    name: str = "mcts_ssap"

    def __post_init__(self) -> None:
        super().__post_init__()
        at_least("leaves_per_batch", self.leaves_per_batch, 1, at_most=MAX_LEAVES_PER_BATCH)
        if self.rollouts_per_leaf is not None:
            at_least("rollouts_per_leaf", self.rollouts_per_leaf, 1)

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        t0 = time.perf_counter()
        ctx = _build_context(problem, state, self.problem_data(problem))
        view = ctx.view
        rng = self._rng
        C, j = ctx.C, ctx.stage
        r0 = np.asarray(state.remaining, dtype=np.int64)
        deployed0 = np.asarray(state.deployed, dtype=bool)
        # the per-carrier SSAP action is a root candidate when the children are sampled (large C)
        root = _Node(ctx, j, r0, rng, self.max_children, extra=view.ssap_action(ctx.observed[:, j]))
        A = root.cap
        root_wc = np.zeros((A, C))
        threshold = np.where(view.allowed, view.threshold_now(), np.inf)
        if A == 1:
            self.last_info = {"threshold": threshold, "expected_reward": np.full(C, np.nan), "iterations": 0}
            return root.actions[0].copy()
        done = 0
        leaves_done = 0  # expanded / selected leaves (one tree path per leaf)
        m = self.rollouts_per_leaf
        if m is None:
            m = rollouts_per_leaf_for(self.iterations)
        leaves = self.leaves_per_batch
        per_rollout = None  # measured seconds per rollout (time budgets size the batches with it)
        while True:
            if self.iterations is not None and done >= self.iterations:
                break
            want = leaves * m
            if self.iterations is not None:
                want = min(want, self.iterations - done)
            if self.time_budget is not None:
                left = 0.97 * self.time_budget - (time.perf_counter() - t0)
                if per_rollout is None:
                    want = min(want, 2 * m)  # a small first batch calibrates the cost
                else:
                    fit = int(0.5 * left / per_rollout)
                    if done > 0 and fit < min(m, want):
                        break
                    want = min(want, max(fit, 1))
            nleaf = max(1, math.ceil(want / m))
            tb = time.perf_counter()
            paths = []
            for _ in range(nleaf):
                paths.append(_select(root, ctx, rng, self.exploration, self.max_children, m))
            depth_max = max(len(p) for p in paths)
            counts = np.full(nleaf, m)
            counts[-1] = want - m * (nleaf - 1)
            B = int(counts.sum())
            imposed = np.zeros((depth_max, C, B), dtype=bool)
            depth = np.zeros(B, dtype=np.int64)
            row = 0
            for path, cnt in zip(paths, counts, strict=True):
                acts = np.array([node.actions[i] for node, i, _ in path])  # (d, C)
                imposed[: len(path), :, row : row + cnt] = acts[:, :, None]
                depth[row : row + cnt] = len(path)
                row += cnt
            per_c, _ = rollout_batch(ctx, rng, imposed, depth, r0, deployed0, self.rollout)
            value = per_c.sum(axis=1) / ctx.norm
            row = 0
            for path, cnt in zip(paths, counts, strict=True):
                v = float(value[row : row + cnt].sum())
                for node, i, est in path:
                    node.N[i] += cnt - m
                    node.W[i] += v - m * est
                    node.S[i] += cnt
                    node.total += cnt - m
                root_wc[path[0][1]] += per_c[row : row + cnt].sum(axis=0)
                row += cnt
            done += B
            leaves_done += nleaf
            per_rollout = (time.perf_counter() - tb) / B
        visited = root.S > 0
        mean = np.where(visited, root.W / np.maximum(root.N, 1), -np.inf)
        best = int(np.argmax(mean)) if self.final is Final.MEAN else int(np.argmax(root.S))
        self.last_info = {
            "threshold": threshold,
            "expected_reward": root_wc[best] / max(root.S[best], 1),
            "iterations": done,
            "value": float(mean[best] * ctx.norm),
            "children": root.next,
            "rollouts_per_leaf": m,
            "leaves": leaves_done,
            "visits": root.S.copy(),  # scored rollouts per root child (actions = root children order)
            "best": best,
        }
        return root.actions[best].copy()


# --------------------------------------------------------------------------------------------------
# Registry

for _name, _policy in (("mcts_ssap", SSAPRollout()), ("mcts_random", RandomRollout())):
    register_planner(
        _name, MCTSPlanner, iterations="iterations", fixed={"rollout": _policy}, aliases={"c": "exploration"}
    )
