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
from marsupial_deploy_ros.planning.problem import Problem, StageState
from marsupial_deploy_ros.planning.stage_view import StageView

# --------------------------------------------------------------------------------------------------
# ssap: Single Robot SSAP


@dataclass
class SSAPPlanner:
    """Per-carrier SSAP (thesis "Single Robot SSAP"): deploy iff r >= n or x > a_{n-r,n}; no conflicts."""

    name: str = "ssap"
    last_info: dict = field(default_factory=dict, init=False)

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        view = StageView.of(problem, state)
        self.last_info = {"threshold": view.threshold_now(), "expected_reward": view.value_now()}
        return view.ssap_action(state.values_now())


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
    last_info: dict = field(default_factory=dict, init=False)
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        check_seed(self.seed)
        self._rng = np.random.default_rng(self.seed)

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        view = StageView.of(problem, state)
        n = view.n
        r = np.asarray(state.remaining, dtype=np.float64)
        p = np.divide(r, n, out=np.zeros_like(r), where=n > 0)
        u = self._rng.random(len(problem.carriers))
        action = view.allowed & (u < p)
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
    last_info: dict = field(default_factory=dict, init=False)
    label: str = field(default="oracle", init=False)  # "oracle(bound)" when the search hit its budget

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
    last_info: dict = field(default_factory=dict, init=False)

    def solve(self, problem: Problem, observations: np.ndarray) -> np.ndarray:
        obs = np.asarray(observations, dtype=np.float64)
        valid = np.asarray(problem.valid, dtype=bool) & ~np.isnan(obs)
        deployed = np.zeros(obs.shape, dtype=bool)
        for c in range(len(problem.carriers)):
            for part in _carrier_partitions(problem, valid, c):
                if part:
                    deployed[c, part[int(np.argmax(obs[c, part]))]] = True
        return deployed


@dataclass
class _PartitionOnline:
    """Shared bookkeeping for online per-partition stopping rules (one deployment per partition)."""

    name: str = "partition"
    last_info: dict = field(default_factory=dict, init=False)

    def _rule(
        self, problem: Problem, state: StageState, c: int, part: list[int], pos: int
    ) -> tuple[bool, float]:
        raise NotImplementedError

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        allowed = StageView.of(problem, state).allowed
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


@dataclass
class PartitionCayleyMoserPlanner(_PartitionOnline):
    """Cayley–Moser (SSAP with R = 1) within each partition, thresholds for the partition's length."""

    name: str = "partition_cayley_moser"

    def _rule(
        self, problem: Problem, state: StageState, c: int, part: list[int], pos: int
    ) -> tuple[bool, float]:
        th = problem.tables.for_priors([problem.priors[c][s] for s in part], 1)
        n = len(part) - pos
        a = float(th.table[n, 1])
        return bool(state.observed[c, state.stage] > a), a


@dataclass
class PartitionSecretaryPlanner(_PartitionOnline):
    """Classic secretary per partition: observe the first floor(L/e) points, then take the first value
    above the best seen (strictly), forced at the partition's end."""

    name: str = "partition_secretary"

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

register_planner("ssap", SSAPPlanner)
register_planner("random", RandomPlanner)
register_planner("oracle", OraclePlanner)
register_planner("partition_oracle", PartitionOraclePlanner)
register_planner("partition_cayley_moser", PartitionCayleyMoserPlanner)
register_planner("partition_secretary", PartitionSecretaryPlanner)
