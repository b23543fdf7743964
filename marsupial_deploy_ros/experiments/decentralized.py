"""Decentralized planning under lost communications: dec_rollout against the centralized planners.

On the Fig. 4.2 set-up (4 carriers, D = 3, N = 10, 5/10/20 overlaps) and the SubT team scenario,
every planner runs on the same sampled trials with the same planner seeds (paired): per-carrier
``ssap``, centralized ``ssap_conflict`` and ``rollout_ssap``, and ``dec_rollout`` at each message loss
and delay. A scale part times each carrier's own decision on a 20-carrier, 200-stage mission.
``marsupial-deploy benchmark comms`` runs it and writes the table, the JSON and the plot.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from marsupial_deploy_ros.experiments.instances import check_overlaps, fig42_problem
from marsupial_deploy_ros.experiments.sweep import evaluate, mean_sem
from marsupial_deploy_ros.planning.comms import Comms, Link
from marsupial_deploy_ros.planning.conflicts import check_points
from marsupial_deploy_ros.planning.errors import PlanningError, at_least, brief
from marsupial_deploy_ros.planning.evaluation import check_trials, sample_trials, stage_state
from marsupial_deploy_ros.planning.planner import check_iterations, make_planner
from marsupial_deploy_ros.planning.problem import Problem

CENTRAL = ("ssap", "ssap_conflict", "rollout_ssap")
SUBT_SCENARIO = Path(__file__).resolve().parents[2] / "config" / "scenarios" / "subt_alpha_team.yaml"


@dataclass
class Settings:
    """What ``benchmark comms`` measures (its command-line options)."""

    trials: int = 30
    seed: int = 0
    losses: tuple[float, ...] = (0.0, 0.25, 0.5, 0.9, 1.0)
    delays: tuple[int, ...] = (0, 1, 2)
    overlaps: tuple[int, ...] = (5, 10, 20)
    samples: int = 256  # dec_rollout futures per carrier decision
    rollout_samples: int = 256  # rollout_ssap futures per decision
    subt_scenario: str | None = None
    scale_carriers: int = 20
    scale_stages: int = 200
    scale_loss: float = 0.25
    skip: tuple[str, ...] = ()
    workers: int = 1
    progress: bool = True
    cells: list[tuple[float, int]] = field(init=False)

    def __post_init__(self) -> None:
        for name in ("trials", "scale_carriers", "scale_stages", "workers"):
            at_least(name, getattr(self, name), 1)
        check_trials(self.trials)
        check_iterations(self.samples, "samples")
        check_iterations(self.rollout_samples, "rollout_samples")
        check_points(self.scale_carriers, self.scale_stages, "scale_stages")
        for k in self.overlaps:
            check_overlaps(k)
        for x in self.losses:
            Link(float(x))  # checks the range
        for d in self.delays:
            Link(0.0, int(d))
        unknown = set(self.skip) - {"fig42", "subt", "scale"}
        if unknown:
            raise PlanningError(
                f"skip: unknown part {brief(sorted(unknown)[0])} (parts: fig42, subt, scale)"
            ) from None
        # every delay at each loss below 1; a delay means nothing when every message is lost
        self.cells = [(float(x), int(d)) for x in self.losses for d in (self.delays if x < 1 else (0,))]


def _say(settings: Settings, text: str) -> None:
    if settings.progress:
        print(text, file=sys.stderr, flush=True)


def cell_label(loss: float, delay: int) -> str:
    return f"dec_rollout loss={loss:g} delay={delay}"


def paired(problem: Problem, settings: Settings, tag: str) -> dict:
    """Every planner on the same ``settings.trials`` sampled trials; rewards and paired differences."""
    trials = sample_trials(problem, settings.trials, settings.seed)
    rewards: dict[str, np.ndarray] = {}
    ms: dict[str, float] = {}
    runs: list[tuple[str, str, dict]] = [(name, name, {}) for name in CENTRAL]
    runs += [(cell_label(x, d), "dec_rollout", {"comms": Comms(Link(x, d))}) for x, d in settings.cells]
    for label, name, options in runs:
        iterations = settings.rollout_samples if name == "rollout_ssap" else None
        if name == "dec_rollout":
            iterations = settings.samples
        t0 = time.perf_counter()
        res = evaluate(problem, name, trials, settings.seed, iterations, workers=settings.workers, **options)
        rewards[label] = res.rewards
        secs = [s for t in res.trials for s in t.decide_seconds]
        ms[label] = 1e3 * float(np.median(secs)) if secs else 0.0
        _say(settings, f"[{tag}] {label}: {res.mean_reward:.3f} ({time.perf_counter() - t0:.1f} s)")
    out: dict = {"trials": settings.trials, "planners": {}}
    for label, r in rewards.items():
        m, se = mean_sem(r)
        entry = {"mean_reward": m, "sem": se, "ms_per_stage": ms[label], "rewards": r.tolist()}
        for ref in ("rollout_ssap", "ssap_conflict"):
            if label != ref:
                dm, dse = mean_sem(r - rewards[ref])
                entry[f"vs_{ref}"] = {"diff": dm, "sem": dse, "ratio": m / rewards[ref].mean()}
        out["planners"][label] = entry
    return out


def scale(settings: Settings) -> dict:
    """Per-carrier decision times of one dec_rollout mission on a large instance (D = 3, max 3 points
    per overlap, C * N / 10 overlaps); the carriers' decisions of a stage are timed one by one."""
    C, N = settings.scale_carriers, settings.scale_stages
    problem = fig42_problem(C * N // 10, settings.seed, carriers=C, stages=N, max_size=3)
    obs = sample_trials(problem, 1, settings.seed)[0]
    planner = make_planner(
        "dec_rollout",
        seed=settings.seed,
        iterations=settings.samples,
        comms=Comms(Link(settings.scale_loss, 1)),
    )
    dep = np.zeros((C, N), dtype=bool)
    secs: list[np.ndarray] = []
    cpu: list[np.ndarray] = []
    t0 = time.perf_counter()
    for j in range(N):
        dep[:, j] = planner.decide(problem, stage_state(problem, obs, dep, j))
        secs.append(planner.last_info["carrier_seconds"])
        cpu.append(planner.last_info["carrier_cpu_seconds"])
    wall = time.perf_counter() - t0
    out = {
        "carriers": C,
        "stages": N,
        "loss": settings.scale_loss,
        "delay": 1,
        "mission_s": wall,
        "deployed": int(dep.sum()),
        "payload": int(problem.passengers.sum()),
        "load_average": _load_average(),
    }
    for key, times in (("", secs), ("cpu_", cpu)):
        per = 1e3 * np.concatenate(times)
        out["decisions"] = int(per.size)
        out[f"{key}mean_ms"] = float(per.mean())
        out[f"{key}median_ms"] = float(np.median(per))
        out[f"{key}p95_ms"] = float(np.percentile(per, 95))
        out[f"{key}max_ms"] = float(per.max())
    _say(
        settings,
        f"[scale] {C} x {N}: wall median {out['median_ms']:.2f} ms, p95 {out['p95_ms']:.2f} ms, max "
        f"{out['max_ms']:.2f} ms; CPU max {out['cpu_max_ms']:.2f} ms",
    )
    return out


def _load_average() -> float | None:
    """The machine's 1-minute load average (None where the OS has none): the wall times' context."""
    try:
        import os

        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return None


def run(settings: Settings) -> dict:
    """All parts not skipped: {"fig42": {k: paired}, "subt": paired, "scale": {...}}."""
    out: dict = {"settings": {"trials": settings.trials, "seed": settings.seed, "samples": settings.samples}}
    if "fig42" not in settings.skip:
        out["fig42"] = {
            str(k): paired(fig42_problem(k, settings.seed), settings, f"fig4.2 k={k}")
            for k in settings.overlaps
        }
    if "subt" not in settings.skip:
        from marsupial_deploy_ros.io.specs import load_scenario

        path = Path(settings.subt_scenario) if settings.subt_scenario else SUBT_SCENARIO
        scenario = load_scenario(path)
        out["subt"] = {"scenario": path.name, **paired(scenario.problem, settings, "subt")}
    if "scale" not in settings.skip:
        out["scale"] = scale(settings)
    return out


def _parts(report: dict) -> list[tuple[str, dict]]:
    parts = [(f"Fig. 4.2, {k} overlaps", v) for k, v in report.get("fig42", {}).items()]
    if "subt" in report:
        parts.append((f"SubT team ({report['subt']['scenario']})", report["subt"]))
    return parts


def markdown(report: dict) -> str:
    """The loss-curve table: mean reward +- SEM and the paired ratio to centralized rollout_ssap."""
    lines = []
    for title, part in _parts(report):
        lines += [
            f"**{title}** ({part['trials']} paired trials)",
            "",
            "| planner | reward | vs rollout_ssap | vs ssap_conflict | ms / stage |",
            "|---|---|---|---|---|",
        ]
        for label, e in part["planners"].items():
            cells = []
            for ref in ("rollout_ssap", "ssap_conflict"):
                v = e.get(f"vs_{ref}")
                cells.append(
                    "—"
                    if v is None
                    else f"{100 * (v['ratio'] - 1):+.1f}% ({v['diff']:+.2f} ± {v['sem']:.2f})"
                )
            lines.append(
                f"| {label} | {e['mean_reward']:.2f} ± {e['sem']:.2f} | {cells[0]} | {cells[1]} | "
                f"{e['ms_per_stage']:.1f} |"
            )
        lines.append("")
    if "scale" in report:
        s = report["scale"]
        load = s.get("load_average")
        lines += [
            f"**Scale** ({s['carriers']} carriers × {s['stages']} stages, loss {s['loss']:g}, "
            f"delay {s['delay']}): {s['decisions']} carrier decisions; {s['deployed']} of {s['payload']} "
            "passengers deployed.",
            "",
            "| per carrier decision | mean | median | p95 | max |",
            "|---|---|---|---|---|",
            f"| wall time (ms) | {s['mean_ms']:.2f} | {s['median_ms']:.2f} | {s['p95_ms']:.2f} | "
            f"{s['max_ms']:.2f} |",
            f"| CPU time (ms) | {s['cpu_mean_ms']:.2f} | {s['cpu_median_ms']:.2f} | {s['cpu_p95_ms']:.2f} | "
            f"{s['cpu_max_ms']:.2f} |",
            "",
            f"Load average during the run: {load:.1f}." if load is not None else "",
            "",
        ]
    return "\n".join(lines)


def plot(report: dict, path: str | Path, delays: Sequence[int] = (0, 1, 2)) -> None:
    """Reward vs message loss (one panel per part), the centralized planners as horizontal lines."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    parts = _parts(report)
    if not parts:
        raise PlanningError("plot: nothing measured (every part skipped)") from None
    fig, axes = plt.subplots(1, len(parts), figsize=(4.2 * len(parts), 3.6), squeeze=False)
    for ax, (title, part) in zip(axes[0], parts, strict=True):
        pl = part["planners"]
        for name, style in zip(CENTRAL, (":", "--", "-"), strict=True):
            ax.axhline(pl[name]["mean_reward"], color="grey", ls=style, lw=1, label=name)
        for d in delays:
            pts = sorted(
                (float(k.split("loss=")[1].split()[0]), v)
                for k, v in pl.items()
                if k.startswith("dec_rollout") and (k.endswith(f"delay={d}") or "loss=1 " in k)
            )
            if pts:
                xs = [p[0] for p in pts]
                ax.errorbar(
                    xs,
                    [p[1]["mean_reward"] for p in pts],
                    yerr=[p[1]["sem"] for p in pts],
                    marker="o",
                    ms=3,
                    capsize=2,
                    label=f"dec_rollout, delay {d}",
                )
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("message loss probability")
        ax.set_ylabel("mean reward (with conflicts)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
