"""What the nodes share: topic names, QoS, typed parameter declaration, params files, start-up.

Topic names are relative (``<carrier_id>/decision_point``), so ``__ns`` and remaps move them;
``/diagnostics``, ``/clock`` and the fleet topic (``/fleet/state``) are absolute. Parameters come
from one schema (mission.parameters.ParameterSpec) and are declared with typed, ranged,
read-only-unless-tunable ROS descriptors. An unknown parameter name that reaches the node through
ROS (a ``/**:`` section, ``-p``) is a warning; one in the node's own section of a params file
(``/**/<node>:`` or its full name) is an error.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, TypedDict, TypeVar

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from marsupial_deploy_ros.io.files import FileError, load_yaml, read_text
from marsupial_deploy_ros.mission.parameters import Kind, ParameterError, ParameterSpec, Value, fail

if TYPE_CHECKING:
    from rclpy.context import Context

DIAGNOSTICS_TOPIC = "/diagnostics"
DECISION_POINT = "decision_point"
DEPLOY_COMMAND = "deploy_command"
# The fleet topic carriers exchange FleetState on (absolute: one topic for the whole fleet).
FLEET_TOPIC = "/fleet/state"

_INT_MAX = 2**63 - 1
_FLOAT_MAX = sys.float_info.max

_ROS_TYPES = {
    Kind.BOOL: ParameterType.PARAMETER_BOOL,
    Kind.INTEGER: ParameterType.PARAMETER_INTEGER,
    Kind.DOUBLE: ParameterType.PARAMETER_DOUBLE,
    Kind.STRING: ParameterType.PARAMETER_STRING,
    Kind.STRING_ARRAY: ParameterType.PARAMETER_STRING_ARRAY,
    Kind.INTEGER_ARRAY: ParameterType.PARAMETER_INTEGER_ARRAY,
}


class ConfigError(Exception):
    """A parameters file is unusable (one line)."""


def point_topic(carrier_id: str) -> str:
    """Relative topic of a carrier's decision points (``<carrier_id>/decision_point``)."""
    return f"{carrier_id}/{DECISION_POINT}"


def command_topic(carrier_id: str, name: str = DEPLOY_COMMAND) -> str:
    """Relative topic of a carrier's deploy commands (``<carrier_id>/deploy_command``, or another
    `name` under the carrier's namespace)."""
    return f"{carrier_id}/{name}"


def one_line(exc: BaseException) -> str:
    """An exception's text on one line, at most 300 characters (rclpy messages span lines)."""
    return " ".join(str(exc).split())[:300]


def reliable_qos(depth: int, *, transient_local: bool) -> QoSProfile:
    """Reliable keep-last QoS of `depth`; transient-local (late joiners get history) or volatile."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=int(depth),
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if transient_local else DurabilityPolicy.VOLATILE,
    )


def qos_points(num_stages: int, carriers: int = 1, *, keep_all: bool = False) -> QoSProfile:
    """Decision points: reliable, volatile, keep-last deep enough for a whole mission of every carrier
    (4 x carriers x stages, at least 1000, at most 100000). With `keep_all` (the planner's
    subscriptions) the reader keeps every sample: when a junk flood outruns the planner, DDS flow
    control holds the writers back instead of the reader dropping queued points, real ones included."""
    depth = min(100_000, max(1000, 4 * int(carriers) * int(num_stages)))
    qos = reliable_qos(depth, transient_local=False)
    if keep_all:
        qos.history = HistoryPolicy.KEEP_ALL
    return qos


def qos_commands(num_stages: int) -> QoSProfile:
    """Deploy commands: reliable, transient-local (late joiners get the mission's), depth >= stages."""
    return reliable_qos(max(100, 2 * int(num_stages)), transient_local=True)


def qos_fleet(carriers: int) -> QoSProfile:
    """FleetState: best-effort, volatile, keep-last (a few messages per teammate): a lost message is
    superseded by the sender's next one, so nothing is re-sent or kept for late joiners."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=max(10, 4 * int(carriers)),
        reliability=ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.VOLATILE,
    )


def latched_qos(depth: int = 1) -> QoSProfile:
    """Status-like topics: reliable, transient-local, keep-last `depth` (late subscribers get it)."""
    return reliable_qos(depth, transient_local=True)


# --------------------------------------------------------------------------- bring-up

WAIT_LOG_PERIOD = 10.0  # seconds between the "waiting for ..." lines of a node waiting at bring-up


class SubscriberWait:
    """Bring-up of a node whose first messages must not go to nobody: wait until every one of
    `publishers` has a subscriber, at most `limit` seconds (node clock) from `start`, saying so
    every WAIT_LOG_PERIOD seconds through `say` (``waiting for <what>: no subscriber on ... yet``)."""

    def __init__(
        self, publishers: Iterable[Publisher], limit: float, start: float, what: str, parameter: str
    ) -> None:
        self.publishers = list(publishers)
        self.limit, self.start, self.what, self.parameter = float(limit), float(start), what, parameter
        self._next_line = 0.0  # waited seconds at which the next line is due
        self.said = False  # a "waiting" line went out

    def missing(self) -> list[str]:
        """The topics that have no subscriber yet."""
        return [p.topic_name for p in self.publishers if p.get_subscription_count() == 0]

    def check(self, now: float, say: Callable[[str], object]) -> str:
        """ "ready" (every topic has a subscriber), "waiting" or "timeout" (`limit` passed first)."""
        missing = self.missing()
        if not missing:
            return "ready"
        waited = now - self.start
        if waited >= self.limit:
            return "timeout"
        if waited >= self._next_line:
            self._next_line += WAIT_LOG_PERIOD
            self.said = True
            say(
                f"waiting for {self.what}: no subscriber on {', '.join(missing)} yet "
                f"({waited:.0f}s of {self.parameter} {self.limit:g}s)"
            )
        return "waiting"


# --------------------------------------------------------------------------- parameters


def descriptor(spec: ParameterSpec) -> ParameterDescriptor:
    """The typed ROS descriptor of `spec` (what ``ros2 param describe`` shows)."""
    d = ParameterDescriptor(
        name=spec.name,
        type=_ROS_TYPES[spec.kind],
        description=spec.description,
        additional_constraints=spec.constraint(),
        read_only=spec.read_only,
    )
    lo, hi = spec.minimum, spec.maximum
    if lo is not None or hi is not None:
        if spec.kind is Kind.INTEGER:
            d.integer_range = [
                IntegerRange(
                    from_value=int(lo if lo is not None else -_INT_MAX),
                    to_value=int(hi if hi is not None else _INT_MAX),
                    step=0,
                )
            ]
        elif spec.kind is Kind.DOUBLE:
            d.floating_point_range = [
                FloatingPointRange(
                    from_value=float(lo if lo is not None else -_FLOAT_MAX),
                    to_value=float(hi if hi is not None else _FLOAT_MAX),
                    step=0.0,
                )
            ]
    return d


class RosArgs(TypedDict, total=False):
    """The rclpy Node arguments a node class passes on (tests: context=..., namespace=...)."""

    context: Context | None
    namespace: str | None
    parameter_overrides: Sequence[Parameter] | None
    cli_args: list[str] | None


class NodeInit(TypedDict):
    """What the node classes give rclpy's Node.__init__ after their name."""

    context: Context | None
    namespace: str | None
    parameter_overrides: list[Parameter]
    cli_args: list[str] | None
    allow_undeclared_parameters: bool
    automatically_declare_parameters_from_overrides: bool


def node_init(overrides: Mapping[str, Value] | None, ros: RosArgs) -> NodeInit:
    """Node.__init__ arguments: `ros`, with `overrides` (parameters given without ROS args)
    appended to the parameter overrides; every parameter must be declared."""
    given = [Parameter(k, value=v) for k, v in (overrides or {}).items()]
    return NodeInit(
        context=ros.get("context"),
        namespace=ros.get("namespace"),
        parameter_overrides=[*(ros.get("parameter_overrides") or []), *given],
        cli_args=ros.get("cli_args"),
        allow_undeclared_parameters=False,
        automatically_declare_parameters_from_overrides=False,
    )


def declare(node: Node, specs: Sequence[ParameterSpec], strict: Iterable[str] = ()) -> dict[str, Value]:
    """Declare every spec on `node` with its typed descriptor; {name: checked value}.

    Overrides are checked against the schema first (one-line ParameterError naming the parameter;
    an int given for a double or an integer array is converted). Unknown override names in
    `strict` raise ParameterError; the other unknown names are logged as one warning.
    """
    known = {s.name for s in specs} | {"use_sim_time"}
    given: dict[str, Parameter] = dict(node._parameter_overrides)  # rclpy keeps no public view
    unknown = sorted(set(given) - known)
    strict_unknown = [n for n in unknown if n in set(strict)]
    if strict_unknown:
        raise fail(strict_unknown[0], f"unknown parameter (known: {', '.join(s.name for s in specs)})")
    if unknown:
        node.get_logger().warning(f"ignoring parameters this node does not have: {', '.join(unknown)}")
    values: dict[str, Value] = {}
    for spec in specs:
        override = given.get(spec.name)
        if override is not None and override.type_ != Parameter.Type.NOT_SET:
            value = spec.check(override.value)
            node._parameter_overrides[spec.name] = Parameter(spec.name, value=value)
        default = spec.check(spec.default)
        # rclpy cannot type an empty list: declare by type (the override applies, else unset)
        initial = Parameter.Type(_ROS_TYPES[spec.kind]) if default == [] else default
        value = node.declare_parameter(spec.name, initial, descriptor(spec)).value
        values[spec.name] = default if value is None else spec.check(value)
    return values


# --------------------------------------------------------------------------- params files


def _read_yaml(path: Path) -> object:
    """A params file through the bounded reader (regular file, size, depth and alias limits)."""
    try:
        return load_yaml(read_text(path, "params file"), f"params file {path}")
    except FileError as exc:
        raise ConfigError(str(exc)) from None


def section_keys(node_name: str, namespace: str = "/") -> set[str]:
    """The keys of a params file that address this node, as rcl matches them: ``/**/name`` (any
    namespace) and its fully qualified name with or without the leading slash (``/ns/name``,
    ``ns/name``). A bare ``name`` is ``/name``: the node in the root namespace only."""
    qualified = ("/" + namespace.strip("/") if namespace.strip("/") else "") + f"/{node_name}"
    return {f"/**/{node_name}", qualified, qualified.lstrip("/")}


def params_sections(
    path: str | Path, node_name: str, namespace: str = "/", *, require: bool = True
) -> tuple[dict[str, Value], dict[str, Value]]:
    """(``/**`` parameters, the node's own parameters) of a ROS 2 params file.

    The node's own section is keyed as `section_keys` says (``/**/name`` in any namespace)::

        /**/deploy_planner:
          ros__parameters:
            carrier_ids: [c0, c1]

    `require`: a file with neither section is a ConfigError (a file given to this node only).
    """
    path = Path(path)
    data = _read_yaml(path)
    if data is None:
        return {}, {}
    if not isinstance(data, dict):
        raise ConfigError(f"params file {path}: expected a mapping of node names")
    keys = section_keys(node_name, namespace)
    wildcard: dict[str, Value] = {}
    own: dict[str, Value] = {}
    found = False
    for key, section in data.items():
        key = str(key)
        is_wild = key in ("/**", "**")
        if not (is_wild or key in keys):
            continue
        found = True
        params = section.get("ros__parameters", {}) if isinstance(section, dict) else None
        if not isinstance(params, dict | None):
            params = None
        if params is None:
            raise ConfigError(f"params file {path}: '{key}' must hold a 'ros__parameters' mapping")
        (wildcard if is_wild else own).update(params)
    if require and not found:
        here = f"/{namespace.strip('/')}/{node_name}" if namespace.strip("/") else node_name
        raise ConfigError(f"params file {path}: no '/**/{node_name}:' or '{here}:' section (ros__parameters)")
    return wildcard, own


def load_params_file(path: str | Path, node_name: str = "deploy_planner") -> dict[str, Value]:
    """Parameters for `node_name` from a ROS 2 params file (``/**`` entries first, then the node's)."""
    wildcard, own = params_sections(path, node_name)
    return {**wildcard, **own}


def _ros_args(argv: Sequence[str]) -> list[list[str]]:
    """The ``--ros-args`` sections of `argv` (each up to ``--`` or the next section)."""
    sections: list[list[str]] = []
    current: list[str] | None = None
    for arg in argv:
        if arg == "--ros-args":
            current = []
            sections.append(current)
        elif arg == "--":
            current = None
        elif current is not None:
            current.append(arg)
    return sections


def ros_params_files(argv: Sequence[str]) -> list[str]:
    """The ``--params-file`` paths inside ``--ros-args`` sections of `argv`."""
    out: list[str] = []
    for args in _ros_args(argv):
        out += [args[i + 1] for i, a in enumerate(args[:-1]) if a == "--params-file"]
    return out


def ros_namespace(argv: Sequence[str]) -> str:
    """The namespace ``-r __ns:=/x`` (or ``--remap``) in `argv` gives the node, "/" without one."""
    namespace = "/"
    for args in _ros_args(argv):
        for flag, value in itertools.pairwise(args):
            if flag in ("-r", "--remap") and value.startswith("__ns:="):
                namespace = value.removeprefix("__ns:=")
    return namespace


def own_unknown(
    paths: Iterable[str], node_name: str, specs: Sequence[ParameterSpec], namespace: str = "/"
) -> str | None:
    """The first parameter name in a section of `paths` addressing this node that it does not have."""
    known = {s.name for s in specs} | {"use_sim_time"}
    for path in paths:
        _wildcard, own = params_sections(path, node_name, namespace, require=False)
        for name in own:
            if name not in known:
                return f"parameter '{name}': unknown parameter in {path} (known: {', '.join(sorted(known))})"
    return None


def unreached_section(paths: Iterable[str], node_name: str, namespace: str = "/") -> str | None:
    """A ``--ros-args`` params file that holds a section keyed by the node's bare name but none that
    reaches it in its namespace: rcl reads ``name:`` as ``/name`` and would skip it without a word."""
    if not namespace.strip("/"):
        return None
    here = f"/{namespace.strip('/')}/{node_name}"
    for path in paths:
        data = _read_yaml(Path(path))
        if not isinstance(data, dict):
            continue
        keys = {str(k) for k in data}
        bare = keys & {node_name, f"/{node_name}"}
        if bare and not keys & section_keys(node_name, namespace):
            return (
                f"params file {path}: section '{min(bare)}' is /{node_name} and does not reach {here}; "
                f"key it '/**/{node_name}:' (any namespace) or '{here}:'"
            )
    return None


N = TypeVar("N", bound=Node)


def run_node(
    name: str,
    argv: Sequence[str] | None,
    parser: argparse.ArgumentParser,
    specs: Sequence[ParameterSpec],
    make_node: Callable[[dict[str, Value], set[str]], N],
    user_errors: tuple[type[Exception], ...],
    spin: Callable[[N], int],
    interrupted: int = 0,
    from_args: Callable[[argparse.Namespace], dict[str, Value]] | None = None,
) -> int:
    """A node's console script: parse, read params files, init rclpy, build, spin, shut down.

    `parser` has a ``--params-file`` option (plain params files, read here); `from_args` adds
    parameters given as other arguments. `make_node(values, strict)` builds the node (`strict`:
    the names from node-specific sections, which must be known). Every start-up failure (a bad
    params file or ROS argument, `user_errors` or any other exception from the node's
    constructor) is one ``<name>: error: ...`` line and exit 2; a Ctrl-C before the node is built
    is one ``<name>: interrupted during start-up`` line and exit 130. `spin(node)` runs the node
    and returns the exit status; Ctrl-C / external shutdown while it runs returns `interrupted`.
    The middleware teardown then has TEARDOWN_LIMIT seconds (`_teardown`): past them the process
    says so in one line and exits with that status.
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.utilities import remove_ros_args

    global _given_up
    argv = list(sys.argv if argv is None else argv)
    try:
        # the --ros-args params files through the bounded reader first: rcl never sees a hostile one
        files, namespace = ros_params_files(argv), ros_namespace(argv)
        problem = own_unknown(files, name, specs, namespace) or unreached_section(files, name, namespace)
        plain = remove_ros_args(args=argv)[1:]
    except ConfigError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # rcl's argument parser: a bad -p rule, a params file it cannot read
        print(f"{name}: error: ROS arguments: {ros_error(exc)}", file=sys.stderr)
        return 2
    args = parser.parse_args(plain)
    try:
        namespace = ros_namespace(argv)
        values, strict = plain_overrides(args.params_file, name, namespace)
        values.update(from_args(args) if from_args else {})
    except ConfigError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    if problem:
        print(f"{name}: error: {problem}", file=sys.stderr)
        return 2
    from marsupial_deploy_ros.nodes import console

    try:
        rclpy.init(args=argv)
    except Exception as exc:  # e.g. an unparsable --ros-args params file
        print(f"{name}: error: ROS arguments: {ros_error(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        shutdown_quietly()
        return console.say_interrupted(name)
    if console.interrupted():  # a Ctrl-C before rclpy took over the signal that Python swallowed
        shutdown_quietly()
        return console.say_interrupted(name)
    built: list[Node] = []  # the node once its constructor returned
    status, failure = 1, None  # 1: an exception on its way out (Python's own status for it)
    _given_up = []
    try:
        status = _build_and_spin(name, values, strict, make_node, user_errors, spin, built)
    except (KeyboardInterrupt, ExternalShutdownException):
        status = interrupted if built else console.say_interrupted(name)
    except BaseException as exc:
        failure = exc
        raise
    finally:
        console.stop_raising()  # a Ctrl-C while shutting down is recorded; the shutdown completes
        nodes, _given_up = [*(_given_up or []), *built], None
        _teardown(name, nodes, status, failure)
    return status


def _build_and_spin(
    name: str,
    values: dict[str, Value],
    strict: set[str],
    make_node: Callable[[dict[str, Value], set[str]], N],
    user_errors: tuple[type[Exception], ...],
    spin: Callable[[N], int],
    built: list[Node],
) -> int:
    """run_node's life of the node: build it (a failure is one line and 2), spin it (its status)."""
    import rclpy

    from marsupial_deploy_ros.nodes import console

    try:
        node = make_node(values, strict)
    except (ParameterError, *user_errors) as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # rclpy parameter errors (e.g. wrong override type): one line
        if not rclpy.ok():  # a Ctrl-C during construction shut the context down under it
            return console.say_interrupted(name)
        print(f"{name}: error: {type(exc).__name__}: {one_line(exc)}", file=sys.stderr)
        return 2
    built.append(node)
    return spin(node)


# Seconds the middleware teardown (destroy_node, rclpy shutdown) of a console script may take
# before the process ends without it: far above the well under a second it takes, also on a loaded
# 2-core machine with hundreds of publishers, and short enough for launch and CI to go on.
TEARDOWN_LIMIT = 10.0

# Inside run_node: the nodes whose constructors failed after rcl created them (`give_up`).
_given_up: list[Node] | None = None


def give_up(node: Node) -> None:
    """Destroy a node whose constructor fails: at once, or inside a console script (run_node)
    in its bounded teardown, after the error line."""
    if _given_up is None:
        node.destroy_node()
    else:
        _given_up.append(node)


def _teardown(name: str, nodes: Sequence[Node], status: int, failure: BaseException | None) -> None:
    """Close the nodes' outputs (``close_outputs()``, where a node has it), flush stdout and stderr,
    then destroy the nodes and shut rclpy down within TEARDOWN_LIMIT seconds; past that, one
    ``<name>: warning: ...`` line (after `failure`'s traceback, as Python would print it) and the
    process exits with `status`."""
    import traceback

    import rclpy

    from marsupial_deploy_ros.nodes.watchdog import TeardownWatchdog

    for node in nodes:
        close = getattr(node, "close_outputs", None)
        if close is not None:
            close()
    code = 1 if failure is not None else status
    text = "".join(traceback.format_exception(failure)) if failure is not None else ""
    text += (
        f"{name}: warning: the middleware did not shut down within {TEARDOWN_LIMIT:g} s; "
        f"exiting with the node's status {code}\n"
    )
    for stream in (sys.stdout, sys.stderr):
        if stream is not None:
            stream.flush()
    watchdog = TeardownWatchdog(text, code, TEARDOWN_LIMIT)
    try:
        for node in nodes:
            node.destroy_node()
        if rclpy.ok():
            shutdown_quietly()
    finally:
        watchdog.cancel()


def shutdown_quietly() -> None:
    """``rclpy.try_shutdown()``, where rclpy's own Ctrl-C handler may be shutting the context down at
    the same moment: its "rcl_shutdown already called" is no error once the context is down."""
    import rclpy

    try:
        rclpy.try_shutdown()
    except Exception:
        if rclpy.ok():
            raise


def ros_error(exc: BaseException) -> str:
    """rcl's error text on one line, without its source locations (``, at /path/file.c:123``)."""
    import re

    text = re.sub(r",? at [^ ,]+\.c:\d+", "", " ".join(str(exc).split()))
    if "overlaps:=" in text:
        text += """ (overlaps is a string: -p 'overlaps:="[[[c0, 3], [c1, 4]]]"')"""
    return text[:400]


def params_parser(name: str, description: str) -> argparse.ArgumentParser:
    """The console script's parser: ``--params-file FILE`` (repeatable) without ``--ros-args``."""
    parser = argparse.ArgumentParser(prog=name, description=description)
    parser.add_argument(
        "--params-file",
        action="append",
        default=[],
        help="ROS 2 params file (also accepted without --ros-args); may repeat",
    )
    return parser


def plain_overrides(
    paths: Iterable[str], node_name: str, namespace: str = "/"
) -> tuple[dict[str, Value], set[str]]:
    """(parameters of every plain ``--params-file`` in order, later files winning; the names from
    node-specific sections, which must all be known)."""
    merged: dict[str, Value] = {}
    own_names: set[str] = set()
    for path in paths:
        wildcard, own = params_sections(path, node_name, namespace)
        merged.update(wildcard)
        merged.update(own)
        own_names |= set(own)
    return merged, own_names
