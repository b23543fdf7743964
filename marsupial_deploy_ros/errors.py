"""The user-facing error classes of every package, gathered for the CLI and the nodes.

Each package keeps its own error class (planning.errors.PlanningError, mission.errors.MissionError,
io.errors.RecordingError, subt.errors.SubtError, io.files.FileError); front ends catch USER_ERRORS
and print one line.
"""

from __future__ import annotations

import importlib

from marsupial_deploy_ros.planning.errors import PlanningError


def _collect() -> tuple[type[Exception], ...]:
    found: list[type[Exception]] = [PlanningError]
    for module, name in (
        ("marsupial_deploy_ros.mission.errors", "MissionError"),
        ("marsupial_deploy_ros.io.errors", "RecordingError"),
        ("marsupial_deploy_ros.subt.errors", "SubtError"),
        ("marsupial_deploy_ros.io.files", "FileError"),
    ):
        try:
            found.append(getattr(importlib.import_module(module), name))
        except (ImportError, AttributeError):
            pass
    return tuple(found)


USER_ERRORS: tuple[type[Exception], ...] = _collect()
