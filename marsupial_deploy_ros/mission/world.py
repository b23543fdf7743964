"""The thesis's 2D Poisson world: features of a stationary Poisson point process, carrier paths,
and whole simulated missions (ROS-free; the carrier_simulator node and the synthetic recording).

Each carrier drives a path of decision points; at stage j it counts the features within
``sensing_radius`` of its position, so every value is Poisson(lam) distributed (lam = intensity *
pi * sensing_radius**2), and points whose sensing disks intersect share features (the thesis's
overlaps: the planner's ``conflict_radius`` = 2 * sensing_radius).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

# The largest mean feature count of a world: a few hundred MB of features and a count over them at
# every decision point (a mistyped lam, step or sensing radius cannot exhaust memory).
MAX_FEATURES = 10**7


@dataclass(frozen=True)
class PoissonWorld:
    """Feature locations (K, 2) of a stationary Poisson point process, and the sensing radius."""

    features: np.ndarray
    sensing_radius: float

    @classmethod
    def sample(
        cls, rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, lam: float, sensing_radius: float
    ) -> PoissonWorld:
        """Features in the box [lo, hi] with intensity lam / (pi r^2) (lam = mean count per disk).
        ValueError if the mean count is not finite or above MAX_FEATURES."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        disk = math.pi * sensing_radius * sensing_radius  # inf, not OverflowError, for a huge radius
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            mean = float(np.float64(lam) / disk * np.prod(hi - lo))
        if not math.isfinite(mean):
            raise ValueError(f"the world's feature count overflows (at most {MAX_FEATURES:g} features)")
        if mean > MAX_FEATURES:
            raise ValueError(f"the world would hold about {mean:.3g} features (at most {MAX_FEATURES:g})")
        count = int(rng.poisson(mean))
        return cls(rng.uniform(lo, hi, size=(count, 2)), float(sensing_radius))

    def count(self, xy: Sequence[float]) -> int:
        """Number of features within the sensing radius of xy."""
        if self.features.size == 0:
            return 0
        d2 = np.sum((self.features - np.asarray(xy[:2], float)) ** 2, axis=1)
        return int(np.count_nonzero(d2 <= self.sensing_radius**2))


def carrier_paths(
    carriers: int,
    stages: int,
    rng: np.random.Generator,
    step: float = 2.5,
    spread: float = 0.6,
    turn_std: float = 0.25,
) -> np.ndarray:
    """(C, N, 3) decision points: carriers leave the origin fanned out by `spread` radians and
    drive `step` metres per stage, turning by N(0, turn_std) radians at each stage (z = 0)."""
    out = np.zeros((carriers, stages, 3))
    for c in range(carriers):
        heading = (c - (carriers - 1) / 2) * spread
        xy = np.zeros(2)
        for j in range(stages):
            xy = xy + step * np.array([math.cos(heading), math.sin(heading)])
            out[c, j, :2] = xy
            heading += rng.normal(0.0, turn_std)
    return out


@dataclass
class SimulatedMission:
    """Values (C, N) (NaN where invalid), validity (C, N), positions (C, N, 3) of one world."""

    values: np.ndarray
    valid: np.ndarray
    positions: np.ndarray
    world: PoissonWorld


def simulate_mission(
    carriers: int,
    stages: int,
    lam: float,
    seed: int,
    sensing_radius: float = 1.0,
    step: float = 2.5,
    spread: float = 0.6,
    turn_std: float = 0.25,
    invalid_probability: float = 0.0,
    invalid: np.ndarray | None = None,
) -> SimulatedMission:
    """A whole mission of the 2D Poisson world, deterministic in `seed`.

    `invalid` ((C, N) bool) forces invalid stages (e.g. a late start); `invalid_probability`
    marks further stages invalid at random.
    """
    rng = np.random.default_rng(seed)
    with np.errstate(over="ignore", invalid="ignore"):  # a huge step: PoissonWorld.sample refuses it
        positions = carrier_paths(carriers, stages, rng, step, spread, turn_std)
    xy = positions[..., :2].reshape(-1, 2)
    margin = sensing_radius + 1e-9
    world = PoissonWorld.sample(rng, xy.min(axis=0) - margin, xy.max(axis=0) + margin, lam, sensing_radius)
    values = np.array([[float(world.count(positions[c, j])) for j in range(stages)] for c in range(carriers)])
    valid = rng.random((carriers, stages)) >= invalid_probability
    if invalid is not None:
        valid &= ~np.asarray(invalid, dtype=bool)
    values[~valid] = np.nan
    return SimulatedMission(values, valid, positions, world)
