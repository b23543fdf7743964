"""The nodes' console scripts: import the node module, run its main; Ctrl-C at any moment is quiet.

The node modules import rclpy at module level, which takes a while; a Ctrl-C during that import
(or during start-up and shut-down outside the node's own handling) ends the process with status
130 and no traceback. A Ctrl-C that lands inside a C extension's initialisation surfaces as an
ImportError, and one that lands in a finaliser is swallowed by Python: the console script's own
SIGINT handler records it, so either way the script still ends with 130 instead of a traceback or a
node that runs on.
"""

from __future__ import annotations

import importlib
import signal
import sys
from types import FrameType

_interrupted = False


def _on_sigint(signum: int, frame: FrameType | None) -> None:
    global _interrupted
    _interrupted = True
    raise KeyboardInterrupt


def interrupted() -> bool:
    """True once a Ctrl-C has reached the console script (even one Python swallowed)."""
    return _interrupted


def _run(module: str) -> int:
    signal.signal(signal.SIGINT, _on_sigint)
    try:
        node_module = importlib.import_module(f"marsupial_deploy_ros.nodes.{module}")
    except KeyboardInterrupt:
        return 130
    except BaseException:
        if _interrupted:  # the Ctrl-C came back as another error (an extension's failed init)
            return 130
        raise
    if _interrupted:
        return 130
    try:
        return int(node_module.main() or 0)
    except KeyboardInterrupt:
        return 130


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
