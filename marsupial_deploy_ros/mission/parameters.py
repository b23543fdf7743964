"""The one parameter schema of the nodes: declaration, validation, tunables and the docs tables.

Every node parameter is one `ParameterSpec` (name, kind, default, description, range or choices,
read-only or tunable). The nodes declare them with typed ROS descriptors from it
(nodes.common.declare), validate values once with `validate` (one-line `ParameterError` naming
the parameter), and the docs' parameter tables are written from it (`markdown_table`). ROS-free.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from enum import Enum

from marsupial_deploy_ros.io.files import beyond_float, brief
from marsupial_deploy_ros.mission.errors import MissionError

#: A parameter value as ROS params files and rclpy hold them.
Value = bool | int | float | str | list[str] | list[int]


class ParameterError(MissionError):
    """A parameter value is unusable (one line: ``parameter '<name>': ...``)."""


class Kind(Enum):
    """The closed set of parameter types (names as in rcl_interfaces ParameterType)."""

    BOOL = "bool"
    INTEGER = "integer"
    DOUBLE = "double"
    STRING = "string"
    STRING_ARRAY = "string_array"
    INTEGER_ARRAY = "integer_array"


def fail(name: str, message: str) -> ParameterError:
    """The one-line error for parameter `name` (a leading ``name: `` in `message` is dropped)."""
    return ParameterError(f"parameter '{name}': {message.removeprefix(f'{name}: ')}")


@dataclass(frozen=True)
class ParameterSpec:
    """One parameter: name, default, kind, description. `minimum`/`maximum` bound numbers
    (inclusive unless `exclusive_minimum`); `choices` closes a string; `tunable` parameters may
    change while the node runs, the others are read-only once declared."""

    name: str
    default: Value
    kind: Kind
    description: str
    minimum: float | None = None
    maximum: float | None = None
    exclusive_minimum: bool = False
    choices: tuple[str, ...] = ()
    tunable: bool = False

    @property
    def read_only(self) -> bool:
        """Structural parameters are fixed once the node is configured."""
        return not self.tunable

    def constraint(self) -> str:
        """Range or choices as text ("" when unconstrained): ROS additional_constraints, docs."""
        if self.choices:
            return "one of " + ", ".join(self.choices)
        lo, hi = self.minimum, self.maximum
        if lo is None and hi is None:
            return ""
        if lo is not None and hi is not None:
            return f"{_num(lo)} {'<' if self.exclusive_minimum else '<='} x <= {_num(hi)}"
        if lo is not None:
            return f"{'>' if self.exclusive_minimum else '>='} {_num(lo)}"
        return f"<= {_num(hi)}"  # pragma: no cover - no spec has only a maximum

    def check(self, value: object) -> Value:
        """`value` normalised to this kind (int -> float for doubles, int -> [int] for integer
        arrays, a string -> [string] for string arrays); ParameterError otherwise."""
        name = self.name
        kind = self.kind
        if kind is Kind.STRING:
            if not isinstance(value, str):
                raise fail(name, f"expected a string, got {brief(value)}")
            if self.choices and value not in self.choices:
                raise fail(name, f"must be one of {', '.join(self.choices)}, got {brief(value)}")
            return value
        if kind is Kind.BOOL:
            if not isinstance(value, bool):
                raise fail(name, f"expected true or false, got {brief(value)}")
            return value
        if kind is Kind.INTEGER:
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            if isinstance(value, bool) or not isinstance(value, int):
                raise fail(name, f"expected an integer, got {brief(value)}")
            self._check_range(value)
            return int(value)
        if kind is Kind.DOUBLE:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise fail(name, f"expected a number, got {brief(value)}")
            if beyond_float(value):
                raise fail(name, f"number too large ({brief(value)}, beyond float64)")
            if not math.isfinite(float(value)):
                raise fail(name, f"must be finite, got {value}")
            self._check_range(float(value))
            return float(value)
        if kind is Kind.STRING_ARRAY:
            if isinstance(value, str):
                value = [value] if value else []
            if not isinstance(value, list | tuple) or not all(isinstance(v, str) for v in value):
                raise fail(name, f"expected a list of strings, got {brief(value)}")
            return [str(v) for v in value]
        if kind is Kind.INTEGER_ARRAY:
            if isinstance(value, int) and not isinstance(value, bool):
                value = [value]
            if not isinstance(value, list | tuple) or not all(
                isinstance(v, int) and not isinstance(v, bool) for v in value
            ):
                raise fail(name, f"expected an integer or a list of integers, got {brief(value)}")
            for v in value:
                self._check_range(v)
            return [int(v) for v in value]
        raise AssertionError(kind)  # pragma: no cover - Kind is closed

    def _check_range(self, value: float) -> None:
        lo, hi = self.minimum, self.maximum
        below = lo is not None and (value <= lo if self.exclusive_minimum else value < lo)
        if below or (hi is not None and value > hi):
            raise fail(self.name, f"must be {self.constraint()}, got {_num(value)}")


def _num(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else brief(x)


def by_name(specs: Iterable[ParameterSpec]) -> dict[str, ParameterSpec]:
    """{name: spec}, in declaration order."""
    return {s.name: s for s in specs}


def validate(specs: Sequence[ParameterSpec], values: Mapping[str, object]) -> dict[str, Value]:
    """Every parameter of `specs` checked and normalised, missing ones at their defaults.

    Unknown names raise ParameterError (callers drop the names they only warn about first)."""
    known = by_name(specs)
    for key in values:
        if key not in known:
            raise fail(str(key), f"unknown parameter (known: {', '.join(known)})")
    return {s.name: s.check(values.get(s.name, s.default)) for s in specs}


def markdown_table(specs: Sequence[ParameterSpec]) -> str:
    """The docs table of `specs`: name, type, default, range/choices, tunable, description."""
    lines = [
        "| parameter | type | default | range / choices | at run time | description |",
        "|---|---|---|---|---|---|",
    ]
    for s in specs:
        default = _doc_value(s.default)
        rw = "tunable" if s.tunable else "read-only"
        lines.append(
            f"| `{s.name}` | {s.kind.value} | {default} | {s.constraint() or '-'} | {rw} | "
            f"{s.description.replace('|', '/')} |"
        )
    return "\n".join(lines) + "\n"


def _doc_value(value: Value) -> str:
    if isinstance(value, bool):
        return "`true`" if value else "`false`"
    if isinstance(value, str):
        return f'`"{value}"`' if value else '`""`'
    if isinstance(value, list):
        return "`[" + ", ".join(str(v) for v in value) + "]`"
    return f"`{value}`"
