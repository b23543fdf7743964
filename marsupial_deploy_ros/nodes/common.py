"""What the nodes share: topic names, QoS, typed parameter declaration, params files, start-up.

Topic names are relative (``<carrier_id>/decision_point``), so ``__ns`` and remaps move them;
``/diagnostics``, ``/clock`` and the fleet topic (``/fleet/state``) are absolute. Parameters come
from one schema (mission.parameters.ParameterSpec) and are declared with typed, ranged,
read-only-unless-tunable ROS descriptors. An unknown parameter name that reaches the node through
ROS (a shared section such as ``/**:`` or ``/ns/*:``, ``-p``) is a warning; one in the node's own
section of a params file (a key naming it: ``/**/<node>:``, ``/*/<node>:``, its full name) is an
error. Params-file keys are matched as rcl matches them (`key_matches`).
"""

from __future__ import annotations

import argparse
import itertools
import re
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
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
# A ROS topic name: tokens of letters, digits and underscores (not starting with a digit), '/' apart.
_TOPIC = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")


def is_topic_name(text: str, relative: bool = False) -> bool:
    """Whether `text` is a topic name the nodes take (tokens as above, '/' apart; one leading '/'
    too unless `relative`): the one rule, checked before rclpy would raise InvalidTopicName."""
    return bool(_TOPIC.fullmatch(text if relative else text.removeprefix("/")))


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


# A token of a node name or namespace; a params-file key's token may also be "*" or "**".
_NAME_TOKEN = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_PARAMS_KEY = "ros__parameters"  # rcl takes any key that starts with it for this one


@dataclass(frozen=True)
class Section:
    """One ``ros__parameters`` mapping of a params file: `key` is its node name as rcl records it
    (nested name levels joined with ``/``), `params` its parameters (nested mappings as dotted names)."""

    key: str
    params: dict[str, Value]


def node_name_tokens(key: str) -> list[str] | None:
    """The tokens of a params-file node key (one leading ``/`` optional): names, ``*`` and ``**``
    whole tokens; None for a key rcl refuses (an empty token, ``deploy_*``, other characters)."""
    tokens = key.removeprefix("/").split("/")
    ok = all(t in ("*", "**") or _NAME_TOKEN.fullmatch(t) for t in tokens)
    return tokens if ok else None


def key_matches(key: str, node_name: str, namespace: str = "/") -> bool:
    """True when rcl applies a params-file section keyed `key` to the node `node_name` in
    `namespace`: the key (a leading ``/`` added) matches the node's whole fully qualified name,
    token by token, ``*`` standing for exactly one token and ``**`` for any number, none included
    (``/**``, ``/**/name``, ``/*/name``, ``/ns/*``, ``/ns/**``, ``name`` = ``/name``)."""
    tokens = node_name_tokens(key)
    if tokens is None:
        return False
    names = [*namespace.strip("/").split("/"), node_name] if namespace.strip("/") else [node_name]
    reached = {0}  # how many of `names` the tokens so far can cover
    for token in tokens:
        if token == "**":
            reached = set(range(min(reached), len(names) + 1)) if reached else set()
        else:
            reached = {i + 1 for i in reached if i < len(names) and token in ("*", names[i])}
    return len(names) in reached


def names_the_node(key: str) -> bool:
    """A key whose last token is a node name (not ``*`` / ``**``): a section that reaches a node
    this way is that node's own (its unknown names are errors); the others are shared."""
    tokens = node_name_tokens(key)
    return tokens is not None and tokens[-1] not in ("*", "**")


def _flat(params: Mapping[object, object], prefix: str = "") -> dict[str, Value]:
    """A ``ros__parameters`` mapping with its nested mappings as dotted names, as rcl reads them."""
    out: dict[str, Value] = {}
    for name, value in params.items():
        full = f"{prefix}{name}"
        if isinstance(value, dict):
            out.update(_flat(value, f"{full}."))
        else:
            out[full] = value
    return out


def file_sections(path: str | Path) -> list[Section]:
    """Every ``ros__parameters`` mapping of a params file, in file order, with rcl's node-name
    keys: nested name levels (``fleet: {deploy_planner: {ros__parameters: ...}}`` is
    ``fleet/deploy_planner``). A layout or key rcl refuses is a ConfigError naming the key."""
    path = Path(path)
    data = _read_yaml(path)
    if data is None:
        return []
    if not isinstance(data, dict):
        raise ConfigError(f"params file {path}: expected a mapping of node names")
    out: list[Section] = []

    def walk(level: dict[object, object], prefix: str) -> None:
        for name, value in level.items():
            name = str(name)
            if name.startswith(_PARAMS_KEY):
                if not prefix:
                    raise ConfigError(f"params file {path}: '{name}' without a node name above it")
                if not isinstance(value, dict):
                    raise ConfigError(f"params file {path}: '{prefix}' {_PARAMS_KEY} must be a mapping")
                if node_name_tokens(prefix) is None:
                    raise ConfigError(
                        f"params file {path}: '{prefix}' is not a node name (tokens of letters, digits "
                        "and '_' not starting with a digit, or '*' or '**', '/' apart)"
                    )
                out.append(Section(prefix, _flat(value)))
                continue
            key = f"{prefix}/{name}" if prefix else name
            if not isinstance(value, dict):
                raise ConfigError(f"params file {path}: '{key}' must hold a '{_PARAMS_KEY}' mapping")
            walk(value, key)

    walk(data, "")
    return out


def node_fqn(node_name: str, namespace: str = "/") -> str:
    """The fully qualified name of `node_name` in `namespace` (``/name``, ``/ns/name``)."""
    return f"/{namespace.strip('/')}/{node_name}" if namespace.strip("/") else f"/{node_name}"


def _no_section(path: Path, node_name: str, namespace: str) -> ConfigError:
    here = node_fqn(node_name, namespace) if namespace.strip("/") else node_name
    return ConfigError(f"params file {path}: no '/**/{node_name}:' or '{here}:' section (ros__parameters)")


def params_sections(
    path: str | Path, node_name: str, namespace: str = "/", *, require: bool = True
) -> tuple[dict[str, Value], dict[str, Value]]:
    """(shared parameters, the node's own parameters) of a ROS 2 params file, each merged in file
    order from the sections rcl applies to the node (`key_matches`); own are the sections whose
    key names the node (`names_the_node`: ``/**/name``, ``/ns/name``, ``/*/name``), shared the
    others (``/**``, ``/ns/*``)::

        /**/deploy_planner:
          ros__parameters:
            carrier_ids: [c0, c1]

    `require`: a file with no section for the node is a ConfigError (a file given to this node only).
    """
    shared: dict[str, Value] = {}
    own: dict[str, Value] = {}
    found = False
    for section in file_sections(path):
        if key_matches(section.key, node_name, namespace):
            found = True
            (own if names_the_node(section.key) else shared).update(section.params)
    if require and not found:
        raise _no_section(Path(path), node_name, namespace)
    return shared, own


def load_params_file(path: str | Path, node_name: str = "deploy_planner") -> dict[str, Value]:
    """Parameters for `node_name` (root namespace) from a ROS 2 params file, as rcl merges them."""
    values, _own = plain_overrides([str(path)], node_name)
    return values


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
    """The first parameter name in a section of `paths` that is this node's own (see
    `params_sections`) and that the node does not have."""
    known = {s.name for s in specs} | {"use_sim_time"}
    for path in paths:
        _shared, own = params_sections(path, node_name, namespace, require=False)
        for name in own:
            if name not in known:
                return f"parameter '{name}': unknown parameter in {path} (known: {', '.join(sorted(known))})"
    return None


def unreached_section(paths: Iterable[str], node_name: str, namespace: str = "/") -> str | None:
    """A ``--ros-args`` params file that holds a section keyed by the node's bare name but none of
    its own that reaches it in its namespace: rcl reads ``name:`` as ``/name`` and would skip it
    without a word."""
    if not namespace.strip("/"):
        return None
    here = node_fqn(node_name, namespace)
    for path in paths:
        keys = [s.key for s in file_sections(path)]
        bare = [k for k in keys if k in (node_name, f"/{node_name}")]
        reached = any(names_the_node(k) and key_matches(k, node_name, namespace) for k in keys)
        if bare and not reached:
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
# before the process ends without it: many times what a normal teardown takes on a loaded machine
# (a node with hundreds of publishers included), short enough for launch and CI to go on.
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
    """(parameters of every plain ``--params-file`` as rcl merges its ``--params-file`` files; the
    names from the node's own sections, which must all be known).

    As rcl does: a section key seen again (in a later file, or by nesting) updates that key's
    parameters where the key first appeared; then the sections that reach the node apply in that
    order, a later one overriding an earlier one. Each file must hold a section for the node."""
    by_key: dict[str, dict[str, Value]] = {}
    for path in paths:
        sections = file_sections(path)
        if not any(key_matches(s.key, node_name, namespace) for s in sections):
            raise _no_section(Path(path), node_name, namespace)
        for section in sections:
            by_key.setdefault(section.key, {}).update(section.params)
    merged: dict[str, Value] = {}
    own_names: set[str] = set()
    for key, params in by_key.items():
        if key_matches(key, node_name, namespace):
            merged.update(params)
            if names_the_node(key):
                own_names |= set(params)
    return merged, own_names
