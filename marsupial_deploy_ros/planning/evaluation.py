"""Stepping a mission and scoring it: the one place that runs planners against observations.

``decide_stage`` is the single stepping function: the evaluation loop and the ROS coordinator both
call it, so the planner node's decisions equal ``evaluate``'s. Feasibility is enforced here,
outside the planner: no deployment at an invalid stage or without passengers, and forced
deployments (r >= n) whatever the planner says. Hindsight planners (``solve``) get the whole
observation matrix and their deployment set is checked for feasibility.
"""

from __future__ import annotations

import time
from collections.abc import Generator
from dataclasses import dataclass, field

import numpy as np

from marsupial_deploy_ros.planning.errors import PlanningError, brief
from marsupial_deploy_ros.planning.learning import completed
from marsupial_deploy_ros.planning.planner import is_hindsight, make_planner
from marsupial_deploy_ros.planning.priors import PointPriors
from marsupial_deploy_ros.planning.problem import Problem, StageState
from marsupial_deploy_ros.planning.stage_view import StageView

# The most trials one run samples: each is a (C, N) observation matrix held in memory until the run
# ends (1,000,000 trials of 40 decision points: about 320 MB), and a planner decides every stage of
# each, so a larger count is a mistake, never a run that finishes.
MAX_TRIALS = 1_000_000


@dataclass
class TrialResult:
    """One mission: deployments (C, N) bool, reward (with conflicts), wall time of each decide.

    ``last`` (C,) is the last stage each carrier reached (N - 1 unless its horizon ended early) and
    ``aboard`` (C,) the passengers it still carried at the end (reported, not lost; no reward).
    """

    deployments: np.ndarray
    reward: float
    decide_seconds: list[float] = field(default_factory=list)
    observations: np.ndarray | None = None
    label: str | None = None  # e.g. "oracle(bound)" when a hindsight search hit its budget
    last: np.ndarray | None = None
    aboard: np.ndarray | None = None
    prepare_seconds: list[float] = field(default_factory=list)  # wall time of each prepare_stage


def check_seed(seed: int, field_name: str = "seed") -> int:
    """Seeds are integers >= 0 (numpy generators reject negative ones)."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise PlanningError(f"{field_name}: must be an integer >= 0, got {brief(seed)}") from None
    return int(seed)


def check_trials(count: object, field_name: str = "trials") -> int:
    """A trial count: an integer in 0..MAX_TRIALS, the one limit of every run's trials (checked by
    ``sample_trials`` and ``sample_ends``, and by each command before it does any work)."""
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or count < 0:
        raise PlanningError(f"{field_name}: must be an integer >= 0, got {brief(count)}") from None
    if count > MAX_TRIALS:
        raise PlanningError(f"{field_name}: must be <= {MAX_TRIALS}, got {brief(count)}") from None
    return int(count)


def sample_trials(problem: Problem, count: int, seed: int) -> list[np.ndarray]:
    """``count`` observation matrices (C, N) sampled from the priors; NaN at invalid stages.

    An uncertain prior (planning.learning) first draws the trial's world from its hyperprior (one per
    trial, shared by the carriers holding that prior object), then the values from that world.
    """
    count = check_trials(count)
    check_seed(seed)
    rng = np.random.default_rng(seed)
    C, N = len(problem.carriers), problem.stages
    points = PointPriors([p for row in problem.priors for p in row])
    valid = np.asarray(problem.valid, dtype=bool).reshape(-1)
    out = []
    for _ in range(count):
        x = points.sample_trial(rng)
        x[~valid] = np.nan
        out.append(x.reshape(C, N))
    return out


def sample_ends(problem: Problem, count: int, seed: int) -> list[np.ndarray]:
    """``count`` arrays (C,): the last stage each carrier reaches, drawn from its horizon with a stream of
    its own (so the same seed gives the same observations with or without a hazard)."""
    count = check_trials(count)
    check_seed(seed)
    rng = np.random.default_rng([seed, 0x4A7A])
    N = problem.stages
    return [np.array([h.sample_last(rng, N) for h in problem.horizons], dtype=np.int64) for _ in range(count)]


def check_last(problem: Problem, last: np.ndarray | None, field_name: str = "last") -> np.ndarray:
    """(C,) int in 0..N-1 (default N - 1: every carrier reaches its last stage)."""
    C, N = len(problem.carriers), problem.stages
    if last is None:
        return np.full(C, N - 1, dtype=np.int64)
    arr = np.asarray(last)
    if arr.shape != (C,) or not np.issubdtype(arr.dtype, np.integer) or np.any((arr < 0) | (arr >= N)):
        raise PlanningError(
            f"{field_name}: must be {C} stage indices in 0..{N - 1}, got {brief(last)}"
        ) from None
    return arr.astype(np.int64)


def reached(observations: np.ndarray, last: np.ndarray) -> np.ndarray:
    """The observations with the stages after each carrier's last one marked invalid (NaN)."""
    obs = np.array(observations, dtype=np.float64)
    beyond = np.arange(obs.shape[1])[None, :] > np.asarray(last)[:, None]
    obs[beyond] = np.nan
    return obs


def deployable(problem: Problem, observations: np.ndarray) -> np.ndarray:
    """(C, N) bool: the points a trial can deploy at, a valid stage of the schedule with an observed
    (not NaN) value."""
    return np.asarray(problem.valid, dtype=bool) & ~np.isnan(np.asarray(observations, dtype=np.float64))


def check_observations(
    problem: Problem, observations: np.ndarray, field_name: str = "observations"
) -> np.ndarray:
    """(C, N) float array; finite and >= 0 wherever the schedule is valid and the value given."""
    C, N = len(problem.carriers), problem.stages
    obs = np.asarray(observations, dtype=np.float64)
    if obs.shape != (C, N):
        raise PlanningError(f"{field_name}: shape must be ({C}, {N}), got {obs.shape}") from None
    bad = ~np.isnan(obs) & (~np.isfinite(obs) | (obs < 0))
    if bad.any():
        c, j = map(int, np.argwhere(bad)[0])
        raise PlanningError(
            f"{field_name}[{problem.carriers[c]}][{j}]: must be finite and >= 0, got {obs[c, j]}"
        ) from None
    return obs


def decide_stage(problem: Problem, planner, state: StageState) -> np.ndarray:
    """The planner's joint action for ``state.stage``, made feasible: (action & allowed) | forced."""
    C = len(problem.carriers)
    action = np.asarray(planner.decide(problem, state), dtype=bool).reshape(C)
    return StageView.of(problem, state).enforce(action)


def prepare_stage(problem: Problem, planner, state: StageState) -> int:
    """Between decision points, after ``state.stage`` is decided and before the next stage's values
    arrive: get the planner ready for that decision, off its path. The online planners plan with the
    posterior predictives through the problem's tables (StageView), so their preparation is the
    tables' (``ThresholdTables.prepare``: the next stage's refitted posteriors and their thresholds);
    decisions are the same with or without it. ``before_start(problem)`` as the state prepares the
    first decision. Returns the number of posteriors prepared (0 for a problem that does not learn
    and for a hindsight planner)."""
    return completed(preparing_stage(problem, planner, state))


def preparing_stage(problem: Problem, planner, state: StageState) -> Generator[None, None, int]:
    """``prepare_stage`` in steps (``ThresholdTables.preparing``): yields between them and returns its
    result; a caller may stop between two steps (nothing prepared is used then)."""
    if not problem.learns or is_hindsight(planner):
        return 0
    return (yield from problem.tables.preparing(state))


def prepare_last(problem: Problem, planner, state: StageState, missing: int) -> int:
    """While stage ``state.stage``'s decision waits for carrier ``missing``'s point only (its value NaN
    in ``state.observed``, its schedule in ``state.valid``), with ``learning: team``: get that
    decision ready for each likely value of it (``ThresholdTables.prepare_last``: the team's refitted
    posteriors and their thresholds); decisions are the same with or without it. Returns the number
    of posteriors prepared (0 when the carrier learns alone or the problem does not refit)."""
    return completed(preparing_last(problem, planner, state, missing))


def preparing_last(problem: Problem, planner, state: StageState, missing: int) -> Generator[None, None, int]:
    """``prepare_last`` in steps (``ThresholdTables.preparing_last``), as ``preparing_stage``."""
    if not problem.learns or is_hindsight(planner):
        return 0
    return (yield from problem.tables.preparing_last(state, missing))


def before_start(problem: Problem) -> StageState:
    """The state before the first stage (stage -1): nothing seen, deployed or decided yet."""
    C, N = len(problem.carriers), problem.stages
    return StageState(
        stage=-1,
        observed=np.full((C, N), np.nan),
        valid=np.asarray(problem.valid, dtype=bool).copy(),
        deployed=np.zeros((C, N), dtype=bool),
        remaining=np.asarray(problem.passengers, dtype=np.int64).copy(),
    )


def stage_state(problem: Problem, observations: np.ndarray, deployed: np.ndarray, stage: int) -> StageState:
    """What an online planner may see at ``stage``: values at stages <= stage, the schedule with the
    actual validity now (valid and observed), past deployments and passengers left."""
    obs = np.asarray(observations, dtype=np.float64)
    valid = np.asarray(problem.valid, dtype=bool).copy()
    valid[:, stage] &= ~np.isnan(obs[:, stage])
    seen = obs.copy()
    seen[:, stage + 1 :] = np.nan
    seen[~valid] = np.nan
    dep = np.asarray(deployed, dtype=bool).copy()
    dep[:, stage:] = False
    remaining = np.asarray(problem.passengers, dtype=np.int64) - dep.sum(axis=1)
    return StageState(stage=stage, observed=seen, valid=valid, deployed=dep, remaining=remaining)


def run_trial(
    problem: Problem,
    planner,
    observations: np.ndarray,
    last: np.ndarray | None = None,
    prepare: bool = False,
) -> TrialResult:
    """Run one mission: every stage through ``decide_stage`` (or ``solve`` for hindsight planners).

    ``last`` (C,): the last stage each carrier reaches (a random horizon's draw); the stages after it
    are not reached (invalid, and unknown to the planner until then). Passengers not deployed by then
    are reported in ``aboard``; the reward counts only what was deployed. ``prepare``: before the
    first decision and between two decisions ``prepare_stage`` runs (as the planner node does),
    timed apart from the decisions.
    """
    full = check_observations(problem, observations)
    C, N = len(problem.carriers), problem.stages
    last = check_last(problem, last)
    obs = reached(full, last)
    prepared: list[float] = []
    if is_hindsight(planner):
        t0 = time.perf_counter()
        dep = np.asarray(planner.solve(problem, obs), dtype=bool).reshape(C, N)
        seconds = [time.perf_counter() - t0]
        if np.any(dep & ~deployable(problem, obs)):
            raise PlanningError(f"{planner.name}: deployed at an invalid stage") from None
        if np.any(dep.sum(axis=1) > np.asarray(problem.passengers)):
            raise PlanningError(f"{planner.name}: deployed more passengers than a carrier has") from None
        label = getattr(planner, "label", None)
    else:
        dep = np.zeros((C, N), dtype=bool)
        seconds = []
        if prepare:
            t0 = time.perf_counter()
            prepare_stage(problem, planner, before_start(problem))
            prepared.append(time.perf_counter() - t0)
        for j in range(N):
            state = stage_state(problem, obs, dep, j)
            gone = last < j  # missions that have ended: known from now on, as a `last` point tells the node
            if gone.any():
                state.valid[gone, j:] = False
            t0 = time.perf_counter()
            dep[:, j] = decide_stage(problem, planner, state)
            seconds.append(time.perf_counter() - t0)
            if prepare and j + 1 < N:
                t0 = time.perf_counter()
                prepare_stage(problem, planner, state)
                prepared.append(time.perf_counter() - t0)
        label = None
    reward = float(problem.conflicts.reward(np.nan_to_num(obs, nan=0.0), dep))
    aboard = np.asarray(problem.passengers, dtype=np.int64) - dep.sum(axis=1)
    return TrialResult(dep, reward, seconds, full, label, last, aboard, prepared)


def evaluate_one(
    problem: Problem,
    algorithm: str,
    observations: np.ndarray,
    seed: int,
    iterations: int | None = None,
    time_budget: float | None = None,
    last: np.ndarray | None = None,
    prepare: bool = False,
    **options,
) -> TrialResult:
    """One trial with a fresh planner made with ``seed`` (evaluate passes seed + trial index);
    ``last``: where each carrier's horizon ends, ``prepare``: prepare between decisions (run_trial)."""
    planner = make_planner(algorithm, seed=seed, iterations=iterations, time_budget=time_budget, **options)
    return run_trial(problem, planner, observations, last, prepare)
