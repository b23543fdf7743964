"""A carrier's own stages: where its decision points are, when each is reached, and in what order.

Three rules (`StageRule`):

* ``route``: the carrier's planned route (a polyline) gets a point every `spacing` metres from its
  start (arc 0, spacing, 2 * spacing, ... up to its length); N is fixed by the first route. A
  later route moves the points not reached yet; a shorter one makes the stages beyond its
  points invalid, a longer one only warns (N cannot grow mid-mission). Stage k is reached when
  the carrier comes within `arrival_radius` of its point or its progress along the route passes
  the point. A stage reached before an earlier one waits `stage_deadline` seconds for it: the
  earlier one is then published invalid (skipped), the later one with the value it had when
  reached. Stages are published in order.
* ``distance`` (no route): the frontier counter's rule (`DistanceStages`): a stage at the first
  update past every `spacing` m of travelled path, at most `num_stages`.
* ``interval``: the counter's team rule (`IntervalStages`): stage j at mission time
  start + (j + 1) * interval, taking the latest update at or before it; stages whose time passes
  `stage_deadline` seconds with no later update are closed as after the carrier's last scan.

A reached route point whose map cell is occupied is published invalid (under the distance and
interval rules the point is where the carrier is). Values come from a callback
evaluated on the map as known at the moment of reaching (causal).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.subt.counter import DistanceStages, IntervalStages

NAN = float("nan")


class StageRule(StrEnum):
    """How a carrier's stages are placed."""

    DISTANCE = "distance"
    ROUTE = "route"
    INTERVAL = "interval"


@dataclass(frozen=True)
class StagePoint:
    """One decision point to publish."""

    stage: int
    valid: bool
    value: float
    position: tuple[float, float, float]
    stamp_ns: int
    note: str = ""  # why it is invalid ("skipped", "occupied", "cut off by a shorter route", ...)


def route_points(route: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every `spacing` m along a polyline (M, 3) from its start, and their arc lengths."""
    route = np.asarray(route, dtype=np.float64).reshape(-1, 3)
    if len(route) == 0:
        return np.zeros((0, 3)), np.zeros(0)
    arcs = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))])
    marks = np.arange(0.0, arcs[-1] + 1e-9, spacing)
    pts = np.stack([np.interp(marks, arcs, route[:, i]) for i in range(3)], axis=1)
    return pts, marks


@dataclass(frozen=True)
class StageSettings:
    """Parameters of the stage rules (validated once)."""

    rule: StageRule = StageRule.DISTANCE
    spacing: float = 2.5
    num_stages: int = 19
    arrival_radius: float = 1.5
    stage_deadline: float = 30.0
    route_tolerance: float = 3.0
    interval: float = 100.0
    start_ns: int = 0  # interval rule: mission clock start; 0 = the first update

    def __post_init__(self) -> None:
        for name in ("spacing", "arrival_radius", "route_tolerance", "interval"):
            if not getattr(self, name) > 0:
                raise MissionError(f"{name}: must be > 0, got {getattr(self, name)}")
        if not self.stage_deadline >= 0:
            raise MissionError(f"stage_deadline: must be >= 0, got {self.stage_deadline}")
        if self.num_stages < 1:
            raise MissionError(f"num_stages: must be >= 1, got {self.num_stages}")


class StageTracker:
    """Turns a carrier's pose updates into its decision points (see the module docstring)."""

    def __init__(self, settings: StageSettings) -> None:
        self.settings = settings
        self.rule = settings.rule
        self.num_stages: int | None = None if settings.rule is StageRule.ROUTE else settings.num_stages
        self.published = 0  # stages published so far (they go out in order)
        self.notes: list[str] = []  # warnings for the log, drained by the caller
        self._distance = DistanceStages(settings.spacing, settings.num_stages)
        self._interval = IntervalStages(
            settings.interval, settings.num_stages, settings.start_ns if settings.start_ns > 0 else None
        )
        self._last: tuple[float, tuple[float, float, float], int] | None = None  # value, position, stamp
        # route rule
        self._points = np.zeros((0, 3))
        self._arcs = np.zeros(0)
        self._route = np.zeros((0, 3))
        self._route_arcs = np.zeros(0)
        self._cut = 0  # route stages >= this are cut off (beyond the latest route)
        self._route_seen = False
        self.progress = 0.0
        self._held: dict[int, StagePoint] = {}  # reached out of order, waiting for earlier stages
        self._wait_since: float | None = None  # when a later stage was reached while the next was not

    # ------------------------------------------------------------------ route
    def set_route(self, route: np.ndarray) -> None:
        """Take a planned route (M, 3); the first one fixes N (switches the rule to ``route``)."""
        route = np.asarray(route, dtype=np.float64).reshape(-1, 3)
        if len(route) == 0 or not np.all(np.isfinite(route)):
            self.notes.append("route: empty or not finite; ignored")
            return
        if self.rule is StageRule.INTERVAL:
            self.notes.append("route: ignored under the interval rule")
            return
        pts, arcs = route_points(route, self.settings.spacing)
        if self.rule is StageRule.DISTANCE:
            if self.published > 0:
                self.notes.append("route: arrived after distance-rule stages were published; ignored")
                return
            self.rule = StageRule.ROUTE
        if not self._route_seen:
            self._route_seen = True
            self.num_stages = len(pts)
            if len(pts) != self.settings.num_stages:
                self.notes.append(
                    f"route: {len(pts)} decision points every {self.settings.spacing:g} m "
                    f"(num_stages parameter {self.settings.num_stages}); N = {len(pts)} for this mission"
                )
        n = self.num_stages
        if len(pts) > n:
            self.notes.append(
                f"route: the new route has {len(pts)} decision points but N = {n} is fixed; "
                f"the {len(pts) - n} beyond are ignored"
            )
        elif len(pts) < n:
            self.notes.append(
                f"route: the new route has {len(pts)} decision points; stages {len(pts)}..{n - 1} "
                "are invalid (cut off)"
            )
        keep = min(len(pts), n)
        old = self._points
        new = np.zeros((n, 3))
        new[: len(old)] = old[:n]
        new[self.published : keep] = pts[self.published : keep]  # points not reached move
        if keep < n:
            new[keep:] = pts[-1] if len(pts) else 0.0
        new_arcs = np.full(n, np.inf)
        new_arcs[:keep] = arcs[:keep]
        self._points, self._arcs, self._cut = new, new_arcs, keep
        self._route, self._route_arcs = (
            route,
            np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))]),
        )
        if self.published == 0:
            self.progress = 0.0

    def _project(self, position: np.ndarray) -> float:
        """Arc length of the nearest route point within a window ahead of the current progress."""
        r, a = self._route, self._route_arcs
        if len(r) < 2:
            return self.progress
        lo_arc = self.progress - self.settings.route_tolerance
        hi_arc = self.progress + 2 * self.settings.spacing + 2 * self.settings.route_tolerance
        seg = np.flatnonzero((a[1:] >= lo_arc) & (a[:-1] <= hi_arc))
        if len(seg) == 0:
            return self.progress
        p0, p1 = r[seg], r[seg + 1]
        d = p1 - p0
        length2 = np.einsum("ij,ij->i", d, d)
        t = np.clip(np.einsum("ij,ij->i", position - p0, d) / np.maximum(length2, 1e-12), 0.0, 1.0)
        foot = p0 + d * t[:, None]
        dist = np.linalg.norm(foot - position, axis=1)
        best = int(np.argmin(dist))
        if dist[best] > self.settings.route_tolerance:
            return self.progress
        return max(self.progress, float(a[seg[best]] + t[best] * np.sqrt(length2[best])))

    # ------------------------------------------------------------------ updates
    def before_update(self, stamp_ns: int, position: np.ndarray) -> list[StagePoint]:
        """Interval rule: the stages a new update at `stamp_ns` closes (call before integrating it).

        Stages before the carrier's first update are invalid at that first update's position.
        """
        if self.rule is not StageRule.INTERVAL:
            return []
        out = []
        for j in self._interval.due(int(stamp_ns)):
            t = self._stage_time(j)
            if self._last is None:
                start = tuple(float(v) for v in np.asarray(position, dtype=np.float64).reshape(3))
                out.append(StagePoint(j, False, NAN, start, t, "before the carrier's first scan"))
            else:
                value, position, _ = self._last
                out.append(StagePoint(j, True, value, position, t))
        self.published += len(out)
        return out

    def update(
        self,
        position: np.ndarray,
        stamp_ns: int,
        now: float,
        value: Callable[[np.ndarray], float],
        occupied: Callable[[np.ndarray], bool],
    ) -> list[StagePoint]:
        """After a map update with the carrier at `position`: the points that can be published now."""
        position = np.asarray(position, dtype=np.float64).reshape(3)
        here = tuple(float(v) for v in position)
        if self.rule is StageRule.INTERVAL:
            self._last = (float(value(position)), here, int(stamp_ns))  # type: ignore[assignment]
            return []
        if self.rule is StageRule.DISTANCE:
            k = self._distance.step(position)
            if k is None:
                return []
            self.published += 1  # the carrier is at its point: it is not occupied
            return [StagePoint(k, True, float(value(position)), here, int(stamp_ns))]
        return self._route_update(position, int(stamp_ns), now, value, occupied)

    def _route_update(
        self,
        position: np.ndarray,
        stamp_ns: int,
        now: float,
        value: Callable[[np.ndarray], float],
        occupied: Callable[[np.ndarray], bool],
    ) -> list[StagePoint]:
        assert self.num_stages is not None
        self.progress = self._project(position)
        near = np.linalg.norm(self._points - position, axis=1) <= self.settings.arrival_radius
        reached = near | (self.progress >= self._arcs - 1e-9)
        for k in range(self.published, self._cut):
            if reached[k] and k not in self._held:
                q = self._points[k]
                where = tuple(float(v) for v in q)
                if occupied(q):
                    self._held[k] = StagePoint(k, False, NAN, where, stamp_ns, "occupied")
                else:
                    self._held[k] = StagePoint(k, True, float(value(q)), where, stamp_ns)
        return self._release(now, stamp_ns)

    def tick(self, now: float, now_ns: int) -> list[StagePoint]:
        """Deadlines: skipped route stages and interval stages with no later update."""
        if self.rule is StageRule.INTERVAL:
            until = int(now_ns - self.settings.stage_deadline * 1e9)
            last = None if self._last is None else self._last[2]
            out = []
            for j, ok in self._interval.rest(last, until):
                t = self._stage_time(j)
                if ok and self._last is not None:
                    out.append(StagePoint(j, True, self._last[0], self._last[1], t))
                else:
                    where = self._last[1] if self._last is not None else (NAN, NAN, NAN)
                    out.append(StagePoint(j, False, NAN, where, t, "no scan after the stage time"))
            self.published += len(out)
            return out
        if self.rule is StageRule.ROUTE:
            return self._release(now, now_ns)
        return []

    def _release(self, now: float, stamp_ns: int) -> list[StagePoint]:
        """Publish held stages in order; skip the next one after stage_deadline; cut-off stages."""
        assert self.num_stages is not None
        out: list[StagePoint] = []
        while self.published < self.num_stages:
            k = self.published
            if k >= self._cut:
                q = tuple(float(v) for v in self._points[k])
                out.append(StagePoint(k, False, NAN, q, stamp_ns, "cut off by a shorter route"))
            elif k in self._held:
                out.append(self._held.pop(k))
            elif any(j > k for j in self._held):
                if self._wait_since is None:
                    self._wait_since = now
                if now - self._wait_since < self.settings.stage_deadline:
                    break
                q = tuple(float(v) for v in self._points[k])
                out.append(StagePoint(k, False, NAN, q, stamp_ns, "skipped (not reached in stage_deadline)"))
            else:
                break
            self._wait_since = None
            self.published += 1
        return out

    def _stage_time(self, j: int) -> int:
        times = self._interval.times
        return 0 if times is None else int(times[j])

    @property
    def finished(self) -> bool:
        """True once every stage has been published."""
        return self.num_stages is not None and self.published >= self.num_stages

    def drain_notes(self) -> list[str]:
        out, self.notes = self.notes, []
        return out
