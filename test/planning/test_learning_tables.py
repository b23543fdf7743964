"""Posterior threshold tables: the batched recurrence against compute_thresholds, the lazy Poisson-Gamma
support against the eager one, and the stage view's per-carrier look-up against its full arrays."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.evaluation import stage_state
from marsupial_deploy_ros.planning.learning import PoissonGamma, dirichlet, poisson_gamma, posterior_knots
from marsupial_deploy_ros.planning.priors import Pmf, Poisson
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.ssap import batch_thresholds, compute_thresholds, stoploss_knots
from marsupial_deploy_ros.planning.stage_view import StageView


def _close(table: np.ndarray, want: np.ndarray) -> None:
    assert np.array_equal(np.isinf(table), np.isinf(want)) and np.array_equal(table == np.inf, want == np.inf)
    finite = np.isfinite(want)
    np.testing.assert_allclose(table[finite], want[finite], rtol=1e-12, atol=1e-12)


PRIORS = [
    lambda: PoissonGamma(11.0, 3.0),
    lambda: PoissonGamma(0.7, 0.05),  # heavy tail: the grid falls back to the support
    lambda: dirichlet([1.0, 2.0, 5.0, 9.5], [1.0, 2.0, 3.0, 0.5]),  # support above 0
    lambda: Poisson(3.0),
    lambda: Pmf([0.0, 3.0, 4.0], [0.2, 0.5, 0.3]),
]


@pytest.mark.parametrize(("stages", "passengers"), [(0, 2), (1, 3), (2, 4), (9, 3), (12, 1)])
@pytest.mark.parametrize("hazard", [False, True])
def test_batch_thresholds_equal_compute_thresholds(stages, passengers, hazard):
    priors = [make() for make in PRIORS]
    survival = np.array([0.9, 0.97, 0.8, 1.0, 0.95]) if hazard else None
    table, values = batch_thresholds(posterior_knots(priors), stages, passengers, survival)
    assert table.shape == values.shape == (len(priors), stages + 1, passengers + 1)
    for c, prior in enumerate(priors):
        s = None if survival is None or survival[c] == 1.0 else float(survival[c])
        want = compute_thresholds(prior, stages, passengers, survival=s)
        _close(table[c], want.table)
        np.testing.assert_allclose(values[c], want.values, rtol=1e-12, atol=1e-12)


def test_lazy_poisson_gamma_support_is_the_eager_one():
    lazy = PoissonGamma(37.0, 9.0)
    assert "_values" not in lazy.__dict__
    knots = posterior_knots([lazy])[0]  # the grid, without building the support
    assert "_values" not in lazy.__dict__
    v, p = lazy.support()
    eager = PoissonGamma(37.0, 9.0)
    eager._build_support()
    assert np.array_equal(v, eager._values) and np.array_equal(p, eager._probs)
    exact = stoploss_knots(lazy)
    np.testing.assert_allclose(np.interp(exact[0], *knots), exact[1], rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("learning", ["carrier", "team"])
def test_stage_view_entries_equal_its_arrays(learning):
    prior = poisson_gamma(8.0, 2.0)
    C, N = 3, 7
    valid = np.ones((C, N), dtype=bool)
    valid[1, 2] = False
    problem = Problem(
        ("a", "b", "c"), (2, 3, 1), N, ((prior,) * N,) * C, Conflicts.none(C, N), valid, learning=learning
    )
    obs = np.random.default_rng(3).poisson(4.0, (C, N)).astype(float)
    deployed = np.zeros((C, N), dtype=bool)
    for j in range(N):
        state = stage_state(problem, obs, deployed, j)
        view = StageView.of(problem, state)
        th, val = view.threshold_now(), view.value_now()  # the per-carrier look-up
        again = StageView.of(problem, state)
        r = np.minimum(again.passengers, again.thresholds.shape[2] - 1)
        idx = (np.arange(C), again.n, r)
        assert np.array_equal(th, again.thresholds[idx]) and np.array_equal(val, again.values[idx])
        deployed[:, j] = view.ssap_action(state.values_now())


@pytest.mark.parametrize(("learning", "hazard"), [("carrier", 0.0), ("team", 0.05)])
def test_warmed_up_posterior_tables_equal_compute_thresholds(learning, hazard):
    from marsupial_deploy_ros.planning.horizon import Horizon

    prior = poisson_gamma(6.0, 1.5)
    C, N, R = 2, 6, 2
    problem = Problem(
        ("a", "b"),
        (R, R),
        N,
        ((prior,) * N,) * C,
        Conflicts.none(C, N),
        np.ones((C, N), dtype=bool),
        learning=learning,
        horizons=(Horizon((hazard,)),) * C,
    )
    obs = np.random.default_rng(1).poisson(4.0, (C, N)).astype(float)
    StageView.of(problem, stage_state(problem, obs, np.zeros((C, N), dtype=bool), 0)).threshold_now()
    cache = problem.tables._posterior
    assert len(cache) > 50  # the likely states of the mission, not only the ones seen
    survival = None if hazard == 0.0 else 1.0 - hazard
    for (state, passengers, surv), (table, values) in list(cache.items())[::17]:
        assert passengers == R and surv == survival
        want = compute_thresholds(PoissonGamma(state[1], state[2]), table.shape[0] - 1, R, survival=surv)
        _close(table, want.table)
        np.testing.assert_allclose(values, want.values, rtol=1e-12, atol=1e-12)
