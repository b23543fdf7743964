"""``learning: team`` with a refitted CMP: the posterior the carriers sharing a prior plan with is
chained stage to stage (the previous stage's conditioned on the stage's values of every sharing
carrier, its refit started from the previous fit) and is the fit of a refit from the start; the
decision waiting for one point is prepared for that point's likely values (``prepare_last``), and
every decision is the same with and without the chain's cache and the preparation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import marsupial_deploy_ros.planning.learning as learning
from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.evaluation import (
    before_start,
    decide_stage,
    prepare_last,
    prepare_stage,
    preparing_last,
    run_trial,
    stage_state,
)
from marsupial_deploy_ros.planning.learning import CMPRefit, PosteriorCache, uncertain_from_spec
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.priors import Poisson
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.stage_view import StageView

C, N = 4, 5
SPEC = {"family": "cmp_refit", "lam": 3.0, "nu": 0.9, "weight": 4.0}


def _problem(split: bool = False, learning_mode: str = "team") -> Problem:
    """Four carriers learning one prior together (``split``: carriers 0-1 one prior, 2 a fixed one,
    3 a prior of its own); carrier 1 invalid at stage 2, conflicts between 0 and 1."""
    shared = uncertain_from_spec(SPEC)
    rows = [(shared,) * N] * C
    if split:
        rows[2] = (Poisson(2.0),) * N
        rows[3] = (uncertain_from_spec({**SPEC, "lam": 5.0}),) * N
    valid = np.ones((C, N), dtype=bool)
    valid[1, 2] = False
    conflicts = Conflicts.from_overlaps([[(0, 1), (1, 1)], [(0, 3), (1, 4)]], C, N)
    return Problem(
        ("a", "b", "c", "d"), (2, 1, 2, 3), N, tuple(rows), conflicts, valid, learning=learning_mode
    )


def _missions(count: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        x = rng.poisson(rng.uniform(1.0, 6.0), (C, N)).astype(float)
        x[rng.random((C, N)) < 0.15] = np.nan
        out.append(x)
    return out


def _late(problem: Problem, obs: np.ndarray, deployed: np.ndarray, j: int, m: int):
    """The state of stage j while carrier m's point has not come (its value NaN, its schedule kept)."""
    early = obs.copy()
    early[m, j] = np.nan
    state = stage_state(problem, early, deployed, j)
    state.valid[m, j] = bool(np.asarray(problem.valid)[m, j])
    return state


def test_the_chained_team_posterior_is_the_refit_from_the_start_shared_by_its_carriers():
    """Along a mission the carriers sharing the prior hold one posterior object per stage, conditioned
    on all their values so far (``seen_values``), whose fit is that of a refit from the borrowed fit
    (within 1e-8), reached in fewer Newton steps over the missions."""
    learning.forget_posteriors()
    problem = _problem(split=True)
    warm = cold = 0
    for obs in _missions(4, 3):
        deployed = np.zeros((C, N), dtype=bool)
        for j in range(N):
            state = stage_state(problem, obs, deployed, j)
            got = StageView.of(problem, state).priors
            assert got[0] is got[1] and got[2] is None and got[3] is not got[0]
            for c in (0, 3):
                seen = learning.seen_values(problem, state, c)
                values, counts = np.unique(seen, return_counts=True)
                want = sorted(zip(values.tolist(), counts.tolist(), strict=True))
                assert list(got[c].observed) == want
                spec = SPEC if c == 0 else {**SPEC, "lam": 5.0}
                again = CMPRefit(spec["lam"], spec["nu"], spec["weight"], got[c].observed)
                assert got[c].fit.lam == pytest.approx(again.fit.lam, rel=1e-8)
                assert got[c].fit.nu == pytest.approx(again.fit.nu, rel=1e-8)
                if j > 0 and got[c].observed:
                    warm += got[c].iterations
                    cold += again.iterations
            deployed[:, j] = StageView.of(problem, state).ssap_action(state.values_now())
    assert warm < cold


def test_one_refit_a_stage_for_the_team(monkeypatch):
    learning.forget_posteriors()
    problem = _problem()
    refits = []
    real = learning.refit_cmp_counted
    monkeypatch.setattr(learning, "refit_cmp_counted", lambda *a: refits.append(a) or real(*a))
    obs = _missions(1, 5)[0]
    obs[:, 1] = np.nan  # a stage without a value: no refit
    deployed = np.zeros((C, N), dtype=bool)
    for j in range(N):
        refits.clear()
        state = stage_state(problem, obs, deployed, j)
        deployed[:, j] = decide_stage(problem, make_planner("ssap"), state)
        assert len(refits) == (0 if j == 1 else 1), j
        if j == 0:
            assert refits[0][3] is problem.priors[0][0].fit  # the start's fit is the warm start
        elif j > 1:
            prev = problem.tables.posteriors.priors(stage_state(problem, obs, deployed, j - 1))[0]
            assert refits[0][3] is prev.fit  # the previous stage's fit


@pytest.mark.parametrize("algorithm", ["ssap", "ssap_conflict", "rollout_ssap"])
@pytest.mark.parametrize("split", [False, True], ids=["shared", "split"])
def test_decisions_are_the_same_with_the_last_point_prepared_and_without(algorithm, split, monkeypatch):
    """A mission stepped with ``prepare_stage`` after each stage and ``prepare_last`` while one
    carrier's point (each in turn) is missing deploys as ``run_trial`` without preparing, and as a
    mission decided from a cache that chains nothing (every stage out of order, from scratch)."""
    monkeypatch.setattr(learning, "PREPARED_VALUES", 10)
    monkeypatch.setattr(learning, "PREPARED_MULTISETS", 12)  # some stages prepared, most not
    for i, obs in enumerate(_missions(3, 11)):
        learning.forget_posteriors()
        problem = _problem(split)
        want = run_trial(problem, make_planner(algorithm, seed=i), obs).deployments
        learning.forget_posteriors()
        problem = _problem(split)
        planner = make_planner(algorithm, seed=i)
        deployed = np.zeros((C, N), dtype=bool)
        prepare_stage(problem, planner, before_start(problem))
        for j in range(N):
            m = (i + j) % C
            prepared = prepare_last(problem, planner, _late(problem, obs, deployed, j, m), m)
            assert (prepared > 0) == (m < 2 or not split), (i, j, m)
            deployed[:, j] = decide_stage(problem, planner, stage_state(problem, obs, deployed, j))
            prepare_stage(problem, planner, stage_state(problem, obs, deployed, j))
        assert np.array_equal(deployed, want), (algorithm, i)
        learning.forget_posteriors()
        problem = _problem(split)
        planner = make_planner(algorithm, seed=i)
        scratch = np.zeros((C, N), dtype=bool)
        for j in range(N):
            problem.tables.posteriors._entries.clear()  # nothing to chain from: planning_priors
            scratch[:, j] = decide_stage(problem, planner, stage_state(problem, obs, scratch, j))
        assert np.array_equal(scratch, want), (algorithm, i)


def test_a_prepared_last_point_refits_nothing_and_its_tables_are_the_decisions(monkeypatch):
    monkeypatch.setattr(learning, "PREPARED_VALUES", 40)
    learning.forget_posteriors()
    problem = _problem()
    planner = make_planner("ssap")
    obs = _missions(1, 2)[0]
    obs[3, 2] = np.nan  # the missing point is invalid once: its posterior is prepared too
    deployed = np.zeros((C, N), dtype=bool)
    refits = []
    real = learning.refit_cmp_counted
    monkeypatch.setattr(learning, "refit_cmp_counted", lambda *a: refits.append(a) or real(*a))
    fresh = _problem()
    for j in range(N):
        prepared = prepare_last(problem, planner, _late(problem, obs, deployed, j, 3), 3)
        support = problem.tables.posteriors.priors(stage_state(problem, obs, deployed, j - 1))[3]
        likely = support.support()[0].size if j else problem.priors[3][0].support()[0].size
        assert prepared == min(40, likely) + 1  # each likely value and no value
        refits.clear()
        state = stage_state(problem, obs, deployed, j)
        view = StageView.of(problem, state)
        assert view.threshold_now() is not None
        assert refits == []  # the posterior and its table were prepared
        want = fresh.tables.arrays(state.valid, j, learning.planning_priors(fresh, state))[0]
        r = np.minimum(view.passengers, want.shape[2] - 1)
        np.testing.assert_allclose(view.threshold_now(), want[np.arange(C), view.n, r], rtol=1e-12)
        deployed[:, j] = decide_stage(problem, planner, state)


def test_a_prepared_last_point_whose_other_values_changed_is_not_used(monkeypatch):
    """The preparation holds for the values it saw: another value at the decision refits (the same
    posterior as without preparing); a stopped preparation keeps nothing."""
    monkeypatch.setattr(learning, "PREPARED_VALUES", 10)
    learning.forget_posteriors()
    problem = _problem()
    obs = np.full((C, N), 2.0)
    deployed = np.zeros((C, N), dtype=bool)
    late = _late(problem, obs, deployed, 0, 2)
    assert prepare_last(problem, make_planner("ssap"), late, 2) > 0
    obs[0, 0] = 3.0  # not the value the preparation saw
    refits = []
    real = learning.refit_cmp_counted
    monkeypatch.setattr(learning, "refit_cmp_counted", lambda *a: refits.append(a) or real(*a))
    got = problem.tables.posteriors.priors(stage_state(problem, obs, deployed, 0))[0]
    assert len(refits) == 1 and got.observed == ((2.0, 3), (3.0, 1))
    obs[1, 1] = 4.0
    assert prepare_last(problem, make_planner("ssap"), _late(problem, obs, deployed, 1, 2), 2) > 0
    obs[1, 1] = np.nan  # an invalid point where the preparation saw a value
    refits.clear()
    got = problem.tables.posteriors.priors(stage_state(problem, obs, deployed, 1))[0]
    assert len(refits) == 1 and got.observed == ((2.0, 6), (3.0, 1))
    steps = preparing_last(problem, make_planner("ssap"), _late(problem, obs, deployed, 2, 2), 2)
    next(steps)
    steps.close()
    assert problem.tables.posteriors._last is None  # the first one was used up, the second stopped


def test_only_shared_refitting_posteriors_prepare_a_last_point():
    obs = _missions(1, 4)[0]
    deployed = np.zeros((C, N), dtype=bool)
    pg_team = Problem(
        ("a", "b", "c", "d"),
        (1,) * C,
        N,
        ((learning.poisson_gamma(3.0, 1.0),) * N,) * C,
        Conflicts.none(C, N),
        learning="team",
    )
    for problem, missing in (
        (_problem(learning_mode="carrier"), range(C)),
        (_problem(split=True), (2, 3)),  # carrier 2 does not learn, carrier 3 learns alone
        (pg_team, range(C)),
    ):
        for m in missing:
            assert prepare_last(problem, make_planner("ssap"), _late(problem, obs, deployed, 0, m), m) == 0
    fixed = Poisson(2.0)
    shared = uncertain_from_spec(SPEC)
    rows = ((fixed,) * N, (fixed,) * N, (shared,) * N, (shared,) * N)  # two carriers share a fixed prior
    mixed = Problem(("a", "b", "c", "d"), (1,) * C, N, rows, Conflicts.none(C, N), learning="team")
    assert mixed.tables.posteriors.sharing(0) == (0, 1)
    assert mixed.tables.posteriors.prepare_last(_late(mixed, obs, deployed, 1, 0), 0) == {}
    assert len(mixed.tables.posteriors.prepare_last(_late(mixed, obs, deployed, 1, 3), 3)) > 0
    problem = _problem()
    cache = PosteriorCache(problem)
    late = _late(problem, obs, deployed, 0, 0)
    assert cache.prepare_last(dataclasses.replace(late, stage=N), 0) == {}  # no such stage
    assert cache.prepare_last(late, C) == {}  # no such carrier
    assert cache.sharing(0) == (0, 1, 2, 3)


def test_the_last_point_is_prepared_for_the_likeliest_values_only(monkeypatch):
    """``PREPARED_VALUES`` caps the values prepared: the likeliest of the posterior before the stage,
    each posterior the memo's object once a decision has used it; a value beyond them is refitted
    at the decision (the same posterior)."""
    monkeypatch.setattr(learning, "PREPARED_VALUES", 5)
    learning.forget_posteriors()
    problem = _problem()
    obs = np.full((C, N), 3.0)
    obs[0, 1] = 40.0  # no preparation covers it
    deployed = np.zeros((C, N), dtype=bool)
    cache = problem.tables.posteriors
    ready = cache.prepare_last(_late(problem, obs, deployed, 0, 3), 3)
    v, p = problem.priors[0][0].support()
    likeliest = sorted(v[np.argsort(-p, kind="stable")[:5]].tolist())
    assert sorted(k for k in ready if k is not None) == likeliest
    assert None in ready and ready[None][1].observed == ((3.0, 3),)
    used = cache.priors(stage_state(problem, obs, deployed, 0))[0]
    assert used is ready[3.0][1] and used.observed == ((3.0, 4),)
    again = cache.prepare_last(_late(problem, obs, deployed, 0, 3), 3)
    assert again[3.0][1] is used  # the memo's object
    ready = cache.prepare_last(_late(problem, obs, deployed, 1, 0), 0)
    assert 40.0 not in ready
    got = cache.priors(stage_state(problem, obs, deployed, 1))[0]
    assert got.observed == ((3.0, 7), (40.0, 1)) and got.fit.lam == pytest.approx(
        CMPRefit(SPEC["lam"], SPEC["nu"], SPEC["weight"], got.observed).fit.lam, rel=1e-8
    )


def test_a_last_point_alone_at_its_stage_and_a_value_the_update_does_not_take(monkeypatch):
    """No other value at the stage: the missing point's values only (no value: the posterior before);
    a value the refit cannot take among the others: nothing prepared, the decision's error as
    without preparing."""
    from marsupial_deploy_ros.planning.errors import PlanningError

    monkeypatch.setattr(learning, "PREPARED_VALUES", 4)
    learning.forget_posteriors()
    problem = _problem()
    obs = np.full((C, N), np.nan)
    obs[2, 0] = 5.0
    deployed = np.zeros((C, N), dtype=bool)
    ready = problem.tables.posteriors.prepare_last(_late(problem, obs, deployed, 0, 2), 2)
    assert len(ready) == 4 and None not in ready
    assert all(post.observed == ((value, 1),) for value, (_, post) in ready.items())
    obs[1, 0] = 2.5
    assert prepare_last(problem, make_planner("ssap"), _late(problem, obs, deployed, 0, 2), 2) == 0
    with pytest.raises(PlanningError, match="integer counts"):
        decide_stage(problem, make_planner("ssap"), stage_state(problem, obs, deployed, 0))
    obs[1, 0] = -1.0  # an integer, but below 0
    assert problem.tables.posteriors.prepare_last(_late(problem, obs, deployed, 0, 2), 2) == {}
    assert prepare_last(problem, make_planner("ssap"), _late(problem, obs, deployed, 0, 2), 2) == 0
    with pytest.raises(PlanningError, match="finite values >= 0"):
        decide_stage(problem, make_planner("ssap"), stage_state(problem, obs, deployed, 0))


def _multiset_probabilities(prior, size: int) -> dict[tuple, float]:
    """Every multiset of ``size`` independent values of ``prior`` with its probability, by brute force
    over the ordered draws."""
    import itertools

    v, p = prior.support()
    out: dict[tuple, float] = {}
    for draw in itertools.product(range(v.size), repeat=size):
        key = tuple(sorted(v[list(draw)].tolist()))
        out[key] = out.get(key, 0.0) + float(np.prod(p[list(draw)]))
    return out


@pytest.mark.parametrize("size", [1, 2, 3])
def test_likeliest_multisets_are_the_brute_force_ones(size):
    from marsupial_deploy_ros.planning.priors import DiscretePrior

    prior = DiscretePrior(np.arange(7.0), np.array([0.05, 0.3, 0.21, 0.16, 0.14, 0.1, 0.04]))
    every = _multiset_probabilities(prior, size)
    for count in (1, 5, 20):
        got = learning.likeliest_multisets(prior, size, count)
        assert len(got) == min(count, len(every)) and len(set(got)) == len(got)
        want = sorted(every.values(), reverse=True)[: len(got)]
        np.testing.assert_allclose(sorted((every[m] for m in got), reverse=True), want, rtol=1e-12)
    assert learning.likeliest_multisets(prior, 0, 5) == []
    assert learning.likeliest_multisets(prior, size, 0) == []
    assert learning.likeliest_multisets(DiscretePrior(np.array([4.0]), np.array([1.0])), size, 3) == [
        (4.0,) * size
    ]


def test_likeliest_multisets_draw_from_the_likeliest_values_within_the_candidates(monkeypatch):
    from marsupial_deploy_ros.planning.priors import DiscretePrior

    prior = DiscretePrior(np.arange(7.0), np.array([0.05, 0.3, 0.21, 0.16, 0.14, 0.1, 0.04]))
    monkeypatch.setattr(learning, "MULTISET_CANDIDATES", 10)  # pairs of the 4 likeliest values: 10
    got = learning.likeliest_multisets(prior, 2, 100)
    assert sorted(got) == sorted(_multisets_of((1.0, 2.0, 3.0, 4.0), 2))
    monkeypatch.setattr(learning, "MULTISET_CANDIDATES", 9)
    got = learning.likeliest_multisets(prior, 2, 100)
    assert sorted(got) == sorted(_multisets_of((1.0, 2.0, 3.0), 2))


def _multisets_of(values: tuple, size: int) -> list[tuple]:
    import itertools

    return [tuple(sorted(m)) for m in itertools.combinations_with_replacement(values, size)]


def test_a_stage_whose_values_were_prepared_refits_nothing(monkeypatch):
    """After a stage, the shared posterior is prepared for the likeliest multisets of the next stage's
    values of the carriers scheduled then; a stage whose values are among them takes that object and
    its tables (no refit, thresholds as from scratch); the others refit (``updates`` counts both)."""
    monkeypatch.setattr(learning, "PREPARED_MULTISETS", 30)
    learning.forget_posteriors()
    problem = _problem()
    planner = make_planner("ssap")
    obs = np.full((C, N), np.nan)
    deployed = np.zeros((C, N), dtype=bool)

    def take(j: int, ready: dict) -> None:
        """Stage j's values: the k-th likeliest prepared multiset (k = j), or unlikely ones at stage 3."""
        rows = [c for c in range(C) if problem.valid[c, j]]
        options = list(ready[("team", 0)])
        obs[rows, j] = (0.0, 9.0, 12.0, 1.0) if j == 3 else options[j][::-1]

    refits = []
    real = learning.refit_cmp_counted
    monkeypatch.setattr(learning, "refit_cmp_counted", lambda *a: refits.append(a) or real(*a))
    cache = problem.tables.posteriors
    ready = cache.prepare(before_start(problem))
    assert list(ready) == [("team", 0)] and all(len(m) == C for m in ready[("team", 0)])
    prepare_stage(problem, planner, before_start(problem))
    take(0, ready)
    fresh = _problem()
    for j in range(N):
        refits.clear()
        state = stage_state(problem, obs, deployed, j)
        view = StageView.of(problem, state)
        view.threshold_now()
        assert (refits == []) == (j != 3), j
        want = fresh.tables.arrays(state.valid, j, learning.planning_priors(fresh, state))[0]
        r = np.minimum(view.passengers, want.shape[2] - 1)
        np.testing.assert_allclose(view.threshold_now(), want[np.arange(C), view.n, r], rtol=1e-12)
        deployed[:, j] = decide_stage(problem, planner, state)
        if j + 1 < N:
            assert prepare_stage(problem, planner, state) == 30
            ready = cache.prepare(state)
            sizes = {len(m) for m in ready[("team", 0)]}
            assert sizes == {3 if j + 1 == 2 else 4}  # carrier 1 is not scheduled at stage 2
            take(j + 1, ready)
    assert cache.updates == [1, 4]


def test_a_hindsight_planner_and_a_problem_that_does_not_learn_prepare_no_last_point():
    obs = _missions(1, 6)[0]
    deployed = np.zeros((C, N), dtype=bool)
    problem = _problem()
    late = _late(problem, obs, deployed, 1, 0)
    assert prepare_last(problem, make_planner("oracle"), late, 0) == 0
    assert problem.tables.posteriors._last is None  # nothing prepared
    off = _problem(learning_mode="off")
    assert prepare_last(off, make_planner("ssap"), _late(off, obs, deployed, 1, 0), 0) == 0
    assert prepare_last(problem, make_planner("ssap"), late, 0) > 0
    assert problem.tables.posteriors._last is not None


def test_tables_are_prepared_for_the_carriers_whose_posterior_tables_are_cached(monkeypatch):
    """``ThresholdTables.prepare_last`` tabulates the prepared posteriors for the sharing carriers under
    a known or constant-hazard horizon; a carrier with per-stage hazards gets none (its decision
    computes its own); the decisions are those without preparing."""
    from marsupial_deploy_ros.planning.horizon import Horizon

    monkeypatch.setattr(learning, "PREPARED_VALUES", 6)
    known = _problem()
    horizons = (Horizon((0.0,)), Horizon((0.05, 0.1)), Horizon((0.1,)), Horizon((0.0,)))

    def make() -> Problem:
        return Problem(
            known.carriers,
            known.passengers,
            N,
            known.priors,
            known.conflicts,
            known.valid,
            horizons=horizons,
            learning="team",
        )

    obs = np.nan_to_num(_missions(1, 9)[0], nan=2.0)  # every point valid but carrier 1's at stage 2
    obs[1, 2] = np.nan
    learning.forget_posteriors()
    want = run_trial(make(), make_planner("ssap"), obs).deployments
    learning.forget_posteriors()
    problem = make()
    deployed = np.zeros((C, N), dtype=bool)
    for j in range(N):
        assert problem.tables.prepare_last(_late(problem, obs, deployed, j, 0), 0) == 7
        carriers = {key[1:] for key, (post, _) in problem.tables._prepared.items()}
        assert carriers == {(2, None), (2, 0.9), (3, None)}  # by passengers and survival: not carrier 1's
        deployed[:, j] = decide_stage(problem, make_planner("ssap"), stage_state(problem, obs, deployed, j))
    assert np.array_equal(deployed, want)


def test_a_posterior_table_cached_for_enough_stages_is_not_prepared_again(monkeypatch):
    """The decision reads (and caches) the prepared table of its posterior; preparing the same last
    point again tabulates the other likely values' tables only (``_todo_tables``: neither prepared nor
    cached with rows enough)."""
    monkeypatch.setattr(learning, "PREPARED_VALUES", 6)
    learning.forget_posteriors()
    problem = _problem()
    obs = np.nan_to_num(_missions(1, 9)[0], nan=2.0)
    deployed = np.zeros((C, N), dtype=bool)
    late = _late(problem, obs, deployed, 0, 0)
    obs[0, 0] = next(v for v in problem.tables.posteriors.prepare_last(late, 0) if v is not None)
    assert problem.tables.prepare_last(late, 0) == 7
    before = set(problem.tables._prepared)
    decide_stage(problem, make_planner("ssap"), stage_state(problem, obs, deployed, 0))
    used = before - set(problem.tables._prepared)
    assert used and used <= set(problem.tables._posterior)  # read by the decision, cached since
    assert problem.tables.prepare_last(late, 0) == 7
    assert not used & set(problem.tables._prepared)  # cached with rows enough: not tabulated again
    assert before - used <= set(problem.tables._prepared)
