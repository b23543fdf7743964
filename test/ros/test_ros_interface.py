"""The planner's ROS 2 interface as an integrator uses it, launch-free on rclpy executors:
lifecycle transitions through lifecycle_msgs services, set_parameters through the parameter
services, ~/reset_mission, ~/get_thresholds (equal to `marsupial-deploy thresholds`), late
subscribers to ~/mission_status and ~/markers, a `/**` params file, and simulated time."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand, MissionStatus
from marsupial_deploy_msgs.srv import GetThresholds
from ros_helpers import make_mission, mission_params, spin_until

from marsupial_deploy_ros.io.messages import DecisionPointRecord, fill_point
from marsupial_deploy_ros.nodes.common import latched_qos, qos_commands, qos_points
from marsupial_deploy_ros.nodes.decision_point_replay import DecisionPointReplay
from marsupial_deploy_ros.nodes.deploy_planner import DeployPlanner

CARRIERS = ("a", "b")


class Probe:
    """A test node: publishes points, collects commands and mission status, calls services."""

    def __init__(self, ctx, planner_name: str = "/deploy_planner") -> None:
        from rclpy.node import Node

        self.node = Node("probe", context=ctx)
        self.name = planner_name
        self.commands: list[DeployCommand] = []
        self.status: list[MissionStatus] = []
        self.pubs = {
            c: self.node.create_publisher(DecisionPoint, f"/{c}/decision_point", qos_points(4))
            for c in CARRIERS
        }
        for c in CARRIERS:
            self.node.create_subscription(
                DeployCommand, f"/{c}/deploy_command", self.commands.append, qos_commands(4)
            )
        self.node.create_subscription(
            MissionStatus, f"{planner_name}/mission_status", self.status.append, latched_qos()
        )

    def send(self, carrier: str, stage: int, value: float = 3.0, valid: bool = True) -> None:
        record = DecisionPointRecord(
            stamp_ns=0, carrier_id=carrier, stage=stage, valid=valid, value=value, position=(stage, 0.0, 0.0)
        )
        self.pubs[carrier].publish(fill_point(DecisionPoint(), record))

    def call(self, executor, srv_type, name: str, request, timeout: float = 20.0):
        client = self.node.create_client(srv_type, name)
        assert spin_until(executor, client.service_is_ready, timeout), f"{name} not available"
        future = client.call_async(request)
        assert spin_until(executor, future.done, timeout), f"{name} did not answer"
        self.node.destroy_client(client)
        return future.result()

    def stage_commands(self, stage: int) -> dict[str, DeployCommand]:
        return {c.carrier_id: c for c in self.commands if c.stage == stage}


@pytest.fixture
def rig(ros_context):
    """(executor, add(node)) on the test context; every node added is destroyed afterwards."""
    from rclpy.executors import SingleThreadedExecutor

    executor = SingleThreadedExecutor(context=ros_context)
    nodes = []

    def add(node):
        nodes.append(node)
        executor.add_node(node)
        return node

    try:
        yield executor, add
    finally:
        executor.shutdown()
        for node in reversed(nodes):
            node.destroy_node()


def change_state(probe: Probe, executor, transition: str) -> bool:
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState

    request = ChangeState.Request()
    request.transition = Transition(id=getattr(Transition, f"TRANSITION_{transition.upper()}"))
    return probe.call(executor, ChangeState, f"{probe.name}/change_state", request).success


def get_state(probe: Probe, executor) -> str:
    from lifecycle_msgs.srv import GetState

    return probe.call(executor, GetState, f"{probe.name}/get_state", GetState.Request()).current_state.label


def test_lifecycle_transitions_through_lifecycle_services(ros_context, rig, tmp_path):
    """autostart false: unconfigured -> configure -> inactive (points kept, no command) ->
    activate (the kept points decided) -> deactivate -> cleanup (journal kept aside) -> configure
    (mission 2, from stage 0)."""
    executor, add = rig
    journal = tmp_path / "planner.journal"
    planner = add(DeployPlanner(mission_params(autostart=False, journal=str(journal)), context=ros_context))
    probe = Probe(ros_context)
    add(probe.node)
    assert get_state(probe, executor) == "unconfigured"
    assert planner.coordinator is None and not journal.exists()

    assert change_state(probe, executor, "configure")
    assert get_state(probe, executor) == "inactive"
    assert journal.exists()
    assert spin_until(executor, lambda: all(p.get_subscription_count() > 0 for p in probe.pubs.values()), 10)
    probe.send("a", 0, 9.0)
    probe.send("b", 0, 1.0)
    assert spin_until(executor, lambda: len(planner._buffer) == 2, 30)  # both points arrived ...
    assert not planner.published and probe.commands == []  # ... inactive: kept, not decided
    assert spin_until(executor, lambda: probe.status and probe.status[-1].lifecycle_state == "inactive", 5)

    assert change_state(probe, executor, "activate")
    assert spin_until(executor, lambda: len(probe.stage_commands(0)) == 2, 10)
    assert planner.coordinator.stage == 1
    assert spin_until(executor, lambda: probe.status[-1].lifecycle_state == "active", 5)
    assert probe.status[-1].stage == 1

    assert change_state(probe, executor, "deactivate")
    probe.send("a", 1)
    probe.send("b", 1)
    assert spin_until(executor, lambda: len(planner._buffer) == 2, 30)  # both points arrived, kept
    assert not [c for c in planner.published if c.stage == 1] and probe.stage_commands(1) == {}

    assert change_state(probe, executor, "cleanup")
    assert get_state(probe, executor) == "unconfigured"
    kept = tmp_path / "planner.journal.1"
    assert kept.exists() and not journal.exists()
    assert '"stage":0' in kept.read_text()  # the first mission's decided stage is kept

    assert change_state(probe, executor, "configure")
    assert change_state(probe, executor, "activate")
    assert planner.mission == 2 and planner.coordinator.stage == 0
    assert spin_until(executor, lambda: probe.status[-1].mission == 2, 5)


def test_reset_mission_and_get_thresholds(ros_context, rig, tmp_path):
    """~/get_thresholds equals `marsupial-deploy thresholds` for the carrier's stage and
    passengers; ~/reset_mission starts a new mission and keeps the old journal."""
    from std_srvs.srv import Trigger

    from marsupial_deploy_ros.cli import main as cli_main

    executor, add = rig
    journal = tmp_path / "j.journal"
    planner = add(DeployPlanner(mission_params(journal=str(journal), num_stages=6), context=ros_context))
    probe = Probe(ros_context)
    add(probe.node)
    assert spin_until(executor, lambda: all(p.get_subscription_count() > 0 for p in probe.pubs.values()), 10)
    probe.send("a", 0, 50.0)  # far above any threshold: a deploys its only passenger
    probe.send("b", 0, 0.0)
    assert spin_until(executor, lambda: len(probe.stage_commands(0)) == 2, 10)
    assert probe.stage_commands(0)["a"].deploy and not probe.stage_commands(0)["b"].deploy

    def thresholds(carrier: str) -> GetThresholds.Response:
        return probe.call(
            executor,
            GetThresholds,
            "/deploy_planner/get_thresholds",
            GetThresholds.Request(carrier_id=carrier),
        )

    b = thresholds("b")
    assert b.success, b.message
    assert (b.stage, b.stages_remaining, b.passengers) == (1, 5, 2)
    out = tmp_path / "th.json"
    assert (
        cli_main(
            [
                "thresholds",
                "--prior",
                "poisson:lam=4",
                "--stages",
                "5",
                "--passengers",
                "2",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    cli = json.loads(out.read_text())
    table = np.array(b.table).reshape(b.stages_remaining, b.passengers)
    for i, k in enumerate(range(5, 0, -1)):
        expected = [(-math.inf if v is None else v) for v in cli["thresholds"][str(k)]]
        np.testing.assert_allclose(table[i], expected, rtol=1e-12)
    assert b.threshold == pytest.approx(cli["thresholds"]["5"][1], rel=1e-12)
    assert b.expected_reward == pytest.approx(cli["expected_value"], rel=1e-12)
    assert json.loads(b.prior)["family"] == "poisson"
    a = thresholds("a")
    assert a.success and a.passengers == 0 and a.threshold == math.inf
    unknown = thresholds("zz")
    assert not unknown.success and "zz" in unknown.message

    reset = probe.call(executor, Trigger, "/deploy_planner/reset_mission", Trigger.Request())
    assert reset.success, reset.message
    assert "mission 2" in reset.message and "j.journal.1" in reset.message
    assert (tmp_path / "j.journal.1").exists() and journal.exists()
    assert planner.coordinator.stage == 0 and planner.mission == 2
    assert thresholds("a").passengers == 1  # a new mission: a holds its passenger again
    assert spin_until(executor, lambda: probe.status[-1].mission == 2 and probe.status[-1].stage == 0, 5)


def test_set_parameters_rejects_read_only_and_out_of_range_applies_tunable(ros_context, rig):
    from rcl_interfaces.msg import ParameterType
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    executor, add = rig
    planner = add(DeployPlanner(mission_params(algorithm="rollout_ssap", iterations=20), context=ros_context))
    probe = Probe(ros_context)
    add(probe.node)
    client = AsyncParameterClient(probe.node, "/deploy_planner")
    assert spin_until(executor, lambda: client.services_are_ready(), 10)

    def set_one(name, value):
        future = client.set_parameters([Parameter(name, value=value)])
        assert spin_until(executor, future.done, 10)
        return future.result().results[0]

    described = client.describe_parameters(["num_stages", "stage_timeout", "algorithm"])
    assert spin_until(executor, described.done, 10)
    num_stages, stage_timeout, algorithm = described.result().descriptors
    assert num_stages.read_only and num_stages.type == ParameterType.PARAMETER_INTEGER
    assert not stage_timeout.read_only and stage_timeout.floating_point_range[0].from_value == 0.0
    assert algorithm.description and not algorithm.read_only

    result = set_one("num_stages", 7)
    assert not result.successful and "read-only" in result.reason
    result = set_one("stage_timeout", -1.0)
    assert not result.successful and planner.config.stage_timeout == 5.0
    result = set_one("stage_timeout", 0.0)  # the range is exclusive at 0: the schema refuses it
    assert not result.successful and "stage_timeout" in result.reason
    result = set_one("algorithm", "no_such_planner")
    assert not result.successful and "no_such_planner" in result.reason
    result = set_one("algorithm", "oracle")  # hindsight planners cannot run live
    assert not result.successful and "oracle" in result.reason
    result = set_one("iterations", "many")
    assert not result.successful
    assert planner.config.algorithm == "rollout_ssap"

    result = set_one("algorithm", "ssap")
    assert result.successful, result.reason
    result = set_one("stage_timeout", 2.5)
    assert result.successful, result.reason
    result = set_one("diagnostics_period", 0.3)
    assert result.successful, result.reason
    assert planner.config.stage_timeout == 2.5 and planner.options.diagnostics_period == 0.3
    assert planner.get_parameter("algorithm").value == "ssap"
    assert spin_until(executor, lambda: all(p.get_subscription_count() > 0 for p in probe.pubs.values()), 10)
    probe.send("a", 0)
    probe.send("b", 0)
    assert spin_until(executor, lambda: len(probe.stage_commands(0)) == 2, 10)
    assert {c.algorithm for c in probe.stage_commands(0).values()} == {"ssap"}  # from the next decision on
    assert spin_until(executor, lambda: probe.status[-1].algorithm == "ssap", 5)


def test_late_subscriber_gets_mission_status_and_every_marker(ros_context, rig, tmp_path):
    """After a whole mission, a new subscriber receives the final status and all markers."""
    from rclpy.node import Node
    from visualization_msgs.msg import MarkerArray

    executor, add = rig
    mission = make_mission(tmp_path)
    planner = add(
        DeployPlanner(
            {"scenario": str(mission["scenario"]), "algorithm": "ssap", "stage_timeout": 30.0},
            context=ros_context,
        )
    )
    replay = add(DecisionPointReplay({"bag": str(mission["bag"])}, context=ros_context))
    assert spin_until(executor, lambda: replay.done, 120)
    assert replay.exit_code == 0, replay.summary

    late = add(Node("late_viewer", context=ros_context))
    status: list[MissionStatus] = []
    markers: list[MarkerArray] = []
    late.create_subscription(MissionStatus, "/deploy_planner/mission_status", status.append, latched_qos())
    late.create_subscription(MarkerArray, "/deploy_planner/markers", markers.append, latched_qos())
    assert spin_until(executor, lambda: bool(status) and bool(markers), 10)
    last = status[-1]
    assert last.finished and last.stage == mission["stages"] and last.lifecycle_state == "active"
    deployed = planner.coordinator.deployments
    by_carrier = {c.carrier_id: c for c in last.carriers}
    for i, cid in enumerate(mission["carriers"]):
        assert list(by_carrier[cid].deployed_stages) == [int(j) for j in np.flatnonzero(deployed[i])]
        assert by_carrier[cid].passengers_remaining == 0
    shown = markers[-1].markers
    points = {(m.ns, m.id) for m in shown if m.ns == "decision_points"}
    deployments = {(m.ns, m.id) for m in shown if m.ns == "deployments"}
    assert len(points) == len(mission["carriers"]) * mission["stages"]  # every decided point
    assert len(deployments) == int(deployed.sum())


def test_wildcard_params_file_starts_the_planner(ros_domain, tmp_path):
    """A shared params file: `/**` (with names only other nodes know) plus the node's section."""
    import rclpy
    from rclpy.context import Context

    params = tmp_path / "fleet.yaml"
    params.write_text(
        "/**:\n  ros__parameters:\n    seed: 3\n    robot_radius: 0.4\n    use_sim_time: false\n"
        "deploy_planner:\n  ros__parameters:\n    carrier_ids: [a, b]\n    passengers: 1\n"
        "    num_stages: 3\n    stage_timeout: 4\n    algorithm: ssap\n"
    )
    ctx = Context()
    rclpy.init(args=["--ros-args", "--params-file", str(params)], context=ctx, domain_id=ros_domain)
    try:
        planner = DeployPlanner(context=ctx)
        try:
            assert planner.config.carrier_ids == ("a", "b") and planner.config.seed == 3
            assert planner.config.passengers == (1, 1)  # one integer: every carrier
            assert planner.config.stage_timeout == 4.0  # an integer for a double is accepted
            assert planner.lifecycle_state == "active"
        finally:
            planner.destroy_node()
    finally:
        ctx.try_shutdown()


def test_unknown_name_in_own_section_is_an_error(tmp_path):
    """The console scripts refuse a typo in the node's own section (with or without --ros-args)."""
    from marsupial_deploy_ros.nodes.common import own_unknown
    from marsupial_deploy_ros.nodes.deploy_planner import PARAMETERS

    params = tmp_path / "p.yaml"
    params.write_text(
        "/**:\n  ros__parameters:\n    robot_radius: 1.0\n"
        "/fleet/deploy_planner:\n  ros__parameters:\n    num_stagez: 3\n"
    )
    problem = own_unknown([str(params)], "deploy_planner", PARAMETERS, "/fleet")
    assert problem is not None and "num_stagez" in problem and "robot_radius" not in problem


def test_stage_timeout_fires_on_simulated_time(ros_context, rig):
    """use_sim_time: a test-published /clock drives stage_timeout (1000 s of simulated time pass
    in one message; the wall clock would need 1000 s)."""
    from builtin_interfaces.msg import Time
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    executor, add = rig
    planner = add(
        DeployPlanner(
            mission_params(stage_timeout=1000.0),
            context=ros_context,
            parameter_overrides=[Parameter("use_sim_time", value=True)],
        )
    )
    probe = Probe(ros_context)
    add(probe.node)
    clock = probe.node.create_publisher(Clock, "/clock", 10)

    def tick(seconds: int) -> None:
        clock.publish(Clock(clock=Time(sec=seconds)))

    assert spin_until(executor, lambda: clock.get_subscription_count() > 0, 10)
    tick(100)
    assert spin_until(executor, lambda: planner.get_clock().now().nanoseconds == 100 * 10**9, 10)
    assert spin_until(executor, lambda: all(p.get_subscription_count() > 0 for p in probe.pubs.values()), 10)
    probe.send("a", 0)  # b stays silent
    assert spin_until(executor, lambda: planner.coordinator.counters["accepted"] == 1, 10)
    tick(600)  # 500 s later: not yet
    spin_until(executor, lambda: bool(probe.commands), 1.0)
    assert probe.commands == []
    tick(1101)  # 1001 s after the point: the timeout fires on the next tick
    assert spin_until(executor, lambda: len(probe.stage_commands(0)) == 2, 10)
    assert planner.coordinator.counters["timeouts"] == 1
    stamp = probe.stage_commands(0)["a"].header.stamp
    assert stamp.sec == 1101  # commands are stamped on the node clock


def test_replay_clock_drives_a_sim_time_planner(ros_context, rig, tmp_path):
    """decision_point_replay in clock mode publishes /clock; a use_sim_time planner decides on the
    recording's time (its command stamps lie in the recorded span) and as evaluate does."""
    from rclpy.parameter import Parameter
    from ros_helpers import deployments_of, evaluate_deployments

    executor, add = rig
    mission = make_mission(tmp_path, stages=5, passengers=(1, 2, 1))
    planner = add(
        DeployPlanner(
            # stage_timeout in simulated seconds: the played clock runs 4x, a loaded machine may
            # take a wall second between a stage's points, and evaluate waits for every point
            {"scenario": str(mission["scenario"]), "algorithm": "ssap", "seed": 1, "stage_timeout": 600.0},
            context=ros_context,
            parameter_overrides=[Parameter("use_sim_time", value=True)],
        )
    )
    replay = add(
        DecisionPointReplay({"bag": str(mission["bag"]), "mode": "clock", "rate": 4.0}, context=ros_context)
    )
    assert spin_until(executor, lambda: replay.done, 120)
    assert replay.exit_code == 0, replay.summary
    first = min(r.stamp_ns for r in mission["records"])
    last = max(r.stamp_ns for r in mission["records"])
    stamps = [r.stamp_ns for r in replay.commands()]
    # recorded time (2001 here), not the wall clock (decades later): the planner ran on /clock
    slack = 600 * 10**9  # the played clock runs on at `rate` while the planner decides
    assert all(first <= s <= last + slack for s in stamps), (first, last, stamps[:3])
    now = planner.get_clock().now().nanoseconds
    assert first <= now <= last + slack
    dep = deployments_of(replay.commands(), mission["carriers"], mission["stages"])
    np.testing.assert_array_equal(dep, evaluate_deployments(mission["scenario"], "ssap", 1, tmp_path))


def test_shipped_planner_yaml_has_autostart(tmp_path):
    from marsupial_deploy_ros.nodes.common import load_params_file

    params = load_params_file(Path(__file__).resolve().parents[2] / "config" / "planner.yaml")
    assert params["autostart"] is True


def test_bad_configuration_fails_the_configure_transition(ros_context):
    """autostart false: a bad parameter makes configure fail (state stays unconfigured) with the
    one-line reason; autostart true raises it (the console script prints it and exits 2)."""
    from rclpy.lifecycle import TransitionCallbackReturn

    from marsupial_deploy_ros.mission.errors import MissionError
    from marsupial_deploy_ros.nodes.deploy_planner import mission_entry

    bad = mission_params(passengers=[5], autostart=False)
    planner = DeployPlanner(bad, context=ros_context)
    try:
        assert planner.trigger_configure() == TransitionCallbackReturn.FAILURE
        assert planner.lifecycle_state == "unconfigured" and planner.coordinator is None
        assert "parameter 'passengers'" in str(planner.error)
        entry = mission_entry(planner.coordinator, planner.lifecycle_state, planner.mission, planner.error)
        assert entry.level == entry.WARN and "parameter 'passengers'" in entry.message
    finally:
        planner.destroy_node()
    with pytest.raises(MissionError, match="parameter 'passengers'"):
        DeployPlanner(mission_params(passengers=[5]), context=ros_context)


def test_params_file_sections_follow_the_namespace(tmp_path):
    """A node in /fleet_a reads `/**`, `/**/deploy_planner` and `/fleet_a/deploy_planner`, not
    `/fleet_b/deploy_planner`; a ROS-args file without a section for it is not an error."""
    from marsupial_deploy_ros.nodes.common import own_unknown, params_sections, plain_overrides, ros_namespace
    from marsupial_deploy_ros.nodes.deploy_planner import PARAMETERS

    params = tmp_path / "fleet.yaml"
    params.write_text(
        "/**:\n  ros__parameters:\n    seed: 1\n"
        "/fleet_a/deploy_planner:\n  ros__parameters:\n    num_stages: 4\n"
        "/fleet_b/deploy_planner:\n  ros__parameters:\n    num_stages: 9\n    typo_b: 1\n"
    )
    argv = ["deploy_planner", "--ros-args", "-r", "__ns:=/fleet_a", "--params-file", str(params)]
    assert ros_namespace(argv) == "/fleet_a" and ros_namespace(["x"]) == "/"
    assert params_sections(params, "deploy_planner", "/fleet_a") == ({"seed": 1}, {"num_stages": 4})
    assert plain_overrides([str(params)], "deploy_planner", "fleet_a")[0] == {"seed": 1, "num_stages": 4}
    assert own_unknown([str(params)], "deploy_planner", PARAMETERS, "/fleet_a") is None
    assert "typo_b" in own_unknown([str(params)], "deploy_planner", PARAMETERS, "/fleet_b")
    other = tmp_path / "other.yaml"
    other.write_text("controller_server:\n  ros__parameters:\n    frequency: 20.0\n")
    assert own_unknown([str(other)], "deploy_planner", PARAMETERS) is None


@pytest.mark.parametrize(
    "key",
    [
        "deploy_planner",
        "/deploy_planner",
        "/**/deploy_planner",
        "/**",
        "fleet_a/deploy_planner",
        "/fleet_a/deploy_planner",
        "/fleet_b/deploy_planner",
    ],
)
@pytest.mark.parametrize("namespace", ["/", "/fleet_a"])
def test_params_file_sections_are_the_ones_rcl_applies(ros_context, tmp_path, key, namespace):
    """The package's reader (plain --params-file, the unknown-name check) takes a section for this
    node exactly when rcl applies it to the node under --ros-args --params-file."""
    from rclpy.node import Node

    from marsupial_deploy_ros.nodes.common import params_sections

    params = tmp_path / "p.yaml"
    params.write_text(f"{key}:\n  ros__parameters:\n    probe_value: 7\n")
    node = Node(
        "deploy_planner",
        namespace=namespace,
        context=ros_context,
        cli_args=["--ros-args", "--params-file", str(params)],
        automatically_declare_parameters_from_overrides=True,
    )
    try:
        by_rcl = node.has_parameter("probe_value")
    finally:
        node.destroy_node()
    wildcard, own = params_sections(params, "deploy_planner", namespace, require=False)
    assert ("probe_value" in {**wildcard, **own}) == by_rcl


def test_a_bare_section_rcl_would_skip_is_one_line_and_exit_2(tmp_path, capsys):
    """`deploy_planner:` given to /fleet_a/deploy_planner through --ros-args: rcl reads it as
    /deploy_planner and would ignore it, so the start-up stops with the keys that reach the node."""
    from marsupial_deploy_ros.nodes.common import unreached_section
    from marsupial_deploy_ros.nodes.deploy_planner import main

    bare = tmp_path / "bare.yaml"
    bare.write_text("deploy_planner:\n  ros__parameters:\n    num_stages: 4\n")
    argv = ["deploy_planner", "--ros-args", "-r", "__ns:=/fleet_a", "--params-file", str(bare)]
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "'/**/deploy_planner:'" in lines[0], lines
    assert "'/fleet_a/deploy_planner:'" in lines[0]
    assert unreached_section([str(bare)], "deploy_planner", "/") is None  # the root node: rcl applies it
    both = tmp_path / "both.yaml"
    both.write_text(bare.read_text() + "/fleet_a/deploy_planner:\n  ros__parameters:\n    num_stages: 5\n")
    assert unreached_section([str(both)], "deploy_planner", "/fleet_a") is None  # a root and a fleet_a one
    other = tmp_path / "other.yaml"
    other.write_text("decision_point_replay:\n  ros__parameters:\n    rate: 0.0\n")
    assert unreached_section([str(other)], "deploy_planner", "/fleet_a") is None


@pytest.mark.parametrize(
    ("script", "config"),
    [
        ("deploy_planner", "planner.yaml"),
        ("decision_point_replay", "replay.yaml"),
        ("carrier_simulator", "simulator.yaml"),
        ("frontier_value_source", "onboard.yaml"),
        ("passenger_release", "onboard.yaml"),
        ("carrier_planner", "onboard.yaml"),
    ],
)
def test_shipped_params_files_reach_a_namespaced_node(ros_context, script, config):
    """`-r __ns:=/fleet_a --params-file config/<file>` (the launch files' namespaces): rcl applies
    the shipped file's section for the node in any namespace."""
    from rclpy.node import Node

    path = Path(__file__).resolve().parents[2] / "config" / config
    node = Node(
        script,
        namespace="/fleet_a",
        context=ros_context,
        cli_args=["--ros-args", "--params-file", str(path)],
        automatically_declare_parameters_from_overrides=True,
    )
    try:
        applied = set(node.get_parameters_by_prefix(""))
    finally:
        node.destroy_node()
    from marsupial_deploy_ros.nodes.common import params_sections

    _wildcard, own = params_sections(path, script, "/fleet_a")
    assert own and set(own) <= applied
