"""Seeded problem instances: random small instances and the thesis's Fig. 4.2 set-up (one overlap generator).

Random small instances (for the optimality benchmark against ``exact``): 2-3 carriers, D = 1-3
passengers each, N = 5-7 stages, a Poisson(lam) prior with lam uniform in [2, 4], and 3-5 random
overlaps. The prior is Poisson *truncated to its 10 most probable values and renormalised* (an
explicit ``pmf`` prior), so the exact solver needs no truncation of its own and every planner,
the sampled trials and the exact optimum all use the same distribution.

An overlap is a set of points of 2..C *distinct* carriers (thesis Sec. 4.2: a carrier does not
conflict with itself), each at a uniformly random stage; its size is uniform in 2..C (or 2..max_size).
The same seed always gives the same instance.

Fig. 4.2 set-up (thesis Sec. 4.3.2): 4 carriers, D = 3, N = 10, Poisson(lam = 4) (not truncated),
``overlaps`` random overlaps drawn the same way, fixed over the trials. The thesis does not state lam
nor the distribution of its overlaps; these are our choices (docs/reproduction.md says why).
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.priors import pmf, poisson
from marsupial_deploy_ros.planning.problem import Problem

SUPPORT = 10


def truncated_poisson(lam: float, support: int = SUPPORT):
    """Poisson(lam) restricted to its ``support`` most probable values, renormalised (a pmf prior)."""
    if not lam > 0:
        raise PlanningError(f"lam: must be > 0, got {lam}") from None
    x = np.arange(int(lam + 20 * np.sqrt(lam) + 20))
    p = stats.poisson.pmf(x, lam)
    keep = np.sort(np.argsort(-p, kind="stable")[:support])
    probs = p[keep] / p[keep].sum()
    probs = probs / probs.sum()
    return pmf([float(v) for v in x[keep]], [float(v) for v in probs])


def random_overlaps(
    rng: np.random.Generator, carriers: int, stages: int, count: int, max_size: int | None = None
) -> list[list[tuple[int, int]]]:
    """``count`` overlaps, each on 2..max_size distinct carriers at uniformly random stages."""
    if carriers < 2:
        return []
    top = carriers if max_size is None else max(2, min(max_size, carriers))
    out = []
    for _ in range(count):
        size = int(rng.integers(2, top + 1))
        cs = np.sort(rng.choice(carriers, size=size, replace=False))
        out.append([(int(c), int(rng.integers(stages))) for c in cs])
    return out


def random_instance(seed: int) -> Problem:
    """A random small instance (module docstring); carriers named r1, r2, ..."""
    rng = np.random.default_rng(seed)
    carriers = int(rng.integers(2, 4))
    passengers = int(rng.integers(1, 4))
    stages = int(rng.integers(5, 8))
    lam = float(rng.uniform(2.0, 4.0))
    count = int(rng.integers(3, 6))
    overlaps = random_overlaps(rng, carriers, stages, count)
    ids = [f"r{c + 1}" for c in range(carriers)]
    conflicts = Conflicts.from_overlaps(overlaps, carriers, stages)
    return Problem.stationary(ids, passengers, stages, truncated_poisson(lam), conflicts)


def random_instances(count: int, seed: int = 0) -> list[Problem]:
    """``count`` random small instances with seeds seed, seed + 1, ..."""
    return [random_instance(seed + i) for i in range(count)]


def fig42_problem(
    overlaps: int,
    seed: int = 0,
    carriers: int = 4,
    passengers: int = 3,
    stages: int = 10,
    lam: float = 4.0,
    max_size: int | None = None,
) -> Problem:
    """The thesis's Fig. 4.2 set-up with ``overlaps`` random overlaps (seeded).

    The overlaps of ``k`` and ``k + 1`` share their first ``k`` (one seeded sequence), so a sweep over
    the overlap count adds conflicts to the same instance. ``max_size`` caps the points per overlap.
    """
    if overlaps < 0:
        raise PlanningError(f"overlaps: must be >= 0, got {overlaps}") from None
    rng = np.random.default_rng(seed)
    ov = random_overlaps(rng, carriers, stages, int(overlaps), max_size)
    ids = [f"r{c + 1}" for c in range(carriers)]
    conflicts = Conflicts.from_overlaps(ov, carriers, stages)
    return Problem.stationary(ids, passengers, stages, poisson(lam), conflicts)


def describe(problem: Problem) -> dict:
    """A short JSON-able description of an instance."""
    prior = problem.priors[0][0]
    return {
        "carriers": len(problem.carriers),
        "passengers": [int(p) for p in problem.passengers],
        "stages": problem.stages,
        "prior": prior.to_spec(),
        "overlaps": [sorted([list(p) for p in o]) for o in problem.conflicts.overlaps],
    }
