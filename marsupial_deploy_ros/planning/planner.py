"""Planner protocols and the planner registry (``make_planner``).

A planner is a small dataclass; its init fields are its options. A planner module registers each
name once with ``register_planner(name, cls, ...)``, saying which field the common ``iterations``
budget sets and which fields the name fixes (e.g. ``mcts_random`` = MCTSPlanner with a random
rollout policy). ``make_planner`` checks the options against the fields, converts each value to its
field's type (a string names an Enum member), and builds the dataclass, whose ``__post_init__``
checks ranges; every refusal is one PlanningError naming the option. The modules of
``planning.planners`` are imported on first use (they import this module to register themselves).
"""

from __future__ import annotations

import dataclasses
import enum
import importlib
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from marsupial_deploy_ros.planning.errors import PlanningError, at_least, brief, positive
from marsupial_deploy_ros.planning.problem import Problem, StageState

# Modules that register planners when imported, in registry order.
PLANNER_MODULES = (
    "marsupial_deploy_ros.planning.planners.baselines",
    "marsupial_deploy_ros.planning.planners.mcts",
    "marsupial_deploy_ros.planning.planners.exact",
    "marsupial_deploy_ros.planning.planners.binned",
    "marsupial_deploy_ros.planning.planners.rollout",
    "marsupial_deploy_ros.planning.planners.decentralized",
    "marsupial_deploy_ros.planning.planners.nested",
)
# The per-decision budgets' upper limits, checked by make_planner (and by every command and the planner
# node's parameters, before any work). Generous: a decision is taken while the carrier waits at its
# point, so an hour of planning or 1,000 times the default 10,000 MCTS iterations (sampled futures:
# 40,000 times rollout's 256) is never a plan, only a typo that would keep a run going for ever.
MAX_ITERATIONS = 10_000_000
MAX_TIME_BUDGET = 3600.0  # seconds
# Options that count sampled futures or rollouts per decision besides the iteration budget: they have
# its upper limit (their lower limits are their planners' own checks).
_SAMPLE_OPTIONS = frozenset({"samples", "inner", "prune_samples", "min_samples", "rollouts_per_leaf"})

# Init fields that are never options.
_NOT_OPTIONS = frozenset({"name", "seed", "time_budget", "last_info"})


@runtime_checkable
class Planner(Protocol):
    """Online planner: decides stage j from the StageState only (no look-ahead)."""

    name: str

    def decide(self, problem: Problem, state: StageState) -> np.ndarray: ...


@runtime_checkable
class HindsightPlanner(Protocol):
    """Offline baseline that sees the whole trial (oracle, partition_oracle)."""

    name: str

    def solve(self, problem: Problem, observations: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class PlannerEntry:
    """How the registry builds one planner name.

    ``iterations``: the field the common iteration budget sets (None: the planner has no such budget
    and ignores it); ``fixed``: field values the name fixes; ``aliases``: option name -> field name.
    ``seed`` and ``time_budget`` go to the fields of that name when the class has them.
    """

    name: str
    cls: type
    iterations: str | None = None
    fixed: Mapping[str, Any] = field(default_factory=dict)
    aliases: Mapping[str, str] = field(default_factory=dict)

    @property
    def options(self) -> dict[str, dataclasses.Field]:
        """Option name -> field, for the fields a user may set."""
        skip = _NOT_OPTIONS | set(self.fixed) | {self.iterations}
        return {f.name: f for f in dataclasses.fields(self.cls) if f.init and f.name not in skip}

    def build(self, seed: int, iterations: int | None, time_budget: float | None, options: dict) -> Any:
        known = self.options
        hints = typing.get_type_hints(self.cls)
        kwargs: dict[str, Any] = dict(self.fixed)
        for key, value in options.items():
            name = self.aliases.get(key, key)
            if name not in known:
                listed = ", ".join(sorted([*known, *self.aliases])) or "none"
                raise PlanningError(f"{key}: unknown option for {self.name} (known: {listed})") from None
            kwargs[name] = _convert(key, value, hints[name])
            if name in _SAMPLE_OPTIONS and kwargs[name] is not None:
                _within_budget(kwargs[name], key)
        fields = {f.name for f in dataclasses.fields(self.cls) if f.init}
        if "name" in fields:
            kwargs["name"] = self.name
        if "seed" in fields:
            kwargs["seed"] = seed
        if "time_budget" in fields and time_budget is not None:
            kwargs["time_budget"] = float(time_budget)
        if self.iterations is not None and iterations is not None:
            kwargs[self.iterations] = int(iterations)
        return self.cls(**kwargs)


PLANNERS: dict[str, PlannerEntry] = {}
_loaded = False


def register_planner(
    name: str,
    cls: type,
    *,
    iterations: str | None = None,
    fixed: Mapping[str, Any] | None = None,
    aliases: Mapping[str, str] | None = None,
) -> None:
    """Register the dataclass ``cls`` under ``name`` (see PlannerEntry)."""
    PLANNERS[name] = PlannerEntry(name, cls, iterations, dict(fixed or {}), dict(aliases or {}))


def load_planners() -> dict[str, PlannerEntry]:
    """Import every planner module (once) and return the registry."""
    global _loaded
    if not _loaded:
        for module in PLANNER_MODULES:
            importlib.import_module(module)
        _loaded = True
    return PLANNERS


def planner_names() -> list[str]:
    """Registered planner names, sorted."""
    return sorted(load_planners())


def is_hindsight(planner: Any) -> bool:
    """True for offline planners that implement ``solve`` instead of ``decide``."""
    return hasattr(planner, "solve") and not hasattr(planner, "decide")


def make_planner(
    name: str,
    *,
    seed: int = 0,
    iterations: int | None = None,
    time_budget: float | None = None,
    **options: Any,
) -> Planner | HindsightPlanner:
    """A fresh planner instance by registry name; unknown names raise PlanningError listing the known ones."""
    registry = load_planners()
    if name not in registry:
        known = ", ".join(sorted(registry)) or "(none registered)"
        raise PlanningError(f"algorithm: unknown planner {brief(name)} (known: {known})") from None
    if iterations is not None:
        check_iterations(iterations)
    if time_budget is not None:
        check_time_budget(time_budget)
    return registry[name].build(seed, iterations, time_budget, options)


def check_iterations(value: object, field: str = "iterations") -> None:
    """An iteration budget (MCTS iterations or sampled futures per decision): a number in
    1..MAX_ITERATIONS; else PlanningError naming `field`."""
    at_least(field, value, 1)
    _within_budget(value, field)


def _within_budget(value: Any, field: str) -> None:
    """Refuse iterations or samples per decision above MAX_ITERATIONS (one line naming `field`)."""
    if value > MAX_ITERATIONS:
        raise PlanningError(f"{field}: must be <= {MAX_ITERATIONS}, got {brief(value)}") from None


def check_time_budget(value: object, field: str = "time_budget") -> None:
    """A time budget per decision: seconds in (0, MAX_TIME_BUDGET]; else PlanningError naming `field`."""
    positive(field, value, "seconds", at_most=MAX_TIME_BUDGET)


def _convert(key: str, value: Any, hint: Any) -> Any:
    """``value`` as the field type ``hint`` (int, float, an Enum, or Optional of one); one-line errors."""
    kinds = [t for t in typing.get_args(hint) if t is not type(None)] if typing.get_args(hint) else [hint]
    if value is None and type(None) in typing.get_args(hint):
        return None
    kind = kinds[0]
    if isinstance(kind, type) and issubclass(kind, enum.Enum):
        if isinstance(value, kind):
            return value
        try:
            return kind(value)
        except ValueError:
            allowed = ", ".join(str(m.value) for m in kind)
            raise PlanningError(f"{key}: must be one of {allowed}, got {brief(value)}") from None
    if kind is bool:
        if not isinstance(value, bool | np.bool_):
            raise PlanningError(f"{key}: must be true or false, got {brief(value)}") from None
        return bool(value)
    if isinstance(value, str) and kind in (int, float):
        try:
            value = kind(value.strip())
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise PlanningError(f"{key}: must be {what}, got {brief(value)}") from None
    if kind is int:
        if isinstance(value, bool) or not (
            isinstance(value, int | np.integer) or (isinstance(value, float) and value.is_integer())
        ):
            raise PlanningError(f"{key}: must be an integer, got {brief(value)}") from None
        return int(value)
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
            raise PlanningError(f"{key}: must be a number, got {brief(value)}") from None
        return float(value)
    return value
