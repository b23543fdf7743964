"""exact pinned against a brute-force expectimax over whole histories: its decisions and estimates at
every stage, its solver cache across problems and schedules, and its chunked stage value."""

from __future__ import annotations

import numpy as np
import pytest
from pin_helpers import BayesOptimum, single_carrier_dp

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials, stage_state
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners.exact import bayes_value, exact_value, solver_for
from marsupial_deploy_ros.planning.priors import Pmf, pmf
from marsupial_deploy_ros.planning.problem import Problem


def instance(seed, prior=None, valid=None, carriers=2, stages=4, passengers=2):
    rng = np.random.default_rng(seed)
    overlaps = []
    for _ in range(3):
        cs = rng.choice(carriers, 2, replace=False)
        overlaps.append([[int(c), int(rng.integers(stages))] for c in cs])
    prior = prior or pmf([0, 2, 5], [0.3, 0.4, 0.3])
    conflicts = Conflicts.from_overlaps(overlaps, carriers, stages)
    return Problem.stationary(carriers, passengers, stages, prior, conflicts, valid=valid)


def history(dep, obs, stages):
    return tuple(sorted((int(c * stages + s), float(obs[c, s])) for c, s in np.argwhere(dep)))


def check_trial(prob, planner, obs, bayes):
    """Every decision of ``planner`` is a Bayes-optimal action; its first estimate is that action's value."""
    dep = np.zeros(obs.shape, dtype=bool)
    n = prob.stages
    for j in range(n):
        state = stage_state(prob, obs, dep, j)
        act = np.asarray(planner.decide(prob, state), dtype=bool)
        x = {c: float(obs[c, j]) for c in range(prob.n_carriers) if state.valid[c, j]}
        q = bayes.q(j, tuple(int(r) for r in state.remaining), history(dep, obs, n), x)
        chosen = tuple(int(c) for c in np.flatnonzero(act))
        assert chosen in q, (j, chosen)
        assert q[chosen] == pytest.approx(max(q.values()), abs=1e-9), j
        if j == 0:  # later estimates leave out the rewards already settled
            assert planner.last_info["expected_reward"] == pytest.approx(q[chosen], abs=1e-9)
        dep[:, j] = act
    return dep


@pytest.mark.parametrize("seed", range(3))
def test_every_decision_is_bayes_optimal(seed):
    prob = instance(seed)
    bayes = BayesOptimum(prob)
    assert exact_value(prob) == pytest.approx(bayes.initial_value(), abs=1e-9)
    for t, obs in enumerate(sample_trials(prob, 3, seed=seed)):
        check_trial(prob, make_planner("exact", seed=t), obs, bayes)


def test_schedule_gaps_and_a_stalled_carrier():
    valid = np.ones((2, 4), dtype=bool)
    valid[0, 0] = False
    prob = instance(5, valid=valid)
    obs = sample_trials(prob, 1, seed=2)[0]
    obs[1, 1] = np.nan  # carrier 1 is not valid at stage 1 after all (not in the schedule)
    planner = make_planner("exact")
    res = run_trial(prob, planner, obs)
    assert not res.deployments[0, 0] and not res.deployments[1, 1]
    assert res.deployments.sum(axis=1).tolist() == [2, 2]
    # Against the brute force on the schedule the planner saw from stage 1 on.
    seen_valid = valid.copy()
    seen_valid[1, 1] = False
    seen = Problem(prob.carriers, prob.passengers, 4, prob.priors, prob.conflicts, seen_valid)
    assert exact_value(seen) == pytest.approx(BayesOptimum(seen).initial_value(), abs=1e-9)


def test_solver_cache_never_mixes_problems_or_schedules():
    # Same shape and schedule, different priors and conflicts: the second problem's decisions must be
    # its own optimum, not the first one's memo.
    first = instance(1, prior=pmf([0, 2, 5], [0.3, 0.4, 0.3]))
    second = instance(2, prior=pmf([1, 4, 6], [0.5, 0.25, 0.25]))
    run_trial(first, make_planner("exact"), sample_trials(first, 1, seed=0)[0])
    bayes = BayesOptimum(second)
    for t, obs in enumerate(sample_trials(second, 2, seed=4)):
        check_trial(second, make_planner("exact", seed=t), obs, bayes)
    # A different schedule of the same problem object gets its own solver too.
    gap = first.valid.copy()
    gap[0, 2] = False
    other = Problem(first.carriers, first.passengers, 4, first.priors, first.conflicts, gap)
    obs = sample_trials(other, 1, seed=3)[0]
    check_trial(other, make_planner("exact"), obs, BayesOptimum(other))


def test_max_support_truncates_to_the_most_probable_values():
    wide = pmf([0, 1, 3, 6, 9], [0.1, 0.3, 0.35, 0.2, 0.05])
    prob = instance(3, prior=wide)
    top3 = pmf([1, 3, 6], np.array([0.3, 0.35, 0.2]) / 0.85)
    truncated = instance(3, prior=top3)
    want = BayesOptimum(truncated).initial_value()
    assert exact_value(prob, max_support=3) == pytest.approx(want, abs=1e-9)
    assert exact_value(prob) == pytest.approx(BayesOptimum(prob).initial_value(), abs=1e-9)
    # the planner plays the whole support or refuses: a trial may show a value truncation leaves out
    obs = sample_trials(prob, 1, seed=1)[0]
    check_trial(prob, make_planner("exact", max_support=5), obs, BayesOptimum(prob))
    message = (
        r"^prior: \{'family': 'pmf', 'support': \[0\.0, 1\.0, 3\.0, 6\.0, 9\.0\], 'probs': "
        r"\[0\.1, 0\.3, 0\.35, 0\.2, 0\.05\]\} has 5 values \(carrier 0, stage 0\) and the exact "
        r"planner holds at most max_support=4; give a pmf of at most 4 values or a larger max_support$"
    )
    with pytest.raises(PlanningError, match=message):
        run_trial(prob, make_planner("exact", max_support=4), obs)


def test_chunked_stage_values_equal_the_unchunked_ones():
    prob = instance(4, carriers=3, stages=3, passengers=1)
    whole = solver_for(prob)
    chunked = solver_for(prob)
    chunked.max_cells = 1  # chunk over every observation axis
    assert chunked.initial_value() == pytest.approx(whole.initial_value(), abs=1e-12)
    assert whole.initial_value() == pytest.approx(BayesOptimum(prob).initial_value(), abs=1e-9)
    for key, value in whole._memo.items():
        np.testing.assert_allclose(chunked.value(*key), value, atol=1e-12)


def test_unknown_option_is_refused():
    known = "max_support, max_work, solve_progress"
    with pytest.raises(PlanningError, match=rf"^depth: unknown option for exact \(known: {known}\)$"):
        make_planner("exact", depth=3)


def test_a_support_without_mass_is_refused():
    from marsupial_deploy_ros.planning.planners.exact import truncate_support

    with pytest.raises(PlanningError, match=r"^prior\.support: empty support$"):
        truncate_support(np.array([1.0, 2.0]), np.array([0.0, 0.0]))
    v, p = truncate_support(np.array([3.0, 1.0, 2.0]), np.array([0.5, 0.0, 0.5]), 5)
    assert v.tolist() == [2.0, 3.0] and p.tolist() == [0.5, 0.5]


def _two_by_two(overlaps):
    """Two carriers, one passenger each, two stages, values 1 or 3 with probability 1/2."""
    return Problem.stationary(2, 1, 2, Pmf([1, 3], [0.5, 0.5]), Conflicts.from_overlaps(overlaps, 2, 2))


def test_size_counts_the_states_and_cells_of_a_tiny_expectimax():
    """The size walk's figures, counted by hand from the expectimax's definition: per reachable state,
    (value combinations of the still-active deployments) x (observation combinations) x (joint actions).

    Same-stage conflicts: stage 0 observes 2 x 2 values and has 4 actions (16 cells); after waiting,
    stage 1 forces both (4 cells); after any deployment the rest is one-carrier SSAP, which the memo
    folds into one empty state (1 cell). 3 states, 21 cells, 3 held.
    Cross-stage conflict (carrier 0 at stage 0 with carrier 1 at stage 1): stage 0 again 16 cells; if
    carrier 0 deployed, its value (2) stays active while carrier 1 observes (2) its forced stage (4
    cells); every other branch folds into the empty state (1 cell). 3 states, 21 cells, 1 + 1 + 2 held.
    """
    same = _two_by_two([[[0, 0], [1, 0]], [[0, 1], [1, 1]]])
    assert solver_for(same).size() == (3, 21.0, 3.0)
    cross = _two_by_two([[[0, 0], [1, 1]]])
    assert solver_for(cross).size() == (3, 21.0, 4.0)


def test_refusal_marks_the_limit_that_was_passed():
    """Passing the work limit stops the walk, so both figures are lower bounds ("+"); passing only the
    state limit gives the figures as counted."""
    prob = _two_by_two([[[0, 0], [1, 0]], [[0, 1], [1, 1]]])
    with pytest.raises(PlanningError) as err:
        solver_for(prob, max_work=20)
    assert "about 2.1e+01+ cell evaluations over 3+ states" in str(err.value)
    assert "(limits 2e+01 cells, 2000000 states)" in str(err.value)  # the default state limit, 2·10⁶
    solver = solver_for(prob)
    solver.max_states = 2
    with pytest.raises(PlanningError) as err:
        solver.check_size(max_work=1e9, fits="rollout_ssap")
    line = str(err.value)
    assert "+ cell" not in line
    assert "3 states (limits 1e+09 cells, 2 states); planners that fit: rollout_ssap" in line


def test_the_first_state_and_the_active_deployments_after_each_move():
    """start(): stage 0, every carrier's passengers, nothing active. after(items): the kept (point, k)
    of a move, by point. Carrier 0's stage 0 (point 0) conflicts with carrier 1's stage 1 (point 3):
    deploying point 0 alone keeps it active (point 3 can still deploy) with k = 0; deploying both
    carriers at stage 0 leaves carrier 1 no passenger for point 3, so point 0 is banked at once."""
    solver = solver_for(_two_by_two([[[0, 0], [1, 1]]]))
    assert solver.start() == (0, (1, 1), ())
    assert solver.initial_value() == pytest.approx(float(solver.value(0, (1, 1), ())))
    moves = solver._transitions(*solver.start())
    moves = {deploy: (rem, solver.after(items)) for deploy, rem, items in moves}
    assert moves == {(): ((1, 1), ()), (0,): ((0, 1), ((0, 0),)), (1,): ((1, 0), ()), (0, 1): ((0, 0), ())}
    items = [(3, 2, 1, True), (0, 1, 0, True), (2, 0, 2, False), (1, 4, 3, True)]
    assert solver.after(items) == ((0, 1), (1, 4), (3, 2))
    assert solver.after([(2, 0, 0, False)]) == ()


def test_the_solve_counts_the_cells_the_size_walk_estimated():
    """Progress is reported in the size walk's unit: a whole solve evaluates exactly its estimate."""
    for overlaps in ([[[0, 0], [1, 0]], [[0, 1], [1, 1]]], [[[0, 0], [1, 1]]]):
        solver = solver_for(_two_by_two(overlaps))
        solver.initial_value()
        assert solver.work == 21.0


def test_bayes_value_of_one_carrier_with_a_known_prior():
    """With a known prior (no posterior) bayes_value is plain optimal stopping (the brute-force
    program); a survival probability discounts every later stage; a policy is evaluated, not optimised."""
    vals, probs = [0.0, 1.0, 4.0], [0.5, 0.3, 0.2]
    prior = Pmf(vals, probs)
    for stages, passengers in ((4, 2), (5, 2), (5, 3), (3, 1)):
        value, _ = single_carrier_dp([(vals, probs)] * stages, passengers)
        assert bayes_value(prior, stages, passengers) == pytest.approx(value(0, passengers))
    coin = Pmf([1.0, 3.0], [0.5, 0.5])
    # two stages, one passenger: wait is worth survival * E[x] = 2 s; deploy x now
    assert bayes_value(coin, 2, 1) == pytest.approx(0.5 * 2 + 0.5 * 3)  # max(x, 2)
    assert bayes_value(coin, 2, 1, survival=0.5) == pytest.approx(0.5 * 1 + 0.5 * 3)  # max(x, 1)
    assert bayes_value(coin, 2, 1, survival=0.5, policy=lambda *a: False) == pytest.approx(1.0)
    # never deploying unless forced, two passengers over three stages: stage 0 waits, then both forced
    assert bayes_value(coin, 3, 2, survival=0.5, policy=lambda *a: False) == pytest.approx(0.5 * 2 + 0.25 * 2)


def test_bayes_value_deploys_at_most_once_per_stage():
    # More passengers than stages: every stage is forced and the passengers left at the end stay aboard.
    coin = Pmf([1.0, 3.0], [0.5, 0.5])
    assert bayes_value(coin, 2, 3) == pytest.approx(2 * 2.0)
    assert bayes_value(coin, 2, 3, survival=0.5) == pytest.approx(2.0 + 0.5 * 2.0)
    assert bayes_value(coin, 0, 1) == 0.0
    assert bayes_value(coin, 3, 0) == 0.0


def test_exact_constructor_takes_only_its_options():
    """Every init field is an option of the registry entry or set by the registry; last_info is a report."""
    import dataclasses

    from marsupial_deploy_ros.planning.planner import PLANNERS, load_planners

    load_planners()
    entry = PLANNERS["exact"]
    init = {f.name for f in dataclasses.fields(entry.cls) if f.init}
    assert "last_info" not in init
    assert not init - set(entry.options) - {"name", "seed", "time_budget", entry.iterations, *entry.fixed}


def test_solve_progress_starts_after_a_second_then_every_quarter_second(monkeypatch):
    from types import SimpleNamespace

    from marsupial_deploy_ros.planning.planners import exact

    times = iter([100.0, 100.5, 101.0, 101.1, 101.3, 101.4, 101.56])
    monkeypatch.setattr(exact, "time", SimpleNamespace(perf_counter=lambda: next(times)))
    seen = []
    solver = solver_for(Problem.stationary(1, 1, 2, pmf([0, 1], [0.5, 0.5])))
    solver.progress = lambda done, total: seen.append(done)
    for _ in range(7):
        solver._tell(1.0)
    # 100 starts the clock; 101.0 is a second in; 101.3 and 101.56 are a quarter second after a report
    assert seen == [3.0, 5.0, 7.0]


def test_solve_progress_whatever_the_clock_origin(monkeypatch):
    """perf_counter's origin is arbitrary: on a clock reading -10 at the start the first report still
    comes a second in, then every quarter second."""
    from types import SimpleNamespace

    from marsupial_deploy_ros.planning.planners import exact

    times = iter([-10.0, -9.5, -9.0, -8.9, -8.7, -8.6, -8.44])
    monkeypatch.setattr(exact, "time", SimpleNamespace(perf_counter=lambda: next(times)))
    seen = []
    solver = solver_for(Problem.stationary(1, 1, 2, pmf([0, 1], [0.5, 0.5])))
    solver.progress = lambda done, total: seen.append(done)
    for _ in range(7):
        solver._tell(1.0)
    assert seen == [3.0, 5.0, 7.0]


@pytest.mark.parametrize(
    "overlaps",
    [
        [[[0, 0], [1, 0], [1, 2]], [[0, 1], [1, 1]]],
        [[[0, 1], [1, 2]], [[1, 0], [0, 2]]],  # open deployments at stage 1 and of carrier 1
    ],
)
@pytest.mark.parametrize("N", [3, 4])
def test_q_after_every_history_equals_the_brute_force(N, overlaps):
    """Mid-trial Q values: the open deployments rebuilt from the history carry their k (one per
    deployed conflicting point) and their own value; each action's Q is the brute force's less the
    rewards settled. With four stages, a deployment whose last open neighbour was at the stage before
    is settled."""
    conf = Conflicts.from_overlaps(overlaps, 2, N)
    prob = Problem.stationary(2, [1, 2], N, pmf([1, 4], [0.5, 0.5]), conf)
    solver = solver_for(prob)
    bayes = BayesOptimum(prob)
    adj = np.asarray(conf.adjacency, dtype=bool)
    obs = np.array([[4.0, 1.0, 4.0, 1.0], [1.0, 4.0, 4.0, 4.0]])[:, :N]
    dep = np.zeros((2, N), dtype=bool)
    dep[0, 0] = dep[1, 0] = True
    if overlaps[0][0] == [0, 0]:
        assert solver.active_from_history(1, (0, 1), dep) == ((0, 1), (N, 1))
    for t in range(1, N):
        for mask in range(1 << (2 * t)):
            dep = np.zeros((2, N), dtype=bool)
            for c in range(2):
                for j in range(t):
                    dep[c, j] = bool(mask >> (c * t + j) & 1)
            remaining = np.asarray(prob.passengers) - dep.sum(axis=1)
            if np.any(remaining < 0) or np.any(remaining > N - t):
                continue
            rem = tuple(int(r) for r in remaining)
            active = solver.active_from_history(t, rem, dep)
            got = dict(solver.q_at(t, rem, active, obs))
            x = {c: float(obs[c, t]) for c in range(2) if rem[c] > 0}
            want = bayes.q(t, rem, history(dep, obs, N), x)
            # open: a deployed point with a conflicting point that can still deploy (stage >= t)
            open_points = {
                int(p)
                for p in np.flatnonzero(dep)
                if any(q % N >= t and rem[q // N] > 0 for q in np.flatnonzero(adj[p]))
            }
            assert {p for p, _ in active} == open_points
            settled = dep.reshape(-1).copy()
            settled[list(open_points)] = False
            # the settled points' reward with their final k (every conflicting point already decided)
            k = adj[np.ix_(settled, dep.reshape(-1))].sum(axis=1)
            banked = float((obs.reshape(-1)[settled] / (1 + k)).sum())
            assert set(got) == set(want)
            for act, q in want.items():
                assert got[act] == pytest.approx(q - banked, abs=1e-9), (t, mask, act)


@pytest.mark.parametrize("max_cells", [1, 2, 5, 9, 26, 27])
def test_stage_values_are_chunked_exactly_while_their_arrays_exceed_max_cells(monkeypatch, max_cells):
    # The chunking rule (memory): a stage value is split on its first unfixed observing carrier while
    # its Q arrays (active value axes x observation axes, a fixed observer's axis of length 1) would
    # hold more than max_cells cells, and never further. Three carriers seeing 3 values each: 27 cells
    # at the root, 9 with one observer fixed, 3 with two, 1 with all three.
    prob = instance(4, carriers=3, stages=3, passengers=1)
    whole = solver_for(prob)
    solver = solver_for(prob)
    solver.max_cells = max_cells
    calls = []
    inner = solver._q_arrays

    def spy(t, remaining, active, fixed=None):
        calls.append((t, remaining, active, dict(fixed or {})))
        return inner(t, remaining, active, fixed)

    monkeypatch.setattr(solver, "_q_arrays", spy)
    assert solver.initial_value() == pytest.approx(whole.initial_value(), abs=1e-12)
    support = len(solver.supports[0][0][0])
    assert support == 3
    chunked, peak = 0, 0
    for t, remaining, active, fixed in calls:
        obs = [c for c in range(3) if solver.valid[c, t] and remaining[c] > 0]
        act = int(np.prod([len(solver._vals(p)) for p, _ in active]))
        free = [c for c in obs if c not in fixed]
        assert set(fixed) <= set(obs)  # split on observation axes only
        cells = act * support ** len(free)
        peak = max(peak, cells)
        assert cells <= max_cells or not free  # small enough, or nothing left to split on
        if fixed:  # split because the array with its last split observer unfixed was too big
            chunked += 1
            assert cells * support > max_cells
    assert (chunked > 0) == (max_cells < 27)
    assert solver.peak_cells == peak


def test_the_planner_refuses_a_prior_wider_than_max_support_before_any_solve(monkeypatch):
    from marsupial_deploy_ros.planning.learning import dirichlet
    from marsupial_deploy_ros.planning.planners import exact
    from marsupial_deploy_ros.planning.priors import normal

    def no_solve(*args, **kwargs):
        raise AssertionError("solved")

    monkeypatch.setattr(exact, "cached_solver", no_solve)
    narrow, wide = pmf([0, 1], [0.5, 0.5]), pmf([0, 1, 2], [0.2, 0.3, 0.5])
    prob = Problem(("a", "b"), (1, 1), 2, ((narrow, narrow), (narrow, wide)), Conflicts.none(2, 2))
    message = (
        r"^prior: \{'family': 'pmf', 'support': \[0\.0, 1\.0, 2\.0\], 'probs': \[0\.2, 0\.3, 0\.5\]\} has 3 "
        r"values \(carrier b, stage 1\) and the exact planner holds at most max_support=2; give a pmf of "
        r"at most 2 values or a larger max_support$"
    )
    with pytest.raises(PlanningError, match=message):
        make_planner("exact", max_support=2).decide(prob, prob.initial_state(np.array([0.0, 0.0])))
    exact.check_playable(prob, 3)  # three values fit in three
    learns = Problem.stationary(1, 1, 2, dirichlet([1.0, 3.0, 6.0], [0.6, 0.8, 0.4]))
    with pytest.raises(PlanningError, match=r"'dirichlet'.* has 3 values \(carrier 0, stage 0\)"):
        make_planner("exact", max_support=2).decide(learns, learns.initial_state(np.array([1.0])))
    exact.check_playable(learns, 3)
    # a continuous prior has no support to count (solver_for refuses it); the stages after it are checked
    smooth = normal(3.0, 1.0)
    mixed = Problem(("a", "b"), (1, 1), 2, ((narrow, narrow), (smooth, wide)), Conflicts.none(2, 2))
    with pytest.raises(PlanningError, match=r"has 3 values \(carrier b, stage 1\) and the exact planner"):
        make_planner("exact", max_support=2).decide(mixed, mixed.initial_state(np.array([0.0, 0.0])))
    monkeypatch.undo()
    one = Problem.stationary(1, 1, 2, smooth)
    with pytest.raises(PlanningError, match=r"^prior: exact needs a discrete prior \(carrier 0, stage 0\)$"):
        make_planner("exact").decide(one, one.initial_state(np.array([1.0])))


def test_a_random_horizon_is_refused_before_any_solve(monkeypatch):
    from marsupial_deploy_ros.planning.planners import exact

    prob = Problem.stationary(2, 1, 3, pmf([0, 2], [0.5, 0.5]), hazard={"1": 0.1})
    message = r"^hazard: the exact solver needs known horizons \(a random one is not modelled\)$"
    with pytest.raises(PlanningError, match=message):
        exact_value(prob)
    with pytest.raises(PlanningError, match=message):
        solver_for(prob)

    def no_solve(*args, **kwargs):
        raise AssertionError("solved")

    monkeypatch.setattr(exact, "cached_solver", no_solve)
    with pytest.raises(PlanningError, match=message):
        make_planner("exact").decide(prob, prob.initial_state(np.array([0.0, 2.0])))
    exact.known_horizons(Problem.stationary(2, 1, 3, pmf([0, 2], [0.5, 0.5]), hazard={"1": 0.0}))


def test_many_stages_and_a_wide_max_support_are_compared_by_value():
    """Counts above 256 (distinct int objects): the size walk stops at the last of 300 stages, and a
    solver cached for max_support 300 is served again for another 300."""
    from marsupial_deploy_ros.planning.planners.exact import cached_solver

    prob = Problem.stationary(1, 1, 300, pmf([0, 2], [0.5, 0.5]))
    solver = solver_for(prob)
    assert solver.size() == (300, 300.0, 300.0)  # one state per stage: the carrier alone, by SSAP
    assert solver.initial_value() == pytest.approx(2.0)  # 2 unless all 300 values are 0 (2^-300)
    wide = cached_solver(prob, prob.valid, max_support=int("300"))
    assert cached_solver(prob, prob.valid, max_support=int("300")) is wide


# -- the joint actions: enumerate_actions' rows, in the solvers' tie-break order -----------------------
def main_actions(valid, passengers_left, stage):
    """The exact solvers' joint actions as they were written before they came from enumerate_actions:
    forced carriers always, the free ones by itertools.combinations (by size, then lexicographic)."""
    import itertools

    forced, free = [], []
    for c in range(valid.shape[0]):
        left = int(valid[c, stage:].sum())
        if valid[c, stage] and passengers_left[c] > 0:
            (forced if passengers_left[c] >= left else free).append(c)
    return [
        tuple(sorted(forced + list(sub)))
        for size in range(len(free) + 1)
        for sub in itertools.combinations(free, size)
    ]


def test_the_exact_solvers_actions_are_the_enumerations_rows_in_the_combinations_order():
    from marsupial_deploy_ros.planning.learning import PoissonGamma
    from marsupial_deploy_ros.planning.planners.exact import BayesSolver
    from marsupial_deploy_ros.planning.problem import StageState
    from marsupial_deploy_ros.planning.stage_view import StageView

    valid = np.array(
        [[True, True, True, True], [True, False, True, True], [False, True, True, False], [True] * 4]
    )
    prob = Problem.stationary(4, [2, 1, 1, 3], 4, pmf([0, 2], [0.5, 0.5]), Conflicts.none(4, 4), valid=valid)
    learns = Problem.stationary(4, [2, 1, 1, 3], 4, PoissonGamma(2.0, 1.0), Conflicts.none(4, 4), valid=valid)
    solvers = [solver_for(prob), BayesSolver(learns, max_support=4)]
    states = {  # (stage, passengers left): what the stage holds
        (0, (2, 1, 1, 3)): "free and forced (carrier 3: 3 passengers, 4 stages: free)",
        (1, (2, 1, 1, 3)): "carrier 3 forced, carrier 1 invalid",
        (1, (2, 0, 1, 1)): "free ones only",
        (2, (2, 1, 1, 2)): "every allowed one forced",
        (3, (0, 1, 0, 1)): "forced, the others empty or invalid",
        (2, (0, 0, 0, 0)): "nobody allowed",
    }
    seen = set()
    for t, rem in states:
        state = StageState(t, np.full((4, 4), np.nan), valid, np.zeros((4, 4), bool), np.array(rem))
        view = StageView.of(prob, state)
        rows = {tuple(np.flatnonzero(row).tolist()) for row in view.joint_actions()}
        for solver in solvers:
            acts = solver._actions(t, rem)
            assert set(acts) == rows and len(acts) == len(rows)
            assert acts == main_actions(valid, rem, t)  # the order ties are broken in
        assert solvers[0]._observers(t, rem) == np.flatnonzero(view.allowed).tolist()
        seen.add((bool(view.forced.any()), view.free.size > 0))
    assert seen == {(True, True), (True, False), (False, True), (False, False)}


def tie_heavy_instances():
    """Values 0 or 2 (or 0 or 4) with probability 1/2 each, or a sure 2, and conflicting points in
    disjoint pairs (k <= 1): every value, share and expectation is a dyadic rational, exact in
    floating point, so equally good actions tie exactly in the solver and in the brute force."""
    coin, coin4, sure = pmf([0, 2], [0.5, 0.5]), pmf([0, 4], [0.5, 0.5]), pmf([2], [1.0])

    def make(priors, passengers, stages, overlaps):
        rows = tuple((p,) * stages for p in priors)
        conflicts = Conflicts.from_overlaps(overlaps, len(priors), stages)
        return Problem(tuple(map(str, range(len(priors)))), np.array(passengers), stages, rows, conflicts)

    return [
        make([coin] * 3, [1, 1, 2], 3, [[[0, 0], [1, 0]], [[1, 1], [2, 1]], [[0, 2], [2, 2]]]),
        make([sure, coin, coin], [1, 1, 1], 2, [[[2, 0], [1, 0]], [[0, 0], [1, 1]], [[2, 1], [0, 1]]]),
        make([coin, coin, coin4, sure], [1] * 4, 2, [[[0, 0], [2, 0]], [[0, 1], [1, 0]]]),
    ]


def test_the_exact_policy_on_tie_heavy_instances_is_the_first_best_action_in_combinations_order():
    # The reference: the brute-force expectimax's first best action in the order the solvers had
    # (BayesOptimum's: by size, then lexicographic), on every observation matrix of the supports.
    import itertools

    ties = order_matters = 0
    for prob in tie_heavy_instances():
        C, N = prob.n_carriers, prob.stages
        bayes = BayesOptimum(prob)
        for values in itertools.product(*[bayes.supports[c][j][0] for c in range(C) for j in range(N)]):
            obs = np.array(values, dtype=float).reshape(C, N)
            dep = np.zeros((C, N), dtype=bool)
            rem = [int(r) for r in prob.passengers]
            for j in range(N):
                x = {c: float(obs[c, j]) for c in range(C) if rem[c] > 0}
                q = bayes.q(j, tuple(rem), history(dep, obs, N), x)
                best = max(q, key=q.get)  # the first of the best
                top = [a for a in q if q[a] == q[best]]
                ties += len(top) > 1
                order_matters += min(top, key=lambda a: sum(1 << c for c in a)) != best  # bit order's
                for c in best:
                    dep[c, j] = True
                    rem[c] -= 1
            got = run_trial(prob, make_planner("exact"), obs).deployments
            assert got.tolist() == dep.tolist(), values
    assert ties > 400 and order_matters >= 16  # the order decides some of these decisions


def test_exact_refuses_a_stage_beyond_the_joint_action_limit_in_its_own_words(monkeypatch):
    from marsupial_deploy_ros.planning import stage_view

    prob = Problem.stationary(
        3, 1, 2, pmf([1, 2], [0.5, 0.5]), Conflicts.from_overlaps([[[0, 0], [1, 0], [2, 0]]], 3, 2)
    )
    monkeypatch.setattr(stage_view, "MAX_JOINT_ACTIONS", 8)  # 3 free carriers at stage 0: 2^3 actions
    assert exact_value(prob) == pytest.approx(BayesOptimum(prob).initial_value(), abs=1e-12)
    monkeypatch.setattr(stage_view, "MAX_JOINT_ACTIONS", 7)
    want = (
        r"^exact: instance too large, carriers: 3 carriers free to deploy at stage 0 give 8 joint actions "
        r"\(limit 7\); planners that fit: ssap, .*rollout_ssap"
    )
    with pytest.raises(PlanningError, match=want):
        solver_for(prob)


def test_the_planners_that_fit_are_the_ones_that_play_the_refused_instance():
    """The refusal names only planners that play the instance it refuses: every listed one plays a
    trial of it; exact and exact_binned (both bounded by the size walk) are left out and refused on it
    the same way, at a stage of too many joint actions and at the work limit."""
    from marsupial_deploy_ros.planning.planner import load_planners

    wide = Problem.stationary(
        21, 1, 2, pmf([1.0], [1.0]), Conflicts.from_overlaps([[[c, 0] for c in range(21)]], 21, 2)
    )
    small = _two_by_two([[[0, 0], [1, 0]], [[0, 1], [1, 1]]])
    for prob, max_work in ((wide, 1e10), (small, 20.0)):
        with pytest.raises(PlanningError) as err:
            solver_for(prob, max_work=max_work)
        listed = str(err.value).split("; planners that fit: ")[1].split(", ")
        online = [n for n, e in load_planners().items() if hasattr(e.cls, "decide")]
        assert set(online) - set(listed) == {"exact", "exact_binned"} and set(listed) < set(online)
        obs = sample_trials(prob, 1, 0)[0]
        for name in listed:
            assert run_trial(prob, make_planner(name), obs).deployments.sum() == len(prob.carriers)
        refused = r"^exact: instance too large, .*; planners that fit: ssap, "
        for name in ("exact", "exact_binned"):
            with pytest.raises(PlanningError, match=refused):
                run_trial(prob, make_planner(name, max_work=max_work), obs)
