"""The planner process under hostile start-up input, clock jumps and early Ctrl-C: one line and
exit 2 for bad arguments and files, no death on a negative /clock, no traceback on Ctrl-C."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest
from child_runs import Run, run_in_child

from marsupial_deploy_ros.demo import node_command, write_params

pytestmark = pytest.mark.ros

MEMORY = 3 * 1024**3  # address space of the child that starts the planner
MISSION = ["-p", "carrier_ids:=[a, b]", "-p", "passengers:=1", "-p", "num_stages:=3"]


def bomb_params(path: Path) -> Path:
    lines = ["deploy_planner:", "  ros__parameters:", "    a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1]"]
    for i, name in enumerate("bcdefgh"):
        prev = "abcdefgh"[i]
        lines.append(f"    {name}: &{name} [{', '.join([f'*{prev}'] * 9)}]")
    path.write_text("\n".join(lines) + "\n")
    return path


def deep_params(path: Path) -> Path:
    path.write_text("deploy_planner:\n  ros__parameters:\n    x: " + "[" * 3000 + "]" * 3000 + "\n")
    return path


def bad_start_ups(root: Path) -> dict[str, tuple[list[str], str]]:
    """Hostile start-up arguments of deploy_planner and what its one error line names, by case."""
    bomb, deep = bomb_params(root / "bomb.yaml"), deep_params(root / "deep.yaml")
    return {
        "missing_ros_params_file": (["--ros-args", "--params-file", str(root / "NO.yaml")], "NO.yaml"),
        "nested_list_override": (["--ros-args", *MISSION, "-p", "overlaps:=[[[a, 0], [b, 0]]]"], "overlaps"),
        "ros_params_bomb": (["--ros-args", "--params-file", str(bomb)], "bomb.yaml"),
        "ros_params_dev_zero": (["--ros-args", "--params-file", "/dev/zero"], "/dev/zero"),
        "ros_params_deep": (["--ros-args", "--params-file", str(deep)], "nested more than"),
        "plain_params_bomb": (["--params-file", str(bomb)], "aliases"),
        "plain_params_dev_zero": (["--params-file", "/dev/zero"], "not a regular file"),
        "plain_params_deep": (["--params-file", str(deep)], "nested more than"),
        "duplicate_prior_key": (["--ros-args", *MISSION, "-p", "prior:=poisson:lam=4,lam=5"], "given twice"),
    }


@pytest.fixture(scope="module")
def bad_started(module_ros_env, tmp_path_factory) -> dict[str, tuple[Run | None, str]]:
    """Every bad start-up through the deploy_planner console script, all in one child process with
    the memory limit and a timeout per start-up: {case: (run or None when it hung, needle)}."""
    cases = bad_start_ups(tmp_path_factory.mktemp("hardening"))
    runs = run_in_child(
        [["deploy_planner", *args] for args, _ in cases.values()],
        target="marsupial_deploy_ros.nodes.console:deploy_planner",
        memory=MEMORY,
        env=module_ros_env,
        preload=["marsupial_deploy_ros.nodes.deploy_planner"],
    )
    return {case: (run, needle) for (case, (_, needle)), run in zip(cases.items(), runs, strict=True)}


@pytest.mark.parametrize(
    "case",
    [
        "missing_ros_params_file",
        "nested_list_override",
        "ros_params_bomb",
        "ros_params_dev_zero",
        "ros_params_deep",
        "plain_params_bomb",
        "plain_params_dev_zero",
        "plain_params_deep",
        "duplicate_prior_key",
    ],
)
def test_bad_start_up_input_is_one_line_and_exit_2(bad_started, case) -> None:
    proc, needle = bad_started[case]
    if proc is None:
        pytest.fail(f"deploy_planner ({case}) did not exit within 60 s")
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, err[-1500:])
    assert "Traceback" not in err and "\n" not in err, err[-1500:]
    assert err.startswith("deploy_planner: error:") and needle in err, err


def test_the_documented_string_form_of_overlaps_is_accepted(ros_env, tmp_path) -> None:
    args = ["--ros-args", *MISSION, "-p", 'overlaps:="[[[a, 0], [b, 0]]]"', "-p", "autostart:=false"]
    command = [*node_command("deploy_planner"), *args]
    proc = subprocess.Popen(command, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        time.sleep(6.0)
        assert proc.poll() is None, proc.stdout.read().decode(errors="replace")  # type: ignore[union-attr]
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)


@pytest.mark.slow
def test_a_negative_clock_message_does_not_kill_a_sim_time_planner(ros_env, ros_context, tmp_path) -> None:
    import rclpy
    from builtin_interfaces.msg import Time
    from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock

    from marsupial_deploy_ros.nodes.common import qos_commands, qos_points

    params = write_params(
        tmp_path / "planner.yaml",
        "deploy_planner",
        {
            "carrier_ids": ["a"],
            "passengers": [1],
            "num_stages": 2,
            "algorithm": "ssap",
            "use_sim_time": True,
            "stage_timeout": 1000.0,
        },
    )
    log = open(tmp_path / "planner.log", "w+")
    planner = subprocess.Popen(
        [*node_command("deploy_planner"), "--ros-args", "--params-file", str(params)],
        env=ros_env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    node = rclpy.create_node("clock_driver", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    got: list = []
    try:
        clock = node.create_publisher(Clock, "/clock", 10)
        points = node.create_publisher(DecisionPoint, "/a/decision_point", qos_points(2))
        node.create_subscription(DeployCommand, "/a/deploy_command", got.append, qos_commands(2))
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (
            clock.get_subscription_count() == 0 or points.get_subscription_count() == 0
        ):
            executor.spin_once(timeout_sec=0.1)
        time.sleep(1.0)
        clock.publish(Clock(clock=Time(sec=-5, nanosec=0)))  # one bad message
        for _ in range(10):
            executor.spin_once(timeout_sec=0.1)
        assert planner.poll() is None, (tmp_path / "planner.log").read_text()[-3000:]
        clock.publish(Clock(clock=Time(sec=100, nanosec=0)))
        for j in range(2):
            points.publish(DecisionPoint(carrier_id="a", stage=j, valid=True, value=3.0))
        deadline = time.monotonic() + 30
        while len(got) < 2 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert [m.stage for m in got] == [0, 1], (tmp_path / "planner.log").read_text()[-3000:]
        assert planner.poll() is None
    finally:
        executor.shutdown()
        node.destroy_node()
        planner.send_signal(signal.SIGINT)
        planner.wait(timeout=30)
        log.close()
    text = (tmp_path / "planner.log").read_text()
    assert "Traceback" not in text, text[-3000:]


def _loaded(pid: int, library: str) -> bool:
    try:
        return library in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.parametrize("moment", ["importing rclpy", "loading the interfaces", "0.3 s", "0.6 s"])
def test_ctrl_c_during_start_up_prints_no_traceback(ros_env, moment) -> None:
    proc = subprocess.Popen(
        [*node_command("deploy_planner"), "--ros-args", *MISSION],
        env=ros_env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 30
    if moment == "importing rclpy":
        while not _loaded(proc.pid, "_rclpy_pybind11") and time.monotonic() < deadline:
            time.sleep(0.001)
    elif moment == "loading the interfaces":
        while not _loaded(proc.pid, "marsupial_deploy_msgs") and time.monotonic() < deadline:
            time.sleep(0.001)
    else:
        time.sleep(float(moment.split()[0]))
    proc.send_signal(signal.SIGINT)
    try:
        _out, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()  # a node that ignored the Ctrl-C must not outlive the test
        proc.communicate()
        raise
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-3000:]
    assert proc.returncode in (0, 130), (proc.returncode, err[-2000:])
