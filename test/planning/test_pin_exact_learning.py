"""exact with learning priors, pinned stage by stage: the planner's Q values on a trial's histories
against a brute force over whole histories that recomputes every posterior from all values seen,
the hyperprior solver's settling of the deployments still open, and its refusals."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials, stage_state
from marsupial_deploy_ros.planning.learning import UncertainPrior, dirichlet
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners.baselines import set_reward
from marsupial_deploy_ros.planning.planners.exact import BayesSolver
from marsupial_deploy_ros.planning.priors import Pmf
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.stage_view import deploy_masks, stages_left

PRIOR = dirichlet([1.0, 3.0, 6.0], [0.6, 0.8, 0.4])
COIN = dirichlet([1.0, 6.0], [0.7, 0.5])  # two values: brute forces over whole trials stay fast


def _problem(priors, N, passengers, overlaps, learning="carrier", valid=None):
    C = len(priors)
    conflicts = Conflicts.from_overlaps(overlaps, C, N) if overlaps else Conflicts.none(C, N)
    valid = np.ones((C, N), dtype=bool) if valid is None else valid
    ids = tuple(f"c{i}" for i in range(C))
    return Problem(
        ids, tuple(passengers), N, tuple((p,) * N for p in priors), conflicts, valid, learning=learning
    )


class Brute:
    """E[final mission reward] by enumeration of every later joint value and feasible joint action;
    a learning prior's predictive is its posterior on every value of the carriers sharing it."""

    def __init__(self, problem) -> None:
        self.p = problem
        self.C, self.N = problem.n_carriers, problem.stages
        self.valid = np.asarray(problem.valid, dtype=bool)
        self.adj = np.asarray(problem.conflicts.adjacency, dtype=bool)
        self.left = stages_left(self.valid)
        self.memo: dict = {}
        self.acts: dict = {}

    def predictive(self, c, observed, t):
        prior = self.p.priors[c][t]
        if not isinstance(prior, UncertainPrior) or self.p.learning == "off":
            return prior.support()
        rows = [d for d in range(self.C) if self.p.priors[d][0] is prior]
        x = observed[rows, :t].reshape(-1)
        return prior.posterior(x[~np.isnan(x)]).support()

    def actions(self, t, remaining):
        key = (t, tuple(int(r) for r in remaining))
        if key not in self.acts:
            allowed, forced = deploy_masks(self.valid[:, t], np.asarray(remaining), self.left[:, t])
            free = np.flatnonzero(allowed & ~forced).tolist()
            self.acts[key] = []
            for size in range(len(free) + 1):
                for sub in itertools.combinations(free, size):
                    act = forced.copy()
                    act[list(sub)] = True
                    self.acts[key].append(act)
        return self.acts[key]

    def q(self, t, observed, deployed, remaining):
        """{deploying carriers: E[final reward]} at stage t, the values up to stage t in ``observed``."""
        out = {}
        for act in self.actions(t, remaining):
            dep = deployed.copy()
            dep[:, t] = act
            out[tuple(np.flatnonzero(act).tolist())] = self.walk(
                t + 1, observed, dep, np.asarray(remaining) - act
            )
        return out

    def walk(self, t, observed, deployed, remaining):
        if t == self.N:
            return set_reward(observed, deployed, self.adj)
        key = (t, observed[:, :t].tobytes(), deployed.tobytes(), tuple(remaining))
        if key not in self.memo:
            self.memo[key] = self._walk(t, observed, deployed, remaining)
        return self.memo[key]

    def _walk(self, t, observed, deployed, remaining):
        cs = [c for c in range(self.C) if self.valid[c, t]]
        sups = [self.predictive(c, observed, t) for c in cs]
        total = 0.0
        for combo in itertools.product(*(range(len(v)) for v, _ in sups)):
            obs = observed.copy()
            prob = 1.0
            for c, (v, p), i in zip(cs, sups, combo, strict=True):
                obs[c, t], prob = v[i], prob * p[i]
            total += prob * max(self.q(t, obs, deployed, remaining).values())
        return total


def _settled(problem, observed, deployed, t, remaining):
    """Reward of the deployments before t with no conflicting point that can still deploy (k final)."""
    N = problem.stages
    adj = np.asarray(problem.conflicts.adjacency, dtype=bool)
    valid = np.asarray(problem.valid, dtype=bool)
    flat = deployed.reshape(-1)
    total = 0.0
    for p in np.flatnonzero(flat):
        nbrs = np.flatnonzero(adj[p])
        if any(q % N >= t and valid[q // N, q % N] and remaining[q // N] > 0 for q in nbrs):
            continue
        total += observed.reshape(-1)[p] / (1 + int(flat[nbrs].sum()))
    return total


@pytest.mark.parametrize(
    ("priors", "passengers", "overlaps", "learning", "seed"),
    [
        # two carriers sharing one world; a cross-stage overlap keeps a deployment open
        ([COIN, COIN], [1, 2], [((0, 0), (1, 2)), ((0, 1), (1, 1))], "team", 0),
        ([COIN, COIN], [1, 2], [((0, 0), (1, 2)), ((0, 1), (1, 1))], "carrier", 3),
        # a learning carrier next to a carrier with a fixed prior (its own per-stage priors)
        ([COIN, Pmf([0.0, 4.0], [0.5, 0.5])], [2, 1], [((0, 0), (1, 1)), ((0, 2), (1, 2))], "carrier", 1),
    ],
)
def test_every_q_value_on_a_trial_equals_the_brute_force(priors, passengers, overlaps, learning, seed):
    """At every stage of sampled trials: each action's Q is the brute force's expected final reward
    less the rewards already settled, and the planner plays the best action and reports its value."""
    prob = _problem(priors, 3, passengers, overlaps, learning)
    brute = Brute(prob)
    assert BayesSolver(prob).initial_value() == pytest.approx(brute.walk(0, *_start(prob)), rel=1e-12)
    for trial, obs in enumerate(sample_trials(prob, 2, seed)):
        planner = make_planner("exact", seed=trial)
        dep = np.zeros(obs.shape, dtype=bool)
        for t in range(prob.stages):
            state = stage_state(prob, obs, dep, t)
            solver_q = dict(BayesSolver(prob).q_at(t, state.remaining, state.deployed, state.observed))
            want = brute.q(t, state.observed, state.deployed, tuple(state.remaining))
            assert set(solver_q) == set(want)
            settled = _settled(prob, state.observed, state.deployed, t, state.remaining)
            for act, q in want.items():
                assert solver_q[act] == pytest.approx(q - settled, rel=1e-12, abs=1e-12), (t, act)
            act = np.asarray(planner.decide(prob, state), dtype=bool)
            chosen = tuple(np.flatnonzero(act).tolist())
            assert want[chosen] == pytest.approx(max(want.values()), rel=1e-12), t
            assert planner.last_info["expected_reward"] == pytest.approx(solver_q[chosen], rel=1e-12)
            dep[:, t] = act


def _start(prob):
    C, N = prob.n_carriers, prob.stages
    return np.full((C, N), np.nan), np.zeros((C, N), dtype=bool), np.asarray(prob.passengers)


def test_open_deployments_are_settled_at_the_end():
    """Past the last stage, or with no passenger left anywhere, every deployment still open earns
    x / (1 + k) with its k so far."""
    solver = BayesSolver(_problem([PRIOR, PRIOR], 2, [1, 1], [((0, 0), (1, 1))]))
    posts = solver.start()
    assert solver.value(2, (0, 0), ((0, 6.0, 1),), posts) == pytest.approx(3.0)
    assert solver.value(1, (0, 0), ((0, 6.0, 2), (3, 3.0, 0)), posts) == pytest.approx(2.0 + 3.0)
    assert solver.value(2, (1, 0), ((0, 5.0, 0),), posts) == pytest.approx(5.0)


def test_a_value_outside_the_posterior_support_is_refused_by_name():
    prob = _problem([PRIOR], 3, [1], ())
    obs = np.array([[2.0, 3.0, 6.0]])  # 2 is not in the support {1, 3, 6}
    message = r"^observed\[c0\]\[0\]: value outside the exact solver's prior support$"
    with pytest.raises(PlanningError, match=message):
        run_trial(prob, make_planner("exact"), obs)


def test_the_state_limit_is_refused_with_one_line():
    solver = BayesSolver(_problem([PRIOR, PRIOR], 3, [1, 1], [((0, 1), (1, 1))]), max_states=3)
    with pytest.raises(PlanningError, match=r"^exact: more than max_states=3 states$"):
        solver.initial_value()
    assert len(solver._memo) == 3


def test_learning_groups_one_per_prior_object():
    other = dirichlet([0.0, 2.0], [1.0, 1.0])
    fixed = Pmf([1.0, 2.0], [0.5, 0.5])
    solver = BayesSolver(_problem([PRIOR, fixed, other, PRIOR, other], 2, [1] * 5, ()))
    assert solver.group == [0, None, 1, 0, 1]
    assert solver.members == [[0, 3], [2, 4]]
    assert len(solver.starts) == 2 and solver.starts[0] is PRIOR and solver.starts[1] is other
    off = BayesSolver(_problem([PRIOR, PRIOR], 2, [1, 1], (), learning="off"))
    assert off.group == [None, None] and off.starts == []


def _histories(prob, obs, t):
    """Every feasible deployment set of the stages before t (each carrier at most its passengers)."""
    C = prob.n_carriers
    points = [(c, j) for c in range(C) for j in range(t) if prob.valid[c, j]]
    for size in range(len(points) + 1):
        for sub in itertools.combinations(points, size):
            dep = np.zeros((C, prob.stages), dtype=bool)
            for c, j in sub:
                dep[c, j] = True
            if np.all(dep.sum(axis=1) <= np.asarray(prob.passengers)):
                yield dep


def _every_history_equals_the_brute_force(prob, obs) -> list:
    """Checks the solver's Q of every action after every feasible history of stages 1 and 2 against
    the brute force less the settled rewards; returns the open (point, value, k) entries met."""
    brute = Brute(prob)
    solver = BayesSolver(prob)
    opened = []
    for t in (1, 2):
        for dep in _histories(prob, obs, t):
            state = stage_state(prob, obs, dep, t)
            if np.any(state.remaining < 0) or np.any(state.remaining > stages_left(prob.valid)[:, t]):
                continue
            rem = tuple(state.remaining)
            opened += solver.active_from_history(t, rem, state.deployed, state.observed)
            got = dict(solver.q_at(t, state.remaining, state.deployed, state.observed))
            want = brute.q(t, state.observed, state.deployed, tuple(state.remaining))
            settled = _settled(prob, state.observed, state.deployed, t, state.remaining)
            assert set(got) == set(want)
            for act, q in want.items():
                assert got[act] == pytest.approx(q - settled, rel=1e-12, abs=1e-12), (t, dep.tolist(), act)
    return opened


def test_q_values_after_every_history_equal_the_brute_force():
    """Deployments still open (a conflicting point of another carrier can still deploy) carry their
    value and k into later stages; settled ones are out of the solver's Q."""
    prob = _problem([PRIOR, PRIOR], 3, [1, 2], [((0, 0), (1, 2)), ((0, 1), (1, 1))], "team")
    solver = BayesSolver(prob)
    obs = np.array([[6.0, 3.0, 1.0], [1.0, 6.0, 3.0]])
    assert _every_history_equals_the_brute_force(prob, obs)
    # an open deployment carries its value and its k so far
    dep = np.zeros((2, 3), dtype=bool)
    dep[0, 0] = dep[1, 1] = True
    assert solver.active_from_history(1, (0, 2), dep, obs) == ((0, 6.0, 0),)
    dep[0, 1], dep[0, 0] = True, False
    assert solver.active_from_history(2, (0, 1), dep, obs) == ()


def test_an_open_deployment_of_the_second_carrier_carries_its_own_value():
    """(1, 0) overlaps (0, 2): carrier 1's deployment at stage 0 stays open while carrier 0 can deploy."""
    prob = _problem([PRIOR, PRIOR], 3, [1, 1], [((1, 0), (0, 2))], "carrier")
    obs = np.array([[6.0, 3.0, 1.0], [3.0, 6.0, 1.0]])
    assert (3, 3.0, 0) in _every_history_equals_the_brute_force(prob, obs)
    dep = np.zeros((2, 3), dtype=bool)
    dep[1, 0] = True
    assert BayesSolver(prob).active_from_history(1, (1, 0), dep, obs) == ((3, 3.0, 0),)


def test_an_open_deployment_with_a_deployed_neighbour_carries_its_k():
    """(0, 0) overlaps (1, 0) and (1, 2): after both deploy at stage 0, (0, 0) stays open (carrier 1
    can still deploy at (1, 2)) with k = 1, and every Q after every history is the brute force's."""
    prob = _problem([PRIOR, PRIOR], 3, [1, 2], [((0, 0), (1, 0)), ((0, 0), (1, 2))], "carrier")
    obs = np.array([[6.0, 3.0, 1.0], [3.0, 6.0, 1.0]])
    assert (0, 6.0, 1) in _every_history_equals_the_brute_force(prob, obs)
    dep = np.zeros((2, 3), dtype=bool)
    dep[:, 0] = True
    assert BayesSolver(prob).active_from_history(1, (0, 1), dep, obs) == ((0, 6.0, 1),)

def test_exact_solver_guards():
    from marsupial_deploy_ros.planning.planners.exact import ExactSolver, bayes_value

    for shape in ((3, 3), (1, 1), (2, 1), (1, 2), (2, 3)):  # larger and smaller than (C*N, C*N) = (2, 2)
        with pytest.raises(PlanningError, match=r"^conflicts\.adjacency: shape must be \(C\*N, C\*N\)$"):
            ExactSolver(np.ones((1, 2), dtype=bool), [1], [[None, None]], np.zeros(shape, dtype=bool))
    plain = Pmf([0.0, 1.0], [0.5, 0.5])
    solver = ExactSolver(
        np.ones((1, 2), dtype=bool), [1], [[plain.support()] * 2], np.zeros((2, 2), dtype=bool)
    )
    with pytest.raises(PlanningError, match=r"^exact: active deployment after the last stage$"):
        solver.value(2, (0,), ((0, 0),))
    assert solver.value(2, (0,), ()) == 0.0
    # bayes_value's state limit: one state per (stages left, passengers left, posterior)
    assert bayes_value(PRIOR, 2, 1, max_states=3) == pytest.approx(bayes_value(PRIOR, 2, 1))
    with pytest.raises(PlanningError, match=r"^stages: more than 2 posterior states \(instance too large\)$"):
        bayes_value(PRIOR, 2, 1, max_states=2)
    # a limit above 256 counted by value (10 stages, 3 passengers: more than 300 states, not 10**6)
    assert bayes_value(PRIOR, 10, 3, max_states=10**6) > 0
    with pytest.raises(PlanningError, match=r"^stages: more than 300 posterior states"):
        bayes_value(PRIOR, 10, 3, max_states=300)


def test_a_carrier_that_can_neither_deploy_nor_teach_is_not_observed():
    """c0 has no passenger and learns alone: its value, even one outside its support, does not matter."""
    fixed = Pmf([0.0, 2.0], [0.5, 0.5])
    prob = Problem(("c0", "c1"), (0, 1), 2, ((PRIOR, PRIOR), (fixed, fixed)), Conflicts.none(2, 2))
    assert prob.learns
    decide = [
        make_planner("exact").decide(prob, prob.initial_state(np.array([x, 2.0]))).tolist()
        for x in (99.0, 1.0)
    ]
    assert decide == [[False, True], [False, True]]  # 2 > E[x] = 1: c1 deploys


def test_the_planner_reports_its_value_states_and_seconds(monkeypatch):
    from types import SimpleNamespace

    from marsupial_deploy_ros.planning.planners import exact

    prob = Problem.stationary(1, 1, 2, Pmf([1.0, 3.0], [0.5, 0.5]))
    clock = iter([10.0, 10.25])
    monkeypatch.setattr(exact, "time", SimpleNamespace(perf_counter=lambda: next(clock)))
    planner = make_planner("exact")
    state = prob.initial_state(observed=[1.0])
    assert planner.decide(prob, state).tolist() == [False]  # 1 < E[x] = 2: wait
    solver = exact.cached_solver(prob, state.valid)
    assert planner.last_info == {"expected_reward": 2.0, "states": len(solver._memo), "seconds": 0.25}
    assert len(solver._memo) > 0


def test_a_cached_solver_takes_the_new_progress_reporter():
    from marsupial_deploy_ros.planning.planners.exact import ExactSolver, cached_solver

    prob = Problem.stationary(
        2, 1, 2, Pmf([1.0, 3.0], [0.5, 0.5]), Conflicts.from_overlaps([[[0, 0], [1, 1]]], 2, 2)
    )

    def first(done, total):
        return None

    def second(done, total):
        return None

    solver = cached_solver(prob, prob.valid, progress=first)
    assert isinstance(solver, ExactSolver) and solver.progress is first
    assert cached_solver(prob, prob.valid, progress=second) is solver and solver.progress is second
    assert cached_solver(prob, prob.valid) is solver and solver.progress is None
    assert cached_solver(prob, prob.valid, max_support=2) is not solver
    learning = _problem([COIN, COIN], 2, [1, 1], [((0, 0), (1, 1))])
    bayes = cached_solver(learning, learning.valid, progress=first)
    assert isinstance(bayes, BayesSolver) and cached_solver(learning, learning.valid) is bayes


def test_the_solver_cache_keys_on_the_exact_max_support():
    """A solver truncated to fewer support points is never served for a wider max_support."""
    from marsupial_deploy_ros.planning.planners.exact import cached_solver

    prob = Problem.stationary(1, 1, 2, Pmf([0.0, 1.0, 8.0], [0.45, 0.45, 0.1]))
    narrow = cached_solver(prob, prob.valid, max_support=2)
    wide = cached_solver(prob, prob.valid, max_support=3)
    assert wide is not narrow and cached_solver(prob, prob.valid, max_support=2) is narrow
    assert narrow.initial_value() == pytest.approx(0.75)  # {0, 1} at 1/2 each: E[max(x, 1/2)]
    assert wide.initial_value() == pytest.approx(0.45 * 1.25 + 0.45 * 1.25 + 0.1 * 8.0)  # wait on < 1.25


def test_a_value_outside_the_posterior_support_names_its_carrier_and_stage():
    # The 2 that c1 sees at stage 1 (still with a passenger: it has two) is outside {1, 3, 6}: the
    # refusal names c1 and stage 1, not the point (1 * 3) * 1 = 3 of c1 at stage 0.
    prob = _problem([PRIOR, PRIOR], 3, [1, 2], ())
    obs = np.array([[1.0, 3.0, 6.0], [3.0, 2.0, 6.0]])
    message = r"^observed\[c1\]\[1\]: value outside the exact solver's prior support$"
    with pytest.raises(PlanningError, match=message):
        run_trial(prob, make_planner("exact"), obs)
