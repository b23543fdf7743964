"""The on-robot nodes' parameters: typed descriptors from the schema, one-line errors, lifecycle."""

from __future__ import annotations

import pytest
from child_runs import Run, run_in_child

pytestmark = pytest.mark.ros


BAD = [
    # a carrier id names topics and FleetState: the carrier_ids rule (was: any text taken, a path too)
    ("passenger_release", ["-p", "carrier_id:=a/b"], "parameter 'carrier_id': carrier id 'a/b' is not a ROS"),
    ("frontier_value_source", ["-p", "carrier_id:=a-b"], "parameter 'carrier_id': carrier id 'a-b' is not"),
    ("frontier_value_source", ["-p", "spacing:=-1.0"], "parameter 'spacing'"),
    ("frontier_value_source", ["-p", "stage_rule:=sometimes"], "parameter 'stage_rule'"),
    ("frontier_value_source", ["-p", "free_threshold:=70"], "free_threshold"),
    ("passenger_release", [], "passengers"),
    ("passenger_release", ["-p", "passengers:=[a, a]"], "distinct"),
    ("passenger_release", ["-p", "passengers:=[a]", "-p", "release_topic:=detach"], "<passenger>"),
    ("passenger_release", ["-p", "passengers:=[a]", "-p", "on_no_answer:=maybe"], "on_no_answer"),
    # timing parameters have an upper limit (an hour): a mistyped one is refused, not waited out
    ("carrier_simulator", ["-p", "period:=1e9"], "parameter 'period': must be 0 < x <= 3600, got 1e+09"),
    ("carrier_simulator", ["-p", "start_delay:=3601.0"], "parameter 'start_delay': must be 0 <= x <= 3600"),
    *(
        ("decision_point_replay", ["-p", f"{name}:=1e12"], f"parameter '{name}': must be")
        for name in ("wait_for_subscribers", "lockstep_timeout", "resend_period", "drain_timeout")
    ),
    ("decision_point_replay", ["-p", "rate:=1e-9"], "parameter 'rate': must be 0 or >= 0.001, got 1e-09"),
    ("decision_point_replay", ["-p", "rate:=1e9"], "parameter 'rate': must be 0 <= x <= 1e+06"),
]


def bad_argv(script: str, args: list[str]) -> list[str]:
    return [script, "--ros-args", "-r", "__ns:=/r1", *args]


@pytest.fixture(scope="module")
def started(module_ros_env) -> dict[tuple[str, str], Run | None]:
    """Every bad start-up of BAD through the node's console script, one child process per script."""
    out = {}
    for script in dict.fromkeys(s for s, _, _ in BAD):
        cases = [args for s, args, _ in BAD if s == script]
        runs = run_in_child(
            [bad_argv(script, args) for args in cases],
            target=f"marsupial_deploy_ros.nodes.console:{script}",
            env=module_ros_env,
            preload=[f"marsupial_deploy_ros.nodes.{script}"],
        )
        out.update({(script, " ".join(args)): run for args, run in zip(cases, runs, strict=True)})
    return out


@pytest.mark.parametrize(("script", "args", "needle"), BAD)
def test_bad_parameter_is_one_line_and_exit_2(started, script, args, needle):
    res = started[script, " ".join(args)]
    assert res is not None, f"{script} {args} did not exit within 60 s"
    assert res.returncode == 2, res.stderr
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in res.stderr, res.stderr


def test_descriptors_and_lifecycle(ros_context):
    from rclpy.executors import SingleThreadedExecutor

    from marsupial_deploy_ros.nodes.frontier_value_source import FrontierValueSource
    from marsupial_deploy_ros.nodes.passenger_release import PassengerRelease

    source = FrontierValueSource({"autostart": False}, context=ros_context, namespace="/r7")
    release = PassengerRelease({"passengers": ["d1"]}, context=ros_context, namespace="/r7")
    try:
        d = source.describe_parameter("spacing")
        assert d.read_only and d.floating_point_range[0].to_value == 1e6
        assert d.additional_constraints == "0 < x <= 1e+06"
        assert source.carrier_id == "r7" and release.carrier_id == "r7"
        assert not source._configured  # autostart false: waits for the lifecycle
        source.trigger_configure()
        source.trigger_activate()
        assert source._configured and source._active
        names = {n for n, _ in source.get_publisher_names_and_types_by_node("frontier_value_source", "/r7")}
        assert "/r7/decision_point" in names
        names = {n for n, _ in release.get_publisher_names_and_types_by_node("passenger_release", "/r7")}
        assert {"/r7/d1/detach", "/r7/passengers_aboard"} <= names
        executor = SingleThreadedExecutor(context=ros_context)
        executor.add_node(source)
        executor.spin_once(timeout_sec=0.1)
        executor.shutdown()
    finally:
        source.destroy_node()
        release.destroy_node()


def test_on_robot_doc_tables_are_current():
    """docs/on_robot.md holds the tables the schema writes (parameter_docs regenerates them)."""
    from marsupial_deploy_ros.nodes.parameter_docs import DOC, render

    doc = DOC.with_name("on_robot.md")
    text = doc.read_text(encoding="utf-8")
    assert "<!-- parameters: frontier_value_source -->" in text
    assert render(text) == text, f"run python -m marsupial_deploy_ros.nodes.parameter_docs {doc}"
