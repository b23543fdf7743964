"""Survey scan I/O and the voxel occupancy grid everything else works on.

The DARPA survey scans are PCD files (ASCII or binary, optionally zipped); only x, y, z are used.
A VoxelGrid is a dense boolean array over an axis-aligned box: cell (i, j, k) covers
origin + [i, i+1) * resolution along x (same for y, z).
"""

from __future__ import annotations

import io
import math
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from marsupial_deploy_ros.planning.errors import brief
from marsupial_deploy_ros.subt.errors import SubtError

_PCD_NUMPY = {
    ("F", 4): "<f4",
    ("F", 8): "<f8",
    ("I", 1): "<i1",
    ("I", 2): "<i2",
    ("I", 4): "<i4",
    ("I", 8): "<i8",
    ("U", 1): "<u1",
    ("U", 2): "<u2",
    ("U", 4): "<u4",
    ("U", 8): "<u8",
}


def _parse_pcd(data: bytes, source: str) -> np.ndarray:
    """x, y, z (P, 3) float64 from PCD bytes (DATA ascii or binary)."""
    header: dict[str, list[str]] = {}
    offset = 0
    while True:
        end = data.find(b"\n", offset)
        if end < 0:
            raise SubtError(f"{source}: PCD header has no DATA line") from None
        line = data[offset:end].decode("ascii", errors="replace").strip()
        offset = end + 1
        if not line or line.startswith("#"):
            continue
        key, *rest = line.split()
        header[key.upper()] = rest
        if key.upper() == "DATA":
            break
    fields = header.get("FIELDS", [])
    if not {"x", "y", "z"} <= set(fields):
        raise SubtError(f"{source}: PCD FIELDS must include x y z, got {fields}") from None
    kind = header["DATA"][0].lower()
    cols = [fields.index(name) for name in ("x", "y", "z")]
    if kind == "ascii":
        try:
            table = np.loadtxt(io.BytesIO(data[offset:]), usecols=cols, ndmin=2)
        except ValueError as exc:
            raise SubtError(f"{source}: bad ASCII PCD data ({exc})") from None
        return table.astype(np.float64)
    if kind == "binary":
        sizes = [int(s) for s in header.get("SIZE", [])]
        types = header.get("TYPE", [])
        counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
        try:
            dtype = np.dtype(
                [
                    (f, _PCD_NUMPY[(t, s)], (c,))
                    for f, t, s, c in zip(fields, types, sizes, counts, strict=True)
                ]
            )
        except (KeyError, ValueError):
            raise SubtError(f"{source}: unsupported PCD SIZE/TYPE/COUNT header") from None
        points = int(header.get("POINTS", ["0"])[0])
        records = np.frombuffer(data, dtype=dtype, count=points, offset=offset)
        return np.stack([records[n][:, 0].astype(np.float64) for n in ("x", "y", "z")], axis=1)
    raise SubtError(f"{source}: PCD DATA {brief(kind)} not supported (ascii or binary)") from None


def load_scan(path: str | Path) -> np.ndarray:
    """Points (P, 3) of a survey scan: .pcd, .pcd.zip (first .pcd inside), .npy or whitespace .xyz/.txt."""
    path = Path(path)
    if not path.is_file():
        raise SubtError(f"scan: no such file {path}") from None
    name = path.name.lower()
    try:
        if name.endswith(".zip"):
            with zipfile.ZipFile(path) as archive:
                members = [m for m in archive.namelist() if m.lower().endswith(".pcd")]
                if not members:
                    raise SubtError(f"scan: {path} holds no .pcd file") from None
                points = _parse_pcd(archive.read(members[0]), f"scan {path}:{members[0]}")
        elif name.endswith(".pcd"):
            points = _parse_pcd(path.read_bytes(), f"scan {path}")
        elif name.endswith(".npy"):
            points = np.load(path).astype(np.float64)
        else:
            with warnings.catch_warnings():  # an empty file: refused below in one line, not warned about
                warnings.simplefilter("ignore", UserWarning)
                points = np.loadtxt(path, usecols=(0, 1, 2), ndmin=2)
    except (ValueError, EOFError, zipfile.BadZipFile) as exc:  # a damaged archive, .npy or text
        raise SubtError(f"scan: cannot read {path} ({' '.join(str(exc).split())[:150]})") from None
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise SubtError(f"scan: {path} has no (x, y, z) points") from None
    points = points[np.all(np.isfinite(points), axis=1)]
    return points


@dataclass(frozen=True)
class VoxelGrid:
    """Dense boolean occupancy over a box: occupied[i, j, k] is the cell at origin + (i, j, k) * res."""

    origin: np.ndarray  # (3,) lower corner of cell (0, 0, 0)
    resolution: float
    occupied: np.ndarray  # (X, Y, Z) bool

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(int(s) for s in self.occupied.shape)  # type: ignore[return-value]

    @classmethod
    def from_points(
        cls, points: np.ndarray, resolution: float = 0.25, padding: int = 2, min_points: int = 1
    ) -> VoxelGrid:
        """Occupancy of the cells holding at least min_points points, with `padding` free cells around."""
        if not (resolution > 0 and math.isfinite(resolution)):
            raise SubtError(f"resolution: must be a finite number > 0, got {resolution}") from None
        from marsupial_deploy_ros.subt.counter import MAX_MAP_CELLS  # the one limit of a map's size

        points = np.asarray(points, dtype=np.float64)
        with np.errstate(over="ignore", invalid="ignore"):  # a tiny resolution: refused below, not warned
            lo = np.floor(points.min(axis=0) / resolution) * resolution - padding * resolution
            hi = points.max(axis=0) + padding * resolution
            cells = float(np.prod(np.floor((hi - lo) / resolution) + 1))
        if not cells <= MAX_MAP_CELLS:
            raise SubtError(
                f"resolution: a {brief(resolution)} m grid of the scan needs {cells:.2e} cells "
                f"(limit {MAX_MAP_CELLS:.0e}); use a coarser resolution"
            ) from None
        shape = np.floor((hi - lo) / resolution).astype(np.int64) + 1
        idx = np.floor((points - lo) / resolution).astype(np.int64)
        flat = np.ravel_multi_index(idx.T, shape)
        counts = np.bincount(flat, minlength=int(np.prod(shape)))
        occupied = (counts >= min_points).reshape(shape)
        return cls(origin=lo, resolution=float(resolution), occupied=occupied)

    def index_of(self, points: np.ndarray) -> np.ndarray:
        """Integer cell indices (..., 3) of world points (may lie outside the grid)."""
        return np.floor((np.asarray(points, dtype=np.float64) - self.origin) / self.resolution).astype(
            np.int64
        )

    def center_of(self, idx: np.ndarray) -> np.ndarray:
        """World coordinates (..., 3) of cell centres."""
        return self.origin + (np.asarray(idx, dtype=np.float64) + 0.5) * self.resolution

    def inside(self, idx: np.ndarray) -> np.ndarray:
        """Mask (...,) of indices inside the grid."""
        idx = np.asarray(idx)
        return np.all((idx >= 0) & (idx < np.asarray(self.shape)), axis=-1)
