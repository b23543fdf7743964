"""carrier_simulator: the thesis's 2D Poisson world, live (for runs without recordings).

Features of interest lie in the plane as a stationary Poisson point process. Each carrier drives
a path of decision points; at stage j it counts the features within ``sensing_radius`` of its
position, so every value is Poisson(lam) distributed (lam = intensity * pi * sensing_radius**2),
and points whose sensing disks intersect share features (the thesis's overlaps: the planner's
``conflict_radius`` = 2 * sensing_radius). The ROS-free part (`PoissonWorld`, `carrier_paths`,
`simulate_mission`) also generates the shipped synthetic recording.

The node publishes one DecisionPoint per carrier per stage on ``/<carrier_id>/decision_point``,
counts down ``passengers_remaining`` on every deploy command it receives on
``/<carrier_id>/deploy_command``, and moves to the next stage when every carrier's command arrived
(``lockstep``) or after ``period`` seconds.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from marsupial_deploy_ros.io.messages import (
    DecisionPointRecord,
    command_from_msg,
    decision_point_topic,
    deploy_command_topic,
    fill_point,
)
from marsupial_deploy_ros.ros_common import (
    NodeParameter,
    declare_parameters,
    params_files_overrides,
    reliable_qos,
    run_node,
    with_overrides,
)

NODE_NAME = "carrier_simulator"


@dataclass(frozen=True)
class PoissonWorld:
    """Feature locations (K, 2) of a stationary Poisson point process, and the sensing radius."""

    features: np.ndarray
    sensing_radius: float

    @classmethod
    def sample(
        cls, rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, lam: float, sensing_radius: float
    ) -> PoissonWorld:
        """Features in the box [lo, hi] with intensity lam / (pi r^2) (lam = mean count per disk)."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        intensity = lam / (math.pi * sensing_radius**2)
        area = float(np.prod(hi - lo))
        count = int(rng.poisson(intensity * area))
        return cls(rng.uniform(lo, hi, size=(count, 2)), float(sensing_radius))

    def count(self, xy: Sequence[float]) -> int:
        """Number of features within the sensing radius of xy."""
        if self.features.size == 0:
            return 0
        d2 = np.sum((self.features - np.asarray(xy[:2], float)) ** 2, axis=1)
        return int(np.count_nonzero(d2 <= self.sensing_radius**2))


def carrier_paths(
    carriers: int,
    stages: int,
    rng: np.random.Generator,
    step: float = 2.5,
    spread: float = 0.6,
    turn_std: float = 0.25,
) -> np.ndarray:
    """(C, N, 3) decision points: carriers leave the origin fanned out by `spread` radians and
    drive `step` metres per stage, turning by N(0, turn_std) radians at each stage (z = 0)."""
    out = np.zeros((carriers, stages, 3))
    for c in range(carriers):
        heading = (c - (carriers - 1) / 2) * spread
        xy = np.zeros(2)
        for j in range(stages):
            xy = xy + step * np.array([math.cos(heading), math.sin(heading)])
            out[c, j, :2] = xy
            heading += rng.normal(0.0, turn_std)
    return out


@dataclass
class SimulatedMission:
    """Values (C, N) (NaN where invalid), validity (C, N), positions (C, N, 3) of one world."""

    values: np.ndarray
    valid: np.ndarray
    positions: np.ndarray
    world: PoissonWorld


def simulate_mission(
    carriers: int,
    stages: int,
    lam: float,
    seed: int,
    sensing_radius: float = 1.0,
    step: float = 2.5,
    spread: float = 0.6,
    turn_std: float = 0.25,
    invalid_probability: float = 0.0,
    invalid: np.ndarray | None = None,
) -> SimulatedMission:
    """A whole mission of the 2D Poisson world, deterministic in `seed`.

    `invalid` ((C, N) bool) forces invalid stages (e.g. a late start); `invalid_probability`
    marks further stages invalid at random.
    """
    rng = np.random.default_rng(seed)
    positions = carrier_paths(carriers, stages, rng, step, spread, turn_std)
    xy = positions[..., :2].reshape(-1, 2)
    margin = sensing_radius + 1e-9
    world = PoissonWorld.sample(rng, xy.min(axis=0) - margin, xy.max(axis=0) + margin, lam, sensing_radius)
    values = np.array([[float(world.count(positions[c, j])) for j in range(stages)] for c in range(carriers)])
    valid = rng.random((carriers, stages)) >= invalid_probability
    if invalid is not None:
        valid &= ~np.asarray(invalid, dtype=bool)
    values[~valid] = np.nan
    return SimulatedMission(values, valid, positions, world)


SimParameter = NodeParameter  # one simulator parameter


PARAMETERS: tuple[SimParameter, ...] = (
    SimParameter("carrier_ids", ["c0", "c1", "c2"], "carrier ids (one topic namespace each)"),
    SimParameter("passengers", [3], "passengers per carrier (one value = every carrier)"),
    SimParameter("num_stages", 10, "decision points per carrier"),
    SimParameter("lam", 4.0, "mean number of features in one sensing disk (Poisson lam)"),
    SimParameter("sensing_radius", 1.0, "sensing disk radius in metres (overlap when 2 r apart)"),
    SimParameter("step", 2.5, "metres between a carrier's decision points"),
    SimParameter("spread", 0.6, "radians between neighbouring carriers' initial headings"),
    SimParameter("turn_std", 0.25, "standard deviation of the heading change per stage (radians)"),
    SimParameter("invalid_probability", 0.0, "probability that a decision point is invalid"),
    SimParameter("seed", 0, "world seed"),
    SimParameter("period", 1.0, "seconds per stage (without lockstep, or as its timeout)"),
    SimParameter("lockstep", True, "next stage as soon as every carrier's command arrived"),
    SimParameter("start_delay", 1.0, "seconds to wait for subscribers before stage 0"),
    SimParameter("exit_when_finished", True, "exit after the last stage's commands (or period)"),
)


class SimulatorError(Exception):
    """Bad simulator parameter (one line naming it)."""


def simulator_config(params: Mapping[str, Any]) -> dict[str, Any]:
    """Validated simulator parameters (defaults filled in)."""
    known = {p.name: p for p in PARAMETERS}
    for key in params:
        if key not in known:
            raise SimulatorError(f"parameter '{key}': unknown parameter (known: {', '.join(known)})")
    v = {name: params.get(name, p.default) for name, p in known.items()}
    ids = v["carrier_ids"]
    if (
        isinstance(ids, str)
        or not isinstance(ids, list | tuple)
        or not ids
        or not all(isinstance(c, str) and c for c in ids)
    ):
        raise SimulatorError(f"parameter 'carrier_ids': expected a non-empty list of ids, got {ids!r}")
    if len(set(ids)) != len(ids):
        raise SimulatorError("parameter 'carrier_ids': duplicate carrier id")
    pas = v["passengers"]
    pas = [pas] if isinstance(pas, int) and not isinstance(pas, bool) else pas
    if not isinstance(pas, list | tuple) or not all(
        isinstance(p, int) and not isinstance(p, bool) for p in pas
    ):
        raise SimulatorError(f"parameter 'passengers': expected integers, got {v['passengers']!r}")
    if len(pas) == 1:
        pas = list(pas) * len(ids)
    if len(pas) != len(ids) or any(p < 0 for p in pas):
        raise SimulatorError(f"parameter 'passengers': need {len(ids)} values >= 0, got {v['passengers']!r}")
    v["carrier_ids"], v["passengers"] = [str(c) for c in ids], [int(p) for p in pas]
    for name in ("num_stages", "seed"):
        if (
            isinstance(v[name], bool)
            or not isinstance(v[name], int)
            or v[name] < (1 if name == "num_stages" else 0)
        ):
            raise SimulatorError(
                f"parameter '{name}': expected an integer >= 0 (stages >= 1), got {v[name]!r}"
            )
    for name in (
        "lam",
        "sensing_radius",
        "step",
        "spread",
        "turn_std",
        "invalid_probability",
        "period",
        "start_delay",
    ):
        x = v[name]
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x) or x < 0:
            raise SimulatorError(f"parameter '{name}': expected a finite number >= 0, got {x!r}")
        v[name] = float(x)
    if v["lam"] <= 0 or v["sensing_radius"] <= 0 or v["period"] <= 0:
        raise SimulatorError("parameter 'lam' / 'sensing_radius' / 'period': must be > 0")
    if v["invalid_probability"] > 1:
        raise SimulatorError(f"parameter 'invalid_probability': must be <= 1, got {v['invalid_probability']}")
    for name in ("lockstep", "exit_when_finished"):
        if not isinstance(v[name], bool):
            raise SimulatorError(f"parameter '{name}': expected true or false, got {v[name]!r}")
    return v


def _make_node_class() -> type:
    from marsupial_deploy_msgs.msg import DecisionPoint, DeployCommand
    from rclpy.node import Node

    class SimulatorNode(Node):
        """Publishes the simulated mission stage by stage; reacts to deploy commands."""

        def __init__(self, overrides: Mapping[str, Any] | None = None, **node_kwargs: Any) -> None:
            super().__init__(NODE_NAME, **with_overrides(overrides, node_kwargs))
            params = declare_parameters(self, PARAMETERS)
            self.cfg = simulator_config(params)
            ids = self.cfg["carrier_ids"]
            n = self.cfg["num_stages"]
            self.mission = simulate_mission(
                len(ids),
                n,
                self.cfg["lam"],
                self.cfg["seed"],
                self.cfg["sensing_radius"],
                self.cfg["step"],
                self.cfg["spread"],
                self.cfg["turn_std"],
                self.cfg["invalid_probability"],
            )
            depth = max(100, 2 * n)
            qos = reliable_qos(depth, transient_local=False)  # QoSProfile's default durability
            cmd_qos = reliable_qos(depth, transient_local=True)
            self._pubs = {c: self.create_publisher(DecisionPoint, decision_point_topic(c), qos) for c in ids}
            self._subs = [
                self.create_subscription(DeployCommand, deploy_command_topic(c), self._on_command, cmd_qos)
                for c in ids
            ]
            self._msg_type = DecisionPoint
            self.remaining = dict(zip(ids, self.cfg["passengers"], strict=True))
            self.deployments: dict[tuple[str, int], bool] = {}
            self.commands: set[tuple[str, int]] = set()
            self.stage = -1
            self.done = False
            self._stage_start = time.monotonic() + self.cfg["start_delay"] - self.cfg["period"]
            self.create_timer(0.02, self._step)

        def _on_command(self, msg: Any) -> None:
            try:
                cmd = command_from_msg(msg)
            except Exception as exc:
                self.get_logger().error(f"unreadable DeployCommand ignored: {exc!r}")
                return
            key = (cmd.carrier_id, cmd.stage)
            if cmd.carrier_id not in self.remaining or key in self.commands:
                return  # unknown carrier or a repeated (idempotent) command
            self.commands.add(key)
            if cmd.deploy:
                if self.remaining[cmd.carrier_id] <= 0:
                    self.get_logger().error(f"{cmd.carrier_id}: deploy at stage {cmd.stage} with none left")
                    return
                self.remaining[cmd.carrier_id] -= 1
                self.deployments[key] = True
                self.get_logger().info(
                    f"{cmd.carrier_id} deployed a passenger at stage {cmd.stage} (value {cmd.value:g}); "
                    f"{self.remaining[cmd.carrier_id]} left"
                )

        def _step(self) -> None:
            if self.done:
                return
            now = time.monotonic()
            ids = self.cfg["carrier_ids"]
            answered = self.stage >= 0 and all((c, self.stage) in self.commands for c in ids)
            if not ((self.cfg["lockstep"] and answered) or now - self._stage_start >= self.cfg["period"]):
                return
            if self.stage + 1 >= self.cfg["num_stages"]:
                self.done = True
                self.get_logger().info(f"mission over; passengers left {self.remaining}")
                return
            self.stage += 1
            self._stage_start = now
            for c, cid in enumerate(ids):
                j = self.stage
                value = self.mission.values[c, j]
                record = DecisionPointRecord(
                    stamp_ns=time.time_ns(),
                    carrier_id=cid,
                    stage=j,
                    valid=bool(self.mission.valid[c, j]),
                    value=0.0 if math.isnan(value) else float(value),
                    position=tuple(float(v) for v in self.mission.positions[c, j]),
                    passengers_remaining=self.remaining[cid],
                )
                self._pubs[cid].publish(fill_point(self._msg_type(), record))

    return SimulatorNode


def _spin(node: Any, rclpy: Any) -> int:
    """Spin until shutdown, or until the mission is over when exit_when_finished."""
    while rclpy.ok() and not (node.done and node.cfg["exit_when_finished"]):
        rclpy.spin_once(node, timeout_sec=0.05)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Console script carrier_simulator."""
    parser = argparse.ArgumentParser(prog=NODE_NAME, description="2D Poisson world carrier simulator.")
    parser.add_argument("--params-file", action="append", default=[], help="ROS 2 params file; may repeat")
    return run_node(
        NODE_NAME,
        argv,
        parser,
        lambda args: params_files_overrides(args.params_file, NODE_NAME),
        lambda overrides: _make_node_class()(overrides),
        (SimulatorError,),
        _spin,
    )


if __name__ == "__main__":
    sys.exit(main())
