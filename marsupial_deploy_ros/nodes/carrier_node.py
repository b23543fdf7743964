"""What a carrier's on-robot nodes share: namespace = carrier id, the lifecycle start, the console script.

`CarrierNode` is a LifecycleNode declared from its class's `PARAMETERS` (the one schema), whose
carrier id is the `carrier_id` parameter or else its namespace, that checks its configuration in
`check()` at construction and configures and activates itself with `autostart` (a failed
configure raises the reason: the console script prints it as one line and exits 2). `console`
is the console script of such a node.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any, ClassVar, Unpack

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn

from marsupial_deploy_ros.mission.config import check_carrier_id
from marsupial_deploy_ros.mission.parameters import Kind, ParameterError, ParameterSpec, Value
from marsupial_deploy_ros.nodes.common import RosArgs, declare, give_up, node_init, params_parser, run_node

# The parameters every CarrierNode has, last in each node's PARAMETERS: its /diagnostics period and
# its lifecycle start.
CARRIER_NODE_PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec(
        "diagnostics_period",
        1.0,
        Kind.DOUBLE,
        "seconds between /diagnostics status messages",
        0.0,
        3600.0,
        True,
    ),
    ParameterSpec(
        "autostart", True, Kind.BOOL, "configure and activate at start-up (else wait for lifecycle)"
    ),
)


class CarrierNode(LifecycleNode):
    """A carrier's lifecycle node (see the module docstring); subclasses set NODE_NAME, PARAMETERS."""

    NODE_NAME: ClassVar[str]
    PARAMETERS: ClassVar[tuple[ParameterSpec, ...]]

    def __init__(
        self,
        overrides: Mapping[str, Value] | None = None,
        *,
        strict: Iterable[str] | None = None,
        **ros: Unpack[RosArgs],
    ) -> None:
        super().__init__(self.NODE_NAME, **node_init(overrides, ros))
        self.values: dict[str, Any] = declare(
            self, self.PARAMETERS, set(overrides or {}) if strict is None else strict
        )
        ns = self.get_namespace().strip("/")
        self.carrier_id = str(self.values["carrier_id"]) or ns.replace("/", "_")
        if not self.carrier_id:
            raise ParameterError("parameter 'carrier_id': empty and the node has no namespace")
        check_carrier_id(self.carrier_id, "carrier_id")  # the carrier_ids rule (was: any text, paths too)
        self._active = False
        self._configured = False
        self.error: Exception | None = None  # why the last configure failed
        self.check()
        self._diag = self.create_publisher(DiagnosticArray, "/diagnostics", 100)
        if self.values["autostart"]:
            if self.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                error = self.error
                give_up(self)
                raise error or ParameterError("configure failed")
            self.trigger_activate()

    def check(self) -> None:
        """Validate the configuration at construction (raise MissionError / SubtError naming it)."""

    def failed(self, exc: Exception) -> TransitionCallbackReturn:
        """on_configure's failure: keep the reason (autostart raises it), else log it."""
        self.error = exc
        if not self.values["autostart"]:
            self.get_logger().error(f"configure failed: {exc}")
        return TransitionCallbackReturn.FAILURE

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = True
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._active = False
        return super().on_deactivate(state)

    def publish_status(self, warn: bool, message: str, values: Mapping[str, object]) -> None:
        """One DiagnosticStatus for this carrier on /diagnostics."""
        if not self._configured:
            return
        s = DiagnosticStatus()
        s.name = f"{self.NODE_NAME}: {self.carrier_id}"
        s.hardware_id = self.carrier_id
        s.level = DiagnosticStatus.WARN if warn else DiagnosticStatus.OK
        s.message = message
        s.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        array.status = [s]
        self._diag.publish(array)


def _spin(node: CarrierNode) -> int:
    import rclpy

    rclpy.spin(node)
    return 0


def console(
    node_class: type[CarrierNode],
    argv: Sequence[str] | None,
    description: str,
    user_errors: tuple[type[Exception], ...],
) -> int:
    """A carrier node's console script: exit 0 on shutdown, 2 (one line) on a bad parameter."""
    return run_node(
        node_class.NODE_NAME,
        argv,
        params_parser(node_class.NODE_NAME, description),
        node_class.PARAMETERS,
        lambda values, strict: node_class(values, strict=strict),
        user_errors,
        _spin,
    )
