"""Baseline planners: per-carrier SSAP, random, and the thesis's chapter-3 comparison methods.

Online planners (``decide``) see only the StageState; hindsight planners (``solve``) see a whole
observation matrix and are used only by ``evaluation.run_trial`` for reference scores.

Chapter-3 partition methods split each carrier's *valid* stages into ``D`` (its passengers) equal
contiguous partitions (``np.array_split``, sizes differ by at most one) and place one deployment per
partition. With several carriers every method here runs per carrier; only ``oracle`` sees conflicts.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import check_seed
from marsupial_deploy_ros.planning.planner import register_planner
from marsupial_deploy_ros.planning.problem import Problem, StageState, remaining_valid
from marsupial_deploy_ros.planning.ssap import Thresholds, compute_thresholds

# --------------------------------------------------------------------------------------------------
# Thresholds per carrier (shared with mcts.py)


class ThresholdCache:
    """SSAP threshold tables per carrier for the valid schedule seen from a stage.

    With n valid stages remaining the table row n uses the prior of the stage being decided, so a
    per-stage (non-stationary) prior sequence is the carrier's priors at its valid stages >= stage,
    in stage order. Stationary carriers share one table for every stage.
    """

    def __init__(self) -> None:
        # key (ids of the priors, ...) -> (the priors themselves, thresholds); holding the priors
        # keeps their ids from being reused while the entry exists, and hits are checked by identity.
        self._cache: dict[tuple, tuple[tuple, Thresholds]] = {}

    def _get(self, kind: str, priors: tuple, stages: int, passengers: int) -> Thresholds:
        key = (kind, tuple(id(p) for p in priors), stages, passengers)
        hit = self._cache.get(key)
        if hit is not None and all(a is b for a, b in zip(hit[0], priors, strict=True)):
            return hit[1]
        arg = priors[0] if kind == "stationary" else list(priors)
        th = compute_thresholds(arg, stages, passengers)
        self._cache[key] = (priors, th)
        return th

    def table(self, problem: Problem, valid: np.ndarray, carrier: int, stage: int) -> Thresholds:
        """Thresholds for ``carrier`` deciding at ``stage`` given the schedule ``valid`` (C, N)."""
        passengers = int(problem.passengers[carrier])
        priors = problem.priors[carrier]
        first = priors[0]
        if all(p is first for p in priors):
            return self._get("stationary", (first,), problem.stages, passengers)
        seq = tuple(priors[j] for j in range(stage, problem.stages) if valid[carrier, j]) or (first,)
        return self._get("sequence", seq, len(seq), passengers)


def _allowed_forced(problem: Problem, state: StageState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(allowed, forced, n) at the current stage: n = valid stages remaining per carrier."""
    valid_now = state.valid[:, state.stage].astype(bool)
    n = np.asarray(remaining_valid(state.valid, state.stage), dtype=np.int64)
    r = np.asarray(state.remaining, dtype=np.int64)
    allowed = valid_now & (r > 0)
    forced = allowed & (r >= n)
    return allowed, forced, n


# --------------------------------------------------------------------------------------------------
# ssap: Single Robot SSAP


@dataclass
class SSAPPlanner:
    """Per-carrier SSAP (thesis "Single Robot SSAP"): deploy iff r >= n or x > a_{n-r,n}; no conflicts."""

    name: str = "ssap"
    last_info: dict = field(default_factory=dict)
    _cache: ThresholdCache = field(default_factory=ThresholdCache)

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        allowed, forced, n = _allowed_forced(problem, state)
        x = state.observed[:, state.stage]
        C = len(problem.carriers)
        action = np.zeros(C, dtype=bool)
        threshold = np.full(C, np.inf)
        expected = np.zeros(C)
        for c in range(C):
            r = int(state.remaining[c])
            nc = int(n[c])
            if nc <= 0:
                continue
            th = self._cache.table(problem, state.valid, c, state.stage)
            threshold[c] = th.table[nc, r]
            expected[c] = th.values[nc, r]
            if allowed[c]:
                action[c] = bool(forced[c] or x[c] > th.table[nc, r])
        self.last_info = {"threshold": threshold, "expected_reward": expected}
        return action


# --------------------------------------------------------------------------------------------------
# random


@dataclass
class RandomPlanner:
    """Uniformly random deployment stages per carrier (thesis ch. 4 "Random": D random points of the path).

    Online form: with r passengers left and n valid stages remaining, deploy with probability r/n,
    which draws a uniformly random r-subset of the remaining valid stages (forced when r >= n).
    """

    seed: int = 0
    name: str = "random"
    last_info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_seed(self.seed)
        self._rng = np.random.default_rng(self.seed)

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        allowed, _forced, n = _allowed_forced(problem, state)
        r = np.asarray(state.remaining, dtype=np.float64)
        p = np.divide(r, n, out=np.zeros_like(r), where=n > 0)
        u = self._rng.random(len(problem.carriers))
        action = allowed & (u < p)
        self.last_info = {"threshold": np.full(len(problem.carriers), np.nan), "expected_reward": p}
        return action


# --------------------------------------------------------------------------------------------------
# Hindsight: oracle (branch and bound with conflicts)


def _adjacency(problem: Problem) -> np.ndarray:
    return np.asarray(problem.conflicts.adjacency, dtype=bool)


def set_reward(values: np.ndarray, deployed: np.ndarray, adjacency: np.ndarray) -> float:
    """Mission reward: sum of x / (1 + k), k = other deployed points sharing an overlap (thesis 1/p)."""
    flat = deployed.reshape(-1).astype(bool)
    x = np.nan_to_num(values.reshape(-1), nan=0.0)
    if not flat.any():
        return 0.0
    k = adjacency[np.ix_(flat, flat)].sum(axis=1)
    return float((x[flat] / (1.0 + k)).sum())


@dataclass
class OracleResult:
    deployments: np.ndarray
    reward: float
    exact: bool
    nodes: int


def oracle_solve(
    problem: Problem, observations: np.ndarray, *, node_budget: int = 200_000, time_budget: float = 10.0
) -> OracleResult:
    """Hindsight-best feasible deployment set (each carrier deploys all passengers at valid stages).

    Exact branch and bound over the points that have conflicts; points without conflicts of a carrier
    are always filled best-first (top values), so without conflicts this is top-D per carrier.
    Bound: reward of the chosen conflict points among themselves (adding points never raises it) plus
    each carrier's top remaining raw values. Stops after ``node_budget`` nodes or ``time_budget`` s
    with the best set found (``exact=False``).
    """
    C, N = len(problem.carriers), problem.stages
    obs = np.asarray(observations, dtype=np.float64)
    valid = np.asarray(problem.valid, dtype=bool) & ~np.isnan(obs)
    x = np.where(valid, obs, 0.0)
    adj = _adjacency(problem)
    passengers = [int(p) for p in problem.passengers]
    has_conflict = adj.any(axis=1).reshape(C, N)
    # Free points: valid, no conflict; sorted descending per carrier
    free_vals: list[np.ndarray] = []
    for c in range(C):
        fv = np.sort(x[c][valid[c] & ~has_conflict[c]])[::-1]
        free_vals.append(fv)
    cpoints = [(c, j) for c in range(C) for j in range(N) if valid[c, j] and has_conflict[c, j]]
    cpoints.sort(key=lambda p: -x[p])
    P = len(cpoints)
    pidx = [c * N + j for c, j in cpoints]
    pval = np.array([x[p] for p in cpoints]) if P else np.zeros(0)
    pcar = [c for c, _ in cpoints]
    padj = adj[np.ix_(pidx, pidx)] if P else np.zeros((0, 0), dtype=bool)
    nbrs = [np.flatnonzero(padj[i]).tolist() for i in range(P)]
    # Remaining conflict candidates per carrier, suffix from position i (descending order preserved)
    cand_after: list[list[list[float]]] = [[[] for _ in range(C)] for _ in range(P + 1)]
    for i in range(P - 1, -1, -1):
        for c in range(C):
            cand_after[i][c] = list(cand_after[i + 1][c])
        cand_after[i][pcar[i]].insert(0, float(pval[i]))
    free_prefix = [np.concatenate([[0.0], np.cumsum(fv)]) for fv in free_vals]
    conflict_total = [sum(1 for cc in pcar if cc == c) for c in range(C)]

    def topk_sum(c: int, i: int, cap: int) -> float:
        """Best raw sum for carrier c from conflict candidates >= i and free points, taking cap."""
        a = cand_after[i][c]
        f = free_vals[c]
        s = 0.0
        ia = jf = 0
        for _ in range(cap):
            va = a[ia] if ia < len(a) else -1.0
            vf = f[jf] if jf < len(f) else -1.0
            if va < 0 and vf < 0:
                break
            if va >= vf:
                s += va
                ia += 1
            else:
                s += vf
                jf += 1
        return s

    chosen: list[int] = []
    k = [0] * P  # conflicts among chosen
    cap = list(passengers)
    # Points each carrier has left to place if it is to deploy all passengers
    remaining_conf = list(conflict_total)
    best = {"value": -math.inf, "set": None}
    nodes = [0]
    t0 = time.perf_counter()
    exhausted = [False]

    def chosen_value() -> float:
        return float(sum(pval[i] / (1 + k[i]) for i in chosen))

    def complete_value() -> float | None:
        total = chosen_value()
        for c in range(C):
            if cap[c] > len(free_vals[c]):
                return None
            total += float(free_prefix[c][cap[c]])
        return total

    def dfs(i: int) -> None:
        nodes[0] += 1
        if nodes[0] > node_budget or (nodes[0] % 1024 == 0 and time.perf_counter() - t0 > time_budget):
            exhausted[0] = True
            return
        if i == P:
            v = complete_value()
            if v is not None and v > best["value"]:
                best["value"] = v
                best["set"] = list(chosen)
            return
        bound = chosen_value() + sum(topk_sum(c, i, cap[c]) for c in range(C))
        if bound <= best["value"] + 1e-12:
            return
        c = pcar[i]
        remaining_conf[c] -= 1
        if cap[c] > 0:
            chosen.append(i)
            for q in nbrs[i]:
                if q in chosen_set:
                    k[q] += 1
                    k[i] += 1
            chosen_set.add(i)
            cap[c] -= 1
            dfs(i + 1)
            cap[c] += 1
            chosen_set.discard(i)
            for q in nbrs[i]:
                if q in chosen_set:
                    k[q] -= 1
            k[i] = 0
            chosen.pop()
        if not exhausted[0] and cap[c] <= len(free_vals[c]) + remaining_conf[c]:
            dfs(i + 1)
        remaining_conf[c] += 1

    # Incumbent: top-D raw values per carrier (feasible; exact when nothing conflicts).
    greedy = np.zeros((C, N), dtype=bool)
    for c in range(C):
        stages = np.flatnonzero(valid[c])
        if passengers[c] > stages.size:
            raise PlanningError(
                f"passengers[{problem.carriers[c]}]: {passengers[c]} but only {stages.size} valid stages"
            ) from None
        greedy[c, stages[np.argsort(-x[c, stages], kind="stable")[: passengers[c]]]] = True
    greedy_value = set_reward(x, greedy, adj)
    best["value"] = greedy_value - 1e-9
    chosen_set: set[int] = set()
    dfs(0)
    if best["set"] is None:
        return OracleResult(greedy, greedy_value, not exhausted[0], nodes[0])
    deployed = np.zeros((C, N), dtype=bool)
    for i in best["set"]:
        c, j = cpoints[i]
        deployed[c, j] = True
    used = deployed.sum(axis=1)
    for c in range(C):
        free_stages = [j for j in range(N) if valid[c, j] and not has_conflict[c, j]]
        free_stages.sort(key=lambda j: -x[c, j])
        for j in free_stages[: passengers[c] - int(used[c])]:
            deployed[c, j] = True
    return OracleResult(deployed, set_reward(x, deployed, adj), not exhausted[0], nodes[0])


@dataclass
class OraclePlanner:
    """Hindsight oracle: the best feasible deployment set with conflicts (exact B&B, else labelled bound)."""

    node_budget: int = 200_000
    time_budget: float = 10.0
    name: str = "oracle"
    last_info: dict = field(default_factory=dict)

    def solve(self, problem: Problem, observations: np.ndarray) -> np.ndarray:
        res = oracle_solve(problem, observations, node_budget=self.node_budget, time_budget=self.time_budget)
        self.last_info = {"exact": res.exact, "nodes": res.nodes, "reward": res.reward}
        self.label = "oracle" if res.exact else "oracle(bound)"
        return res.deployments


# --------------------------------------------------------------------------------------------------
# Partition methods


def partitions(stages: Sequence[int], parts: int) -> list[list[int]]:
    """Split a carrier's valid stages into ``parts`` equal contiguous partitions (np.array_split)."""
    if parts <= 0:
        return []
    return [list(map(int, p)) for p in np.array_split(np.asarray(list(stages), dtype=np.int64), parts)]


def _carrier_partitions(problem: Problem, valid: np.ndarray, c: int) -> list[list[int]]:
    stages = [j for j in range(problem.stages) if valid[c, j]]
    return partitions(stages, int(problem.passengers[c]))


@dataclass
class PartitionOraclePlanner:
    """Hindsight: the best point of each partition (thesis "Partition Oracle", Oracle-P)."""

    name: str = "partition_oracle"
    last_info: dict = field(default_factory=dict)

    def solve(self, problem: Problem, observations: np.ndarray) -> np.ndarray:
        obs = np.asarray(observations, dtype=np.float64)
        valid = np.asarray(problem.valid, dtype=bool) & ~np.isnan(obs)
        deployed = np.zeros(obs.shape, dtype=bool)
        for c in range(len(problem.carriers)):
            for part in _carrier_partitions(problem, valid, c):
                if part:
                    deployed[c, part[int(np.argmax(obs[c, part]))]] = True
        return deployed


class _PartitionOnline:
    """Shared bookkeeping for online per-partition stopping rules (one deployment per partition)."""

    name = "partition"

    def __init__(self) -> None:
        self.last_info: dict = {}

    def _rule(
        self, problem: Problem, state: StageState, c: int, part: list[int], pos: int
    ) -> tuple[bool, float]:
        raise NotImplementedError

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        allowed, _forced, _n = _allowed_forced(problem, state)
        C = len(problem.carriers)
        action = np.zeros(C, dtype=bool)
        threshold = np.full(C, np.inf)
        j = state.stage
        for c in range(C):
            if not allowed[c]:
                continue
            for part in _carrier_partitions(problem, state.valid, c):
                if j in part:
                    break
            else:
                continue
            if np.asarray(state.deployed)[c, part].any():
                continue  # this partition already has its deployment
            pos = part.index(j)
            if pos == len(part) - 1:
                action[c] = True  # forced at the partition's end
                threshold[c] = -np.inf
                continue
            action[c], threshold[c] = self._rule(problem, state, c, part, pos)
        self.last_info = {"threshold": threshold, "expected_reward": np.full(C, np.nan)}
        return action


class PartitionCayleyMoserPlanner(_PartitionOnline):
    """Cayley–Moser (SSAP with R = 1) within each partition, thresholds for the partition's length."""

    name = "partition_cayley_moser"

    def __init__(self) -> None:
        super().__init__()
        self._cache: dict[tuple, Thresholds] = {}

    def _rule(
        self, problem: Problem, state: StageState, c: int, part: list[int], pos: int
    ) -> tuple[bool, float]:
        priors = [problem.priors[c][s] for s in part]
        key = tuple(id(p) for p in priors)
        if key not in self._cache:
            if all(p is priors[0] for p in priors):
                self._cache[key] = compute_thresholds(priors[0], len(part), 1)
            else:
                self._cache[key] = compute_thresholds(priors, len(part), 1)
        n = len(part) - pos
        a = float(self._cache[key].table[n, 1])
        return bool(state.observed[c, state.stage] > a), a


class PartitionSecretaryPlanner(_PartitionOnline):
    """Classic secretary per partition: observe the first floor(L/e) points, then take the first value
    above the best seen (strictly), forced at the partition's end."""

    name = "partition_secretary"

    def _rule(
        self, problem: Problem, state: StageState, c: int, part: list[int], pos: int
    ) -> tuple[bool, float]:
        look = int(len(part) / math.e)
        if pos < look:
            return False, np.inf
        seen = np.asarray(state.observed)[c, part[:look]]
        best = float(np.nanmax(seen)) if look > 0 and not np.all(np.isnan(seen)) else -np.inf
        return bool(state.observed[c, state.stage] > best), best


# --------------------------------------------------------------------------------------------------
# Registry


def _no_options(name: str, options: dict) -> None:
    if options:
        raise PlanningError(f"{name}: unknown option(s) {', '.join(sorted(options))}") from None


@register_planner("ssap")
def _make_ssap(seed: int = 0, iterations: int | None = None, time_budget: float | None = None, **options):
    _no_options("ssap", options)
    return SSAPPlanner()


@register_planner("random")
def _make_random(seed: int = 0, iterations: int | None = None, time_budget: float | None = None, **options):
    _no_options("random", options)
    return RandomPlanner(seed=seed)


@register_planner("oracle")
def _make_oracle(seed: int = 0, iterations: int | None = None, time_budget: float | None = None, **options):
    node_budget = int(options.pop("node_budget", 200_000))
    _no_options("oracle", options)
    return OraclePlanner(node_budget=node_budget, time_budget=float(time_budget or 10.0))


@register_planner("partition_oracle")
def _make_partition_oracle(
    seed: int = 0, iterations: int | None = None, time_budget: float | None = None, **options
):
    _no_options("partition_oracle", options)
    return PartitionOraclePlanner()


@register_planner("partition_cayley_moser")
def _make_partition_cm(
    seed: int = 0, iterations: int | None = None, time_budget: float | None = None, **options
):
    _no_options("partition_cayley_moser", options)
    return PartitionCayleyMoserPlanner()


@register_planner("partition_secretary")
def _make_partition_secretary(
    seed: int = 0, iterations: int | None = None, time_budget: float | None = None, **options
):
    _no_options("partition_secretary", options)
    return PartitionSecretaryPlanner()
