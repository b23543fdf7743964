"""`make demo`: the shipped recording through the planner and replay nodes, beside the baselines.

Runs ``deploy_planner`` and ``decision_point_replay`` as separate processes (loopback DDS, a free
ROS_DOMAIN_ID), then reads the commands they exchanged from ``out/deploy_commands.mcap``, prints a
per-stage table of values and decisions and the captured reward beside ssap / random / oracle
(from planning.evaluation on the same observations), and writes ``out/demo.png``.

The recording is the SubT Alpha one when shipped (data/subt_alpha_team.mcap), else the
synthetic one (data/demo_synthetic.mcap), each with its scenario file config/scenarios/<name>.yaml
holding the same observations. ``python -m marsupial_deploy_ros.demo --regenerate`` rewrites the
synthetic pair from `synthetic_demo` (deterministic).
"""

from __future__ import annotations

import argparse
import contextlib
import fcntl
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from marsupial_deploy_ros.io.bags import read_deploy_commands, read_mission, write_decision_points
from marsupial_deploy_ros.io.messages import DecisionPointRecord
from marsupial_deploy_ros.mission.config import DEFAULT_ALGORITHM

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_DIR = PACKAGE_DIR.parent
DATA_DIR = PACKAGE_DIR / "data"
SYNTHETIC_NAME = "demo_synthetic"
SUBT_NAMES = ("subt_alpha_team",)
DEMO_ITERATIONS = 0  # 0 = the planner's default budget (what plain `evaluate` uses)
DEMO_SEED = 0

# The synthetic mission: 3 carriers x 10 stages of the 2D Poisson world (lam 4, sensing radius 1 m,
# overlaps where sensing disks intersect: conflict_radius 2 m); c2 starts two stages late and c0's
# last stage is past its goal (invalid padding).
SYNTHETIC = {
    "carriers": ("c0", "c1", "c2"),
    "passengers": 3,
    "stages": 10,
    "lam": 4.0,
    "sensing_radius": 1.0,
    "conflict_radius": 2.0,
    "seed": 0,
    "invalid": {"c2": [0, 1], "c0": [9]},
}


# --------------------------------------------------------------------------- data locations


def scenario_dir() -> Path:
    """config/scenarios of the source tree, or of the installed share/ directory."""
    here = REPO_DIR / "config" / "scenarios"
    if here.is_dir():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("marsupial_deploy_ros")) / "config" / "scenarios"
    except Exception:
        return here


def shipped_recording(name: str | None = None) -> tuple[Path, Path]:
    """(recording, scenario) of the demo: SubT Alpha if shipped, else the synthetic one."""
    names = [name] if name else [*SUBT_NAMES, SYNTHETIC_NAME]
    for candidate in names:
        bag, scen = DATA_DIR / f"{candidate}.mcap", scenario_dir() / f"{candidate}.yaml"
        if bag.exists() and scen.exists():
            return bag, scen
    raise FileNotFoundError(f"no shipped recording among {names} (looked in {DATA_DIR})")


# --------------------------------------------------------------------------- synthetic recording


def synthetic_demo(seed: int | None = None) -> tuple[list[DecisionPointRecord], dict[str, Any]]:
    """The synthetic demo mission: DecisionPoint records and the scenario dict (same observations)."""
    from marsupial_deploy_ros.simulator_node import simulate_mission

    spec = SYNTHETIC
    carriers = spec["carriers"]
    c_n, n = len(carriers), spec["stages"]
    invalid = np.zeros((c_n, n), dtype=bool)
    for cid, stages in spec["invalid"].items():
        invalid[carriers.index(cid), stages] = True
    mission = simulate_mission(
        c_n,
        n,
        spec["lam"],
        spec["seed"] if seed is None else seed,
        sensing_radius=spec["sensing_radius"],
        invalid=invalid,
    )
    positions = np.round(mission.positions, 3)
    records: list[DecisionPointRecord] = []
    t0 = 1_700_000_000 * 10**9
    for j in range(n):
        for c, cid in enumerate(carriers):
            ok = bool(mission.valid[c, j])
            records.append(
                DecisionPointRecord(
                    stamp_ns=t0 + j * 10**9 + c * 10**6,
                    carrier_id=cid,
                    stage=j,
                    valid=ok,
                    value=float(mission.values[c, j]) if ok else 0.0,
                    position=tuple(float(v) for v in positions[c, j]),
                    passengers_remaining=spec["passengers"],
                )
            )
    scenario = {
        "name": SYNTHETIC_NAME,
        "carriers": list(carriers),
        "passengers": spec["passengers"],
        "stages": n,
        "prior": {"family": "poisson", "lam": spec["lam"]},
        "conflict_radius": spec["conflict_radius"],
        "positions": {cid: [[float(v) for v in p] for p in positions[c]] for c, cid in enumerate(carriers)},
        "observations": {
            cid: [None if not mission.valid[c, j] else int(mission.values[c, j]) for j in range(n)]
            for c, cid in enumerate(carriers)
        },
    }
    return records, scenario


def write_scenario(path: Path, scenario: dict[str, Any], header: str) -> None:
    """A scenario YAML file with a comment header (flow style for the per-stage lists)."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    body = yaml.safe_dump(scenario, sort_keys=False, default_flow_style=None, width=200)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n" + body)


def write_synthetic_demo(recording: Path | None = None, scenario: Path | None = None) -> tuple[Path, Path]:
    """Regenerate data/demo_synthetic.mcap and config/scenarios/demo_synthetic.yaml."""
    recording = recording or DATA_DIR / f"{SYNTHETIC_NAME}.mcap"
    scenario = scenario or REPO_DIR / "config" / "scenarios" / f"{SYNTHETIC_NAME}.yaml"
    records, scen = synthetic_demo()
    recording.parent.mkdir(parents=True, exist_ok=True)
    write_decision_points(recording, records)
    header = (
        "Synthetic demo mission (2D Poisson world, thesis ch. 4): the observations of\n"
        "marsupial_deploy_ros/data/demo_synthetic.mcap. Regenerate both with:\n"
        "  python -m marsupial_deploy_ros.demo --regenerate"
    )
    write_scenario(scenario, scen, header)
    return recording, scenario


# --------------------------------------------------------------------------- ROS environment


DOMAIN_LOCK_DIR = Path(tempfile.gettempdir()) / "marsupial_deploy_ros_domains"


@contextlib.contextmanager
def reserved_domain_id(first: int = 1, last: int = 100) -> Iterator[int]:
    """A ROS_DOMAIN_ID no other process of this machine holds (flock'd file) while in the block."""
    DOMAIN_LOCK_DIR.mkdir(parents=True, exist_ok=True)
    span = last - first + 1
    offset = (os.getpid() * 7919 + time.monotonic_ns()) % span
    for k in range(span):
        domain = first + (offset + k) % span
        handle = open(DOMAIN_LOCK_DIR / f"{domain}.lock", "w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        try:
            yield domain
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)
            handle.close()
        return
    raise RuntimeError(f"no free ROS_DOMAIN_ID in {first}..{last}")


def ros_env(domain: int) -> dict[str, str]:
    """Environment for node processes: loopback discovery, the domain, unbuffered output."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


def node_command(script: str) -> list[str]:
    """The console script next to this Python (the venv's bin/), else `python -m` the module."""
    exe = Path(sys.executable).parent / script
    if exe.exists():
        return [str(exe)]
    module = {
        "deploy_planner": "planner_node",
        "decision_point_replay": "replay_node",
        "carrier_simulator": "simulator_node",
    }[script]
    return [sys.executable, "-m", f"marsupial_deploy_ros.{module}"]


def write_params(path: Path, node: str, params: dict[str, Any]) -> Path:
    """A ROS 2 params file for one node."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump({node: {"ros__parameters": params}}, sort_keys=False))
    return path


def run_nodes(
    bag: Path,
    planner_params: dict[str, Any],
    output: Path,
    workdir: Path,
    replay_params: dict[str, Any] | None = None,
    timeout: float = 300.0,
) -> tuple[int, int, str, str]:
    """Start deploy_planner and decision_point_replay as processes; wait for the replay to finish.

    Returns (replay exit status, planner exit status, replay output, planner output).
    """
    planner_file = write_params(
        workdir / "planner_params.yaml", "deploy_planner", {"exit_when_finished": True, **planner_params}
    )
    replay_file = write_params(
        workdir / "replay_params.yaml",
        "decision_point_replay",
        {"bag": str(bag), "output": str(output), "mode": "lockstep", **(replay_params or {})},
    )
    with reserved_domain_id() as domain:
        env = ros_env(domain)
        planner_log = open(workdir / "planner.log", "w+")
        replay_log = open(workdir / "replay.log", "w+")
        planner = subprocess.Popen(
            [*node_command("deploy_planner"), "--ros-args", "--params-file", str(planner_file)],
            env=env,
            stdout=planner_log,
            stderr=subprocess.STDOUT,
        )
        replay = subprocess.Popen(
            [*node_command("decision_point_replay"), "--ros-args", "--params-file", str(replay_file)],
            env=env,
            stdout=replay_log,
            stderr=subprocess.STDOUT,
        )
        deadline = time.monotonic() + timeout
        while replay.poll() is None:
            if planner.poll() is not None or time.monotonic() > deadline:
                replay.terminate()  # the planner died (bad config?) or the run hangs: stop the replay
                try:
                    replay.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    replay.kill()
                break
            time.sleep(0.1)
        replay_rc = replay.wait()
        try:
            planner_rc = planner.wait(timeout=15)
        except subprocess.TimeoutExpired:
            planner.terminate()
            try:
                planner_rc = planner.wait(timeout=10)
            except subprocess.TimeoutExpired:
                planner.kill()
                planner_rc = planner.wait()
        planner_log.seek(0)
        replay_log.seek(0)
        texts = replay_log.read(), planner_log.read()
        planner_log.close()
        replay_log.close()
    return replay_rc, planner_rc, texts[0], texts[1]


# --------------------------------------------------------------------------- analysis


def commands_to_arrays(path: Path, carriers: Sequence[str], stages: int) -> dict[str, np.ndarray]:
    """deploy (C, N) bool and threshold / expected_reward (C, N) from a DeployCommand recording."""
    index = {c: i for i, c in enumerate(carriers)}
    deploy = np.zeros((len(carriers), stages), dtype=bool)
    threshold = np.full((len(carriers), stages), np.nan)
    seen = np.zeros((len(carriers), stages), dtype=bool)
    for r in read_deploy_commands(path):
        c = index.get(r.carrier_id)
        if c is None or not 0 <= r.stage < stages or seen[c, r.stage]:
            continue
        seen[c, r.stage] = True
        deploy[c, r.stage] = r.deploy
        threshold[c, r.stage] = r.threshold
    return {"deploy": deploy, "threshold": threshold, "seen": seen}


def baselines(scenario: Any, observations: np.ndarray, seed: int, algorithm: str, iterations: int) -> dict:
    """Reward and deployments of the node's algorithm and mcts_ssap / ssap / random / oracle via evaluate."""
    from marsupial_deploy_ros.planning.evaluation import evaluate

    out: dict[str, Any] = {}
    for name in dict.fromkeys((algorithm, "mcts_ssap", "ssap", "random", "oracle")):
        iters = iterations if iterations and name == algorithm else None
        res = evaluate(scenario.problem, name, [observations], seed, iterations=iters)
        out[name] = {"reward": float(res.mean_reward), "deployments": res.trials[0].deployments}
    return out


def ssap_thresholds(problem: Any, deploy: np.ndarray) -> np.ndarray:
    """(C, N) SSAP threshold each carrier faced at each stage given the node's deployments."""
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    c_n, n = deploy.shape
    out = np.full((c_n, n), np.nan)
    for c in range(c_n):
        valid_stages = [j for j in range(n) if problem.valid[c, j]]
        priors = [problem.priors[c][j] for j in valid_stages]
        if not priors:
            continue
        table = compute_thresholds(priors, len(priors), int(problem.passengers[c])).table
        left = int(problem.passengers[c])
        for k, j in enumerate(valid_stages):
            remaining_valid = len(valid_stages) - k
            if 0 < left < remaining_valid:
                out[c, j] = float(table[remaining_valid, left])
            if deploy[c, j]:
                left -= 1
    return out


def format_table(carriers: Sequence[str], values: np.ndarray, deploy: np.ndarray) -> str:
    """Per-stage table: value of each carrier's point, '*' where the planner deployed, '-' invalid."""
    head = "stage | " + " | ".join(f"{c:>8}" for c in carriers)
    lines = [head, "-" * len(head)]
    for j in range(values.shape[1]):
        cells = []
        for c in range(len(carriers)):
            v = values[c, j]
            cell = "-" if math.isnan(v) else f"{v:g}" + (" *" if deploy[c, j] else "  ")
            cells.append(f"{cell:>8}")
        lines.append(f"{j:>5} | " + " | ".join(cells))
    return "\n".join(lines)


def plot(
    path: Path,
    carriers: Sequence[str],
    values: np.ndarray,
    thresholds: np.ndarray,
    deploy: np.ndarray,
    title: str,
) -> None:
    """Values, thresholds and deployments per carrier (one panel each)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c_n, n = values.shape
    fig, axes = plt.subplots(c_n, 1, figsize=(8, 2.2 * c_n + 0.6), sharex=True, squeeze=False)
    stages = np.arange(n)
    for c, ax in enumerate(axes[:, 0]):
        ax.plot(stages, values[c], "o-", color="tab:blue", label="value")
        ax.step(stages, thresholds[c], where="mid", color="tab:orange", label="SSAP threshold")
        hit = deploy[c]
        ax.plot(stages[hit], values[c][hit], "*", markersize=16, color="tab:green", label="deployed")
        bad = np.isnan(values[c])
        ax.plot(stages[bad], np.zeros(bad.sum()), "x", color="grey", label="invalid")
        ax.set_ylabel(carriers[c])
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8, ncol=4)
    axes[-1, 0].set_xlabel("stage")
    axes[-1, 0].set_xticks(stages)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_demo(out: Path, name: str | None, algorithm: str, iterations: int, seed: int) -> int:
    """The whole demo; returns the exit status."""
    from marsupial_deploy_ros.planning.scenario import load_scenario

    bag, scen_path = shipped_recording(name)
    scenario = load_scenario(scen_path)
    mission = read_mission(bag)
    problem = scenario.problem
    carriers = tuple(problem.carriers)
    if tuple(mission.carriers) != carriers:
        order = [mission.carriers.index(c) for c in carriers]
        mission.values = mission.values[order]
    observations = scenario.trials[0] if scenario.trials else mission.values
    n = problem.stages
    if not np.array_equal(np.isnan(mission.values[:, :n]), np.isnan(observations)) or not np.allclose(
        np.nan_to_num(mission.values[:, :n]), np.nan_to_num(observations)
    ):
        print(f"demo: warning: {bag.name} and {scen_path.name} disagree on observations", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    output = out / "deploy_commands.mcap"
    print(
        f"demo: {bag.relative_to(REPO_DIR) if bag.is_relative_to(REPO_DIR) else bag} "
        f"({len(carriers)} carriers x {n} stages), planner {algorithm} "
        f"(iterations {iterations or 'default'}, seed {seed})"
    )
    start = time.monotonic()
    params = {"scenario": str(scen_path), "algorithm": algorithm, "seed": seed, "stage_timeout": 30.0}
    if iterations:
        params["iterations"] = iterations
    replay_rc, planner_rc, replay_text, planner_text = run_nodes(bag, params, output, out)
    elapsed = time.monotonic() - start
    if replay_rc != 0 or not output.exists():
        print(
            f"demo: error: replay exited {replay_rc}, planner {planner_rc}; logs in {out}/", file=sys.stderr
        )
        print(replay_text[-2000:], file=sys.stderr)
        print(planner_text[-2000:], file=sys.stderr)
        return 1
    arrays = commands_to_arrays(output, carriers, n)
    deploy = arrays["deploy"]
    reward = float(problem.conflicts.reward(np.nan_to_num(observations), deploy))
    print(format_table(carriers, observations, deploy))
    print("(* = deployed, - = invalid stage)")
    results = baselines(scenario, observations, seed, algorithm, iterations)
    same = np.array_equal(results[algorithm]["deployments"], deploy)
    print()
    print(f"{'planner':<22} reward   deployments per carrier")
    print(f"{'nodes: ' + algorithm:<22} {reward:6.2f}   {deploy.sum(axis=1).tolist()}")
    for name_, res in results.items():
        label = f"evaluate: {name_}"
        print(f"{label:<22} {res['reward']:6.2f}   {res['deployments'].sum(axis=1).tolist()}")
    print(f"node decisions equal `evaluate --algorithm {algorithm} --seed {seed}`: {'yes' if same else 'NO'}")
    over = deploy.sum(axis=1) > problem.passengers
    invalid = deploy & ~problem.valid
    thresholds = np.where(
        np.isfinite(arrays["threshold"]), arrays["threshold"], ssap_thresholds(problem, deploy)
    )
    plot(
        out / "demo.png",
        carriers,
        observations,
        thresholds,
        deploy,
        f"{scen_path.stem}: {algorithm} reward {reward:.2f} (oracle {results['oracle']['reward']:.2f})",
    )
    print(f"wrote {output} and {out / 'demo.png'} ({elapsed:.1f} s for the node run)")
    if over.any() or invalid.any() or not same:
        print(
            "demo: error: payload exceeded, deployment at an invalid stage or decisions differ",
            file=sys.stderr,
        )
        return 1
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """python -m marsupial_deploy_ros.demo [--out out] [--recording NAME] [--regenerate]."""
    parser = argparse.ArgumentParser(prog="marsupial_deploy_ros.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out"), help="output directory (default out/)")
    parser.add_argument(
        "--recording",
        default=None,
        help=f"shipped recording name ({', '.join(SUBT_NAMES)}, {SYNTHETIC_NAME})",
    )
    parser.add_argument(
        "--algorithm",
        default=DEFAULT_ALGORITHM,
        help=f"planner algorithm (default: the planner node's, {DEFAULT_ALGORITHM})",
    )
    parser.add_argument(
        "--iterations", type=int, default=DEMO_ITERATIONS, help="MCTS iterations per decision"
    )
    parser.add_argument("--seed", type=int, default=DEMO_SEED, help="planner seed")
    parser.add_argument(
        "--regenerate", action="store_true", help="rewrite the synthetic recording + scenario"
    )
    args = parser.parse_args(argv)
    if args.regenerate:
        rec, scen = write_synthetic_demo()
        print(f"wrote {rec} and {scen}")
        return 0
    from marsupial_deploy_ros.errors import USER_ERRORS

    try:
        return run_demo(args.out, args.recording, args.algorithm, args.iterations, args.seed)
    except (FileNotFoundError, *USER_ERRORS) as exc:
        print(f"demo: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
