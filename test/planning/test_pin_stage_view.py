"""The stage view's threshold tables under a random horizon, pinned against discounted optimal stopping
written in the tests (pin_helpers): a constant hazard, per-stage hazards, decisions at later stages."""

from __future__ import annotations

import numpy as np
import pytest
from pin_helpers import discounted_stopping

from marsupial_deploy_ros.planning.evaluation import stage_state
from marsupial_deploy_ros.planning.priors import pmf
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.stage_view import StageView

PRIOR = pmf([1.0, 4.0, 9.0], [0.5, 0.3, 0.2])
STAGES = 5


def assert_discounted(view, problem, c, hazards):
    """Every row of carrier c's table at the view's stage against discounted stopping over the stages left."""
    j = view.stage
    later = list(range(j, STAGES))
    survival = [1.0 - hazards[min(s, len(hazards) - 1)] for s in later]
    survival[-1] = 1.0  # unused after the last stage
    supports = [tuple(map(list, PRIOR.support()))] * len(later)
    r_max = int(problem.passengers[c])
    value, threshold = discounted_stopping(supports, r_max, survival)
    left = len(later)
    for n in range(1, left + 1):
        k = left - n
        for r in range(1, min(r_max, n - 1) + 1):
            assert view.thresholds[c, n, r] == pytest.approx(threshold(k, r)), (c, j, n, r)
            assert view.values[c, n, r] == pytest.approx(value(k, r)), (c, j, n, r)


@pytest.mark.parametrize("hazard", [0.3, [0.1, 0.5, 0.2]])
@pytest.mark.parametrize("stage", [0, 2])
def test_random_horizon_tables_are_discounted_optimal_stopping(hazard, stage):
    problem = Problem.stationary(2, [2, 1], STAGES, PRIOR, hazard=hazard)
    obs = np.full((2, STAGES), 4.0)
    view = StageView.of(problem, stage_state(problem, obs, np.zeros((2, STAGES), dtype=bool), stage))
    hazards = [hazard] if isinstance(hazard, float) else hazard
    for c in range(2):
        assert_discounted(view, problem, c, hazards)
