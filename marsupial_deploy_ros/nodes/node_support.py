"""What the on-robot nodes share: typed parameters (descriptors with ranges) and lifecycle start-up.

A `Param` row names the parameter, its default (whose Python type is the parameter's type), a
description, an optional inclusive range and whether it may change at run time. `declare` puts
the table on a node and returns the values; an override of the wrong type or outside its range
is a `ParameterError` naming the parameter (the console scripts print it as one line).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType


class ParameterError(Exception):
    """A node parameter is unusable (one line, naming it)."""


@dataclass(frozen=True)
class Param:
    """One parameter: name, default, description, inclusive range (numbers), read_only."""

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    read_only: bool = True
    choices: tuple[str, ...] = ()

    def descriptor(self) -> ParameterDescriptor:
        kinds = {
            bool: ParameterType.PARAMETER_BOOL,
            int: ParameterType.PARAMETER_INTEGER,
            float: ParameterType.PARAMETER_DOUBLE,
            str: ParameterType.PARAMETER_STRING,
        }
        d = self.default
        if isinstance(d, list | tuple):
            first = d[0] if d else ""
            kind = {
                float: ParameterType.PARAMETER_DOUBLE_ARRAY,
                int: ParameterType.PARAMETER_INTEGER_ARRAY,
                str: ParameterType.PARAMETER_STRING_ARRAY,
            }[type(first)]
        else:
            kind = kinds[type(d)]
        text = self.description + (f" (one of: {', '.join(self.choices)})" if self.choices else "")
        desc = ParameterDescriptor(description=text, type=kind, read_only=self.read_only)
        if (
            isinstance(d, float)
            and not isinstance(d, bool)
            and (self.low is not None or self.high is not None)
        ):
            desc.floating_point_range = [
                FloatingPointRange(
                    from_value=float(self.low if self.low is not None else -math.inf),
                    to_value=float(self.high if self.high is not None else math.inf),
                    step=0.0,
                )
            ]
        elif (
            isinstance(d, int) and not isinstance(d, bool) and (self.low is not None or self.high is not None)
        ):
            desc.integer_range = [
                IntegerRange(
                    from_value=int(self.low if self.low is not None else -(2**63)),
                    to_value=int(self.high if self.high is not None else 2**63 - 1),
                    step=1,
                )
            ]
        return desc

    def check(self, value: Any) -> Any:
        """The value, or ParameterError naming the parameter."""
        if self.choices and value not in self.choices:
            raise ParameterError(
                f"parameter '{self.name}': must be one of {', '.join(self.choices)}, got {value!r}"
            )
        if isinstance(value, int | float) and not isinstance(value, bool):
            if isinstance(value, float) and not math.isfinite(value):
                raise ParameterError(f"parameter '{self.name}': must be finite, got {value}")
            if self.low is not None and value < self.low:
                raise ParameterError(f"parameter '{self.name}': must be >= {self.low:g}, got {value}")
            if self.high is not None and value > self.high:
                raise ParameterError(f"parameter '{self.name}': must be <= {self.high:g}, got {value}")
        return value


def declare(node: Any, table: Iterable[Param]) -> dict[str, Any]:
    """Declare every row on `node`; {name: value}; ParameterError for a bad override."""
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    values: dict[str, Any] = {}
    for p in table:
        try:
            value = node.declare_parameter(p.name, p.default, p.descriptor()).value
        except InvalidParameterTypeException:
            want = type(p.default).__name__ if not isinstance(p.default, list | tuple) else "list"
            raise ParameterError(f"parameter '{p.name}': expected {want}") from None
        except InvalidParameterValueException as exc:
            raise ParameterError(f"parameter '{p.name}': {' '.join(str(exc).split())[:200]}") from None
        values[p.name] = p.check(list(value) if isinstance(value, list | tuple) else value)
    unknown = sorted(set(getattr(node, "_parameter_overrides", {})) - set(values) - {"use_sim_time"})
    if unknown:
        raise ParameterError(f"parameter '{unknown[0]}': not a parameter of {node.get_name()}")
    return values


def spin_lifecycle(node: Any, rclpy: Any, autostart: bool) -> int:
    """Configure and activate (autostart), then spin until shutdown; 2 if configuring fails."""
    from rclpy.lifecycle import TransitionCallbackReturn

    if autostart:
        try:
            result = node.trigger_configure()
        except Exception as exc:  # a bug in a configure callback: say it in one line
            result = None
            node.get_logger().error(f"configure failed: {type(exc).__name__}: {exc}")
        if result != TransitionCallbackReturn.SUCCESS:
            print(f"{node.get_name()}: error: configuring failed (see the log above)", file=sys.stderr)
            return 2
        node.trigger_activate()
    rclpy.spin(node)
    return 0


def run_lifecycle(name: str, argv: Sequence[str] | None, node_class: type) -> int:
    """Start a lifecycle node from a console script: a bad parameter is one line and exit 2."""
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import remove_ros_args

    from marsupial_deploy_ros.mission.errors import MissionError
    from marsupial_deploy_ros.nodes.common import one_line
    from marsupial_deploy_ros.subt.errors import SubtError

    argv = list(sys.argv if argv is None else argv)
    parser = argparse.ArgumentParser(prog=name, description=f"{name} (parameters via --ros-args -p ...)")
    try:
        plain = remove_ros_args(args=argv)[1:]
    except Exception as exc:  # an unparsable --ros-args part
        print(f"{name}: error: ROS arguments: {one_line(exc)}", file=sys.stderr)
        return 2
    parser.parse_args(plain)
    try:
        rclpy.init(args=argv)
    except Exception as exc:
        print(f"{name}: error: ROS arguments: {one_line(exc)}", file=sys.stderr)
        return 2
    node = None
    try:
        try:
            node = node_class()
        except (ParameterError, MissionError, SubtError) as exc:
            print(f"{name}: error: {exc}", file=sys.stderr)
            return 2
        return spin_lifecycle(node, rclpy, bool(node.values["autostart"]))
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()
