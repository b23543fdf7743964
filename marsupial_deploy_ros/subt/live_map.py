"""A carrier's live knowledge map: scans (3D) or an occupancy grid (2D) -> the frontier value now.

3D: each PointCloud2-derived scan (x, y, z in the sensor frame) is placed with the odometry pose
and the sensor's offset from the base and integrated with the frontier counter's rules
(`KnowledgeMap`: ray-crossed cells known-free, returns occupied). The box grows as the carrier
moves so that it always covers `reach` metres around every pose integrated (the box the offline
counter sizes from the whole recording); a scan whose pose would need more than `max_cells`
cells is refused (`integrate` returns False) and the map is left as it was.

2D: an OccupancyGrid (-1 unknown, 0..100 occupancy) read with a free and an occupied threshold
(values in between count unknown); a frontier cell is a free cell with an unknown 4-neighbour,
the value is the number of frontier cells within `radius` of the robot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from marsupial_deploy_ros.subt.counter import MAX_MAP_CELLS
from marsupial_deploy_ros.subt.errors import SubtError
from marsupial_deploy_ros.subt.frontiers import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    FrontierRule,
    KnowledgeMap,
    frontier_mask,
)


class LiveMap:
    """3D knowledge map of one carrier, built scan by scan (see the module docstring)."""

    def __init__(
        self,
        resolution: float = 0.5,
        rule: FrontierRule | None = None,
        sensor_offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
        max_range: float = 20.0,
        max_cells: float = MAX_MAP_CELLS,
    ) -> None:
        if not resolution > 0:
            raise SubtError(f"resolution: must be > 0, got {resolution}") from None
        if not max_range > 0:
            raise SubtError(f"max_range: must be > 0, got {max_range}") from None
        offset = np.asarray(sensor_offset, dtype=np.float64).reshape(-1)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise SubtError(
                f"sensor_offset: must be three finite numbers, got {list(sensor_offset)}"
            ) from None
        self.resolution = float(resolution)
        self.rule = rule or FrontierRule()
        self.offset = offset
        self.max_range = float(max_range)
        # as the offline counter: max range + sensor height + one metre around every pose
        self.reach = self.max_range + float(np.linalg.norm(offset)) + 1.0
        self.max_cells = float(max_cells)
        self.map: KnowledgeMap | None = None
        self.scans = 0
        self.refused = 0

    def sensor_origin(self, base: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """The sensor's origin in the map frame for a base pose."""
        return np.asarray(base, dtype=np.float64) + np.asarray(rotation, dtype=np.float64) @ self.offset

    def _cover(self, base: np.ndarray) -> bool:
        """Make the box cover base +- reach (growing by a further margin when it must grow)."""
        lo, hi = base - self.reach, base + self.reach
        grow = self.reach * np.array([0.5, 0.5, 0.25])  # carriers mostly drive level
        if self.map is None:
            grown = KnowledgeMap.covering(np.stack([lo - grow, hi + grow]), self.resolution, 0.0)
            tight = KnowledgeMap.covering(np.stack([lo, hi]), self.resolution, 0.0)
            for candidate in (grown, tight):
                if candidate.cells <= self.max_cells:
                    self.map = candidate
                    return True
            return False
        m = self.map
        top = m.origin + np.asarray(m.shape) * m.resolution
        if np.all(lo >= m.origin) and np.all(hi < top - m.resolution):
            return True
        for margin in (grow, 0.0):
            origin, shape = m.cells_to_cover(lo - margin, hi + margin)
            if float(np.prod(shape)) <= self.max_cells:
                m.extend(origin, shape)
                return True
        return False

    def integrate(self, base: np.ndarray, rotation: np.ndarray, points: np.ndarray) -> bool:
        """Add a scan: `points` (K, 3) in the sensor frame of a carrier at `base` turned by `rotation`.

        False (nothing changed) when covering this pose would exceed `max_cells`.
        """
        base = np.asarray(base, dtype=np.float64).reshape(3)
        rotation = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
        if not (np.all(np.isfinite(base)) and np.all(np.isfinite(rotation))):
            self.refused += 1
            return False
        if not self._cover(base):
            self.refused += 1
            return False
        sensor = self.sensor_origin(base, rotation)
        local = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        assert self.map is not None
        self.map.integrate(sensor, local @ rotation.T + sensor)
        self.scans += 1
        return True

    def value(self, position: np.ndarray) -> int:
        """The thesis's frontier value at `position` on the map as known now (0 before any scan)."""
        if self.map is None:
            return 0
        return self.map.value(np.asarray(position, dtype=np.float64), self.rule)

    def occupied(self, position: np.ndarray) -> bool:
        """True when the cell at sensor height above `position` has had a return (no room there).

        (The cell of a ground position itself holds the floor's returns.)
        """
        if self.map is None:
            return False
        m = self.map
        where = np.asarray(position, dtype=np.float64) + np.array([0.0, 0.0, self.offset[2]])
        idx = np.floor((where - m.origin) / m.resolution).astype(np.int64)
        return bool(m.local_state(idx, idx + 1).reshape(-1)[:1].tolist() == [OCCUPIED])

    @property
    def cells(self) -> int:
        """Cells of the current box (0 before the first scan)."""
        return 0 if self.map is None else self.map.cells


@dataclass(frozen=True)
class GridRule:
    """How an OccupancyGrid is read: free if 0 <= v <= free_threshold, occupied if v >= occupied_threshold."""

    free_threshold: int = 25
    occupied_threshold: int = 65
    radius: float = 10.0

    def __post_init__(self) -> None:
        if not 0 <= self.free_threshold < self.occupied_threshold <= 100:
            raise SubtError(
                "free_threshold/occupied_threshold: need 0 <= free < occupied <= 100, got "
                f"{self.free_threshold}/{self.occupied_threshold}"
            ) from None
        if not self.radius > 0:
            raise SubtError(f"frontier.radius: must be > 0, got {self.radius}") from None


class GridMap:
    """The latest OccupancyGrid of a carrier (2D; see the module docstring)."""

    def __init__(self, rule: GridRule | None = None) -> None:
        self.rule = rule or GridRule()
        self._state: np.ndarray | None = None
        self.origin = np.zeros(2)
        self.yaw = 0.0
        self.resolution = 1.0

    def update(self, data: np.ndarray, width: int, height: int, resolution: float, origin: tuple) -> None:
        """Take a grid: `data` row-major int8 (height rows of width), origin (x, y, yaw) of cell (0, 0)."""
        cells = np.asarray(data, dtype=np.int16).reshape(-1)
        if width < 1 or height < 1 or len(cells) != width * height:
            raise SubtError(f"map: data has {len(cells)} cells, width*height is {width * height}") from None
        if not resolution > 0:
            raise SubtError(f"map: resolution must be > 0, got {resolution}") from None
        grid = cells.reshape(height, width).T  # index [x, y]
        state = np.full(grid.shape, UNKNOWN, dtype=np.uint8)
        state[(grid >= 0) & (grid <= self.rule.free_threshold)] = FREE
        state[grid >= self.rule.occupied_threshold] = OCCUPIED
        self._state = state
        self.resolution = float(resolution)
        self.origin = np.asarray(origin[:2], dtype=np.float64)
        self.yaw = float(origin[2]) if len(origin) > 2 else 0.0

    @property
    def ready(self) -> bool:
        return self._state is not None

    def _grid_xy(self, position: np.ndarray) -> np.ndarray:
        d = np.asarray(position, dtype=np.float64)[:2] - self.origin
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])

    def value(self, position: np.ndarray) -> int:
        """Frontier cells (free, an unknown 4-neighbour) within radius of `position` (0 without a map)."""
        if self._state is None:
            return 0
        xy = self._grid_xy(position)
        reach = int(np.ceil(self.rule.radius / self.resolution)) + 2
        centre = np.floor(xy / self.resolution).astype(np.int64)
        lo, hi = centre - reach - 1, centre + reach + 2
        shape = np.asarray(self._state.shape)
        clo, chi = np.clip(lo, 0, shape), np.clip(hi, 0, shape)
        window = self._state[clo[0] : chi[0], clo[1] : chi[1]]
        window = np.pad(window, list(zip(clo - lo, hi - chi, strict=True)), constant_values=UNKNOWN)
        front = frontier_mask(window)[1:-1, 1:-1]
        idx = np.argwhere(front) + lo + 1
        if len(idx) == 0:
            return 0
        d = (idx + 0.5) * self.resolution - xy
        return int(np.count_nonzero(np.einsum("ij,ij->i", d, d) <= self.rule.radius**2))

    def occupied(self, position: np.ndarray) -> bool:
        """True when the grid cell holding `position` is occupied."""
        if self._state is None:
            return False
        i, j = np.floor(self._grid_xy(position) / self.resolution).astype(np.int64)
        if not (0 <= i < self._state.shape[0] and 0 <= j < self._state.shape[1]):
            return False
        return bool(self._state[i, j] == OCCUPIED)
