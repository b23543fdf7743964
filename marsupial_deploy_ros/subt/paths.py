"""Carrier paths: traversable floor cells of the voxel grid and shortest paths through waypoints.

A cell is *traversable* (a place the ground carrier's base can stand) when the cell below it is
occupied (floor), it and the `clearance` above it are free, and every cell of the robot's
footprint (a disc of `radius`) is also traversable within one cell of height (no wall, no drop).
Neighbouring traversable cells (8 directions in x-y, height change at most one cell) are joined
by edges weighted by their distance; scipy's Dijkstra finds the shortest legs between waypoints.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from marsupial_deploy_ros.io.files import FileError, load_yaml, read_text
from marsupial_deploy_ros.planning.errors import brief
from marsupial_deploy_ros.subt.errors import SubtError
from marsupial_deploy_ros.subt.grid import VoxelGrid


@dataclass(frozen=True)
class Waypoint:
    """A named place to visit (an artifact of the DARPA artifact YAML)."""

    name: str
    position: np.ndarray  # (3,)


def load_waypoints(path: str | Path, z_max: float | None = -4.0) -> list[Waypoint]:
    """Waypoints from a DARPA artifact YAML (`artifacts: [{type, position: [x, y, z]}]`), in file order.

    z_max keeps only those below it (default -4: the Alpha lower floor); None keeps all.
    """
    path = Path(path)
    try:
        data = load_yaml(read_text(path, "waypoints file"), str(path))
    except FileError as exc:
        raise SubtError(f"waypoints: {exc}") from None
    items = data.get("artifacts") if isinstance(data, dict) else None
    if not isinstance(items, list):
        raise SubtError(f"waypoints: {path} needs a list 'artifacts'") from None
    out: list[Waypoint] = []
    for n, item in enumerate(items):
        pos = item.get("position") if isinstance(item, dict) else None
        try:
            xyz = np.asarray(pos, dtype=np.float64).reshape(3)
        except (TypeError, ValueError):
            raise SubtError(
                f"waypoints: artifacts[{n}].position must be [x, y, z], got {brief(pos)}"
            ) from None
        if not np.all(np.isfinite(xyz)):
            raise SubtError(f"waypoints: artifacts[{n}].position must be finite, got {brief(pos)}") from None
        if z_max is None or xyz[2] < z_max:
            out.append(Waypoint(name=f"{item.get('type', 'artifact')}#{n}", position=xyz))
    if not out:
        raise SubtError(f"waypoints: {path} has no artifact with z < {z_max}") from None
    return out


@dataclass(frozen=True)
class FloorGraph:
    """Traversable cells (indices (M, 3) into the grid) and their sparse distance graph."""

    grid: VoxelGrid
    cells: np.ndarray  # (M, 3) int64: the free cell the base occupies
    graph: object  # scipy.sparse csr (M, M)
    component: np.ndarray  # (M,) connected component label

    def positions(self) -> np.ndarray:
        """World positions (M, 3) of the carrier base: the top surface of the floor cell."""
        centres = self.grid.center_of(self.cells)
        centres[:, 2] -= 0.5 * self.grid.resolution
        return centres

    def nearest(self, point: np.ndarray, component: int | None = None, xy_only: bool = False) -> int:
        """Index of the traversable cell nearest to a world point (optionally within one component)."""
        pos = self.positions()
        d = pos[:, :2] - np.asarray(point)[:2]
        dist = np.einsum("ij,ij->i", d, d)
        if not xy_only:
            dist = dist + (pos[:, 2] - point[2]) ** 2
        if component is not None:
            dist = np.where(self.component == component, dist, np.inf)
        return int(np.argmin(dist))


def _disc(r: int) -> np.ndarray:
    """(2r+1, 2r+1, 1) x-y disc structuring element."""
    ax = np.arange(-r, r + 1)
    return (ax[:, None] ** 2 + ax[None, :] ** 2 <= r * r)[:, :, None]


def traversable_mask(
    grid: VoxelGrid, clearance: float = 0.75, radius: float = 0.25, support: float = 0.5
) -> np.ndarray:
    """(X, Y, Z) bool: cells where the carrier base can stand (see the module docstring).

    `support`: a floor point within this x-y distance below counts as floor (the survey scan is
    sparse: its floor points lie on a ~0.3-0.5 m lattice with gaps).
    """
    occ = grid.occupied
    res = grid.resolution
    h = max(1, int(np.ceil(clearance / res)))
    free = ~occ
    # free column of height h starting at k: all of k .. k+h-1 free
    column = free.copy()
    for dz in range(1, h):
        shifted = np.zeros_like(free)
        shifted[:, :, :-dz] = free[:, :, dz:]
        column &= shifted
    floor = ndimage.binary_dilation(occ, structure=_disc(max(0, round(support / res))))
    below = np.zeros_like(occ)
    below[:, :, 1:] = floor[:, :, :-1]
    base = column & below
    # footprint: every offset within `radius` must hold a base cell within +-1 of height
    r = int(np.ceil(radius / res))
    near_height = ndimage.binary_dilation(base, structure=np.ones((1, 1, 3), dtype=bool))
    ok = base.copy()
    for dx in range(-r, r + 1):
        for dy in range(-r, r + 1):
            if (dx == 0 and dy == 0) or dx * dx + dy * dy > r * r:
                continue
            shifted = np.zeros_like(near_height)
            xs = slice(max(0, -dx), occ.shape[0] - max(0, dx))
            xd = slice(max(0, dx), occ.shape[0] - max(0, -dx))
            ys = slice(max(0, -dy), occ.shape[1] - max(0, dy))
            yd = slice(max(0, dy), occ.shape[1] - max(0, -dy))
            shifted[xs, ys, :] = near_height[xd, yd, :]
            ok &= shifted
    return ok


def build_floor_graph(
    grid: VoxelGrid,
    clearance: float = 0.75,
    radius: float = 0.25,
    support: float = 0.5,
    floor_band: float | None = 1.0,
) -> FloorGraph:
    """Traversable cells and their 8-connected (x-y) graph with height steps of at most one cell.

    floor_band keeps only cells within that height of the most common base height (the main
    floor), so the carrier does not climb onto racks or ducts that the sparse scan makes look
    walkable; None keeps every traversable cell.
    """
    mask = traversable_mask(grid, clearance, radius, support)
    cells = np.argwhere(mask)
    if floor_band is not None and len(cells):
        levels = np.bincount(cells[:, 2])
        mode = int(np.argmax(levels))
        band = int(np.ceil(floor_band / grid.resolution))
        cells = cells[np.abs(cells[:, 2] - mode) <= band]
    if len(cells) == 0:
        raise SubtError("scan: no traversable floor cells (check resolution / clearance)") from None
    shape = np.asarray(grid.shape)
    ids = np.full(int(np.prod(shape)), -1, dtype=np.int64)
    flat = np.ravel_multi_index(cells.T, shape)
    ids[flat] = np.arange(len(cells))
    rows, cols, weights = [], [], []
    for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
        for dz in (-1, 0, 1):
            other = cells + np.array([dx, dy, dz])
            inside = np.all((other >= 0) & (other < shape), axis=1)
            target = np.full(len(cells), -1, dtype=np.int64)
            target[inside] = ids[np.ravel_multi_index(other[inside].T, shape)]
            hit = target >= 0
            rows.append(np.flatnonzero(hit))
            cols.append(target[hit])
            weights.append(np.full(int(hit.sum()), grid.resolution * np.sqrt(dx * dx + dy * dy + dz * dz)))
    r = np.concatenate(rows)
    c = np.concatenate(cols)
    w = np.concatenate(weights)
    graph = coo_matrix(
        (np.concatenate([w, w]), (np.concatenate([r, c]), np.concatenate([c, r]))),
        shape=(len(cells), len(cells)),
    ).tocsr()
    _, labels = connected_components(graph, directed=False)
    return FloorGraph(grid=grid, cells=cells, graph=graph, component=labels)


def plan_path(
    floor: FloorGraph, start: np.ndarray, waypoints: list[np.ndarray]
) -> tuple[np.ndarray, list[int]]:
    """Shortest path from the cell nearest `start` (x-y) through each waypoint in order.

    Returns the base positions (M, 3) along the path and, per waypoint, the index in it where the
    leg to that waypoint ends. Waypoints snap to the nearest traversable cell reachable from start.
    """
    source = floor.nearest(np.asarray(start, dtype=np.float64), xy_only=True)
    comp = int(floor.component[source])
    nodes = [source]
    ends: list[int] = []
    for wp in waypoints:
        target = floor.nearest(np.asarray(wp, dtype=np.float64), component=comp)
        dist, pred = dijkstra(floor.graph, directed=False, indices=nodes[-1], return_predecessors=True)
        if not np.isfinite(dist[target]):
            raise SubtError(f"waypoints: {wp.tolist()} is not reachable from the start") from None
        leg = [target]
        while leg[-1] != nodes[-1]:
            leg.append(int(pred[leg[-1]]))
        nodes.extend(reversed(leg[:-1]))
        ends.append(len(nodes) - 1)
    return floor.positions()[np.asarray(nodes)], ends


def resample(path: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every `spacing` metres of arc length along a polyline, and their arc length (from 0)."""
    path = np.asarray(path, dtype=np.float64)
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    targets = np.arange(0.0, arc[-1] + 1e-9, spacing)
    out = np.stack([np.interp(targets, arc, path[:, d]) for d in range(3)], axis=1)
    return out, targets


def path_length(path: np.ndarray) -> float:
    """Arc length of a polyline."""
    return float(np.linalg.norm(np.diff(np.asarray(path), axis=0), axis=1).sum())
