"""Exact planning on binned priors: the Bayes optimum of a coarsened mission, played on real values.

Each point's discrete prior is cut into ``bins`` consecutive bins of about equal mass (every support
value wholly in one bin: the bin holding the middle of its mass; a support of at most ``bins`` values
is kept), each bin a value at its conditional mean. ``exact`` solves the binned mission; the planner
plays that policy, seeing each real value only through its bin. Values are independent across points
and a reward is linear in the value, so the policy earns on the real mission exactly the binned
mission's optimum in expectation: a lower bound on the real optimum, reached by a planner whose
decisions are table look-ups once solved.

The same solve gives an upper bound (Brown, Smith & Sun, OR 2010): the hindsight problem of a real
trial, penalised after each stage's action by U(s', x') - W(s'), with U the binned optimum's value
once the next stage's values x' are seen (through their bins) and W its mean before. Each term has
mean zero under the real priors for any non-anticipative planner (the bins have the real masses),
so the mean over trials of the best penalised reward is at least the real optimum. The inner
problem is a dynamic program over the solver's own states (passengers left, active deployments);
without binning (every support within ``bins`` values) the bound is the optimum on every trial. A
value the trial misses (NaN at a valid stage: the point cannot be deployed at, as in the other
penalties) is not seen: U averages it over its bins, given the values seen (mean zero still, for a
trial whose gaps do not depend on its values); a stage missing all its values pays no penalty.
"""

from __future__ import annotations

import itertools
import math
import numbers
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from marsupial_deploy_ros.planning.errors import PlanningError, brief
from marsupial_deploy_ros.planning.evaluation import deployable
from marsupial_deploy_ros.planning.planner import register_planner
from marsupial_deploy_ros.planning.planners.exact import (
    MAX_SUPPORT,
    MAX_WORK,
    ExactPlanner,
    ExactSolver,
    cached_solver,
    known_horizons,
)
from marsupial_deploy_ros.planning.problem import check_passengers_fit

if TYPE_CHECKING:
    from marsupial_deploy_ros.planning.priors import Prior
    from marsupial_deploy_ros.planning.problem import Problem, StageState

DEFAULT_BINS = 4


def check_bins(bins: object) -> int:
    """``bins`` as an int in [1, MAX_SUPPORT]; one-line PlanningError naming ``bins`` otherwise."""
    if isinstance(bins, bool) or not isinstance(bins, numbers.Integral) or not 1 <= bins <= MAX_SUPPORT:
        raise PlanningError(
            f"bins: must be an integer in [1, {MAX_SUPPORT}] (the exact solver's support limit), "
            f"got {brief(bins)}"
        ) from None
    return int(bins)


@dataclass(frozen=True)
class Bins:
    """One discrete prior's support cut into consecutive bins of about equal mass."""

    values: np.ndarray  # the prior's support, ascending
    bin_of: np.ndarray  # (len(values),) the bin of each support value
    means: np.ndarray  # (K,) E[X | bin], ascending
    masses: np.ndarray  # (K,) P(bin)

    @classmethod
    def of(cls, prior: Prior, bins: int) -> Bins:
        """A support of at most ``bins`` values is kept (a bin per value); else bin k holds the support
        values whose mass interval has its middle in [k / K, (k + 1) / K) (a middle on an edge goes by
        floating-point rounding), empty bins dropped."""
        if not getattr(prior, "discrete", False):
            raise PlanningError(f"prior: exact_binned needs discrete priors, got {prior.to_spec()}") from None
        values, probs = (np.asarray(a, dtype=np.float64) for a in prior.support())
        order = np.argsort(values, kind="stable")
        values, probs = values[order], probs[order] / probs.sum()
        middle = np.cumsum(probs) - probs / 2.0
        if values.size <= bins:
            raw = np.arange(values.size)
        else:
            raw = np.minimum((middle * bins).astype(np.int64), bins - 1)
        used, bin_of = np.unique(raw, return_inverse=True)
        masses = np.bincount(bin_of, weights=probs, minlength=used.size)
        means = np.bincount(bin_of, weights=probs * values, minlength=used.size) / masses
        return cls(values, bin_of, means, masses / masses.sum())

    def index(self, x: float) -> int:
        """The bin of the value x: its support value's bin, else the bin of the nearest support value
        below it (the first bin below the support)."""
        i = int(np.searchsorted(self.values, x, side="right")) - 1
        return int(self.bin_of[max(i, 0)])

    def prior(self) -> Prior:
        """The binned prior: each bin's mean with its mass."""
        from marsupial_deploy_ros.planning.priors import pmf

        return pmf(self.means.tolist(), self.masses.tolist())


@dataclass(frozen=True, eq=False)
class BinnedMission:
    """A problem, its binned form (``coarse``) and each point's bins."""

    problem: Problem
    bins: int
    coarse: Problem
    point_bins: tuple[tuple[Bins, ...], ...]  # [c][j]

    @classmethod
    def of(cls, problem: Problem, bins: int) -> BinnedMission:
        """Refuses (one line) a random horizon, learning priors and continuous priors."""
        bins = check_bins(bins)
        known_horizons(problem)
        if problem.learns:
            raise PlanningError(
                "prior: exact_binned needs fixed priors, not uncertain (learning) ones"
            ) from None
        by_prior: dict[int, tuple[Bins, Prior]] = {}
        rows_bins, rows_priors = [], []
        for row in problem.priors:
            rb, rp = [], []
            for prior in row:
                hit = by_prior.get(id(prior))
                if hit is None:
                    b = Bins.of(prior, bins)
                    hit = by_prior[id(prior)] = (b, b.prior())
                rb.append(hit[0])
                rp.append(hit[1])
            rows_bins.append(tuple(rb))
            rows_priors.append(tuple(rp))
        coarse = replace(problem, priors=tuple(rows_priors))
        return cls(problem, bins, coarse, tuple(rows_bins))

    def observe(self, observations: np.ndarray) -> np.ndarray:
        """(C, N) the values seen through their bins (each its bin's mean); NaN stays NaN."""
        obs = np.asarray(observations, dtype=np.float64)
        out = np.full(obs.shape, np.nan)
        for c, j in zip(*np.nonzero(np.isfinite(obs)), strict=True):
            b = self.point_bins[c][j]
            out[c, j] = b.means[b.index(float(obs[c, j]))]
        return out


_MISSIONS: list[BinnedMission] = []
_MISSIONS_SIZE = 4


def binned_mission(problem: Problem, bins: int) -> BinnedMission:
    """The BinnedMission of ``problem`` (shared while it is among the last few used: the exact
    solver's memo is keyed by the binned problem object)."""
    for i, m in enumerate(_MISSIONS):
        if m.problem is problem and m.bins == bins:
            _MISSIONS.append(_MISSIONS.pop(i))
            return m
    mission = BinnedMission.of(problem, bins)
    _MISSIONS.append(mission)
    del _MISSIONS[:-_MISSIONS_SIZE]
    return mission


@dataclass
class BinnedExactPlanner:
    """Online planner that plays the Bayes-optimal policy of the binned mission (``bins`` per prior).

    The first decision solves the binned mission (``max_work`` limits it, refused in one line when
    larger); every later decision, and every mission of the same problem, is a look-up."""

    bins: int = DEFAULT_BINS
    max_work: float = MAX_WORK
    name: str = "exact_binned"
    last_info: dict = field(default_factory=dict, init=False)
    _exact: ExactPlanner = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.bins = check_bins(self.bins)
        self._exact = ExactPlanner(max_support=MAX_SUPPORT, max_work=self.max_work)

    def check_problem(self, problem: Problem) -> None:
        """Refuse, before any solving, a problem this planner cannot play (one line)."""
        binned_mission(problem, self.bins)

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        mission = binned_mission(problem, self.bins)
        seen = replace(state, observed=mission.observe(state.observed))
        action = self._exact.decide(mission.coarse, seen)
        self.last_info = dict(self._exact.last_info)
        return action


# -- the upper bound ---------------------------------------------------------------------------------
def _solver(mission: BinnedMission, max_work: float = MAX_WORK) -> ExactSolver:
    solver = cached_solver(mission.coarse, mission.coarse.valid, MAX_SUPPORT, max_work=max_work)
    if not isinstance(solver, ExactSolver):  # pragma: no cover - BinnedMission refuses learning priors
        raise PlanningError("prior: exact_binned needs fixed priors") from None
    return solver


class _Values:
    """U and W of one trial's binned values (module docstring), memoised by solver state."""

    def __init__(self, solver: ExactSolver, seen: np.ndarray) -> None:
        self.solver, self.seen = solver, seen
        self._u: dict = {}

    def mean(self, t: int, remaining: tuple[int, ...], active: tuple) -> float:
        """W: the binned optimum from the start of stage t, before its values are seen."""
        v = self.solver.value(t, remaining, active)
        return float(v[self.solver._indices(active, self.seen)]) if active else float(v)

    def seen_value(self, t: int, remaining: tuple[int, ...], active: tuple) -> float:
        """U: the binned optimum at stage t once its values are seen (the best action's Q); the values
        of the stage the trial misses averaged over their bins."""
        key = (t, remaining, active)
        hit = self._u.get(key)
        if hit is None:
            solver = self.solver
            missing = [c for c in solver._observers(t, remaining) if math.isnan(self.seen[c, t])]
            bins = [zip(*solver.supports[c][t], strict=True) for c in missing]
            seen = self.seen.copy()
            hit = 0.0
            for combo in itertools.product(*bins):
                for c, (x, _) in zip(missing, combo, strict=True):
                    seen[c, t] = x
                best = max(q for _, q in solver.q_at(t, remaining, active, seen))
                hit += math.prod(p for _, p in combo) * best
            self._u[key] = hit
        return hit

    def term(self, t: int, remaining: tuple[int, ...], active: tuple) -> float:
        """The penalty for the information of stage t's values: U - W (0 after the last stage)."""
        if t >= self.solver.N:
            return 0.0
        return self.seen_value(t, remaining, active) - self.mean(t, remaining, active)


def _moves(solver: ExactSolver, can: np.ndarray, t: int, remaining: tuple[int, ...], active: tuple) -> list:
    """The solver's moves at stage t (``_transitions``) that deploy only where the trial can (``can``,
    ``evaluation.deployable``)."""
    return [m for m in solver._transitions(t, remaining, active) if all(can[c, t] for c in m[0])]


def binned_hindsight(mission: BinnedMission, observations: np.ndarray, max_work: float = MAX_WORK) -> float:
    """The best penalised reward of one real trial (C, N): max over feasible deployment sets (every
    passenger deployed where the trial can deploy, ``evaluation.deployable``) of the reward minus the
    penalties of the module docstring (the first stage's term included). A carrier with fewer such
    points than passengers is refused (PlanningError naming ``passengers.<carrier>``), as by
    ``baselines.hindsight_solve``."""
    solver = _solver(mission, max_work)
    obs = np.asarray(observations, dtype=np.float64)
    can = deployable(mission.problem, obs)
    for c, carrier in enumerate(mission.problem.carriers):
        check_passengers_fit(carrier, mission.problem.passengers[c], can[c])
    x = np.nan_to_num(obs.reshape(-1), nan=0.0)
    vals = _Values(solver, mission.observe(obs))
    memo: dict = {}

    def best(t: int, remaining: tuple[int, ...], active: tuple) -> float:
        if t >= solver.N:
            return 0.0
        key = (t, remaining, active)
        hit = memo.get(key)
        if hit is not None:
            return hit
        out = -math.inf
        for _, rem, items in _moves(solver, can, t, remaining, active):
            banked = sum(x[p] / (1.0 + k) for p, k, _, kept in items if not kept)
            nxt = solver.after(items)
            out = max(out, banked - vals.term(t + 1, rem, nxt) + best(t + 1, rem, nxt))
        memo[key] = out
        return out

    start = solver.start()
    return best(*start) - vals.term(*start)


def binned_path_penalty(
    mission: BinnedMission, observations: np.ndarray, deployments: np.ndarray, max_work: float = MAX_WORK
) -> float:
    """The total penalty (first stage's term included) along one deployment set (C, N) of a trial:
    its reward minus this has the planner's expected reward as its mean (a control variate). A set
    that keeps passengers aboard (a planner forced where the trial misses the value) or is off the
    solver's moves (a deployment there) is refused in one line naming ``deployments``."""
    solver = _solver(mission, max_work)
    obs = np.asarray(observations, dtype=np.float64)
    can = deployable(mission.problem, obs)
    dep = np.asarray(deployments, dtype=bool)
    aboard = np.asarray(mission.problem.passengers) - dep.sum(axis=1)
    if np.any(aboard > 0):
        c = int(np.argmax(aboard > 0))
        raise PlanningError(
            f"deployments: carrier {mission.problem.carriers[c]} keeps {aboard[c]} passengers aboard; "
            "the binned penalty charges sets that deploy every passenger"
        ) from None
    vals = _Values(solver, mission.observe(obs))
    _, remaining, active = solver.start()
    total = vals.term(0, remaining, active)
    for t in range(solver.N):
        deploy = tuple(int(c) for c in np.flatnonzero(dep[:, t]))
        moves = {tuple(move): (rem, items) for move, rem, items in _moves(solver, can, t, remaining, active)}
        if deploy not in moves:
            raise PlanningError(
                f"deployments: stage {t} deploys {list(deploy)}, not a feasible action"
            ) from None
        remaining, items = moves[deploy]
        active = solver.after(items)
        total += vals.term(t + 1, remaining, active)
    return total


register_planner("exact_binned", BinnedExactPlanner)
