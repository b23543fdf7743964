"""One carrier's own deployments under dec_rollout: its stages, central commands, deadlines, fleet messages.

`CarrierMission` is the ROS-free bookkeeping of the carrier_planner node. Rules:

* One decision per stage, in stage order, never undone. A point for a stage already decided is
  ignored; a point for a later stage first decides the stages passed over (no point: invalid, no
  deployment). A ``last`` point ends the carrier's mission (no later stage is planned).
* Every decision runs the carrier's own planner (`DecentralizedPlanner.decide_carrier` on its own
  row and its inbox), so its random stream stays that of `evaluate` whatever the central planner does.
* Hybrid mode (``command_deadline`` > 0 s): a decision point waits up to ``command_deadline``
  seconds for the central planner's command for (carrier, stage); a command that came in time
  (before or after the point) is followed, unless the stage view refuses it (a deployment with no
  passenger left or at an invalid stage, a forced deployment skipped): then the carrier's rules win.
  Without a command in time the carrier decides locally. A central command for a stage already
  decided is ignored (a warning when it differs from the decision).
* ``command_deadline`` 0: every decision is local and central commands are ignored.
* A decision that did not follow a central command is *local*: announced as a fact (FleetState
  local=true). Never two deployments at one stage, never more than the carrier's passengers.
* Teammates' FleetState are the planner's inbox (the newest per teammate). Own messages, unknown
  senders, other missions and malformed messages are ignored with a report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from marsupial_deploy_ros.io.files import brief
from marsupial_deploy_ros.io.messages import FleetStateRecord
from marsupial_deploy_ros.mission.coordinator import Report
from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.planning.errors import unknown_carrier
from marsupial_deploy_ros.planning.evaluation import stage_state
from marsupial_deploy_ros.planning.planners.decentralized import (
    PRIOR_SAMPLES,
    DecentralizedPlanner,
    FleetMessage,
    base_policy_marginals,
)
from marsupial_deploy_ros.planning.stage_view import StageView

if TYPE_CHECKING:
    from marsupial_deploy_ros.mission.config import PlannerConfig

# Central commands kept for stages not reached yet (a flood cannot grow the book beyond the mission).
_AHEAD_KEPT = 100_000


@dataclass(frozen=True)
class CarrierDecision:
    """The carrier's decision at one stage (what it publishes as DeployCommand and FleetState)."""

    stage: int
    deploy: bool
    local: bool  # not a central command followed: an announcement the central planner takes as fact
    value: float  # the point's value, NaN at an invalid stage
    threshold: float  # its SSAP threshold at that stage (+inf without a valid stage or passenger)
    remaining: int  # passengers left after the stage
    deployed: tuple[int, ...]  # stages <= stage at which it deployed
    intent: np.ndarray  # (N,) probability of deploying at each later stage
    algorithm: str  # who decided: the central planner's algorithm, or dec_rollout


@dataclass(frozen=True)
class _Central:
    deploy: bool
    algorithm: str


class CarrierMission:
    """Carrier ``carrier_id``'s mission under ``config`` (algorithm dec_rollout) (module docstring).

    The node feeds `on_point`, `on_central` and `on_tick` with its clock (seconds); each returns the
    decisions made (in stage order) to publish. `on_fleet` files a teammate's FleetState in the
    planner's inbox. `drain_reports` gives the log lines.
    """

    def __init__(self, config: PlannerConfig, carrier_id: str, command_deadline: float, mission: int = 1):
        self.config = config
        self.problem = config.problem()
        if str(carrier_id) not in self.problem.carriers:
            ids = self.problem.carriers  # at most 10 quoted: a fleet of thousands is one short line
            more = f", ... ({len(ids)} in all)" if len(ids) > 10 else ""
            raise MissionError(
                f"carrier_id: {brief(carrier_id)} is not one of carrier_ids ({', '.join(ids[:10])}{more})"
            )
        if not (math.isfinite(command_deadline) and command_deadline >= 0):
            raise MissionError(f"command_deadline: must be a number of seconds >= 0, got {command_deadline}")
        self.carrier_id = str(carrier_id)
        self.index = self.problem.carrier_index(self.carrier_id)
        self.command_deadline = float(command_deadline)
        self.mission = int(mission)
        planner = config.new_planner()
        if not isinstance(planner, DecentralizedPlanner):
            raise MissionError(
                f"algorithm: carrier_planner plans with dec_rollout, got {brief(config.algorithm)}"
            )
        self.planner = planner
        planner.reset(self.problem)
        C, N = self.problem.n_carriers, self.problem.stages
        self.stage = 0  # the next stage to decide
        self.ended: int | None = None  # the stage of a `last` point
        self._observed = np.full((C, N), np.nan)
        self._deployed = np.zeros((C, N), dtype=bool)
        self._pending: tuple[int, bool, float, float] | None = None  # (stage, valid, value, deadline)
        self._central: dict[int, _Central] = {}
        self._decisions: dict[int, CarrierDecision] = {}
        self._reports: list[Report] = []
        self._base: np.ndarray | None = None
        self.counters = {"points": 0, "central": 0, "central_late": 0, "fleet": 0, "fleet_ignored": 0}

    # -------------------------------------------------------------- state
    @property
    def num_stages(self) -> int:
        return int(self.problem.stages)

    @property
    def finished(self) -> bool:
        """Every stage decided (or the carrier's mission ended with a `last` point)."""
        return self.stage >= self.num_stages or (self.ended is not None and self.stage > self.ended)

    @property
    def remaining(self) -> int:
        """Passengers aboard by the carrier's own count."""
        i = self.index
        return int(self.problem.passengers[i]) - int(self._deployed[i].sum())

    @property
    def waiting(self) -> int | None:
        """The stage whose point waits for a central command, or None."""
        return None if self._pending is None else self._pending[0]

    def decision(self, stage: int) -> CarrierDecision | None:
        """The decision taken at ``stage`` (None: not decided yet)."""
        return self._decisions.get(int(stage))

    def heard(self) -> dict[str, int]:
        """{teammate: the stage of the newest message heard from it}."""
        ids = self.problem.carriers
        return {ids[k]: int(m.stage) for k, m in sorted(self.planner.heard(self.index).items())}

    def drain_reports(self) -> list[Report]:
        """Log lines since the last call."""
        out, self._reports = self._reports, []
        return out

    def _report(self, level: str, field: str, message: str) -> None:
        self._reports.append(Report(level, self.carrier_id, field, message))

    # -------------------------------------------------------------- inputs
    def on_point(
        self, stage: int, valid: bool, value: float, now: float, last: bool = False
    ) -> list[CarrierDecision]:
        """The carrier's decision point at ``stage``: decided now (local mode, a central command
        already in) or kept until its central command or deadline."""
        self.counters["points"] += 1
        stage = int(stage)
        if not 0 <= stage < self.num_stages:
            self._report(
                "warning", "stage", f"point for stage {stage} outside 0..{self.num_stages - 1}; ignored"
            )
            return []
        if self.finished or stage < self.stage or stage == self.waiting:
            self._report("info", "stage", f"point for stage {stage} already decided or waiting; ignored")
            return []
        ok = bool(valid) and math.isfinite(float(value)) and float(value) >= 0
        if bool(valid) and not ok:
            self._report(
                "warning",
                "value",
                f"{brief(value)} is not a finite value >= 0; stage {stage} taken as invalid",
            )
        out = self._pass_to(stage)
        if last:
            self.ended = stage
        self._observed[self.index, stage] = float(value) if ok else np.nan
        if self.command_deadline <= 0 or stage in self._central:
            out.append(self._decide(stage, ok))
        else:
            self._pending = (stage, ok, float(value) if ok else math.nan, float(now) + self.command_deadline)
        return out

    def on_central(self, stage: int, deploy: bool, algorithm: str, now: float) -> list[CarrierDecision]:
        """The central planner's command for this carrier at ``stage``: followed when its point is
        waiting, kept when the point has not come yet, ignored when the stage is decided."""
        self.counters["central"] += 1
        stage = int(stage)
        if self.command_deadline <= 0:
            return []
        if not 0 <= stage < self.num_stages:
            self._report(
                "warning", "central_command", f"command for stage {stage} outside the mission; ignored"
            )
            return []
        done = self._decisions.get(stage)
        if done is not None or stage < self.stage:
            self.counters["central_late"] += 1
            if done is not None and done.local and done.deploy != bool(deploy):
                self._report(
                    "warning",
                    "central_command",
                    f"late command for stage {stage} (deploy={bool(deploy)}) ignored: decided locally "
                    f"(deploy={done.deploy})",
                )
            elif done is not None and done.local:
                self._report(
                    "info", "central_command", f"late command for stage {stage} ignored: decided locally"
                )
            return []
        if stage not in self._central and len(self._central) < _AHEAD_KEPT:
            self._central[stage] = _Central(bool(deploy), str(algorithm))
        if stage == self.waiting:
            assert self._pending is not None
            _, ok, _, _ = self._pending
            self._pending = None
            return [self._decide(stage, ok)]
        return []

    def on_tick(self, now: float) -> list[CarrierDecision]:
        """A waiting point whose deadline has passed is decided locally."""
        if self._pending is None or float(now) < self._pending[3]:
            return []
        stage, ok, _, _ = self._pending
        self._pending = None
        self._report(
            "info", "command_deadline", f"no central command for stage {stage} in time; deciding locally"
        )
        return [self._decide(stage, ok)]

    def on_fleet(self, record: FleetStateRecord) -> bool:
        """A teammate's FleetState into the planner's inbox; False (and a report) when ignored."""
        why = self._fleet_problem(record)
        if why is not None:
            self.counters["fleet_ignored"] += 1
            if why:
                self._report("warning", "fleet", why)
            return False
        self.counters["fleet"] += 1
        k = self.problem.carrier_index(record.carrier_id)
        intent = np.asarray(record.intent, dtype=np.float64)
        self.planner.receive(
            self.index,
            FleetMessage(
                k, int(record.stage), int(record.passengers_remaining), tuple(record.deployed_stages), intent
            ),
        )
        return True

    def _fleet_problem(self, r: FleetStateRecord) -> str | None:
        """Why a FleetState is ignored ('' = silently), None when it is usable."""
        if r.carrier_id == self.carrier_id:
            return ""
        if r.carrier_id not in self.problem.carriers:
            return f"{unknown_carrier(r.carrier_id, self.problem.carriers)}; message ignored"
        if int(r.mission) != self.mission:
            return ""  # a teammate's other mission (before a reset or after a restart)
        N = self.num_stages
        if not 0 <= int(r.stage) < N:
            return f"{r.carrier_id}: stage {r.stage} outside 0..{N - 1}; ignored"
        intent = np.asarray(r.intent, dtype=np.float64)
        if intent.shape != (N,) or not np.all(np.isfinite(intent)) or np.any((intent < 0) | (intent > 1)):
            return f"{r.carrier_id}: intent must be {N} probabilities in [0, 1]; message ignored"
        k = self.problem.carrier_index(r.carrier_id)
        dep = list(r.deployed_stages)
        carried = int(self.problem.passengers[k])
        if (
            any(not 0 <= s <= r.stage for s in dep)
            or len(set(dep)) != len(dep)
            or len(dep) + int(r.passengers_remaining) != carried
        ):
            return (
                f"{r.carrier_id}: deployed_stages {dep} and passengers_remaining {r.passengers_remaining} "
                f"do not fit its {carried} passengers by stage {r.stage}; ignored"
            )
        return None

    # -------------------------------------------------------------- deciding
    def _pass_to(self, stage: int) -> list[CarrierDecision]:
        """Decide every stage before ``stage`` not decided yet (a waiting point: as it is, now)."""
        out = []
        while self.stage < stage and not self.finished:
            j = self.stage
            ok = False
            if self._pending is not None and self._pending[0] == j:
                ok = self._pending[1]
                self._pending = None
                self._report(
                    "info",
                    "command_deadline",
                    f"point for stage {stage} came first; stage {j} decided locally now",
                )
            out.append(self._decide(j, ok))
        return out

    def _state(self, j: int) -> Any:
        """What carrier i sees at stage j, as evaluate's stage_state shows it (teammates' rows unknown)."""
        state = stage_state(self.problem, self._observed, self._deployed, j)
        if self.ended is not None:
            state.valid[self.index, self.ended + 1 :] = False
        return state

    def _decide(self, j: int, ok: bool) -> CarrierDecision:
        """Stage j decided: the carrier's own choice, or the central command it follows."""
        assert j == self.stage
        i = self.index
        if not ok:
            self._observed[i, j] = np.nan
        state = self._state(j)
        view = StageView.of(self.problem, state)
        try:
            own, intent = self.planner.decide_carrier(self.problem, view, state, i)
        except Exception as exc:  # a planner failure must not stop the carrier: plain SSAP decides
            own = bool(view.ssap_action(np.asarray(state.observed[:, j]))[i])
            intent = self._base_intent(j)
            self._report(
                "error",
                "algorithm",
                f"dec_rollout failed at stage {j} ({type(exc).__name__}: {brief(str(exc), 100)}); "
                "SSAP decides",
            )
        mask = np.zeros(self.problem.n_carriers, dtype=bool)
        mask[i] = bool(own)
        deploy = bool(view.enforce(mask)[i])
        local, algorithm = True, self.config.algorithm
        central = self._central.pop(j, None) if self.command_deadline > 0 else None
        if central is not None:
            mask[i] = central.deploy
            feasible = bool(view.enforce(mask)[i])
            if feasible != central.deploy:
                self._report(
                    "warning",
                    "central_command",
                    f"command deploy={central.deploy} at stage {j} refused by the stage view "
                    f"({self.remaining} passengers left, stage {'valid' if ok else 'invalid'}); "
                    f"deploy={feasible} decided locally",
                )
            else:
                local, algorithm = False, central.algorithm
            if feasible != deploy:  # the intent of the other choice: the base policy under the prior
                intent = self._base_intent(j)
            deploy = feasible
        self._deployed[i, j] = deploy
        self.stage = j + 1
        value = float(self._observed[i, j])
        d = CarrierDecision(
            stage=j,
            deploy=deploy,
            local=local,
            value=value,
            threshold=float(view.threshold_now()[i]),
            remaining=self.remaining,
            deployed=tuple(int(s) for s in np.flatnonzero(self._deployed[i, : j + 1])),
            intent=np.asarray(intent, dtype=np.float64),
            algorithm=algorithm,
        )
        self._decisions[j] = d
        return d

    def _base_intent(self, j: int) -> np.ndarray:
        if self._base is None:
            self._base = base_policy_marginals(self.problem, PRIOR_SAMPLES, int(self.planner.seed))
        out = np.array(self._base[self.index], dtype=np.float64)
        out[: j + 1] = 0.0
        return out

    def fleet_record(self, d: CarrierDecision, stamp_ns: int) -> FleetStateRecord:
        """The FleetState announcing decision ``d``."""
        return FleetStateRecord(
            stamp_ns=int(stamp_ns),
            carrier_id=self.carrier_id,
            mission=self.mission,
            stage=d.stage,
            deploy=d.deploy,
            local=d.local,
            passengers_remaining=d.remaining,
            deployed_stages=d.deployed,
            intent=tuple(float(q) for q in d.intent),
            value=d.value,
        )
