"""Simulated spinning LiDAR: vectorised numpy ray casting through a voxel grid.

Each ray is sampled every `step` metres (a fraction of the voxel size) up to `max_range`; the
first sample in an occupied voxel is the return. Rays that leave the grid or reach max range
return nothing, as a real LiDAR drops them. All rays of a scan are cast at once, in chunks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from marsupial_deploy_ros.planning.errors import brief
from marsupial_deploy_ros.subt.errors import SubtError
from marsupial_deploy_ros.subt.grid import VoxelGrid

# The most rays of one scan, horizontal x channels: four times a 128-channel, 2048-azimuth spinning
# LiDAR (a scan's directions are then 25 MB); more is a typo, not a sensor.
MAX_RAYS = 1 << 20
# The longest range (m): rays are sampled every `step` metres up to it (10,000 samples at 0.1 m).
MAX_RANGE = 1000.0


def check_range(max_range: float, field: str = "lidar.max_range") -> None:
    """The one rule of a LiDAR range (the simulator's and the frontier counter's): within
    (0, MAX_RANGE] m; else a SubtError naming `field`."""
    if not 0 < max_range <= MAX_RANGE:
        raise SubtError(f"{field}: must be in (0, {MAX_RANGE:g}] m, got {brief(max_range)}") from None


@dataclass(frozen=True)
class LidarModel:
    """Beam pattern: `horizontal` azimuths over 360 degrees, `channels` elevations over +-fov/2."""

    horizontal: int = 360
    channels: int = 32
    vertical_fov_deg: float = 60.0
    max_range: float = 20.0
    step: float = 0.1  # sample spacing along a ray, metres

    def __post_init__(self) -> None:
        """Beam counts within 1..MAX_RAYS (their product too), max_range within (0, MAX_RANGE] m, step > 0;
        else a SubtError naming the field (``lidar.channels: ...``)."""
        for name in ("horizontal", "channels"):
            value = getattr(self, name)
            if value < 1:
                raise SubtError(f"lidar.{name}: must be >= 1, got {brief(value)}") from None
            if value > MAX_RAYS:
                raise SubtError(f"lidar.{name}: must be <= {MAX_RAYS}, got {brief(value)}") from None
        if self.horizontal * self.channels > MAX_RAYS:
            raise SubtError(
                f"lidar.horizontal x lidar.channels: {self.horizontal} azimuths x {self.channels} channels = "
                f"{self.horizontal * self.channels} rays per scan (limit {MAX_RAYS})"
            ) from None
        check_range(self.max_range)
        if not self.step > 0:
            raise SubtError(f"lidar.step: must be > 0, got {brief(self.step)}") from None

    def directions(self) -> np.ndarray:
        """Unit ray directions (R, 3) in the sensor frame (x forward, z up)."""
        az = np.arange(self.horizontal) * (2 * np.pi / self.horizontal)
        half = np.deg2rad(self.vertical_fov_deg) / 2
        el = np.linspace(-half, half, self.channels) if self.channels > 1 else np.zeros(1)
        a, e = np.meshgrid(az, el, indexing="ij")
        return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)


def rotation_z(yaw: float) -> np.ndarray:
    """3x3 rotation about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class RayCaster:
    """Casts rays against a fixed occupancy grid (the 'world' the simulated LiDAR sees)."""

    def __init__(self, grid: VoxelGrid, chunk: int = 4096) -> None:
        self.grid = grid
        self.shape = np.asarray(grid.shape, dtype=np.int64)
        # one extra free cell as the target of every out-of-grid sample
        self._occ = np.concatenate([grid.occupied.ravel(), [False]])
        self._outside = int(np.prod(self.shape))
        self.chunk = chunk

    def flat_index(self, points: np.ndarray) -> np.ndarray:
        """Flat cell index of world points; out-of-grid points map to the sentinel index."""
        idx = np.floor((points - self.grid.origin) / self.grid.resolution).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < self.shape), axis=-1)
        flat = (idx[..., 0] * self.shape[1] + idx[..., 1]) * self.shape[2] + idx[..., 2]
        return np.where(inside, flat, self._outside)

    def cast(
        self, origin: np.ndarray, directions: np.ndarray, max_range: float, step: float, block: float = 2.0
    ) -> np.ndarray:
        """Range (R,) of the first occupied sample along each ray; inf where there is no return.

        Rays advance together in blocks of `block` metres; rays that have hit drop out, so a scan
        in a corridor costs a few metres of samples per ray rather than max_range.
        """
        origin = np.asarray(origin, dtype=np.float64)
        t_all = np.arange(1, round(max_range / step) + 1, dtype=np.float64) * step
        per_block = max(1, round(block / step))
        out = np.full(len(directions), np.inf)
        active = np.arange(len(directions))
        for b in range(0, len(t_all), per_block):
            t = t_all[b : b + per_block]
            still = []
            for lo in range(0, len(active), self.chunk):
                rays = active[lo : lo + self.chunk]
                pts = origin + directions[rays][:, None, :] * t[None, :, None]  # (r, S, 3)
                hit = self._occ[self.flat_index(pts)]
                first = np.argmax(hit, axis=1)
                any_hit = hit[np.arange(len(rays)), first]
                out[rays[any_hit]] = t[first[any_hit]]
                # the grid is a box: a ray whose last sample is outside never re-enters it
                left = self.flat_index(pts[:, -1, :]) == self._outside
                still.append(rays[~any_hit & ~left])
            active = np.concatenate(still) if still else active[:0]
            if len(active) == 0:
                break
        return out

    def scan(self, model: LidarModel, origin: np.ndarray, yaw: float) -> np.ndarray:
        """Returns (K, 3) in the frame of a sensor at `origin` facing `yaw` (no-return rays dropped)."""
        local = model.directions()
        world = local @ rotation_z(yaw).T
        ranges = self.cast(origin, world, model.max_range, model.step)
        keep = np.isfinite(ranges)
        return (local[keep] * ranges[keep, None]).astype(np.float32)
