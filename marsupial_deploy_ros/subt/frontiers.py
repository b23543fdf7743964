"""The frontier counter's map and the thesis's decision-point value.

The map knows only what LiDAR returns tell it: every cell a ray crosses before its return is
known-free, the cell of the return is occupied (occupied wins: once hit, always occupied), and
every other cell is unknown. A *frontier* cell is a known-free cell with at least one unknown
6-neighbour (Yamauchi 1997; cells beyond the map edge count as unknown). The value of a decision
point (thesis 3.3.3 / 4.3.3) is the number of frontier cells within `radius` (10 m) of the robot
that lie more than `above` (1 m) above or more than `below` (0.1 m) below the robot's position:
openings a drone can use and the ground carrier cannot.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from marsupial_deploy_ros.subt.errors import SubtError

UNKNOWN, FREE, OCCUPIED = 0, 1, 2


@dataclass(frozen=True)
class FrontierRule:
    """Which frontier cells count towards a decision point's value (thesis defaults)."""

    radius: float = 10.0
    above: float = 1.0
    below: float = 0.1

    def __post_init__(self) -> None:
        if not (self.radius > 0 and math.isfinite(self.radius)):
            raise SubtError(f"frontier.radius: must be a finite number > 0, got {self.radius}") from None
        if not (self.above >= 0 and self.below >= 0):  # NaN too
            raise SubtError("frontier.above/below: must be >= 0") from None


def frontier_mask(state: np.ndarray) -> np.ndarray:
    """Bool mask of known-free cells with at least one unknown axis neighbour (outside = unknown).

    Works for any number of axes: 6-neighbours of a 3D map, 4-neighbours of a 2D grid.
    """
    unknown = np.pad(state == UNKNOWN, 1, constant_values=True)
    near = np.zeros(state.shape, dtype=bool)
    for axis in range(state.ndim):
        for shift in (-1, 1):
            sl = [slice(1, n + 1) for n in state.shape]
            sl[axis] = slice(1 + shift, state.shape[axis] + 1 + shift)
            near |= unknown[tuple(sl)]
    return (state == FREE) & near


class KnowledgeMap:
    """Occupancy knowledge built from LiDAR returns (see the module docstring)."""

    def __init__(self, origin: np.ndarray, resolution: float, shape: tuple[int, int, int]) -> None:
        if not resolution > 0:
            raise SubtError(f"resolution: must be > 0, got {resolution}") from None
        self.origin = np.asarray(origin, dtype=np.float64)
        self.resolution = float(resolution)
        self.shape = tuple(int(s) for s in shape)
        size = int(np.prod(self.shape))
        self._hit = np.zeros(size + 1, dtype=bool)  # last entry: sink for out-of-map samples
        self._free = np.zeros(size + 1, dtype=bool)
        self._outside = size

    @classmethod
    def covering(cls, points: np.ndarray, resolution: float, margin: float = 1.0) -> KnowledgeMap:
        """A map whose box covers `points` (sensor origins and returns) with `margin` metres around."""
        points = np.asarray(points, dtype=np.float64)
        lo = np.floor((points.min(axis=0) - margin) / resolution) * resolution
        hi = points.max(axis=0) + margin
        shape = tuple(int(s) for s in np.floor((hi - lo) / resolution).astype(np.int64) + 1)
        return cls(lo, resolution, shape)

    @property
    def cells(self) -> int:
        """Number of cells of the map's box."""
        return int(np.prod(self.shape))

    def cells_to_cover(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, tuple[int, int, int]]:
        """Origin and shape of the smallest box on this map's cell lattice holding the map and [lo, hi]."""
        res = self.resolution
        low = np.minimum(self.origin, np.floor(np.asarray(lo, dtype=np.float64) / res) * res)
        top = np.maximum(self.origin + np.asarray(self.shape) * res, np.asarray(hi, dtype=np.float64))
        shape = tuple(int(s) for s in np.floor((top - low) / res).astype(np.int64) + 1)
        return low, shape  # type: ignore[return-value]

    def extend(self, origin: np.ndarray, shape: tuple[int, int, int]) -> None:
        """Grow the box to `origin`/`shape` (same lattice, holding the current box), keeping all knowledge."""
        origin = np.asarray(origin, dtype=np.float64)
        shift = np.rint((self.origin - origin) / self.resolution).astype(np.int64)
        shape = tuple(int(s) for s in shape)
        if np.any(shift < 0) or np.any(shift + np.asarray(self.shape) > np.asarray(shape)):
            raise SubtError("map: an extended box must contain the current one") from None
        size = int(np.prod(shape))
        hit = np.zeros(size + 1, dtype=bool)
        free = np.zeros(size + 1, dtype=bool)
        box = tuple(slice(int(a), int(a) + int(n)) for a, n in zip(shift, self.shape, strict=True))
        hit[:-1].reshape(shape)[box] = self._hit[:-1].reshape(self.shape)
        free[:-1].reshape(shape)[box] = self._free[:-1].reshape(self.shape)
        self.origin = origin
        self.shape = shape  # type: ignore[assignment]
        self._hit, self._free, self._outside = hit, free, size

    def _flat(self, points: np.ndarray) -> np.ndarray:
        idx = np.floor((points - self.origin) / self.resolution).astype(np.int64)
        shape = np.asarray(self.shape)
        inside = np.all((idx >= 0) & (idx < shape), axis=-1)
        flat = (idx[..., 0] * shape[1] + idx[..., 1]) * shape[2] + idx[..., 2]
        return np.where(inside, flat, self._outside)

    def integrate(self, sensor: np.ndarray, points: np.ndarray, chunk: int = 4096) -> None:
        """Add one scan: `points` (K, 3) returns in the map frame from a sensor at `sensor` (3,)."""
        sensor = np.asarray(sensor, dtype=np.float64)
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(points) == 0:
            return
        end = self._flat(points)
        self._hit[end] = True
        delta = points - sensor
        rng = np.linalg.norm(delta, axis=1)
        direction = delta / np.maximum(rng, 1e-12)[:, None]
        step = 0.5 * self.resolution
        order = np.argsort(rng)  # rays sorted by range: each chunk only samples as far as it needs
        for lo in range(0, len(order), chunk):
            rays = order[lo : lo + chunk]
            n = int(np.ceil(rng[rays].max() / step))
            t = np.arange(n, dtype=np.float64) * step
            pts = sensor + direction[rays][:, None, :] * t[None, :, None]
            cells = self._flat(pts)
            before = (t[None, :] < rng[rays][:, None]) & (cells != end[rays][:, None])
            self._free[cells[before]] = True

    def state(self) -> np.ndarray:
        """(X, Y, Z) uint8: UNKNOWN, FREE or OCCUPIED."""
        hit = self._hit[:-1].reshape(self.shape)
        free = self._free[:-1].reshape(self.shape)
        out = np.full(self.shape, UNKNOWN, dtype=np.uint8)
        out[free] = FREE
        out[hit] = OCCUPIED
        return out

    def local_state(self, lo_idx: np.ndarray, hi_idx: np.ndarray) -> np.ndarray:
        """State of the sub-box of cells lo_idx <= idx < hi_idx (clipped to the map)."""
        lo = np.clip(lo_idx, 0, self.shape)
        hi = np.clip(hi_idx, 0, self.shape)
        hit = self._hit[:-1].reshape(self.shape)[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
        free = self._free[:-1].reshape(self.shape)[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
        out = np.where(hit, OCCUPIED, np.where(free, FREE, UNKNOWN)).astype(np.uint8)
        return out

    def value(self, position: np.ndarray, rule: FrontierRule | None = None) -> int:
        """Number of counted frontier cells around a robot at `position` (thesis value)."""
        rule = rule or FrontierRule()
        position = np.asarray(position, dtype=np.float64)
        reach = int(np.ceil(rule.radius / self.resolution)) + 2
        centre = np.floor((position - self.origin) / self.resolution).astype(np.int64)
        lo = centre - reach
        hi = centre + reach + 1
        # pad one cell so the 6-neighbourhood of box cells is exact; beyond the map is unknown
        state = self.local_state(lo - 1, hi + 1)
        clipped_lo = np.clip(lo - 1, 0, self.shape)
        clipped_hi = np.clip(hi + 1, 0, self.shape)
        pad_lo = clipped_lo - (lo - 1)
        pad_hi = (hi + 1) - clipped_hi
        state = np.pad(state, list(zip(pad_lo, pad_hi, strict=True)), constant_values=UNKNOWN)
        front = frontier_mask(state)[1:-1, 1:-1, 1:-1]
        idx = np.argwhere(front) + lo
        if len(idx) == 0:
            return 0
        centres = self.origin + (idx + 0.5) * self.resolution
        d = centres - position
        near = np.einsum("ij,ij->i", d, d) <= rule.radius**2
        dz = d[:, 2]
        counted = near & ((dz > rule.above) | (dz < -rule.below))
        return int(counted.sum())
