"""What the packaging tests share: the repository root, setup.py's arguments (read without running
setuptools), and package.xml's dependencies."""

from __future__ import annotations

import runpy
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any
from unittest import mock

ROOT = Path(__file__).resolve().parents[2]
PACKAGE = "marsupial_deploy_ros"


def setup_arguments() -> dict[str, Any]:
    """The keyword arguments setup.py passes to setuptools.setup (run from the repository root)."""
    import os

    captured: dict[str, Any] = {}
    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        with mock.patch("setuptools.setup", side_effect=lambda **kw: captured.update(kw)):
            runpy.run_path(str(ROOT / "setup.py"), run_name="__main__")
    finally:
        os.chdir(cwd)
    return captured


def installed_data_files() -> dict[str, Path]:
    """Install-relative path (e.g. share/marsupial_deploy_ros/config/planner.yaml) -> source file."""
    out: dict[str, Path] = {}
    for destination, files in setup_arguments()["data_files"]:
        for name in files:
            out[f"{destination}/{Path(name).name}"] = ROOT / name
    return out


def console_scripts() -> dict[str, str]:
    """Entry-point name -> 'module:function'."""
    scripts = setup_arguments()["entry_points"]["console_scripts"]
    return dict((part.strip() for part in line.split("=", 1)) for line in scripts)


def package_dependencies(path: Path = ROOT / "package.xml") -> dict[str, set[str]]:
    """package.xml dependency tag -> keys (depend counts as build, exec and test)."""
    tree = ET.parse(path).getroot()
    found: dict[str, set[str]] = {}
    for tag in ("depend", "exec_depend", "build_depend", "test_depend", "buildtool_depend"):
        found[tag] = {(e.text or "").strip() for e in tree.findall(tag)}
    return found
