"""The package's params-file reader takes the sections rcl applies to a node, wildcards included:
``/**``, ``/**/name``, ``*`` (exactly one token of the fully qualified name) and ``**`` (any number
of tokens, none included) anywhere in the key, nested name levels, file order and the merge of
several files. rclpy itself is the reference: every case is also given to a real node through
``--ros-args --params-file`` and the two must agree."""

from __future__ import annotations

from pathlib import Path

import pytest

from marsupial_deploy_ros.nodes.common import (
    ConfigError,
    key_matches,
    own_unknown,
    params_sections,
    plain_overrides,
    unreached_section,
)
from marsupial_deploy_ros.nodes.deploy_planner import PARAMETERS

NODE = "deploy_planner"
KEYS = (
    "/**",
    "**",
    "/**/deploy_planner",
    "**/deploy_planner",
    "deploy_planner",
    "/deploy_planner",
    "/*",
    "*",
    "/*/deploy_planner",
    "*/deploy_planner",
    "/*/*",
    "/*/*/deploy_planner",
    "/**/*",
    "/*/**",
    "/**/**",
    "/fleet_a/*",
    "fleet_a/*",
    "/fleet_a/**",
    "/fleet_a/deploy_planner",
    "/fleet_a/*/deploy_planner",
    "/fleet_a/**/deploy_planner",
    "/**/fleet_a/*",
    "/**/team/deploy_planner",
    "/fleet_a/team/*",
    "/*/team/*",
    "/fleet_b/*",
    "/fleet_b/**",
    "/**/other_node",
    "/*/other_node",
    "/fleet_a/team/deploy_planner/*",
)
NAMESPACES = ("/", "/fleet_a", "/fleet_a/team", "/fleet_b/team")


def _applied_by_rclpy(context, files: list[Path], namespace: str) -> dict[str, object]:
    """The parameter overrides rclpy gives the node from `files` (``--ros-args --params-file``)."""
    from rclpy.node import Node

    args = ["--ros-args"]
    for path in files:
        args += ["--params-file", str(path)]
    node = Node(NODE, namespace=namespace, context=context, cli_args=args, allow_undeclared_parameters=True)
    try:
        return {name: p.value for name, p in node._parameter_overrides.items()}
    finally:
        node.destroy_node()


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.mark.parametrize("namespace", NAMESPACES)
def test_every_key_form_reaches_the_node_exactly_when_rcl_applies_it(
    ros_context, tmp_path, namespace
) -> None:
    for i, key in enumerate(KEYS):
        path = _write(tmp_path / f"k{i}.yaml", f"'{key}':\n  ros__parameters:\n    probe_value: 7\n")
        by_rcl = "probe_value" in _applied_by_rclpy(ros_context, [path], namespace)
        shared, own = params_sections(path, NODE, namespace, require=False)
        assert ("probe_value" in {**shared, **own}) == by_rcl, (key, namespace, by_rcl)
        assert key_matches(key, NODE, namespace) == by_rcl, (key, namespace)
        # a section is the node's own when its key names the node, shared when it ends in a wildcard
        if by_rcl:
            assert ("probe_value" in own) == (key.rsplit("/", 1)[-1] == NODE), key


@pytest.mark.parametrize(
    ("text", "namespace"),
    [
        ("fleet_a:\n  deploy_planner:\n    ros__parameters: {probe_value: 7}\n", "/fleet_a"),
        ("fleet_a:\n  deploy_planner:\n    ros__parameters: {probe_value: 7}\n", "/"),
        ("fleet_a:\n  team/deploy_planner:\n    ros__parameters: {probe_value: 7}\n", "/fleet_a/team"),
        ("/**:\n  deploy_planner:\n    ros__parameters: {probe_value: 7}\n", "/fleet_b/team"),
        ("'**':\n  '*':\n    ros__parameters: {probe_value: 7}\n", "/fleet_a"),
        (
            "fleet_a:\n  '**':\n    deploy_planner:\n      ros__parameters: {probe_value: 7}\n",
            "/fleet_a/team",
        ),
        ("fleet_a:\n  '*':\n    ros__parameters: {probe_value: 7}\n", "/fleet_a/team"),
    ],
)
def test_nested_name_levels_are_joined_as_rcl_joins_them(ros_context, tmp_path, text, namespace) -> None:
    path = _write(tmp_path / "nested.yaml", text)
    by_rcl = "probe_value" in _applied_by_rclpy(ros_context, [path], namespace)
    shared, own = params_sections(path, NODE, namespace, require=False)
    assert ("probe_value" in {**shared, **own}) == by_rcl


@pytest.mark.parametrize(
    "files",
    [
        ["/**:\n  ros__parameters: {seed: 1}\n/**/deploy_planner:\n  ros__parameters: {seed: 2}\n"],
        ["/**/deploy_planner:\n  ros__parameters: {seed: 2}\n/**:\n  ros__parameters: {seed: 1}\n"],
        ["/*/deploy_planner:\n  ros__parameters: {seed: 2}\n/fleet_a/*:\n  ros__parameters: {seed: 3}\n"],
        [  # a key seen again keeps its first place: the later /** still comes first
            "/**/deploy_planner:\n  ros__parameters: {seed: 1}\n/**:\n  ros__parameters: {seed: 1}\n",
            "/**/deploy_planner:\n  ros__parameters: {seed: 2}\n",
        ],
        [  # ... while a new key comes after every earlier one
            "/**/deploy_planner:\n  ros__parameters: {seed: 1}\n",
            "/**:\n  ros__parameters: {seed: 2}\n",
        ],
        [  # nesting gives fleet_a/deploy_planner, a key other than /fleet_a/deploy_planner
            "fleet_a:\n  deploy_planner:\n    ros__parameters: {seed: 1}\n"
            "/**:\n  ros__parameters: {seed: 1}\n",
            "/fleet_a/deploy_planner:\n  ros__parameters: {seed: 2}\n",
        ],
        [
            "fleet_a:\n  deploy_planner:\n    ros__parameters: {seed: 1}\n"
            "/**:\n  ros__parameters: {seed: 1}\n",
            "fleet_a/deploy_planner:\n  ros__parameters: {seed: 2}\n",
        ],
    ],
)
def test_sections_and_files_merge_in_rcls_order(ros_context, tmp_path, files) -> None:
    """The plain --params-file values are the ones rcl gives the same files under --ros-args."""
    paths = [_write(tmp_path / f"f{i}.yaml", text) for i, text in enumerate(files)]
    by_rcl = _applied_by_rclpy(ros_context, paths, "/fleet_a")
    values, _own = plain_overrides([str(p) for p in paths], NODE, "/fleet_a")
    assert values == by_rcl


@pytest.mark.parametrize(
    "key",
    [
        "/**/deploy_*",
        "/deploy_planner*",
        "/fleet_a/*a/deploy_planner",
        "/***",
        "//deploy_planner",
        "/fleet_a/",
        "/1a",
    ],
)
def test_a_key_rcl_refuses_is_refused_in_one_line(ros_context, tmp_path, key) -> None:
    """rcl refuses the whole file (a wildcard only stands as a whole token): so does the reader."""
    path = _write(tmp_path / "bad.yaml", f"'{key}':\n  ros__parameters:\n    seed: 1\n")
    with pytest.raises(Exception, match="Couldn't parse params file"):
        _applied_by_rclpy(ros_context, [path], "/")
    with pytest.raises(ConfigError, match=r"is not a node name") as err:
        params_sections(path, NODE, "/", require=False)
    assert "\n" not in str(err.value) and key in str(err.value)
    assert not key_matches(key, NODE, "/")


def test_an_unknown_name_is_an_error_in_a_section_naming_the_node_and_not_in_a_shared_one(tmp_path) -> None:
    typo = tmp_path / "typo.yaml"
    for key in ("/*/deploy_planner", "/fleet_a/**/deploy_planner", "fleet_a/deploy_planner"):
        _write(typo, f"'{key}':\n  ros__parameters:\n    num_stagez: 3\n")
        problem = own_unknown([str(typo)], NODE, PARAMETERS, "/fleet_a")
        assert problem is not None and "parameter 'num_stagez'" in problem, key
        assert own_unknown([str(typo)], NODE, PARAMETERS, "/fleet_b/team") is None  # does not reach it
        assert plain_overrides([str(typo)], NODE, "/fleet_a")[1] == {"num_stagez"}  # strict: exit 2
    for key in ("/fleet_a/*", "/**/fleet_a/*", "/*"):
        _write(typo, f"'{key}':\n  ros__parameters:\n    robot_radius: 3\n")
        assert own_unknown([str(typo)], NODE, PARAMETERS, "/fleet_a" if key != "/*" else "/") is None
    nested = _write(tmp_path / "nested.yaml", "/**/deploy_planner:\n  ros__parameters:\n    group: {x: 1}\n")
    problem = own_unknown([str(nested)], NODE, PARAMETERS, "/")
    assert problem is not None and "parameter 'group.x'" in problem  # rcl's dotted name


def test_a_typo_in_a_wildcard_keyed_own_section_stops_the_console_script(tmp_path, capsys) -> None:
    from marsupial_deploy_ros.nodes.deploy_planner import main

    path = _write(tmp_path / "p.yaml", "/*/deploy_planner:\n  ros__parameters:\n    num_stagez: 3\n")
    argv = [NODE, "--ros-args", "-r", "__ns:=/fleet_a", "--params-file", str(path)]
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("deploy_planner: error: parameter 'num_stagez'"), lines


def test_a_bare_section_is_unreached_unless_a_key_naming_the_node_reaches_it(tmp_path) -> None:
    bare = "deploy_planner:\n  ros__parameters:\n    num_stages: 4\n"
    path = tmp_path / "p.yaml"
    for extra, problem in (
        ("", True),
        ("/fleet_a/*:\n  ros__parameters:\n    seed: 1\n", True),  # shared: not a section for this node
        ("/*/deploy_planner:\n  ros__parameters:\n    seed: 1\n", False),
        ("/**/team/deploy_planner:\n  ros__parameters:\n    seed: 1\n", True),  # does not reach /fleet_a
        ("fleet_a:\n  deploy_planner:\n    ros__parameters:\n      seed: 1\n", False),
    ):
        _write(path, bare + extra)
        found = unreached_section([str(path)], NODE, "/fleet_a")
        assert (found is not None) == problem, extra
        if found is not None:
            assert (
                "section 'deploy_planner' is /deploy_planner and does not reach /fleet_a/deploy_planner"
                in found
            )


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("ros__parameters:\n  seed: 1\n", "without a node name"),
        ("deploy_planner:\n  seed: 1\n", "'deploy_planner/seed' must hold a 'ros__parameters' mapping"),
        ("deploy_planner:\n  ros__parameters: 3\n", "'deploy_planner' ros__parameters must be a mapping"),
        ("fleet_a: 3\n", "'fleet_a' must hold"),
    ],
)
def test_a_layout_rcl_refuses_is_one_line(ros_context, tmp_path, text, needle) -> None:
    path = _write(tmp_path / "bad.yaml", text)
    with pytest.raises(Exception, match="Couldn't parse params file"):
        _applied_by_rclpy(ros_context, [path], "/")
    with pytest.raises(ConfigError, match=needle):
        params_sections(path, NODE, "/", require=False)
