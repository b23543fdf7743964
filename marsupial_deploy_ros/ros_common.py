"""What the three nodes (deploy_planner, decision_point_replay, carrier_simulator) share.

Params-file reading, QoS profiles, parameter declaration and the console-script start-up /
shutdown / error handling. No rclpy import at module level: the nodes' ROS-free parts (config
validation, params files) must import without ROS.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class NodeParameter:
    """One node parameter: name, default (its type is the parameter's type) and description."""

    name: str
    default: Any
    description: str


class ConfigError(Exception):
    """A parameters file or node parameter is unusable (one line)."""


def load_params_file(path: str | Path, node_name: str = "deploy_planner") -> dict[str, Any]:
    """Parameters for `node_name` from a ROS 2 params file (``/**`` entries first, then the node's).

    The format is the one ``--ros-args --params-file`` reads::

        deploy_planner:
          ros__parameters:
            carrier_ids: [c0, c1]
    """
    from marsupial_deploy_ros.io.files import FileError, load_yaml, read_text

    path = Path(path)
    try:
        data = load_yaml(read_text(path, "params file"), f"params file {path}")
    except FileError as exc:
        raise ConfigError(str(exc)) from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"params file {path}: expected a mapping of node names")
    merged: dict[str, Any] = {}
    for key in ("/**", node_name, "/" + node_name):
        section = data.get(key)
        if section is None:
            continue
        if not isinstance(section, dict) or not isinstance(section.get("ros__parameters", {}), dict):
            raise ConfigError(f"params file {path}: '{key}' must hold a 'ros__parameters' mapping")
        merged.update(section.get("ros__parameters") or {})
    if not merged and not any(k in data for k in ("/**", node_name, "/" + node_name)):
        raise ConfigError(f"params file {path}: no '{node_name}: ros__parameters:' section")
    return merged


def one_line(exc: BaseException) -> str:
    """An exception's text on one line, at most 300 characters (rclpy messages span lines)."""
    return " ".join(str(exc).split())[:300]


def reliable_qos(depth: int, *, transient_local: bool) -> Any:
    """Reliable keep-last QoS of `depth`; transient-local (late joiners get history) or volatile."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=int(depth),
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE,
    )


def with_overrides(overrides: Mapping[str, Any] | None, node_kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """Node keyword arguments with `overrides` (parameters given without ROS args) appended."""
    from rclpy.parameter import Parameter

    given = [Parameter(k, value=v) for k, v in (overrides or {}).items()]
    kwargs = dict(node_kwargs)
    kwargs["parameter_overrides"] = list(kwargs.get("parameter_overrides") or []) + given
    return kwargs


def declare_parameters(node: Any, parameters: Iterable[Any]) -> dict[str, Any]:
    """Declare each (name, default, description) parameter on `node`; {name: value}."""
    from rcl_interfaces.msg import ParameterDescriptor

    values: dict[str, Any] = {}
    for p in parameters:
        desc = ParameterDescriptor(description=p.description, dynamic_typing=True)
        values[p.name] = node.declare_parameter(p.name, p.default, desc).value
    return values


def unknown_overrides(node: Any, known: Iterable[str]) -> list[str]:
    """Overridden parameter names the node does not declare (typos), sorted; use_sim_time allowed."""
    overrides = getattr(node, "_parameter_overrides", {})
    return sorted(set(overrides) - set(known) - {"use_sim_time"})


def run_node(
    name: str,
    argv: Sequence[str] | None,
    parser: argparse.ArgumentParser,
    overrides_from_args: Callable[[argparse.Namespace], dict[str, Any]],
    make_node: Callable[[dict[str, Any]], Any],
    user_errors: tuple[type[Exception], ...],
    spin: Callable[[Any, Any], int],
    interrupted: int = 0,
) -> int:
    """A node's console script: parse, read params files, init rclpy, build, spin, shut down.

    Every start-up failure (no rclpy, a bad params file or ROS argument, `user_errors` or any
    other exception from the node's constructor) is one ``<name>: error: ...`` line and exit 2.
    `spin(node, rclpy)` runs the node and returns the exit status; Ctrl-C / external shutdown
    returns `interrupted`.
    """
    argv = list(sys.argv if argv is None else argv)
    try:
        import rclpy
        from rclpy.executors import ExternalShutdownException
        from rclpy.utilities import remove_ros_args
    except ImportError as exc:
        print(f"{name}: error: rclpy not available ({exc})", file=sys.stderr)
        return 2
    args = parser.parse_args(remove_ros_args(args=argv)[1:])
    try:
        overrides = overrides_from_args(args)
    except ConfigError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    try:
        rclpy.init(args=argv)
    except Exception as exc:  # e.g. an unparsable --ros-args params file
        print(f"{name}: error: ROS arguments: {one_line(exc)}", file=sys.stderr)
        return 2
    node = None
    try:
        try:
            node = make_node(overrides)
        except user_errors as exc:
            print(f"{name}: error: {exc}", file=sys.stderr)
            return 2
        except Exception as exc:  # rclpy parameter errors (e.g. wrong override type): one line
            print(f"{name}: error: {type(exc).__name__}: {one_line(exc)}", file=sys.stderr)
            return 2
        return spin(node, rclpy)
    except (KeyboardInterrupt, ExternalShutdownException):
        return interrupted
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()


def params_files_overrides(paths: Iterable[str], node_name: str) -> dict[str, Any]:
    """Parameters of every plain ``--params-file`` in order (later files win); ConfigError."""
    overrides: dict[str, Any] = {}
    for path in paths:
        overrides.update(load_params_file(path, node_name))
    return overrides
