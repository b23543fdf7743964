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


@pytest.mark.parametrize("hazard", [0.3, [1.0]])
def test_learning_tables_under_a_constant_hazard_are_the_predictives_discounted_tables(hazard):
    # A learning carrier's table is that of its posterior predictive over the stages left, discounted
    # by the constant survival 1 - h (h = 1: the mission surely ends after this stage).
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.horizon import horizon_from_spec
    from marsupial_deploy_ros.planning.learning import poisson_gamma
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    prior = poisson_gamma(8.0, 2.0)
    C, N = 2, 5
    horizon = horizon_from_spec(hazard)
    problem = Problem(("a", "b"), (2, 1), N, ((prior,) * N,) * C, Conflicts.none(C, N), horizons=horizon)
    obs = np.random.default_rng(3).poisson(4.0, (C, N)).astype(float)
    h = hazard if isinstance(hazard, float) else hazard[0]
    for j in (1, 3):
        view = StageView.of(problem, stage_state(problem, obs, np.zeros((C, N), dtype=bool), j))
        got = view.threshold_now()
        for c in range(C):
            n, r = N - j, int(problem.passengers[c])
            want = compute_thresholds(view.priors[c], n, r, survival=1.0 - h).table[n, r]
            assert got[c] == pytest.approx(want, rel=1e-9, abs=1e-12), (j, c)
