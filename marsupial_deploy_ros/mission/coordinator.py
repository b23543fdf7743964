"""Mission coordinator: stage aggregation, point validation, timeouts, decisions, idempotent commands.

The deploy_planner node is a thin adapter over this class (no planning logic in ROS callbacks)::

    config = config_from_parameters(params)            # MissionError -> print, exit non-zero
    coord = Coordinator(config, journal_path=config.journal or None)
    # on every DecisionPoint message:
    for cmd in coord.on_point(PointIn(carrier_id, stage, valid, value, (x, y, z), passengers_remaining),
                              now=time.monotonic()):
        publish(cmd)                                   # on /<cmd.carrier_id>/deploy_command
    # on a timer (e.g. 10 Hz):
    for cmd in coord.on_tick(time.monotonic()):
        publish(cmd)
    for report in coord.drain_reports():              # log report.line() at report.level
        ...
    coord.status()                                    # -> dict for /diagnostics
    coord.finished                                    # every stage decided

`PointIn` and `CommandOut` have the field names of recording.DecisionPointRecord and
DeployCommandRecord (minus stamp), so records convert with ``PointIn(**asdict(rec))``-style code.

Stage rule: stages are decided in order. Stage j is decided as soon as every carrier has a point
for j, or is *lost* (timed out earlier and silent since), or has already reported a later stage
(it skipped j), or is invalid at j in the schedule known in advance (a scenario's `valid`).
The stage timer starts at the first point received for any stage >= j; after `stage_timeout`
seconds the missing carriers count invalid for j (one warning each), become lost, and later
stages no longer wait for them. A lost carrier that reports again rejoins and is planned for with
its remaining passengers and stages. Every stage yields one command per carrier (deploy or
continue); an invalid carrier always gets "continue". Decisions come from
``planning.evaluation.decide_stage(problem, planner, state)``, the stepping function of
``marsupial-deploy evaluate``, with the Problem built as evaluate builds it (config.problem()), so
on the same observations and seed the node decides exactly what evaluate decides.

Bad points (each counted in status()["rejected"] by field and reported in one `Report` naming the
field, at most `REPORT_BURST` reports per carrier and field per `REPORT_PERIOD` seconds; the rest
are only counted, in counters["reports_suppressed"]). A malformed point is rejected before it
touches any stage, so a flood of junk cannot take the place of a carrier's real point:

==============================================  =================================================
case                                            outcome
==============================================  =================================================
unknown / empty / non-string carrier_id          ignored (no command)
stage < 0 or stage >= num_stages                 ignored (no command)
stage already decided                            the stored command is returned again (idempotent)
duplicate point (same carrier and stage)         ignored; the first point is kept
valid with NaN / inf / negative value, or a      ignored; the stage waits for a well-formed point
non-bool valid                                   (or stage_timeout counts the carrier invalid)
valid at a stage the scenario schedule marks     the carrier counts invalid at that stage
invalid
non-finite position                              position ignored (no conflicts from it)
passengers_remaining > planner's count, with     taken as the truth (a release failed or was
trust_carrier_counts                             skipped): the carrier's latest deployments are
                                                 undone, journalled, and planned with (capped at
                                                 its payload)
other passengers_remaining != planner's count    field ignored; the planner's (journal) count rules
                                                 (a repeat of the same disagreement is only counted)
carrier with no passengers left                  point recorded; command is "continue" (reported once)
==============================================  =================================================

Announcements (hybrid mode, `on_announcement`): a carrier that decided a stage itself (no
command within its deadline) says so on the fleet topic, with all its deployments so far. What it
did is a fact, never re-decided: journalled before it is applied; at a stage not yet decided its
action is fixed to the fact, it is not waited for, and the others are planned with it; at a decided
stage whose command it contradicts, the carrier's word wins (a warning; the stored command becomes
the fact, so a re-sent command says what happened). A stage a carrier has announced it passed is
never commanded to it as a deployment. No carrier is counted with more deployments than passengers:
commanded deployments no fact confirms are taken back, latest first; an announcement that alone
exceeds the payload, or deploys at a stage the schedule marks invalid, is rejected whole.

A failure inside a decision never stops the mission: a planner error gives an "error" report and
only the forced deployments (a carrier deploys when it has as many passengers as valid stages
left); a failure to derive conflicts from the positions gives an "error" report and the stage is
planned with the conflicts known before it.

A deployment is only ever commanded at a valid stage of a carrier with passengers left, so no
carrier exceeds its payload whatever arrives. With a journal every decided stage is written and
fsync'd before its commands are returned; a restarted coordinator recovers deployments, remaining
passengers, observations and decided stages from it and goes on from the first undecided stage
(a fresh planner is made with the same seed, so later decisions may differ from an uninterrupted
run with a randomised planner, but nothing decided is ever changed or repeated).
"""

from __future__ import annotations

import math
import operator
import time
from collections.abc import Callable, Generator
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from marsupial_deploy_ros.io.files import brief
from marsupial_deploy_ros.mission.config import PlannerConfig
from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.mission.journal import AnnouncedEntry, Fact, Journal
from marsupial_deploy_ros.planning.conflicts import MAX_COORDINATE, usable_position
from marsupial_deploy_ros.planning.errors import unknown_carrier

if TYPE_CHECKING:
    from marsupial_deploy_ros.planning.problem import StageState

NAN = float("nan")
# Reports of rejected inputs: at most REPORT_BURST per (carrier, field) in REPORT_PERIOD seconds.
REPORT_BURST = 10
REPORT_PERIOD = 1.0
LOCAL = "local"  # CommandOut.algorithm of a stage its carrier decided (and announced) itself


@dataclass(frozen=True)
class PointIn:
    """One decision point as received (DecisionPoint message fields)."""

    carrier_id: str
    stage: int
    valid: bool
    value: float
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    passengers_remaining: int | None = None  # None = not reported (no cross-check)
    stamp_ns: int = 0
    last: bool = False  # the carrier's mission ends with this point: no later point will come


@dataclass(frozen=True)
class CommandOut:
    """One command to publish (DeployCommand message fields)."""

    carrier_id: str
    stage: int
    deploy: bool
    value: float
    threshold: float
    expected_reward: float
    algorithm: str

    def as_dict(self) -> dict[str, Any]:
        """Plain dict (journal, recording.DeployCommandRecord(**d, stamp_ns=...))."""
        return asdict(self)


@dataclass(frozen=True)
class Announcement:
    """What a carrier announced it did (FleetState fields): at `stage` it decided `deploy`, by
    itself when `local` (no central command within its deadline). `deployed_stages` (None = not
    given) are all its deployments at stages <= `stage`, ascending; `value` what it saw at
    `stage` (NaN when unknown)."""

    carrier_id: str
    stage: int
    deploy: bool
    local: bool = True
    deployed_stages: tuple[int, ...] | None = None
    value: float = NAN


@dataclass(frozen=True)
class Report:
    """A log line for the node: level is "info", "warning" or "error"; field names the culprit."""

    level: str
    carrier_id: str
    field: str
    message: str

    def line(self) -> str:
        """The one log line, e.g. "carrier 'c1' value: nan is not a finite value >= 0; ..."."""
        who = f"carrier {brief(self.carrier_id)} " if self.carrier_id else ""
        return f"{who}{self.field}: {self.message}"


@dataclass(frozen=True)
class CarrierThresholds:
    """A carrier's SSAP thresholds now: table[k, q] for k = n..1 valid stages remaining and
    q = 1..r passengers (as ``marsupial-deploy thresholds`` prints them), and the current one."""

    carrier_id: str
    stage: int
    stages_remaining: int
    passengers: int
    prior_spec: dict[str, Any]
    threshold: float
    table: np.ndarray  # (n, r): row i is k = n - i
    expected_value: float


@dataclass
class _Entry:
    """An accepted point waiting for its stage to be decided."""

    valid: bool
    value: float
    position: tuple[float, float, float] | None
    passengers_remaining: int | None
    last: bool = False


def _per_carrier(info: Any, key: str, c: int) -> float:
    """Entry c of planner.last_info[key] (array per carrier or scalar); NaN when absent."""
    if not isinstance(info, dict) or key not in info:
        return NAN
    try:
        arr = np.asarray(info[key], dtype=float)
        value = float(arr) if arr.ndim == 0 else float(arr.reshape(-1)[c])
    except (TypeError, ValueError, IndexError):
        return NAN
    return value


class Coordinator:
    """Collects decision points per stage, decides each stage, returns one command per carrier."""

    def __init__(self, config: PlannerConfig, journal_path: str | None = None, hybrid: bool = False) -> None:
        """`hybrid`: the carriers decide by themselves when no command reaches them in time and
        announce it, so a carrier that has passed a stage without announcing what it did there is
        waited for (up to stage_timeout) rather than planned blind."""
        self.config = config
        self._hybrid = bool(hybrid)
        self.carriers: tuple[str, ...] = tuple(config.carrier_ids)
        self._index = {c: i for i, c in enumerate(self.carriers)}
        self.num_stages = int(config.num_stages)
        C, N = len(self.carriers), self.num_stages
        self._problem = config.problem()
        self._planner = config.new_planner()
        self._algorithm = config.algorithm
        self._passengers = np.asarray(self._problem.passengers, dtype=np.int64).copy()
        self._valid = np.asarray(self._problem.valid, dtype=bool).copy()  # schedule, updated as stages pass
        self._schedule = self._valid.copy()
        self._observed = np.full((C, N), np.nan)
        self._positions = np.full((C, N, 3), np.nan)
        self._deployed = np.zeros((C, N), dtype=bool)
        self._ended = np.full(C, -1, dtype=np.int64)  # stage each carrier's mission ended with (-1: not)
        self.stage = 0  # first undecided stage
        self._pending: dict[int, dict[int, _Entry]] = {}
        self._latest = np.full(C, -1, dtype=np.int64)  # latest stage each carrier reported
        self._lost: set[int] = set()
        self._timer: float | None = None
        self._commands: dict[tuple[int, int], CommandOut] = {}
        self._facts: dict[tuple[int, int], Fact] = {}  # (carrier, stage) -> what it announced it did
        self._facts_of: list[dict[int, Fact]] = [{} for _ in range(C)]  # the same, per carrier
        self._overridden: list[set[int]] = [set() for _ in range(C)]  # issued commands contradicted
        self._told = np.full(C, -1, dtype=np.int64)  # latest stage each carrier announced
        self._blind = np.full(C, -1, dtype=np.int64)  # hybrid: stages up to this passed unheard, given up
        self._reports: list[Report] = []
        self.counters: dict[str, int] = {
            "points": 0,
            "accepted": 0,
            "resent": 0,
            "commands": 0,
            "timeouts": 0,
            "reports_suppressed": 0,
            "returned": 0,
            "announcements": 0,
            "facts": 0,
            "overrides": 0,
        }
        self.rejected: dict[str, int] = {}
        self._report_window: dict[tuple[str, str], tuple[float, int]] = {}
        self._said: dict[tuple[int, str], Any] = {}  # once-per-carrier reports already made
        self.decide_seconds: list[float] = []
        self.prepare_seconds: list[float] = []  # time of each preparation (its steps summed)
        self.prepares_stopped = 0  # preparations the next decision overtook (``preparing``)
        self._prepared_after = -2  # the last decided stage a preparation ran after (-1: the start)
        self._prepared_last = -1  # the last stage prepared for its last point (``_preparing_last``)
        self._journal: Journal | None = None
        if journal_path:
            self._open_journal(journal_path)

    # ------------------------------------------------------------------ public API
    @property
    def finished(self) -> bool:
        """True once every stage has been decided."""
        return self.stage >= self.num_stages

    @property
    def remaining(self) -> np.ndarray:
        """(C,) passengers each carrier still holds by the planner's count."""
        return self._passengers - self._deployed.sum(axis=1)

    @property
    def deployments(self) -> np.ndarray:
        """(C, N) bool copy of the commanded deployments."""
        return self._deployed.copy()

    def command(self, carrier_id: str, stage: int) -> CommandOut | None:
        """The command already decided for (carrier_id, stage), if any."""
        c = self._index.get(carrier_id)
        return None if c is None else self._commands.get((c, stage))

    def drain_reports(self) -> list[Report]:
        """Reports since the last call (each one log line + a diagnostics entry)."""
        out, self._reports = self._reports, []
        return out

    def on_point(self, point: PointIn, now: float | None = None) -> list[CommandOut]:
        """Take one decision point; return the commands it made decidable (or the re-sent one)."""
        now = time.monotonic() if now is None else float(now)
        self.counters["points"] += 1
        cid = getattr(point, "carrier_id", None)
        if not isinstance(cid, str) or not cid:
            self.reject("", "carrier_id", f"empty or not a string ({brief(cid)}); point ignored")
            return []
        c = self._index.get(cid)
        if c is None:
            self.reject("", "carrier_id", f"{unknown_carrier(cid, self.carriers)}; point ignored")
            return []
        stage = getattr(point, "stage", None)
        if isinstance(stage, bool) or not isinstance(stage, int | np.integer):
            self.reject(cid, "stage", f"not an integer ({brief(stage)}); point ignored")
            return []
        stage = int(stage)
        if not 0 <= stage < self.num_stages:
            self.reject(
                cid, "stage", f"{stage} outside 0..{self.num_stages - 1} (num_stages); point ignored"
            )
            return []
        value = _as_float(getattr(point, "value", None))
        valid = getattr(point, "valid", False)
        if not isinstance(valid, bool | np.bool_):
            self.reject(cid, "valid", f"not a bool ({brief(valid)}); point ignored")
            return []
        if valid and not (math.isfinite(value) and value >= 0):
            # malformed: rejected before it touches the stage, so junk cannot take a real point's place
            self.reject(
                cid,
                "value",
                f"{brief(value)} is not a finite value >= 0; point ignored (stage {stage} waits for a "
                "well-formed point or stage_timeout)",
            )
            if self._timer is None and stage >= self.stage:  # a carrier sending only bad values times out
                self._timer = now
            return []
        self._rejoin(c, stage)
        if stage < self.stage:
            cmd = self._commands.get((c, stage))
            if self._schedule[c, stage] or getattr(point, "valid", False) is not False:
                self.reject(
                    cid, "stage", f"stage {stage} already decided; its command is sent again", level="info"
                )
            # (a late "invalid" point at a stage the schedule marks invalid is expected: no report)
            self.counters["resent"] += 1
            return [cmd] if cmd is not None else []
        pend = self._pending.setdefault(stage, {})
        if c in pend:
            first = pend[c]
            same = (first.value == value) or (math.isnan(first.value) and math.isnan(value))
            detail = (
                "same value" if same else f"different value {brief(value)}, first {brief(first.value)} kept"
            )
            self.reject(cid, "stage", f"duplicate point for stage {stage} ({detail}); ignored", level="info")
            return []
        entry = self._entry(cid, c, stage, point, value)
        pend[c] = entry
        self.counters["accepted"] += 1
        self._latest[c] = max(self._latest[c], stage)
        if self._timer is None:
            self._timer = now
        return self._advance(now, timed_out=False)

    def prepare(self) -> int:
        """Between decision points (the node calls it once a stage's commands are out, and before the
        first stage): get the planner ready for the next stage from the values seen so far
        (``evaluation.prepare_stage``: with a refitting prior, the next stage's posteriors and
        thresholds), off that decision's path; once per decided stage and once before the first.
        Decisions are the same without it. Returns the posteriors prepared."""
        from marsupial_deploy_ros.planning.learning import completed

        steps = self.preparing()
        return 0 if steps is None else completed(steps)

    def preparing(self) -> Generator[None, None, int] | None:
        """``prepare`` in steps (``evaluation.preparing_stage``), for a caller that handles decision
        points between them: a generator yielding between steps and returning the posteriors
        prepared; None when there is nothing to prepare (``prepare`` has run for this stage, the
        mission is over, the priors are fixed, or the next stage plans on a rebuilt problem). Once it
        has run, with ``learning: team`` and the current stage waiting for one point only, it is that
        stage's preparation for the point's likely values (``_preparing_last``). Once the
        next stage is decided while it is paused, it stops at its next step without finishing (that
        decision was made as without preparing; ``prepares_stopped`` counts these)."""
        from marsupial_deploy_ros.planning.evaluation import before_start, stage_state

        j = self.stage - 1  # -1: nothing decided yet, the first stage is prepared
        if self.finished or self.config.positions_matter:
            return None
        if not self._problem.learns:
            return None  # nothing to prepare (the fixed priors' tables serve every stage)
        if j == self._prepared_after:
            return self._preparing_last()
        self._prepared_after = j
        problem = self._problem
        if j < 0:
            state = before_start(problem)
        else:
            state = stage_state(problem, self._observed, self._deployed, j)  # as the next stage sees it
        return self._stepped(j, state)

    def _preparing_last(self) -> Generator[None, None, int] | None:
        """With ``learning: team``, once the current stage waits for one carrier's point only (no
        carrier decided it by itself): the stage's preparation for each likely value of that point
        (``evaluation.preparing_last``), once per stage; None otherwise."""
        from marsupial_deploy_ros.planning.evaluation import preparing_last, stage_state

        j = self.stage
        if self._problem.learning != "team" or j == self._prepared_last or self._hybrid:
            return None
        pend = self._pending.get(j, {})
        waiting = self._waiting(j)
        if len(waiting) != 1 or any((c, j) in self._facts for c in range(len(self.carriers))):
            return None
        missing = waiting[0]
        self._prepared_last = j
        observed = self._observed.copy()
        for c, e in pend.items():
            observed[c, j] = e.value if e.valid else np.nan
        state = stage_state(self._problem, observed, self._deployed, j)  # the values the decision sees
        state.valid[missing, j] = self._valid[missing, j]  # its point is due: its tables reach this stage

        def steps() -> Generator[None, None, int]:
            return (yield from preparing_last(self._problem, self._planner, state, missing))

        return self._stepped(j - 1, state, steps)

    def _stepped(
        self, j: int, state: StageState, make: Callable[[], Generator[None, None, int]] | None = None
    ) -> Generator[None, None, int]:
        """The preparation after stage j from ``state`` (``evaluation.preparing_stage``, or ``make``'s
        steps) timed step by step (``prepare_seconds`` gets their sum), stopped once stage j + 1 is
        decided; a failure is a warning, never the mission's end."""
        from marsupial_deploy_ros.planning.evaluation import preparing_stage

        steps: Generator[None, None, int] | None = None
        seconds = 0.0
        while True:
            if self.stage != j + 1:  # decided meanwhile, without it
                if steps is not None:
                    steps.close()
                self.prepares_stopped += 1
                return 0
            start = time.perf_counter()
            try:
                if steps is None:
                    steps = preparing_stage(self._problem, self._planner, state) if make is None else make()
                next(steps)
            except StopIteration as done:
                self.prepare_seconds.append(seconds + time.perf_counter() - start)
                return int(done.value)
            except Exception as exc:  # preparing only saves time: it must never stop the mission
                self._report(
                    "warning",
                    "",
                    "algorithm",
                    f"preparing stage {j + 1} failed ({type(exc).__name__}: {brief(str(exc), 120)}); "
                    "it is decided without",
                )
                return 0
            seconds += time.perf_counter() - start
            yield

    def on_tick(self, now: float | None = None) -> list[CommandOut]:
        """Apply stage_timeout: decide the current stage without the carriers still missing."""
        now = time.monotonic() if now is None else float(now)
        if self.finished or self._timer is None or now - self._timer < self.config.stage_timeout:
            return []
        return self._advance(now, timed_out=True)

    def on_announcement(self, note: Announcement, now: float | None = None) -> list[CommandOut]:
        """Take a carrier's announcement of what it did as facts; return the commands it made decidable.

        Each decision the announcement states (its `stage`, and with `deployed_stages` every stage up
        to it) that the books do not already hold is journalled (before it is applied) and then
        stands: at an undecided stage the carrier's action is fixed to it and the others are planned
        around it; at a decided stage that contradicts the issued command, the carrier's word wins
        (a warning; the stored command becomes the fact). The carrier is never counted with more
        deployments than passengers: commanded deployments no fact confirms are taken back, latest
        first; an announcement that itself exceeds the payload, or deploys at a stage the schedule
        marks invalid, is rejected whole (one report naming the field).
        """
        now = time.monotonic() if now is None else float(now)
        self.counters["announcements"] += 1
        parsed = self._statements(note)
        if parsed is None:
            return []
        c, said = parsed
        cid = self.carriers[c]
        t = int(note.stage)
        self._rejoin(c, t)
        new: list[Fact] = []
        for k, deploy in sorted(said.items()):
            old = self._facts.get((c, k))
            if old is not None:
                if old.deploy != deploy:
                    self.reject(
                        cid,
                        "deployed_stages",
                        f"stage {k}: now announced as {_verb(deploy)}, earlier as {_verb(old.deploy)}; "
                        "the earlier announcement is kept",
                    )
                continue
            # decided without following a command: said so, or no command yet, or not the command's
            local = (bool(note.local) and k == t) or k >= self.stage or bool(self._deployed[c, k]) != deploy
            if not local:
                continue  # the books hold it already (the carrier followed the command)
            if deploy and not self._schedule[c, k]:
                self.reject(
                    cid,
                    "deploy",
                    f"announced a deployment at stage {k}, which the scenario schedule marks invalid; "
                    "announcement ignored",
                    level="error",
                )
                return []
            value = _as_float(note.value) if k == t else NAN
            new.append(Fact(k, deploy, local, value if math.isfinite(value) and value >= 0 else NAN))
        back = self._payload_check(c, new) if new else []
        if back is None:
            return []  # rejected whole, like a deployment at an invalid stage: the books do not move
        self._told[c] = max(self._told[c], t)
        self._latest[c] = max(self._latest[c], t)
        if new:
            if self._journal is not None:
                overrides = [
                    f.stage for f in new if f.stage < self.stage and self._deployed[c, f.stage] != f.deploy
                ]
                self._journal.append_announced(cid, new, back, overrides)
            self._take_facts(c, new, back)
        if self._timer is None and t >= self.stage:
            self._timer = now
        return self._advance(now, timed_out=False)

    def status(self) -> dict[str, Any]:
        """Diagnostics: stage, per-carrier state, counters, rejected points by field."""
        remaining = self.remaining
        waiting = self._waiting(self.stage) if not self.finished else []
        return {
            "stage": self.stage,
            "num_stages": self.num_stages,
            "finished": self.finished,
            "algorithm": self._algorithm,
            "journal": str(self._journal.path) if self._journal else "",
            "carriers": {
                cid: {
                    "passengers": int(self._passengers[c]),
                    "remaining": int(remaining[c]),
                    "deployed_stages": [int(j) for j in np.flatnonzero(self._deployed[c])],
                    "lost": c in self._lost,
                    "latest_stage": int(self._latest[c]),
                    "waiting_for": c in waiting,
                    "local_stages": sorted(k for k, f in self._facts_of[c].items() if f.local),
                    "overridden_stages": sorted(self._overridden[c]),
                    "ended": bool(self._ended[c] >= 0),  # a `last` point ended its mission
                }
                for c, cid in enumerate(self.carriers)
            },
            "counters": dict(self.counters),
            "rejected": dict(self.rejected),
            "last_decide_seconds": self.decide_seconds[-1] if self.decide_seconds else None,
        }

    def retune(self, config: PlannerConfig) -> None:
        """Use `config`'s tunables (stage_timeout, algorithm, planner options) from the next decision
        on; a new planner is made when the algorithm or its options changed. The mission (carriers,
        passengers, stages, priors, conflicts, journal) stays."""
        old = self.config
        self.config = config
        planner_keys = ("algorithm", "iterations", "time_budget", "exploration", "seed")
        if any(getattr(old, k) != getattr(config, k) for k in planner_keys):
            self._planner = config.new_planner()
            self._algorithm = config.algorithm

    def thresholds(self, carrier_id: str) -> CarrierThresholds:
        """SSAP thresholds of `carrier_id` at the current stage (its prior there, its valid stages
        remaining in the schedule, its passengers left); MissionError for an unknown carrier."""
        from marsupial_deploy_ros.planning.stage_view import stages_left

        c = self._index.get(carrier_id)
        if c is None:
            raise MissionError(f"carrier_id: {unknown_carrier(carrier_id, self.carriers)}") from None
        j = min(self.stage, self.num_stages - 1)
        n = int(stages_left(self._schedule)[c, self.stage])
        r = int(self.remaining[c])
        prior = self._problem.priors[c][j]
        thresholds, values = self._problem.tables.arrays(self._schedule, self.stage)
        th = self._problem.tables.carrier(c, self._schedule, self.stage)
        table = np.array(th.table[n:0:-1, 1 : min(r, n) + 1], dtype=float)
        current = float(thresholds[c, n, r])  # +inf without a stage or passenger left, -inf when forced
        return CarrierThresholds(
            carrier_id,
            self.stage,
            n,
            r,
            prior.to_spec(),
            current,
            table.reshape(n, min(r, n)),
            float(values[c, n, r]),
        )

    def close(self) -> None:
        """Close the journal (all written stages are already fsync'd)."""
        if self._journal is not None:
            self._journal.close()

    # ------------------------------------------------------------------ internals
    def _report(self, level: str, cid: str, field: str, message: str) -> None:
        self._reports.append(Report(level, cid, field, message))

    def reject(self, carrier_id: str, field: str, message: str, level: str = "warning") -> None:
        """Count a rejected input under `field`; report it unless (carrier, field) is flooding.

        At most `REPORT_BURST` reports per (carrier, field) in any `REPORT_PERIOD` seconds; the rest
        are counted only (``counters["reports_suppressed"]``), so a junk flood costs a counter
        increment per point and a bounded number of log lines.
        """
        self.rejected[field] = self.rejected.get(field, 0) + 1
        key = (carrier_id if carrier_id in self._index else "", field)
        now = time.monotonic()
        start, count = self._report_window.get(key, (now, 0))
        if now - start >= REPORT_PERIOD:
            start, count = now, 0
        if count >= REPORT_BURST:
            self.counters["reports_suppressed"] += 1
            self._report_window[key] = (start, count)
            return
        self._report_window[key] = (start, count + 1)
        self._report(level, carrier_id, field, message)


    def _rejoin(self, c: int, stage: int) -> None:
        if c in self._lost:
            self._lost.discard(c)
            self._report(
                "info",
                self.carriers[c],
                "carrier_id",
                f"reporting again (stage {stage}); planned for with {int(self.remaining[c])} passengers left",
            )

    def _statements(self, note: Announcement) -> tuple[int, dict[int, bool]] | None:
        """(carrier index, {stage: deployed}) an announcement states; None (reported) if malformed."""
        cid = getattr(note, "carrier_id", None)
        c = self._index.get(cid) if isinstance(cid, str) else None
        if c is None:
            self.reject("", "carrier_id", f"{unknown_carrier(cid, self.carriers)}; announcement ignored")
            return None
        t = getattr(note, "stage", None)
        if isinstance(t, bool) or not isinstance(t, int | np.integer) or not 0 <= t < self.num_stages:
            self.reject(
                cid, "stage", f"announced stage {brief(t)} is not in 0..{self.num_stages - 1}; ignored"
            )
            return None
        deploy = getattr(note, "deploy", None)
        if not isinstance(deploy, bool | np.bool_):
            self.reject(cid, "deploy", f"not a bool ({brief(deploy)}); announcement ignored")
            return None
        said = {int(t): bool(deploy)}
        stages = getattr(note, "deployed_stages", None)
        if stages is not None:
            try:
                ks = [operator.index(k) for k in stages if not isinstance(k, bool)]  # no float, no str
            except (TypeError, ValueError, OverflowError):
                ks = []
                stages = [None]
            if len(ks) != len(stages) or ks != sorted(set(ks)) or any(not 0 <= k <= t for k in ks):
                self.reject(
                    cid,
                    "deployed_stages",
                    f"{brief(list(stages))} is not ascending distinct stages in 0..{int(t)}; "
                    "announcement ignored",
                )
                return None
            if (int(t) in ks) != bool(deploy):
                self.reject(
                    cid,
                    "deployed_stages",
                    f"{brief(ks)} and deploy = {bool(deploy)} disagree at stage {int(t)}; "
                    "announcement ignored",
                )
                return None
            said = {k: k in ks for k in range(int(t) + 1)}
        return int(c), said

    def _payload_check(self, c: int, new: list[Fact]) -> list[int] | None:
        """The commanded deployments of carrier c to take back so that its deployments with `new`
        fit its payload (latest first; only those no fact confirms); None (reported) when the facts
        alone exceed it."""
        payload = int(self._passengers[c])
        counted = self._deployed[c].copy()
        fact = np.zeros(self.num_stages, dtype=bool)
        for k, f in self._facts_of[c].items():
            fact[k] = True
            counted[k] = f.deploy
        for f in new:
            fact[f.stage] = True
            counted[f.stage] = f.deploy
        if int((counted & fact).sum()) > payload:
            self.reject(
                self.carriers[c],
                "deployed_stages",
                f"announces {int((counted & fact).sum())} deployments, more than its {payload} passengers; "
                "announcement ignored",
                level="error",
            )
            return None
        excess = int(counted.sum()) - payload
        commanded = [int(k) for k in np.flatnonzero(counted & ~fact)]
        return commanded[len(commanded) - excess :] if excess > 0 else []

    def _take_facts(self, c: int, new: list[Fact], back: list[int], report: bool = True) -> None:
        """Apply journalled facts of carrier c (and the commanded deployments they take back)."""
        cid = self.carriers[c]
        for k in back:
            self._deployed[c, k] = False
            self._overridden[c].add(k)
            self.counters["returned"] += 1
            cmd = self._commands.get((c, k))
            if cmd is not None:
                self._commands[(c, k)] = replace(cmd, deploy=False, algorithm=LOCAL)
        changed = False
        if back and report:
            self._report(
                "warning",
                cid,
                "local",
                "its announced deployments leave no passenger for the deployment commanded at stage(s) "
                f"{', '.join(map(str, back))}: taken back",
            )
        for f in new:
            self._facts[(c, f.stage)] = f
            self._facts_of[c][f.stage] = f
            self.counters["facts"] += 1
            if f.stage >= self.stage:  # applied when the stage is decided
                if f.local and report:
                    self._report(
                        "info", cid, "local", f"decided stage {f.stage} itself ({_verb(f.deploy)}); a fact"
                    )
                continue
            if f.deploy or not math.isnan(f.value):
                self._valid[c, f.stage] = True
                if not math.isnan(f.value) and math.isnan(self._observed[c, f.stage]):
                    self._observed[c, f.stage] = f.value
            if bool(self._deployed[c, f.stage]) == f.deploy:
                continue
            self._deployed[c, f.stage] = f.deploy
            self._overridden[c].add(f.stage)
            self.counters["overrides"] += 1
            changed = True
            cmd = self._commands.get((c, f.stage))
            if cmd is not None:
                self._commands[(c, f.stage)] = replace(cmd, deploy=f.deploy, algorithm=LOCAL)
            if report:
                self._report(
                    "warning",
                    cid,
                    "local",
                    f"stage {f.stage}: the carrier announced {_verb(f.deploy)}, the planner had commanded "
                    f"{_verb(not f.deploy)}; the carrier's decision stands",
                )
        if report and (back or changed):
            self._report("info", cid, "local", f"{int(self.remaining[c])} passengers aboard by the facts")

    def _entry(self, cid: str, c: int, stage: int, point: Any, value: float) -> _Entry:
        valid = bool(getattr(point, "valid", False))  # a bool, checked by on_point
        if valid and not self._schedule[c, stage]:
            self.reject(cid, "valid", f"stage {stage} is invalid in the scenario schedule; counted invalid")
            valid = False
        position = _as_position(getattr(point, "position", None))
        if position is None and self.config.positions_matter:
            self.reject(
                cid,
                "position",
                f"not three finite numbers within +-{MAX_COORDINATE:g} m at stage {stage}; "
                "no conflicts from it",
            )
        remaining = getattr(point, "passengers_remaining", None)
        if remaining is not None and (
            isinstance(remaining, bool) or not isinstance(remaining, int | np.integer)
        ):
            self.reject(cid, "passengers_remaining", f"not an integer ({brief(remaining)}); field ignored")
            remaining = None
        last = getattr(point, "last", False)
        if not isinstance(last, bool | np.bool_):
            self.reject(cid, "last", f"not a bool ({brief(last)}); taken as false at stage {stage}")
            last = False
        return _Entry(
            valid,
            value if valid else NAN,
            position,
            None if remaining is None else int(remaining),
            bool(last),
        )

    def _waiting(self, j: int) -> list[int]:
        pend = self._pending.get(j, {})
        return [
            c
            for c in range(len(self.carriers))
            if c not in self._lost
            and self._schedule[c, j]
            and (c, j) not in self._facts
            and ((c not in pend and self._latest[c] <= j) or self._unheard(c, j))
        ]

    def _unheard(self, c: int, j: int) -> bool:
        """Hybrid: carrier c has passed stage j (it reported a later one), so it decided j by itself,
        but has not announced what it did there."""
        return self._hybrid and self._latest[c] > j and self._told[c] < j and j > self._blind[c]

    def _passed(self, c: int, j: int) -> bool:
        """Carrier c decided stage j by itself (announced a later stage, or passed it in hybrid mode)."""
        return self._told[c] > j or (self._hybrid and self._latest[c] > j)

    def _advance(self, now: float, timed_out: bool) -> list[CommandOut]:
        out: list[CommandOut] = []
        while not self.finished:
            j = self.stage
            waiting = self._waiting(j)
            if waiting and not timed_out:
                break
            for c in waiting:
                self.counters["timeouts"] += 1
                if self._unheard(c, j):  # alive (it sends points) but silent on the fleet topic
                    self._blind[c] = self._latest[c] - 1
                    self._report(
                        "warning",
                        self.carriers[c],
                        "local",
                        f"passed stages {j}..{self._blind[c]} without announcing what it did within "
                        f"stage_timeout {self.config.stage_timeout:g}s; counted as not deployed there "
                        "until it does",
                    )
                    continue
                self._lost.add(c)
                self._report(
                    "warning",
                    self.carriers[c],
                    "stage",
                    f"no point for stage {j} within stage_timeout {self.config.stage_timeout:g}s; counted "
                    "invalid, later stages go on without it until it reports again",
                )
            out.extend(self._decide(j))
            timed_out = False
            later = any(k >= self.stage for k in self._pending)
            self._timer = now if later else None
        return out

    def _decide(self, j: int) -> list[CommandOut]:
        """Decide stage j from the pending points; journal it; return its commands."""
        C = len(self.carriers)
        pend = self._pending.get(j, {})  # dropped only once journalled: a failed write retries
        returned = self._take_reported_counts(j, pend)
        remaining = self.remaining
        for c in range(C):
            e = pend.get(c)
            fact = self._facts.get((c, j))
            if fact is not None:  # the carrier decided stage j itself: what it saw, if we know
                seen = e is not None and e.valid
                self._valid[c, j] = seen or fact.deploy or not math.isnan(fact.value)
                self._observed[c, j] = e.value if seen else fact.value
                if e is None:
                    continue
            if e is None:
                if c not in self._lost and self._latest[c] > j:
                    self._report(
                        "info",
                        self.carriers[c],
                        "stage",
                        f"skipped stage {j} (reported stage {self._latest[c]})",
                    )
                self._valid[c, j] = False
                continue
            cid = self.carriers[c]
            if e.passengers_remaining is not None and e.passengers_remaining != int(remaining[c]):
                pair = (e.passengers_remaining, int(remaining[c]))
                if self._said.get((c, "mismatch")) == pair:  # the same disagreement again: count only
                    self.rejected["passengers_remaining"] = self.rejected.get("passengers_remaining", 0) + 1
                else:
                    self._said[(c, "mismatch")] = pair
                    self.reject(
                        cid,
                        "passengers_remaining",
                        f"carrier says {pair[0]}, planner's count is {pair[1]} at stage {j}; the planner's "
                        "count is used (the same disagreement again is counted, not logged)",
                    )
            if remaining[c] == 0 and e.valid and (c, "empty") not in self._said:
                self._said[(c, "empty")] = j
                self._report(
                    "info",
                    cid,
                    "passengers_remaining",
                    f"no passengers left at stage {j}; this and later points get continue",
                )
            if fact is None:
                self._valid[c, j] = e.valid
                self._observed[c, j] = e.value if e.valid else np.nan
            if e.last:
                self._end_mission(c, j)
            if e.position is not None:
                self._positions[c, j] = e.position
        if self.config.positions_matter:
            try:
                self._problem = self._rebuild_problem()
            except Exception as exc:  # must not wedge the mission: plan with the conflicts known so far
                self._report(
                    "error",
                    "",
                    "conflict_radius",
                    f"conflicts from the positions failed at stage {j} ({type(exc).__name__}: "
                    f"{brief(str(exc), 120)}); the previous conflicts are kept",
                )
        action = self._plan(j)
        info = getattr(self._planner, "last_info", None)
        local = np.zeros(C, dtype=bool)
        for c in range(C):  # a carrier's own decision stands; one that is past j decided it unheard
            fact = self._facts.get((c, j))
            if fact is not None or self._passed(c, j):
                local[c] = True
                action[c] = fact is not None and fact.deploy
        commands = [
            CommandOut(
                carrier_id=self.carriers[c],
                stage=j,
                deploy=bool(action[c]),
                value=float(self._observed[c, j]),
                threshold=_per_carrier(info, "threshold", c),
                expected_reward=_per_carrier(info, "expected_reward", c),
                algorithm=LOCAL if local[c] else self._algorithm,
            )
            for c in range(C)
        ]
        if self._journal is not None:
            self._journal.append_stage(
                j,
                [cmd.as_dict() for cmd in commands],
                [bool(v) for v in self._valid[:, j]],
                [None if np.isnan(p).any() else tuple(float(x) for x in p) for p in self._positions[:, j]],
                returned=returned,
                ended=[bool(self._ended[c] == j) for c in range(C)],
            )
        self._apply(j, commands)
        self._pending.pop(j, None)
        if self.finished:
            left = self.remaining
            for c in np.flatnonzero(left > 0):
                if self._ended[c] >= 0:
                    self._report(
                        "warning",
                        self.carriers[c],
                        "passengers",
                        f"{int(left[c])} passengers not deployed: the mission ended (last point at stage "
                        f"{int(self._ended[c])}); still aboard",
                    )
                    continue
                self._report(
                    "error",
                    self.carriers[c],
                    "passengers",
                    f"{int(left[c])} passengers not deployed: too few valid stages "
                    "(timeouts or invalid points)",
                )
            self._write_prior_out()
        return commands

    def _end_mission(self, c: int, j: int, report: bool = True) -> None:
        """The carrier's mission ends with stage j (DecisionPoint ``last``): no later stage is valid."""
        if self._ended[c] >= 0:
            return
        self._ended[c] = j
        self._schedule[c, j + 1 :] = False
        self._valid[c, j + 1 :] = False
        if report:
            self._report(
                "info",
                self.carriers[c],
                "last",
                f"mission ended (last point at stage {j}); later stages are not planned for this carrier",
            )

    def posterior(self) -> Any:
        """The posterior of the problem's uncertain prior given every valid value observed so far (all
        carriers holding that prior), or None with a certain prior."""
        from marsupial_deploy_ros.planning.learning import is_uncertain

        prior = self._problem.priors[0][0]
        if not is_uncertain(prior):
            return None
        rows = [c for c in range(len(self.carriers)) if self._problem.priors[c][0] is prior]
        seen = self._observed[rows].reshape(-1)
        return prior.posterior(seen[~np.isnan(seen)])

    def _write_prior_out(self) -> None:
        """Write the posterior to ``prior_out`` (atomically) for a later mission's ``prior``."""
        path = getattr(self.config, "prior_out", "")
        post = self.posterior() if path else None
        if post is None:
            return
        import os

        import yaml

        target = Path(path)
        tmp = target.with_name(target.name + ".tmp")
        try:
            tmp.write_text(yaml.safe_dump(post.to_spec(), sort_keys=False), encoding="utf-8")
            os.replace(tmp, target)
        except OSError as exc:
            self._report("error", "", "prior_out", f"cannot write {target}: {exc.strerror or exc}")
            return
        self._report("info", "", "prior_out", f"posterior written to {target}")

    def _take_reported_counts(self, j: int, pend: dict[int, _Entry]) -> list[list[int]]:
        """A carrier reporting more passengers aboard than the planner counts is right: undo deployments.

        Its latest commanded deployments (before stage j) are taken back, as many as the report
        exceeds the planner's count, never beyond the carrier's payload. Returns, per carrier, the
        stages taken back (journalled with stage j).
        """
        out: list[list[int]] = [[] for _ in self.carriers]
        if not self.config.trust_carrier_counts:
            return out
        remaining = self.remaining
        for c, e in pend.items():
            said = e.passengers_remaining
            if said is None or said <= int(remaining[c]):
                continue
            cid = self.carriers[c]
            payload = int(self._passengers[c])
            if said > payload:
                self.reject(
                    cid, "passengers_remaining", f"carrier says {said}, more than its {payload} passengers"
                )
            # a deployment the carrier announced is a fact: never taken back for a count
            done = [int(k) for k in np.flatnonzero(self._deployed[c, :j]) if (c, int(k)) not in self._facts]
            back = done[len(done) - min(said, payload) + int(remaining[c]) :] if done else []
            if not back:
                continue
            self._deployed[c, back] = False
            out[c] = back
            self.counters["returned"] += len(back)
            self._report(
                "warning",
                cid,
                "passengers_remaining",
                f"carrier says {min(said, payload)} aboard at stage {j}, planner counted "
                f"{int(remaining[c])}: "
                f"the deployment at stage(s) {', '.join(map(str, back))} did not happen; planning with "
                f"{int(self.remaining[c])} aboard",
            )
        return out

    def _apply(self, j: int, commands: list[CommandOut]) -> None:
        for c, cmd in enumerate(commands):
            self._deployed[c, j] = cmd.deploy
            self._commands[(c, j)] = cmd
        self.counters["commands"] += len(commands)
        self.stage = j + 1

    def _plan(self, j: int) -> np.ndarray:
        """decide_stage, then a final guard: deploy only where the stage view allows it."""
        from marsupial_deploy_ros.planning.evaluation import decide_stage, stage_state
        from marsupial_deploy_ros.planning.stage_view import StageView

        C = len(self.carriers)
        # As evaluate sees stage j: the schedule with column j = the actual validity now.
        state = stage_state(self._problem, self._observed, self._deployed, j)
        for c in np.flatnonzero(self._ended >= 0):  # a `last` point: no later stage for that carrier
            state.valid[c, self._ended[c] + 1 :] = False
        for c in range(C):  # a carrier that went on by itself (or passed j unheard) cannot deploy at j
            fact = self._facts.get((c, j))
            if (fact is not None and not fact.deploy) or (fact is None and self._passed(c, j)):
                state.valid[c, j] = False
                state.observed[c, j] = np.nan
        view = StageView.of(self._problem, state)
        start = time.perf_counter()
        try:
            action = np.asarray(decide_stage(self._problem, self._planner, state), dtype=bool).reshape(C)
        except Exception as exc:  # a planner failure must not stop the mission
            self._report(
                "error",
                "",
                "algorithm",
                f"{self._algorithm} failed at stage {j} ({type(exc).__name__}: {brief(str(exc), 120)}); "
                "only forced deployments",
            )
            action = view.forced.copy()
        self.decide_seconds.append(time.perf_counter() - start)
        if np.any(action & ~view.allowed):  # decide_stage enforces this already; never trust, always check
            self._report(
                "error", "", "algorithm", f"planner deployed where not allowed at stage {j}; dropped"
            )
        return action & view.allowed

    def _rebuild_problem(self) -> Any:
        return self.config.problem(positions=self._positions.copy(), valid=self._valid.copy())

    def _open_journal(self, path: str) -> None:
        journal, entries, notes = Journal.open(
            path, self.config.fingerprint(), self.config.summary(), carriers=len(self.carriers)
        )
        self._journal = journal
        for note in notes:
            self._report("warning", "", "journal", note.removeprefix("journal: "))
        stages = 0
        for entry in entries:
            if isinstance(entry, AnnouncedEntry):
                self._replay_announced(path, entry)
                continue
            stages += 1
            if entry.stage >= self.num_stages:
                raise MissionError(
                    f"journal: {path} holds stage {entry.stage} >= num_stages {self.num_stages}"
                )
            commands = []
            for c, raw in enumerate(entry.commands):
                if raw["carrier_id"] != self.carriers[c] or raw["stage"] != entry.stage:
                    raise MissionError(f"journal: {path} stage {entry.stage} lists carriers out of order")
                cmd = CommandOut(**{k: raw[k] for k in CommandOut.__dataclass_fields__})
                if cmd.deploy and not entry.valid[c]:
                    raise MissionError(f"journal: {path} deploys at an invalid stage {entry.stage}")
                fact = self._facts.get((c, entry.stage))
                if fact is not None and fact.deploy != cmd.deploy:
                    raise MissionError(
                        f"journal: {path} stage {entry.stage} contradicts {raw['carrier_id']}'s announcement"
                    )
                commands.append(cmd)
                if entry.returned:
                    self._deployed[c, list(entry.returned[c])] = False
                if entry.ended and entry.ended[c]:
                    self._end_mission(c, entry.stage, report=False)
                self._valid[c, entry.stage] = entry.valid[c]
                self._observed[c, entry.stage] = cmd.value if entry.valid[c] else np.nan
                if entry.positions[c] is not None:
                    self._positions[c, entry.stage] = entry.positions[c]
            self._apply(entry.stage, commands)
            if np.any(self.remaining < 0):
                raise MissionError(f"journal: {path} deploys more passengers than a carrier holds")
        if entries:
            self.counters["commands"] = 0
            self._report(
                "info",
                "",
                "journal",
                f"recovered {stages} decided stages and {len(self._facts)} announced decisions from "
                f"{path}; "
                f"{int(self._deployed.sum())} deployments kept, continuing at stage {self.stage}",
            )
            if self.config.positions_matter:
                self._problem = self._rebuild_problem()

    def _replay_announced(self, path: str, entry: AnnouncedEntry) -> None:
        """Apply one journalled announcement again (it was checked before it was written)."""
        c = self._index.get(entry.carrier_id)
        if c is None or any(f.stage >= self.num_stages for f in entry.facts):
            raise MissionError(f"journal: {path} holds an announcement of an unknown carrier or stage")
        if any(not self._deployed[c, k] for k in entry.returned):
            raise MissionError(f"journal: {path} takes back a deployment {entry.carrier_id} never had")
        contradicted = [
            f.stage for f in entry.facts if f.stage < self.stage and self._deployed[c, f.stage] != f.deploy
        ]
        if entry.overrides and list(entry.overrides) != contradicted:
            raise MissionError(f"journal: {path} overrides of {entry.carrier_id} do not match its books")
        self._take_facts(c, list(entry.facts), list(entry.returned), report=False)
        t = max(f.stage for f in entry.facts)
        self._told[c] = max(self._told[c], t)
        self._latest[c] = max(self._latest[c], t)
        if self.remaining[c] < 0:
            raise MissionError(f"journal: {path} deploys more passengers than {entry.carrier_id} holds")


def _verb(deploy: bool) -> str:
    return "deploy" if deploy else "continue"


def _as_float(value: Any) -> float:
    try:
        if isinstance(value, bool):
            return NAN
        return float(value)
    except (TypeError, ValueError, OverflowError):
        return NAN


def _as_position(value: Any) -> tuple[float, float, float] | None:
    """(x, y, z) from a tuple/list or an object with x, y, z; None when not three finite numbers."""
    if value is None:
        return None
    if all(hasattr(value, a) for a in ("x", "y", "z")):
        value = (value.x, value.y, value.z)
    try:
        xyz = tuple(float(v) for v in value)
    except (TypeError, ValueError, OverflowError):
        return None
    return xyz if usable_position(xyz) else None  # type: ignore[return-value]
