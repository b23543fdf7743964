"""The one per-carrier hazard spec every reader of ``hazard`` is tested with (scenario files,
``Problem.stationary``, the planner node's parameter): carriers r1, r2, r3, with r2 left out (it has the
known horizon), and a key naming no carrier (refused by name)."""

from __future__ import annotations

from marsupial_deploy_ros.planning.horizon import KNOWN, Horizon

CARRIERS = ("r1", "r2", "r3")
SPEC = {"r1": 0.05, "r3": [0.1, 0.2]}
HORIZONS = (Horizon((0.05,)), KNOWN, Horizon((0.1, 0.2)))
UNKNOWN = {"r1": 0.05, "r9": 0.1}
UNKNOWN_MESSAGE = r"hazard: unknown carrier 'r9' \(carriers: r1, r2, r3\)$"
