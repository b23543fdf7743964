"""Flood benchmark: junk decision points interleaved with a mission's real ones, into a deploy_planner
process; measures the sustained rejection rate and checks that every real point is decided.

    .venv/bin/python bench/flood.py                           # 2 carriers x 10 stages, 5000 junk
    .venv/bin/python bench/flood.py --junk 20000 --carriers 3 --stages 20 --seed 1

A driver node in this process plays two roles: the carriers (one publisher per carrier topic, each
stage's real points) and an attacker (separate publishers on the same topics, seeded junk: a wrong
carrier id, stages outside the mission, NaN and negative values, points for stages already decided,
far-away positions), `--junk` junk points in all, spread evenly between the real ones and published
as fast as this process can. The planner runs as its own process (the `deploy_planner` console
script) with stage_timeout 600 s, so a stage is decided only when its real points arrived.

Printed: junk and real points sent, the wall time from the first point sent to the last command
received, the planner's own counters (points, accepted, rejected, reports suppressed), the sustained
rate = points the planner handled / that time, and whether every (carrier, stage) got exactly one
command and every passenger was deployed. A real point that got no command within a second is
sent again, as the replay node does (``resend_period``); the number of such re-sends is printed.
Exit status 0 when every real point was decided.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def junk_point(rng: np.random.Generator, msg: Any, carrier: str, stages: int, decided: int) -> None:
    """Fill `msg` with one seeded junk point for `carrier`'s topic (`decided`: stages 0..decided-1
    already have their command). Never a well-formed point for an undecided stage of the mission:
    that would be a forgery, which no planner can tell from the carrier's own point."""
    kind = int(rng.integers(6))
    msg.carrier_id, msg.stage, msg.valid, msg.value = carrier, 0, True, 1.0
    msg.position.x = msg.position.y = msg.position.z = 0.0
    if kind == 0:
        msg.carrier_id = f"intruder{int(rng.integers(10**6))}"
    elif kind == 1:
        msg.stage = int(rng.integers(stages, 2**32 - 1))  # distinct stages beyond the mission
    elif kind == 2:
        msg.stage, msg.valid, msg.value = int(rng.integers(stages, 2**32 - 1)), False, math.inf
    elif kind == 3:
        msg.stage = int(rng.integers(0, stages))
        msg.value = math.nan if rng.random() < 0.5 else -1.0
    elif kind == 4 and decided > 0:
        msg.stage = int(rng.integers(0, decided))  # an already decided stage: its command is sent again
        msg.valid = False
    elif kind == 4:
        msg.stage = stages + int(rng.integers(1000))
    else:
        msg.stage = int(rng.integers(0, stages))
        msg.carrier_id = "" if rng.random() < 0.5 else carrier * 100
        msg.position.x = 1e308


def run(
    carriers: int,
    stages: int,
    passengers: int,
    junk: int,
    seed: int,
    workdir: Path,
    resend_period: float = 1.0,
) -> dict[str, Any]:
    """One flood run; returns the measured figures (see the module docstring). A carrier whose
    point got no command within `resend_period` seconds sends it again (as the replay does)."""
    import rclpy
    from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    from marsupial_deploy_ros.demo import node_command, reserved_domain_id, ros_env, write_params
    from marsupial_deploy_ros.nodes.common import qos_commands, qos_points

    ids = [f"c{i}" for i in range(carriers)]
    rng = np.random.default_rng(seed)
    values = rng.poisson(4.0, size=(carriers, stages)).astype(float)
    params = {
        "carrier_ids": ids,
        "passengers": [passengers] * carriers,
        "num_stages": stages,
        "prior": "poisson:lam=4",
        "algorithm": "ssap",
        "stage_timeout": 600.0,  # nothing may be decided by timeout: only real points decide
        "exit_when_finished": True,
    }
    with reserved_domain_id() as domain:
        env = ros_env(domain)
        pfile = write_params(workdir / "planner.yaml", "deploy_planner", params)
        log = open(workdir / "planner.log", "w+")
        planner = subprocess.Popen(
            [*node_command("deploy_planner"), "--ros-args", "--params-file", str(pfile)],
            env=env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        context = Context()
        rclpy.init(context=context, domain_id=domain)
        try:
            node = rclpy.create_node("flood_driver", context=context)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            qos = qos_points(stages, carriers)
            real = {c: node.create_publisher(DecisionPoint, f"/{c}/decision_point", qos) for c in ids}
            attack = {c: node.create_publisher(DecisionPoint, f"/{c}/decision_point", qos) for c in ids}
            received: dict[tuple[str, int], list[Any]] = {}
            last = [0.0]

            def on_command(msg: Any) -> None:
                received.setdefault((msg.carrier_id, int(msg.stage)), []).append(msg)
                last[0] = time.perf_counter()

            cqos = qos_commands(stages)
            subs = [
                node.create_subscription(DeployCommand, f"/{c}/deploy_command", on_command, cqos) for c in ids
            ]
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not (
                all(p.get_subscription_count() > 0 for p in (*real.values(), *attack.values()))
                and all(s.get_publisher_count() > 0 for s in subs)
            ):
                executor.spin_once(timeout_sec=0.1)
                if planner.poll() is not None:
                    raise RuntimeError("planner exited: " + (workdir / "planner.log").read_text()[-2000:])
            time.sleep(1.0)  # the planner activates right after its topics appear
            per_point = junk / max(1, carriers * stages)
            owed = 0.0
            sent_junk = sent_real = 0
            msg = DecisionPoint()
            start = time.perf_counter()
            for j in range(stages):
                for c, cid in enumerate(ids):
                    owed += per_point
                    done = next(k for k in range(stages + 1) if (cid, k) not in received)
                    while owed >= 1.0:
                        junk_point(rng, msg, cid, stages, done)
                        attack[cid].publish(msg)
                        sent_junk += 1
                        owed -= 1.0
                    point = DecisionPoint(carrier_id=cid, stage=j, valid=True, value=float(values[c, j]))
                    point.passengers_remaining = passengers
                    point.position.x, point.position.y = float(j), float(c)
                    real[cid].publish(point)
                    sent_real += 1
                    executor.spin_once(timeout_sec=0.0)
            sent_seconds = time.perf_counter() - start
            deadline = time.monotonic() + 600
            next_resend = time.monotonic() + resend_period
            resent = 0
            while len(received) < carriers * stages and time.monotonic() < deadline:
                executor.spin_once(timeout_sec=0.05)
                if planner.poll() is not None:
                    executor.spin_once(timeout_sec=0.5)
                    break
                if time.monotonic() >= next_resend:  # as the replay does: re-send until a command arrives
                    next_resend = time.monotonic() + resend_period
                    for c, cid in enumerate(ids):
                        j = next((k for k in range(stages) if (cid, k) not in received), None)
                        if j is not None:
                            point = DecisionPoint(carrier_id=cid, stage=j, valid=True)
                            point.value, point.passengers_remaining = float(values[c, j]), passengers
                            point.position.x, point.position.y = float(j), float(c)
                            real[cid].publish(point)
                            resent += 1
            elapsed = max(last[0] - start, 1e-9)
            try:
                planner.wait(timeout=60)
            except subprocess.TimeoutExpired:
                planner.kill()
                planner.wait()
        finally:
            if planner.poll() is None:
                planner.kill()
                planner.wait()
            context.try_shutdown()
        log.seek(0)
        text = log.read()
        log.close()
    deployed = np.zeros((carriers, stages), dtype=bool)
    for (cid, j), msgs in received.items():
        deployed[ids.index(cid), j] = msgs[0].deploy
    counters = _counters(text)
    handled = counters.get("points", sent_junk + sent_real)
    return {
        "junk": sent_junk,
        "real": sent_real,
        "resent": resent,
        "send_seconds": sent_seconds,
        "seconds": elapsed,
        "decided": len(received),
        "repeats": sum(len(v) - 1 for v in received.values()),
        "deployed_per_carrier": deployed.sum(axis=1).tolist(),
        "every_passenger": bool(np.all(deployed.sum(axis=1) == passengers)),
        "counters": counters,
        "rate": handled / elapsed,
        "planner_rc": planner.returncode,
        "log_lines": text.count("\n"),
    }


def _counters(log: str) -> dict[str, int]:
    """The planner's final counters from its 'mission finished' log line (counters=...)."""
    for line in reversed(log.splitlines()):
        if "counters " in line:
            out = {}
            for item in line.split("counters ", 1)[1].split():
                key, _, value = item.partition("=")
                if value.strip(",").isdigit():
                    out[key] = int(value.strip(","))
            return out
    return {}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--carriers", type=int, default=2)
    parser.add_argument("--stages", type=int, default=10)
    parser.add_argument("--passengers", type=int, default=2)
    parser.add_argument("--junk", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # never DDS traffic off this host
    with tempfile.TemporaryDirectory(prefix="flood_") as tmp:
        r = run(args.carriers, args.stages, args.passengers, args.junk, args.seed, Path(tmp))
    n = args.carriers * args.stages
    print(f"sent        {r['junk']} junk + {r['real']} real points in {r['send_seconds']:.2f} s")
    print(f"re-sent     {r['resent']} real points (no command within 1 s)")
    print(f"decided     {r['decided']}/{n} (carrier, stage) pairs, {r['repeats']} repeated commands")
    print(f"deployed    {r['deployed_per_carrier']} (every passenger: {r['every_passenger']})")
    print(f"planner     {r['counters']}, {r['log_lines']} log lines, exit {r['planner_rc']}")
    print(f"time        {r['seconds']:.2f} s from the first point sent to the last command received")
    print(f"rate        {r['rate']:.0f} points/s handled by the planner (sustained, mostly rejections)")
    return 0 if r["decided"] == n and r["every_passenger"] else 1


if __name__ == "__main__":
    sys.exit(main())
