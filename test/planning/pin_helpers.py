"""Independent references for the pinning tests: brute-force dynamic programs written from the model's
definition (thesis Sec. 3.2 and 4.2), sharing no code with the planners they check.

Imported by name (test/planning has no __init__.py).
"""

from __future__ import annotations

import itertools
from functools import cache

import numpy as np
import pytest

from marsupial_deploy_ros.planning.errors import PlanningError

BIG = "100000000000000000...0000000000000000000"  # 10**80 through planning.errors.brief
NEG = "-10000000000000000...0000000000000000000"  # -(10**80)


def message(call, *args, **kwargs) -> str:
    """The one-line PlanningError that call(*args, **kwargs) raises."""
    with pytest.raises(PlanningError) as info:
        call(*args, **kwargs)
    return str(info.value)


def single_carrier_dp(supports: list[tuple[list[float], list[float]]], passengers: int):
    """Optimal stopping of one carrier over its valid stages in order.

    supports[k] = (values, probs) of the k-th valid stage. Returns (value, threshold) with
    value(k, r) the optimal expected reward from valid stage k with r passengers, and
    threshold(k, r) = value(k + 1, r) - value(k + 1, r - 1): deploy at k iff x > threshold
    (or r >= stages left).
    """
    n = len(supports)

    @cache
    def value(k: int, r: int) -> float:
        if k >= n or r == 0:
            return 0.0
        vals, probs = supports[k]
        if r >= n - k:
            return float(np.dot(vals, probs)) + value(k + 1, r - 1)
        keep, take = value(k + 1, r), value(k + 1, r - 1)
        return float(sum(p * max(v + take, keep) for v, p in zip(vals, probs, strict=True)))

    def threshold(k: int, r: int) -> float:
        if r >= n - k:
            return -np.inf
        if r == 0:
            return np.inf
        return value(k + 1, r) - value(k + 1, r - 1)

    return value, threshold


def single_carrier_decisions(supports, passengers: int, observed: list[float]) -> list[bool]:
    """The optimal (SSAP) decisions of one carrier on observed values at its valid stages."""
    _, threshold = single_carrier_dp(supports, passengers)
    r, out = passengers, []
    for k, x in enumerate(observed):
        go = r > 0 and (r >= len(observed) - k or x > threshold(k, r))
        out.append(bool(go))
        r -= int(go)
    return out


def mission_reward(values: np.ndarray, deployed: np.ndarray, adjacency: np.ndarray) -> float:
    """sum over deployed points of x / (1 + k), k = other deployed points in conflict (plain loops)."""
    flat_d = np.asarray(deployed, dtype=bool).reshape(-1)
    flat_x = np.asarray(values, dtype=float).reshape(-1)
    total = 0.0
    for p in np.flatnonzero(flat_d):
        k = sum(1 for q in np.flatnonzero(flat_d) if q != p and adjacency[p, q])
        total += flat_x[p] / (1 + k)
    return total


class BayesOptimum:
    """Brute-force expectimax over every joint observation and feasible joint action (tiny instances).

    The state is the whole history (deployed points with their values); nothing is summarised, so
    it checks the exact planner's state compression too.
    """

    def __init__(self, problem) -> None:
        self.C, self.N = len(problem.carriers), problem.stages
        self.valid = np.asarray(problem.valid, dtype=bool)
        self.passengers = tuple(int(p) for p in problem.passengers)
        self.adj = np.asarray(problem.conflicts.adjacency, dtype=bool)
        self.supports = [
            [tuple(map(tuple, problem.priors[c][j].support())) if self.valid[c, j] else None
             for j in range(self.N)]
            for c in range(self.C)
        ]
        self._memo: dict = {}

    def _reward(self, history: tuple) -> float:
        total = 0.0
        for p, x in history:
            k = sum(1 for q, _ in history if q != p and self.adj[p, q])
            total += x / (1 + k)
        return total

    def actions(self, j: int, remaining: tuple[int, ...]) -> list[tuple[int, ...]]:
        forced, free = [], []
        for c in range(self.C):
            if not self.valid[c, j] or remaining[c] == 0:
                continue
            left = int(self.valid[c, j:].sum())
            (forced if remaining[c] >= left else free).append(c)
        return [
            tuple(sorted(forced + list(sub)))
            for size in range(len(free) + 1)
            for sub in itertools.combinations(free, size)
        ]

    def q(self, j: int, remaining: tuple[int, ...], history: tuple, x: dict[int, float]) -> dict:
        """Q(action) at stage j after observing x[c] for every valid carrier with passengers."""
        out = {}
        for act in self.actions(j, remaining):
            rem = list(remaining)
            hist = list(history)
            for c in act:
                rem[c] -= 1
                hist.append((c * self.N + j, x[c]))
            out[act] = self.value(j + 1, tuple(rem), tuple(sorted(hist)))
        return out

    def value(self, j: int, remaining: tuple[int, ...], history: tuple) -> float:
        if j >= self.N:
            return self._reward(history)
        key = (j, remaining, history)
        if key in self._memo:
            return self._memo[key]
        watch = [c for c in range(self.C) if self.valid[c, j] and remaining[c] > 0]
        total = 0.0
        for combo in itertools.product(*[range(len(self.supports[c][j][0])) for c in watch]):
            prob = 1.0
            x = {}
            for c, i in zip(watch, combo, strict=True):
                vals, probs = self.supports[c][j]
                prob *= probs[i]
                x[c] = vals[i]
            total += prob * max(self.q(j, remaining, history, x).values())
        self._memo[key] = total
        return total

    def initial_value(self) -> float:
        return self.value(0, self.passengers, ())


def discounted_stopping(supports, passengers, survival):
    """Optimal stopping with survival[k] = P(reach stage k + 1 | stage k reached), by plain recursion.

    Returns (value, threshold) over stage indices k: value(k, r) from stage k reached, threshold(k, r)
    the deploy threshold there."""
    n = len(supports)

    def value(k, r):
        if k >= n or r == 0:
            return 0.0
        vals, probs = supports[k]
        take = survival[k] * value(k + 1, r - 1)
        if r >= n - k:
            return float(np.dot(vals, probs)) + take
        keep = survival[k] * value(k + 1, r)
        return float(sum(p * max(v + take, keep) for v, p in zip(vals, probs, strict=True)))

    def threshold(k, r):
        return survival[k] * (value(k + 1, r) - value(k + 1, r - 1))

    return value, threshold


class SimulatedClock:
    """A clock for a rollout planner's time budget that moves only while futures are simulated:
    ``cost`` seconds per sampled future (patch ``perf_counter`` and ``simulate`` with it)."""

    def __init__(self, simulate, cost):
        self.now, self.cost, self._simulate = 0.0, cost, simulate

    def perf_counter(self):
        return self.now

    def simulate(self, ctx, actions, x, *args, **kwargs):
        self.now += self.cost * x.shape[0]
        return self._simulate(ctx, actions, x, *args, **kwargs)
