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

Truncated team missions (``truncated_team``): a recorded team scenario (e.g. the SubT team) cut to
each carrier's first n valid stages, with its own conflicts among the kept points and each prior
coarsened to a few values (``coarsened``), small enough for ``exact``.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

from marsupial_deploy_ros.planning.conflicts import MAX_POINTS, Conflicts, check_points
from marsupial_deploy_ros.planning.errors import PlanningError, brief
from marsupial_deploy_ros.planning.priors import pmf, poisson
from marsupial_deploy_ros.planning.problem import Problem

SUPPORT = 10
# The most random overlaps one instance draws (the figures sweep 0 to 20): each is at least a pair of
# the instance's points, at most MAX_POINTS of them, so a larger count only repeats pairs; it is a typo
# that would keep the drawing going for ever, never an instance.
MAX_OVERLAPS = MAX_POINTS


def check_overlaps(count: object, field: str = "overlaps") -> int:
    """A random-overlap count: an integer in 0..MAX_OVERLAPS; else one PlanningError naming `field`."""
    if isinstance(count, bool) or not isinstance(count, int | np.integer) or not 0 <= count <= MAX_OVERLAPS:
        raise PlanningError(f"{field}: must be an integer in 0..{MAX_OVERLAPS}, got {brief(count)}") from None
    return int(count)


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
    overlaps = check_overlaps(overlaps)
    check_points(carriers, stages)  # before any overlap is drawn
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


def _quantile_bins(prior, support: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(sorted values, their probs, each bin's mean, each bin's mass) of ``support`` equal-mass bins."""
    if isinstance(support, bool) or not isinstance(support, int) or support < 1:
        raise PlanningError(f"support: must be an integer >= 1, got {brief(support)}") from None
    values, probs = (np.asarray(a, dtype=float) for a in prior.support())
    order = np.argsort(values, kind="stable")
    values, probs = values[order], probs[order] / probs.sum()
    hi = np.cumsum(probs)
    lo = hi - probs
    edges = np.linspace(0.0, 1.0, support + 1)
    # w[k, i]: the part of atom i's mass interval [lo_i, hi_i] inside bin k's [edges_k, edges_k+1].
    w = np.clip(np.minimum(hi[None], edges[1:, None]) - np.maximum(lo[None], edges[:-1, None]), 0.0, None)
    mass = w.sum(axis=1)
    means = np.round((w @ values) / np.where(mass > 0, mass, 1.0), 9)
    return values, probs, means, mass


def coarsened(prior, support: int):
    """``prior`` as a pmf on ``support`` equal-probability quantile bins, each at its conditional mean.

    The mean is kept exactly; the spread shrinks (a mean-preserving contraction), so the value of
    waiting for a high value is somewhat lower than under ``prior``. An atom that straddles bin
    edges is split between them in proportion to its mass; bins that land on the same value merge.
    """
    _, _, means, mass = _quantile_bins(prior, support)
    merged: dict[float, float] = {}
    for v, m in zip(means[mass > 0], mass[mass > 0], strict=True):
        merged[float(v)] = merged.get(float(v), 0.0) + float(m)
    total = sum(merged.values())
    return pmf(list(merged), [m / total for m in merged.values()])


def coarse_observations(problem: Problem, support: int, observations: np.ndarray) -> np.ndarray:
    """A trial of ``problem`` (C, N) seen through ``coarsened(prior, support)``: each value replaced by
    its bin's value (NaN stays NaN).

    A value goes to the bin holding the middle of its atom's probability mass, so a policy of the
    coarsened problem can be played on the real values (its decisions see only the bins)."""
    obs = np.asarray(observations, dtype=float)
    if obs.shape != (problem.n_carriers, problem.stages):
        raise PlanningError(
            f"observations: must have shape ({problem.n_carriers}, {problem.stages}), got {obs.shape}"
        ) from None
    out = np.full(obs.shape, np.nan)
    bins: dict[int, tuple] = {}
    for c, j in zip(*np.nonzero(np.isfinite(obs)), strict=True):
        prior = problem.priors[c][j]
        if id(prior) not in bins:
            bins[id(prior)] = _quantile_bins(prior, support)
        values, probs, means, _ = bins[id(prior)]
        i = int(np.searchsorted(values, obs[c, j]))
        if i >= values.size or values[i] != obs[c, j]:
            raise PlanningError(
                f"observations[{problem.carriers[c]}][{j}]: {obs[c, j]} is not in the prior's support"
            ) from None
        middle = float(np.cumsum(probs)[i] - probs[i] / 2)
        out[c, j] = means[min(int(middle * support), support - 1)]
    return out


def truncated_team(
    problem: Problem, stages_per_carrier: int, support: int | None = None, passengers: int | None = None
) -> Problem:
    """A team mission cut to each carrier's first ``stages_per_carrier`` valid stages.

    The stages keep their places (staggered starts stay staggered): the result spans the stages from
    the first carrier's start to the last kept stage, every other point invalid. The conflicts are
    the original ones among the kept points. ``support``: each carrier's (stationary) prior coarsened
    to that many values (``coarsened``), so ``exact`` can solve it; ``passengers`` overrides D.
    """
    n = stages_per_carrier
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise PlanningError(f"stages_per_carrier: must be an integer >= 1, got {brief(n)}") from None
    if any(any(p is not row[0] for p in row) for row in problem.priors):
        raise PlanningError("prior: truncated_team needs one prior per carrier for every stage") from None
    C, N = problem.n_carriers, problem.stages
    keep = np.zeros((C, N), dtype=bool)
    for c in range(C):
        stages = np.flatnonzero(problem.valid[c])[:n]
        keep[c, stages] = True
    cols = np.flatnonzero(keep.any(axis=0))
    first, last = int(cols[0]), int(cols[-1]) + 1
    width = last - first
    valid = keep[:, first:last]
    idx = np.array([c * N + j for c in range(C) for j in range(first, last)], dtype=np.int64)
    adj = np.asarray(problem.conflicts.adjacency, dtype=bool)[np.ix_(idx, idx)].copy()
    flat = valid.reshape(-1)
    adj[~flat] = False
    adj[:, ~flat] = False
    shifted = (frozenset((c, j - first) for c, j in o if keep[c, j]) for o in problem.conflicts.overlaps)
    overlaps = tuple(o for o in shifted if len(o) > 1)
    conflicts = Conflicts(adj, overlaps, C, width)
    priors = [row[0] if support is None else coarsened(row[0], support) for row in problem.priors]
    d = [int(v) for v in problem.passengers] if passengers is None else passengers
    return Problem.stationary(problem.carriers, d, width, priors, conflicts, valid)
