"""Speed benchmarks of the planning core: measured figures, printed as a table.

- thresholds: compute_thresholds for N = 10,000, R = 100, Poisson(20) (target < 50 ms).
- mcts_ssap: batched search vs the faithful one-rollout-per-iteration loop on the Fig. 4.2 set-up
  (instances.fig42_problem, 10 overlaps), 10,000 iterations per decision: median decision time over
  stage-0 decisions of different trials, the ratio, and both planners' mean reward on the same trials.
- scale: 20 carriers, N = 200, D = 3 (400 random overlaps of 2-3 points), one decision with a 1 s
  time budget: wall time, rollouts done, peak traced memory of the decision and the process's max RSS.
"""

from __future__ import annotations

import os
import resource
import time
import tracemalloc
from dataclasses import dataclass, field

import numpy as np

from marsupial_deploy_ros.experiments import faithful_mcts  # noqa: F401  (registers mcts_ssap_loop)
from marsupial_deploy_ros.experiments.instances import fig42_problem
from marsupial_deploy_ros.experiments.sweep import mean_sem
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials, stage_state
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.priors import Poisson
from marsupial_deploy_ros.planning.ssap import compute_thresholds


@dataclass
class Row:
    what: str
    measured: str
    target: str
    ok: bool | None = None


@dataclass
class SpeedReport:
    rows: list[Row] = field(default_factory=list)
    data: dict = field(default_factory=dict)

    def table(self) -> str:
        w = max(len(r.what) for r in self.rows)
        m = max(len(r.measured) for r in self.rows)
        lines = [f"{'benchmark':<{w}}  {'measured':<{m}}  target", "-" * (w + m + 30)]
        for r in self.rows:
            flag = "" if r.ok is None else ("  ok" if r.ok else "  MISSED")
            lines.append(f"{r.what:<{w}}  {r.measured:<{m}}  {r.target}{flag}")
        return "\n".join(lines)


def bench_thresholds(repeats: int = 7) -> tuple[float, float]:
    """(median, min) seconds of compute_thresholds(Poisson(20), 10000, 100)."""
    prior = Poisson(20.0)
    compute_thresholds(prior, 100, 10)  # warm caches/imports
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        compute_thresholds(prior, 10_000, 100)
        times.append(time.perf_counter() - t)
    return float(np.median(times)), float(min(times))


def bench_mcts(
    decisions: int = 20, quality_trials: int = 10, iterations: int = 10_000, seed: int = 0
) -> dict:
    """Batched vs faithful loop: decision times on stage-0 states and rewards on the same trials."""
    prob = fig42_problem(10, seed)
    trials = sample_trials(prob, max(decisions, quality_trials), seed + 77)
    zeros = np.zeros((4, 10), dtype=bool)
    out: dict = {"iterations": iterations}
    for name in ("mcts_ssap", "mcts_ssap_loop"):
        times = []
        for i in range(decisions):
            planner = make_planner(name, seed=seed + i, iterations=iterations)
            state = stage_state(prob, trials[i], zeros, 0)
            t = time.perf_counter()
            planner.decide(prob, state)
            times.append(time.perf_counter() - t)
        rewards = [
            run_trial(prob, make_planner(name, seed=seed + i, iterations=iterations), trials[i]).reward
            for i in range(quality_trials)
        ]
        m, e = mean_sem(rewards)
        out[name] = {
            "median_s": float(np.median(times)),
            "times": times,
            "rewards": rewards,
            "mean": m,
            "sem": e,
        }
    ssap = [run_trial(prob, make_planner("ssap"), trials[i]).reward for i in range(quality_trials)]
    out["ssap"] = dict(zip(("mean", "sem"), mean_sem(ssap), strict=True))
    diff = np.array(out["mcts_ssap"]["rewards"]) - np.array(out["mcts_ssap_loop"]["rewards"])
    out["paired_diff"] = dict(zip(("mean", "sem"), mean_sem(diff), strict=True))
    out["ratio"] = out["mcts_ssap_loop"]["median_s"] / out["mcts_ssap"]["median_s"]
    return out


def bench_scale(time_budget: float = 1.0, seed: int = 0, carriers: int = 20, stages: int = 200) -> dict:
    """One decision of the 20-carrier, N = 200, D = 3 mission within ``time_budget`` seconds."""
    prob = fig42_problem(400, seed, carriers=carriers, stages=stages, max_size=3)
    obs = sample_trials(prob, 1, seed)[0]
    state = stage_state(prob, obs, np.zeros((carriers, stages), dtype=bool), 0)
    planner = make_planner("mcts_ssap", seed=seed, time_budget=time_budget)
    tracemalloc.start()
    t = time.perf_counter()
    planner.decide(prob, state)
    wall = time.perf_counter() - t
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    # a second, untraced decision (tracemalloc slows numpy allocations)
    t = time.perf_counter()
    planner.decide(prob, state)
    wall2 = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB -> MiB on Linux
    return {
        "wall_s_traced": wall,
        "wall_s": wall2,
        "rollouts": int(planner.last_info.get("iterations", 0)),
        "children": int(planner.last_info.get("children", 0)),
        "peak_traced_mib": peak / 2**20,
        "max_rss_mib": rss,
    }


def speed(
    decisions: int = 20, quality_trials: int = 10, iterations: int = 10_000, seed: int = 0
) -> SpeedReport:
    rep = SpeedReport()
    load = os.getloadavg()
    rep.rows.append(
        Row(
            "machine load average 1 / 5 min at start",
            f"{load[0]:.1f} / {load[1]:.1f}",
            f"{os.cpu_count()} cores",
        )
    )
    rep.data["loadavg"] = load
    med, best = bench_thresholds()
    rep.rows.append(
        Row(
            "thresholds N=10000 R=100 Poisson(20)",
            f"{1e3 * med:.1f} ms (min {1e3 * best:.1f})",
            "< 50 ms",
            med < 0.05,
        )
    )
    rep.data["thresholds"] = {"median_s": med, "min_s": best}
    mc = bench_mcts(decisions, quality_trials, iterations, seed)
    rep.data["mcts"] = mc
    b, lp = mc["mcts_ssap"], mc["mcts_ssap_loop"]
    rep.rows.append(
        Row(
            f"mcts_ssap batched, 4x D3 N10, {iterations} it., median of {decisions}",
            f"{1e3 * b['median_s']:.1f} ms",
            "< 100 ms",
            b["median_s"] < 0.1,
        )
    )
    rep.rows.append(
        Row(
            "mcts_ssap_loop (faithful pure Python), same decisions",
            f"{1e3 * lp['median_s']:.1f} ms ({1e6 * lp['median_s'] / iterations:.0f} us/iteration)",
            "baseline",
        )
    )
    rep.rows.append(Row("speed-up batched / loop", f"{mc['ratio']:.1f}x", ">= 5x", mc["ratio"] >= 5))
    rep.rows.append(
        Row(
            f"mean reward on {quality_trials} trials: batched | loop | ssap",
            f"{b['mean']:.2f}+-{b['sem']:.2f} | {lp['mean']:.2f}+-{lp['sem']:.2f} | "
            f"{mc['ssap']['mean']:.2f}+-{mc['ssap']['sem']:.2f}",
            "batched >= loop",
        )
    )
    d = mc["paired_diff"]
    rep.rows.append(
        Row(
            "paired reward difference batched - loop",
            f"{d['mean']:+.2f} +- {d['sem']:.2f}",
            ">= 0 within noise",
            d["mean"] >= -2 * d["sem"],
        )
    )
    sc = bench_scale(seed=seed)
    rep.data["scale"] = sc
    rep.rows.append(
        Row(
            "mcts_ssap 20 carriers N=200 D=3, 1 s budget",
            f"{sc['wall_s']:.3f} s, {sc['rollouts']} rollouts, {sc['children']} root children",
            "<= 1 s",
            sc["wall_s"] <= 1.0,
        )
    )
    rep.rows.append(
        Row(
            "  memory: peak traced in decide | process max RSS",
            f"{sc['peak_traced_mib']:.0f} MiB | {sc['max_rss_mib']:.0f} MiB",
            "< 500 MB",
            sc["max_rss_mib"] < 500,
        )
    )
    return rep
