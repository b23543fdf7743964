"""MCTS-SSAP (thesis Alg. 2): open-loop search over feasible joint actions with an SSAP rollout.

Tree: the root is the current stage j; a node at depth d chooses the joint action of stage j + d.
Children are the feasible joint actions (valid stage, passengers left, forced when r >= n). When a
node has more than ``max_children`` feasible joint actions (e.g. 20 carriers: up to 2^20), it gets
a fixed sampled candidate set instead: the forced-only action, (at the root) the per-carrier SSAP
action, and distinct uniformly random feasible actions up to ``max_children``; nothing enumerates the
full joint action space. Children are expanded one at a time in a seeded random order.

Selection: UCT (4.2) ``mean + c * sqrt(ln t(n) / t(n'))`` with c = 0.05 * sqrt(2). Rewards are
normalised by the prior's 90th percentile q90 (thesis 4.3.2.1, "approximately in [0, 1]"): by default
the value is the mission reward / (q90 * total passengers), the mean normalised reward per deployment,
which is the reading that lands in [0, 1]; ``normalize="sum"`` divides the mission reward by q90 only
(range about [0, C*D], i.e. an exploration constant C*D times smaller). Best root child by mean.

Rollout: future values are sampled from the priors; joint actions of the tree path are applied,
then the rollout policy: SSAP per carrier (deploy iff r >= n or x / (1 + k) > a_{n-r,n}, k = the
deployments already chosen on this trajectory, at earlier stages, that conflict with the point) or
uniform random feasible (``mcts_random``). The trajectory is scored with the conflict reward.

Batching (``mcts_ssap``, ``mcts_random``): each round selects ``leaves_per_batch`` leaves with
pending-visit bookkeeping (a pending child counts as visited at its parent's mean, so the batch
spreads over the tree) and runs ``rollouts_per_leaf`` rollouts from each, all in one numpy call
(futures sampled at once, SSAP thresholds gathered from a (C, n, r) table, conflict counts from a
sparse adjacency). One rollout = one iteration of the budget: 10,000 iterations = 10,000 rollouts.
The batch shape scales with an iteration budget (``rollouts_per_leaf=None``, the default): a leaf gets
``clip(iterations // 625, 1, 16)`` rollouts, so every budget expands about 625 leaves or more (the
10,000-iteration design point, 32 x 16 per round, is unchanged); a fixed 16 per leaf at 2,000
iterations expanded only 125 leaves and lost to the faithful loop on conflicts (Fig. 4.2 set-up,
10 overlaps, 30 trials, paired: -2.3 +- 0.7 with 16 per leaf, -0.8 +- 1.0 with the scaled 3).
Open-loop caveat (thesis 4.2.4): tree nodes impose fixed future actions whatever the sampled values,
so node values fall below the closed-loop SSAP rollout's as the tree deepens; with no conflicts more
search can lose to plain SSAP (2 carriers x 1 passenger, N = 10: -0.2 at 100 iterations, -1.05 at
10,000). That is the algorithm, not a bug; closed-loop planners live in rollout.py.
``mcts_ssap_loop`` is the faithful one-rollout-per-iteration pure-Python loop (the speed baseline).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import check_seed
from marsupial_deploy_ros.planning.planner import register_planner
from marsupial_deploy_ros.planning.planners.baselines import ThresholdCache
from marsupial_deploy_ros.planning.problem import Problem, StageState

DEFAULT_C = 0.05 * math.sqrt(2.0)
DEFAULT_ITERATIONS = 10_000
# Budget-scaled batch shape: rollouts per leaf = clip(iterations // LEAVES_TARGET, 1, MAX_ROLLOUTS_PER_LEAF),
# i.e. at least ~LEAVES_TARGET expanded leaves per decision; 16 per leaf with a wall-clock budget.
LEAVES_TARGET = 625
MAX_ROLLOUTS_PER_LEAF = 16
# "deployment": mission reward / (q90 * total passengers), the mean normalised reward per deployment,
# approximately in [0, 1] as thesis 4.3.2.1 asks; "sum": mission reward / q90 (range ~[0, C*D]).
NORMALIZE = ("deployment", "sum")
# Root child returned: "mean" = best by mean (thesis Alg. 2 line 11, the default); "visits" = most
# scored rollouts (the robust child; less exposed to open-loop dilution of well-searched children).
FINAL = ("mean", "visits")


# --------------------------------------------------------------------------------------------------
# Problem context: everything a rollout needs, built once per (problem, schedule, stage)


@dataclass
class _Context:
    C: int
    N: int
    stage: int
    valid: np.ndarray  # (C, N) bool schedule (column `stage` = actual validity)
    nrem: np.ndarray  # (C, N + 1) valid stages remaining from s
    table: np.ndarray  # (C, nmax + 1, rmax + 1) SSAP thresholds per carrier
    adj: sp.csr_matrix | None  # (C*N, C*N) float32 adjacency or None without conflicts
    adj_rows: list  # per point p: neighbour indices (pure-Python loop)
    stage_q: list  # per stage s: (Q_s indices, M_s (C, |Q_s|) float32) for conflict counts at s
    groups: list  # [(prior, flat future point indices)] for sampling
    norm: float  # reward normaliser: prior 90th percentile (x total passengers for "deployment")
    observed: np.ndarray  # (C, N) with NaN -> 0
    child_cache: dict = field(default_factory=dict)  # (stage, r) -> enumerated joint actions


def _build_context(
    problem: Problem, state: StageState, cache: ThresholdCache, static: dict, normalize: str = "deployment"
) -> _Context:
    C, N, j = len(problem.carriers), problem.stages, int(state.stage)
    valid = np.asarray(state.valid, dtype=bool).copy()
    nrem = np.zeros((C, N + 1), dtype=np.int64)
    nrem[:, :N] = np.cumsum(valid[:, ::-1], axis=1)[:, ::-1]
    rmax = int(np.max(problem.passengers)) if C else 0
    nmax = N
    table = np.full((C, nmax + 1, rmax + 1), np.inf)
    for c in range(C):
        th = cache.table(problem, valid, c, j).table
        rows = min(th.shape[0], nmax + 1)
        cols = min(th.shape[1], rmax + 1)
        table[c, :rows, :cols] = th[:rows, :cols]
    key = (id(problem), normalize)
    if static.get("key") != key or static.get("problem") is not problem:
        adjacency = np.asarray(problem.conflicts.adjacency, dtype=bool)
        if adjacency.any():
            adj = sp.csr_matrix(adjacency.astype(np.float32))
            rows_list = [adj.indices[adj.indptr[p] : adj.indptr[p + 1]].tolist() for p in range(C * N)]
            stage_q = []
            for s in range(N):
                pts = np.arange(C) * N + s
                sub = adjacency[pts]
                q = np.flatnonzero(sub.any(axis=0))
                stage_q.append((q, sp.csr_matrix(sub[:, q].astype(np.float32))) if q.size else (q, None))
        else:
            adj, rows_list, stage_q = None, [[] for _ in range(C * N)], [(np.zeros(0, int), None)] * N
        distinct: dict[int, object] = {}
        for c in range(C):
            for p in problem.priors[c]:
                distinct.setdefault(id(p), p)
        q90 = [float(p.ppf(0.9)) for p in distinct.values()]
        norm = float(np.mean(q90)) if q90 else 1.0
        if not np.isfinite(norm) or norm <= 0:
            norm = 1.0
        if normalize == "deployment":
            norm *= max(1, int(np.sum(problem.passengers)))
        static.clear()
        static.update(
            key=key, problem=problem, adj=adj, rows=rows_list, stage_q=stage_q, norm=norm, groups={}
        )
    gkey = j
    if gkey not in static["groups"]:
        grp: dict[int, tuple[object, list[int]]] = {}
        for c in range(C):
            for s in range(j + 1, N):
                p = problem.priors[c][s]
                grp.setdefault(id(p), (p, []))[1].append(c * N + s)
        static["groups"] = {gkey: [(_sampler(p), np.asarray(ix, dtype=np.int64)) for p, ix in grp.values()]}
    observed = np.nan_to_num(np.asarray(state.observed, dtype=np.float64), nan=0.0)
    return _Context(
        C,
        N,
        j,
        valid,
        nrem,
        table,
        static["adj"],
        static["rows"],
        static["stage_q"],
        static["groups"][gkey],
        static["norm"],
        observed,
    )


# --------------------------------------------------------------------------------------------------
# Vectorised rollouts


class _sampler:
    """Draws from a prior; discrete priors by inverse CDF over their (tail-truncated) support, which
    is cheaper than the generic sampler for large batches."""

    def __init__(self, prior) -> None:
        self.prior = prior
        self.values = self.cdf = None
        if getattr(prior, "discrete", False):
            try:
                values, probs = prior.support()
            except Exception:  # any prior without a usable support: generic sampler
                return
            if 0 < len(values) <= 100_000:
                self.values = np.asarray(values, dtype=np.float64)
                cdf = np.cumsum(np.asarray(probs, dtype=np.float64))
                self.cdf = cdf / cdf[-1]

    def __call__(self, rng: np.random.Generator, size) -> np.ndarray:
        if self.cdf is None:
            return np.asarray(self.prior.sample(rng, size), dtype=np.float64)
        if self._lut is None:
            self._make_lut()
        u = rng.random(size)
        k = (u * self._K).astype(np.intp)
        i = self._lut[k]
        amb = self._amb[k]
        if amb.any():  # buckets holding a CDF step: exact search for those draws only
            i[amb] = np.searchsorted(self.cdf, u[amb], side="right")
        return self.values[np.minimum(i, self.values.size - 1)]

    _lut = None
    _K = 4096

    def _make_lut(self) -> None:
        """Bucket table over [0, 1): the index every u in the bucket maps to, unless a CDF step lies
        inside the bucket (then ``_amb`` is set and the draw is searched exactly)."""
        edges = np.arange(self._K + 1) / self._K
        lo = np.searchsorted(self.cdf, edges[:-1], side="right")
        hi = np.searchsorted(self.cdf, np.nextafter(edges[1:], 0.0), side="right")
        self._lut = lo
        self._amb = lo != hi


def sample_futures(ctx: _Context, rng: np.random.Generator, batch: int) -> np.ndarray:
    """(C*N, B) values, point-major: observed at stages <= j, sampled from the priors after j."""
    x = np.empty((ctx.C * ctx.N, batch))
    x[:] = ctx.observed.reshape(-1, 1)
    for sampler, idx in ctx.groups:
        x[idx] = sampler(rng, (idx.size, batch))
    return x


def rollout_batch(
    ctx: _Context,
    rng: np.random.Generator,
    imposed: np.ndarray,
    depth: np.ndarray,
    remaining: np.ndarray,
    deployed0: np.ndarray,
    policy: str,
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
    cidx = np.arange(C)[:, None]
    rows0 = np.arange(C) * N
    for s in range(j, N):
        d = s - j
        valid_s = ctx.valid[:, s]
        if not valid_s.any():
            continue
        rows = rows0 + s
        n_s = ctx.nrem[:, s][:, None]
        allowed = valid_s[:, None] & (r > 0)
        if policy == "ssap":
            xs = x[rows]
            q, m = ctx.stage_q[s]
            if m is not None:
                xs = xs / (1.0 + m @ dep[q].astype(np.float32))
            act = allowed & ((r >= n_s) | (xs > ctx.table[cidx, n_s, r]))
        else:
            act = allowed & ((r >= n_s) | (rng.random((C, B)) < 0.5))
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
    C = ctx.C
    key = (stage, r.tobytes())
    if extra is None and key in ctx.child_cache:
        return ctx.child_cache[key], None
    valid_s = ctx.valid[:, stage]
    allowed = valid_s & (r > 0)
    forced = allowed & (r >= ctx.nrem[:, stage])
    free = np.flatnonzero(allowed & ~forced)
    f = free.size
    if f <= 20 and (1 << f) <= max_children:
        codes = np.arange(1 << f, dtype=np.int64)
        acts = np.broadcast_to(forced, (1 << f, C)).copy()
        if f:
            acts[:, free] = ((codes[:, None] >> np.arange(f)[None, :]) & 1).astype(bool)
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
        "N_list",
        "S",
        "W",
        "W_list",
        "actions",
        "actions_list",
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

    Why: the tree expands one leaf per ``rollouts_per_leaf`` iterations, so a fixed 16 starves small
    budgets of expansions (2,000 iterations: 125 leaves against the faithful loop's 2,000); scaling
    keeps at least ~625 leaves while leaving the 10,000-iteration shape (and its speed) as it was.
    """
    if iterations is None:
        return MAX_ROLLOUTS_PER_LEAF
    return int(min(MAX_ROLLOUTS_PER_LEAF, max(1, int(iterations) // LEAVES_TARGET)))


@dataclass
class MCTSPlanner:
    """Batched MCTS-SSAP / MCTS-random (see module docstring)."""

    rollout: str = "ssap"
    seed: int = 0
    iterations: int | None = None
    time_budget: float | None = None
    exploration: float = DEFAULT_C
    leaves_per_batch: int = 32
    rollouts_per_leaf: int | None = None  # None: scaled to the iteration budget (rollouts_per_leaf_for)
    max_children: int = 256
    normalize: str = "deployment"
    final: str = "mean"  # root child returned: "mean" (thesis, best by mean) | "visits" (most scored)
    name: str = "mcts_ssap"
    last_info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.normalize not in NORMALIZE:
            raise PlanningError(
                f"normalize: must be one of {', '.join(NORMALIZE)}, got {self.normalize!r}"
            ) from None
        if self.final not in FINAL:
            raise PlanningError(f"final: must be one of {', '.join(FINAL)}, got {self.final!r}") from None
        if self.rollout not in ("ssap", "random"):
            raise PlanningError(f"rollout: must be 'ssap' or 'random', got {self.rollout!r}") from None
        if self.iterations is None and self.time_budget is None:
            self.iterations = DEFAULT_ITERATIONS
        if self.iterations is not None and self.iterations < 1:
            raise PlanningError(f"iterations: must be >= 1, got {self.iterations}") from None
        if self.time_budget is not None and not self.time_budget > 0:
            raise PlanningError(f"time_budget: must be > 0, got {self.time_budget}") from None
        if self.leaves_per_batch < 1:
            raise PlanningError(f"leaves_per_batch: must be >= 1, got {self.leaves_per_batch}") from None
        if self.rollouts_per_leaf is not None and self.rollouts_per_leaf < 1:
            raise PlanningError(f"rollouts_per_leaf: must be >= 1, got {self.rollouts_per_leaf}") from None
        check_seed(self.seed)
        self._rng = np.random.default_rng(self.seed)
        self._cache = ThresholdCache()
        self._static: dict = {}

    def _root_extra(self, ctx: _Context, state: StageState) -> np.ndarray:
        """The per-carrier SSAP action at the root (a sampled-children candidate for large C)."""
        j = ctx.stage
        r = np.asarray(state.remaining, dtype=np.int64)
        n = ctx.nrem[:, j]
        thr = ctx.table[np.arange(ctx.C), n, r]
        return ctx.valid[:, j] & (r > 0) & ((r >= n) | (ctx.observed[:, j] > thr))

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        t0 = time.perf_counter()
        ctx = _build_context(problem, state, self._cache, self._static, self.normalize)
        rng = self._rng
        C, j = ctx.C, ctx.stage
        r0 = np.asarray(state.remaining, dtype=np.int64)
        deployed0 = np.asarray(state.deployed, dtype=bool)
        root = _Node(ctx, j, r0, rng, self.max_children, extra=self._root_extra(ctx, state))
        A = root.cap
        root_wc = np.zeros((A, C))
        n_s = ctx.nrem[:, j]
        threshold = ctx.table[np.arange(C), n_s, np.minimum(r0, ctx.table.shape[2] - 1)]
        threshold = np.where(ctx.valid[:, j] & (r0 > 0), threshold, np.inf)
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
        best = int(np.argmax(mean)) if self.final == "mean" else int(np.argmax(root.S))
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
# Faithful one-rollout-per-iteration pure-Python loop (speed and quality baseline)


@dataclass
class MCTSLoopPlanner:
    """Thesis Alg. 2 as written: per iteration select (UCT), expand one child, sample one future,
    SSAP rollout and score in pure Python, backpropagate. Same tree and rollout rules as MCTSPlanner."""

    rollout: str = "ssap"
    seed: int = 0
    iterations: int | None = None
    time_budget: float | None = None
    exploration: float = DEFAULT_C
    max_children: int = 256
    normalize: str = "deployment"
    name: str = "mcts_ssap_loop"
    last_info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.normalize not in NORMALIZE:
            raise PlanningError(
                f"normalize: must be one of {', '.join(NORMALIZE)}, got {self.normalize!r}"
            ) from None
        if self.iterations is None and self.time_budget is None:
            self.iterations = DEFAULT_ITERATIONS
        check_seed(self.seed)
        self._rng = np.random.default_rng(self.seed)
        self._cache = ThresholdCache()
        self._static: dict = {}

    def _rollout(self, ctx: _Context, path, r0, deployed0, x, table_rows) -> float:
        C, N, j = ctx.C, ctx.N, ctx.stage
        dep = set(deployed0)
        r = list(r0)
        valid = ctx.valid_list
        nrem = ctx.nrem_list
        rows = ctx.adj_rows
        rnd = self._rng.random if self.rollout == "random" else None
        for s in range(j, N):
            d = s - j
            imposed = path[d][0].actions_list[path[d][1]] if d < len(path) else None
            new = []
            for c in range(C):
                if not valid[c][s] or r[c] <= 0:
                    continue
                p = c * N + s
                if imposed is not None:
                    go = imposed[c]
                elif r[c] >= nrem[c][s]:
                    go = True
                elif rnd is not None:
                    go = rnd() < 0.5
                else:
                    k = 0
                    for q in rows[p]:
                        if q in dep:
                            k += 1
                    go = x[p] / (1 + k) > table_rows[c][nrem[c][s]][r[c]]
                if go:
                    new.append(p)
                    r[c] -= 1
            dep.update(new)
        total = 0.0
        for p in dep:
            k = 0
            for q in rows[p]:
                if q in dep:
                    k += 1
            total += x[p] / (1 + k)
        return total

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        t0 = time.perf_counter()
        ctx = _build_context(problem, state, self._cache, self._static, self.normalize)
        ctx.valid_list = ctx.valid.tolist()  # type: ignore[attr-defined]
        ctx.nrem_list = ctx.nrem.tolist()  # type: ignore[attr-defined]
        table_rows = ctx.table.tolist()
        rng = self._rng
        j = ctx.stage
        r0 = [int(v) for v in state.remaining]
        deployed0 = np.flatnonzero(np.asarray(state.deployed, dtype=bool).reshape(-1)).tolist()
        root = _Node(ctx, j, np.asarray(r0), rng, self.max_children)
        root.actions_list = root.actions.tolist()  # type: ignore[attr-defined]
        A = root.actions.shape[0]
        if A == 1:
            self.last_info = {"iterations": 0}
            return root.actions[0].copy()
        obs = ctx.observed.reshape(-1).tolist()
        c = self.exploration
        done = 0
        while True:
            if self.iterations is not None and done >= self.iterations:
                break
            if self.time_budget is not None and done > 0 and time.perf_counter() - t0 > self.time_budget:
                break
            # selection + expansion (pure Python lists)
            node = root
            path = []
            while not node.terminal and node.actions.shape[0]:
                if node.next < len(node.actions_list):
                    i = int(node.order[node.next])
                    node.next += 1
                    child = _Node(ctx, node.stage + 1, node.r - node.actions[i], rng, self.max_children)
                    child.actions_list = child.actions.tolist()  # type: ignore[attr-defined]
                    node.children[i] = child
                    path.append((node, i))
                    break
                lt = math.log(node.total)
                best, besti = -math.inf, 0
                for i2, (ni, wi) in enumerate(zip(node.N_list, node.W_list, strict=True)):
                    sc = wi / ni + c * math.sqrt(lt / ni)
                    if sc > best:
                        best, besti = sc, i2
                path.append((node, besti))
                node = node.children[besti]
            # sample one future, rollout, score
            x = list(obs)
            for sampler, idx in ctx.groups:
                vals = sampler.prior.sample(rng, idx.size).tolist()
                for p, v in zip(idx.tolist(), vals, strict=True):
                    x[p] = v
            v = self._rollout(ctx, path, r0, deployed0, x, table_rows) / ctx.norm
            for node, i in path:
                if not hasattr(node, "N_list"):
                    node.N_list = [0] * len(node.actions_list)
                    node.W_list = [0.0] * len(node.actions_list)
                node.N_list[i] += 1
                node.W_list[i] += v
                node.total += 1
            done += 1
        means = [w / n if n else -math.inf for n, w in zip(root.N_list, root.W_list, strict=True)]
        best = int(np.argmax(means))
        self.last_info = {"iterations": done, "value": means[best] * ctx.norm, "children": A}
        return root.actions[best].copy()


# --------------------------------------------------------------------------------------------------
# Registry


def _mcts_options(options: dict, allowed: tuple[str, ...]) -> dict:
    out = {}
    for key in allowed:
        if key in options:
            out[key] = options.pop(key)
    if "c" in options:
        out["exploration"] = float(options.pop("c"))
    if options:
        raise PlanningError(f"mcts: unknown option(s) {', '.join(sorted(options))}") from None
    return out


_BATCH_OPTS = ("exploration", "leaves_per_batch", "rollouts_per_leaf", "max_children", "normalize", "final")


@register_planner("mcts_ssap")
def _make_mcts_ssap(
    seed: int = 0, iterations: int | None = None, time_budget: float | None = None, **options
):
    opts = _mcts_options(options, _BATCH_OPTS)
    return MCTSPlanner("ssap", seed, iterations, time_budget, name="mcts_ssap", **opts)


@register_planner("mcts_random")
def _make_mcts_random(
    seed: int = 0, iterations: int | None = None, time_budget: float | None = None, **options
):
    opts = _mcts_options(options, _BATCH_OPTS)
    return MCTSPlanner("random", seed, iterations, time_budget, name="mcts_random", **opts)


@register_planner("mcts_ssap_loop")
def _make_mcts_ssap_loop(
    seed: int = 0, iterations: int | None = None, time_budget: float | None = None, **options
):
    opts = _mcts_options(options, ("exploration", "max_children", "normalize"))
    return MCTSLoopPlanner("ssap", seed, iterations, time_budget, name="mcts_ssap_loop", **opts)
