"""The planner process under hostile start-up input, clock jumps and early Ctrl-C: one line and
exit 2 for bad arguments and files, no death on a negative /clock, no traceback on Ctrl-C."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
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
    args = ["--ros-args", *MISSION, "-p", 'overlaps:="[[[a, 0], [b, 0]]]"']
    log = tmp_path / "planner.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([*node_command("deploy_planner"), *args], env=ros_env, stdout=out, stderr=out)
    configured = "mission 1: 2 carriers x 3 stages"  # configure parsed the overlaps and opened the mission
    try:
        deadline = time.monotonic() + 120  # a hang guard, not a pace: the log line ends the wait
        while configured not in log.read_text() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        assert configured in log.read_text(), (proc.poll(), log.read_text()[-2000:])
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    # the Ctrl-C may land while the node still activates (130, one line) or once it spins (0)
    assert proc.returncode in (0, 130) and "Traceback" not in log.read_text(), log.read_text()[-2000:]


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
        planner_log = tmp_path / "planner.log"

        def tail() -> str:
            return planner_log.read_text()[-3000:]

        def spin_until(done, timeout: float, every=None) -> bool:
            """Spin until done() (`timeout` is a hang guard), calling every() each 0.5 s meanwhile."""
            deadline, last = time.monotonic() + timeout, -1.0
            while not done() and time.monotonic() < deadline and planner.poll() is None:
                if every is not None and time.monotonic() - last >= 0.5:
                    every()
                    last = time.monotonic()
                executor.spin_once(timeout_sec=0.05)
            return done()

        assert spin_until(lambda: clock.get_subscription_count() and points.get_subscription_count(), 60)
        # the bad message, again until the planner says it had it (one sent while discovery still
        # settles on the planner's side is lost), and the planner goes on
        bad = lambda: clock.publish(Clock(clock=Time(sec=-5, nanosec=0)))  # noqa: E731
        assert spin_until(lambda: "a callback failed" in planner_log.read_text(), 60, bad), tail()
        assert planner.poll() is None, tail()
        clock.publish(Clock(clock=Time(sec=100, nanosec=0)))

        def resend() -> None:  # as a carrier does: its unanswered points again (duplicates are ignored)
            answered = {m.stage for m in got}
            for j in (j for j in range(2) if j not in answered):
                points.publish(DecisionPoint(carrier_id="a", stage=j, valid=True, value=3.0))

        assert spin_until(lambda: {m.stage for m in got} == {0, 1}, 60, resend), tail()
        assert [m.stage for m in got][:2] == [0, 1]  # decided in order; a re-sent point gets the same command
        assert len({(m.stage, m.deploy) for m in got}) == 2
        assert planner.poll() is None
    finally:
        executor.shutdown()
        node.destroy_node()
        planner.send_signal(signal.SIGINT)
        planner.wait(timeout=30)
        log.close()
    text = (tmp_path / "planner.log").read_text()
    assert "Traceback" not in text, text[-3000:]


# The child: runs the deploy_planner console script file as `python SCRIPT` would (runpy, argv[0] =
# the script), with an audit hook (imports), a profile function (calls and returns) or a wrapped
# function (its first call) that sends the process a SIGINT once, the moment it reaches the named
# state. The signal goes through the real
# handlers of that moment (Python's, the console script's, rclpy's), so every state is hit exactly,
# whatever the load.
_AT_STATE = r"""
import json, runpy, signal, sys

script, import_name, call = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
fired = False

def interrupt():
    global fired
    fired = True
    sys.setprofile(None)
    signal.raise_signal(signal.SIGINT)

def on_audit(event, args):
    if not fired and event == "import" and args[0] == import_name:
        interrupt()

def on_profile(frame, event, arg):
    code = frame.f_code  # for a C function (c_call, c_return): the frame calling it, and arg is it
    name = getattr(arg, "__name__", "") if event.startswith("c_") else code.co_name
    if fired or event != call[0] or name != call[1] or not code.co_filename.endswith(call[2]):
        return
    if call[3] and not frame.f_back.f_code.co_filename.endswith(call[3]):
        return
    interrupt()

if import_name:
    sys.addaudithook(on_audit)
elif call[0] == "patch":  # a state after the imports: wrap the function (no profile hook's cost)
    import importlib

    module = importlib.import_module(call[2])
    real = getattr(module, call[1])

    def first_call(*args, **kwargs):
        if not fired:
            interrupt()
        return real(*args, **kwargs)

    setattr(module, call[1], first_call)
else:
    sys.setprofile(on_profile)
sys.argv = [script, *sys.argv[4:]]
runpy.run_path(script, run_name="__main__")
"""

NO_CALL = ["", "", "", ""]
# state: (module whose import is interrupted, or [event, function, its file (a C function: the file
# calling it), its caller's file])
START_UP_STATES: dict[str, tuple[str, list[str]]] = {
    "console module loaded": ("", ["c_return", "signal", "/nodes/console.py", ""]),
    "importing the node module": ("", ["call", "<module>", "/nodes/deploy_planner.py", ""]),
    "importing rclpy's extension": ("rclpy._rclpy_pybind11", NO_CALL),
    "loading the interfaces": ("marsupial_deploy_msgs.msg._decision_point", NO_CALL),
    "reading the arguments": ("", ["call", "run_node", "/nodes/common.py", ""]),
    "entering rclpy.init": ("", ["call", "init", "/rclpy/__init__.py", "/nodes/common.py"]),
    "leaving rclpy.init": ("", ["return", "init", "/rclpy/__init__.py", "/nodes/common.py"]),
    "building the node": ("", ["call", "__init__", "/nodes/deploy_planner.py", ""]),
    "configuring the mission": ("", ["call", "on_configure", "/nodes/deploy_planner.py", ""]),
}


def _interrupt_at(ros_env: dict[str, str], import_name: str, call: list[str]) -> subprocess.CompletedProcess:
    script = node_command("deploy_planner")[0]
    assert Path(script).name == "deploy_planner", "the console script is installed (make setup)"
    mission = [*MISSION, "-p", "algorithm:=ssap"]  # the least work under the profile hook
    command = [sys.executable, "-c", _AT_STATE, script, import_name, json.dumps(call), "--ros-args", *mission]
    return subprocess.run(command, env=ros_env, capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("state", list(START_UP_STATES))
def test_ctrl_c_during_start_up_is_one_line_and_exit_130(ros_env, state) -> None:
    proc = _interrupt_at(ros_env, *START_UP_STATES[state])
    err = proc.stderr.strip()
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-3000:]
    assert proc.returncode == 130, (proc.returncode, err[-2000:])
    assert err.splitlines()[-1:] == ["deploy_planner: interrupted during start-up (Ctrl-C)"], err[-2000:]


def test_ctrl_c_while_spinning_is_a_clean_shutdown(ros_env) -> None:
    proc = _interrupt_at(ros_env, "", ["patch", "spin_once", "rclpy", ""])  # the first rclpy.spin_once
    assert "Traceback" not in proc.stderr and "KeyboardInterrupt" not in proc.stderr, proc.stderr[-3000:]
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])
