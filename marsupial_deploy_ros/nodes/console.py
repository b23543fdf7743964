"""The nodes' console scripts: import the node module, run its main; Ctrl-C at any moment is quiet.

The node modules import rclpy at module level, which takes a while; a Ctrl-C during that import
(or during start-up and shut-down outside the node's own handling) ends the process with status
130 and no traceback.
"""

from __future__ import annotations

import importlib
import sys


def _run(module: str) -> int:
    try:
        return int(importlib.import_module(f"marsupial_deploy_ros.nodes.{module}").main() or 0)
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


def passenger_release() -> int:
    """Console script ``passenger_release`` (nodes.passenger_release.main)."""
    return _run("passenger_release")


if __name__ == "__main__":
    sys.exit(_run(sys.argv.pop(1)))
