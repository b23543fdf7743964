"""How long an active planner has gone without a decision point (ROS-free; the node gives the clock).

A planner whose carriers never publish waits at its stage forever: `stage_timeout` only runs once
a point of the stage came. `PointSilence` measures the silence since the last point (or since the
planner started watching: activation, a new mission) and says when it passes a timeout, so the
node can turn its ``decision points`` diagnostics entry to WARN and back to OK when points come.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field


@dataclass(frozen=True)
class SilenceStatus:
    """One look at the silence: WARN or not, its one-line message, the seconds without a point
    (None when not watching), and whether the level changed since the previous look."""

    warn: bool
    message: str
    silent_for: float | None
    changed: bool


@dataclass
class PointSilence:
    """Seconds without a decision point while watched. `since` is the start of the current silence
    (the last point, or when watching started); None while not watched (inactive, finished)."""

    carriers: Sequence[str]
    since: float | None = None
    last: dict[str, float] = field(default_factory=dict)  # carrier -> when its last point came
    warned: bool = False

    def start(self, now: float) -> None:
        """Watch from `now` (the planner became active, or a new mission started)."""
        self.since = now

    def stop(self) -> None:
        """Stop watching (the planner is inactive or its mission ended)."""
        self.since = None

    def heard(self, carrier_id: str, now: float) -> None:
        """A decision point of `carrier_id` arrived at `now`: the silence starts again."""
        self.last[carrier_id] = now
        if self.since is not None:
            self.since = max(self.since, now)

    def status(self, now: float, timeout: float, stage: int, finished: bool = False) -> SilenceStatus:
        """The silence at `now` against `timeout` seconds (0: never WARN) at `stage`; a finished
        mission waits for nothing, so it is never silent."""
        if self.since is None or finished:
            warn, silent = False, None
            message = "mission finished" if finished and self.since is not None else "not active"
        else:
            silent = max(0.0, now - self.since)
            warn = timeout > 0 and silent > timeout
            message = f"no decision point for {silent:.1f}s (silence_timeout {timeout:g}s) at stage {stage}"
            if warn:
                message += "; waiting on " + ", ".join(f"{c}/decision_point" for c in self.carriers)
        changed = warn != self.warned
        self.warned = warn
        return SilenceStatus(warn, message, silent, changed)

    def ago(self, now: float) -> list[tuple[str, str]]:
        """(carrier, seconds since its last point, or "never") for every carrier."""
        return [(c, f"{now - self.last[c]:.3f}" if c in self.last else "never") for c in self.carriers]
