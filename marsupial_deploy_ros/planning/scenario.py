"""Scenarios: a mission's carriers, passengers, stages, prior, conflicts
and optionally its observed values, turned into a Problem plus trials.

    carriers: [r1, r2, r3]
    passengers: 3                        # per carrier, or {r1: 3, r2: 2, r3: 1}
    stages: 10
    prior: {family: poisson, lam: 4.0}   # or {r1: spec | [spec per stage], ...} (every carrier)
    overlaps: [[[r1, 3], [r2, 7], [r3, 6]], [[r1, 6], [r3, 3]]]   # or conflict_radius: 30 with positions
    positions: {r1: [[x, y, z], ...], ...}                         # optional, null = unknown
    observations: {r1: [3, 5, null, ...], ...}                     # optional; a list = one trial each
    valid: {r1: [true, true, false, ...], ...}                      # optional validity schedule
    hazard: 0.05                  # optional: the mission may end after any stage; or a per-stage list,
                                  # {stages: [8, 10], probs: [0.3, 0.7]} (a distribution over N), or per
                                  # carrier {r1: 0.05, r2: 0.1}
    learning: carrier             # optional, with an uncertain prior: carrier (default) | team | off
    name: demo                                                      # optional
    comms: {loss: 0.25, delay: 1}                                   # optional (planning.comms)

``null`` in observations marks an invalid stage (carrier not started, stalled, finished). The validity
schedule is part of the Problem (planners know it in advance), so every trial must have its nulls at
the same stages, and they must agree with ``valid`` when both are given. Every bad input raises a
one-line PlanningError naming the field. Files (YAML or JSON) are read by ``io.specs.load_scenario``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from marsupial_deploy_ros.planning.comms import Comms, comms_from_dict, comms_to_dict
from marsupial_deploy_ros.planning.conflicts import (
    Conflicts,
    check_coordinate,
    check_points,
    check_radius,
)
from marsupial_deploy_ros.planning.errors import PlanningError, brief, carrier_index
from marsupial_deploy_ros.planning.horizon import horizons_from_spec
from marsupial_deploy_ros.planning.learning import check_learning
from marsupial_deploy_ros.planning.priors import Prior, prior_from_spec
from marsupial_deploy_ros.planning.problem import Problem, _passengers

FIELDS = (
    "name",
    "carriers",
    "passengers",
    "stages",
    "prior",
    "overlaps",
    "conflict_radius",
    "positions",
    "observations",
    "valid",
    "hazard",
    "learning",
    "comms",
)


@dataclass(frozen=True, eq=False)
class Scenario:
    """A loaded scenario: the Problem, its trials ((C, N) arrays, NaN = invalid) if given, positions."""

    problem: Problem
    trials: list[np.ndarray] | None
    positions: np.ndarray | None  # (C, N, 3), NaN where unknown
    source: str = "scenario"
    name: str | None = None
    conflict_radius: float | None = None
    comms: Comms | None = None  # the communication model decentralized planners are evaluated with


def _int(value: Any, field: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        else:
            raise PlanningError(f"{field}: must be an integer, got {brief(value)}") from None
    if value < minimum:
        raise PlanningError(f"{field}: must be >= {minimum}, got {brief(value)}") from None
    return int(value)


def _per_carrier(data: Any, ids: tuple[str, ...], field: str) -> dict[str, Any]:
    """A mapping with exactly the carrier ids as keys."""
    if not isinstance(data, Mapping):
        raise PlanningError(
            f"{field}: must be a mapping carrier -> list, got {type(data).__name__}"
        ) from None
    keys = [str(k) for k in data]
    for k in data:
        carrier_index(k, ids, field)
    for c in ids:
        if c not in keys:
            raise PlanningError(f"{field}.{c}: missing") from None
    return {str(k): v for k, v in data.items()}


def _list(value: Any, field: str, length: int) -> Sequence:
    if isinstance(value, str | bytes | Mapping) or not isinstance(value, Sequence):
        raise PlanningError(
            f"{field}: must be a list of {length} entries, got {type(value).__name__}"
        ) from None
    if len(value) != length:
        raise PlanningError(
            f"{field}: must have {length} entries (one per stage), got {len(value)}"
        ) from None
    return value


def _observation_row(row: Any, field: str, stages: int) -> np.ndarray:
    out = np.full(stages, np.nan)
    for j, v in enumerate(_list(row, field, stages)):
        if v is None:
            continue
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            raise PlanningError(f"{field}[{j}]: must be a number or null, got {brief(v)}") from None
        x = float(v)
        if math.isnan(x):
            raise PlanningError(f"{field}[{j}]: NaN observation (use null for an invalid stage)") from None
        if math.isinf(x):
            raise PlanningError(f"{field}[{j}]: must be finite, got {x}") from None
        if x < 0:
            raise PlanningError(f"{field}[{j}]: negative observation {brief(v)}") from None
        out[j] = x
    return out


def _is_prior(value: Any) -> bool:
    """Whether a value of a ``prior`` mapping is itself a prior: a spec mapping or a Prior, or a list
    holding one (a spec's own values are numbers or lists of numbers)."""
    items = value if isinstance(value, list | tuple) else [value]
    return any(isinstance(v, Mapping | Prior) for v in items)


def _per_carrier_priors(spec: Any, ids: tuple[str, ...]) -> bool:
    """Whether a ``prior`` value is the per-carrier form {carrier: spec | [spec per stage]}: a mapping
    without ``family`` of which a key names a carrier or a value is a prior. Every other mapping is one
    spec; so a per-carrier mapping with a mistyped carrier is refused by that key's name."""
    if not isinstance(spec, Mapping) or "family" in spec:
        return False
    return any(str(k) in ids or _is_prior(v) for k, v in spec.items())


def _priors(spec: Any, ids: tuple[str, ...], stages: int) -> tuple[tuple[Prior, ...], ...]:
    if _per_carrier_priors(spec, ids):
        per = _per_carrier(spec, ids, "prior")
        rows = []
        for c in ids:
            item = per[c]
            if isinstance(item, Sequence) and not isinstance(item, str | bytes | Mapping):
                seq = _list(item, f"prior.{c}", stages)
                rows.append(tuple(prior_from_spec(s, f"prior.{c}[{j}]") for j, s in enumerate(seq)))
            else:
                rows.append((prior_from_spec(item, f"prior.{c}"),) * stages)
        return tuple(rows)
    prior = prior_from_spec(spec, "prior")
    return tuple((prior,) * stages for _ in ids)


def scenario_from_dict(data: Any, source: str = "scenario") -> Scenario:
    """Validate a scenario mapping (as parsed from YAML/JSON) and build the Scenario."""
    if not isinstance(data, Mapping):
        raise PlanningError(
            f"{source}: must be a mapping of scenario fields, got {type(data).__name__}"
        ) from None
    for key in data:
        if key not in FIELDS:
            raise PlanningError(f"{key}: unknown scenario field (fields: {', '.join(FIELDS)})") from None
    for key in ("carriers", "passengers", "stages", "prior"):
        if key not in data:
            raise PlanningError(f"{key}: missing") from None
    name = data.get("name")
    if name is not None and not isinstance(name, str):
        raise PlanningError(f"name: must be a string, got {brief(name)}") from None

    carriers = data["carriers"]
    if isinstance(carriers, str | bytes | Mapping) or not isinstance(carriers, Sequence) or not carriers:
        raise PlanningError(
            f"carriers: must be a non-empty list of carrier ids, got {brief(carriers)}"
        ) from None
    for i, c in enumerate(carriers):
        if isinstance(c, bool) or not isinstance(c, str | int) or str(c) == "":
            raise PlanningError(f"carriers[{i}]: must be a non-empty string id, got {brief(c)}") from None
    ids = tuple(str(c) for c in carriers)
    if len(set(ids)) != len(ids):
        dup = next(c for c in ids if ids.count(c) > 1)
        raise PlanningError(f"carriers: duplicate carrier id {brief(dup)}") from None
    n_c = len(ids)
    stages = _int(data["stages"], "stages", 1)
    check_points(n_c, stages)
    passengers = _passengers(data["passengers"], ids)
    priors = _priors(data["prior"], ids, stages)

    # Validity schedule: explicit `valid`, and/or the nulls of the observations.
    valid: np.ndarray | None = None
    if data.get("valid") is not None:
        per = _per_carrier(data["valid"], ids, "valid")
        valid = np.ones((n_c, stages), dtype=bool)
        for c, cid in enumerate(ids):
            for j, v in enumerate(_list(per[cid], f"valid.{cid}", stages)):
                if not isinstance(v, bool):
                    raise PlanningError(f"valid.{cid}[{j}]: must be true or false, got {brief(v)}") from None
                valid[c, j] = v

    trials: list[np.ndarray] | None = None
    obs = data.get("observations")
    if obs is not None:
        items = [obs] if isinstance(obs, Mapping) else obs
        if isinstance(items, str | bytes) or not isinstance(items, Sequence) or not items:
            raise PlanningError(
                "observations: must be a mapping carrier -> values or a non-empty list of them"
            ) from None
        trials = []
        for t, item in enumerate(items):
            prefix = "observations" if isinstance(obs, Mapping) else f"observations[{t}]"
            per = _per_carrier(item, ids, prefix)
            arr = np.stack([_observation_row(per[cid], f"{prefix}.{cid}", stages) for cid in ids])
            schedule = ~np.isnan(arr)
            if valid is None:
                valid = schedule
                first = prefix
            elif not np.array_equal(schedule, valid):
                c, j = (int(v[0]) for v in np.nonzero(schedule != valid))
                what = "null" if not schedule[c, j] else "a value"
                ref = "valid" if data.get("valid") is not None else first
                raise PlanningError(
                    f"{prefix}.{ids[c]}[{j}]: {what} here disagrees with {ref} (the validity schedule "
                    "must be the same in every trial)"
                ) from None
            trials.append(arr)

    positions: np.ndarray | None = None
    if data.get("positions") is not None:
        per = _per_carrier(data["positions"], ids, "positions")
        positions = np.full((n_c, stages, 3), np.nan)
        for c, cid in enumerate(ids):
            for j, pt in enumerate(_list(per[cid], f"positions.{cid}", stages)):
                if pt is None:
                    continue
                where = f"positions.{cid}[{j}]"
                if (
                    isinstance(pt, str | bytes | Mapping)
                    or not isinstance(pt, Sequence)
                    or len(pt) not in (2, 3)
                ):
                    raise PlanningError(
                        f"{where}: must be [x, y, z] (or [x, y]) or null, got {brief(pt)}"
                    ) from None
                xyz = [check_coordinate(v, f"{where}[{k}]") for k, v in enumerate(pt)]
                positions[c, j, : len(pt)] = xyz
                if len(pt) == 2:
                    positions[c, j, 2] = 0.0

    radius = data.get("conflict_radius")
    if radius is not None and data.get("overlaps") is not None:
        raise PlanningError("conflict_radius: give either overlaps or conflict_radius, not both") from None
    if radius is not None:
        radius = check_radius(radius)
        if positions is None:
            raise PlanningError("conflict_radius: needs positions (carrier -> [[x, y, z], ...])") from None
        conflicts = Conflicts.from_positions(positions, radius, valid)
    elif data.get("overlaps") is not None:
        conflicts = Conflicts.from_overlaps(data["overlaps"], ids, stages, ids_only=True)
    else:
        conflicts = Conflicts.none(n_c, stages)

    horizons = horizons_from_spec(data.get("hazard"), ids)
    learning = check_learning(data.get("learning", "carrier"))
    problem = Problem(ids, passengers, stages, priors, conflicts, valid, horizons, learning)
    comms = None
    if data.get("comms") is not None:
        comms = comms_from_dict(data["comms"])
        comms.arrivals(ids, 1, 0)  # checks the carrier ids of its links
    return Scenario(problem, trials, positions, source, name, radius, comms)


def _number(x: float) -> int | float:
    return int(x) if float(x).is_integer() and abs(x) < 2**53 else float(x)


def scenario_to_dict(scenario: Scenario) -> dict:
    """The scenario as a plain mapping that scenario_from_dict turns back into an equal Scenario."""
    prob = scenario.problem
    ids = prob.carriers
    out: dict[str, Any] = {}
    if scenario.name is not None:
        out["name"] = scenario.name
    out["carriers"] = list(ids)
    pas = [int(v) for v in prob.passengers]
    out["passengers"] = pas[0] if len(set(pas)) == 1 else dict(zip(ids, pas, strict=True))
    out["stages"] = prob.stages
    if prob.is_stationary:
        out["prior"] = prob.priors[0][0].to_spec()
    else:
        prior: dict[str, Any] = {}
        for c, cid in enumerate(ids):
            row = prob.priors[c]
            same = all(p is row[0] for p in row)
            prior[cid] = row[0].to_spec() if same else [p.to_spec() for p in row]
        out["prior"] = prior
    if scenario.conflict_radius is not None:
        out["conflict_radius"] = scenario.conflict_radius
    elif prob.conflicts.overlaps:
        out["overlaps"] = [[[ids[c], j] for c, j in sorted(o)] for o in prob.conflicts.overlaps]
    if scenario.positions is not None:
        out["positions"] = {
            cid: [
                None if not np.all(np.isfinite(p)) else [_number(v) for v in p] for p in scenario.positions[c]
            ]
            for c, cid in enumerate(ids)
        }
    if scenario.trials:
        rows = [
            {cid: [None if np.isnan(v) else _number(v) for v in t[c]] for c, cid in enumerate(ids)}
            for t in scenario.trials
        ]
        out["observations"] = rows[0] if len(rows) == 1 else rows
    elif not prob.valid.all():
        out["valid"] = {cid: [bool(v) for v in prob.valid[c]] for c, cid in enumerate(ids)}
    if prob.has_hazard:
        specs = [h.to_spec() for h in prob.horizons]
        out["hazard"] = (
            specs[0]
            if all(h == prob.horizons[0] for h in prob.horizons)
            else dict(zip(ids, specs, strict=True))
        )
    if prob.learning != "carrier":
        out["learning"] = prob.learning
    if scenario.comms is not None:
        out["comms"] = comms_to_dict(scenario.comms)
    return out
