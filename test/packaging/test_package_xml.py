"""package.xml names a rosdep key for every third-party module the package imports (walked with ast,
lazy imports inside functions included; the standard library excluded), for the tests' modules
too, and names no key nothing uses. Keys rosdistro lacks are defined in rosdep/marsupial_deploy.yaml."""

from __future__ import annotations

import ast
import os
import sys
from pathlib import Path

import yaml
from packaging_helpers import PACKAGE, ROOT, package_dependencies

# Python modules -> rosdep keys, as named in rosdistro's rosdep/python.yaml (python3-*) or, for the
# two rosdistro has no key for, in rosdep/marsupial_deploy.yaml (python3-*-pip).
PYTHON_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "tqdm": "python3-tqdm",
    "rosbags": "python3-rosbags-pip",
    "mcap": "python3-mcap-pip",
    "pytest": "python3-pytest",
    "hypothesis": "python3-hypothesis",
    "catkin_pkg": "python3-catkin-pkg-modules",
    "dask": "python3-dask-distributed",
}
# The keys above that rosdistro's rosdep/python.yaml defines (looked up there); the others are
# defined in rosdep/marsupial_deploy.yaml.
ROSDISTRO_KEYS = {
    "python3-numpy",
    "python3-scipy",
    "python3-yaml",
    "python3-matplotlib",
    "python3-tqdm",
    "python3-pytest",
    "python3-pytest-timeout",
    "python3-hypothesis",
    "python3-catkin-pkg-modules",
}
# ROS packages the launch file imports; not installable from the wheels, so not in the ament index here.
ROS_PACKAGES_NOT_HERE = {"launch", "launch_ros"}
# Keys no module imports by name, and why they are dependencies all the same.
NOT_IMPORTED = {
    "lifecycle_msgs": "the planner's lifecycle services (rclpy.lifecycle) speak lifecycle_msgs",
    "std_msgs": "the header field of DecisionPoint / DeployCommand",
    "geometry_msgs": "the position field of DecisionPoint",
    "sensor_msgs": "the SubT pipeline's raw LiDAR bags hold sensor_msgs/PointCloud2",
    "nav_msgs": "the SubT pipeline's raw LiDAR bags hold nav_msgs/Odometry",
    "python3-pytest-timeout": "pytest plugin (timeout in pyproject.toml)",
}


def imported_modules(paths: list[Path]) -> dict[str, set[str]]:
    """Top-level module -> files importing it, for absolute imports outside the standard library."""
    found: dict[str, set[str]] = {}
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [node.module]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                if top not in sys.stdlib_module_names and top != "__future__":
                    found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return found


def package_sources() -> list[Path]:
    return sorted((ROOT / PACKAGE).rglob("*.py")) + sorted((ROOT / "launch").glob("*.py"))


def suite_sources() -> list[Path]:
    return sorted((ROOT / "test").rglob("*.py")) + sorted((ROOT / "bench").rglob("*.py"))


def local_modules() -> set[str]:
    """Modules of this repository: the package, and the tests' helper modules."""
    return {PACKAGE} | {p.stem for p in suite_sources()}


def is_ros_package(module: str) -> bool:
    """A ROS package is registered in the ament index of some AMENT_PREFIX_PATH prefix (or sys.prefix)."""
    prefixes = [*os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep), sys.prefix]
    return any(
        (Path(p) / "share" / "ament_index" / "resource_index" / "packages" / module).is_file()
        for p in filter(None, prefixes)
    )


def key_of(module: str) -> str | None:
    if module in PYTHON_KEYS:
        return PYTHON_KEYS[module]
    if module in ROS_PACKAGES_NOT_HERE or is_ros_package(module):
        return module
    return None


def check_keys(modules: dict[str, set[str]], keys: set[str]) -> list[str]:
    problems = []
    for module, files in sorted(modules.items()):
        key = key_of(module)
        if key is None:
            problems.append(f"{module} (imported in {sorted(files)[0]}): no rosdep key known (PYTHON_KEYS)")
        elif key not in keys:
            problems.append(f"{module} (imported in {sorted(files)[0]}): package.xml lacks {key}")
    return problems


def test_every_imported_module_has_a_run_dependency():
    deps = package_dependencies()
    run = deps["depend"] | deps["exec_depend"]
    modules = imported_modules(package_sources())
    for local in local_modules():
        modules.pop(local, None)
    assert not check_keys(modules, run)
    assert {"numpy", "scipy", "yaml", "rosbags", "mcap", "rclpy"} <= set(modules)  # the walk sees them


def test_every_test_module_has_a_dependency():
    deps = package_dependencies()
    every = set().union(*deps.values())
    modules = imported_modules(suite_sources())
    for local in local_modules():
        modules.pop(local, None)
    assert not check_keys(modules, every)


def test_no_key_is_unused():
    deps = package_dependencies()
    listed = set().union(*deps.values())
    used = {key_of(m) for m in imported_modules(package_sources() + suite_sources())}
    unused = listed - used - set(NOT_IMPORTED)
    assert not unused, f"package.xml keys nothing imports: {sorted(unused)} (or say why in NOT_IMPORTED)"


def test_keys_rosdistro_lacks_are_defined_in_the_package_rosdep_file():
    defined = yaml.safe_load((ROOT / "rosdep" / "marsupial_deploy.yaml").read_text())
    listed = set().union(*package_dependencies().values())
    ours = {k for k in listed if k.startswith("python3-")} - ROSDISTRO_KEYS
    assert ours == set(defined)
    for key, rules in defined.items():
        module = next(m for m, k in PYTHON_KEYS.items() if k == key)
        for distro in ("ubuntu", "debian"):
            rule = rules[distro]
            if key.endswith("-pip"):
                (package,) = rule["pip"]["packages"]
                assert package.replace("-", "_") == module  # the pip distribution providing the module
            else:
                assert f"python3-{module}" in rule  # the distribution's package of the module


def test_pip_keys_match_the_pinned_requirements():
    pins = {
        line.split("==")[0].strip().lower()
        for line in (ROOT / "requirements" / "pins.txt").read_text().splitlines()
        if "==" in line and not line.startswith("#")
    }
    defined = yaml.safe_load((ROOT / "rosdep" / "marsupial_deploy.yaml").read_text())
    for key, rules in defined.items():
        if key.endswith("-pip"):
            assert set(rules["ubuntu"]["pip"]["packages"]) <= pins
