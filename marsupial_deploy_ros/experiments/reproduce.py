"""Reproduce the thesis's simulated comparisons: Figs. 3.3/3.4 (one carrier) and 4.2/4.3 (several).

Set-ups (thesis Secs. 3.3.2 and 4.3.2; the thesis does not state the Poisson rate, we use LAM = 4):
- Figs. 3.3/3.4: one carrier, Poisson(LAM) values, N = 60 stages, R = 1..6 passengers, 150 trials;
  every chapter-3 algorithm as a percentage of the hindsight oracle (per-trial ratio, mean +- SEM).
  Fig. 3.3 is the R = 3 slice.
- Fig. 4.2: 4 carriers, D = 3 passengers each, N = 10, 50 trials, overlap counts 0..20, MCTS with
  10,000 iterations per stage: mcts_ssap, mcts_random, ssap, random.
- Fig. 4.3: 2..6 carriers, D = 3, N = 10, 10 overlaps, otherwise as Fig. 4.2.
The multi-carrier instances come from ``instances.fig42_problem`` (the one overlap generator). Every
algorithm sees the same observation trials (paired comparison); planner seeds are seed + trial index.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from marsupial_deploy_ros.experiments.bound import controlled_reward, upper_bound
from marsupial_deploy_ros.experiments.instances import fig42_problem
from marsupial_deploy_ros.experiments.sweep import executor_for, mean_sem, run_jobs
from marsupial_deploy_ros.planning.conflicts import MAX_POINTS
from marsupial_deploy_ros.planning.errors import PlanningError, brief
from marsupial_deploy_ros.planning.evaluation import evaluate_one, sample_trials
from marsupial_deploy_ros.planning.priors import Poisson
from marsupial_deploy_ros.planning.problem import Problem

LAM = 4.0
FIGURES = ("3.3", "3.4", "4.2", "4.3")
CH3_ALGORITHMS = (
    "oracle",
    "ssap",
    "partition_oracle",
    "partition_cayley_moser",
    "partition_secretary",
    "random",
)
CH3_LABELS = {
    "oracle": "Oracle",
    "ssap": "SSAP",
    "partition_oracle": "Oracle-P",
    "partition_cayley_moser": "CM",
    "partition_secretary": "CSP",
    "random": "Random",
}
CH4_ALGORITHMS = ("mcts_ssap", "mcts_random", "ssap", "random")
FIG43_STAGES = 10  # Fig. 4.3's stages per carrier
MAX_CARRIERS = MAX_POINTS // FIG43_STAGES  # Fig. 4.3's largest carrier count: the problem's point limit
BOUND = "bound"  # the information-relaxation upper bound on the optimum, on the same trials
CH4_LABELS = {
    "mcts_ssap": "MCTS SSAP Rollout",
    "mcts_random": "MCTS Random Rollout",
    "ssap": "Single Robot SSAP",
    "random": "Random",
}


@dataclass
class Settings:
    """What to run; the defaults are the thesis's sizes."""

    figures: tuple[str, ...] = FIGURES
    trials_ch3: int = 150
    trials_ch4: int = 50
    iterations: int = 10_000
    overlaps: tuple[int, ...] = tuple(range(21))
    carriers: tuple[int, ...] = (2, 3, 4, 5, 6)
    passengers_ch3: tuple[int, ...] = (1, 2, 3, 4, 5, 6)
    seed: int = 0
    workers: int = 1
    scheduler: str | None = None  # Dask scheduler address; None = local processes
    mcts_options: dict = field(default_factory=dict)  # extra options for the MCTS planners


def ch3_problem(passengers: int, stages: int = 60, lam: float = LAM) -> Problem:
    return Problem.stationary(1, passengers, stages, Poisson(lam))


# --------------------------------------------------------------------------------------------------
# Jobs


def _job(args: tuple) -> tuple[tuple, list[float], float, object]:
    """(key, per-trial values, CPU seconds, extra): extra is the bound's (penalty, scale) for BOUND, the
    planner's deployment sets otherwise (the bound's penalty controls their rewards in ``_tables``)."""
    key, problem, algorithm, trials, seeds, iterations, options = args
    t0 = time.perf_counter()
    if algorithm == BOUND:
        res = upper_bound(problem, trials)
        return key, res.values, time.perf_counter() - t0, (res.value_penalty, res.scale)
    mcts = algorithm.startswith("mcts")
    opts = options if mcts else {}
    runs = [
        evaluate_one(problem, algorithm, obs, seed, iterations if mcts else None, **opts)
        for obs, seed in zip(trials, seeds, strict=True)
    ]
    return key, [r.reward for r in runs], time.perf_counter() - t0, [r.deployments for r in runs]


def _ch4_seed(settings: Settings, fig: str, x: int) -> int:
    """The trials' seed of one Fig. 4.2 / 4.3 row (``x``: its overlaps or carriers)."""
    return settings.seed + 2000 + 100 * x + (0 if fig == "4.2" else 50)


def _jobs(settings: Settings) -> tuple[list[tuple], dict]:
    """Work units (key, problem, algorithm, trials, seeds, iterations, options); key = (figure, x, alg)."""
    jobs: list[tuple] = []
    meta: dict = {}
    s = settings
    if {"3.3", "3.4"} & set(s.figures):
        for R in s.passengers_ch3:
            prob = ch3_problem(R)
            trials = sample_trials(prob, s.trials_ch3, s.seed + 1000 + R)
            for alg in CH3_ALGORITHMS:
                jobs.append(
                    (("ch3", R, alg), prob, alg, trials, [s.seed + i for i in range(len(trials))], None, {})
                )
    chunk = 2
    for fig, grid, make in (
        ("4.2", s.overlaps, lambda o: fig42_problem(o, s.seed)),
        ("4.3", s.carriers, lambda c: fig42_problem(10, s.seed, carriers=c, stages=FIG43_STAGES)),
    ):
        if fig not in s.figures:
            continue
        for x in grid:
            prob = make(x)
            trials = sample_trials(prob, s.trials_ch4, _ch4_seed(s, fig, x))
            meta[(fig, x)] = [[list(map(int, sorted(p))) for p in o] for o in prob.conflicts.overlaps]
            jobs.append(((fig, x, BOUND), prob, BOUND, trials, [], None, {}))
            for alg in CH4_ALGORITHMS:
                step = chunk if alg.startswith("mcts") else len(trials)
                for start in range(0, len(trials), step):
                    part = trials[start : start + step]
                    seeds = [s.seed + i for i in range(start, start + len(part))]
                    jobs.append(((fig, x, alg, start), prob, alg, part, seeds, s.iterations, s.mcts_options))
    # heavy (MCTS) jobs first for load balance
    jobs.sort(key=lambda j: 0 if j[2].startswith("mcts") else 1)
    return jobs, meta


def run(settings: Settings, progress: bool = True, executor: Executor | None = None) -> dict:
    """Run every job on ``executor`` (default: ``executor_for(settings.workers, settings.scheduler)``)
    and gather per-trial rewards; the tables do not depend on what ran the jobs."""
    jobs, meta = _jobs(settings)
    total = sum(len(j[3]) for j in jobs)
    rewards: dict[tuple, dict[int, float]] = {}
    extras: dict[tuple, dict[int, object]] = {}  # per trial: deployments; per bound: (penalty, scale)
    seconds: dict[str, float] = {}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, desc="reproduce", unit="trial", smoothing=0.05)

    def collect(key, values, secs, extra):
        fig = key[0]
        base = key[:3]
        start = key[3] if len(key) > 3 else 0
        slot = rewards.setdefault(base, {})
        for i, v in enumerate(values):
            slot[start + i] = v
        if base[2] == BOUND:
            extras[base] = {0: extra}
        elif extra is not None:
            paths = extras.setdefault(base, {})
            for i, dep in enumerate(extra):
                paths[start + i] = dep
        seconds[fig] = seconds.get(fig, 0.0) + secs
        if bar is not None:
            bar.update(len(values))
            bar.set_postfix_str(f"{fig} {base[1]} {base[2]}")

    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        if executor is None:
            executor = stack.enter_context(executor_for(settings.workers, settings.scheduler))
        for result in run_jobs(_job, jobs, executor):
            collect(*result)
    if bar is not None:
        bar.close()
    wall = time.perf_counter() - t0
    return _tables(settings, rewards, extras, meta, seconds, wall)


def _tables(settings: Settings, rewards: dict, extras: dict, meta: dict, seconds: dict, wall: float) -> dict:
    s = settings
    out: dict = {
        "settings": {
            "lam": LAM,
            "trials_ch3": s.trials_ch3,
            "trials_ch4": s.trials_ch4,
            "iterations": s.iterations,
            "overlaps": list(s.overlaps),
            "carriers": list(s.carriers),
            "passengers_ch3": list(s.passengers_ch3),
            "seed": s.seed,
            "workers": s.workers,
            "scheduler": s.scheduler,
            "figures": list(s.figures),
            "mcts_options": dict(s.mcts_options),
        },
        "wall_seconds": wall,
        "cpu_seconds": seconds,
    }
    if {"3.3", "3.4"} & set(s.figures):
        ch3: dict = {}
        for R in s.passengers_ch3:
            oracle = np.array([rewards[("ch3", R, "oracle")][i] for i in range(s.trials_ch3)])
            row = {}
            for alg in CH3_ALGORITHMS:
                r = np.array([rewards[("ch3", R, alg)][i] for i in range(s.trials_ch3)])
                pct = 100.0 * r / np.where(oracle > 0, oracle, np.nan)
                pct = pct[~np.isnan(pct)]
                m, e = mean_sem(r)
                pm, pe = mean_sem(pct)
                row[alg] = {"mean": m, "sem": e, "pct_oracle": pm, "pct_sem": pe}
            ch3[str(R)] = row
        out["ch3"] = ch3
    for fig, grid in (("4.2", s.overlaps), ("4.3", s.carriers)):
        if fig not in s.figures:
            continue
        tab: dict = {}
        for x in grid:
            row = {}
            bound = np.array([rewards[(fig, x, BOUND)][i] for i in range(s.trials_ch4)])
            bm, be = mean_sem(bound)
            penalty, scale = extras[(fig, x, BOUND)][0]
            trials = sample_trials(penalty.problem, s.trials_ch4, _ch4_seed(s, fig, x))
            for alg in CH4_ALGORITHMS:
                r = np.array([rewards[(fig, x, alg)][i] for i in range(s.trials_ch4)])
                controlled = np.array(
                    [
                        controlled_reward(penalty, obs, extras[(fig, x, alg)][i], r[i], scale)
                        for i, obs in enumerate(trials)
                    ]
                )
                m, e = mean_sem(r)
                fm, fe = mean_sem(controlled - bound)  # paired with the bound's trials, controlled
                pm, pe = mean_sem(r - bound)  # paired, uncontrolled
                row[alg] = {
                    "mean": m,
                    "sem": e,
                    "pct_bound": 100.0 * (1 + fm / bm),
                    "pct_bound_sem": 100.0 * fe / bm,
                    "pct_bound_plain": 100.0 * (1 + pm / bm),
                    "pct_bound_plain_sem": 100.0 * pe / bm,
                }
            row[BOUND] = {"mean": bm, "sem": be, "penalty": penalty.label}
            tab[str(x)] = row
        out[fig] = {"rows": tab, "overlaps": {str(x): meta[(fig, x)] for x in grid}}
    return out


# --------------------------------------------------------------------------------------------------
# Outputs


def markdown(results: dict, command: str) -> str:
    """Markdown tables of every figure in ``results``."""
    s = results["settings"]
    lines = [
        f"Command: `{command}`",
        "",
        f"Poisson lam = {s['lam']}, seed {s['seed']}, wall time {results['wall_seconds']:.0f} s "
        + (
            f"on the Dask scheduler {s['scheduler']}."
            if s.get("scheduler")
            else f"with {s['workers']} worker process(es)."
        ),
        "",
    ]
    if s.get("mcts_options"):
        opts = ", ".join(f"{k}={v}" for k, v in s["mcts_options"].items())
        lines += [f"MCTS planner options: {opts}.", ""]
    if "ch3" in results:
        lines += [
            f"### Figs. 3.3 / 3.4: one carrier, N = 60, {s['trials_ch3']} trials, "
            "% of the oracle (mean +- SEM)",
            "",
            "| R | " + " | ".join(CH3_LABELS[a] for a in CH3_ALGORITHMS) + " |",
            "|---|" + "---|" * len(CH3_ALGORITHMS),
        ]
        for R, row in results["ch3"].items():
            cells = [f"{row[a]['pct_oracle']:.1f} +- {row[a]['pct_sem']:.1f}" for a in CH3_ALGORITHMS]
            lines.append(f"| {R} | " + " | ".join(cells) + " |")
        lines += ["", "Mean features captured (mean +- SEM):", ""]
        lines += [
            "| R | " + " | ".join(CH3_LABELS[a] for a in CH3_ALGORITHMS) + " |",
            "|---|" + "---|" * len(CH3_ALGORITHMS),
        ]
        for R, row in results["ch3"].items():
            cells = [f"{row[a]['mean']:.2f} +- {row[a]['sem']:.2f}" for a in CH3_ALGORITHMS]
            lines.append(f"| {R} | " + " | ".join(cells) + " |")
        lines.append("")
    for fig, what, xname in (
        ("4.2", "4 carriers, D = 3, N = 10", "overlaps"),
        ("4.3", "D = 3, N = 10, 10 overlaps", "carriers"),
    ):
        if fig not in results:
            continue
        lines += [
            f"### Fig. {fig}: {what}, {s['trials_ch4']} trials, {s['iterations']} MCTS iterations per stage "
            "(mean reward +- SEM)",
            "",
            f"| {xname} | " + " | ".join(CH4_LABELS[a] for a in CH4_ALGORITHMS) + " | upper bound |",
            "|---|" + "---|" * len(CH4_ALGORITHMS) + "---|",
        ]
        for x, row in results[fig]["rows"].items():
            cells = [f"{row[a]['mean']:.2f} +- {row[a]['sem']:.2f}" for a in (*CH4_ALGORITHMS, BOUND)]
            lines.append(f"| {x} | " + " | ".join(cells) + " |")
        lines += [
            "",
            f"Fig. {fig}, % of the upper bound on the Bayes optimum (paired with the bound's trials, mean "
            "+- SEM; each planner is at least this close to optimal): controlled (each reward minus the "
            "penalty its own path pays: the same mean, less noise), then in brackets uncontrolled:",
            "",
            f"| {xname} | penalty | " + " | ".join(CH4_LABELS[a] for a in CH4_ALGORITHMS) + " |",
            "|---|---|" + "---|" * len(CH4_ALGORITHMS),
        ]
        for x, row in results[fig]["rows"].items():
            cells = [
                f"{row[a]['pct_bound']:.1f} +- {row[a]['pct_bound_sem']:.1f} "
                f"({row[a]['pct_bound_plain']:.1f} +- {row[a]['pct_bound_plain_sem']:.1f})"
                for a in CH4_ALGORITHMS
            ]
            lines.append(f"| {x} | {row[BOUND]['penalty']} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def plots(results: dict, out: Path) -> list[Path]:
    """PNG plots in the thesis's layout; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    s = results["settings"]
    if "ch3" in results and "3" in results["ch3"] and "3.3" in s["figures"]:
        row = results["ch3"]["3"]
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        names = [CH3_LABELS[a] for a in CH3_ALGORITHMS]
        means = [row[a]["mean"] for a in CH3_ALGORITHMS]
        sems = [row[a]["sem"] for a in CH3_ALGORITHMS]
        bars = ax.bar(names, means, yerr=sems, capsize=4, color="#4c72b0")
        for b, a in zip(bars, CH3_ALGORITHMS, strict=True):
            ax.annotate(
                f"{row[a]['pct_oracle']:.0f}%",
                (b.get_x() + b.get_width() / 2, b.get_height()),
                ha="center",
                va="bottom",
                xytext=(0, 4),
                textcoords="offset points",
            )
        ax.set_ylabel("features captured (mean +- SEM)")
        ax.set_title(f"Fig. 3.3: R = 3 passengers, N = 60, {s['trials_ch3']} trials")
        fig.tight_layout()
        written.append(out / "fig3_3.png")
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)
    if "ch3" in results and "3.4" in s["figures"]:
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        Rs = [int(r) for r in results["ch3"]]
        for a in CH3_ALGORITHMS:
            ys = [results["ch3"][str(R)][a]["pct_oracle"] for R in Rs]
            es = [results["ch3"][str(R)][a]["pct_sem"] for R in Rs]
            ax.errorbar(Rs, ys, yerr=es, marker="o", capsize=3, label=CH3_LABELS[a])
        ax.set_xlabel("passengers R")
        ax.set_ylabel("% of oracle (mean +- SEM)")
        ax.set_title(f"Fig. 3.4: N = 60, {s['trials_ch3']} trials")
        ax.legend(fontsize=8)
        fig.tight_layout()
        written.append(out / "fig3_4.png")
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)
    for key, xlabel, title in (
        ("4.2", "number of overlaps", "Fig. 4.2: 4 carriers, D = 3, N = 10"),
        ("4.3", "number of carriers", "Fig. 4.3: D = 3, N = 10, 10 overlaps"),
    ):
        if key not in results:
            continue
        rows = results[key]["rows"]
        xs = [int(x) for x in rows]
        fig, ax = plt.subplots(figsize=(6.4, 4.0))
        for a in CH4_ALGORITHMS:
            ax.errorbar(
                xs,
                [rows[str(x)][a]["mean"] for x in xs],
                yerr=[rows[str(x)][a]["sem"] for x in xs],
                marker="o",
                capsize=3,
                label=CH4_LABELS[a],
            )
        ax.set_xlabel(xlabel)
        ax.set_ylabel("features captured (mean +- SEM)")
        ax.set_title(f"{title}, {s['trials_ch4']} trials, {s['iterations']} it.")
        ax.legend(fontsize=8)
        fig.tight_layout()
        written.append(out / f"fig{key.replace('.', '_')}.png")
        fig.savefig(written[-1], dpi=120)
        plt.close(fig)
    return written


def parse_figures(text: str) -> tuple[str, ...]:
    """'3.3,4.2' -> ('3.3', '3.4', '4.2'); 3.3 and 3.4 come from the same runs."""
    figs = [f.strip() for f in text.split(",") if f.strip()]
    bad = [f for f in figs if f not in FIGURES]
    if bad or not figs:
        raise PlanningError(
            f"--figures: unknown figure(s) {brief(', '.join(bad)) if bad else '(none)'} "
            f"(known: {', '.join(FIGURES)})"
        )
    out = set(figs)
    if "3.3" in out or "3.4" in out:
        out |= {"3.3", "3.4"}
    return tuple(f for f in FIGURES if f in out)


def parse_grid(text: str, field: str, minimum: int, maximum: int) -> tuple[int, ...]:
    """'0,5,10' or '0-20' or '0-20:2' -> integers in minimum..maximum (checked before a range is
    listed, so a mistyped bound is one line, never a list that fills the memory)."""
    spans: list[tuple[int, int, int]] = []  # (first, last, step); a single value is (v, v, 1)
    try:
        for part in text.split(","):
            part = part.strip()
            if "-" in part:
                rng, _, step = part.partition(":")
                a, b = (int(v) for v in rng.split("-"))
                spans.append((a, b, int(step) if step else 1))
            elif part:
                spans.append((int(part), int(part), 1))
        if any(step < 1 for _, _, step in spans):
            raise ValueError
    except ValueError:
        raise PlanningError(
            f"{field}: expected integers like '0,5,10' or '0-20:2', got {brief(text)}"
        ) from None
    if not spans or any(a < minimum or b > maximum for a, b, _ in spans):
        raise PlanningError(f"{field}: values must be in {minimum}..{maximum}, got {brief(text)}") from None
    vals = {v for a, b, step in spans for v in range(a, b + 1, step)}
    if not vals:
        raise PlanningError(f"{field}: no values in {brief(text)}") from None
    return tuple(sorted(vals))


def write_outputs(results: dict, out: Path, command: str) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=1) + "\n", encoding="utf-8")
    (out / "results.md").write_text(markdown(results, command) + "\n", encoding="utf-8")
    return [out / "results.json", out / "results.md", *plots(results, out)]


def estimate_seconds(settings: Settings, per_decision: float) -> float:
    """Rough wall time: MCTS decisions dominate (per_decision seconds each, split over workers)."""
    decisions = 0
    if "4.2" in settings.figures:
        decisions += len(settings.overlaps) * settings.trials_ch4 * 2 * 10
    if "4.3" in settings.figures:
        decisions += len(settings.carriers) * settings.trials_ch4 * 2 * 10
    return decisions * per_decision / max(1, settings.workers)


__all__: Sequence[str] = (
    "FIGURES",
    "LAM",
    "Settings",
    "ch3_problem",
    "markdown",
    "parse_figures",
    "parse_grid",
    "plots",
    "run",
    "write_outputs",
)
