"""Frontier counter: raw LiDAR recording -> per-scan frontier values -> decision points.

Each carrier builds its own KnowledgeMap from its own scans (in time order). After integrating a
scan, the value of the carrier's current position is the thesis's frontier count on the map
known *at that moment* (what the carrier could act on). Decision points are then picked from
this per-scan track: every `spacing` metres of travelled path (thesis chapter 3), or every
`interval` seconds of mission time (chapter 4), invalid before a carrier starts and after it ends.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from marsupial_deploy_ros.subt.bags import Stream, odometry_positions, read_scans
from marsupial_deploy_ros.subt.errors import SubtError
from marsupial_deploy_ros.subt.frontiers import FrontierRule, KnowledgeMap

MAX_MAP_CELLS = 4e8  # two bytes per cell: about 800 MB per carrier
MAX_STAMP_SECONDS = 2**31 - 1  # the latest message stamp (s): builtin_interfaces/Time.sec is int32


@dataclass(frozen=True)
class ValueTrack:
    """One carrier's frontier value after each of its scans."""

    carrier: str
    stamps_ns: np.ndarray  # (K,) int64
    positions: np.ndarray  # (K, 3) base positions
    values: np.ndarray  # (K,) frontier counts

    @property
    def arc(self) -> np.ndarray:
        """Distance travelled (m) at each scan."""
        step = np.linalg.norm(np.diff(self.positions, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(step)])


def count_frontiers(
    bag: str | Path,
    streams: Sequence[Stream],
    resolution: float = 0.5,
    rule: FrontierRule | None = None,
    sensor_height: float = 0.0,
    max_range: float = 20.0,
) -> list[ValueTrack]:
    """Per-scan frontier values of every carrier of a raw recording (one map per carrier)."""
    if not (resolution > 0 and math.isfinite(resolution)):
        raise SubtError(f"counter-resolution: must be a finite number > 0, got {resolution}") from None
    if not math.isfinite(sensor_height):
        raise SubtError(f"sensor-height: must be a finite number, got {sensor_height}") from None
    rule = rule or FrontierRule()
    side = 2 * (rule.radius / resolution + 3) + 3  # at least the box a value counts in (KnowledgeMap.value)
    if not side**3 <= MAX_MAP_CELLS:  # a float: a tiny resolution makes it inf, never an OverflowError
        raise SubtError(
            f"radius: a {rule.radius:g} m value radius counts in {side**3:.2e} cells per value on a "
            f"{resolution:g} m counter-resolution map (limit {MAX_MAP_CELLS:.0e})"
        ) from None
    if len({s.carrier for s in streams}) != len(streams):
        raise SubtError("carriers: each cloud/odom pair needs its own carrier id") from None
    odom = odometry_positions(bag, streams)
    maps: dict[str, KnowledgeMap] = {}
    for s in streams:
        pos = odom[s.carrier]
        if len(pos) == 0:
            raise SubtError(f"bag: topic {s.odom_topic} has no messages") from None
        reach = max_range + sensor_height + 1.0
        box = np.concatenate([pos - reach, pos + reach])
        extent = (box.max(axis=0) - box.min(axis=0)) / resolution + 1
        cells = float(np.prod(extent))
        if not cells <= MAX_MAP_CELLS:
            raise SubtError(
                f"counter-resolution: a {resolution} m map of {s.carrier}'s area needs {cells:.2e} cells "
                f"(limit {MAX_MAP_CELLS:.0e}); use a coarser resolution"
            ) from None
        maps[s.carrier] = KnowledgeMap.covering(box, resolution, margin=0.0)
    rows: dict[str, list[tuple[int, np.ndarray, int]]] = {s.carrier: [] for s in streams}
    for scan in read_scans(bag, streams, sensor_height):
        km = maps[scan.carrier]
        km.integrate(scan.sensor, scan.points)
        rows[scan.carrier].append((scan.stamp_ns, scan.base, km.value(scan.base, rule)))
    tracks = []
    for s in streams:
        got = rows[s.carrier]
        if not got:
            raise SubtError(f"bag: no {s.cloud_topic} cloud has an odometry pose before it") from None
        tracks.append(
            ValueTrack(
                carrier=s.carrier,
                stamps_ns=np.array([g[0] for g in got], dtype=np.int64),
                positions=np.array([g[1] for g in got], dtype=np.float64),
                values=np.array([g[2] for g in got], dtype=np.float64),
            )
        )
    return tracks


@dataclass(frozen=True)
class DecisionSchedule:
    """Decision points of several carriers as carrier-major arrays (stage j of carrier c)."""

    carriers: tuple[str, ...]
    values: np.ndarray  # (C, N) NaN where invalid
    valid: np.ndarray  # (C, N) bool
    positions: np.ndarray  # (C, N, 3)
    stamps_ns: np.ndarray  # (C, N) int64


class DistanceStages:
    """The distance rule, one scan at a time: a stage at the first scan past every `spacing` m of path.

    Marks lie at 0, spacing, 2 * spacing, ... metres of travelled distance (odometry path from the
    first scan); a scan is the next stage when its distance reaches a mark not yet passed (several
    marks passed by one scan give one stage). At most `num_stages` stages when given.
    """

    def __init__(self, spacing: float = 2.5, num_stages: int | None = None) -> None:
        if not spacing > 0:
            raise SubtError(f"spacing: must be > 0, got {spacing}") from None
        if num_stages is not None and num_stages < 1:
            raise SubtError(f"num_stages: must be >= 1, got {num_stages}") from None
        self.spacing = float(spacing)
        self.num_stages = num_stages
        self.arc = 0.0
        self.stage = 0  # stages given so far
        self._mark = 0
        self._last: np.ndarray | None = None

    def step(self, position: np.ndarray) -> int | None:
        """The stage index this scan (at `position`) is, or None."""
        position = np.asarray(position, dtype=np.float64)
        if self._last is not None:
            self.arc += float(np.linalg.norm((position - self._last)[None, :], axis=1)[0])
        self._last = position
        if self.num_stages is not None and self.stage >= self.num_stages:
            return None
        if self.arc < self._mark * self.spacing - 1e-6:
            return None
        while self._mark * self.spacing - 1e-6 <= self.arc:
            self._mark += 1
        self.stage += 1
        return self.stage - 1


def by_distance(track: ValueTrack, spacing: float = 2.5) -> DecisionSchedule:
    """One carrier: a decision point at the first scan past every `spacing` metres of path (from 0)."""
    rule = DistanceStages(spacing)
    idx = np.array([i for i, p in enumerate(track.positions) if rule.step(p) is not None], dtype=np.int64)
    return DecisionSchedule(
        carriers=(track.carrier,),
        values=track.values[idx][None, :],
        valid=np.ones((1, len(idx)), dtype=bool),
        positions=track.positions[idx][None, :, :],
        stamps_ns=track.stamps_ns[idx][None, :],
    )


class IntervalStages:
    """The interval rule, one scan at a time: stage j at mission time start + (j + 1) * interval (s).

    Stage j takes the latest scan at or before its time; it is valid while the carrier is
    scanning (its first scan <= t <= its last). `due(stamp)` lists the stages a scan at `stamp`
    closes (their time is before it: the previous scan is their latest); `rest(last)` closes the
    others once no scan will follow (valid only if their time is that last scan's).
    """

    def __init__(self, interval: float = 100.0, stages: int = 19, start_ns: int | None = None) -> None:
        if not interval > 0:
            raise SubtError(f"interval: must be > 0, got {interval}") from None
        if stages < 1:
            raise SubtError(f"stages: must be >= 1, got {stages}") from None
        if not interval * stages <= MAX_STAMP_SECONDS:
            raise SubtError(
                f"interval: {stages} stages of {interval:.3g} s end at {interval * stages:.3g} s, beyond a "
                f"message stamp's {MAX_STAMP_SECONDS} s"
            ) from None
        self.interval = float(interval)
        self.num_stages = int(stages)
        self.times: np.ndarray | None = None
        self.next = 0  # first stage not yet closed
        if start_ns is not None:
            self.start(start_ns)

    def start(self, start_ns: int) -> None:
        """Fix the mission clock's start (ns)."""
        offsets = np.round((np.arange(self.num_stages) + 1) * self.interval * 1e9).astype(np.int64)
        self.times = int(start_ns) + offsets

    def due(self, stamp_ns: int) -> list[int]:
        """Stages whose time is before a new scan at `stamp_ns` (closed now, in order)."""
        if self.times is None:
            self.start(stamp_ns)
        assert self.times is not None
        out = []
        while self.next < self.num_stages and self.times[self.next] < stamp_ns:
            out.append(self.next)
            self.next += 1
        return out

    def rest(self, last_ns: int | None, until_ns: int | None = None) -> list[tuple[int, bool]]:
        """Close the stages left (up to time `until_ns` when given): (stage, valid) after a last scan."""
        out = []
        while self.next < self.num_stages and self.times is not None:
            t = int(self.times[self.next])
            if until_ns is not None and t > until_ns:
                break
            out.append((self.next, last_ns is not None and t <= last_ns))
            self.next += 1
        return out


def by_interval(
    tracks: Sequence[ValueTrack], interval: float = 100.0, stages: int = 19, start_ns: int | None = None
) -> DecisionSchedule:
    """Several carriers: stage j at mission time start + (j + 1) * interval (seconds).

    A carrier's stage is valid while it is moving (its first scan <= t <= its last scan); its value
    and position are those of its latest scan at or before t. Invalid stages keep the carrier's
    start (before) or end (after) position and a NaN value.
    """
    if stages < 1:
        raise SubtError(f"stages: must be >= 1, got {stages}") from None
    t0 = min(int(t.stamps_ns[0]) for t in tracks) if start_ns is None else int(start_ns)
    c, n = len(tracks), stages
    values = np.full((c, n), np.nan)
    valid = np.zeros((c, n), dtype=bool)
    positions = np.zeros((c, n, 3))
    for ci, tr in enumerate(tracks):
        rule = IntervalStages(interval, stages, t0)
        for k, stamp in enumerate(tr.stamps_ns):
            for j in rule.due(int(stamp)):
                valid[ci, j] = k > 0
                values[ci, j] = tr.values[k - 1] if k > 0 else np.nan
                positions[ci, j] = tr.positions[max(k - 1, 0)]
        for j, ok in rule.rest(int(tr.stamps_ns[-1])):
            valid[ci, j] = ok
            values[ci, j] = tr.values[-1] if ok else np.nan
            positions[ci, j] = tr.positions[-1]
    assert rule.times is not None
    return DecisionSchedule(
        carriers=tuple(t.carrier for t in tracks),
        values=values,
        valid=valid,
        positions=positions,
        stamps_ns=np.broadcast_to(rule.times, (c, n)).copy(),
    )


def decision_records(schedule: DecisionSchedule, passengers: int | Sequence[int] = 0) -> list:
    """DecisionPointRecord list (io/bags.py) for a schedule; invalid stages get value NaN."""
    from marsupial_deploy_ros.io.messages import DecisionPointRecord

    pas = np.broadcast_to(np.asarray(passengers, dtype=np.int64), (len(schedule.carriers),))
    out = []
    for ci, carrier in enumerate(schedule.carriers):
        for j in range(schedule.values.shape[1]):
            ok = bool(schedule.valid[ci, j])
            out.append(
                DecisionPointRecord(
                    stamp_ns=int(schedule.stamps_ns[ci, j]),
                    carrier_id=carrier,
                    stage=j,
                    valid=ok,
                    value=float(schedule.values[ci, j]) if ok else float("nan"),
                    position=tuple(float(v) for v in schedule.positions[ci, j]),
                    passengers_remaining=int(pas[ci]),
                )
            )
    return out
