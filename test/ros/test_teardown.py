"""A node's middleware teardown that never returns (destroy_node stuck in the DDS library) still
ends the console script: its outputs complete, one warning line, the node's own exit status.

The stuck teardown is made by the child's wrapper: ``rclpy.node.Node.destroy_node`` becomes a C
call that sleeps with the GIL held, as a stuck ``rcl_node_fini`` does, and the limit is 1 s."""

from __future__ import annotations

import signal
import subprocess
import sys

import pytest
from ros_helpers import make_mission

from marsupial_deploy_ros.demo import node_command, write_params
from marsupial_deploy_ros.io.bags import read_deploy_commands

# The child: argv[1] the console script, argv[2] "native" or "thread" (the watchdog without the C
# timer, for a stuck teardown that lets Python threads run), the script's own arguments after it.
_STUCK = r"""
import ctypes, sys, threading
import rclpy.node
from marsupial_deploy_ros.nodes import common, console, watchdog

script, kind = sys.argv[1], sys.argv[2]
common.TEARDOWN_LIMIT = 1.0
if kind == "native":
    def stuck(self):
        print("stuck", flush=True)
        while True:  # a signal cuts a sleep short: back into it
            ctypes.PyDLL(None).sleep(3600)  # no Python thread or signal handler runs in here
else:
    watchdog._LIBC = None
    def stuck(self):
        print("stuck", flush=True)
        threading.Event().wait()
rclpy.node.Node.destroy_node = stuck
sys.argv = [script, *sys.argv[3:]]
sys.exit(getattr(console, script)())
"""


def _stuck(script: str, kind: str, args: list[str], env: dict[str, str]) -> subprocess.Popen[str]:
    command = [sys.executable, "-c", _STUCK, script, kind, *args]
    return subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _warning(name: str, status: int) -> str:
    said = "the middleware did not shut down within 1 s; exiting with the node's status"
    return f"{name}: warning: {said} {status}"


def test_a_stuck_replay_teardown_ends_with_its_status_its_output_and_one_warning(ros_env, tmp_path) -> None:
    """The replay of a whole mission against a real planner: its recording of the commands and its
    summary are complete, then one warning and status 0. (The planner, whose reliable writers now
    wait for acknowledgements from a reader that is gone without a word, is not waited for: the
    normal teardown's silence is checked in test_ros_processes.py.)"""
    mission = make_mission(tmp_path)
    output = tmp_path / "commands.mcap"
    planner_file = write_params(
        tmp_path / "planner.yaml",
        "deploy_planner",
        {"scenario": str(mission["scenario"]), "algorithm": "ssap", "exit_when_finished": True},
    )
    replay_file = write_params(
        tmp_path / "replay.yaml", "decision_point_replay", {"bag": str(mission["bag"]), "output": str(output)}
    )
    planner = subprocess.Popen(
        [*node_command("deploy_planner"), "--ros-args", "--params-file", str(planner_file)],
        env=ros_env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    replay = _stuck(
        "decision_point_replay", "native", ["--ros-args", "--params-file", str(replay_file)], ros_env
    )
    try:
        replay_out, replay_err = replay.communicate(timeout=120)
    finally:
        for proc in (replay, planner):
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
    expected = len(mission["carriers"]) * mission["stages"]
    assert replay.returncode == 0, replay_err
    assert replay_out.splitlines()[-1] == "stuck"  # the summary went out before the teardown
    assert replay_out.splitlines()[-2].startswith(
        f"replay: published {expected} points, received {expected}/"
    )
    assert len(read_deploy_commands(output)) == expected
    lines = replay_err.splitlines()
    assert [line for line in lines if "warning" in line] == [_warning("decision_point_replay", 0)], replay_err
    assert lines[-1] == _warning("decision_point_replay", 0) and "Traceback" not in replay_err


@pytest.mark.parametrize("kind", ["native", "thread"])
def test_a_stuck_teardown_after_a_failed_start_up_ends_with_2_a_ctrl_c_in_it_only_recorded(
    kind, ros_env
) -> None:
    """The planner's configure fails (its constructor gives the half-built node to run_node): the
    error line, then the teardown hangs and a Ctrl-C comes, which is only recorded (no traceback,
    no line of its own); the watchdog ends the process with the warning and status 2."""
    args = ["--ros-args", "-p", "carrier_ids:=[a]", "-p", "passengers:=[5]", "-p", "num_stages:=3"]
    proc = _stuck("deploy_planner", kind, args, ros_env)
    try:
        assert proc.stdout is not None and proc.stdout.readline() == "stuck\n"
        proc.send_signal(signal.SIGINT)
        _out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    lines = err.splitlines()
    assert proc.returncode == 2, err
    assert len(lines) == 2 and lines[0].startswith("deploy_planner: error: parameter 'passengers'"), err
    assert lines[1] == _warning("deploy_planner", 2)


_ALONE = r"""
import ctypes, sys, threading
from marsupial_deploy_ros.nodes import watchdog

kind, cancel = sys.argv[1], sys.argv[2] == "cancel"
if kind == "thread":
    watchdog._LIBC = None
dog = watchdog.TeardownWatchdog("probe: warning: stuck\n", 7, 0.5)
if cancel:
    dog.cancel()
    threading.Event().wait(1.0)  # past the limit: nothing fires
    print("went on")
elif kind == "native":
    ctypes.PyDLL(None).sleep(3600)
else:
    threading.Event().wait()
"""


@pytest.mark.parametrize("kind", ["native", "thread"])
def test_the_watchdog_alone_fires_with_its_status_or_stays_silent_once_cancelled(kind) -> None:
    fired = subprocess.run(
        [sys.executable, "-c", _ALONE, kind, "fire"], capture_output=True, text=True, timeout=60
    )
    assert (fired.returncode, fired.stderr, fired.stdout) == (7, "probe: warning: stuck\n", "")
    cancelled = subprocess.run(
        [sys.executable, "-c", _ALONE, kind, "cancel"], capture_output=True, text=True, timeout=60
    )
    assert (cancelled.returncode, cancelled.stderr, cancelled.stdout) == (0, "", "went on\n")
