"""decision_point_replay at bring-up: it waits for the planner (saying so), plays once the planner
subscribed, and ends with an error line and exit 1 when no planner ever comes."""

from __future__ import annotations

from ros_helpers import make_mission, spin_until

from marsupial_deploy_ros.nodes.decision_point_replay import DecisionPointReplay
from marsupial_deploy_ros.nodes.deploy_planner import DeployPlanner


def test_the_replay_waits_for_a_planner_started_after_it(ros_context, tmp_path, capfd) -> None:
    from rclpy.executors import SingleThreadedExecutor

    mission = make_mission(tmp_path)
    replay = DecisionPointReplay({"bag": str(mission["bag"])}, context=ros_context)  # default wait
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(replay)
    planner = None
    try:
        assert spin_until(executor, lambda: replay._wait_logged > 0, 30)  # it said it is waiting
        assert replay.published == 0 and not replay.done
        assert "waiting for the planner: no subscriber on /a/decision_point" in capfd.readouterr().err
        planner = DeployPlanner(
            {"scenario": str(mission["scenario"]), "algorithm": "ssap"}, context=ros_context
        )
        executor.add_node(planner)
        assert spin_until(executor, lambda: replay.done, 120), "replay did not finish"
    finally:
        executor.shutdown()
        replay.destroy_node()
        if planner is not None:
            planner.destroy_node()
    assert replay.exit_code == 0, replay.summary
    assert replay.published == len(mission["records"])
    assert "the planner subscribed after" in capfd.readouterr().err


def test_no_planner_within_the_wait_is_an_error_and_exit_1(ros_context, tmp_path, capfd) -> None:
    from rclpy.executors import SingleThreadedExecutor

    mission = make_mission(tmp_path)
    replay = DecisionPointReplay(
        {"bag": str(mission["bag"]), "wait_for_subscribers": 0.3}, context=ros_context
    )
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(replay)
    try:
        assert spin_until(executor, lambda: replay.done, 30)
    finally:
        executor.shutdown()
        replay.destroy_node()
    assert replay.exit_code == 1 and replay.published == 0
    err = capfd.readouterr().err
    line = next(x for x in err.splitlines() if "after wait_for_subscribers" in x)
    assert "no subscriber on /a/decision_point, /b/decision_point, /c/decision_point" in line, line
    assert "after wait_for_subscribers 0.3s" in line and "Nothing was played" in line, line
    assert "missing 18" in replay.summary
