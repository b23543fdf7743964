"""The parameter tables of docs/ros_interface.md, written from the one schema of each node.

``python -m marsupial_deploy_ros.nodes.parameter_docs [DOC]`` rewrites every block between
``<!-- parameters: NODE -->`` and ``<!-- /parameters -->`` in DOC (default: the repository's
docs/ros_interface.md); ``--check`` only reports (exit 1) when a table is stale.
"""

from __future__ import annotations

import argparse
import re
import sys
from collections.abc import Sequence
from pathlib import Path

from marsupial_deploy_ros.mission.parameters import ParameterSpec, markdown_table

DOC = Path(__file__).resolve().parents[2] / "docs" / "ros_interface.md"
_BLOCK = re.compile(r"(<!-- parameters: (?P<node>\w+) -->\n)(?P<body>.*?)(<!-- /parameters -->)", re.S)


def node_parameters() -> dict[str, tuple[ParameterSpec, ...]]:
    """{node name: its parameter schema}."""
    from marsupial_deploy_ros.nodes import (
        carrier_planner,
        carrier_simulator,
        decision_point_replay,
        deploy_planner,
        fleet_relay,
        frontier_value_source,
        passenger_release,
    )

    return {
        deploy_planner.NODE_NAME: deploy_planner.PARAMETERS,
        decision_point_replay.NODE_NAME: decision_point_replay.PARAMETERS,
        carrier_simulator.NODE_NAME: carrier_simulator.PARAMETERS,
        frontier_value_source.NODE_NAME: frontier_value_source.PARAMETERS,
        passenger_release.NODE_NAME: passenger_release.PARAMETERS,
        carrier_planner.NODE_NAME: carrier_planner.PARAMETERS,
        fleet_relay.NODE_NAME: fleet_relay.PARAMETERS,
    }


def render(text: str) -> str:
    """`text` with every parameter block regenerated; ValueError for an unknown node name."""
    tables = node_parameters()

    def table(match: re.Match[str]) -> str:
        node = match["node"]
        if node not in tables:
            raise ValueError(f"parameters block for unknown node {node!r} (known: {', '.join(tables)})")
        return match[1] + markdown_table(tables[node]) + match[4]

    return _BLOCK.sub(table, text)


def main(argv: Sequence[str] | None = None) -> int:
    """Rewrite (or --check) the tables; 0 when current, 1 when --check found a stale one."""
    parser = argparse.ArgumentParser(prog="parameter_docs", description=__doc__.splitlines()[0])
    parser.add_argument("doc", nargs="?", type=Path, default=DOC)
    parser.add_argument("--check", action="store_true", help="report stale tables, change nothing")
    args = parser.parse_args(argv)
    text = args.doc.read_text(encoding="utf-8")
    new = render(text)
    if new == text:
        return 0
    if args.check:
        print(
            f"{args.doc}: parameter tables are stale; run python -m marsupial_deploy_ros.nodes.parameter_docs"
        )
        return 1
    args.doc.write_text(new, encoding="utf-8")
    print(f"wrote {args.doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
