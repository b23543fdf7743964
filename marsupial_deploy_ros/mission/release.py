"""Release bookkeeping of one carrier: deploy commands -> named passengers leaving, exactly once.

Rules:

* One release per (carrier, stage): a command for a stage already seen is ignored, so a re-sent
  command never releases a second passenger. Commands with deploy=false are only recorded.
* Passengers go in the order of the list. A release takes the first passenger aboard; while it is
  under way the passenger no longer counts aboard (the carrier's next decision point must not
  offer it again). A skipped release puts the passenger back first in line; a failed one puts it
  last (its release mechanism may be at fault: the next deployment tries another passenger).
* With `require_confirmation` a release first waits up to `confirm_deadline` seconds for the
  operator (yes: release; no: skip); with no answer it follows `on_no_answer` (deploy | skip).
* An attempt (topic and/or service, done by the node) that fails is retried every `retry_period`
  seconds until `release_deadline` seconds after the release started; then the release failed.
  A success arriving after that still counts (the passenger did leave): nothing is counted twice.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.planning.errors import brief


class OnNoAnswer(StrEnum):
    """What an unanswered confirmation request turns into."""

    DEPLOY = "deploy"
    SKIP = "skip"


class Phase(StrEnum):
    """Where one release stands."""

    CONFIRMING = "confirming"
    RELEASING = "releasing"
    RELEASED = "released"
    FAILED = "failed"
    SKIPPED = "skipped"
    NONE_ABOARD = "none_aboard"


@dataclass(frozen=True)
class ReleaseSettings:
    """Validated parameters of a carrier's releases."""

    passengers: tuple[str, ...]
    require_confirmation: bool = False
    confirm_deadline: float = 30.0
    on_no_answer: OnNoAnswer = OnNoAnswer.DEPLOY
    retry_period: float = 1.0
    release_deadline: float = 10.0

    def __post_init__(self) -> None:
        names = list(self.passengers)
        if any(not isinstance(n, str) or not n.strip() for n in names):
            raise MissionError("passengers: every name must be a non-empty string")
        if len(set(names)) != len(names):
            raise MissionError(f"passengers: names must be distinct, got {brief(names)}")
        for name in ("confirm_deadline", "retry_period", "release_deadline"):
            if not getattr(self, name) > 0:
                raise MissionError(f"{name}: must be > 0, got {getattr(self, name)}")
        try:
            OnNoAnswer(self.on_no_answer)
        except ValueError:
            raise MissionError(
                f"on_no_answer: must be deploy or skip, got {brief(self.on_no_answer)}"
            ) from None


@dataclass
class Release:
    """One commanded deployment and what became of it."""

    stage: int
    passenger: str | None
    phase: Phase
    started: float  # when the command came (confirmation) or the release began
    attempts: int = 0
    in_attempt: bool = False  # an attempt was made and its result is not in yet
    next_try: float = 0.0
    note: str = ""


@dataclass(frozen=True)
class Event:
    """One thing that happened (a log line and a diagnostics entry)."""

    level: str  # info | warning | error
    stage: int
    passenger: str | None
    message: str


@dataclass
class ReleaseBook:
    """The releases of one carrier (see the module docstring)."""

    settings: ReleaseSettings
    aboard: list[str] = field(default_factory=list)
    releases: dict[int, Release] = field(default_factory=dict)
    continues: set[int] = field(default_factory=set)
    duplicates: int = 0
    events: list[Event] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.aboard:
            self.aboard = list(self.settings.passengers)

    # ------------------------------------------------------------------ inputs
    def on_command(self, stage: int, deploy: bool, now: float) -> Release | None:
        """Take a deploy command; the new release it starts, if any (None for repeats and continues)."""
        if stage in self.releases or stage in self.continues:
            self.duplicates += 1
            return None
        if not deploy:
            self.continues.add(stage)
            return None
        if not self.aboard:
            rel = Release(stage, None, Phase.NONE_ABOARD, now, note="no passenger aboard")
            self.releases[stage] = rel
            self._event("error", rel, "deploy commanded but no passenger is aboard; nothing released")
            return rel
        name = self.aboard.pop(0)
        if self.settings.require_confirmation:
            rel = Release(stage, name, Phase.CONFIRMING, now)
            self._event("info", rel, f"waiting up to {self.settings.confirm_deadline:g} s for the operator")
        else:
            rel = Release(stage, name, Phase.RELEASING, now, next_try=now)
        self.releases[stage] = rel
        return rel

    def confirm(self, answer: bool, now: float) -> tuple[bool, str]:
        """The operator's answer to the oldest waiting release: (answered one?, message)."""
        waiting = [r for r in self.releases.values() if r.phase is Phase.CONFIRMING]
        if not waiting:
            return False, "no release is waiting for confirmation"
        rel = min(waiting, key=lambda r: r.stage)
        if answer:
            rel.phase, rel.started, rel.next_try = Phase.RELEASING, now, now
            self._event("info", rel, "operator confirmed: releasing")
            return True, f"releasing {rel.passenger} (stage {rel.stage})"
        self._skip(rel, "operator said no")
        return True, f"{rel.passenger} stays aboard (stage {rel.stage})"

    def due(self, now: float) -> list[Release]:
        """Apply deadlines; the releases whose next attempt should be made now (marked in attempt)."""
        out = []
        for rel in sorted(self.releases.values(), key=lambda r: r.stage):
            if rel.phase is Phase.CONFIRMING and now - rel.started >= self.settings.confirm_deadline:
                if self.settings.on_no_answer is OnNoAnswer.DEPLOY:
                    rel.phase, rel.started, rel.next_try = Phase.RELEASING, now, now
                    self._event(
                        "warning", rel, "no operator answer in confirm_deadline: releasing (on_no_answer)"
                    )
                else:
                    self._skip(rel, "no operator answer in confirm_deadline (on_no_answer skip)")
            if rel.phase is not Phase.RELEASING:
                continue
            if now - rel.started >= self.settings.release_deadline:
                rel.phase, rel.in_attempt = Phase.FAILED, False
                self._back_aboard(rel, first=False)
                self._event(
                    "error",
                    rel,
                    f"release failed after {rel.attempts} attempts in {self.settings.release_deadline:g} s "
                    f"({rel.note or 'no answer'}); the passenger stays aboard",
                )
                continue
            if not rel.in_attempt and now >= rel.next_try:
                rel.attempts += 1
                rel.in_attempt = True
                out.append(rel)
        return out

    def attempt_result(self, stage: int, ok: bool, now: float, detail: str = "") -> None:
        """The outcome of the attempt made for `stage` (success, or failure with a reason)."""
        rel = self.releases.get(stage)
        if rel is None or rel.passenger is None:
            return
        rel.in_attempt = False
        if ok and rel.phase is Phase.RELEASING:
            rel.phase = Phase.RELEASED
            self._event("info", rel, f"released (attempt {rel.attempts})")
        elif ok and rel.phase is Phase.FAILED:  # a late success: the passenger did leave
            rel.phase = Phase.RELEASED
            self._event("warning", rel, "released after all (late success after the deadline)")
            if rel.passenger in self.aboard:
                self.aboard.remove(rel.passenger)
                return
            for other in self.releases.values():  # a later release took it again: give it the next one
                if (
                    other is not rel
                    and other.passenger == rel.passenger
                    and other.phase
                    in (
                        Phase.CONFIRMING,
                        Phase.RELEASING,
                    )
                ):
                    if self.aboard:
                        other.passenger = self.aboard.pop(0)
                        self._event("warning", other, "its passenger had left already: this one instead")
                    else:
                        other.phase, other.passenger = Phase.NONE_ABOARD, None
                        self._event("error", other, "its passenger had left already; none aboard")
        elif not ok and rel.phase is Phase.RELEASING:
            rel.note = detail or "attempt failed"
            rel.next_try = now + self.settings.retry_period
            self._event("warning", rel, f"attempt {rel.attempts} failed ({rel.note}); retrying")

    # ------------------------------------------------------------------ views
    @property
    def remaining(self) -> int:
        """Passengers aboard and not being released (what the next decision point reports)."""
        return len(self.aboard)

    @property
    def released(self) -> list[str]:
        """Released passengers in release order."""
        done = [r for r in self.releases.values() if r.phase is Phase.RELEASED]
        return [r.passenger for r in sorted(done, key=lambda r: r.stage) if r.passenger is not None]

    @property
    def busy(self) -> bool:
        """True while a release is waiting for confirmation or being attempted."""
        return any(r.phase in (Phase.CONFIRMING, Phase.RELEASING) for r in self.releases.values())

    def status(self) -> dict[str, Any]:
        """Diagnostics: aboard, released, per-stage outcome, counters."""
        return {
            "aboard": list(self.aboard),
            "released": self.released,
            "stages": {
                str(r.stage): {"passenger": r.passenger, "phase": r.phase.value, "attempts": r.attempts}
                for r in self.releases.values()
            },
            "duplicates": self.duplicates,
        }

    def drain_events(self) -> list[Event]:
        out, self.events = self.events, []
        return out

    # ------------------------------------------------------------------ internals
    def _skip(self, rel: Release, why: str) -> None:
        rel.phase = Phase.SKIPPED
        self._back_aboard(rel)
        self._event("warning", rel, f"{why}; the passenger stays aboard")

    def _back_aboard(self, rel: Release, first: bool = True) -> None:
        if rel.passenger is not None and rel.passenger not in self.aboard:
            if first:
                self.aboard.insert(0, rel.passenger)
            else:
                self.aboard.append(rel.passenger)

    def _event(self, level: str, rel: Release, message: str) -> None:
        self.events.append(Event(level, rel.stage, rel.passenger, message))
