"""Planner protocols and the planner registry (``make_planner``).

Modules register their factories with ``@register_planner("name")``; a factory is called as
``factory(seed=..., iterations=..., time_budget=..., **options)`` and returns a planner. The planner
modules of ``planning.planners`` are imported on first use by ``make_planner`` / ``planner_names``
(they import this module to register themselves).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np

from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.problem import Problem, StageState

# Modules that register planners when imported, in registry order.
PLANNER_MODULES = (
    "marsupial_deploy_ros.planning.planners.baselines",
    "marsupial_deploy_ros.planning.planners.mcts",
    "marsupial_deploy_ros.planning.planners.exact",
    "marsupial_deploy_ros.planning.planners.rollout",
)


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


Factory = Callable[..., "Planner | HindsightPlanner"]
PLANNERS: dict[str, Factory] = {}
_loaded = False


def register_planner(name: str) -> Callable[[Factory], Factory]:
    """Decorator: register ``factory(seed, iterations, time_budget, **options)`` under ``name``."""

    def deco(factory: Factory) -> Factory:
        PLANNERS[name] = factory
        return factory

    return deco


def load_planners() -> dict[str, Factory]:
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
        raise PlanningError(f"algorithm: unknown planner {name!r} (known: {known})") from None
    if iterations is not None and (isinstance(iterations, bool) or int(iterations) < 1):
        raise PlanningError(f"iterations: must be >= 1, got {iterations!r}") from None
    if time_budget is not None and not float(time_budget) > 0:
        raise PlanningError(f"time_budget: must be > 0 seconds, got {time_budget!r}") from None
    return registry[name](seed=seed, iterations=iterations, time_budget=time_budget, **options)
