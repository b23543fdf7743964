"""The nodes' console scripts end a Ctrl-C at any moment of start-up with 130, never a traceback."""

from __future__ import annotations

import signal
import sys
import types

import pytest

from marsupial_deploy_ros.nodes import console


@pytest.fixture
def fresh_console(monkeypatch):
    monkeypatch.setattr(console, "_interrupted", False)
    monkeypatch.setattr(console, "_raising", False)
    previous = signal.getsignal(signal.SIGINT)
    yield console
    signal.signal(signal.SIGINT, previous)


def _fake_module(monkeypatch, name: str, module: types.ModuleType) -> None:
    monkeypatch.setitem(sys.modules, f"marsupial_deploy_ros.nodes.{name}", module)


def test_a_ctrl_c_turned_into_an_import_error_ends_with_130(fresh_console, monkeypatch) -> None:
    def failing_import(name, package=None):
        try:
            signal.raise_signal(signal.SIGINT)  # lands inside an extension's initialisation ...
        except KeyboardInterrupt:
            raise ImportError("initialization failed") from None  # ... which reports it so

    monkeypatch.setattr(console.importlib, "import_module", failing_import)
    assert fresh_console._run("deploy_planner") == 130
    assert fresh_console.interrupted()


def test_a_swallowed_ctrl_c_during_the_import_stops_before_main(fresh_console, monkeypatch) -> None:
    ran = []
    module = types.ModuleType("fake")
    module.main = lambda: ran.append(True) or 0

    def swallowing_import(name, package=None):
        try:
            signal.raise_signal(signal.SIGINT)
        except KeyboardInterrupt:
            pass  # as a finaliser's "Exception ignored" does
        return module

    monkeypatch.setattr(console.importlib, "import_module", swallowing_import)
    assert fresh_console._run("deploy_planner") == 130
    assert ran == []


def test_a_ctrl_c_during_the_import_lets_it_finish_then_stops_with_one_line(
    fresh_console, monkeypatch, capsys
) -> None:
    steps = []
    module = types.ModuleType("fake")
    module.main = lambda: steps.append("main") or 0

    def importing(name, package=None):
        signal.raise_signal(signal.SIGINT)  # Python's own handler would raise here
        steps.append("imported")
        return module

    monkeypatch.setattr(console.importlib, "import_module", importing)
    assert fresh_console._run("deploy_planner") == 130
    assert steps == ["imported"]
    assert capsys.readouterr().err == "deploy_planner: interrupted during start-up (Ctrl-C)\n"


def test_a_ctrl_c_raises_in_main_and_is_only_recorded_after_it(fresh_console, monkeypatch, capsys) -> None:
    module = types.ModuleType("fake")

    def main():
        signal.raise_signal(signal.SIGINT)  # KeyboardInterrupt, as rclpy and the spin loops expect
        raise AssertionError("not reached")

    module.main = main
    monkeypatch.setattr(console.importlib, "import_module", lambda name, package=None: module)
    assert fresh_console._run("deploy_planner") == 130
    assert capsys.readouterr().err == "deploy_planner: interrupted during start-up (Ctrl-C)\n"
    signal.raise_signal(signal.SIGINT)  # after main: recorded, never a traceback at exit
    assert fresh_console.interrupted()


def test_a_console_script_has_the_handler_from_the_console_modules_import(ros_env) -> None:
    import subprocess

    code = (
        "import sys, signal; sys.argv[0] = '/opt/lib/marsupial_deploy_ros/deploy_planner'; "
        "from marsupial_deploy_ros.nodes import console; "
        "print(signal.getsignal(signal.SIGINT) is console._on_sigint)"
    )
    command = [sys.executable, "-c", code]
    out = subprocess.run(command, env=ros_env, capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == ["True"], out.stderr
    assert signal.getsignal(signal.SIGINT) is not console._on_sigint  # other importers: untouched


def test_an_import_error_without_ctrl_c_is_not_hidden(fresh_console, monkeypatch) -> None:
    def broken_import(name, package=None):
        raise ImportError("no such module")

    monkeypatch.setattr(console.importlib, "import_module", broken_import)
    with pytest.raises(ImportError, match="no such module"):
        fresh_console._run("deploy_planner")


def test_main_runs_and_its_status_is_returned(fresh_console, monkeypatch) -> None:
    module = types.ModuleType("fake")
    module.main = lambda: 2
    monkeypatch.setattr(console.importlib, "import_module", lambda name, package=None: module)
    assert fresh_console._run("deploy_planner") == 2
    assert not fresh_console.interrupted()


def test_a_ctrl_c_while_the_node_is_built_ends_with_the_interrupt_status(ros_env, monkeypatch) -> None:
    import rclpy

    from marsupial_deploy_ros.nodes.common import params_parser, run_node

    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        monkeypatch.setenv(key, ros_env[key])

    def interrupted_construction(values, strict):
        rclpy.shutdown()  # what rclpy's SIGINT handler does to the context
        raise RuntimeError("context is not valid")  # what creating a node on it raises

    def broken_construction(values, strict):
        raise RuntimeError("something else")

    def spin(node):
        raise AssertionError("never spun")

    for make_node, status in ((interrupted_construction, 130), (broken_construction, 2)):
        argv = ["probe"]
        code = run_node("probe", argv, params_parser("probe", ""), [], make_node, (), spin, interrupted=130)
        assert code == status
        assert not rclpy.ok()
