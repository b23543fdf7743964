"""The stage view's cached posteriors (``learning.PosteriorCache``) against ``planning_priors`` computed
from scratch: the same posterior at every stage of every mission, in mission order and out of it,
and the same one-line errors for values a prior cannot learn from."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import stage_state
from marsupial_deploy_ros.planning.learning import (
    PosteriorCache,
    dirichlet,
    normal_gamma,
    planning_priors,
    poisson_gamma,
    uncertain_from_spec,
)
from marsupial_deploy_ros.planning.priors import Poisson
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.stage_view import StageView

C, N = 3, 6


def _problem(rows: tuple, learning: str = "carrier") -> Problem:
    valid = np.ones((C, N), dtype=bool)
    valid[1, 2] = valid[2, 0] = False
    return Problem(("a", "b", "c"), (2, 1, 3), N, rows, Conflicts.none(C, N), valid, learning=learning)


def _uniform(prior) -> tuple:
    return ((prior,) * N,) * C


PG = poisson_gamma(3.5, 0.7)
CASES = {
    "poisson_gamma": lambda: _problem(_uniform(PG)),
    "poisson_gamma team": lambda: _problem(_uniform(PG), "team"),
    "poisson_gamma per carrier": lambda: _problem(
        ((PG,) * N, (poisson_gamma(8.0, 2.0),) * N, (poisson_gamma(1.0, 0.5),) * N)
    ),
    "poisson_gamma and a fixed prior": lambda: _problem(((PG,) * N, (Poisson(2.0),) * N, (PG,) * N)),
    "dirichlet": lambda: _problem(_uniform(dirichlet([0.0, 1.0, 3.0, 6.0], [0.5, 1.0, 1.0, 0.5]))),
    "normal_gamma": lambda: _problem(_uniform(normal_gamma(3.0, 4.0, 2.0))),
    "cmp_refit team": lambda: _problem(
        _uniform(uncertain_from_spec({"family": "cmp_refit", "lam": 3.0, "nu": 0.8, "weight": 4.0})), "team"
    ),
    "cmp_refit and a fixed prior": lambda: _problem(
        (
            (uncertain_from_spec({"family": "cmp_refit", "lam": 3.0, "nu": 0.8, "weight": 4.0}),) * N,
            (Poisson(2.0),) * N,
            (uncertain_from_spec({"family": "cmp_refit", "lam": 5.0, "nu": 1.2, "weight": 2.0}),) * N,
        )
    ),
}


def _missions(count: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        x = rng.poisson(rng.uniform(1.0, 6.0), (C, N)).astype(float)
        x[rng.random((C, N)) < 0.15] = np.nan  # invalid stages seen at decision time
        out.append(x)
    return out


def _states(problem: Problem, missions: list[np.ndarray]) -> list:
    states = []
    for obs in missions:
        deployed = np.zeros((C, N), dtype=bool)
        for j in range(N):
            state = stage_state(problem, obs, deployed, j)
            states.append(state)
            deployed[:, j] = StageView.of(problem, state).ssap_action(state.values_now())
    return states


def _same(got: tuple, want: tuple) -> None:
    assert len(got) == len(want)
    for g, w in zip(got, want, strict=True):
        assert (g is None) == (w is None)
        if w is not None:
            assert type(g) is type(w) and g.state == w.state


@pytest.mark.parametrize("case", sorted(CASES))
def test_cached_posteriors_equal_planning_priors(case):
    problem = CASES[case]()
    states = _states(problem, _missions(6, 11) * 2)  # every mission twice: the second time from the cache
    for state in states:
        view = StageView.of(problem, state)
        _same(view.priors, planning_priors(problem, state))
    # out of mission order (no previous stage cached): recomputed, still the same
    cold = PosteriorCache(problem)
    for state in states[::-1]:
        _same(cold.priors(state), planning_priors(problem, state))


def _hazard_on_b() -> Problem:
    """Carriers a and b learn the same prior with the same passengers; b's mission may end early."""
    from marsupial_deploy_ros.planning.horizon import Horizon

    known = CASES["poisson_gamma"]()
    valid = np.asarray(known.valid)
    horizons = (Horizon((0.0,)), Horizon((0.1,)), Horizon((0.0,)))
    conflicts = Conflicts.none(C, N)
    return Problem(known.carriers, (2, 2, 3), N, known.priors, conflicts, valid, horizons=horizons)


@pytest.mark.parametrize(
    "make",
    [CASES["poisson_gamma per carrier"], CASES["poisson_gamma"], _hazard_on_b],
    ids=["per carrier", "shared", "hazard on b"],
)
def test_cached_decisions_equal_uncached_ones(make):
    """The thresholds the stage view reads with cached posteriors (by their statistics from the
    warmed-up tables where it can) are those of the uncached posteriors' full arrays."""
    cached, fresh = make(), make()
    warmed = 0
    for state in _states(cached, _missions(5, 4)):
        view = StageView.of(cached, state)
        warmed += cached.tables.warmed_entries(state, view.n, view.passengers) is not None
        table, values = fresh.tables.arrays(state.valid, state.stage, planning_priors(fresh, state))
        r = np.minimum(view.passengers, table.shape[2] - 1)
        idx = (np.arange(C), view.n, r)
        assert np.array_equal(view.threshold_now(), table[idx])
        assert np.array_equal(view.value_now(), values[idx])
    if make is _hazard_on_b:
        assert warmed == 0  # b's random horizon is never read from a's warmed-up tables
    else:
        assert warmed > 20


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (2.5, "observed: a poisson_gamma prior learns from integer counts"),
        (-1.0, "observed: learning needs finite values >= 0"),
        (np.inf, "observed: learning needs finite values >= 0"),
    ],
)
def test_a_value_the_prior_cannot_learn_gives_planning_priors_error(value, message):
    problem = CASES["poisson_gamma"]()
    obs = np.full((C, N), 2.0)
    cache = PosteriorCache(problem)
    deployed = np.zeros((C, N), dtype=bool)
    for j in range(2):  # the stages before are cached: stage 2 is an update of stage 1's entry
        cache.priors(stage_state(problem, obs, deployed, j))
    obs[0, 2] = value
    state = stage_state(problem, obs, deployed, 2)
    with pytest.raises(PlanningError) as uncached:
        planning_priors(problem, state)
    with pytest.raises(PlanningError) as got:
        cache.priors(state)
    assert str(got.value) == str(uncached.value) == message


def test_a_cache_that_starts_afresh_keeps_the_posteriors(monkeypatch):
    import marsupial_deploy_ros.planning.learning as learning

    monkeypatch.setattr(learning, "CACHED_STATES", 3)
    problem = CASES["poisson_gamma"]()
    for state in _states(problem, _missions(4, 2)):
        _same(StageView.of(problem, state).priors, planning_priors(problem, state))
    assert len(problem.tables.posteriors._entries) <= 3


def test_cached_cmp_refits_start_from_the_previous_fit():
    """Along a mission each carrier's refit starts from its previous stage's fit: the fit of a refit from
    the borrowed fit (within tolerance), in fewer iterations over the missions."""
    from marsupial_deploy_ros.planning.learning import CMPRefit, forget_posteriors

    forget_posteriors()  # no refit of another test serves this one
    spec = {"family": "cmp_refit", "lam": 3.3, "nu": 0.9, "weight": 2.5}
    problem = _problem(_uniform(uncertain_from_spec(spec)))
    warm = cold = 0
    for state in _states(problem, _missions(3, 8)):
        if state.stage == 0:
            continue  # the first refit of a mission starts from the borrowed fit itself
        for post in StageView.of(problem, state).priors:
            if post.observed:
                again = CMPRefit(3.3, 0.9, 2.5, post.observed)  # from the borrowed fit
                assert post.fit.lam == pytest.approx(again.fit.lam, rel=1e-8)
                assert post.fit.nu == pytest.approx(again.fit.nu, rel=1e-8)
                warm += post.iterations
                cold += again.iterations
    assert warm < cold


def test_each_stage_of_a_poisson_gamma_mission_updates_the_previous_statistics(monkeypatch):
    """Along a mission with invalid stages (NaN) every stage's entry is the previous one's statistics
    plus the stage's valid values, never recomputed by ``planning_priors`` from the history: the
    statistics are the sums and counts of the valid values so far."""
    import marsupial_deploy_ros.planning.learning as learning

    problem = CASES["poisson_gamma"]()
    calls = []
    real = learning.planning_priors
    monkeypatch.setattr(learning, "planning_priors", lambda *a: calls.append(a) or real(*a))
    cache = PosteriorCache(problem)
    obs = np.array([[1.0, np.nan, 3.0, 0.0, 2.0, 5.0], [np.nan] * N, [2.0, 2.0, np.nan, np.nan, 4.0, 1.0]])
    deployed = np.zeros((C, N), dtype=bool)
    for j in range(N):
        state = stage_state(problem, obs, deployed, j)
        totals, counts = cache.stats(state)
        seen = state.observed[:, : j + 1]  # the schedule's invalid stages NaN too
        assert totals == np.nansum(seen, axis=1).tolist()
        assert counts == (~np.isnan(seen)).sum(axis=1).tolist()
    assert calls == []


def test_poisson_gamma_reach_with_a_mean_that_is_not_an_integer():
    """The sums a mission may see: 0 .. mean + sd-multiple + 10 of the predictive of the sum,
    NB(shape, rate / (rate + count)) (scipy), also when that mean is not a whole number."""
    import math

    from scipy import stats

    from marsupial_deploy_ros.planning.learning import poisson_gamma_reach

    prior = poisson_gamma(5.0, 2.0)
    for count in (1, 3):
        ref = stats.nbinom(5.0, 2.0 / (2.0 + count))  # mean 2.5, 7.5
        assert poisson_gamma_reach(prior, count) == range(math.ceil(ref.mean() + 6.0 * ref.std() + 10.0) + 1)


def test_the_stoploss_grid_holds_up_to_max_support_points():
    """The grid 0..K with K = ceil(mean + 10 sd + 40) of the widest predictive: at most MAX_SUPPORT
    points. NB(61974, 1/2) needs K = 65535 (65,536 points: taken); NB(61975, 1/2) K = 65536 (refused)."""
    import math

    from marsupial_deploy_ros.planning.learning import nb_stoploss_grid
    from marsupial_deploy_ros.planning.priors import MAX_SUPPORT

    for shape, top in ((61974.0, 65535), (61975.0, 65536)):  # mean shape, sd sqrt(2 shape) at rate 1
        assert math.ceil(shape + 10.0 * math.sqrt(2.0 * shape) + 40.0) == top
    grid = nb_stoploss_grid([61974.0], [1.0])
    assert grid is not None and grid[0].size == MAX_SUPPORT and grid[0][-1] == 65535.0
    assert nb_stoploss_grid([61975.0], [1.0]) is None


@pytest.mark.parametrize("case", ["poisson_gamma", "poisson_gamma per carrier"])
def test_observed_values_held_as_lists_are_read_as_the_array(case):
    """The Poisson-Gamma statistics read a state's observed values as a float64 array whatever holds
    them: a state with nested lists gives the posteriors and statistics of the same state with the
    array (each from a cache of its own, in mission order)."""
    import dataclasses

    problem = CASES[case]()
    arrays, lists = PosteriorCache(problem), PosteriorCache(problem)
    for state in _states(problem, _missions(2, 5)):
        listed = dataclasses.replace(state, observed=state.observed.tolist())
        _same(lists.priors(listed), arrays.priors(state))
        assert lists.stats(listed) == arrays.stats(state)
