"""Upper bound on the Bayes-optimal value by information relaxation (Brown, Smith & Sun, OR 2010).

Per sampled trial the planner is allowed to see every value in advance (the hindsight problem) but
pays a penalty for using that future information. With an approximate value function V, carrier c's
penalty after its action at stage t is

    phi_c(t, r') = V_c(t + 1, r', x_{c, t+1}) - E_x[V_c(t + 1, r', x)],

r' its passengers left after stage t. For any non-anticipative policy r' is fixed before x_{c,t+1} is
drawn, so every term has mean zero; hence E[max over feasible deployment sets of (reward - penalty)]
is at least the optimal expected reward, for *any* V. Here V_c is carrier c's SSAP value (closed form,
conflicts ignored): without conflicts it is the true value function and the bound is exact with zero
variance; conflicts leave a gap that ``exact`` measures on small instances. The constant term
V_c(0, D_c, x_{c,0}) - E[V_c(0, D_c, x)] (mean zero as well) is subtracted too; it only reduces variance.

The inner problem is deterministic: branch and bound over the points that have conflicts (as in the
hindsight oracle, points in decreasing value), the other points chosen by a per-carrier dynamic program
over (stage, passengers left) that carries the penalty. Undecided conflict points count at their raw
value in the bound (a conflict can only lower a reward), so a budget-limited search still returns a
valid upper bound (the largest bound of the unexplored nodes). With zero penalty the inner problem is
the hindsight oracle's (``oracle_solve``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from marsupial_deploy_ros.experiments.sweep import mean_sem
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import check_observations, check_seed, sample_trials
from marsupial_deploy_ros.planning.planners.baselines import oracle_solve, set_reward
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.stage_view import stages_left

NODE_BUDGET = 200_000
TIME_BUDGET = 10.0


# -- the penalty -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class SSAPPenalty:
    """Per-carrier SSAP value tables of a problem: W[c][t, r] = E[V_c] at the start of stage t."""

    problem: Problem
    values: tuple[np.ndarray, ...]  # per carrier (N + 1, D_c + 1): W at stage t with r passengers left

    @classmethod
    def for_problem(cls, problem: Problem) -> SSAPPenalty:
        valid = np.asarray(problem.valid, dtype=bool)
        left = stages_left(valid)
        tables = []
        for c in range(len(problem.carriers)):
            d = int(problem.passengers[c])
            w = np.zeros((problem.stages + 1, d + 1))
            for t in range(problem.stages):
                n = int(left[c, t])
                if n > 0:
                    th = problem.tables.carrier(c, valid, t)
                    w[t] = th.values[n, : d + 1]
            tables.append(w)
        return cls(problem, tuple(tables))

    def stage_value(self, c: int, t: int, x: float) -> np.ndarray:
        """V_c(t, r, x) for r = 0..D_c: the SSAP value at stage t after observing x (t = N: zeros)."""
        w = self.values[c]
        if t >= self.problem.stages or not bool(self.problem.valid[c, t]) or not np.isfinite(x):
            return w[min(t, self.problem.stages)].copy() if t < self.problem.stages else np.zeros(w.shape[1])
        n = int(stages_left(self.problem.valid)[c, t])
        nxt = w[t + 1]
        out = np.zeros(w.shape[1])
        for r in range(1, w.shape[1]):
            if r > n:
                out[r] = -math.inf  # more passengers than valid stages: unreachable
            elif r == n:
                out[r] = x + nxt[r - 1]
            else:
                out[r] = max(x + nxt[r - 1], nxt[r])
        return out

    def terms(self, observations: np.ndarray) -> tuple[np.ndarray, float]:
        """(phi (C, N, D_max + 1), constant): phi[c, t, r'] charged when c has r' left after stage t."""
        obs = np.asarray(observations, dtype=float)
        C, N = obs.shape
        dmax = int(max(self.problem.passengers)) if C else 0
        phi = np.zeros((C, N, dmax + 1))
        constant = 0.0
        for c in range(C):
            w = self.values[c]
            d = w.shape[1] - 1
            for t in range(N - 1):
                v = self.stage_value(c, t + 1, obs[c, t + 1])
                diff = v - w[t + 1]
                phi[c, t, : d + 1] = np.where(np.isfinite(diff), diff, 0.0)
            v0 = self.stage_value(c, 0, obs[c, 0])[d]
            constant += float(v0 - w[0, d])
        return phi, constant


# -- the inner (hindsight) problem ------------------------------------------------------------------
@dataclass
class InnerResult:
    value: float  # an upper bound on max (reward - penalty); equal to it when exact
    deployments: np.ndarray  # the best deployment set found (C, N)
    exact: bool
    nodes: int


def _carrier_dp(gain, status, phi, d: int) -> tuple[float, np.ndarray]:
    """Best sum of gains - penalties over one carrier's deployment sets of size d.

    gain (N,), status (N,) int: 0 free, 1 must deploy (gain already counted elsewhere), 2 may not;
    phi (N, d + 1). Returns (value, deployed (N,) bool); value -inf when infeasible. Plain Python
    floats: d is a handful of passengers, so numpy's per-call overhead would dominate.
    """
    n = len(gain)
    ninf = -math.inf
    best = [0.0] + [ninf] * d
    take = [[False] * (d + 1) for _ in range(n)]
    for t in range(n - 1, -1, -1):
        st = int(status[t])
        pt = phi[t]
        g = float(gain[t])
        new = [ninf] * (d + 1)
        if st != 1:
            new = [best[r] - pt[r] for r in range(d + 1)]
        if st != 2:
            row = take[t]
            for r in range(1, d + 1):
                v = g - pt[r - 1] + best[r - 1]
                if v > new[r]:
                    new[r] = v
                    row[r] = True
        best = new
    value = best[d]
    deployed = np.zeros(n, dtype=bool)
    if value > ninf:
        r = d
        for t in range(n):
            if r > 0 and take[t][r]:
                deployed[t] = True
                r -= 1
    return value, deployed


def penalised_hindsight(
    problem: Problem,
    observations: np.ndarray,
    phi: np.ndarray,
    *,
    node_budget: int = NODE_BUDGET,
    time_budget: float = TIME_BUDGET,
) -> InnerResult:
    """max over feasible deployment sets of reward - sum_c sum_t phi[c, t, r_c after t] (B&B, module doc)."""
    C, N = len(problem.carriers), problem.stages
    obs = np.asarray(observations, dtype=float)
    valid = np.asarray(problem.valid, dtype=bool) & ~np.isnan(obs)
    x = np.where(valid, obs, 0.0)
    adj = np.asarray(problem.conflicts.adjacency, dtype=bool)
    passengers = [int(p) for p in problem.passengers]
    has_conflict = adj.any(axis=1).reshape(C, N) & valid
    cpoints = sorted(((c, j) for c in range(C) for j in range(N) if has_conflict[c, j]), key=lambda p: -x[p])
    P = len(cpoints)
    pidx = [c * N + j for c, j in cpoints]
    pval = np.array([x[p] for p in cpoints]) if P else np.zeros(0)
    nbrs = [np.flatnonzero(adj[pidx[i], pidx]).tolist() for i in range(P)] if P else []
    status = np.where(valid, 0, 2).astype(np.int64).tolist()
    phis = [phi[c, :, : passengers[c] + 1].tolist() for c in range(C)]
    xs = x.tolist()

    def carrier_bound(c: int) -> tuple[float, np.ndarray]:
        """Carrier c's best completion: undecided conflict points at their raw value, chosen ones at 0
        (their reward is in chosen_value), skipped ones forbidden."""
        row = status[c]
        gain = [0.0 if row[j] == 1 else xs[c][j] for j in range(N)]
        return _carrier_dp(gain, row, phis[c], passengers[c])

    dp = [carrier_bound(c) for c in range(C)]
    if any(not math.isfinite(v) for v, _ in dp):
        raise PlanningError("passengers: more passengers than valid stages for some carrier") from None
    chosen: list[int] = []
    chosen_set: set[int] = set()
    k = [0] * P

    def chosen_value() -> float:
        return float(sum(pval[i] / (1 + k[i]) for i in chosen))

    # incumbent: the conflict-blind optimum, scored with its real conflicts
    greedy = np.stack([d for _, d in dp])
    gpen = sum(_path_penalty(greedy[c], phis[c], passengers[c]) for c in range(C))
    best = {"value": set_reward(x, greedy, adj) - gpen, "set": greedy.copy()}
    state = {"nodes": 0, "open": -math.inf, "exhausted": False}
    t0 = time.perf_counter()

    def dfs(i: int) -> None:
        state["nodes"] += 1
        bound = chosen_value() + sum(v for v, _ in dp)
        if not math.isfinite(bound) or bound <= best["value"] + 1e-12:
            return
        if (
            state["exhausted"]
            or state["nodes"] > node_budget
            or (state["nodes"] % 1024 == 0 and time.perf_counter() - t0 > time_budget)
        ):
            state["exhausted"] = True
            state["open"] = max(state["open"], bound)
            return
        if i == P:  # every conflict point decided: the DP completion is exact
            best["value"] = bound
            deployed = np.stack([d for _, d in dp])
            best["set"] = deployed
            return
        c, j = cpoints[i]
        saved = dp[c]
        # branch 1: deploy at this conflict point
        status[c][j] = 1
        dp[c] = carrier_bound(c)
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
        dp[c] = carrier_bound(c)
        dfs(i + 1)
        status[c][j] = 0
        dp[c] = saved

    dfs(0)
    exact = not state["exhausted"]
    value = best["value"] if exact else max(best["value"], state["open"])
    return InnerResult(float(value), np.asarray(best["set"], dtype=bool), exact, int(state["nodes"]))


def _path_penalty(deployed: np.ndarray, phi: list, d: int) -> float:
    """Penalty of one carrier's deployment stages: sum_t phi[t, r after t]."""
    r = d
    total = 0.0
    for t in range(deployed.size):
        r -= int(deployed[t])
        total += float(phi[t][r])
    return total


# -- the bound over trials --------------------------------------------------------------------------
@dataclass
class BoundResult:
    upper_bound: float  # mean over trials of the penalised hindsight value
    sem: float
    oracle: float  # mean of the plain hindsight oracle (zero penalty) on the same trials
    oracle_sem: float
    trials: int
    exact_trials: int  # inner problems solved to optimality (others use their valid node bound)
    values: list[float]
    oracle_values: list[float]
    seconds: float
    scale: float = 1.0

    def as_dict(self) -> dict:
        return {
            "upper_bound": self.upper_bound,
            "sem": self.sem,
            "ci95": [self.upper_bound - 1.96 * self.sem, self.upper_bound + 1.96 * self.sem],
            "oracle": self.oracle,
            "oracle_sem": self.oracle_sem,
            "trials": self.trials,
            "exact_trials": self.exact_trials,
            "penalty": "ssap",
            "penalty_scale": self.scale,
            "seconds": self.seconds,
        }


def trial_bound(problem: Problem, observations: np.ndarray, penalty: SSAPPenalty | None, **budget) -> float:
    """Penalised hindsight value of one trial (``penalty`` None: the hindsight oracle's reward)."""
    obs = check_observations(problem, observations)
    if penalty is None:
        return float(oracle_solve(problem, obs, **budget).reward)
    phi, constant = penalty.terms(obs)
    return penalised_hindsight(problem, obs, phi, **budget).value - constant


def upper_bound(
    problem: Problem,
    trials: list[np.ndarray] | int = 100,
    seed: int = 0,
    *,
    node_budget: int = NODE_BUDGET,
    time_budget: float = TIME_BUDGET,
    scale: float = 1.0,
) -> BoundResult:
    """The information-relaxation upper bound (SSAP penalty) and the plain oracle on the same trials.

    ``scale`` multiplies the penalty: any scale keeps its mean zero, so every scale gives a valid bound
    (0: the hindsight oracle's value, solved by the same search); choose it on other trials than the
    ones reported, or the choice itself biases the bound down."""
    check_seed(seed)
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not math.isfinite(scale):
        raise PlanningError(f"penalty_scale: must be a finite number, got {scale!r}") from None
    if isinstance(trials, int):
        if trials < 1:
            raise PlanningError(f"trials: must be >= 1, got {trials}") from None
        trials = sample_trials(problem, trials, seed)
    if not trials:
        raise PlanningError("trials: need at least one trial") from None
    start = time.perf_counter()
    penalty = SSAPPenalty.for_problem(problem)
    values, oracle_values, exact = [], [], 0
    for obs in trials:
        obs = check_observations(problem, obs)
        phi, constant = penalty.terms(obs)
        res = penalised_hindsight(
            problem, obs, scale * phi, node_budget=node_budget, time_budget=time_budget
        )
        values.append(res.value - scale * constant)
        exact += int(res.exact)
        orc = oracle_solve(problem, obs, node_budget=node_budget, time_budget=time_budget)
        oracle_values.append(float(orc.reward))
    ub, sem = mean_sem(values)
    om, osem = mean_sem(oracle_values)
    return BoundResult(
        float(ub),
        float(sem),
        float(om),
        float(osem),
        len(values),
        exact,
        values,
        oracle_values,
        time.perf_counter() - start,
        float(scale),
    )
