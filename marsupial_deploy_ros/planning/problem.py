"""The multi-carrier deployment problem and the state of a mission at one stage.

Conventions: carriers c = 0..C-1 in ``Problem.carriers`` order, stages j = 0..N-1, arrays
carrier-major (C, N), NaN = invalid or not yet observed. "n stages remaining" at stage j counts the
carrier's valid stages >= j. The rules that follow from a state (allowed, forced, thresholds, joint
actions) are in ``stage_view``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError, brief, carrier_index
from marsupial_deploy_ros.planning.horizon import KNOWN, Horizon, horizon_from_spec, horizons_from_spec
from marsupial_deploy_ros.planning.priors import Prior, prior_from_spec
from marsupial_deploy_ros.planning.ssap import Thresholds
from marsupial_deploy_ros.planning.stage_view import ThresholdTables, stages_left

# Sanity limits on problem sizes (a bad input must not exhaust memory).
MAX_STAGES = 1_000_000


def check_passengers_fit(carrier_id: str, passengers: int | np.integer, valid: np.ndarray) -> None:
    """PlanningError naming ``passengers.<carrier_id>`` when a carrier has more passengers than the
    stages its row ``valid`` (N,) bool marks (the schedule's, or those a trial can deploy at)."""
    n_valid = int(valid.sum())
    if passengers > n_valid:
        raise PlanningError(
            f"passengers.{carrier_id}: {passengers} passengers but only {n_valid} valid stages"
        ) from None


@dataclass(frozen=True, eq=False)
class Problem:
    """Carriers, passengers, stages, per-stage priors, the validity schedule and the conflicts.

    ``horizons`` (one per carrier, default the known horizon) say when a mission may end early;
    ``learning`` says whose values an uncertain prior learns from: ``carrier`` (its own), ``team``
    (every carrier sharing that prior object) or ``off`` (plan with the prior predictive throughout).
    """

    carriers: tuple[str, ...]
    passengers: np.ndarray  # (C,) int64
    stages: int  # N
    priors: tuple[tuple[Prior, ...], ...]  # [c][j]
    conflicts: Conflicts
    valid: np.ndarray = field(default=None)  # type: ignore[assignment]  # (C, N) bool, default all True
    horizons: tuple[Horizon, ...] = field(default=None)  # type: ignore[assignment]  # (C,), default KNOWN
    learning: str = "carrier"

    def __post_init__(self) -> None:
        carriers = tuple(str(c) for c in self.carriers)
        object.__setattr__(self, "carriers", carriers)
        n_c = len(carriers)
        if n_c == 0:
            raise PlanningError("carriers: must list at least one carrier") from None
        if len(set(carriers)) != n_c:
            dup = next(c for c in carriers if carriers.count(c) > 1)
            raise PlanningError(f"carriers: duplicate carrier id {brief(dup)}") from None
        if isinstance(self.stages, bool) or not isinstance(self.stages, int | np.integer) or self.stages < 1:
            raise PlanningError(f"stages: must be an integer >= 1, got {brief(self.stages)}") from None
        n_s = int(self.stages)
        object.__setattr__(self, "stages", n_s)
        pas = np.asarray(self.passengers)
        if pas.shape != (n_c,) or not np.issubdtype(pas.dtype, np.integer):
            raise PlanningError(f"passengers: must be {n_c} integers, got {brief(self.passengers)}") from None
        pas = pas.astype(np.int64)
        valid = np.ones((n_c, n_s), dtype=bool) if self.valid is None else np.asarray(self.valid, dtype=bool)
        if valid.shape != (n_c, n_s):
            raise PlanningError(f"valid: must have shape ({n_c}, {n_s}), got {valid.shape}") from None
        for c, cid in enumerate(carriers):
            if pas[c] < 0:
                raise PlanningError(f"passengers.{cid}: must be >= 0, got {pas[c]}") from None
            check_passengers_fit(cid, pas[c], valid[c])
        if len(self.priors) != n_c or any(len(row) != n_s for row in self.priors):
            raise PlanningError(f"priors: must be {n_c} rows of {n_s} priors") from None
        if self.conflicts.carriers != n_c or self.conflicts.stages != n_s:
            raise PlanningError(
                f"conflicts: built for {self.conflicts.carriers} carriers x {self.conflicts.stages} stages, "
                f"problem has {n_c} x {n_s}"
            ) from None
        from marsupial_deploy_ros.planning.learning import UncertainPrior, check_learning

        for c, row in enumerate(self.priors):
            if any(isinstance(p, UncertainPrior) for p in row) and any(p is not row[0] for p in row):
                raise PlanningError(
                    f"prior.{carriers[c]}: an uncertain (learning) prior must be the same at every stage"
                ) from None
        object.__setattr__(self, "learning", check_learning(self.learning))
        horizons = self.horizons
        if horizons is None:
            horizons = (KNOWN,) * n_c
        elif isinstance(horizons, Horizon):
            horizons = (horizons,) * n_c
        if len(horizons) != n_c:
            raise PlanningError(f"hazard: {len(horizons)} horizons given for {n_c} carriers") from None
        object.__setattr__(
            self,
            "horizons",
            tuple(horizon_from_spec(h, f"hazard.{cid}") for h, cid in zip(horizons, carriers, strict=True)),
        )
        pas.setflags(write=False)
        valid = valid.copy()
        valid.setflags(write=False)
        object.__setattr__(self, "passengers", pas)
        object.__setattr__(self, "valid", valid)
        object.__setattr__(self, "priors", tuple(tuple(row) for row in self.priors))

    # -- constructors ---------------------------------------------------------------------------------
    @classmethod
    def stationary(
        cls,
        carriers: Sequence[str] | int,
        passengers: int | Sequence[int] | Mapping[str, int],
        stages: int,
        prior: Prior | Mapping | Sequence[Prior | Mapping],
        conflicts: Conflicts | None = None,
        valid: np.ndarray | None = None,
        hazard: Any = None,
        learning: str = "carrier",
    ) -> Problem:
        """One prior for every stage (or one per carrier); carriers may be a count (ids "0", "1", ...).

        ``hazard``: a hazard spec for every carrier, or a mapping carrier -> spec
        (``horizon.horizons_from_spec``).
        """
        ids = (
            tuple(str(c) for c in range(carriers)) if isinstance(carriers, int) else tuple(map(str, carriers))
        )
        n_c = len(ids)
        pas = _passengers(passengers, ids)
        if isinstance(prior, Sequence) and not isinstance(prior, str | Mapping):
            if len(prior) != n_c:
                raise PlanningError(f"prior: {len(prior)} priors given for {n_c} carriers") from None
            per = [prior_from_spec(p, f"prior[{i}]") for i, p in enumerate(prior)]
        else:
            per = [prior_from_spec(prior)] * n_c
        if isinstance(stages, bool) or not isinstance(stages, int | np.integer) or stages < 1:
            raise PlanningError(f"stages: must be an integer >= 1, got {brief(stages)}") from None
        if stages > MAX_STAGES:
            raise PlanningError(f"stages: must be <= {MAX_STAGES}, got {brief(stages)}") from None
        priors = tuple((per[c],) * int(stages) for c in range(n_c))
        if conflicts is None:
            conflicts = Conflicts.none(n_c, int(stages))
        horizons = horizons_from_spec(hazard, ids)
        return cls(ids, pas, int(stages), priors, conflicts, valid, horizons, learning)

    # -- derived --------------------------------------------------------------------------------------
    @property
    def n_carriers(self) -> int:
        return len(self.carriers)

    def carrier_index(self, carrier_id: str) -> int:
        """Index of a carrier id (PlanningError if unknown)."""
        return carrier_index(carrier_id, self.carriers, "carrier")

    @cached_property
    def is_stationary(self) -> bool:
        """True when every stage of every carrier has the same prior object."""
        first = self.priors[0][0]
        return all(p is first for row in self.priors for p in row)

    @property
    def has_hazard(self) -> bool:
        """True when some carrier's mission may end before its last scheduled stage."""
        return not all(h.known for h in self.horizons)

    @cached_property
    def learns(self) -> bool:
        """True when some carrier has an uncertain prior and learning is on."""
        from marsupial_deploy_ros.planning.learning import UncertainPrior

        return self.learning != "off" and any(isinstance(row[0], UncertainPrior) for row in self.priors)

    def survival(self, carrier: int, valid: np.ndarray | None = None) -> np.ndarray | None:
        """Survival factors of the carrier's valid stages (None for a known horizon)."""
        horizon = self.horizons[carrier]
        if horizon.known:
            return None
        return horizon.survival(self.valid[carrier] if valid is None else valid)

    @cached_property
    def tables(self) -> ThresholdTables:
        """The problem's one threshold cache (planners, stage views and ``thresholds`` share it)."""
        return ThresholdTables(self)

    def thresholds(self, carrier: int) -> Thresholds:
        """SSAP thresholds of one carrier over its scheduled valid stages (cached).

        table[n, r] with n = the carrier's valid stages left is the value to beat at that point.
        """
        return self.tables.carrier(carrier, self.valid, 0)

    def initial_state(
        self, observed: np.ndarray | None = None, valid: np.ndarray | None = None
    ) -> StageState:
        """State at stage 0; ``observed`` (C,) = stage-0 values (NaN = invalid); ``valid`` (C,) overrides."""
        obs = np.full((self.n_carriers, self.stages), np.nan)
        val = np.array(self.valid, dtype=bool)
        state = StageState(
            stage=0,
            observed=obs,
            valid=val,
            deployed=np.zeros((self.n_carriers, self.stages), dtype=bool),
            remaining=np.array(self.passengers, dtype=np.int64),
        )
        if observed is not None or valid is not None:
            state = state.observe(observed, valid)
        return state


@dataclass(frozen=True, eq=False)
class StageState:
    """What an online planner knows when deciding ``stage``."""

    stage: int
    observed: np.ndarray  # (C, N): values at stages <= stage, NaN elsewhere and where invalid
    valid: np.ndarray  # (C, N): schedule, with column `stage` = the actual validity now
    deployed: np.ndarray  # (C, N) bool, deployments at stages < stage
    remaining: np.ndarray  # (C,) passengers left

    @property
    def n_carriers(self) -> int:
        return self.observed.shape[0]

    @property
    def stages(self) -> int:
        return self.observed.shape[1]

    @property
    def done(self) -> bool:
        """True once every stage has been decided."""
        return self.stage >= self.stages

    def values_now(self) -> np.ndarray:
        """(C,) the values observed at the current stage (NaN where invalid)."""
        return self.observed[:, self.stage]

    def remaining_valid(self) -> np.ndarray:
        """(C,) valid stages >= the current one (current validity + schedule)."""
        return stages_left(self.valid)[:, self.stage]

    def observe(self, observed: np.ndarray | None, valid: np.ndarray | None = None) -> StageState:
        """Set the current stage's values (C,); validity defaults to schedule & value not NaN."""
        j = self.stage
        obs = self.observed.copy()
        val = self.valid.copy()
        if observed is not None:
            x = np.asarray(observed, dtype=np.float64).reshape(-1)
            if x.shape != (self.n_carriers,):
                raise PlanningError(f"observed: must have {self.n_carriers} values, got {x.shape}") from None
        else:
            x = obs[:, j]
        if valid is not None:
            v = np.asarray(valid, dtype=bool).reshape(-1)
            if v.shape != (self.n_carriers,):
                raise PlanningError(f"valid: must have {self.n_carriers} values, got {v.shape}") from None
        else:
            v = val[:, j]
        v = v & ~np.isnan(x)
        val[:, j] = v
        obs[:, j] = np.where(v, x, np.nan)
        return StageState(j, obs, val, self.deployed.copy(), self.remaining.copy())

    def after(
        self,
        action: np.ndarray,
        observed_next: np.ndarray | None = None,
        valid_next: np.ndarray | None = None,
    ) -> StageState:
        """The state at the next stage after deploying ``action`` (C,) bool (already enforced) now.

        At the last stage (or with observed_next None) the next stage's values are left NaN/unset.
        """
        a = np.asarray(action, dtype=bool).reshape(-1)
        if a.shape != (self.n_carriers,):
            raise PlanningError(f"action: must have {self.n_carriers} entries, got {a.shape}") from None
        j = self.stage
        deployed = self.deployed.copy()
        deployed[:, j] = a
        remaining = self.remaining - a.astype(np.int64)
        nxt = StageState(j + 1, self.observed.copy(), self.valid.copy(), deployed, remaining)
        if j + 1 < self.stages and (observed_next is not None or valid_next is not None):
            nxt = nxt.observe(observed_next, valid_next)
        return nxt


def _passengers(passengers: Any, ids: tuple[str, ...], field: str = "passengers") -> np.ndarray:
    def one(v: Any, where: str) -> int:
        if isinstance(v, bool) or not isinstance(v, int | np.integer):
            if isinstance(v, float) and v.is_integer():
                v = int(v)
            else:
                raise PlanningError(f"{where}: must be an integer, got {brief(v)}") from None
        if v < 0:
            raise PlanningError(f"{where}: must be >= 0, got {brief(v)}") from None
        if v > MAX_STAGES:
            raise PlanningError(f"{where}: must be <= {MAX_STAGES}, got {brief(v)}") from None
        return int(v)

    if isinstance(passengers, Mapping):
        for k in passengers:
            carrier_index(k, ids, field)
        missing = [c for c in ids if c not in {str(k) for k in passengers}]
        if missing:
            raise PlanningError(f"{field}.{missing[0]}: missing") from None
        by = {str(k): v for k, v in passengers.items()}
        return np.array([one(by[c], f"{field}.{c}") for c in ids], dtype=np.int64)
    if isinstance(passengers, Sequence | np.ndarray) and not isinstance(passengers, str):
        if len(passengers) != len(ids):
            raise PlanningError(f"{field}: {len(passengers)} values given for {len(ids)} carriers") from None
        return np.array(
            [one(v, f"{field}.{c}") for v, c in zip(passengers, ids, strict=True)], dtype=np.int64
        )
    return np.array([one(passengers, field)] * len(ids), dtype=np.int64)
