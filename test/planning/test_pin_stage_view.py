"""The stage view's threshold tables pinned against references computed apart from its caches:
discounted optimal stopping written in the tests (pin_helpers) under a random horizon, and the SSAP
tables (compute_thresholds) of posteriors formed from scratch for the warmed-up, on-demand and
prepared tables (prepare, prepared_entries), with the caches' limits and edges worked out by hand."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from pin_helpers import discounted_stopping

from marsupial_deploy_ros.planning.conflicts import Conflicts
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


def _learning_problem(horizons, valid=None, learning="carrier"):
    """Three carriers over 6 stages: two learning Dirichlet pmfs (one object each) and a fixed pmf."""
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import dirichlet

    a = dirichlet([0.0, 2.0, 5.0, 9.0], [1.0, 2.0, 1.5, 0.5])
    b = dirichlet([1.0, 3.0, 4.0, 8.0], [0.5, 1.0, 2.0, 1.0])
    N = 6
    priors = ((a,) * N, (b,) * N, (PRIOR,) * N)
    return Problem(("a", "b", "c"), (2, 3, 1), N, priors, Conflicts.none(3, N), valid, horizons, learning)


def _posterior_reference(view, problem, c, hazard):
    """compute_thresholds of carrier c's planning prior over its valid stages left (own prior: None)."""
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    j = view.stage
    n = int(view.valid[c, j:].sum())
    prior = view.priors[c] if view.priors[c] is not None else problem.priors[c][j]
    survival = None if hazard == 0.0 else 1.0 - hazard
    return compute_thresholds(prior, n, int(problem.passengers[c]), survival=survival), n


@pytest.mark.parametrize("stage", [1, 3])
def test_batched_posterior_tables_of_mixed_carriers_equal_each_ones_thresholds(stage):
    # Dirichlet posteriors are not warmed up: both learning carriers go through one batched recurrence
    # with their own passengers (2 and 3) and survival (known, then a constant hazard 0.2); the fixed
    # carrier after them keeps its own prior's table.
    from marsupial_deploy_ros.planning.horizon import Horizon

    hazards = (0.0, 0.2, 0.0)
    problem = _learning_problem(tuple(Horizon((h,)) for h in hazards))
    obs = np.array([[2, 5, 0, 9, 2, 5], [3, 8, 4, 1, 3, 3], [1, 4, 9, 1, 4, 9]], dtype=float)
    state = stage_state(problem, obs, np.zeros((3, 6), dtype=bool), stage)
    view = StageView.of(problem, state)
    assert view.priors[0] is not None and view.priors[1] is not None and view.priors[2] is None
    th, val = view.threshold_now(), view.value_now()  # the per-carrier look-up first (no arrays yet)
    for c in range(3):
        want, n = _posterior_reference(view, problem, c, hazards[c])
        r = int(problem.passengers[c])
        assert th[c] == pytest.approx(want.table[n, r], rel=1e-9, abs=1e-12), c
        assert val[c] == pytest.approx(want.values[n, r], rel=1e-9, abs=1e-12), c
        # the whole arrays: every reachable row and column, +inf / 0 beyond them
        np.testing.assert_allclose(
            view.values[c, 1 : n + 1, : r + 1], want.values[1:, :], rtol=1e-9, atol=1e-12
        )
        finite = np.isfinite(want.table[1:])
        got = view.thresholds[c, 1 : n + 1, : r + 1]
        assert np.array_equal(np.isfinite(got), finite) and np.array_equal(
            got == np.inf, want.table[1:] == np.inf
        )
        np.testing.assert_allclose(got[finite], want.table[1:][finite], rtol=1e-9, atol=1e-12)
        if c < 2:  # a posterior's table ends at the valid stages left (a fixed prior's serves every stage)
            assert np.all(view.thresholds[c, n + 1 :] == np.inf) and np.all(view.values[c, n + 1 :] == 0.0)
        assert np.all(view.thresholds[c, 0] == np.inf) and np.all(view.thresholds[c, :, r + 1 :] == np.inf)


def test_posterior_tables_outside_the_warm_up_and_cached_rows_are_recomputed():
    # Poisson-Gamma values far above what the prior expects: the posterior is not among the warmed-up
    # states, so it is computed on demand; a later decision with more valid stages left than the cached
    # table holds (a second schedule) computes the longer table, not a look-up past its rows.
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import poisson_gamma
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    prior = poisson_gamma(2.0, 1.0)
    N = 6
    problem = Problem(("a", "b"), (2, 2), N, ((prior,) * N,) * 2, Conflicts.none(2, N))
    obs = np.full((2, N), 40.0)
    gaps = np.array([True, False, True, False, False, True])  # later stages only (stage j stays valid)
    seen = []
    for j in (0, 2):
        one_more = gaps.copy()
        one_more[4] = True
        # the short table first, then one row longer (a cached table of n rows cannot serve n), then all
        for later in (gaps, one_more, np.ones(N, dtype=bool)):
            state = stage_state(problem, obs, np.zeros((2, N), dtype=bool), j)
            valid = state.valid.copy()
            valid[:, j + 1 :] = later[j + 1 :]
            state = type(state)(j, state.observed, valid, state.deployed, state.remaining)
            view = StageView.of(problem, state)
            th, val = view.threshold_now(), view.value_now()
            n = int(valid[0, j:].sum())
            seen.append(n)
            for c in range(2):
                want = compute_thresholds(view.priors[c], n, 2)
                assert th[c] == pytest.approx(want.table[n, 2], rel=1e-9), (j, n, c)
                assert val[c] == pytest.approx(want.values[n, 2], rel=1e-9), (j, n, c)
    assert seen == [3, 4, 6, 2, 3, 4]


def test_one_stage_problem_thresholds_and_values():
    # One stage: a carrier with a passenger is forced (r >= n = 1) and expects the prior's mean.
    problem = Problem.stationary(2, [1, 0], 1, PRIOR)
    view = StageView.of(problem, stage_state(problem, np.full((2, 1), 4.0), np.zeros((2, 1), dtype=bool), 0))
    assert view.forced.tolist() == [True, False] and view.allowed.tolist() == [True, False]
    assert view.thresholds.shape == (2, 2, 2)
    assert view.thresholds[0, 1, 1] == -np.inf and view.values[0, 1, 1] == pytest.approx(PRIOR.mean())
    assert view.threshold_now().tolist() == [-np.inf, np.inf] and view.value_now()[1] == 0.0


def test_a_carrier_with_no_valid_stage_left_has_no_table():
    # Per-stage priors (no shared table) and a schedule with nothing valid from the stage on: the
    # carrier's rows are all +inf thresholds and 0 values; the other carrier keeps its table.
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.priors import poisson
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    N = 4
    per_stage = tuple(poisson(float(j + 1)) for j in range(N))
    valid = np.ones((2, N), dtype=bool)
    valid[0, 2:] = False
    problem = Problem(("a", "b"), (1, 1), N, (per_stage, per_stage), Conflicts.none(2, N), valid)
    state = stage_state(problem, np.full((2, N), 2.0), np.zeros((2, N), dtype=bool), 2)
    view = StageView.of(problem, state)
    assert np.all(view.thresholds[0] == np.inf) and np.all(view.values[0] == 0.0)
    assert view.threshold_now()[0] == np.inf and view.value_now()[0] == 0.0 and not view.allowed[0]
    want = compute_thresholds(list(per_stage[2:]), 2, 1)
    assert view.thresholds[1, 2, 1] == pytest.approx(want.table[2, 1])
    assert view.values[1, 2, 1] == pytest.approx(want.values[2, 1])


def test_one_problem_decides_later_stages_under_per_stage_hazards():
    # The tables of a random horizon depend on the stage (per-stage hazards): deciding stage 0 first
    # and then stage 2 on the same problem gives stage 2 its own discounted tables, not stage 0's.
    hazards = [0.1, 0.5, 0.2]
    problem = Problem.stationary(2, [2, 1], STAGES, PRIOR, hazard=hazards)
    obs = np.full((2, STAGES), 4.0)
    for stage in (0, 2, 1):
        view = StageView.of(problem, stage_state(problem, obs, np.zeros((2, STAGES), dtype=bool), stage))
        for c in range(2):
            assert_discounted(view, problem, c, hazards)


def test_a_random_horizon_with_a_changed_schedule_gets_its_own_tables():
    # Under a random horizon the tables follow the schedule: after a view of the full schedule, a state
    # whose carrier 0 has lost stage 3 (a schedule with a gap) is discounted over its valid stages only,
    # the gap's two hazards in one factor.
    hazards = [0.1, 0.5, 0.2]
    problem = Problem.stationary(2, [2, 1], STAGES, PRIOR, hazard=hazards)
    obs = np.full((2, STAGES), 4.0)
    state = stage_state(problem, obs, np.zeros((2, STAGES), dtype=bool), 1)
    assert_discounted(StageView.of(problem, state), problem, 0, hazards)
    valid = state.valid.copy()
    valid[0, 3] = False
    view = StageView.of(problem, type(state)(1, state.observed, valid, state.deployed, state.remaining))
    h = [hazards[min(s, len(hazards) - 1)] for s in range(STAGES)]
    survival = [1 - h[1], (1 - h[2]) * (1 - h[3]), 1.0]  # carrier 0's valid stages 1, 2 and 4
    value, threshold = discounted_stopping([tuple(map(list, PRIOR.support()))] * 3, 2, survival)
    assert view.thresholds[0, 3, 1] == pytest.approx(threshold(0, 1))
    assert view.thresholds[0, 3, 2] == pytest.approx(threshold(0, 2))
    assert view.values[0, 3, 2] == pytest.approx(value(0, 2))
    assert view.values[0, 2, 1] == pytest.approx(value(1, 1))


@pytest.mark.parametrize(("short", "long", "payload"), [(2, 4, 2), (3, 4, 2), (2, 3, 3)])
def test_a_short_cached_posterior_table_is_not_served_after_a_warm_up(short, long, payload):
    # A Dirichlet learner's table is cached for `short` valid stages left; the same posterior is then
    # asked for `long` stages left in the decision that first warms up a Poisson-Gamma carrier (until
    # then skipped: a gap ahead under its hazard). The longer table is computed, not the short one
    # served (whatever the payload: a table's columns are not its rows).
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.horizon import Horizon
    from marsupial_deploy_ros.planning.learning import dirichlet, poisson_gamma
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    N, j = 6, 2
    d = dirichlet([0.0, 2.0, 5.0, 9.0], [1.0, 2.0, 1.5, 0.5])
    g = poisson_gamma(3.0, 1.0)
    horizons = (Horizon(), Horizon((0.2,)))
    problem = Problem(("d", "g"), (payload, 1), N, ((d,) * N, (g,) * N), Conflicts.none(2, N), None, horizons)
    obs = np.array([[2, 5, 0, 9, 2, 5], [3, 1, 4, 1, 5, 9]], dtype=float)
    state = stage_state(problem, obs, np.zeros((2, N), dtype=bool), j)
    first = state.valid.copy()
    first[0, j + short :] = False  # carrier d: `short` valid stages left
    first[1, 4] = False  # carrier g: a gap ahead, so no batched table for it yet
    view = StageView.of(problem, type(state)(j, state.observed, first, state.deployed, state.remaining))
    want = compute_thresholds(view.priors[0], short, payload)
    assert view.threshold_now()[0] == pytest.approx(want.table[short, min(payload, short)], rel=1e-9)
    later = state.valid.copy()
    later[0, j + long :] = False  # carrier d: `long` valid stages left; g: the whole schedule
    view = StageView.of(problem, type(state)(j, state.observed, later, state.deployed, state.remaining))
    th, val = view.threshold_now(), view.value_now()
    want = compute_thresholds(view.priors[0], long, payload)
    assert th[0] == pytest.approx(want.table[long, payload], rel=1e-9)
    assert val[0] == pytest.approx(want.values[long, payload], rel=1e-9)
    want = compute_thresholds(view.priors[1], 4, 1, survival=0.8)
    assert th[1] == pytest.approx(want.table[4, 1], rel=1e-9) and val[1] == pytest.approx(want.values[4, 1])


def test_a_learning_carrier_under_per_stage_hazards_is_discounted_stage_by_stage():
    # Per-stage hazards are not one constant survival: a learning carrier's table there is its
    # posterior predictive's over the stages left, each discounted by its own stage's survival.
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.horizon import Horizon
    from marsupial_deploy_ros.planning.learning import dirichlet
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    N, hazards = 6, (0.1, 0.5, 0.3, 0.05)
    d = dirichlet([0.0, 2.0, 5.0, 9.0], [1.0, 2.0, 1.5, 0.5])
    problem = Problem(("d",), (2,), N, ((d,) * N,), Conflicts.none(1, N), None, (Horizon(hazards),))
    obs = np.array([[2, 5, 0, 9, 2, 5]], dtype=float)
    for j in (0, 1, 2):
        view = StageView.of(problem, stage_state(problem, obs, np.zeros((1, N), dtype=bool), j))
        survival = [1.0 - hazards[min(s, len(hazards) - 1)] for s in range(j, N)]
        survival[-1] = 1.0  # unused after the last stage
        want = compute_thresholds(view.priors[0], N - j, 2, survival=survival)
        assert view.threshold_now()[0] == pytest.approx(want.table[N - j, 2], rel=1e-9), j
        assert view.value_now()[0] == pytest.approx(want.values[N - j, 2], rel=1e-9), j


def test_warmed_look_up_of_a_carrier_with_nothing_left():
    # Carriers learning Poisson-Gamma priors from their own values read the warmed-up tables by their
    # statistics; a carrier with no valid stage left has +inf to beat and expects 0, the others their
    # posterior's table entries.
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import poisson_gamma
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    N = 5
    a, b = poisson_gamma(6.0, 1.5), poisson_gamma(3.0, 1.0)
    problem = Problem(("a", "b"), (2, 1), N, ((a,) * N, (b,) * N), Conflicts.none(2, N))
    obs = np.array([[4, 3, 5, 4, 2], [2, 3, 1, 2, 4]], dtype=float)
    StageView.of(
        problem, stage_state(problem, obs, np.zeros((2, N), dtype=bool), 0)
    ).threshold_now()  # warm up
    for j in (1, 3):
        state = stage_state(problem, obs, np.zeros((2, N), dtype=bool), j)
        valid = state.valid.copy()
        valid[1, j:] = False  # b: nothing valid from stage j on
        state = type(state)(j, state.observed, valid, state.deployed, state.remaining)
        view = StageView.of(problem, state)
        assert problem.tables.warmed_entries(state, view.n, view.passengers) is not None
        th, val = view.threshold_now(), view.value_now()
        want = compute_thresholds(view.priors[0], N - j, 2)
        assert th[0] == pytest.approx(want.table[N - j, 2], rel=1e-9)
        assert val[0] == pytest.approx(want.values[N - j, 2], rel=1e-9)
        assert th[1] == np.inf and val[1] == 0.0


def test_counts_beyond_a_budget_limited_warm_up_are_looked_up_by_posterior(monkeypatch):
    # With a small warm-up budget only the first counts of values are warmed up; a decision after more
    # values than that (several counts beyond) reads its posterior's own table.
    from marsupial_deploy_ros.planning import stage_view as stage_view_module
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import poisson_gamma
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    monkeypatch.setattr(stage_view_module, "WARM_CELLS", 20_000)  # counts 1 to 3 of 8
    N = 8
    prior = poisson_gamma(6.0, 1.5)
    problem = Problem(("a",), (2,), N, ((prior,) * N,), Conflicts.none(1, N))
    obs = np.array([[4, 3, 5, 4, 2, 6, 3, 4]], dtype=float)
    for j in (0, 5, 6):
        view = StageView.of(problem, stage_state(problem, obs, np.zeros((1, N), dtype=bool), j))
        n = N - j
        want = compute_thresholds(view.priors[0], n, 2)
        assert view.threshold_now()[0] == pytest.approx(want.table[n, 2], rel=1e-9), j
        assert view.value_now()[0] == pytest.approx(want.values[n, 2], rel=1e-9), j


def test_ssap_deploy_on_python_booleans_and_integer_masks():
    # The SSAP test is a logical one whatever the masks' type: Python booleans give booleans, 0/1
    # integer masks the same decisions (a forced carrier whose value also beats the threshold deploys).
    from marsupial_deploy_ros.planning.stage_view import ssap_deploy

    assert ssap_deploy(5.0, 3.0, True, True) is True
    assert ssap_deploy(1.0, 3.0, True, True) is True and ssap_deploy(5.0, 3.0, True, False) is True
    assert ssap_deploy(1.0, 3.0, True, False) is False and ssap_deploy(5.0, 3.0, False, True) is False
    x = np.array([5.0, 1.0, 5.0, 1.0, 5.0, np.nan])
    th = np.full(6, 3.0)
    allowed = np.array([1, 1, 1, 1, 0, 1])
    forced = np.array([1, 1, 0, 0, 1, 0])
    assert ssap_deploy(x, th, allowed, forced).tolist() == [1, 1, 1, 0, 0, 0]


def test_entries_are_the_arrays_entries_at_every_stages_left_and_passengers():
    # entries reads [c, n[c], r[c]] of arrays(valid, stage, priors) for any n and r within the arrays,
    # without priors (the arrays' default) too: +inf and 0 beyond a carrier's payload or stages left.
    from marsupial_deploy_ros.planning.priors import poisson

    N = 4
    problem = Problem.stationary(2, [1, 3], N, [poisson(3.0), PRIOR])
    valid = np.ones((2, N), dtype=bool)
    valid[1, 2] = False
    for stage in (0, 1):
        table, values = problem.tables.arrays(valid, stage)
        for n in range(N + 1):
            for r in range(4):
                ns, rs = np.array([n, n]), np.array([r, r])
                th, val = problem.tables.entries(valid, stage, (), ns, rs)
                assert th.tolist() == table[[0, 1], ns, rs].tolist(), (stage, n, r)
                assert val.tolist() == values[[0, 1], ns, rs].tolist(), (stage, n, r)
                if r > 1:  # beyond carrier 0's payload
                    assert th[0] == np.inf and val[0] == 0.0


def test_warmed_look_up_beyond_a_warmed_table_is_the_arrays_entry_or_none():
    # The warmed-up look-up reads [c, n[c], r[c]] of the posterior tables: +inf and 0 for passengers
    # beyond a carrier's payload, and None (look the tables up by posterior) for more stages left than
    # the warmed table of that count of values holds.
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import poisson_gamma

    N = 6
    a, b = poisson_gamma(6.0, 1.5), poisson_gamma(3.0, 1.0)
    problem = Problem(("a", "b"), (2, 1), N, ((a,) * N, (b,) * N), Conflicts.none(2, N))
    obs = np.array([[4, 3, 5, 4, 2, 3], [2, 3, 1, 2, 4, 1]], dtype=float)
    state = stage_state(problem, obs, np.zeros((2, N), dtype=bool), 3)  # 4 values seen each
    view = StageView.of(problem, state)
    view.threshold_now()  # the first learning decision warms the tables up
    assert problem.tables.warmed_entries(state, view.n, view.passengers) is not None
    n, r = view.n, np.array([2, 2])  # b: one passenger more than its payload
    th, val = problem.tables.warmed_entries(state, n, r)
    want_th, want_val = problem.tables.entries(state.valid, 3, view.priors, n, r)
    assert th.tolist() == want_th.tolist() and val.tolist() == want_val.tolist()
    assert th[1] == np.inf and val[1] == 0.0 and np.isfinite(th[0]) and val[0] > 0
    assert problem.tables.warmed_entries(state, np.array([N, N]), view.passengers) is None


def test_carriers_of_one_team_posterior_share_its_table_computed_on_demand(monkeypatch):
    # Without a warm-up every posterior table is computed when asked, the carriers that need one in one
    # batch: carriers of one team posterior with the same passengers plan with one table (the same
    # thresholds, to the last bit), and a second look at the state reads the same numbers.
    from marsupial_deploy_ros.planning import stage_view as stage_view_module
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import poisson_gamma
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    monkeypatch.setattr(stage_view_module, "WARM_CELLS", 0)
    N = 6
    prior = poisson_gamma(8.0, 2.0)
    priors = ((prior,) * N,) * 3
    problem = Problem(("a", "b", "c"), (2, 2, 2), N, priors, Conflicts.none(3, N), learning="team")
    obs = np.random.default_rng(0).poisson(4.0, (3, N)).astype(float)
    for j in range(N - 1):
        state = stage_state(problem, obs, np.zeros((3, N), dtype=bool), j)
        view = StageView.of(problem, state)
        th, val = view.threshold_now(), view.value_now()
        assert th.tolist() == [th[0]] * 3 and val.tolist() == [val[0]] * 3, j
        again = StageView.of(problem, state)
        assert again.threshold_now().tolist() == th.tolist() and again.value_now().tolist() == val.tolist()
        want = compute_thresholds(view.priors[0], N - j, 2)
        assert th[0] == pytest.approx(want.table[N - j, 2], rel=1e-9), j
        assert val[0] == pytest.approx(want.values[N - j, 2], rel=1e-9), j


def test_the_first_count_beyond_a_budget_limited_warm_up_is_looked_up_by_posterior(monkeypatch):
    # Counts 1 to 3 warmed up: after exactly 4 values (stage 3) the warmed look-up has no table and
    # says so (None); the decision reads the posterior's own table.
    from marsupial_deploy_ros.planning import stage_view as stage_view_module
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import poisson_gamma
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    monkeypatch.setattr(stage_view_module, "WARM_CELLS", 20_000)
    N = 8
    prior = poisson_gamma(6.0, 1.5)
    problem = Problem(("a",), (2,), N, ((prior,) * N,), Conflicts.none(1, N))
    obs = np.array([[4, 3, 5, 4, 2, 6, 3, 4]], dtype=float)
    deployed = np.zeros((1, N), dtype=bool)
    StageView.of(problem, stage_state(problem, obs, deployed, 0)).threshold_now()  # warm up
    assert len(problem.tables._by_count[(id(prior), 2)]) == 4  # the prior and counts 1..3
    for j in (2, 3):
        state = stage_state(problem, obs, deployed, j)
        view = StageView.of(problem, state)
        assert (problem.tables.warmed_entries(state, view.n, view.passengers) is None) is (j == 3)
        want = compute_thresholds(view.priors[0], N - j, 2)
        assert view.threshold_now()[0] == pytest.approx(want.table[N - j, 2], rel=1e-9), j
        assert view.value_now()[0] == pytest.approx(want.values[N - j, 2], rel=1e-9), j


def test_joint_actions_are_refused_beyond_two_to_the_twentieth():
    from marsupial_deploy_ros.planning.errors import PlanningError
    from marsupial_deploy_ros.planning.stage_view import enumerate_actions

    free = np.arange(21)
    with pytest.raises(PlanningError) as err:
        enumerate_actions(np.zeros(21, dtype=bool), free, stage=4)
    want = "carriers: 21 carriers free to deploy at stage 4 give 2097152 joint actions (limit 1048576)"
    assert str(err.value) == want
    assert enumerate_actions(np.zeros(3, dtype=bool), np.arange(3), limit=8).shape == (8, 3)


def test_per_stage_priors_follow_the_schedule_even_when_equal():
    # A carrier with one prior object for every stage has one table whatever the schedule; a carrier
    # with per-stage priors (here equal ones, distinct objects) has the table of its valid stages left:
    # rows beyond them hold +inf. The decision is the same.
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.priors import poisson

    N = 5
    valid = np.ones((2, N), dtype=bool)
    valid[0, 1:3] = False  # carrier a: 3 valid stages from stage 0
    b = (poisson(2.0),) * N
    rows = {"one": ((poisson(3.0),) * N, b), "per stage": (tuple(poisson(3.0) for _ in range(N)), b)}
    views = {}
    for name, priors in rows.items():
        problem = Problem(("a", "b"), (2, 1), N, priors, Conflicts.none(2, N), valid)
        obs = np.full((2, N), 3.0)
        views[name] = StageView.of(problem, stage_state(problem, obs, np.zeros((2, N), dtype=bool), 0))
    one, per_stage = views["one"], views["per stage"]
    assert np.isfinite(one.thresholds[0, 4:, 1]).all()
    assert per_stage.thresholds[0, 4:, 1].tolist() == [np.inf, np.inf]
    assert per_stage.values[0, 4:, 1].tolist() == [0.0, 0.0]
    assert per_stage.thresholds[0, :4].tolist() == one.thresholds[0, :4].tolist()
    assert per_stage.threshold_now().tolist() == one.threshold_now().tolist()


def test_deploy_masks_on_python_scalars_are_booleans():
    from marsupial_deploy_ros.planning.stage_view import deploy_masks

    assert deploy_masks(True, 2, 2) == (True, True) and deploy_masks(True, 2, 3) == (True, False)
    allowed, forced = deploy_masks(True, 2, 2)
    assert allowed is True and forced is True
    assert deploy_masks(False, 2, 2)[1] is False and deploy_masks(True, 0, 0) == (False, False)


def test_posterior_priors_of_a_memoised_array_are_held():
    # The arrays memo keys on the priors' ids: the posterior predictives it was built for are held
    # while it lives, so no other object can take one of their ids.
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import poisson_gamma

    N = 4
    a = poisson_gamma(6.0, 1.5)
    problem = Problem(("a", "b"), (2, 1), N, ((a,) * N, (PRIOR,) * N), Conflicts.none(2, N))
    obs = np.full((2, N), 3.0)
    view = StageView.of(problem, stage_state(problem, obs, np.zeros((2, N), dtype=bool), 1))
    view.thresholds  # noqa: B018  (the arrays of the posterior)
    held = problem.tables._keep
    assert view.priors[0] is not None and any(p is view.priors[0] for p in held)


def test_a_learning_carrier_under_a_constant_hazard_with_a_schedule_gap_is_discounted_over_the_gap():
    # A constant hazard with a gap in the valid stages left: the survival between two valid stages
    # spans the gap ((1 - h) per stage), so the batched constant-survival tables do not apply.
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.horizon import horizon_from_spec
    from marsupial_deploy_ros.planning.learning import dirichlet

    N, h = 5, 0.3
    prior = dirichlet([1.0, 4.0, 9.0], [1.0, 1.0, 1.0])
    valid = np.ones((1, N), dtype=bool)
    valid[0, 3] = False  # valid stages 1, 2 and 4 from stage 1
    problem = Problem(("a",), (2,), N, ((prior,) * N,), Conflicts.none(1, N), valid, horizon_from_spec(h))
    obs = np.full((1, N), 4.0)
    view = StageView.of(problem, stage_state(problem, obs, np.zeros((1, N), dtype=bool), 1))
    supports = [tuple(map(list, view.priors[0].support()))] * 3
    value, threshold = discounted_stopping(supports, 2, [1 - h, (1 - h) ** 2, 1.0])
    assert view.threshold_now()[0] == pytest.approx(threshold(0, 2), rel=1e-9)
    assert view.value_now()[0] == pytest.approx(value(0, 2), rel=1e-9)


def test_enforce_raises_no_floating_point_warning():
    # The executed action (action & allowed) | forced, with carriers that may not deploy, under numpy's
    # strictest error state.
    from marsupial_deploy_ros.planning.priors import poisson

    N = 3
    valid = np.ones((3, N), dtype=bool)
    valid[1, 0] = False  # b may not deploy now
    problem = Problem.stationary(3, [1, 1, 0], N, poisson(2.0), valid=valid)
    view = StageView.of(problem, stage_state(problem, np.full((3, N), 2.0), np.zeros((3, N), dtype=bool), 0))
    with np.errstate(all="raise"):
        done = view.enforce(np.array([True, True, True]))
    assert done.dtype == bool and done.tolist() == [True, False, False]


def _prepared_problem():
    """Three carriers refitting a CMP prior (payloads 2, 1, 2; carrier b invalid at stage 2)."""
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import uncertain_from_spec

    C, N = 3, 4
    valid = np.ones((C, N), dtype=bool)
    valid[1, 2] = False
    prior = uncertain_from_spec({"family": "cmp_refit", "lam": 3.0, "nu": 0.9, "weight": 4.0})
    return Problem(("a", "b", "c"), (2, 1, 2), N, ((prior,) * N,) * C, Conflicts.none(C, N), valid)


def _assert_scratch_entries(problem, state, n, r, got, label=()):
    """``got`` (thresholds, values) are each carrier's SSAP entries at (n, r) of its posterior
    predictive computed from scratch."""
    from marsupial_deploy_ros.planning.learning import planning_priors
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    assert got is not None, label
    posts = planning_priors(problem, state)
    for c in range(len(problem.passengers)):
        want = compute_thresholds(posts[c], int(n[c]), int(problem.passengers[c]))
        assert got[0][c] == pytest.approx(want.table[n[c], r[c]], rel=1e-9), (*label, c)
        assert got[1][c] == pytest.approx(want.values[n[c], r[c]], rel=1e-9), (*label, c)


def test_prepared_entries_are_the_next_posteriors_ssap_entries(monkeypatch):
    # After preparing at stage 0, the decision at stage 1 reads each carrier's (threshold, value) at
    # (valid stages left, passengers left) from the prepared tables; they are the SSAP entries of the
    # posterior predictive computed from scratch. Carrier b (one passenger) has 2 valid stages left:
    # more than its payload, fewer than its prepared rows (3).
    import marsupial_deploy_ros.planning.learning as learning
    from marsupial_deploy_ros.planning.stage_view import stages_left

    monkeypatch.setattr(learning, "PREPARED_VALUES", 12)
    learning.forget_posteriors()
    problem = _prepared_problem()
    obs = np.array([[3.0, 2.0, 4.0, 1.0], [1.0, 3.0, 0.0, 2.0], [4.0, 4.0, 2.0, 5.0]])
    deployed = np.zeros((3, 4), dtype=bool)
    assert problem.tables.prepare(stage_state(problem, obs, deployed, 0)) > 0
    state = stage_state(problem, obs, deployed, 1)
    n, r = stages_left(state.valid)[:, 1], state.remaining
    assert n.tolist() == [3, 2, 3] and r.tolist() == [2, 1, 2]
    got = problem.tables.prepared_entries(state, n, r)
    _assert_scratch_entries(problem, state, n, r, got)
    # the same state with its observations as nested lists or as float32: the same entries
    for observed in (state.observed.tolist(), state.observed.astype(np.float32)):
        again = problem.tables.prepared_entries(replace(state, observed=observed), n, r)
        assert again is not None
        assert again[0].tolist() == got[0].tolist() and again[1].tolist() == got[1].tolist()
    # stages left beyond a carrier's prepared rows, or another value before the stage: not prepared
    assert problem.tables.prepared_entries(state, np.array([4, 2, 3]), r) is None
    assert problem.tables.prepared_entries(state, np.array([5, 2, 3]), r) is None
    other = obs.copy()
    other[2, 0] = 5.0
    assert problem.tables.prepared_entries(stage_state(problem, other, deployed, 1), n, r) is None
    # passengers beyond a carrier's payload (a's table: 4 rows, 3 columns) read +inf / 0
    beyond = problem.tables.prepared_entries(state, n, np.array([3, 1, 2]))
    assert beyond[0].tolist() == [np.inf, *got[0].tolist()[1:]]
    assert beyond[1].tolist() == [0.0, *got[1].tolist()[1:]]
    # a carrier with nothing left reads +inf / 0
    none_left = problem.tables.prepared_entries(state, np.array([0, 2, 3]), np.array([2, 0, 2]))
    assert none_left[0].tolist()[:2] == [np.inf, np.inf] and none_left[1].tolist()[:2] == [0.0, 0.0]


def test_every_prepared_value_reads_its_posteriors_entries(monkeypatch):
    # Preparing at stage 0 with the 12 likeliest next values of each of the three refitting carriers
    # (36 posteriors): at stage 1, whichever of those values each carrier sees (or none: NaN), the
    # prepared entries are the SSAP entries of the posteriors computed from scratch.
    import marsupial_deploy_ros.planning.learning as learning
    from marsupial_deploy_ros.planning.stage_view import stages_left

    monkeypatch.setattr(learning, "PREPARED_VALUES", 12)
    learning.forget_posteriors()
    problem = _prepared_problem()
    obs = np.array([[3.0, 0.0, 4.0, 1.0], [1.0, 0.0, 0.0, 2.0], [4.0, 0.0, 2.0, 5.0]])
    deployed = np.zeros((3, 4), dtype=bool)
    assert problem.tables.prepare(stage_state(problem, obs, deployed, 0)) == 36
    for k in range(13):
        x = obs.copy()
        x[:, 1] = [k, (k + 5) % 12, 11 - k] if k < 12 else [np.nan, 6.0, np.nan]
        state = stage_state(problem, x, deployed, 1)
        n, r = stages_left(state.valid)[:, 1], state.remaining
        got = problem.tables.prepared_entries(state, n, r)
        _assert_scratch_entries(problem, state, n, r, got, (k,))


def test_a_carrier_that_does_not_refit_leaves_nothing_ready(monkeypatch):
    # One carrier of three plans with a fixed prior: the refitting ones' posteriors are prepared
    # (12 values each), but the entries are not ready for the whole state: the decision at stage 1
    # reads the refitting carriers' prepared tables and the other one's own, each carrier's SSAP entry.
    import marsupial_deploy_ros.planning.learning as learning
    import marsupial_deploy_ros.planning.stage_view as stage_view
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.priors import poisson
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    monkeypatch.setattr(learning, "PREPARED_VALUES", 12)
    learning.forget_posteriors()
    refit = _prepared_problem().priors[0]
    fixed = (poisson(3.0),) * 4
    problem = Problem(("a", "b", "c"), (2, 1, 2), 4, (refit, fixed, refit), Conflicts.none(3, 4))
    obs = np.array([[3.0, 2.0, 4.0, 1.0], [1.0, 3.0, 0.0, 2.0], [4.0, 4.0, 2.0, 5.0]])
    deployed = np.zeros((3, 4), dtype=bool)
    assert problem.tables.prepare(stage_state(problem, obs, deployed, 0)) == 24
    view = StageView.of(problem, stage_state(problem, obs, deployed, 1))
    assert problem.tables.prepared_entries(view.state, view.n, view.passengers) is None
    batches, own = [], []  # the decision reads the refitting carriers' prepared tables: it computes
    real, real_own = stage_view.batch_thresholds, stage_view.compute_thresholds  # only b's own table
    monkeypatch.setattr(stage_view, "batch_thresholds", lambda *a, **k: batches.append(a) or real(*a, **k))
    monkeypatch.setattr(
        stage_view, "compute_thresholds", lambda *a, **k: own.append(a[0]) or real_own(*a, **k)
    )
    view.threshold_now()
    assert batches == [] and own == [fixed[0]]
    posts = learning.planning_priors(problem, view.state)
    assert posts[1] is None
    for c, prior in enumerate((posts[0], fixed[0], posts[2])):
        want = compute_thresholds(prior, 3, int(problem.passengers[c]))
        r = int(view.passengers[c])
        assert view.threshold_now()[c] == pytest.approx(want.table[3, r], rel=1e-9)
        assert view.value_now()[c] == pytest.approx(want.values[3, r], rel=1e-9)


def test_preparing_the_same_state_again_reuses_its_tables(monkeypatch):
    # A second preparation of the same state finds the last call's tables of the very same
    # posteriors: it computes none, and the prepared entries are the same numbers.
    import marsupial_deploy_ros.planning.learning as learning
    import marsupial_deploy_ros.planning.stage_view as stage_view
    from marsupial_deploy_ros.planning.stage_view import stages_left

    monkeypatch.setattr(learning, "PREPARED_VALUES", 12)
    learning.forget_posteriors()
    problem = _prepared_problem()
    obs = np.array([[3.0, 2.0, 4.0, 1.0], [1.0, 3.0, 0.0, 2.0], [4.0, 4.0, 2.0, 5.0]])
    deployed = np.zeros((3, 4), dtype=bool)
    now = stage_state(problem, obs, deployed, 0)
    state = stage_state(problem, obs, deployed, 1)
    n, r = stages_left(state.valid)[:, 1], state.remaining
    assert problem.tables.prepare(now) == 36
    first = problem.tables.prepared_entries(state, n, r)
    batches = []
    real = stage_view.batch_thresholds
    monkeypatch.setattr(stage_view, "batch_thresholds", lambda *a, **k: batches.append(a) or real(*a, **k))
    assert problem.tables.prepare(now) == 36
    assert batches == []
    again = problem.tables.prepared_entries(state, n, r)
    assert again[0].tolist() == first[0].tolist() and again[1].tolist() == first[1].tolist()


@pytest.mark.parametrize(("carriers", "sizes"), [(2, [2, 4, 2, 4]), (1, [1, 2, 3, 4, 1])])
def test_the_posterior_tables_kept_start_afresh_at_their_limit(monkeypatch, carriers, sizes):
    # At most _POSTERIOR_LIMIT posterior tables are kept (here 4): a batch that would pass it clears
    # them first (one new posterior state per carrier and stage), and the decisions after a clear
    # are each posterior's SSAP entries.
    import marsupial_deploy_ros.planning.stage_view as stage_view
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import dirichlet
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    monkeypatch.setattr(stage_view, "_POSTERIOR_LIMIT", 4)
    N = len(sizes)
    prior = dirichlet([1.0, 4.0, 9.0], [1.0, 1.0, 1.0])
    ids = ("a", "b")[:carriers]
    problem = Problem(ids, (2,) * carriers, N, ((prior,) * N,) * carriers, Conflicts.none(carriers, N))
    obs = np.array([[1.0, 4.0, 9.0, 4.0, 1.0], [9.0, 9.0, 1.0, 1.0, 4.0]])[:carriers, :N]
    deployed = np.zeros((carriers, N), dtype=bool)
    kept = []
    for j in range(N):
        view = StageView.of(problem, stage_state(problem, obs, deployed, j))
        got = view.threshold_now(), view.value_now()
        kept.append(len(problem.tables._posterior))
        for c in range(carriers):
            want = compute_thresholds(view.priors[c], N - j, 2)
            assert got[0][c] == pytest.approx(want.table[N - j, 2], rel=1e-9), (j, c)
            assert got[1][c] == pytest.approx(want.values[N - j, 2], rel=1e-9), (j, c)
    assert kept == sizes


def test_preparing_after_a_decision_tabulates_only_the_new_posteriors(monkeypatch):
    # The decision at stage 0 computed the tables of the three posteriors in force (more rows than
    # stage 1 needs): preparing then tabulates, in one batch, only the distinct (posterior state,
    # payload) of the prepared next values.
    import marsupial_deploy_ros.planning.learning as learning
    import marsupial_deploy_ros.planning.stage_view as stage_view

    monkeypatch.setattr(learning, "PREPARED_VALUES", 12)
    learning.forget_posteriors()
    problem = _prepared_problem()
    obs = np.array([[3.0, 2.0, 4.0, 1.0], [1.0, 3.0, 0.0, 2.0], [4.0, 4.0, 2.0, 5.0]])
    now = stage_state(problem, obs, np.zeros((3, 4), dtype=bool), 0)
    StageView.of(problem, now).threshold_now()
    ready = problem.tables.posteriors.prepare(now)
    payload = problem.passengers
    new = {(post.state, int(payload[c])) for c, options in ready.items() for _, post in options.values()}
    assert len(ready) == 3 and len(new) == 35  # carrier a after a 4 and carrier c after a 3: one state
    batches = []
    real = stage_view.batch_thresholds
    monkeypatch.setattr(
        stage_view, "batch_thresholds", lambda *a, **k: batches.append(len(a[0])) or real(*a, **k)
    )
    assert problem.tables.prepare(now) == 36
    assert batches == [35]


def test_warmed_entries_refuse_stages_left_of_another_length():
    # The warmed look-up reads one (n, r) per carrier: a shorter n is an error, not a shorter answer.
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import poisson_gamma

    N = 4
    a, b = poisson_gamma(6.0, 1.5), poisson_gamma(3.0, 1.0)
    problem = Problem(("a", "b"), (2, 1), N, ((a,) * N, (b,) * N), Conflicts.none(2, N))
    obs = np.array([[4.0, 3.0, 5.0, 4.0], [2.0, 3.0, 1.0, 2.0]])
    view = StageView.of(problem, stage_state(problem, obs, np.zeros((2, N), dtype=bool), 1))
    view.threshold_now()  # warm up
    assert problem.tables.warmed_entries(view.state, view.n, view.passengers) is not None
    with pytest.raises(ValueError):
        problem.tables.warmed_entries(view.state, view.n[:1], view.passengers[:1])


def test_kept_tables_a_row_short_for_a_longer_schedule_are_tabulated_again(monkeypatch):
    # One refitting carrier: prepared with 2 valid stages left at stage 1 (3 rows), then prepared
    # again for the same values with one more valid stage: the kept tables lack row 3, so they are
    # tabulated again, and the prepared entry at 3 stages left is the posterior's.
    import marsupial_deploy_ros.planning.learning as learning
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    monkeypatch.setattr(learning, "PREPARED_VALUES", 12)
    learning.forget_posteriors()
    N = 4
    valid = np.ones((1, N), dtype=bool)
    valid[0, 2] = False
    refit = _prepared_problem().priors[0]
    problem = Problem(("b",), (1,), N, (refit,), Conflicts.none(1, N), valid)
    obs = np.array([[1.0, 3.0, 0.0, 2.0]])
    deployed = np.zeros((1, N), dtype=bool)
    now = stage_state(problem, obs, deployed, 0)
    assert problem.tables.prepare(now) == 12
    longer = np.ones((1, N), dtype=bool)
    assert problem.tables.prepare(replace(now, valid=longer)) == 12
    later = replace(stage_state(problem, obs, deployed, 1), valid=longer)
    got = problem.tables.prepared_entries(later, np.array([3]), np.array([1]))
    assert got is not None
    want = compute_thresholds(learning.planning_priors(problem, later)[0], 3, 1)
    assert got[0][0] == pytest.approx(want.table[3, 1], rel=1e-9)
    assert got[1][0] == pytest.approx(want.values[3, 1], rel=1e-9)


def test_a_count_whose_cells_equal_the_budget_left_is_warmed_up(monkeypatch):
    # The warm-up's budget is inclusive: with WARM_CELLS exactly the estimate of count 1's cells
    # ((N + 2) x (R + 1) per sum of one value, plus the widest predictive's grid, mean + 10 sd + 40),
    # count 1 is warmed up and count 2 is not.
    import math

    from marsupial_deploy_ros.planning import stage_view as stage_view_module
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import poisson_gamma

    N, shape, rate = 6, 6.0, 1.5
    count_one = 6.0 / 1.5 + 6.0 * math.sqrt(6.0 * 2.5) / 1.5 + 10.0  # poisson_gamma_reach: 0..ceil(this)
    sums = math.ceil(count_one) + 1
    top, post_rate = shape + (sums - 1), rate + 1.0
    grid = top / post_rate + 10.0 * math.sqrt(top * (post_rate + 1.0)) / post_rate + 40.0
    cells = sums * ((N + 2) * 3 + grid)
    monkeypatch.setattr(stage_view_module, "WARM_CELLS", cells)
    prior = poisson_gamma(shape, rate)
    problem = Problem(("a",), (2,), N, ((prior,) * N,), Conflicts.none(1, N))
    obs = np.full((1, N), 3.0)
    StageView.of(problem, stage_state(problem, obs, np.zeros((1, N), dtype=bool), 0)).threshold_now()
    warmed = problem.tables._by_count[(id(prior), 2)]
    assert len(warmed) == 2 and warmed[1][0].shape == (sums, N + 1, 3)


def test_posterior_arrays_hold_no_rows_beyond_the_valid_stages_left():
    # A learning carrier's warmed-up posterior table after 3 values holds rows up to 3 stages left;
    # with stage 3 off the schedule the carrier has 2 valid stages left at stage 2: the arrays keep
    # rows 1..2 of it (the posterior's SSAP table) and hold +inf / 0 beyond.
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import poisson_gamma
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    N = 5
    prior = poisson_gamma(6.0, 1.5)
    valid = np.ones((1, N), dtype=bool)
    valid[0, 3] = False
    problem = Problem(("a",), (2,), N, ((prior,) * N,), Conflicts.none(1, N), valid)
    obs = np.array([[4.0, 3.0, 5.0, 4.0, 2.0]])
    deployed = np.zeros((1, N), dtype=bool)
    StageView.of(problem, stage_state(problem, obs, deployed, 0)).threshold_now()  # warm up
    view = StageView.of(problem, stage_state(problem, obs, deployed, 2))
    assert view.n.tolist() == [2]
    want = compute_thresholds(view.priors[0], 2, 2)
    np.testing.assert_allclose(view.thresholds[0, 1:3], want.table[1:3], rtol=1e-9)
    np.testing.assert_allclose(view.values[0, 1:3], want.values[1:3], rtol=1e-9)
    assert np.isinf(view.thresholds[0, 3:]).all() and (view.values[0, 3:] == 0.0).all()


def test_the_warm_up_covers_every_count_up_to_the_last_stage():
    # Within its budget the warm-up tabulates every count of values a carrier can have seen, the
    # last decision's (all N) included: each stage's decision is a warmed look-up, the posterior's
    # SSAP entry.
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import poisson_gamma
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    N = 4
    prior = poisson_gamma(6.0, 1.5)
    problem = Problem(("a",), (2,), N, ((prior,) * N,), Conflicts.none(1, N))
    obs = np.array([[4.0, 3.0, 5.0, 4.0]])
    deployed = np.zeros((1, N), dtype=bool)
    StageView.of(problem, stage_state(problem, obs, deployed, 0)).threshold_now()  # warm up
    assert len(problem.tables._by_count[(id(prior), 2)]) == N + 1  # the prior and counts 1..N
    for j in range(N):
        view = StageView.of(problem, stage_state(problem, obs, deployed, j))
        got = problem.tables.warmed_entries(view.state, view.n, view.passengers)
        assert got is not None, j
        want = compute_thresholds(view.priors[0], N - j, 2)
        assert got[0][0] == pytest.approx(want.table[N - j, 2], rel=1e-9), j
        assert got[1][0] == pytest.approx(want.values[N - j, 2], rel=1e-9), j


def test_a_sum_just_beyond_the_warmed_sums_is_looked_up_by_posterior():
    # After one value of a Poisson-Gamma(6, 1.5) prior the warm-up tabulates the sums 0..30
    # (mean 4 + 6 sd (sqrt(15) / 1.5) + 10 = 29.5, rounded up): a first value of 30 is a warmed
    # look-up, one of 31 is not (None), and both decisions are the posterior's SSAP entries.
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import poisson_gamma
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    N = 3
    prior = poisson_gamma(6.0, 1.5)
    problem = Problem(("a",), (2,), N, ((prior,) * N,), Conflicts.none(1, N))
    deployed = np.zeros((1, N), dtype=bool)
    StageView.of(problem, stage_state(problem, np.full((1, N), 4.0), deployed, 0)).threshold_now()  # warm up
    for value in (30.0, 31.0):
        view = StageView.of(problem, stage_state(problem, np.full((1, N), value), deployed, 0))
        warmed = problem.tables.warmed_entries(view.state, view.n, view.passengers)
        assert (warmed is None) is (value == 31.0)
        want = compute_thresholds(view.priors[0], N, 2)
        assert view.threshold_now()[0] == pytest.approx(want.table[N, 2], rel=1e-9), value
        assert view.value_now()[0] == pytest.approx(want.values[N, 2], rel=1e-9), value


def test_a_view_without_learning_or_without_a_state_plans_with_the_problems_priors():
    # StageView.priors: () without learning, and () for a view built without a state (nothing seen),
    # whose thresholds are then the prior's own SSAP table.
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import dirichlet
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    N = 3
    fixed = Problem.stationary(2, [2, 1], N, PRIOR)
    obs = np.full((2, N), 4.0)
    assert StageView.of(fixed, stage_state(fixed, obs, np.zeros((2, N), dtype=bool), 1)).priors == ()
    prior = dirichlet([1.0, 4.0, 9.0], [1.0, 1.0, 1.0])
    learning = Problem(("a",), (2,), N, ((prior,) * N,), Conflicts.none(1, N))
    state = stage_state(learning, obs[:1], np.zeros((1, N), dtype=bool), 0)
    seen = StageView.of(learning, state)
    blind = StageView(learning, 0, seen.valid, seen.stages_left, seen.passengers, seen.allowed, seen.forced)
    assert seen.priors[0] is not None and blind.priors == ()
    want = compute_thresholds(prior, N, 2)
    assert blind.threshold_now()[0] == pytest.approx(want.table[N, 2], rel=1e-12)
    assert blind.value_now()[0] == pytest.approx(want.values[N, 2], rel=1e-12)


@pytest.mark.parametrize("count", [300, 7])
def test_a_carrier_prepared_for_any_number_of_values_reads_its_prepared_tables(count, monkeypatch):
    # ThresholdTables.preparing keeps the by-value look-up when a table key was found for every
    # prepared value and the no-value case: count + 1 keys (300 + 1: compared as numbers, not as
    # objects; 7 + 1: an odd count of values)
    import marsupial_deploy_ros.planning.learning as learning
    from marsupial_deploy_ros.planning.evaluation import before_start
    from marsupial_deploy_ros.planning.learning import uncertain_from_spec

    monkeypatch.setattr(learning, "PREPARED_VALUES", count)
    learning.forget_posteriors()
    prior = uncertain_from_spec({"family": "cmp_refit", "lam": 400.0, "nu": 1.0, "weight": 4.0})
    problem = Problem(("a",), (1,), 2, ((prior, prior),), Conflicts.none(1, 2))
    ready = problem.tables.posteriors.prepare(before_start(problem))
    assert len(ready[0]) == count
    assert problem.tables.prepare(before_start(problem)) == count
    state = stage_state(problem, np.array([[float(next(iter(ready[0]))), 1.0]]), np.zeros((1, 2), bool), 0)
    view = StageView.of(problem, state)
    assert problem.tables.prepared_entries(state, view.n, view.passengers) is not None


def test_a_cached_posterior_table_too_short_for_a_preparation_is_prepared_again():
    # A posterior's table cached for fewer valid stages than the prepared decision can leave (here
    # one, from a schedule with one valid stage) is tabulated again, so the decision reads its
    # prepared table (the no-value one: the carrier's first point has no value).
    import marsupial_deploy_ros.planning.learning as learning
    from marsupial_deploy_ros.planning.evaluation import before_start
    from marsupial_deploy_ros.planning.learning import uncertain_from_spec

    learning.forget_posteriors()
    prior = uncertain_from_spec({"family": "cmp_refit", "lam": 3.0, "nu": 0.9, "weight": 4.0})
    problem = Problem(("a",), (1,), 4, ((prior,) * 4,), Conflicts.none(1, 4))
    short = np.array([[False, False, False, True]])
    problem.tables.entries(short, 3, (prior,), np.array([1]), np.array([1]))  # rows 0..1 cached
    assert problem.tables.prepare(before_start(problem)) > 0
    state = stage_state(problem, np.array([[np.nan, 1.0, 2.0, 3.0]]), np.zeros((1, 4), bool), 0)
    view = StageView.of(problem, state)
    assert view.n.tolist() == [3]
    assert problem.tables.prepared_entries(state, view.n, view.passengers) is not None
