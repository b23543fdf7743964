"""Sweeps: many trials of many planners, on any ``concurrent.futures.Executor``, and their statistics.

A sweep is a list of picklable work units mapped by a module-level function. ``None`` as the executor
runs them in this process, in order. ``executor_for`` makes the default pool (worker processes
started by a fork server, so none is forked from a process whose threads hold locks) or connects to
a Dask scheduler, whose ``Client.get_executor()`` is an Executor, so the same sweep runs on a
cluster unchanged. Results do not depend on the executor: every work unit carries its own seeds.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import re
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from scipy import stats

from marsupial_deploy_ros.planning.errors import PlanningError, brief
from marsupial_deploy_ros.planning.evaluation import (
    TrialResult,
    check_last,
    check_observations,
    check_seed,
    evaluate_one,
    sample_ends,
    sample_trials,
)
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.problem import Problem

J = TypeVar("J")
# a Dask scheduler address: scheme://location (tcp://host:8786, inproc://..., tls://...) or host:port
_ADDRESS = re.compile(r"(?:tcp|tls|inproc|ucx|ws|wss)://\S+|[A-Za-z0-9._\-\[\]:]+:\d{1,5}")
R = TypeVar("R")


def mean_sem(values: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error of the mean (ddof = 1; 0 for a single value, NaN for none)."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return math.nan, math.nan
    return float(v.mean()), float(stats.sem(v)) if v.size > 1 else 0.0


@contextlib.contextmanager
def executor_for(
    workers: int = 1, scheduler: str | None = None, connect_timeout: float = 10.0
) -> Iterator[Executor | None]:
    """The executor of a sweep: Dask at ``scheduler`` (an address), else ``workers`` worker processes.

    Yields None for one worker and no scheduler (run in this process). Closes what it opened.
    """
    if scheduler is not None:
        if not _ADDRESS.fullmatch(scheduler):
            raise PlanningError(
                f"--scheduler: expected an address like tcp://host:8786, got {brief(scheduler)}"
            ) from None
        try:
            from dask.distributed import Client
        except ImportError:  # pragma: no cover - dask ships with the pinned install
            raise PlanningError("--scheduler: dask[distributed] is not installed") from None
        try:
            client = Client(scheduler, timeout=connect_timeout)
        except Exception as exc:
            raise PlanningError(f"--scheduler: cannot connect to {scheduler}: {exc}") from None
        try:
            yield client.get_executor()
        finally:
            client.close()
        return
    workers = max(1, min(int(workers), os.cpu_count() or 1))
    if workers == 1:
        yield None
        return
    context = multiprocessing.get_context("forkserver")  # no fork of a threaded (ROS, Dask) process
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        yield pool


def run_jobs(fn: Callable[[J], R], jobs: Iterable[J], executor: Executor | None = None) -> Iterator[R]:
    """``fn(job)`` for every job: in order without an executor, else as the results complete."""
    if executor is None:
        for job in jobs:
            yield fn(job)
        return
    futures = [executor.submit(fn, job) for job in jobs]
    for future in as_completed(futures):
        yield future.result()


@dataclass
class EvaluationResult:
    """Trials of one algorithm on one problem; ``algorithm`` carries a label like "oracle(bound)"."""

    algorithm: str
    mean_reward: float
    sem: float
    trials: list[TrialResult]

    @property
    def rewards(self) -> np.ndarray:
        return np.array([t.reward for t in self.trials], dtype=np.float64)


def _trial(args: tuple) -> tuple[int, TrialResult]:
    index, problem, algorithm, obs, seed, iterations, time_budget, options, last = args
    return index, evaluate_one(problem, algorithm, obs, seed, iterations, time_budget, last, **options)


def evaluate(
    problem: Problem,
    algorithm: str,
    trials: Sequence[np.ndarray] | int,
    seed: int = 0,
    iterations: int | None = None,
    time_budget: float | None = None,
    *,
    workers: int = 1,
    executor: Executor | None = None,
    progress: Callable[[int], None] | None = None,
    ends: Sequence[np.ndarray] | None = None,
    **options: Any,
) -> EvaluationResult:
    """Evaluate ``algorithm`` on observation trials (or ``trials`` sampled ones, with ``seed``).

    Trial i uses a fresh planner with seed ``seed + i``. The trials run on ``executor`` when given,
    else in ``workers`` worker processes. ``progress(k)`` is called with the number of trials just
    finished. The result lists the trials in input order, whatever ran them. ``ends`` (one (C,) array
    per trial: the last stage each carrier reaches, see run_trial) defaults to draws from the
    carriers' horizons with ``seed`` (every stage when no horizon has a hazard).
    """
    check_seed(seed)
    if isinstance(trials, int | np.integer) and not isinstance(trials, bool):
        trials = sample_trials(problem, int(trials), seed)
    trials = [check_observations(problem, t, f"trials[{i}]") for i, t in enumerate(trials)]
    if ends is None:
        ends = sample_ends(problem, len(trials), seed)
    if len(ends) != len(trials):
        raise PlanningError(f"ends: {len(ends)} given for {len(trials)} trials") from None
    ends = [check_last(problem, e, f"ends[{i}]") for i, e in enumerate(ends)]
    # Validate the name and options once, in this process, before any work.
    make_planner(algorithm, seed=seed, iterations=iterations, time_budget=time_budget, **options)
    jobs = [
        (i, problem, algorithm, t, seed + i, iterations, time_budget, options, e)
        for i, (t, e) in enumerate(zip(trials, ends, strict=True))
    ]
    results: list[TrialResult | None] = [None] * len(jobs)
    with contextlib.ExitStack() as stack:
        if executor is None:
            executor = stack.enter_context(executor_for(min(int(workers), len(jobs) or 1)))
        for index, res in run_jobs(_trial, jobs, executor):
            results[index] = res
            if progress:
                progress(1)
    done = [r for r in results if r is not None]
    mean, sem = mean_sem([r.reward for r in done])
    labels = {r.label for r in done if r.label}
    label = algorithm
    if any(lab and lab != algorithm for lab in labels):
        label = sorted(lab for lab in labels if lab != algorithm)[0]
    return EvaluationResult(label, mean, sem, done)
