"""Baseline planners: per-carrier SSAP, random, and the thesis's chapter-3 comparison methods.

Online planners (``decide``) see only the StageState; hindsight planners (``solve``) see a whole
observation matrix and are used only by ``evaluation.run_trial`` for reference scores.

Chapter-3 partition methods split each carrier's *valid* stages into ``D`` (its passengers) equal
contiguous partitions (``np.array_split``, sizes differ by at most one) and place one deployment per
partition. With several carriers every method here runs per carrier; only ``oracle`` sees conflicts.
"""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from marsupial_deploy_ros.planning.errors import PlanningError, brief
from marsupial_deploy_ros.planning.evaluation import check_seed, deployable
from marsupial_deploy_ros.planning.planner import check_time_budget, register_planner
from marsupial_deploy_ros.planning.problem import Problem, StageState, check_passengers_fit
from marsupial_deploy_ros.planning.stage_view import StageView, stages_left

# The branch and bound's node budget (hindsight_solve: the oracle's and the bound's search): the default,
# and the largest, 100 times it. A search cut by its budget still gives a valid bound (and the oracle a
# labelled one), so a larger budget only tightens it, and a mistyped one (1e12) would keep a large
# scenario's search running.
NODE_BUDGET = 200_000
MAX_NODE_BUDGET = 100 * NODE_BUDGET


def check_node_budget(nodes: object, field: str = "node_budget") -> int:
    """The one rule of a search's node budget (the oracle planner's, ``upper_bound``'s, ``choose_penalty``'s
    and the CLI's ``--node-budget``): an integer in 0..MAX_NODE_BUDGET; else one PlanningError naming
    `field`."""
    if (
        isinstance(nodes, bool)
        or not isinstance(nodes, numbers.Integral)
        or not 0 <= nodes <= MAX_NODE_BUDGET
    ):
        raise PlanningError(
            f"{field}: must be an integer in 0..{MAX_NODE_BUDGET}, got {brief(nodes)}"
        ) from None
    return int(nodes)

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
# Hindsight: the oracle and the penalised hindsight problem (one branch and bound)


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


@dataclass(frozen=True)
class PathPenalty:
    """A charge on each carrier's path through a hindsight problem.

    After stage t carrier c pays ``phi[c, t, r, k]``: r its passengers left after stage t, k how many
    of the points ``counted[c][t]`` (flat indices c' * N + s of points that share an overlap) are
    deployed. The k axis has length 1 when nothing is counted (``counted`` empty).
    """

    phi: np.ndarray  # (C, N, R_max + 1, K + 1)
    counted: tuple[tuple[tuple[int, ...], ...], ...] = ()  # (C, N) flat point indices; () = none

    def charge(self, deployed: np.ndarray, passengers: Sequence[int]) -> float:
        """The total penalty of one deployment set (C, N)."""
        dep = np.asarray(deployed, dtype=bool)
        flat = dep.reshape(-1)
        total = 0.0
        for c in range(dep.shape[0]):
            r = int(passengers[c])
            for t in range(dep.shape[1]):
                r -= int(dep[c, t])
                k = int(flat[list(self.counted[c][t])].sum()) if self.counted and self.counted[c][t] else 0
                total += float(self.phi[c, t, r, k])
        return total


@dataclass
class HindsightResult:
    """The best deployment set found for one trial's hindsight problem (reward minus penalty)."""

    deployments: np.ndarray  # (C, N) bool, feasible (``hindsight_solve``)
    reward: float  # its mission reward
    objective: float  # its reward minus its penalty
    value: float  # an upper bound on the best objective (equal to ``objective`` when exact)
    exact: bool
    nodes: int


def _carrier_dp(gain: list, status: list, rows: list, d: int) -> tuple[float, list]:
    """Best sum of gains minus penalties over one carrier's deployment sets of size d.

    status[t]: 0 free, 1 must deploy (its gain counted elsewhere: pass 0), 2 may not; rows[t][r]: the
    penalty after stage t with r left. Returns (value, deployed stages); value -inf when infeasible.
    Plain Python floats: d is a handful of passengers, numpy's per-call overhead would dominate.
    """
    n = len(gain)
    ninf = -math.inf
    best = [0.0] + [ninf] * d
    take = [[False] * (d + 1) for _ in range(n)]
    for t in range(n - 1, -1, -1):
        st = status[t]
        pt = rows[t]
        g = gain[t]
        new = [best[r] - pt[r] for r in range(d + 1)] if st != 1 else [ninf] * (d + 1)
        if st != 2:
            row = take[t]
            for r in range(1, d + 1):
                v = g - pt[r - 1] + best[r - 1]
                if v > new[r]:
                    new[r] = v
                    row[r] = True
        best = new
    value = best[d]
    stages = []
    if value > ninf:
        r = d
        for t in range(n):
            if r > 0 and take[t][r]:
                stages.append(t)
                r -= 1
    return value, stages


def _stepped_dp(gain: list, status: list, can: list, later: list, d: int) -> tuple[float, list]:
    """Best sum of gains over the deployment sets one carrier with d passengers can end a trial with
    when a planner steps it (``evaluation.run_trial``): at a point the trial can deploy at (``can``),
    status[t] 0 free, 1 must deploy (its gain counted elsewhere: pass 0), 2 may not, and a carrier
    with r passengers left passes it only if r <= later[t], the schedule's valid stages after t (else
    it is forced: r >= n); the other points are passed, and passengers left at the end stay aboard.
    Returns (value, deployed stages); value -inf when infeasible. On a tie it deploys."""
    n = len(gain)
    ninf = -math.inf
    best = [0.0] * (d + 1)
    take = [[False] * (d + 1) for _ in range(n)]
    for t in range(n - 1, -1, -1):
        if not can[t]:
            continue
        st = status[t]
        new = [best[r] if st != 1 and r <= later[t] else ninf for r in range(d + 1)]
        if st != 2:
            row = take[t]
            for r in range(1, d + 1):
                v = gain[t] + best[r - 1]
                if v >= new[r]:
                    new[r] = v
                    row[r] = True
        best = new
    stages = []
    r = d
    for t in range(n):
        if take[t][r]:  # never at r = 0
            stages.append(t)
            r -= 1
    return best[d], stages


def hindsight_solve(
    problem: Problem,
    observations: np.ndarray,
    penalty: PathPenalty | None = None,
    *,
    node_budget: int = NODE_BUDGET,
    time_budget: float = 10.0,
    aboard: bool = False,
) -> HindsightResult:
    """max over feasible deployment sets of reward - penalty, for one observation matrix (C, N).

    Feasible: every passenger deployed at a point the trial can deploy at (``evaluation.deployable``);
    a carrier with fewer such points than passengers is refused (PlanningError naming
    ``passengers.<carrier>``): the bound's inner problem counts every passenger. ``aboard`` (the
    oracle, no penalty): a carrier whose trial misses a value at a valid stage of the schedule (its
    mission ended early, a recorded one has gaps) takes any set a planner stepping the trial can end
    with instead (``_stepped_dp``: at most min(passengers, its points), the rest staying aboard); the
    others deploy every passenger, as forced deployments make every planner do.

    Branch and bound over the points that have conflicts, in decreasing value; each carrier's other
    points are chosen by a dynamic program over (stage, passengers left) that carries the penalty. The
    node bound counts undecided conflict points at their raw value (a conflict only lowers a reward)
    and each penalty term at its smallest over the k still possible, so a search cut after
    ``node_budget`` nodes or ``time_budget`` s (``exact=False``) still returns a valid upper bound
    (``value``: the largest bound of the unexplored nodes) with the best set found. Without a penalty
    this is the hindsight oracle; without conflicts, each carrier's best set by its DP.
    """
    C, N = len(problem.carriers), problem.stages
    obs = np.asarray(observations, dtype=np.float64)
    valid = deployable(problem, obs)
    x = np.where(valid, obs, 0.0)
    adj = _adjacency(problem)
    passengers = [int(p) for p in problem.passengers]
    if aboard and penalty is not None:
        raise PlanningError("penalty: the hindsight oracle's passengers aboard take no penalty") from None
    scheduled = np.asarray(problem.valid, dtype=bool)
    gaps = [aboard and bool(np.any(scheduled[c] & ~valid[c])) for c in range(C)]
    later = stages_left(scheduled)[:, 1:].tolist()  # [c][t]: the schedule's valid stages after t
    can = valid.tolist()
    for c in range(C):
        if not gaps[c]:
            check_passengers_fit(problem.carriers[c], passengers[c], valid[c])
    phi = np.zeros((C, N, max(passengers, default=0) + 1, 1)) if penalty is None else np.asarray(penalty.phi)
    counted = penalty.counted if penalty is not None else ()
    has_conflict = adj.any(axis=1).reshape(C, N) & valid
    cpoints = sorted(((c, j) for c in range(C) for j in range(N) if has_conflict[c, j]), key=lambda p: -x[p])
    P = len(cpoints)
    pidx = [c * N + j for c, j in cpoints]
    order = {p: i for i, p in enumerate(pidx)}
    pval = [float(x[p]) for p in cpoints]
    nbrs = [np.flatnonzero(adj[pidx[i], pidx]).tolist() for i in range(P)] if P else []
    status = np.where(valid, 0, 2).astype(np.int64).tolist()
    xs = x.tolist()
    # penalty rows: static per (c, t) at k = 0, and the terms whose k depends on conflict points
    rows = [[phi[c, t, : passengers[c] + 1, 0].tolist() for t in range(N)] for c in range(C)]
    terms: list[tuple[int, int, list[list[float]]]] = []  # (c, t, phi[c, t, r, :] per r)
    low: list[int] = []  # per term: deployed among its counted points so far
    open_: list[int] = []  # per term: undecided among them
    watch: list[list[int]] = [[] for _ in range(P)]  # per conflict point: the terms counting it
    for c in range(C if counted else 0):
        for t in range(N):
            pts = [order[p] for p in counted[c][t] if p in order]  # points never deployable count 0
            if any(p not in order and valid.reshape(-1)[p] for p in counted[c][t]):
                raise PlanningError("penalty: counted points must share an overlap") from None
            if pts:
                for i in pts:
                    watch[i].append(len(terms))
                terms.append((c, t, phi[c, t, : passengers[c] + 1, :].tolist()))
                low.append(0)
                open_.append(len(pts))
    plain = [not np.any(phi[c, :, : passengers[c] + 1]) for c in range(C)]
    carrier_terms = [[q for q, (cc, _, _) in enumerate(terms) if cc == c] for c in range(C)]
    affected = [sorted({pidx[i] // N} | {terms[q][0] for q in watch[i]}) for i in range(P)]

    def carrier_bound(c: int) -> tuple[float, list]:
        """Carrier c's best completion: undecided conflict points at their raw value, chosen ones at 0
        (their reward is counted with the chosen points), skipped ones forbidden; each term at its best k."""
        row = status[c]
        if gaps[c]:  # the oracle's carrier that misses values: the sets a stepped trial can end with
            gain = [0.0 if row[j] == 1 else xs[c][j] for j in range(N)]
            return _stepped_dp(gain, row, can[c], later[c], passengers[c])
        if plain[c]:  # no penalty: the chosen points and the top other values
            forced = [j for j in range(N) if row[j] == 1]
            free = sorted((j for j in range(N) if row[j] == 0), key=lambda j: -xs[c][j])
            need = passengers[c] - len(forced)
            if need < 0 or need > len(free):
                return -math.inf, []
            return sum(xs[c][j] for j in free[:need]), forced + free[:need]
        gain = [0.0 if row[j] == 1 else xs[c][j] for j in range(N)]
        crow = rows[c]
        if carrier_terms[c]:
            crow = list(crow)
            for q in carrier_terms[c]:
                _, t, full = terms[q]
                lo, hi = low[q], low[q] + open_[q]
                crow[t] = [min(v[lo : hi + 1]) for v in full]
        return _carrier_dp(gain, row, crow, passengers[c])

    def as_set(dp: list) -> np.ndarray:
        out = np.zeros((C, N), dtype=bool)
        for c in range(C):
            out[c, dp[c][1]] = True
            for j in range(N):
                if status[c][j] == 1:
                    out[c, j] = True
        return out

    def objective(deployed: np.ndarray) -> float:
        return set_reward(x, deployed, adj) - (penalty.charge(deployed, passengers) if penalty else 0.0)

    dp = [carrier_bound(c) for c in range(C)]
    chosen: list[int] = []
    chosen_set: set[int] = set()
    k = [0] * P
    greedy = as_set(dp)  # incumbent: the conflict-blind optimum, scored with its real conflicts
    best = {"value": objective(greedy), "set": greedy}
    state = {"nodes": 0, "open": -math.inf, "exhausted": False}
    t0 = time.perf_counter()

    def dfs(i: int) -> None:
        state["nodes"] += 1
        bound = sum(pval[q] / (1 + k[q]) for q in chosen) + sum(v for v, _ in dp)
        if (
            state["exhausted"]
            or state["nodes"] > node_budget
            or (state["nodes"] % 1024 == 0 and time.perf_counter() - t0 > time_budget)
        ):
            state["exhausted"] = True
            state["open"] = max(state["open"], bound)
            return
        if not math.isfinite(bound) or bound <= best["value"] + 1e-12:
            return
        if i == P:  # every conflict point decided: the DP completion is exact
            best["value"] = bound
            best["set"] = as_set(dp)
            return
        c = pidx[i] // N
        j = pidx[i] % N
        saved = {cc: dp[cc] for cc in affected[i]}
        # branch 1: deploy at this conflict point
        status[c][j] = 1
        for q in watch[i]:
            low[q] += 1
            open_[q] -= 1
        for cc in affected[i]:
            dp[cc] = carrier_bound(cc)
        if math.isfinite(dp[c][0]):
            chosen.append(i)
            for q in nbrs[i]:
                if q in chosen_set:
                    k[q] += 1
                    k[i] += 1
            chosen_set.add(i)
            dfs(i + 1)
            chosen_set.discard(i)
            for q in nbrs[i]:
                if q in chosen_set:
                    k[q] -= 1
            k[i] = 0
            chosen.pop()
        # branch 2: skip it
        status[c][j] = 2
        for q in watch[i]:
            low[q] -= 1
        for cc in affected[i]:
            dp[cc] = carrier_bound(cc)
        dfs(i + 1)
        status[c][j] = 0
        for q in watch[i]:
            open_[q] += 1
        for cc, v in saved.items():
            dp[cc] = v

    dfs(0)
    exact = not state["exhausted"]
    deployed = np.asarray(best["set"], dtype=bool)
    obj = objective(deployed)
    value = obj if exact else max(obj, state["open"])
    return HindsightResult(
        deployed, set_reward(x, deployed, adj), obj, float(value), exact, int(state["nodes"])
    )


@dataclass
class OracleResult:
    deployments: np.ndarray
    reward: float
    exact: bool
    nodes: int


def oracle_solve(
    problem: Problem, observations: np.ndarray, *, node_budget: int = NODE_BUDGET, time_budget: float = 10.0
) -> OracleResult:
    """Hindsight-best feasible deployment set: each carrier deploys all its passengers at points the
    trial can deploy at, or, with fewer such points than passengers (a mission that ended early, a
    recorded one with gaps), at every one of them, the rest staying aboard (``run_trial`` reports them
    in ``TrialResult.aboard``).

    ``hindsight_solve`` without a penalty, with ``aboard``: without conflicts the top D values per
    carrier (all its values when it has fewer). Stops after ``node_budget`` nodes or ``time_budget``
    s with the best set found (``exact=False``).
    """
    res = hindsight_solve(
        problem, observations, node_budget=node_budget, time_budget=time_budget, aboard=True
    )
    return OracleResult(res.deployments, res.reward, res.exact, res.nodes)


@dataclass
class OraclePlanner:
    """Hindsight oracle: the best feasible deployment set with conflicts (exact B&B, else labelled bound);
    a carrier whose trial misses values deploys what it can (``oracle_solve``)."""

    node_budget: int = NODE_BUDGET
    time_budget: float = 10.0
    name: str = "oracle"
    last_info: dict = field(default_factory=dict, init=False)
    label: str = field(default="oracle", init=False)  # "oracle(bound)" when the search hit its budget

    def __post_init__(self) -> None:
        check_node_budget(self.node_budget)
        check_time_budget(self.time_budget)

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
        valid = deployable(problem, obs)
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
