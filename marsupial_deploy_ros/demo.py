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
DEMO_TRIALS = 30  # missions sampled from the scenario priors for the mean +- SEM table
SAMPLED_SEED_OFFSET = 30_000  # sampled missions use seed + this (the optimality benchmark's SubT draw)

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


def shipped_recording(name: str | None = None) -> tuple[Path, Path]:
    """(recording, scenario) of the demo: SubT Alpha if shipped, else the synthetic one.

    Found by name as the nodes find them (io.share: installed share/, else the source tree).
    """
    from marsupial_deploy_ros.io.share import Resource, find

    names = [name] if name else [*SUBT_NAMES, SYNTHETIC_NAME]
    for candidate in names:
        try:
            return find(f"{candidate}.mcap", Resource.RECORDING), find(f"{candidate}.yaml", Resource.SCENARIO)
        except FileNotFoundError:
            continue
    raise FileNotFoundError(f"no shipped recording among {names} (looked in {DATA_DIR})")


# --------------------------------------------------------------------------- synthetic recording


def synthetic_demo(seed: int | None = None) -> tuple[list[DecisionPointRecord], dict[str, Any]]:
    """The synthetic demo mission: DecisionPoint records and the scenario dict (same observations)."""
    from marsupial_deploy_ros.mission.world import simulate_mission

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
    return [sys.executable, "-m", f"marsupial_deploy_ros.nodes.{script}"]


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
        try:  # exit_when_finished: the planner exits by itself; this is a hang guard, not a pace
            planner_rc = planner.wait(timeout=60)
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
    from marsupial_deploy_ros.experiments.sweep import evaluate

    out: dict[str, Any] = {}
    for name in comparison_planners(algorithm):
        iters = iterations if iterations and name == algorithm else None
        res = evaluate(scenario.problem, name, [observations], seed, iterations=iters)
        out[name] = {"reward": float(res.mean_reward), "deployments": res.trials[0].deployments}
    return out


def comparison_planners(algorithm: str) -> tuple[str, ...]:
    """The node's algorithm first, then the thesis's planners and the hindsight oracle."""
    return tuple(dict.fromkeys((algorithm, "mcts_ssap", "ssap", "random", "oracle")))


def sampled(
    problem: Any, algorithm: str, trials: int, seed: int, iterations: int, workers: int = 1
) -> dict[str, dict[str, float]]:
    """Every comparison planner on the same ``trials`` missions sampled from the scenario's priors.

    Per planner: mean reward +- SEM and the paired difference to ``algorithm`` (same trials, planner
    seed + trial index as in evaluate).
    """
    from marsupial_deploy_ros.experiments.sweep import evaluate, mean_sem
    from marsupial_deploy_ros.planning.evaluation import sample_trials

    missions = sample_trials(problem, trials, seed + SAMPLED_SEED_OFFSET)
    rewards = {}
    for name in comparison_planners(algorithm):
        iters = iterations if iterations and name == algorithm else None
        rewards[name] = evaluate(problem, name, missions, seed, iterations=iters, workers=workers).rewards
    out = {}
    for name, r in rewards.items():
        mean, sem = mean_sem(r)
        diff, diff_sem = mean_sem(r - rewards[algorithm])
        out[name] = {"mean": mean, "sem": sem, "diff": diff, "diff_sem": diff_sem}
    return out


def explain(problem: Any, observations: np.ndarray, algorithm: str, seed: int, iterations: int) -> dict:
    """What the planner compared at every stage, stepped exactly as evaluate steps the mission.

    Per (carrier, stage), NaN where the planner did not report it: ``deploy_value`` and
    ``continue_value`` (a closed-loop planner's estimated mission reward if the carrier deploys now /
    goes on; ``last_info``), ``threshold`` (the SSAP value to beat; -inf when forced), and the
    deployments.
    """
    from marsupial_deploy_ros.planning.evaluation import check_observations, decide_stage, stage_state
    from marsupial_deploy_ros.planning.planner import make_planner
    from marsupial_deploy_ros.planning.stage_view import StageView

    obs = check_observations(problem, observations)
    planner = make_planner(algorithm, seed=seed, iterations=iterations or None)
    c_n, n = obs.shape
    deployed = np.zeros((c_n, n), dtype=bool)
    keys = ("deploy_value", "continue_value", "threshold")
    out = {k: np.full((c_n, n), np.nan) for k in keys}
    for j in range(n):
        state = stage_state(problem, obs, deployed, j)
        deployed[:, j] = decide_stage(problem, planner, state)
        info = getattr(planner, "last_info", None) or {}
        live = StageView.of(problem, state).allowed  # the carriers that could deploy: they report
        for k in keys:
            if k in info:
                value = np.broadcast_to(np.asarray(info[k], dtype=np.float64), (c_n,))
                out[k][live, j] = value[live]
    out["deployments"] = deployed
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


def format_planners(
    algorithm: str,
    node_reward: float,
    node_deploy: np.ndarray,
    mission: dict,
    samples: dict | None,
    trials: int,
) -> str:
    """The planner table: this mission's reward per planner and, when sampled, mean +- SEM over trials."""
    head = f"{'planner':<24} {'this mission':>12}   {'deployments':<11}"
    if samples:
        head += f"   {f'sampled ({trials} trials)':>22}   {f'paired vs {algorithm}':>22}"
    lines = [head, "-" * len(head)]
    rows = [(f"nodes: {algorithm}", node_reward, node_deploy, None)]
    rows += [(f"evaluate: {k}", r["reward"], r["deployments"], k) for k, r in mission.items()]
    for label, reward, deployed, name in rows:
        line = f"{label:<24} {reward:12.2f}   {deployed.sum(axis=1).tolist()!s:<11}"
        if samples and name is not None:
            m = samples[name]
            mean = f"{m['mean']:.2f} ± {m['sem']:.2f}"
            diff = "—" if name == algorithm else f"{m['diff']:+.2f} ± {m['diff_sem']:.2f}"
            line += f"   {mean:>22}   {diff:>22}"
        lines.append(line.rstrip())
    return "\n".join(lines)


def plot(
    path: Path,
    problem: Any,
    values: np.ndarray,
    deploy: np.ndarray,
    why: dict,
    title: str,
) -> None:
    """Per carrier two panels: values, overlaps and deployments; what the planner compared.

    Top panel: the value at each stage (green = deployed, faded = no passenger left), a shaded band
    where the point overlaps another carrier's deployment (darker = more), ÷k where a deployment
    there shares its value k ways, and a dashed line between every two overlapping deployments.
    Bottom panel: the closed-loop planner's estimated mission reward if the carrier deploys now
    (triangle) or goes on (circle). Where it did not weigh the two (the carrier follows SSAP because
    nothing ahead of it overlaps), the top panel shows the SSAP threshold instead.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import ConnectionPatch, Patch

    carriers = tuple(problem.carriers)
    c_n, n = values.shape
    adj = np.asarray(problem.conflicts.adjacency, dtype=bool).reshape(c_n, n, c_n, n)
    shared = (adj & deploy[None, None]).sum(axis=(2, 3))  # deployed points each point overlaps
    left = np.asarray(problem.passengers)[:, None] - np.cumsum(deploy, axis=1) + deploy  # before stage j
    fig, axes = plt.subplots(
        2 * c_n,
        1,
        figsize=(10, 3.2 * c_n + 1.0),
        sharex=True,
        squeeze=False,
        gridspec_kw={"height_ratios": [1.6, 1.0] * c_n},
    )
    stages = np.arange(n)
    top = float(np.nanmax(values)) if np.isfinite(values).any() else 1.0
    est_values = np.concatenate([why["deploy_value"].ravel(), why["continue_value"].ravel()])
    est_values = est_values[np.isfinite(est_values)]
    for c in range(c_n):
        ax, est = axes[2 * c, 0], axes[2 * c + 1, 0]
        v = values[c]
        valid = ~np.isnan(v)
        empty = valid & (left[c] <= 0)
        live = valid & ~empty
        for j in np.flatnonzero(live & (shared[c] > 0) & ~deploy[c]):
            ax.axvspan(j - 0.5, j + 0.5, color="tab:orange", alpha=min(0.15 * shared[c, j], 0.45), lw=0)
        colors = np.where(deploy[c], "tab:green", "tab:blue")
        ax.bar(stages[live], v[live], color=colors[live], width=0.7)
        ax.bar(stages[empty], v[empty], color="tab:blue", alpha=0.25, width=0.7)
        for j in np.flatnonzero(deploy[c]):
            ax.plot(j, v[j] + 0.05 * top, "*", color="tab:green", markersize=15, markeredgecolor="black")
        for j in np.flatnonzero(live & (shared[c] > 0)):
            ax.text(j, 0.02 * top, f"÷{1 + shared[c, j]}", ha="center", va="bottom", fontsize=7)
        for j in np.flatnonzero(~valid):
            ax.text(j, 0.02 * top, "invalid", ha="center", va="bottom", fontsize=7, color="grey", rotation=90)
        thr = why["threshold"][c]
        dv, cv = why["deploy_value"][c], why["continue_value"][c]
        both = np.isfinite(dv) & np.isfinite(cv)  # the planner weighed deploy against continue
        ssap_only = live & np.isfinite(thr) & ~both
        ax.plot(stages[ssap_only], thr[ssap_only], "_", color="black", markersize=18, mew=2)
        for j in np.flatnonzero(live & np.isneginf(thr)):
            ax.text(j, v[j] + 0.15 * top, "forced", ha="center", fontsize=7, color="tab:red")
        ax.set_ylim(0, 1.25 * top)
        ax.set_ylabel(f"{carriers[c]}\nvalue")
        ax.grid(axis="y", alpha=0.3)
        for j in np.flatnonzero(both):
            est.plot([j, j], [cv[j], dv[j]], color="grey", lw=1)
        est.plot(stages[both], dv[both], "^", color="tab:green", label="estimate if it deploys now")
        est.plot(stages[both], cv[both], "o", color="tab:blue", mfc="white", label="estimate if it goes on")
        chosen = both & deploy[c]
        est.plot(stages[chosen], dv[chosen], "*", color="tab:green", markersize=13, markeredgecolor="black")
        if est_values.size:
            lo, hi = float(est_values.min()), float(est_values.max())
            pad = 0.2 * (hi - lo or 1.0)
            est.set_ylim(lo - pad, hi + pad)
        if not both.any():
            est.text(
                0.5,
                0.5,
                "no overlap ahead of this carrier's decisions: it follows SSAP (threshold bars above)",
                transform=est.transAxes,
                ha="center",
                va="center",
                fontsize=8,
                color="grey",
            )
        est.set_ylabel("est. mission\nreward")
        est.grid(alpha=0.3)
    # a dashed line between every two deployments that overlap (they share their values)
    points = [(c, j) for c, j in zip(*np.nonzero(deploy), strict=True)]
    for i, (c1, j1) in enumerate(points):
        for c2, j2 in points[i + 1 :]:
            if c1 != c2 and adj[c1, j1, c2, j2]:
                fig.add_artist(
                    ConnectionPatch(
                        (j1, values[c1, j1] + 0.05 * top),
                        (j2, values[c2, j2] + 0.05 * top),
                        "data",
                        "data",
                        axesA=axes[2 * c1, 0],
                        axesB=axes[2 * c2, 0],
                        color="tab:red",
                        ls="--",
                        lw=1.2,
                        alpha=0.8,
                    )
                )
    handles = [
        Patch(color="tab:blue", label="value, went on"),
        Patch(color="tab:green", label="value, deployed"),
        Patch(color="tab:blue", alpha=0.25, label="no passenger left"),
        Patch(color="tab:orange", alpha=0.3, label="overlaps a deployment"),
        plt.Line2D([], [], ls="--", color="tab:red", label="overlapping deployments"),
        plt.Line2D([], [], ls="", marker="_", color="black", markersize=12, mew=2, label="SSAP threshold"),
    ]
    fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.975), ncol=6, fontsize=7.5)
    fig.legend(
        handles=axes[1, 0].get_legend_handles_labels()[0],
        loc="upper center",
        bbox_to_anchor=(0.5, 0.955),
        ncol=2,
        fontsize=7.5,
    )
    axes[-1, 0].set_xlabel("stage   (÷k: a deployment at this point shares its value k ways)")
    axes[-1, 0].set_xticks(stages)
    axes[-1, 0].set_xlim(-0.6, n - 0.4)
    fig.suptitle(title, y=0.995, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1, 0.945))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_demo(
    out: Path, name: str | None, algorithm: str, iterations: int, seed: int, trials: int = 0, workers: int = 1
) -> int:
    """The whole demo; returns the exit status."""
    from marsupial_deploy_ros.io.specs import load_scenario
    from marsupial_deploy_ros.planning.evaluation import check_trials

    trials = check_trials(trials, "--trials")  # before any work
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
    samples = sampled(problem, algorithm, trials, seed, iterations, workers) if trials > 0 else None
    same = np.array_equal(results[algorithm]["deployments"], deploy)
    print()
    print(format_planners(algorithm, reward, deploy, results, samples, trials))
    if samples:
        print(
            f"(sampled: {trials} missions drawn from {scen_path.name}'s priors with seed "
            f"{seed + SAMPLED_SEED_OFFSET}; one recorded mission is one draw)"
        )
    print(f"node decisions equal `evaluate --algorithm {algorithm} --seed {seed}`: {'yes' if same else 'NO'}")
    over = deploy.sum(axis=1) > problem.passengers
    invalid = deploy & ~problem.valid
    why = explain(problem, observations, algorithm, seed, iterations)
    subtitle = (
        f"{scen_path.stem}: {algorithm} reward {reward:.2f} on this mission "
        f"(oracle {results['oracle']['reward']:.2f})"
    )
    if samples:
        m = samples[algorithm]
        subtitle += f"; {m['mean']:.0f} ± {m['sem']:.0f} over {trials} sampled missions"
    plot(out / "demo.png", problem, observations, deploy, why, subtitle)
    print(f"wrote {output} and {out / 'demo.png'} ({elapsed:.1f} s for the node run)")
    if over.any() or invalid.any() or not same or not np.array_equal(why["deployments"], deploy):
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
        "--trials",
        type=int,
        default=DEMO_TRIALS,
        help=f"missions sampled from the scenario's priors for mean +- SEM (default {DEMO_TRIALS}; 0 = none)",
    )
    parser.add_argument("--workers", type=int, default=1, help="processes for the sampled missions")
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
        return run_demo(
            args.out, args.recording, args.algorithm, args.iterations, args.seed, args.trials, args.workers
        )
    except (FileNotFoundError, *USER_ERRORS) as exc:
        print(f"demo: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
