"""passenger_release: a carrier's deploy commands -> its named passengers actually leaving.

Runs in the carrier's namespace; topic names are relative:

=======================  =============================  ============================================
name                     type                           role
=======================  =============================  ============================================
``deploy_command``       DeployCommand                  the planner's commands (transient-local)
``<passenger>/detach``   std_msgs/Empty (published)     release by topic (SubT testbed convention;
                                                        pattern `release_topic`, '' = none)
``<passenger>/release``  std_srvs/Trigger (called)      release by service (pattern
                                                        `release_service`, '' = none)
``~/confirm``            std_srvs/SetBool (served)      operator's answer (`require_confirmation`)
``passengers_aboard``    std_msgs/UInt32MultiArray      [passengers aboard, stages handled]
                                                        (transient-local; frontier_value_source
                                                        reports it in its decision points)
=======================  =============================  ============================================

The bookkeeping is `mission.release.ReleaseBook` (once per stage, passengers in order, retries
until `release_deadline`, confirmation with `on_no_answer`). A topic attempt succeeds when the
detach topic has a subscriber; a service attempt when the service answers success=true. With both
configured, both must succeed. A LifecycleNode (`autostart` configures and activates it).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

from marsupial_deploy_msgs.msg import DeployCommand
from rclpy.lifecycle import LifecycleState, TransitionCallbackReturn
from std_msgs.msg import Empty, MultiArrayDimension, UInt32MultiArray
from std_srvs.srv import SetBool, Trigger

from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.mission.parameters import Kind, ParameterSpec
from marsupial_deploy_ros.mission.release import OnNoAnswer, Release, ReleaseBook, ReleaseSettings
from marsupial_deploy_ros.nodes.carrier_node import CARRIER_NODE_PARAMETERS, CarrierNode, console
from marsupial_deploy_ros.nodes.common import (
    one_line,
    reliable_qos,
)
from marsupial_deploy_ros.planning.errors import brief

NODE_NAME = "passenger_release"

PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec(
        "carrier_id", "", Kind.STRING, "carrier whose commands are followed (default: the namespace)"
    ),
    ParameterSpec(
        "passengers", [], Kind.STRING_ARRAY, "passenger names in release order (non-empty, distinct)"
    ),
    ParameterSpec(
        "release_topic", "<passenger>/detach", Kind.STRING, "std_msgs/Empty topic pattern ('' = none)"
    ),
    ParameterSpec(
        "release_service",
        "",
        Kind.STRING,
        "std_srvs/Trigger service pattern, e.g. <passenger>/release ('' = none)",
    ),
    ParameterSpec(
        "require_confirmation", False, Kind.BOOL, "wait for the operator on ~/confirm before each release"
    ),
    ParameterSpec("confirm_deadline", 30.0, Kind.DOUBLE, "seconds to wait for the operator", 0.0, 1e6, True),
    ParameterSpec(
        "on_no_answer", "deploy", Kind.STRING, "without an answer in time", choices=("deploy", "skip")
    ),
    ParameterSpec("retry_period", 1.0, Kind.DOUBLE, "seconds between attempts", 0.0, 3600.0, True),
    ParameterSpec(
        "release_deadline", 10.0, Kind.DOUBLE, "seconds from a release's start to giving up", 0.0, 1e6, True
    ),
    ParameterSpec("tick_period", 0.05, Kind.DOUBLE, "seconds between deadline checks", 0.0, 60.0, True),
    *CARRIER_NODE_PARAMETERS,
)


def release_settings(v: dict[str, Any]) -> ReleaseSettings:
    """The release parameters (MissionError names a bad one)."""
    names = tuple(v["passengers"])
    if not names:
        raise MissionError("passengers: give the passenger names (e.g. -p passengers:=[d1, d2])")
    if not v["release_topic"] and not v["release_service"]:
        raise MissionError("release_topic/release_service: at least one must be set")
    for key in ("release_topic", "release_service"):
        if v[key] and "<passenger>" not in v[key]:
            raise MissionError(f"{key}: must contain <passenger>, got {brief(v[key])}")
    return ReleaseSettings(
        passengers=names,
        require_confirmation=bool(v["require_confirmation"]),
        confirm_deadline=float(v["confirm_deadline"]),
        on_no_answer=OnNoAnswer(v["on_no_answer"]),
        retry_period=float(v["retry_period"]),
        release_deadline=float(v["release_deadline"]),
    )


class PassengerRelease(CarrierNode):
    """passenger_release (see the module docstring)."""

    NODE_NAME = NODE_NAME
    PARAMETERS = PARAMETERS

    def check(self) -> None:
        self.settings = release_settings(self.values)  # a bad configuration fails at start-up

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        v = self.values
        self.book = ReleaseBook(self.settings)
        self._handled = 0  # leading stages with a command handled
        self._seen: set[int] = set()
        self._release_topics = {}
        self._release_clients = {}
        for name in self.settings.passengers:
            if v["release_topic"]:
                topic = v["release_topic"].replace("<passenger>", name)
                self._release_topics[name] = self.create_publisher(
                    Empty, topic, reliable_qos(10, transient_local=False)
                )
            if v["release_service"]:
                self._release_clients[name] = self.create_client(
                    Trigger, v["release_service"].replace("<passenger>", name)
                )
        self._pending: dict[int, dict[str, Any]] = {}  # stage -> attempt in flight
        self._aboard_pub = self.create_publisher(
            UInt32MultiArray, "passengers_aboard", reliable_qos(1, transient_local=True)
        )
        self.create_subscription(
            DeployCommand, "deploy_command", self._on_command, reliable_qos(1000, transient_local=True)
        )
        self.create_service(SetBool, "~/confirm", self._on_confirm)
        self.create_timer(v["tick_period"], self._on_tick)
        self.create_timer(v["diagnostics_period"], self._publish_status)
        self._configured = True
        self._publish_aboard()
        self.get_logger().info(
            f"{self.carrier_id}: {len(self.settings.passengers)} passengers "
            f"({', '.join(self.settings.passengers)}); release by "
            + " and ".join(k for k in ("release_topic", "release_service") if v[k])
            + (" after operator confirmation" if self.settings.require_confirmation else "")
        )
        return TransitionCallbackReturn.SUCCESS

    # ------------------------------------------------------------------ inputs
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_command(self, msg: DeployCommand) -> None:
        if not self._active:
            return
        if msg.carrier_id != self.carrier_id:
            self.get_logger().warning(
                f"command for {brief(msg.carrier_id)} on {self.carrier_id}'s deploy_command; ignored"
            )
            return
        stage = int(msg.stage)
        rel = self.book.on_command(stage, bool(msg.deploy), self._now())
        self._seen.add(stage)
        while self._handled in self._seen:
            self._handled += 1
        if rel is not None and rel.passenger is not None:
            self.get_logger().info(f"stage {stage}: deploying {rel.passenger}")
        self._emit_events()
        self._on_tick()
        self._publish_aboard()

    def _on_confirm(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        ok, message = self.book.confirm(bool(request.data), self._now())
        response.success, response.message = ok, message
        self._emit_events()
        self._on_tick()
        self._publish_aboard()
        return response

    # ------------------------------------------------------------------ attempts
    def _on_tick(self) -> None:
        if not self._active:
            return
        before = self.book.remaining
        for rel in self.book.due(self._now()):
            self._attempt(rel)
        self._emit_events()
        if self.book.remaining != before:
            self._publish_aboard()

    def _attempt(self, rel: Release) -> None:
        """One attempt: publish on the detach topic and/or call the service."""
        name = rel.passenger
        assert name is not None
        now = self._now()
        ok, why = True, ""
        if name in self._release_topics:
            pub = self._release_topics[name]
            if pub.get_subscription_count() == 0:
                ok, why = False, f"no listener on {pub.topic_name}"
            else:
                pub.publish(Empty())
        if name in self._release_clients and ok:
            client = self._release_clients[name]
            if not client.service_is_ready():
                ok, why = False, f"service {client.srv_name} not available"
            else:
                future = client.call_async(Trigger.Request())
                future.add_done_callback(lambda f, stage=rel.stage: self._on_response(stage, f))
                return  # the result comes with the response
        self.book.attempt_result(rel.stage, ok, now, why)
        self._after_result()

    def _on_response(self, stage: int, future: Any) -> None:
        try:
            response = future.result()
            ok, why = bool(response.success), "" if response.success else f"service said: {response.message}"
        except Exception as exc:
            ok, why = False, f"service call failed: {one_line(exc)}"
        self.book.attempt_result(stage, ok, self._now(), why)
        self._after_result()

    def _after_result(self) -> None:
        self._emit_events()
        self._publish_aboard()

    # ------------------------------------------------------------------ output
    def _publish_aboard(self) -> None:
        msg = UInt32MultiArray()
        msg.layout.dim = [MultiArrayDimension(label="aboard,stages_handled", size=2, stride=2)]
        msg.data = [int(self.book.remaining), int(self._handled)]
        self._aboard_pub.publish(msg)

    def _emit_events(self) -> None:
        log = self.get_logger()
        for e in self.book.drain_events():
            line = f"{self.carrier_id} stage {e.stage} ({e.passenger or '-'}): {e.message}"
            if e.level == "info":
                log.info(line)
            elif e.level == "error":
                log.error(line)
            else:
                log.warning(line)

    def _publish_status(self) -> None:
        if not self._configured:
            return
        st = self.book.status()
        failed = [k for k, r in st["stages"].items() if r["phase"] in ("failed", "none_aboard")]
        aboard, released = ", ".join(st["aboard"]) or "none", ", ".join(st["released"]) or "none"
        values: dict[str, object] = {"aboard": st["aboard"], "released": st["released"]}
        for k, r in st["stages"].items():
            values[f"stage.{k}"] = f"{r['passenger']} {r['phase']} ({r['attempts']} attempts)"
        values["duplicates"] = st["duplicates"]
        self.publish_status(bool(failed), f"aboard {aboard}; released {released}", values)


def main(argv: Sequence[str] | None = None) -> int:
    """Console script passenger_release: exit 0 on shutdown, 2 on a bad parameter."""
    return console(
        PassengerRelease, argv, "Deploy commands -> passengers released (docs/on_robot.md).", (MissionError,)
    )


if __name__ == "__main__":
    sys.exit(main())
