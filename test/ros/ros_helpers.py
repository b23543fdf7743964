"""Shared helpers of the ROS tests: a small mission written both as recording and scenario,
executor spinning, and the decisions of `marsupial-deploy evaluate` on the same observations."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from marsupial_deploy_ros.demo import write_scenario
from marsupial_deploy_ros.io.bags import write_decision_points
from marsupial_deploy_ros.io.messages import DecisionPointRecord, DeployCommandRecord


def mission_params(carriers: Sequence[str] = ("a", "b"), **extra: object) -> dict[str, object]:
    """deploy_planner parameters of a small two-carrier ssap mission, with `extra` overriding."""
    return {
        "carrier_ids": list(carriers),
        "passengers": [1, 2],
        "num_stages": 4,
        "algorithm": "ssap",
        "prior": "poisson:lam=4",
        **extra,
    }


def make_mission(
    tmp_path: Path,
    carriers: Sequence[str] = ("a", "b", "c"),
    stages: int = 6,
    passengers: Sequence[int] = (2, 2, 1),
    seed: int = 11,
    storage: str = "mcap",
    prior: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A mission with invalid stages and position overlaps, as recording + scenario file."""
    rng = np.random.default_rng(seed)
    c_n = len(carriers)
    values = rng.poisson(4.0, size=(c_n, stages)).astype(float)
    valid = np.ones((c_n, stages), dtype=bool)
    valid[0, 0] = False  # late start
    valid[c_n - 1, stages - 1] = False  # finished early
    values[~valid] = np.nan
    positions = np.zeros((c_n, stages, 3))
    for c in range(c_n):
        positions[c, :, 0] = np.arange(stages) * 3.0
        # even stages: neighbours 1.5 m apart (overlap at conflict_radius 2); odd stages: 10 m apart
        positions[c, :, 1] = np.where(np.arange(stages) % 2 == 0, 1.5 * c, 10.0 * c)
    records = []
    for j in range(stages):
        for c, cid in enumerate(carriers):
            records.append(
                DecisionPointRecord(
                    stamp_ns=10**18 + j * 10**8 + c * 10**6,
                    carrier_id=cid,
                    stage=j,
                    valid=bool(valid[c, j]),
                    value=0.0 if np.isnan(values[c, j]) else float(values[c, j]),
                    position=tuple(float(v) for v in positions[c, j]),
                    passengers_remaining=int(passengers[c]),
                )
            )
    suffix = ".mcap" if storage == "mcap" else ".db3"
    bag = write_decision_points(tmp_path / f"mission{suffix}", records, storage=storage)
    scenario = {
        "name": "test_mission",
        "carriers": list(carriers),
        "passengers": dict(zip(carriers, (int(p) for p in passengers), strict=True)),
        "stages": stages,
        "prior": prior or {"family": "poisson", "lam": 4.0},
        "conflict_radius": 2.0,
        "positions": {cid: positions[c].tolist() for c, cid in enumerate(carriers)},
        "observations": {
            cid: [None if np.isnan(v) else int(v) for v in values[c]] for c, cid in enumerate(carriers)
        },
    }
    scen = tmp_path / "mission.yaml"
    write_scenario(scen, scenario, "test mission")
    return {
        "bag": bag,
        "scenario": scen,
        "carriers": tuple(carriers),
        "passengers": np.asarray(passengers),
        "valid": valid,
        "values": values,
        "records": records,
        "stages": stages,
    }


def spin_until(executor: Any, done: Callable[[], bool], timeout: float = 60.0) -> bool:
    """Spin the executor until done() or timeout; returns done()."""
    deadline = time.monotonic() + timeout
    while not done() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.05)
    return done()


def shutdown_executor(executor: Any) -> None:
    """Shut `executor` down after the callbacks it still runs; raise the first one that failed.

    rclpy's MultiThreadedExecutor keeps running the callbacks its last spin handed to its thread
    pool, and Executor.shutdown does not wait for them: one cut off by the shutdown (its guard
    condition destroyed, then its nodes) fails with an exception nobody fetches, which rclpy prints
    when the garbage collector finds it, into the output of whichever test runs then. So the pool
    is drained first (its nodes and the guard still live), then the executor shut down, and the
    callbacks' own exceptions come out here instead of never.
    """
    pool = getattr(executor, "_executor", None)  # MultiThreadedExecutor's ThreadPoolExecutor
    if pool is not None:
        pool.shutdown(wait=True)
    executor.shutdown()
    for handler in getattr(executor, "_futures", ()):
        if handler.done() and handler.exception() is not None:
            raise handler.exception()


def deployments_of(
    commands: Sequence[DeployCommandRecord], carriers: Sequence[str], stages: int
) -> np.ndarray:
    """(C, N) bool from commands (first per (carrier, stage))."""
    out = np.zeros((len(carriers), stages), dtype=bool)
    seen = set()
    for r in commands:
        if (r.carrier_id, r.stage) in seen:
            continue
        seen.add((r.carrier_id, r.stage))
        out[carriers.index(r.carrier_id), r.stage] = r.deploy
    return out


def evaluate_deployments(
    scenario: Path, algorithm: str, seed: int, tmp_path: Path, iterations: int | None = None
) -> np.ndarray:
    """Deployments of `marsupial-deploy evaluate SCENARIO --algorithm A --seed S --json` (trial 0)."""
    from marsupial_deploy_ros.cli import main as cli_main
    from marsupial_deploy_ros.io.specs import load_scenario

    out = tmp_path / f"evaluate_{algorithm}.json"
    argv = ["evaluate", str(scenario), "--algorithm", algorithm, "--seed", str(seed), "--json", str(out)]
    if iterations:
        argv += ["--iterations", str(iterations)]
    assert cli_main(argv) == 0
    data = json.loads(out.read_text())
    problem = load_scenario(scenario).problem
    carriers = list(problem.carriers)
    dep = np.zeros((len(carriers), problem.stages), dtype=bool)
    for cid, j in data["trials"][0]["deployments"]:
        dep[carriers.index(cid), int(j)] = True
    return dep
