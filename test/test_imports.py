"""The import structure, read from the AST of every module: the core (``planning/``) imports numpy,
scipy and itself only (files and YAML reach it through ``io``); the lab (``experiments/``) may import
the core, the core never the lab; nothing in the core reads recordings or draws."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "marsupial_deploy_ros"
CORE = PACKAGE / "planning"
# Third-party modules the core may import, and where.
CORE_THIRD_PARTY = {"numpy": None, "scipy": None}
# Never in the core, whatever the route (these are also not stdlib-allowed in the core).
CORE_FORBIDDEN = ("argparse", "tqdm", "matplotlib", "rclpy", "rosbags", "mcap", "dask")
# Stdlib modules of file and text-format input, which belong to the input layer (io/), not the core.
CORE_FILE_MODULES = ("json", "csv", "pathlib", "tomllib", "io")


def imports(path: Path) -> list[tuple[str, int]]:
    """(absolute module name, line) of every import in ``path``, relative imports resolved."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = ".".join(path.relative_to(PACKAGE.parent).with_suffix("").parts[:-1])
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(alias.name, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join([*base, *([node.module] if node.module else [])])
            else:
                module = node.module or ""
            out.append((module, node.lineno))
            out += [(f"{module}.{alias.name}", node.lineno) for alias in node.names]
    return out


def modules(root: Path) -> list[Path]:
    return sorted(root.rglob("*.py"))


def test_the_walk_sees_the_core():
    names = {p.relative_to(CORE).as_posix() for p in modules(CORE)}
    assert {"stage_view.py", "problem.py", "planners/mcts.py", "planners/exact.py"} <= names


@pytest.mark.parametrize("path", modules(CORE), ids=lambda p: p.relative_to(PACKAGE).as_posix())
def test_core_imports_numpy_scipy_and_itself_only(path):
    bad = []
    for module, line in imports(path):
        top = module.split(".")[0]
        if top == "marsupial_deploy_ros":
            if module.startswith("marsupial_deploy_ros.planning") or module == "marsupial_deploy_ros":
                continue
            bad.append((line, module))
        elif top in CORE_FORBIDDEN or top.endswith("_msgs"):
            bad.append((line, module))
        elif top in CORE_THIRD_PARTY:
            where = CORE_THIRD_PARTY[top]
            if where is not None and path.name not in where:
                bad.append((line, module))
        elif top not in sys.stdlib_module_names and top != "__future__":
            bad.append((line, module))
        elif top in CORE_FILE_MODULES:
            bad.append((line, module))
    assert not bad, f"{path.relative_to(PACKAGE)} imports outside the core: {bad}"


@pytest.mark.parametrize(
    "path", modules(PACKAGE / "experiments"), ids=lambda p: p.relative_to(PACKAGE).as_posix()
)
def test_lab_imports_the_core_not_ros(path):
    for module, line in imports(path):
        assert not module.startswith(("rclpy", "marsupial_deploy_ros.nodes")), (path.name, line, module)


def test_nothing_below_the_lab_imports_it():
    lab = "marsupial_deploy_ros.experiments"
    users = [
        (p.relative_to(PACKAGE).as_posix(), line)
        for root in (CORE, PACKAGE / "mission", PACKAGE / "io")
        for p in modules(root)
        for module, line in imports(p)
        if module.startswith(lab)
    ]
    assert not users, users


def test_the_bounded_reader_imports_no_package_module_but_the_errors():
    # io.files is the bottom of the input layer: every other reader (io.specs, io.values) builds on it.
    for module, line in imports(PACKAGE / "io" / "files.py"):
        if module.split(".")[0] == "marsupial_deploy_ros":
            assert module.startswith("marsupial_deploy_ros.planning.errors"), (line, module)
