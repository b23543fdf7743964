"""Load benchmark: C carriers x N stages through a deploy_planner process at the fastest rate.

    .venv/bin/python bench/latency.py                       # 20 carriers x 200 stages, ssap
    .venv/bin/python bench/latency.py --algorithm rollout_ssap --pace lockstep

A driver node in this process plays the role of the carriers: it publishes every carrier's
DecisionPoint for every stage on /<carrier_id>/decision_point as fast as it can (``--pace flood``:
no waiting at all; ``--pace lockstep``: stage j+1 right after the last command of stage j) and
subscribes to /<carrier_id>/deploy_command. The planner runs as its own process (the
`deploy_planner` console script with a generated params file), so the numbers include DDS
transport, serialisation and the node's callbacks.

Printed: points sent, commands received (unique (carrier, stage)), lost = C*N - received, repeats,
whether the decisions equal `evaluate` (run_trial with the same seed) on the same observations,
and the decision latency per stage = time from publishing the stage's last point to receiving its
last command: p50 / p99 / max. The in-process decide time of the Coordinator alone (no ROS) is
printed too. Exit status 0 when nothing was lost and the decisions matched, else 1.
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


@dataclass
class LoadResult:
    """Outcome of one load run (also used by test/ros/test_load.py)."""

    carriers: int
    stages: int
    sent: int = 0
    received: int = 0
    repeats: int = 0
    unexpected: int = 0
    deployments: np.ndarray | None = None  # (C, N) bool from the received commands
    latencies: list[float] = field(default_factory=list)  # seconds per stage
    wall_seconds: float = 0.0
    planner_exit: int | None = None
    planner_stderr: str = ""

    @property
    def lost(self) -> int:
        return self.carriers * self.stages - self.received


def mission(carriers: int, stages: int, seed: int) -> tuple[list[str], np.ndarray]:
    """Carrier ids and Poisson(4) observations (C, N); about 5 % of the points invalid (NaN)."""
    rng = np.random.default_rng(seed)
    obs = rng.poisson(4.0, size=(carriers, stages)).astype(float)
    obs[rng.random((carriers, stages)) < 0.05] = np.nan
    obs[:, -10:] = rng.poisson(4.0, size=(carriers, 10))  # the last stages valid: all passengers fit
    return [f"c{i:02d}" for i in range(carriers)], obs


def planner_params(ids: list[str], stages: int, passengers: int, algorithm: str, seed: int) -> dict:
    return {
        "carrier_ids": ids,
        "passengers": [passengers] * len(ids),
        "num_stages": stages,
        "prior": "poisson:lam=4",
        "algorithm": algorithm,
        "seed": seed,
        "stage_timeout": 60.0,
        "exit_when_finished": True,
    }


def expected_deployments(params: dict, obs: np.ndarray) -> np.ndarray:
    """What `evaluate` decides on these observations (trial 0, same seed)."""
    from marsupial_deploy_ros.mission.config import config_from_parameters
    from marsupial_deploy_ros.planning.evaluation import run_trial

    mission_params = {k: v for k, v in params.items() if k != "exit_when_finished"}
    cfg = config_from_parameters(mission_params)
    return run_trial(cfg.problem(), cfg.new_planner(), obs).deployments


def coordinator_decide_seconds(params: dict, obs: np.ndarray) -> list[float]:
    """Per-stage decide time of the Coordinator alone (no ROS): the planning part of the latency."""
    from marsupial_deploy_ros.mission.config import config_from_parameters
    from marsupial_deploy_ros.mission.coordinator import Coordinator, PointIn

    cfg = config_from_parameters({k: v for k, v in params.items() if k != "exit_when_finished"})
    coord = Coordinator(cfg)
    seconds = []
    for j in range(obs.shape[1]):
        for c, cid in enumerate(cfg.carrier_ids):
            x = obs[c, j]
            if c == len(cfg.carrier_ids) - 1:
                t0 = time.perf_counter()
            coord.on_point(PointIn(cid, j, not np.isnan(x), 0.0 if np.isnan(x) else float(x)), 0.0)
        seconds.append(time.perf_counter() - t0)
        coord.drain_reports()
    return seconds


def run_load(
    carriers: int = 20,
    stages: int = 200,
    passengers: int = 3,
    algorithm: str = "ssap",
    seed: int = 0,
    pace: str = "flood",
    domain_id: int | None = None,
    timeout: float = 300.0,
    workdir: Path | None = None,
    profile: str | None = None,
) -> tuple[LoadResult, np.ndarray, dict]:
    """Run the planner process and the driver; return (result, observations, params)."""
    import rclpy
    from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand
    from rclpy.executors import SingleThreadedExecutor

    from marsupial_deploy_ros.io.messages import (
        DecisionPointRecord,
        decision_point_topic,
        deploy_command_topic,
        fill_point,
    )
    from marsupial_deploy_ros.nodes.common import qos_commands, qos_points

    ids, obs = mission(carriers, stages, seed)
    params = planner_params(ids, stages, passengers, algorithm, seed)
    workdir = Path(workdir or tempfile.mkdtemp(prefix="latency_"))
    params_file = workdir / "planner.yaml"
    params_file.write_text(yaml.safe_dump({"deploy_planner": {"ros__parameters": params}}))
    domain = domain_id if domain_id is not None else random.randint(101, 199)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

    result = LoadResult(carriers, stages)
    deployments = np.zeros((carriers, stages), dtype=bool)
    got: dict[tuple[int, int], float] = {}
    lock = threading.Lock()
    stage_done = [threading.Event() for _ in range(stages)]
    per_stage = np.zeros(stages, dtype=np.int64)
    index = {c: i for i, c in enumerate(ids)}

    stderr_path = workdir / "planner.stderr"
    with open(stderr_path, "w") as err:
        command = [str(BIN / "deploy_planner"), "--params-file", str(params_file)]
        if profile:
            command = [sys.executable, "-m", "cProfile", "-o", profile, *command]
        planner = subprocess.Popen(
            command,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=err,
        )
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("latency_driver", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)

    def on_command(msg) -> None:
        now = time.perf_counter()
        c = index.get(msg.carrier_id)
        j = int(msg.stage)
        with lock:
            if c is None or not 0 <= j < stages:
                result.unexpected += 1
                return
            if (c, j) in got:
                result.repeats += 1
                return
            got[(c, j)] = now
            deployments[c, j] = bool(msg.deploy)
            per_stage[j] += 1
            if per_stage[j] == carriers:
                stage_done[j].set()

    pubs = {c: node.create_publisher(DecisionPoint, decision_point_topic(c), qos_points(stages)) for c in ids}
    subs = [
        node.create_subscription(DeployCommand, deploy_command_topic(c), on_command, qos_commands(stages))
        for c in ids
    ]
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:  # discovery: the planner subscribes and publishes every topic
            ready = all(p.get_subscription_count() > 0 for p in pubs.values()) and all(
                node.count_publishers(deploy_command_topic(c)) > 0 for c in ids
            )
            if ready or planner.poll() is not None:
                break
            time.sleep(0.05)
        expected = expected_deployments(params, obs)
        # passengers_remaining as the carriers would report it (known in advance for this check)
        left = passengers - np.concatenate(
            [np.zeros((carriers, 1), int), np.cumsum(expected, axis=1)[:, :-1]], 1
        )
        sent_at = np.zeros(stages)
        start = time.perf_counter()
        for j in range(stages):
            for c, cid in enumerate(ids):
                x = obs[c, j]
                msg = DecisionPoint()
                record = DecisionPointRecord(
                    stamp_ns=time.time_ns(),
                    carrier_id=cid,
                    stage=j,
                    valid=not np.isnan(x),
                    value=0.0 if np.isnan(x) else float(x),
                    position=(float(c), float(j), 0.0),
                    passengers_remaining=int(left[c, j]),
                )
                pubs[cid].publish(fill_point(msg, record))
                result.sent += 1
            sent_at[j] = time.perf_counter()
            if pace == "lockstep":
                _wait(stage_done[j], time.monotonic() + timeout, planner)
        end_wait = time.monotonic() + timeout
        for j in range(stages):
            if not _wait(stage_done[j], end_wait, planner):
                break
        result.wall_seconds = time.perf_counter() - start
        with lock:
            result.received = len(got)
            for j in range(stages):
                times = [got[(c, j)] for c in range(carriers) if (c, j) in got]
                if len(times) == carriers:
                    result.latencies.append(max(times) - sent_at[j])
        result.deployments = deployments.copy()
        try:
            result.planner_exit = planner.wait(timeout=30)
        except subprocess.TimeoutExpired:
            planner.kill()
            result.planner_exit = planner.wait()
    finally:
        if planner.poll() is None:
            planner.kill()
            planner.wait()
        executor.shutdown()
        for s in subs:
            node.destroy_subscription(s)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        spinner.join(timeout=5)
        result.planner_stderr = stderr_path.read_text(errors="replace")
    return result, obs, params


def _wait(event: threading.Event, deadline: float, process: subprocess.Popen) -> bool:
    """Wait for `event` until `deadline`, giving up early when `process` has exited."""
    while not event.is_set():
        if time.monotonic() >= deadline or process.poll() is not None:
            return event.wait(0.5)
        event.wait(0.05)
    return True


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--carriers", type=int, default=20)
    parser.add_argument("--stages", type=int, default=200)
    parser.add_argument("--passengers", type=int, default=3)
    parser.add_argument("--algorithm", default="ssap")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pace", choices=("flood", "lockstep"), default="flood")
    parser.add_argument("--profile", metavar="FILE", help="run the planner under cProfile, write FILE")
    args = parser.parse_args(argv)
    from marsupial_deploy_ros.demo import reserved_domain_id

    with reserved_domain_id() as domain:  # a ROS_DOMAIN_ID no test or other run holds
        result, obs, params = run_load(
            args.carriers,
            args.stages,
            args.passengers,
            args.algorithm,
            args.seed,
            args.pace,
            domain,
            profile=args.profile,
        )
    expected = expected_deployments(params, obs)
    same = result.deployments is not None and np.array_equal(result.deployments, expected)
    lat = np.array(result.latencies) * 1e3
    print(
        f"load: {args.carriers} carriers x {args.stages} stages, {args.algorithm}, pace {args.pace}, "
        f"seed {args.seed}"
    )
    print(
        f"  points sent {result.sent}, commands received {result.received}/{args.carriers * args.stages} "
        f"(lost {result.lost}, repeats {result.repeats}, unexpected {result.unexpected}); "
        f"planner exit {result.planner_exit}"
    )
    print(f"  decisions equal evaluate (run_trial, same seed): {same}")
    if lat.size:
        print(
            f"  decision latency per stage (last point sent -> last command received): "
            f"p50 {np.percentile(lat, 50):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms, "
            f"max {lat.max():.2f} ms "
            f"over {lat.size} stages; wall {result.wall_seconds:.2f} s "
            f"({result.sent / max(result.wall_seconds, 1e-9):.0f} points/s)"
        )
    inproc = np.array(coordinator_decide_seconds(params, obs)) * 1e3
    print(
        f"  Coordinator alone (no ROS): p50 {np.percentile(inproc, 50):.3f} ms, "
        f"p99 {np.percentile(inproc, 99):.3f} ms per stage"
    )
    if args.profile:
        import pstats

        stats = pstats.Stats(args.profile)
        total = stats.total_tt
        rows = [
            (ct, f"{Path(fn).name}:{line}({name})")
            for (fn, line, name), (_cc, _nc, _tt, ct, _callers) in stats.stats.items()
            if "marsupial_deploy_ros" in fn and name not in ("main", "<module>", "<lambda>")
        ]
        print(f"  planner profile ({args.profile}, {total:.1f} s in all), cumulative:")
        for ct, where in sorted(rows, reverse=True)[:6]:
            print(f"    {ct:7.2f} s  {where}")
    if result.lost or not same:
        tail = "\n".join(result.planner_stderr.strip().splitlines()[-5:])
        print(f"  FAILED; planner stderr tail:\n{tail}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
