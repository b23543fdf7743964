"""launch/marsupial_deploy.launch.py, checked without the launch runtime (not installable here): every
executable it starts is a console script of setup.py, every argument it reads is declared (with
the ones the package promises), every file it names is installed by setup.py, and each node's name
is the section its default parameter file configures."""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import pytest
import yaml
from packaging_helpers import PACKAGE, ROOT, console_scripts, installed_data_files

LAUNCH = ROOT / "launch" / "marsupial_deploy.launch.py"
PROMISED = {"namespace", "use_sim_time", "params_file", "bag"}


def calls(tree: ast.AST, name: str) -> list[ast.Call]:
    return [
        n
        for n in ast.walk(tree)
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == name
    ]


def keyword(call: ast.Call, name: str) -> ast.expr | None:
    return next((k.value for k in call.keywords if k.arg == name), None)


def _constants() -> dict[str, object]:
    """The launch file's module-level NAME = literal assignments."""
    out = {}
    for node in ast.parse(LAUNCH.read_text()).body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name):
            try:
                out[node.targets[0].id] = ast.literal_eval(node.value)
            except ValueError:
                pass
    return out


def literal(node: ast.expr | None) -> object:
    """A literal, or a module-level constant's value (None for no node)."""
    if node is None:
        return None
    if isinstance(node, ast.Name):
        return _constants()[node.id]
    return ast.literal_eval(node)


@pytest.fixture(scope="module")
def tree() -> ast.Module:
    return ast.parse(LAUNCH.read_text(), filename=str(LAUNCH))


@pytest.fixture(scope="module")
def declared(tree) -> dict[str, ast.Call]:
    out = {}
    for call in calls(tree, "DeclareLaunchArgument"):
        name = literal(call.args[0])
        assert name not in out, f"argument {name} declared twice"
        out[name] = call
    return out


def share_path(node: ast.expr) -> str | None:
    """'share/marsupial_deploy_ros/a/b' for PathJoinSubstitution([share, 'a', 'b']), else None."""
    if not (isinstance(node, ast.Call) and getattr(node.func, "id", "") == "PathJoinSubstitution"):
        return None
    parts = node.args[0]
    assert isinstance(parts, ast.List) and isinstance(parts.elts[0], ast.Name) and parts.elts[0].id == "share"
    return "/".join(["share", PACKAGE, *(literal(p) for p in parts.elts[1:])])


def test_launch_file_defines_the_entry_point(tree):
    names = [n.name for n in tree.body if isinstance(n, ast.FunctionDef)]
    assert "generate_launch_description" in names
    (share,) = calls(tree, "FindPackageShare")
    assert literal(share.args[0]) == PACKAGE


def test_promised_arguments_are_declared_and_every_used_one_too(tree, declared):
    assert set(declared) >= PROMISED
    used = {literal(c.args[0]) for c in calls(tree, "LaunchConfiguration")}
    used |= {literal(c.args[0]) for c in calls(tree, "LaunchConfigurationEquals")}
    assert used <= set(declared), f"read but not declared: {sorted(used - set(declared))}"
    assert set(declared) <= used, f"declared but never read: {sorted(set(declared) - used)}"
    for name, call in declared.items():
        assert literal(keyword(call, "description")), f"argument {name} has no description"
        choices = literal(keyword(call, "choices"))
        default = keyword(call, "default_value")
        if choices is not None:
            assert literal(default) in choices, name
    for condition in calls(tree, "LaunchConfigurationEquals"):
        choices = literal(keyword(declared[literal(condition.args[0])], "choices"))
        assert literal(condition.args[1]) in choices


def test_every_executable_is_a_console_script(tree):
    scripts = console_scripts()
    nodes = calls(tree, "Node")
    assert {literal(keyword(n, "executable")) for n in nodes} == {
        "deploy_planner",
        "decision_point_replay",
        "carrier_simulator",
    }
    for node in nodes:
        assert literal(keyword(node, "package")) == PACKAGE
        target = scripts[literal(keyword(node, "executable"))]
        module, function = target.split(":")
        spec = importlib.util.find_spec(module)
        assert spec and spec.origin, f"{target}: no module {module}"
        source = ast.parse(Path(spec.origin).read_text())
        assert function in {n.name for n in source.body if isinstance(n, ast.FunctionDef)}, target
        assert keyword(node, "namespace") is not None  # every node follows the namespace argument


def test_the_console_module_knows_every_node_script_by_name():
    """nodes.console installs its Ctrl-C handler at import when argv[0] names one of its SCRIPTS:
    exactly the console scripts that run through it, each calling its function of that name."""
    from marsupial_deploy_ros.nodes import console

    prefix = console.__name__ + ":"
    through_console = {n: target for n, target in console_scripts().items() if target.startswith(prefix)}
    assert set(console.SCRIPTS) == set(through_console)
    assert all(target.endswith(f":{name}") for name, target in through_console.items())


def test_every_named_file_is_installed(tree, declared):
    installed = installed_data_files()
    assert f"share/{PACKAGE}/launch/{LAUNCH.name}" in installed
    named = [share_path(n) for n in ast.walk(tree) if isinstance(n, ast.Call)]
    named = [n for n in named if n]
    assert len(named) == 3
    for path in named:
        assert path in installed and installed[path].is_file(), path
    bag = literal(keyword(declared["bag"], "default_value"))
    assert f"share/{PACKAGE}/data/{bag}" in installed


def test_node_names_match_their_parameter_files(tree, declared):
    """Each node's default parameter file has a `/**/<name>` section, so the parameters apply in the
    launch file's namespace (rcl reads a bare `<name>:` as `/<name>`, the root namespace only)."""
    installed = installed_data_files()
    files = {
        "deploy_planner": "params_file",
        "decision_point_replay": "replay_params_file",
        "carrier_simulator": "simulator_params_file",
    }
    for node in calls(tree, "Node"):
        name = literal(keyword(node, "name"))
        assert name == literal(keyword(node, "executable"))
        source = installed[share_path(keyword(declared[files[name]], "default_value"))]
        sections = yaml.safe_load(source.read_text())
        own = sections[f"/**/{name}"]
        assert "ros__parameters" in own
        overrides = [e for e in keyword(node, "parameters").elts if isinstance(e, ast.Dict)]
        for override in overrides:
            for key in override.keys:
                # an override names a parameter the node's file documents (or ROS's use_sim_time)
                assert literal(key) == "use_sim_time" or literal(key) in own["ros__parameters"]


def test_replay_parameter_file_names_an_installed_recording_not_a_source_path():
    params = yaml.safe_load((ROOT / "config" / "replay.yaml").read_text())
    bag = params["/**/decision_point_replay"]["ros__parameters"]["bag"]
    assert "/" not in bag, "config/replay.yaml names its recording by a source-tree path"
    assert f"share/{PACKAGE}/data/{bag}" in installed_data_files()
