"""The nodes' console scripts: import the node module, run its main; Ctrl-C at any moment is quiet.

A Ctrl-C while a node starts up (its imports, rclpy.init, building the node) ends the process with
one ``<name>: interrupted during start-up`` line and status 130, never a traceback. A Ctrl-C while
the node runs is the node's own shutdown (its exit status; deploy_planner's is 0).

The SIGINT handler goes in at this module's first statements when a console script imports it
(``sys.argv[0]`` names one of `SCRIPTS`), so the import of the console module itself is covered;
any other importer (tests, ``python -m``) gets it when `_run` starts. Until the node's ``main``
runs, the handler only records the Ctrl-C: the imports finish (an exception raised inside an
extension's initialisation or a finaliser would come back as an ImportError or be swallowed) and
the script then stops before ``main``. From ``main`` on it raises KeyboardInterrupt, as Python's
default handler does, which rclpy and the nodes' spin loops expect. After ``main`` returned it
records again, so a late Ctrl-C cannot turn a finished run into a traceback at exit.
"""

from __future__ import annotations

import _signal  # signal.py's own import (its enums) takes a moment a Ctrl-C could land in
import sys
from types import FrameType

SCRIPTS = (
    "deploy_planner",
    "decision_point_replay",
    "carrier_simulator",
    "frontier_value_source",
    "carrier_planner",
    "fleet_relay",
    "passenger_release",
)
INTERRUPTED = 130  # exit status of a Ctrl-C that stops a script before its node runs (128 + SIGINT)

_interrupted = False
_raising = False  # True while the node's main runs: a Ctrl-C raises KeyboardInterrupt


def _on_sigint(signum: int, frame: FrameType | None) -> None:
    global _interrupted
    _interrupted = True
    if _raising:
        raise KeyboardInterrupt


def _started_by_script() -> bool:
    """True when this process is one of the console scripts (argv[0] is the script's path)."""
    name = sys.argv[0].replace("\\", "/").rsplit("/", 1)[-1] if sys.argv else ""
    return name in SCRIPTS


if _started_by_script():
    _signal.signal(_signal.SIGINT, _on_sigint)

import importlib  # noqa: E402  (after the handler: a Ctrl-C from here on is recorded)


def interrupted() -> bool:
    """True once a Ctrl-C has reached the console script (even one Python swallowed)."""
    return _interrupted


def stop_raising() -> None:
    """From here on a Ctrl-C is only recorded (the node is shutting down, or said it stopped)."""
    global _raising
    _raising = False


def say_interrupted(name: str) -> int:
    """Say that `name` was stopped by a Ctrl-C before it ran (one line on stderr); status 130.

    A further Ctrl-C is only recorded from here on (one raised before this line leaves the
    caller's handler to say it, so the line is printed once)."""
    stop_raising()
    print(f"{name}: interrupted during start-up (Ctrl-C)", file=sys.stderr)
    return INTERRUPTED


def _run(module: str) -> int:
    """Import ``nodes.<module>`` with Ctrl-C recorded, then run its main with Ctrl-C raising."""
    global _raising
    _raising = False
    _signal.signal(_signal.SIGINT, _on_sigint)
    try:
        node_module = importlib.import_module(f"marsupial_deploy_ros.nodes.{module}")
    except BaseException:
        if _interrupted:  # the Ctrl-C came back as another error (an extension's failed init)
            return say_interrupted(module)
        raise
    if _interrupted:
        return say_interrupted(module)
    _raising = True
    try:
        status = int(node_module.main() or 0)
    except KeyboardInterrupt:  # before the node was built (run_node says the later ones itself)
        _raising = False  # before any call: a second Ctrl-C cannot escape the line below
        return say_interrupted(module)
    finally:
        stop_raising()
    return status


def deploy_planner() -> int:
    """Console script ``deploy_planner`` (nodes.deploy_planner.main)."""
    return _run("deploy_planner")


def decision_point_replay() -> int:
    """Console script ``decision_point_replay`` (nodes.decision_point_replay.main)."""
    return _run("decision_point_replay")


def carrier_simulator() -> int:
    """Console script ``carrier_simulator`` (nodes.carrier_simulator.main)."""
    return _run("carrier_simulator")


def frontier_value_source() -> int:
    """Console script ``frontier_value_source`` (nodes.frontier_value_source.main)."""
    return _run("frontier_value_source")


def carrier_planner() -> int:
    """Console script ``carrier_planner`` (nodes.carrier_planner.main)."""
    return _run("carrier_planner")


def fleet_relay() -> int:
    """Console script ``fleet_relay`` (nodes.fleet_relay.main)."""
    return _run("fleet_relay")


def passenger_release() -> int:
    """Console script ``passenger_release`` (nodes.passenger_release.main)."""
    return _run("passenger_release")


if __name__ == "__main__":
    sys.exit(_run(sys.argv.pop(1)))
