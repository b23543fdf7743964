"""Speed benchmarks of the planning core: measured figures, printed as a table.

- thresholds: compute_thresholds for N = 10,000, R = 100, Poisson(20) (target < 50 ms).
- mcts_ssap: batched search vs the faithful one-rollout-per-iteration loop on the Fig. 4.2 set-up
  (instances.fig42_problem, 10 overlaps), 10,000 iterations per decision: median decision time over
  stage-0 decisions of different trials, the ratio, and both planners' mean reward on the same trials.
- scale: 20 carriers, N = 200, D = 3 (400 random overlaps of 2-3 points), one decision with a 1 s
  time budget: wall time, rollouts done, peak traced memory of the decision and the process's max RSS.
- rollout_fleet at scale: decisions of the same mission at stages 0, 50, 100, 150 (the base policy's
  history) with a 50 ms budget: wall and CPU time per decision, against one rollout_ssap decision
  with its default 256 samples.
- rollout_fleet quality: paired trials on the Fig. 4.2 set-up at 20 overlaps against the thesis's
  MCTS-SSAP (the faithful loop, 10,000 iterations, rewards divided by q90 as the thesis writes) and
  rollout_ssap, and on the SubT team scenario's sampled trials against mcts_ssap (10,000 iterations).
"""

from __future__ import annotations

import os
import resource
import time
import tracemalloc
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from marsupial_deploy_ros.experiments import faithful_mcts  # noqa: F401  (registers mcts_ssap_loop)
from marsupial_deploy_ros.experiments.instances import fig42_problem
from marsupial_deploy_ros.experiments.sweep import mean_sem
from marsupial_deploy_ros.io.specs import load_scenario
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials, stage_state
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.priors import Poisson
from marsupial_deploy_ros.planning.ssap import compute_thresholds

SUBT_TEAM = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "subt_alpha_team.yaml"
FLEET_BUDGET = 0.05  # seconds per decision of rollout_fleet at 20 carriers x 200 stages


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


def bench_fleet_scale(seed: int = 0, carriers: int = 20, stages: int = 200) -> dict:
    """rollout_fleet decisions (``FLEET_BUDGET``) along one mission of the scale instance, and one
    default rollout_ssap decision at its start."""
    prob = fig42_problem(400, seed, carriers=carriers, stages=stages, max_size=3)
    obs = sample_trials(prob, 1, seed)[0]
    history = run_trial(prob, make_planner("ssap_conflict"), obs).deployments
    planner = make_planner("rollout_fleet", seed=seed, time_budget=FLEET_BUDGET)
    planner.decide(prob, stage_state(prob, obs, np.zeros_like(history), 0))  # per-problem set-up
    wall, cpu, samples = [], [], []
    for j in (0, 50, 100, 150):
        dep = history.copy()
        dep[:, j:] = False
        state = stage_state(prob, obs, dep, j)
        for _ in range(3):
            w, c = time.perf_counter(), time.process_time()
            planner.decide(prob, state)
            wall.append(time.perf_counter() - w)
            cpu.append(time.process_time() - c)
            samples.append(int(planner.last_info.get("samples", 0)))
    ref = make_planner("rollout_ssap", seed=seed)
    state = stage_state(prob, obs, np.zeros_like(history), 0)
    ref.decide(prob, state)
    w = time.perf_counter()
    ref.decide(prob, state)
    return {
        "wall_s": wall,
        "cpu_s": cpu,
        "samples": samples,
        "median_wall_s": float(np.median(wall)),
        "max_wall_s": float(np.max(wall)),
        "median_cpu_s": float(np.median(cpu)),
        "rollout_ssap_s": time.perf_counter() - w,
    }


def bench_fleet_missions(missions: int, seed: int = 0, carriers: int = 20, stages: int = 200) -> dict:
    """Paired full missions on the scale instance: rollout_fleet (``FLEET_BUDGET``), rollout_ssap (1 s
    budget) and ssap_conflict; rewards, CPU seconds per decision and wall seconds per decision."""
    prob = fig42_problem(400, seed, carriers=carriers, stages=stages, max_size=3)
    specs = {
        "ssap_conflict": ("ssap_conflict", {}),
        "rollout_fleet": ("rollout_fleet", {"time_budget": FLEET_BUDGET}),
        "rollout_ssap": ("rollout_ssap", {"time_budget": 1.0}),
    }
    out = _paired(prob, sample_trials(prob, missions, seed + 7), specs, seed)
    for d in out.values():
        d["mean"], d["sem"] = mean_sem(d["rewards"])
        d["cpu_s_per_decision"] = float(np.mean(d["cpu_s"])) / stages
    return out


def _paired(problem, trials, specs: dict, seed: int) -> dict:
    """Rewards and CPU seconds per mission of each planner spec on the same trials (trial-major)."""
    out = {label: {"rewards": [], "cpu_s": []} for label in specs}
    for t, obs in enumerate(trials):
        for label, (name, options) in specs.items():
            c = time.process_time()
            reward = run_trial(problem, make_planner(name, seed=seed + t, **options), obs).reward
            out[label]["cpu_s"].append(time.process_time() - c)
            out[label]["rewards"].append(float(reward))
    return out


def bench_fleet_quality(trials: int = 10, seed: int = 0, iterations: int = 10_000) -> dict:
    """rollout_fleet vs the thesis's MCTS-SSAP and rollout_ssap (Fig. 4.2, 20 overlaps), and vs mcts_ssap
    and rollout_ssap on the SubT team scenario (sampled trials); paired differences."""
    out: dict = {}
    prob = fig42_problem(20, seed)
    specs = {
        "thesis": ("mcts_ssap_loop", {"iterations": iterations, "normalize": "sum"}),
        "rollout_ssap": ("rollout_ssap", {}),
        "rollout_fleet": ("rollout_fleet", {}),
    }
    out["fig42"] = _paired(prob, sample_trials(prob, trials, seed + 20_020), specs, seed)
    if SUBT_TEAM.exists():
        prob = load_scenario(SUBT_TEAM).problem
        specs = {
            "mcts_ssap": ("mcts_ssap", {"iterations": iterations}),
            "rollout_ssap": ("rollout_ssap", {}),
            "rollout_fleet": ("rollout_fleet", {}),
        }
        out["subt"] = _paired(prob, sample_trials(prob, trials, seed + 30_000), specs, seed)
    for part in out.values():
        for d in part.values():
            d["mean"], d["sem"] = mean_sem(d["rewards"])
            d["cpu_s_per_mission"] = float(np.mean(d["cpu_s"]))
    return out


def _fleet_rows(rep: SpeedReport, q: dict) -> None:
    for part, ref in (("fig42", "thesis"), ("subt", "mcts_ssap")):
        if part not in q:
            continue
        d = q[part]
        base = np.array(d[ref]["rewards"])
        where = "Fig. 4.2 k=20" if part == "fig42" else "SubT team"
        rep.rows.append(
            Row(
                f"{where}, {len(base)} trials: {ref} mean reward",
                f"{d[ref]['mean']:.2f} +- {d[ref]['sem']:.2f} "
                f"({d[ref]['cpu_s_per_mission']:.2f} s CPU/mission)",
                "reference",
            )
        )
        for label in ("rollout_ssap", "rollout_fleet"):
            m, e = mean_sem(np.array(d[label]["rewards"]) - base)
            ratio = d[label]["cpu_s_per_mission"] / max(d[ref]["cpu_s_per_mission"], 1e-12)
            ok = None
            if label == "rollout_fleet" and part == "fig42":
                ok = bool(m >= 0.08 * d[ref]["mean"] and ratio <= 0.1)
            rep.rows.append(
                Row(
                    f"  {label} - {ref} (paired)",
                    f"{m:+.2f} +- {e:.2f} ({100 * m / d[ref]['mean']:+.1f}%), time x{ratio:.3f}",
                    ">= +8% at <= 1/10 time" if ok is not None else "",
                    ok,
                )
            )


def speed(
    decisions: int = 20,
    quality_trials: int = 10,
    iterations: int = 10_000,
    seed: int = 0,
    fleet_trials: int = 30,
    fleet_missions: int = 0,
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
    fs = bench_fleet_scale(seed=seed)
    rep.data["fleet_scale"] = fs
    rep.rows.append(
        Row(
            f"rollout_fleet 20 carriers N=200 D=3, {1e3 * FLEET_BUDGET:.0f} ms budget, 12 decisions",
            f"wall median {1e3 * fs['median_wall_s']:.0f} ms (max {1e3 * fs['max_wall_s']:.0f}), "
            f"CPU median {1e3 * fs['median_cpu_s']:.0f} ms, {int(np.median(fs['samples']))} samples",
            "< 100 ms",
            fs["max_wall_s"] < 0.1,
        )
    )
    rep.rows.append(
        Row(
            "  rollout_ssap (256 samples), same mission, stage 0",
            f"{fs['rollout_ssap_s']:.2f} s",
            "reference",
        )
    )
    fq = bench_fleet_quality(fleet_trials, seed, iterations)
    rep.data["fleet_quality"] = fq
    _fleet_rows(rep, fq)
    if fleet_missions:
        fm = bench_fleet_missions(fleet_missions, seed)
        rep.data["fleet_missions"] = fm
        base = np.array(fm["rollout_ssap"]["rewards"])
        for label in ("rollout_fleet", "ssap_conflict"):
            m, e = mean_sem(np.array(fm[label]["rewards"]) - base)
            rep.rows.append(
                Row(
                    f"20x200, {fleet_missions} missions: {label} - rollout_ssap (1 s budget)",
                    f"{m:+.2f} +- {e:.2f} (CPU {1e3 * fm[label]['cpu_s_per_decision']:.0f} ms/decision vs "
                    f"{1e3 * fm['rollout_ssap']['cpu_s_per_decision']:.0f})",
                    ">= 0" if label == "rollout_fleet" else "",
                    bool(m >= 0) if label == "rollout_fleet" else None,
                )
            )
    return rep
