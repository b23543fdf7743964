"""rosdep and colcon find both packages from the documented paths: the repository root (the
ament_python package marsupial_deploy_ros) and msg_defs/ (the interface package
marsupial_deploy_msgs), checked with catkin_pkg's package discovery, which rosdep uses. Neither
tool looks for a package inside another one, so the documented commands name both paths; the
virtualenv and build output of a development tree are never picked up."""

from __future__ import annotations

import re

from catkin_pkg.packages import find_packages
from packaging_helpers import PACKAGE, ROOT, package_dependencies

DOC = ROOT / "docs" / "ros_interface.md"
# relative to the workspace's src/marsupial_deploy_ros, as the documented commands give them
DOCUMENTED = (".", "msg_defs")


def discovered() -> dict[str, str]:
    """Package name -> path, over the documented paths (as rosdep --from-paths does, path by path)."""
    found: dict[str, str] = {}
    for base in DOCUMENTED:
        for relative, package in find_packages(ROOT / base).items():
            assert package.name not in found, f"{package.name} found twice"
            found[package.name] = str((ROOT / base / relative).resolve().relative_to(ROOT))
    return found


def test_both_packages_are_found_with_their_names():
    assert discovered() == {PACKAGE: ".", "marsupial_deploy_msgs": "msg_defs"}


def test_the_repository_root_alone_finds_only_the_python_package():
    """Why the docs name msg_defs explicitly: discovery stops at the first package.xml."""
    assert [p.name for p in find_packages(ROOT).values()] == [PACKAGE]


def test_build_output_and_virtualenvs_are_not_picked_up(tmp_path):
    """Even where a crawl would descend (a workspace src/ holding the repository next to other
    repositories), the repository's .venv and build/ trees, full of installed package.xml files,
    stay out: the crawl stops at the repository's own package.xml."""
    src = tmp_path / "src"
    src.mkdir()
    (src / PACKAGE).symlink_to(ROOT, target_is_directory=True)
    names = sorted(p.name for p in find_packages(src).values())
    assert names == [PACKAGE]


def test_documented_commands_name_both_paths():
    text = DOC.read_text()
    rosdep = re.search(r"rosdep install --from-paths ([^\n]*)", text)
    colcon = re.search(r"colcon build[^\n]*--base-paths ([^\n]*)", text)
    assert rosdep and colcon
    for command in (rosdep.group(1), colcon.group(1)):
        assert f"src/{PACKAGE}/msg_defs" in command and f"src/{PACKAGE} " in command + " "


def test_the_python_package_depends_on_the_interfaces():
    deps = package_dependencies()
    assert "marsupial_deploy_msgs" in deps["exec_depend"] | deps["depend"]
