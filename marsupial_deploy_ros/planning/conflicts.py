"""Deployment conflicts between carriers (thesis Sec. 4.2: the overlap set O and the 1/p penalty).

An overlap is a set of (carrier, stage) points. Two deployed points conflict when they share at least
one overlap; a deployment at a point with value x earns x / (1 + k), k = the number of *other*
deployed points in conflict with it. Everything is computed from one boolean adjacency matrix over
the points p = c * N + j, so rewards of many deployment sets are one matrix product.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from marsupial_deploy_ros.planning.errors import PlanningError, brief, carrier_index

# At most this many decision points C * N: the adjacency is a dense (C*N, C*N) matrix.
MAX_POINTS = 20_000
# Largest |coordinate| and conflict radius (metres): squared distances between such points stay finite
# and well inside float64 (a radius of 1e200 or a position of 1e308 would overflow them).
MAX_COORDINATE = 1e12
MAX_RADIUS = MAX_COORDINATE


def check_radius(radius: Any, field: str = "conflict_radius") -> float:
    """`radius` as a float in [0, MAX_RADIUS]; one-line PlanningError naming `field` otherwise."""
    if isinstance(radius, bool) or not isinstance(radius, int | float | np.integer | np.floating):
        raise PlanningError(f"{field}: must be a number, got {brief(radius)}") from None
    r = float(radius)
    if not math.isfinite(r) or r < 0:
        raise PlanningError(f"{field}: must be a finite number >= 0, got {r}") from None
    if r > MAX_RADIUS:
        raise PlanningError(
            f"{field}: must be a finite number <= {MAX_RADIUS:g} (metres), got {r:g}"
        ) from None
    return r


def check_coordinate(value: Any, field: str) -> float:
    """One position coordinate as a float with |value| <= MAX_COORDINATE; PlanningError otherwise."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise PlanningError(f"{field}: must be a finite number, got {brief(value)}") from None
    x = float(value)
    if not math.isfinite(x) or abs(x) > MAX_COORDINATE:
        raise PlanningError(
            f"{field}: must be a finite number within +-{MAX_COORDINATE:g} (metres), got {x:g}"
        ) from None
    return x


def usable_position(xyz: Any) -> bool:
    """True when `xyz` is three finite coordinates within +-MAX_COORDINATE (a point that can conflict)."""
    try:
        return len(xyz) == 3 and all(math.isfinite(float(v)) and abs(float(v)) <= MAX_COORDINATE for v in xyz)
    except (TypeError, ValueError, OverflowError):
        return False


def check_points(carriers: int, stages: int) -> None:
    """Refuse more decision points than MAX_POINTS (the one size limit of a problem or scenario)."""
    if carriers * stages > MAX_POINTS:
        raise PlanningError(
            f"stages: {carriers} carriers x {brief(stages)} stages = {brief(carriers * stages)} decision "
            f"points (limit {MAX_POINTS})"
        ) from None


@dataclass(frozen=True, eq=False)
class Conflicts:
    """Conflict structure of a mission with C carriers and N stages."""

    adjacency: np.ndarray  # (C*N, C*N) bool, symmetric, diagonal False
    overlaps: tuple[frozenset[tuple[int, int]], ...]
    carriers: int = 0  # C
    stages: int = 0  # N
    _adj_f32: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        adj = np.asarray(self.adjacency, dtype=bool)
        if adj.ndim != 2 or adj.shape[0] != adj.shape[1]:
            raise PlanningError(f"conflicts.adjacency: must be square, got shape {adj.shape}") from None
        if self.carriers * self.stages != adj.shape[0]:
            raise PlanningError(
                f"conflicts.adjacency: shape {adj.shape} does not match {self.carriers} carriers x "
                f"{self.stages} stages"
            ) from None
        object.__setattr__(self, "adjacency", adj)

    # -- constructors -------------------------------------------------------------------------------
    @classmethod
    def none(cls, carriers: int, stages: int) -> Conflicts:
        """No conflicts at all."""
        check_points(carriers, stages)
        p = carriers * stages
        return cls(np.zeros((p, p), dtype=bool), (), carriers, stages)

    @classmethod
    def from_overlaps(
        cls,
        overlaps: Iterable[Iterable[Sequence[Any]]],
        carriers: Sequence[str] | int,
        stages: int,
        field: str = "overlaps",
        ids_only: bool = False,
    ) -> Conflicts:
        """Overlaps as lists of (carrier, stage) points; carrier is an id from ``carriers`` or an index.

        With ``ids_only`` (scenario files) a carrier is always an id: ``1`` means the carrier named "1".
        """
        ids = [str(c) for c in range(carriers)] if isinstance(carriers, int) else [str(c) for c in carriers]
        n_c = len(ids)
        if isinstance(overlaps, str | bytes) or not isinstance(overlaps, Iterable):
            raise PlanningError(
                f"{field}: must be a list of overlaps, got {type(overlaps).__name__}"
            ) from None
        sets: list[frozenset[tuple[int, int]]] = []
        for i, overlap in enumerate(overlaps):
            if isinstance(overlap, str | bytes) or not isinstance(overlap, Iterable):
                raise PlanningError(
                    f"{field}[{i}]: must be a list of [carrier, stage] points, got {brief(overlap)}"
                ) from None
            points: set[tuple[int, int]] = set()
            for k, point in enumerate(overlap):
                where = f"{field}[{i}][{k}]"
                if isinstance(point, str | bytes) or not isinstance(point, Sequence) or len(point) != 2:
                    raise PlanningError(f"{where}: must be [carrier, stage], got {brief(point)}") from None
                carrier, stage = point
                if ids_only and isinstance(carrier, int) and not isinstance(carrier, bool):
                    carrier = str(carrier)
                if isinstance(carrier, str):
                    c = carrier_index(carrier, ids, where)
                elif isinstance(carrier, int | np.integer) and not isinstance(carrier, bool):
                    if not 0 <= int(carrier) < n_c:
                        raise PlanningError(
                            f"{where}: carrier index {carrier} out of range 0..{n_c - 1}"
                        ) from None
                    c = int(carrier)
                else:
                    raise PlanningError(
                        f"{where}: carrier must be an id string, got {brief(carrier)}"
                    ) from None
                if isinstance(stage, bool) or not isinstance(stage, int | np.integer):
                    if isinstance(stage, float) and stage.is_integer():
                        stage = int(stage)
                    else:
                        raise PlanningError(
                            f"{where}: stage must be an integer, got {brief(stage)}"
                        ) from None
                if not 0 <= int(stage) < stages:
                    raise PlanningError(f"{where}: stage {stage} out of range 0..{stages - 1}") from None
                points.add((c, int(stage)))
            sets.append(frozenset(points))
        check_points(n_c, stages)
        p = n_c * stages
        adj = np.zeros((p, p), dtype=bool)
        for s in sets:
            idx = np.array([c * stages + j for c, j in sorted(s)], dtype=np.int64)
            if idx.size > 1:
                adj[np.ix_(idx, idx)] = True
        np.fill_diagonal(adj, False)
        return cls(adj, tuple(sets), n_c, stages)

    @classmethod
    def from_positions(
        cls,
        positions: np.ndarray,
        radius: float,
        valid: np.ndarray | None = None,
        field: str = "conflict_radius",
    ) -> Conflicts:
        """Any two valid points of *different* carriers within ``radius`` (metres, <=) share an overlap.

        positions: (C, N, 2 or 3); points with a NaN coordinate or an invalid stage take part in none.
        """
        pos = np.asarray(positions, dtype=np.float64)
        if pos.ndim != 3 or pos.shape[2] not in (2, 3):
            raise PlanningError(f"positions: must have shape (C, N, 3), got {pos.shape}") from None
        radius = check_radius(radius, field)
        n_c, n_s = pos.shape[:2]
        check_points(n_c, n_s)
        ok = np.all(np.isfinite(pos), axis=2)
        with np.errstate(invalid="ignore"):
            far = ok & np.any(np.abs(pos) > MAX_COORDINATE, axis=2)
        if far.any():
            c, j = (int(v[0]) for v in np.nonzero(far))
            raise PlanningError(
                f"positions: point ({c}, {j}) lies beyond +-{MAX_COORDINATE:g} m (MAX_COORDINATE)"
            ) from None
        if valid is not None:
            ok &= np.asarray(valid, dtype=bool)
        flat = pos.reshape(n_c * n_s, -1)
        okf = ok.reshape(-1)
        owner = np.repeat(np.arange(n_c), n_s)
        adj = np.zeros((n_c * n_s, n_c * n_s), dtype=bool)
        idx = np.flatnonzero(okf)
        if idx.size:
            pts = flat[idx]
            # Row blocks keep the (P, P) distance matrix small for large missions.
            block = max(1, 4_000_000 // max(1, idx.size))
            for start in range(0, idx.size, block):
                sl = slice(start, start + block)
                d2 = ((pts[sl, None, :] - pts[None, :, :]) ** 2).sum(axis=2)
                near = (d2 <= float(radius) ** 2) & (owner[idx][sl, None] != owner[idx][None, :])
                rows = idx[sl]
                adj[np.ix_(rows, idx)] = near
        np.fill_diagonal(adj, False)
        ii, jj = np.nonzero(np.triu(adj))
        overlaps = tuple(
            frozenset({(int(a // n_s), int(a % n_s)), (int(b // n_s), int(b % n_s))})
            for a, b in zip(ii, jj, strict=True)
        )
        return cls(adj, overlaps, n_c, n_s)

    # -- rewards --------------------------------------------------------------------------------------
    def penalty_count(self, deployed: np.ndarray) -> np.ndarray:
        """k per point: the number of *other* deployed points in conflict with it; shape of ``deployed``."""
        d = np.asarray(deployed, dtype=bool)
        shape = d.shape
        flat = d.reshape(-1, self.carriers * self.stages).astype(np.float32)
        if self._adj_f32 is None:  # float32 for a BLAS product; counts are exact below 2^24
            object.__setattr__(self, "_adj_f32", self.adjacency.astype(np.float32))
        k = flat @ self._adj_f32
        return np.rint(k).astype(np.int64).reshape(shape)

    def reward(self, values: np.ndarray, deployed: np.ndarray) -> float:
        """Mission reward of one deployment set: sum of x / (1 + k) over deployed points."""
        return float(self.reward_batch(np.asarray(values)[None], np.asarray(deployed)[None])[0])

    def reward_batch(self, values: np.ndarray, deployed: np.ndarray) -> np.ndarray:
        """Rewards of B deployment sets at once: values (B, C, N) (NaN allowed where not deployed)."""
        d = np.asarray(deployed, dtype=bool)
        v = np.asarray(values, dtype=np.float64)
        k = self.penalty_count(d)
        gain = np.where(d, np.nan_to_num(v, nan=0.0) / (1.0 + k), 0.0)
        return gain.reshape(gain.shape[0], -1).sum(axis=1)

    def point_index(self, carrier: int, stage: int) -> int:
        """Flat point index p = c * N + j."""
        return carrier * self.stages + stage

    def neighbours(self, carrier: int, stage: int) -> np.ndarray:
        """(M, 2) int array of the (carrier, stage) points in conflict with the given point."""
        p = np.flatnonzero(self.adjacency[self.point_index(carrier, stage)])
        return np.stack([p // self.stages, p % self.stages], axis=1)

    @property
    def any(self) -> bool:
        """True when at least one pair of points conflicts."""
        return bool(self.adjacency.any())
