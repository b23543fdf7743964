"""README and docs/: every relative link resolves, every page is linked, no path of one machine."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def _anchors(text: str) -> set[str]:
    """GitHub-style anchors of the Markdown headings of a page."""
    out = set()
    for line in text.splitlines():
        if line.startswith("#") and not line.startswith("#!"):
            title = line.lstrip("#").strip().lower()
            out.add(re.sub(r"[^\w\- ]", "", title).replace(" ", "-"))
    return out


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_relative_links_resolve(page):
    text = page.read_text(encoding="utf-8")
    for target in LINK.findall(text):
        if "://" in target or target.startswith("mailto:"):
            continue
        path, _, anchor = target.partition("#")
        file = (page.parent / path).resolve() if path else page
        assert file.exists(), f"{page.name}: broken link {target}"
        if anchor and file.suffix == ".md":
            assert anchor in _anchors(file.read_text(encoding="utf-8")), f"{page.name}: no anchor {target}"


def test_every_docs_page_is_linked_from_the_readme():
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    for page in PAGES[1:]:
        assert f"docs/{page.name}" in readme, page.name


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_no_path_of_one_machine(page):
    text = page.read_text(encoding="utf-8")
    for needle in ("/work/", "/tmp/", "/root/", "/home/"):
        assert needle not in text, f"{page.name} mentions {needle}"


def test_readme_python_example_runs(monkeypatch, capsys):
    """The README's Python example works as printed (run from the repository root)."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    block = re.search(r"```python\n(.*?)```", readme, re.S)
    assert block is not None
    monkeypatch.chdir(ROOT)
    exec(compile(block.group(1), "README.md", "exec"), {})
    assert "rollout_ssap" in capsys.readouterr().out


def _commands(text: str, head: str) -> list[str]:
    """Every command line of a page that starts with `head` (continuation lines joined), up to the
    end of its line or of its inline code span."""
    joined = re.sub(r"\\\n\s*", " ", text)
    return [m.group(0) for m in re.finditer(rf"(?<![\w-]){head}\b[^`\n]*", joined)]


def _cli_options(argv: list[str]) -> set[str]:
    """The option strings of the `marsupial-deploy` subcommand (and benchmark part) `argv` names."""
    from marsupial_deploy_ros.cli import build_parser

    parser = build_parser(argv[0])
    for word in argv:
        sub = next((a for a in parser._actions if isinstance(a, argparse._SubParsersAction)), None)
        if sub is None or word not in sub.choices:
            break
        parser = sub.choices[word]
    return {s for a in parser._actions for s in a.option_strings}


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_every_cli_option_shown_exists(page):
    """`marsupial-deploy SUB ... --flag` in a page: SUB has --flag (argparse's prefix matching aside)."""
    for command in _commands(page.read_text(encoding="utf-8"), "marsupial-deploy"):
        words = command.split()[1:]
        if not words or not re.fullmatch(r"[a-z][a-z-]*", words[0]):
            continue
        options = _cli_options(words)
        for flag in re.findall(r"(?<![\w-])--[a-z][a-z0-9-]*", command):
            assert flag in options, f"{page.name}: {command!r}: no option {flag}"


NODE_SCRIPTS = (
    "deploy_planner",
    "decision_point_replay",
    "carrier_simulator",
    "frontier_value_source",
    "passenger_release",
    "carrier_planner",
    "fleet_relay",
)


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_every_node_parameter_shown_exists(page):
    """`<node> --ros-args ... -p name:=value` and `ros2 param set /.../<node> name` in a page name a
    parameter of that node's schema (`ros2 param set`: a tunable one)."""
    pytest.importorskip("rclpy")
    from marsupial_deploy_ros.nodes.parameter_docs import node_parameters

    schemas = node_parameters()
    text = page.read_text(encoding="utf-8")
    for script in NODE_SCRIPTS:
        known = {s.name for s in schemas[script]} | {"use_sim_time"}
        for command in _commands(text, script):
            for name in re.findall(r"-p\s+[\"']?(\w+):=", command):
                assert name in known, f"{page.name}: {command!r}: {script} has no parameter {name!r}"
    for node, name in re.findall(r"ros2 param set \S*?/(\w+) (\w+)", text):
        tunable = {s.name for s in schemas[node] if s.tunable}
        assert name in tunable, f"{page.name}: {node} has no tunable parameter {name!r}"


def _launch_arguments(launch: str) -> set[str]:
    source = (ROOT / "launch" / launch).read_text(encoding="utf-8")
    return set(re.findall(r"DeclareLaunchArgument\(\s*\"(\w+)\"", source))


@pytest.mark.parametrize("page", PAGES, ids=[p.name for p in PAGES])
def test_every_launch_argument_shown_is_declared(page):
    """`ros2 launch marsupial_deploy_ros FILE name:=value` in a page: FILE declares `name`."""
    text = page.read_text(encoding="utf-8")
    for command in _commands(text, "ros2 launch"):
        words = command.split()
        if len(words) < 4 or words[2] != "marsupial_deploy_ros":
            continue
        declared = _launch_arguments(words[3])
        for name in re.findall(r"(?<![\w-])(\w+):=", " ".join(words[4:])):
            assert name in declared, f"{page.name}: {command!r}: {words[3]} declares no argument {name!r}"


def test_the_readme_node_table_lists_every_node():
    """Every node console script of setup.py has its row in the README's node table."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    scripts = re.findall(r'"(\w+) = marsupial_deploy_ros\.nodes\.console:', (ROOT / "setup.py").read_text())
    assert sorted(scripts) == sorted(NODE_SCRIPTS)
    for script in scripts:
        assert f"\n| `{script}` |" in readme, script
