"""The package's installed resources (recordings, scenarios, parameter and launch files) by relative name.

A name that is not a file as given (absolute, or relative to the working directory) is looked up
in the package's share directory, ``share/marsupial_deploy_ros/<kind>/``, found through the
ament index: with ``ament_index_python`` when it is importable, else by reading the
``AMENT_PREFIX_PATH`` resource index the same way (the first prefix holding
``share/ament_index/resource_index/packages/marsupial_deploy_ros``). The source tree of an
editable install comes last, so ``make`` set-ups and ``colcon build --symlink-install`` alike
find ``demo_synthetic.mcap``. A name may leave out its suffix (``subt_alpha_team``).
"""

from __future__ import annotations

import os
from enum import Enum
from pathlib import Path

__all__ = ["PACKAGE", "Resource", "find", "resolve", "share_directory"]

PACKAGE = "marsupial_deploy_ros"
_PACKAGE_DIR = Path(__file__).resolve().parents[1]
_SOURCE_ROOT = _PACKAGE_DIR.parent


class Resource(Enum):
    """Kinds of installed resource: the value is the directory below share/marsupial_deploy_ros."""

    RECORDING = "data"
    SCENARIO = "config/scenarios"
    CONFIG = "config"
    LAUNCH = "launch"

    @property
    def suffixes(self) -> tuple[str, ...]:
        """Suffixes tried after the name as given."""
        return {
            Resource.RECORDING: (".mcap", ".db3"),
            Resource.SCENARIO: (".yaml", ".yml", ".json"),
            Resource.CONFIG: (".yaml",),
            Resource.LAUNCH: (".launch.py",),
        }[self]

    def source_directory(self) -> Path:
        """Where the kind lives in the source tree (recordings are package data of the module)."""
        if self is Resource.RECORDING:
            return _PACKAGE_DIR / "data"
        return _SOURCE_ROOT / self.value


def share_directory() -> Path | None:
    """share/marsupial_deploy_ros of the installed package, or None when it is not installed."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:
        return _share_from_prefix_path()
    try:
        return Path(get_package_share_directory(PACKAGE))
    except (PackageNotFoundError, LookupError, OSError, ValueError):
        return None


def _share_from_prefix_path() -> Path | None:
    """ament_index's lookup without ament_index_python: the first AMENT_PREFIX_PATH prefix with the marker."""
    for prefix in filter(None, os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)):
        marker = Path(prefix) / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE
        if marker.is_file():
            return Path(prefix) / "share" / PACKAGE
    return None


def _candidates(directory: Path, name: str, kind: Resource) -> list[Path]:
    return [directory / name] + [directory / (name + suffix) for suffix in kind.suffixes]


def find(name: str | os.PathLike[str], kind: Resource) -> Path:
    """The file `name` refers to: itself if it exists, else the installed (or source-tree) resource.

    Raises FileNotFoundError with one line naming the places searched.
    """
    if not os.fspath(name):
        raise FileNotFoundError(f"empty {kind.name.lower()} name")
    given = Path(name)
    if given.exists():
        return given
    searched: list[Path] = []
    if not given.is_absolute():
        share = share_directory()
        roots = ([share / kind.value] if share else []) + [kind.source_directory()]
        for root in roots:
            searched.append(root)
            for candidate in _candidates(root, str(name), kind):
                if candidate.is_file():
                    return candidate
    where = f" nor in {', '.join(str(s) for s in searched)}" if searched else ""
    raise FileNotFoundError(f"{name}: no such file here{where}")


def resolve(name: str, kind: Resource) -> str:
    """`find` for parameter values: the file found, or `name` unchanged when there is none (so the
    caller's own check reports the missing file in its words). An empty name stays empty."""
    if not name:
        return name
    try:
        return str(find(name, kind))
    except FileNotFoundError:
        return name
