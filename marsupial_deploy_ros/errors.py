"""The user-facing error classes of every package, gathered for the CLI and the nodes.

Each package keeps its own error class (planning.errors.PlanningError, mission.errors.MissionError,
io.errors.RecordingError, subt.errors.SubtError, io.files.FileError); front ends catch USER_ERRORS
and print one line.
"""

from __future__ import annotations

from marsupial_deploy_ros.io.errors import RecordingError
from marsupial_deploy_ros.io.files import FileError
from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.subt.errors import SubtError

USER_ERRORS: tuple[type[Exception], ...] = (
    PlanningError,
    MissionError,
    RecordingError,
    SubtError,
    FileError,
)
