"""Bayes-optimal multi-carrier deployment by memoised expectimax (small discrete instances).

The thesis's MCTS-SSAP is open-loop; this module computes the *closed-loop* optimum exactly, so it
can serve as the test oracle and the reference of the optimality benchmark.

State at the start of stage t: (t, passengers remaining per carrier, the *active* deployments).
A deployment is active while it still has a conflicting point at a stage >= t, because only then
can its reward x / (1 + k) still change. Each active entry is (point, value, k so far), with k the
number of deployed conflicting points seen so far. A deployment's reward is banked at the stage of
its last conflicting point (or at once when it has none). Every deployed neighbour of a new
deployment is necessarily still active (the new point is a later neighbour of it), so the k of a
new deployment is computed exactly from the active set plus the same-stage deployments.

At each stage the joint observation of the valid carriers is enumerated over the product of their
discrete supports (vectorised in numpy); the joint action maximises immediate banked reward plus the
memoised continuation. Priors are discrete; a support larger than ``max_support`` (default 10) is
truncated to its ``max_support`` most probable values and renormalised (the exact value is then the
optimum *for the truncated prior*; pmf priors with a small support need no truncation). The exact
*planner* refuses such a prior before solving: a trial could show a value the truncation left out.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.planner import register_planner
from marsupial_deploy_ros.planning.stage_view import deploy_masks, enumerate_actions, stages_left

MAX_SUPPORT = 10
MAX_STATES = 2_000_000
MAX_CELLS = 2_000_000
# Cells an exact solve may evaluate (value arrays x joint actions, summed over its states); at the
# tens of millions of cells per second numpy reaches here, the limit is minutes of work.
MAX_WORK = 1e10
# Solving reports progress once it has run this long (seconds), then at most every PROGRESS_EVERY.
PROGRESS_AFTER = 1.0
PROGRESS_EVERY = 0.25


class SolveProgress(Protocol):
    """Told how far a long exact solve is: cells evaluated so far, of ``total`` (the size walk's)."""

    def __call__(self, done: float, total: float) -> None: ...


def truncate_support(values: np.ndarray, probs: np.ndarray, max_support: int = MAX_SUPPORT):
    """Keep the ``max_support`` most probable support points (sorted by value), renormalised."""
    values = np.asarray(values, dtype=float)
    probs = np.asarray(probs, dtype=float)
    keep = probs > 0
    values, probs = values[keep], probs[keep]
    if values.size == 0:
        raise PlanningError("prior.support: empty support") from None
    if values.size > max_support:
        top = np.sort(np.argsort(-probs, kind="stable")[:max_support])
        values, probs = values[top], probs[top]
    order = np.argsort(values, kind="stable")
    return values[order], probs[order] / probs.sum()


class _Moves:
    """The conflict model's moves, shared by both solvers: set ``valid`` (C, N), ``N``, ``_nvalid``
    (``stages_left(valid)``), ``_nbrs`` (each point's conflicting points, p = c * N + j) and ``_acts``
    (an empty dict, the memo of ``_rules``)."""

    def _alive(self, q: int, t: int, remaining) -> bool:
        """Can point q (= c * N + j) still be deployed after stage t, given passengers remaining?"""
        c, j = divmod(q, self.N)
        return j > t and bool(self.valid[c, j]) and remaining[c] > 0

    def _open(self, p: int, t: int, remaining) -> bool:
        """Does the deployment at point p stay active after stage t (a conflicting point can still be
        deployed), given passengers remaining?"""
        return any(self._alive(nb, t, remaining) for nb in self._nbrs[p])

    def _rules(self, t: int, remaining) -> tuple[list[int], list[tuple[int, ...]]]:
        """(carriers allowed to deploy at stage t, its feasible joint actions as sorted tuples of
        deploying carriers), memoised by (t, remaining): ``deploy_masks``, and the rows of
        ``enumerate_actions`` (forced carriers always, refused beyond MAX_JOINT_ACTIONS as by every
        planner) in its ``by_size`` order, the solvers' tie-break rule."""
        key = (t, tuple(remaining))
        hit = self._acts.get(key)
        if hit is None:
            allowed, must = deploy_masks(self.valid[:, t], np.asarray(remaining), self._nvalid[:, t])
            rows = enumerate_actions(must, np.flatnonzero(allowed & ~must), stage=t, by_size=True)
            hit = np.flatnonzero(allowed).tolist(), [tuple(np.flatnonzero(row).tolist()) for row in rows]
            self._acts[key] = hit
        return hit

    def _actions(self, t: int, remaining) -> list[tuple[int, ...]]:
        """Feasible joint actions at stage t (``_rules``), in the solvers' tie-break order."""
        return self._rules(t, remaining)[1]

    def _move(self, t: int, remaining, active, deploy: tuple[int, ...]) -> tuple[tuple[int, ...], list]:
        """(remaining after, [(point, k, kept)]) of deploying ``deploy`` at stage t with ``active``
        ((point, k) entries) before it: the active points, then the new ones in ``deploy``'s order;
        k counts the deployed conflicting points, ``kept`` = still active after stage t."""
        rem = list(remaining)
        for c in deploy:
            rem[c] -= 1
        new_points = {c * self.N + t for c in deploy}
        active_points = {p for p, _ in active}
        out = []
        for p, k in active:
            out.append((p, k + sum(1 for nb in self._nbrs[p] if nb in new_points), self._open(p, t, rem)))
        for c in deploy:
            p = c * self.N + t
            k = sum(1 for nb in self._nbrs[p] if nb in active_points or (nb in new_points and nb != p))
            out.append((p, k, self._open(p, t, rem)))
        return tuple(rem), out

    def _history(self, t: int, remaining, deployed: np.ndarray) -> tuple:
        """Active (point, k) entries at the start of stage t from the past deployments, by point."""
        points = [c * self.N + j for c in range(self.C) for j in range(t) if deployed[c, j]]
        dep = set(points)
        active = []
        for p in points:
            if self._open(p, t - 1, remaining):
                active.append((p, sum(1 for nb in self._nbrs[p] if nb in dep)))
        return tuple(sorted(active))


@dataclass
class ExactSolver(_Moves):
    """Memoised expectimax on plain arrays, vectorised over the values of the active deployments.

    valid (C, N) bool schedule; passengers (C,) int; supports[c][j] = (values, probs) for valid
    points (None elsewhere); adjacency (C*N, C*N) bool with point index p = c*N + j.

    The memo maps a *structure* (stage, remaining, ((point, k), ...)) to an array of values with
    one axis per active point (over that point's support), so the many value combinations of the
    active deployments are handled in one numpy pass.
    """

    valid: np.ndarray
    passengers: np.ndarray
    supports: Sequence[Sequence[tuple[np.ndarray, np.ndarray] | None]]
    adjacency: np.ndarray
    max_states: int = MAX_STATES
    max_cells: int = MAX_CELLS
    progress: SolveProgress | None = None

    def __post_init__(self) -> None:
        self.valid = np.asarray(self.valid, dtype=bool)
        self.passengers = np.asarray(self.passengers, dtype=np.int64)
        self.adjacency = np.asarray(self.adjacency, dtype=bool)
        c_count, n_stages = self.valid.shape
        self.C, self.N = c_count, n_stages
        if self.adjacency.shape != (c_count * n_stages, c_count * n_stages):
            raise PlanningError("conflicts.adjacency: shape must be (C*N, C*N)") from None
        self._nvalid = stages_left(self.valid)
        self._acts: dict = {}
        self._nbrs = [
            tuple(int(q) for q in np.flatnonzero(self.adjacency[p])) for p in range(c_count * n_stages)
        ]
        self._memo: dict = {}
        self._moves: dict = {}  # (t, remaining, active) -> _transitions(...), shared by size and solve
        self.peak_cells = 0
        self._ssap = [self._ssap_values(c) for c in range(c_count)]
        self.work = 0.0  # cells evaluated so far
        self._total = 0.0
        self._started: float | None = None
        self._reported = -math.inf  # no report yet (perf_counter's origin is arbitrary)

    def _ssap_values(self, c: int) -> np.ndarray:
        """W[t, r]: carrier c's optimal expected reward from stage t with r passengers, alone (SSAP)."""
        d = int(self.passengers[c])
        w = np.full((self.N + 1, d + 1), -np.inf)
        w[self.N, 0] = 0.0
        for t in range(self.N - 1, -1, -1):
            if not self.valid[c, t]:
                w[t] = w[t + 1]
                continue
            vals, probs = self.supports[c][t]
            w[t, 0] = 0.0
            for r in range(1, d + 1):
                # -inf (more passengers than valid stages) propagates; probs are > 0, so no NaN
                w[t, r] = float(probs @ np.maximum(vals + w[t + 1, r - 1], w[t + 1, r]))
        return w

    def _independent(self, t: int, remaining, active) -> list[int]:
        """Carriers whose points from stage t on conflict with no active deployment and no point of
        another carrier that can still deploy: their future is a one-carrier SSAP problem."""
        active_points = {p for p, _ in active}
        out = []
        for c in range(self.C):
            if remaining[c] <= 0:
                continue
            free = True
            for j in range(t, self.N):
                if not self.valid[c, j]:
                    continue
                for nb in self._nbrs[c * self.N + j]:
                    d, jn = divmod(nb, self.N)
                    if nb in active_points or (jn >= t and remaining[d] > 0 and self.valid[d, jn]):
                        free = False
                        break
                if not free:
                    break
            if free:
                out.append(c)
        return out

    def _reduce(self, t: int, remaining: tuple[int, ...], active: tuple) -> tuple[tuple[int, ...], list[int]]:
        """(remaining with the independent carriers set to 0, those carriers): the memo's reduced state."""
        independent = self._independent(t, remaining, active)
        if not independent:
            return remaining, []
        return tuple(0 if c in independent else r for c, r in enumerate(remaining)), independent

    def _vals(self, p: int) -> np.ndarray:
        return self.supports[p // self.N][p % self.N][0]

    def _observers(self, t: int, remaining) -> list[int]:
        """Carriers that observe a value at stage t: those allowed to deploy (valid, a passenger left)."""
        return self._rules(t, remaining)[0]

    def start(self) -> tuple[int, tuple[int, ...], tuple]:
        """The mission's first state: (stage 0, every carrier's passengers, no active deployment)."""
        return 0, tuple(int(r) for r in self.passengers), ()

    @staticmethod
    def after(items) -> tuple:
        """The active (point, k) entries after a move of ``_transitions`` (its ``items``): the kept
        ones, by point."""
        return tuple(sorted((p, k) for p, k, _, kept in items if kept))

    def _state(self, t: int, remaining: tuple[int, ...], active: tuple) -> tuple:
        """The memo's key of a state: its remaining with the independent carriers set to 0."""
        return t, self._reduce(t, remaining, active)[0], active

    def _transitions(self, t: int, remaining: tuple[int, ...], active: tuple) -> list:
        """[(deploying carriers, remaining after, items)] for each feasible joint action at stage t.

        items: (point, k, axis, kept) for every active point (axis = its position in ``active``) and
        then every new deployment (axis = len(active) + its index among the observing carriers), with
        its conflict count after the action; ``kept`` = still active at t + 1, else banked now.
        """
        key = (t, remaining, active)
        hit = self._moves.get(key)
        if hit is not None:
            return hit
        obs = self._observers(t, remaining)
        m = len(active)
        out = []
        for deploy in self._actions(t, remaining):
            rem, moved = self._move(t, remaining, active, deploy)
            axes = list(range(m)) + [m + obs.index(c) for c in deploy]
            items = [(p, k, axis, kept) for (p, k, kept), axis in zip(moved, axes, strict=True)]
            out.append((deploy, rem, items))
        self._moves[key] = out
        return out

    def size(self, max_cells: float = math.inf) -> tuple[int, float, float]:
        """(states, cells evaluated, cells held) of the whole expectimax, walked without any values.

        Stops early once the cells evaluated pass ``max_cells`` or the states pass ``max_states``.
        """
        start = self._state(*self.start())
        seen = {start}
        stack = [start]
        work = held = 0.0
        while stack:
            t, rem, active = stack.pop()
            _, shape = self._shape(t, rem, active, {})
            moves = self._transitions(t, rem, active)
            held += math.prod(shape[: len(active)])
            work += math.prod(shape) * len(moves)
            if work > max_cells or len(seen) > self.max_states:
                break
            if t + 1 < self.N:
                for _, rem2, items in moves:
                    key = self._state(t + 1, rem2, self.after(items))
                    if key not in seen:
                        seen.add(key)
                        stack.append(key)
        return len(seen), work, held

    def check_size(self, max_work: float = MAX_WORK, fits: str = "") -> None:
        """Refuse (PlanningError, one line) an instance whose solve would evaluate more than
        ``max_work`` cells or hold more than ``max_states`` states, or with a stage of more joint
        actions than ``enumerate_actions`` lists (MAX_JOINT_ACTIONS), before any solving."""
        try:
            states, work, _ = self.size(max_cells=max_work)
        except PlanningError as exc:  # the walk's one refusal: enumerate_actions' limit
            raise PlanningError(f"exact: instance too large, {exc}; planners that fit: {fits}") from None
        self._total = work
        if work > max_work or states > self.max_states:
            more = "+" if work > max_work else ""
            raise PlanningError(
                f"exact: instance too large, about {work:.1e}{more} cell evaluations over {states}{more} "
                f"states (limits {max_work:.0e} cells, {self.max_states} states); planners that fit: {fits}"
            ) from None

    def _q_arrays(self, t: int, remaining: tuple[int, ...], active: tuple, fixed: dict | None = None):
        """Q(action) arrays over (active value axes..., observation axes...) at stage t.

        ``fixed`` maps an observing carrier to one support index: its axis then has length 1
        (used to chunk big stages and to evaluate one actual observation in decide).
        """
        fixed = fixed or {}
        obs, shape = self._shape(t, remaining, active, fixed)
        m = len(active)
        ndim = len(shape)
        cells = int(np.prod(shape)) if shape else 1
        self.peak_cells = max(self.peak_cells, cells)
        moves = self._transitions(t, remaining, active)
        self._tell(cells * len(moves))
        out = []

        def along(vec, axis):
            return vec.reshape([-1 if a == axis else 1 for a in range(ndim)])

        def obs_vals(c):
            vals = self.supports[c][t][0]
            return vals[fixed[c] : fixed[c] + 1] if c in fixed else vals

        for deploy, rem, items in moves:
            q = np.zeros([1] * ndim)
            child_items = []  # (point, k, axis in the full array, fixed index or None)
            for p, k, axis, kept in items:
                new = axis >= m
                if kept:
                    child_items.append((p, k, axis, fixed.get(p // self.N) if new else None))
                else:
                    q = q + along((obs_vals(p // self.N) if new else self._vals(p)) / (1.0 + k), axis)
            child_items.sort(key=lambda item: item[0])  # the order of after(items)
            child = self.value(t + 1, rem, self.after(items))
            if child_items:
                for pos, (_, _, _, idx) in enumerate(child_items):
                    if idx is not None:
                        child = child[(slice(None),) * pos + (slice(idx, idx + 1),)]
                axes = [a for _, _, a, _ in child_items]
                child = np.transpose(child, np.argsort(axes))
                full = [1] * ndim
                for a in axes:
                    full[a] = shape[a]
                child = child.reshape(full)
            out.append((deploy, q + child))
        return obs, shape, out

    def _shape(self, t: int, remaining, active: tuple, fixed: dict) -> tuple[list[int], tuple[int, ...]]:
        """(observing carriers, shape of the stage-t value arrays): one axis per active deployment
        (its support), then one per observing carrier (its support; length 1 when in ``fixed``)."""
        obs = self._observers(t, remaining)
        sizes = [len(self._vals(p)) for p, _ in active]
        sizes += [1 if c in fixed else len(self.supports[c][t][0]) for c in obs]
        return obs, tuple(sizes)

    def _stage_value(self, t: int, remaining, active, fixed: dict) -> np.ndarray:
        """E over the unfixed observations of max_a Q, chunking on observations when too big."""
        obs, sizes = self._shape(t, remaining, active, fixed)
        free = [c for c in obs if c not in fixed]
        if int(np.prod(sizes)) > self.max_cells and free:
            c = free[0]
            probs = self.supports[c][t][1]
            total = None
            for i, pr in enumerate(probs):
                part = pr * self._stage_value(t, remaining, active, {**fixed, c: i})
                total = part if total is None else total + part
            return total
        obs, shape, qs = self._q_arrays(t, remaining, active, fixed)
        best = qs[0][1]
        for _, q in qs[1:]:
            best = np.maximum(best, q)
        best = np.broadcast_to(best, shape)
        for i in range(len(obs) - 1, -1, -1):  # expectation over observation axes (always the last)
            c = obs[i]
            best = best[..., 0] if c in fixed else best @ self.supports[c][t][1]
        return best

    def value(self, t: int, remaining: tuple[int, ...], active: tuple) -> np.ndarray:
        """Expected final reward from the start of stage t, one axis per active deployment."""
        if t >= self.N:
            if active:  # cannot happen: actives finalise when no neighbour is alive
                raise PlanningError("exact: active deployment after the last stage") from None
            return np.zeros(())
        reduced, independent = self._reduce(t, remaining, active)
        if independent:  # state aggregation: solve them by SSAP, key the memo by the reduced state
            alone = sum(float(self._ssap[c][t, remaining[c]]) for c in independent)
            return alone + self.value(t, reduced, active)
        key = (t, remaining, active)
        hit = self._memo.get(key)
        if hit is not None:
            return hit
        if len(self._memo) >= self.max_states:
            raise PlanningError(f"exact: more than max_states={self.max_states} states") from None
        result = np.array(self._stage_value(t, remaining, active, {}), dtype=float)
        self._memo[key] = result
        return result

    def _tell(self, cells: float) -> None:
        """Count evaluated cells; report to ``progress`` once solving has run PROGRESS_AFTER seconds."""
        self.work += cells
        if self.progress is None:
            return
        now = time.perf_counter()
        if self._started is None:
            self._started = now
        elif now - self._started >= PROGRESS_AFTER and now - self._reported >= PROGRESS_EVERY:
            self._reported = now
            self.progress(self.work, max(self._total, self.work))

    def initial_value(self) -> float:
        """Bayes-optimal expected reward of the whole mission."""
        return float(self.value(*self.start()))

    def active_from_history(self, t: int, remaining, deployed: np.ndarray) -> tuple:
        """Active (point, k) entries at the start of stage t from the past deployments."""
        return self._history(t, remaining, np.asarray(deployed, dtype=bool))

    def q_at(self, t: int, remaining, active: tuple, observed: np.ndarray):
        """[(deploying carriers, Q)] at stage t for the observed values (C, N)."""
        remaining = tuple(int(r) for r in remaining)
        obs = self._observers(t, remaining)
        fixed = {c: self._index(c * self.N + t, observed[c, t]) for c in obs}
        _, shape, qs = self._q_arrays(t, remaining, active, fixed)
        index = self._indices(active, observed)
        index += (0,) * len(obs)
        return [(deploy, float(np.broadcast_to(q, shape)[index])) for deploy, q in qs]

    def _index(self, p: int, x: float) -> int:
        """The index of x in point p's support (KeyError(p) when it is not there)."""
        hit = np.flatnonzero(self._vals(p) == x)
        if hit.size == 0:
            raise KeyError(p)
        return int(hit[0])

    def _indices(self, active: tuple, observed: np.ndarray) -> tuple[int, ...]:
        """The cell of a value array over ``active`` (one axis per entry) that the values in
        ``observed`` (C, N) pick: each active point's support index."""
        return tuple(self._index(p, observed[p // self.N, p % self.N]) for p, _ in active)


# -- Problem adapter and planner ------------------------------------------------------------------
def known_horizons(problem) -> None:
    """Refuse (one line) a problem whose missions may end early: the solvers model the known horizon."""
    if problem.has_hazard:
        raise PlanningError(
            "hazard: the exact solver needs known horizons (a random one is not modelled)"
        ) from None


def solver_for(
    problem,
    valid: np.ndarray | None = None,
    max_support: int = MAX_SUPPORT,
    *,
    max_work: float = MAX_WORK,
    progress: SolveProgress | None = None,
) -> ExactSolver:
    """An ExactSolver for a planning Problem (discrete priors, known horizons), refused when too large
    to solve."""
    known_horizons(problem)
    valid = np.asarray(problem.valid if valid is None else valid, dtype=bool)
    c_count, n_stages = valid.shape
    supports: list[list] = []
    for c in range(c_count):
        row = []
        for j in range(n_stages):
            if not valid[c, j]:
                row.append(None)
                continue
            prior = problem.priors[c][j]
            if not getattr(prior, "discrete", False):
                raise PlanningError(
                    f"prior: exact needs a discrete prior (carrier {problem.carriers[c]}, stage {j})"
                ) from None
            row.append(truncate_support(*prior.support(), max_support=max_support))
        supports.append(row)
    solver = ExactSolver(
        valid, np.asarray(problem.passengers), supports, problem.conflicts.adjacency, progress=progress
    )
    solver.check_size(max_work, ", ".join(_planners_that_fit()))
    return solver


def _planners_that_fit() -> list[str]:
    """The registered online planners without a ``max_work`` limit: they scale to any instance. One
    with it plays an exact solve bounded by a size walk (``exact``; ``exact_binned``, whose binned
    mission may be smaller but is refused the same way at a stage of too many joint actions)."""
    from marsupial_deploy_ros.planning.planner import load_planners

    planners = load_planners().items()
    return [n for n, e in planners if hasattr(e.cls, "decide") and not hasattr(e.cls, "max_work")]


def exact_value(
    problem,
    max_support: int = MAX_SUPPORT,
    *,
    max_work: float = MAX_WORK,
    progress: SolveProgress | None = None,
) -> float:
    """Bayes-optimal expected mission reward of ``problem`` (priors truncated to ``max_support``)."""
    return solver_for(problem, max_support=max_support, max_work=max_work, progress=progress).initial_value()


_CACHE: list[
    tuple[object, bytes, int, ExactSolver | BayesSolver]
] = []  # (problem, valid bytes, max_support, solver)
_CACHE_SIZE = 4


def cached_solver(
    problem,
    valid: np.ndarray,
    max_support: int = MAX_SUPPORT,
    *,
    max_work: float = MAX_WORK,
    progress: SolveProgress | None = None,
) -> ExactSolver | BayesSolver:
    """A solver shared by every ExactPlanner on the same problem and schedule (evaluate makes a fresh
    planner per trial; the memo of the Bayes-optimal values is the same for all of them). ``progress``
    becomes the solver's reporter (also on a cache hit). A problem that learns gets a BayesSolver."""
    key = np.asarray(valid, dtype=bool).tobytes()
    for i, (prob, vkey, ms, solver) in enumerate(_CACHE):
        if prob is problem and vkey == key and ms == max_support:
            _CACHE.append(_CACHE.pop(i))
            if isinstance(solver, ExactSolver):
                solver.progress = progress
            return solver
    if problem.learns:
        solver = BayesSolver(problem, valid, max_support)
    else:
        solver = solver_for(
            problem, valid=valid, max_support=max_support, max_work=max_work, progress=progress
        )
    _CACHE.append((problem, key, max_support, solver))
    del _CACHE[:-_CACHE_SIZE]
    return solver


def check_playable(problem, max_support: int = MAX_SUPPORT) -> None:
    """Refuse (PlanningError, one line, before any solving) a discrete prior (an uncertain one's
    predictive) with more than ``max_support`` values: the solver would truncate it, and a trial
    showing a value left out could not be played. Continuous priors are ``solver_for``'s to refuse."""
    for c, row in enumerate(problem.priors):
        for j, prior in enumerate(row):
            if not prior.discrete:
                continue
            values, _ = prior.support()  # every support value has a probability > 0
            if values.size > max_support:
                raise PlanningError(
                    f"prior: {prior.to_spec()} has {values.size} values (carrier {problem.carriers[c]}, "
                    f"stage {j}) "
                    f"and the exact planner holds at most max_support={max_support}; give a pmf of at "
                    f"most {max_support} values or a larger max_support"
                ) from None


@dataclass
class ExactPlanner:
    """Online planner that plays the Bayes-optimal policy (memoised values shared across trials).

    A prior with more than ``max_support`` values is refused before solving (``check_playable``). A
    given observed value outside its prior's support is not covered by the memo either; the planner
    then raises PlanningError naming it.
    """

    max_support: int = MAX_SUPPORT
    max_work: float = MAX_WORK  # refuse instances whose solve would evaluate more cells (see check_size)
    solve_progress: SolveProgress | None = None  # told how far a solve is once it runs for a second
    name: str = "exact"
    last_info: dict = field(default_factory=dict, init=False)

    def check_problem(self, problem) -> None:
        """Refuse, before any solving, a problem this planner cannot play: a random horizon, or trials
        that can show a value the solver would not hold."""
        known_horizons(problem)
        check_playable(problem, self.max_support)

    def decide(self, problem, state) -> np.ndarray:
        start = time.perf_counter()
        valid = np.asarray(state.valid, dtype=bool)
        self.check_problem(problem)
        solver = cached_solver(
            problem, valid, self.max_support, max_work=self.max_work, progress=self.solve_progress
        )
        t = int(state.stage)
        remaining = tuple(int(r) for r in state.remaining)
        try:
            if isinstance(solver, BayesSolver):
                results = solver.q_at(t, remaining, state.deployed, state.observed)
            else:
                active = solver.active_from_history(t, remaining, state.deployed)
                results = solver.q_at(t, remaining, active, np.asarray(state.observed, dtype=float))
        except KeyError as exc:
            c, j = divmod(int(exc.args[0]), solver.N)
            raise PlanningError(
                f"observed[{problem.carriers[c]}][{j}]: value outside the exact solver's prior support"
            ) from None
        deploy, q = max(results, key=lambda item: item[1])
        action = np.zeros(solver.C, dtype=bool)
        action[list(deploy)] = True
        self.last_info = {
            "expected_reward": float(q),
            "states": len(solver._memo),
            "seconds": time.perf_counter() - start,
        }
        return action


register_planner("exact", ExactPlanner)


# --------------------------------------------------------------------------------------------------
# One carrier under an uncertain prior: the Bayes optimum with the posterior in the state


def bayes_value(
    prior,
    stages: int,
    passengers: int,
    survival: float = 1.0,
    policy=None,
    max_support: int = MAX_SUPPORT,
    max_states: int = MAX_STATES,
) -> float:
    """Expected reward of one carrier with a (possibly uncertain) prior, by expectimax over
    (stages left, passengers left, posterior state); the posterior after each value is the prior's
    ``posterior([x])`` chain, so learning is part of the state. ``policy(posterior, n, r, x)`` -> bool
    evaluates that policy exactly instead of the optimum (forced deployments r >= n apply to both).
    ``survival``: probability of reaching the next stage (a constant hazard 1 - survival). Supports
    wider than ``max_support`` are truncated to their most probable values (as ``truncate_support``).
    """
    memo: dict[tuple, float] = {}

    def support(post) -> tuple[np.ndarray, np.ndarray]:
        return truncate_support(*post.support(), max_support)

    def value(n: int, r: int, post) -> float:
        if n == 0 or r == 0:
            return 0.0
        key = (n, r, getattr(post, "state", id(post)))
        hit = memo.get(key)
        if hit is not None:
            return hit
        if len(memo) >= max_states:
            raise PlanningError(
                f"stages: more than {max_states} posterior states (instance too large)"
            ) from None
        xs, ps = support(post)
        forced = deploy_masks(True, r, n)[1]
        total = 0.0
        for x, p in zip(xs, ps, strict=True):
            nxt = post.posterior([x]) if hasattr(post, "posterior") else post
            deploy_v = x + survival * value(n - 1, r - 1, nxt)
            wait_v = survival * value(n - 1, r, nxt)
            if forced:
                v = deploy_v
            elif policy is None:
                v = max(deploy_v, wait_v)
            else:
                v = deploy_v if policy(nxt, n, r, x) else wait_v
            total += p * v
        memo[key] = total
        return total

    return value(int(stages), int(passengers), prior)


# --------------------------------------------------------------------------------------------------
# Several carriers under uncertain priors: the posteriors are part of the state


class BayesSolver(_Moves):
    """Bayes-optimal multi-carrier deployment when priors learn (planning.learning): expectimax over
    (stage, passengers left, active deployments with their values, posterior state of every learning
    group), so the value of waiting includes what the next values teach.

    The model is the one trials are drawn from (``evaluation.sample_trials``): one world per
    uncertain prior object, shared by the carriers holding it, so the Bayes optimum pools their
    values whatever the planners' ``learning`` mode (a planner learning from its own carrier's values
    only is measured against it). Certain priors, and every prior with ``learning: off``, are the
    problem's own per-stage priors. At stage t each carrier whose value matters (it can still
    deploy, or its prior learns for one that can) observes a value from the posterior predictive
    (support truncated as ``truncate_support``); the posterior then takes every value of the stage.
    Rewards are those of the conflict model: x / (1 + k), banked once no conflicting point can still
    be deployed. Known horizons only. Scalar memoised recursion: for small instances (two or three
    carriers, a few stages).
    """

    def __init__(
        self,
        problem,
        valid: np.ndarray | None = None,
        max_support: int = MAX_SUPPORT,
        max_states: int = MAX_STATES,
    ) -> None:
        from marsupial_deploy_ros.planning.learning import UncertainPrior

        known_horizons(problem)
        self.problem = problem
        self.max_support = int(max_support)
        self.max_states = int(max_states)
        self.valid = np.asarray(problem.valid if valid is None else valid, dtype=bool)
        self.C, self.N = self.valid.shape
        self.passengers = tuple(int(r) for r in problem.passengers)
        adj = np.asarray(problem.conflicts.adjacency, dtype=bool)
        self._nbrs = [tuple(int(q) for q in np.flatnonzero(adj[p])) for p in range(self.C * self.N)]
        self._nvalid = stages_left(self.valid)
        self._acts: dict = {}
        # group[c]: index into the posterior tuple, one per uncertain prior object (None: own priors)
        self.group: list[int | None] = [None] * self.C
        self.starts: list = []
        for c in range(self.C):
            prior = problem.priors[c][0]
            if problem.learning == "off" or not isinstance(prior, UncertainPrior):
                continue
            for d in range(c):
                if self.group[d] is not None and problem.priors[d][0] is prior:
                    self.group[c] = self.group[d]
                    break
            if self.group[c] is None:
                self.group[c] = len(self.starts)
                self.starts.append(prior)
        self.members = [[c for c in range(self.C) if self.group[c] == g] for g in range(len(self.starts))]
        self._memo: dict[tuple, float] = {}
        self._posts: dict[tuple, object] = {}  # posterior state -> posterior object
        self._supports: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self._after: dict[tuple, tuple] = {}  # (posterior states, values seen) -> posterior states
        self._steps: dict[tuple, tuple] = {}  # (t, remaining, active, deploy, their values) -> step(...)

    # -- the model ---------------------------------------------------------------------------------
    def _key(self, post) -> tuple:
        key = post.state
        self._posts.setdefault(key, post)
        return key

    def start(self) -> tuple:
        """The posterior states at stage 0 (the priors)."""
        return tuple(self._key(p) for p in self.starts)

    def posts_at(self, observed: np.ndarray, t: int) -> tuple:
        """The posterior states at the start of stage t given the values observed before it."""
        out = []
        for g, prior in enumerate(self.starts):
            x = np.asarray(observed, dtype=float)[self.members[g], :t].reshape(-1)
            out.append(self._key(prior.posterior(x[~np.isnan(x)])))
        return tuple(out)

    def _support(self, c: int, t: int, posts: tuple) -> tuple[np.ndarray, np.ndarray]:
        g = self.group[c]
        key = ("prior", c, t) if g is None else posts[g]
        hit = self._supports.get(key)
        if hit is None:
            prior = self.problem.priors[c][t] if g is None else self._posts[posts[g]]
            hit = self._supports[key] = truncate_support(*prior.support(), self.max_support)
        return hit

    def _observers(self, t: int, remaining: tuple) -> list[int]:
        """Carriers whose stage-t value matters: valid, and able to deploy or teaching a group that can."""
        out = []
        for c in range(self.C):
            if not self.valid[c, t]:
                continue
            g = self.group[c]
            if remaining[c] > 0 or (g is not None and any(remaining[d] > 0 for d in self.members[g])):
                out.append(c)
        return out

    def _next_posts(self, t: int, posts: tuple, xs: dict[int, float]) -> tuple:
        key = (posts, tuple(sorted(xs.items())))
        hit = self._after.get(key)
        if hit is None:
            hit = self._after[key] = self._update(posts, xs)
        return hit

    def _update(self, posts: tuple, xs: dict[int, float]) -> tuple:
        out = list(posts)
        for g in range(len(self.starts)):
            seen = [xs[c] for c in self.members[g] if c in xs]
            if seen:
                out[g] = self._key(self._posts[posts[g]].posterior(seen))
        return tuple(out)

    def step(self, t: int, remaining: tuple, active: tuple, deploy: tuple, xs: dict[int, float]):
        """(banked reward, remaining after, active after) of deploying ``deploy`` at stage t."""
        rem, moved = self._move(t, remaining, tuple((p, k) for p, _, k in active), deploy)
        values = [v for _, v, _ in active] + [xs[c] for c in deploy]
        banked = 0.0
        kept = []
        for (p, k, keep), v in zip(moved, values, strict=True):
            if keep:
                kept.append((p, v, k))
            else:
                banked += v / (1.0 + k)
        return banked, rem, tuple(sorted(kept))

    # -- values ------------------------------------------------------------------------------------
    def value(self, t: int, remaining: tuple, active: tuple, posts: tuple) -> float:
        """Bayes-optimal expected reward still to come from the start of stage t (banked rewards out)."""
        if t >= self.N or not any(remaining):
            return sum(v / (1.0 + k) for _, v, k in active)
        key = (t, remaining, active, posts)
        hit = self._memo.get(key)
        if hit is not None:
            return hit
        if len(self._memo) >= self.max_states:
            raise PlanningError(f"exact: more than max_states={self.max_states} states") from None
        obs = self._observers(t, remaining)
        sups = [list(zip(*(a.tolist() for a in self._support(c, t, posts)), strict=True)) for c in obs]
        actions = self._actions(t, remaining)
        total = 0.0
        for combo in itertools.product(*sups):
            prob = 1.0
            xs: dict[int, float] = {}
            for c, (x, p) in zip(obs, combo, strict=True):
                prob *= p
                xs[c] = x
            nxt = self._next_posts(t, posts, xs)
            total += prob * max(self._q(t, remaining, active, deploy, xs, nxt) for deploy in actions)
        self._memo[key] = total
        return total

    def _q(self, t, remaining, active, deploy, xs, nxt) -> float:
        key = (t, remaining, active, deploy, tuple(xs[c] for c in deploy))
        hit = self._steps.get(key)
        if hit is None:
            hit = self._steps[key] = self.step(t, remaining, active, deploy, xs)
        banked, rem, act = hit
        return banked + self.value(t + 1, rem, act, nxt)

    def initial_value(self) -> float:
        """Bayes-optimal expected reward of the whole mission."""
        return self.value(0, self.passengers, (), self.start())

    def q_at(self, t: int, remaining: tuple, deployed: np.ndarray, observed: np.ndarray):
        """[(deploying carriers, Q)] at stage t for the values observed up to and including t."""
        remaining = tuple(int(r) for r in remaining)
        observed = np.asarray(observed, dtype=float)
        posts = self.posts_at(observed, t)
        active = self.active_from_history(t, remaining, np.asarray(deployed, dtype=bool), observed)
        obs = self._observers(t, remaining)
        xs = {}
        for c in obs:
            x = float(observed[c, t])
            if not np.any(self._support(c, t, posts)[0] == x):
                raise KeyError(c * self.N + t)
            xs[c] = x
        nxt = self._next_posts(t, posts, xs)
        return [(d, self._q(t, remaining, active, d, xs, nxt)) for d in self._actions(t, remaining)]

    def active_from_history(self, t: int, remaining: tuple, deployed: np.ndarray, observed: np.ndarray):
        """Active (point, value, k) entries at the start of stage t from the past deployments."""
        n = self.N
        return tuple((p, float(observed[p // n, p % n]), k) for p, k in self._history(t, remaining, deployed))
