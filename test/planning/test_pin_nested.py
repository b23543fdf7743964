"""rollout_nested pinned: how many nested futures a time budget buys (a clock that moves one second
per reading), and the first level's share of the work."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.evaluation import sample_trials, stage_state
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners import nested
from marsupial_deploy_ros.planning.priors import Pmf
from marsupial_deploy_ros.planning.problem import Problem

PRIOR = Pmf([0, 1, 2, 3, 5, 8], [0.1, 0.2, 0.3, 0.2, 0.15, 0.05])


class Ticks:
    """perf_counter for the nested module: 0, 1, 2, ... one second per reading."""

    def __init__(self):
        self.now = -1.0

    def perf_counter(self):
        self.now += 1.0
        return self.now


def conflicted():
    C, N = 3, 5
    overlaps = [[[0, 4], [1, 4], [2, 4]], [[0, 1], [1, 2]], [[1, 1], [2, 0]]]
    prob = Problem.stationary(C, 2, N, PRIOR, Conflicts.from_overlaps(overlaps, C, N))
    obs = sample_trials(prob, 1, seed=3)[0]
    return prob, stage_state(prob, obs, np.zeros((C, N), dtype=bool), 0)


@pytest.mark.parametrize(("budget", "used"), [(3.0, 3), (2.5, 3), (0.5, 1), (100.0, 6)])
def test_time_budget_buys_futures_until_the_clock_passes_it(monkeypatch, budget, used):
    """decide reads the clock once at the start (0); each nested future is followed by one reading
    (1, 2, ...): the futures stop at the first reading >= the budget, never past ``rollouts`` (6)."""
    monkeypatch.setattr(nested, "time", Ticks())
    prob, state = conflicted()
    planner = make_planner("rollout_nested", seed=0, iterations=6, inner=4, samples=8, time_budget=budget)
    planner.decide(prob, state)
    assert planner.last_info["rollouts"] == used
