"""The thesis's SubT comparisons on our recordings (chapter 3: one carrier; chapter 4: three).

Chapter 3 (thesis Fig. 3.6). Each carrier's one-carrier recording (a point every 2.5 m) is one
mission; for R passengers, SSAP runs with a Poisson prior (mean of the carrier's own values), a CMP
prior (least-squares fit to its own histogram, the thesis's method), its own histogram (the "ground
truth" prior), and CMP / histogram priors fitted to *another* carrier's recording (inter-robot
transfer: every ordered pair of carriers); partition_cayley_moser (with the transferred histogram),
partition_secretary, partition_oracle and random (mean of >= 20 seeds per case) are the baselines.
Scores are % of the hindsight oracle of the same (carrier, R); the table gives mean and SEM over
all (carrier[, source], R) cases.

Chapter 4 (thesis 4.3.3). Missions: the team recording (100 s stages, staggered starts) and
`variants` launch-schedule variants built from the one-carrier tracks: carrier start offsets and
the decision-clock phase drawn from the seed. Overlaps: points of different carriers within 30 m.
Each carrier's prior is the histogram of the other carriers' one-carrier recordings. Stochastic
planners run `seeds` seeds per mission; reward = features captured (values with the overlap
penalty x / (1 + k)). Mean and SEM are over all (mission, seed) runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from marsupial_deploy_ros.experiments.sweep import mean_sem
from marsupial_deploy_ros.subt.counter import DecisionSchedule, ValueTrack, by_interval
from marsupial_deploy_ros.subt.errors import SubtError

DATA_DIR = Path(__file__).resolve().parent.parent / "data"
SHARED_SCAN = (
    Path(__file__).resolve().parents[3]
    / "shared"
    / "subt"
    / ("Urban_Circuit_LowRes_Scan_alpha_LowerFloor.pcd.zip")
)
CH4_ALGORITHMS = ("mcts_ssap", "ssap", "mcts_random", "random")
THESIS_CH4 = {"mcts_ssap": 157, "ssap": 122, "mcts_random": 114, "random": 68}


@dataclass(frozen=True)
class CompareConfig:
    """What to run (defaults = docs/subt.md)."""

    passengers: tuple[int, ...] = (1, 2, 3, 4, 5)
    team_passengers: int = 2
    variants: int = 5
    seeds: int = 5
    iterations: int = 2000
    extra: tuple[str, ...] = ()
    seed: int = 0
    prefix: str = "subt_alpha"
    interval: float = 100.0
    stages: int = 19
    conflict_radius: float = 30.0
    max_offset: float = 400.0  # s, latest start of a carrier in a variant


def load_recordings(data: str | Path | None, prefix: str = "subt_alpha") -> tuple[dict, object]:
    """One-carrier missions {carrier: Mission} and the team Mission from a data directory."""
    from marsupial_deploy_ros.io.bags import read_mission

    folder = Path(data) if data is not None else DATA_DIR
    singles = {}
    for path in sorted(folder.glob(f"{prefix}_r*.mcap")):
        mission = read_mission(path)
        singles[mission.carriers[0]] = mission
    team_path = folder / f"{prefix}_team.mcap"
    if not singles or not team_path.exists():
        raise SubtError(f"data: {folder} needs {prefix}_r*.mcap and {prefix}_team.mcap") from None
    return singles, read_mission(team_path)


def _values(mission) -> np.ndarray:
    v = np.asarray(mission.values[0], dtype=np.float64)
    return v[np.asarray(mission.valid[0], dtype=bool)]


# ------------------------------------------------------------------------------------------ chapter 3


def chapter3(singles: dict, config: CompareConfig) -> dict:
    """% of oracle per algorithm (see the module docstring)."""
    from marsupial_deploy_ros.planning.evaluation import evaluate_one
    from marsupial_deploy_ros.planning.fitting import fit_cmp, fit_histogram, fit_poisson
    from marsupial_deploy_ros.planning.problem import Problem

    carriers = list(singles)
    fits = {}
    for c in carriers:
        v = _values(singles[c])
        fits[c] = {"poisson": fit_poisson(v), "cmp": fit_cmp(v, "mse"), "histogram": fit_histogram(v)}
    rows: dict[str, list[float]] = {}
    by_r: dict[str, dict[int, list[float]]] = {}
    raw = []

    def add(name: str, r: int, pct: float) -> None:
        rows.setdefault(name, []).append(pct)
        by_r.setdefault(name, {}).setdefault(r, []).append(pct)

    for c in carriers:
        obs = _values(singles[c])[None, :]
        n = obs.shape[1]
        others = [o for o in carriers if o != c] or [c]
        for r in config.passengers:
            if r > n:
                continue

            def run(prior, algorithm: str, seed: int = 0, obs=obs, r=r, n=n, c=c) -> float:
                problem = Problem.stationary([c], r, n, prior)
                return evaluate_one(problem, algorithm, obs, seed).reward

            oracle = run(fits[c]["histogram"], "oracle")
            if not oracle > 0:
                continue

            def pct(x: float, oracle=oracle) -> float:
                return 100.0 * x / oracle

            for fam, label in (
                ("poisson", "ssap_poisson"),
                ("cmp", "ssap_cmp"),
                ("histogram", "ssap_histogram"),
            ):
                add(label, r, pct(run(fits[c][fam], "ssap")))
            for o in others:
                add("ssap_cmp_transfer", r, pct(run(fits[o]["cmp"], "ssap")))
                add("ssap_histogram_transfer", r, pct(run(fits[o]["histogram"], "ssap")))
                add("partition_cayley_moser", r, pct(run(fits[o]["histogram"], "partition_cayley_moser")))
            add("partition_secretary", r, pct(run(fits[c]["histogram"], "partition_secretary")))
            add("partition_oracle", r, pct(run(fits[c]["histogram"], "partition_oracle")))
            # random is cheap and very spread out: at least 20 seeds per case
            seeds = range(max(20, config.seeds))
            rand = [pct(run(fits[c]["histogram"], "random", config.seed + s)) for s in seeds]
            add("random", r, float(np.mean(rand)))
            raw.append({"carrier": c, "passengers": r, "stages": n, "oracle": oracle})
    table = {}
    for name, vals in rows.items():
        mean, sem = mean_sem(vals)
        table[name] = {
            "mean_pct": mean,
            "sem": sem,
            "cases": len(vals),
            "by_passengers": {int(r): float(np.mean(v)) for r, v in sorted(by_r[name].items())},
        }
    fitted = {
        c: {k: p.to_spec() for k, p in f.items() if k != "histogram"}
        | {
            "mean": float(np.mean(_values(singles[c]))),
            "var": float(np.var(_values(singles[c]))),
            "stages": len(_values(singles[c])),
        }
        for c, f in fits.items()
    }
    return {"table": table, "cases": raw, "fits": fitted}


# ------------------------------------------------------------------------------------------ chapter 4


def track_of(mission) -> ValueTrack:
    """A one-carrier recording as a value track (its 2.5 m points)."""
    ok = np.asarray(mission.valid[0], dtype=bool)
    return ValueTrack(
        carrier=mission.carriers[0],
        stamps_ns=np.asarray(mission.stamps_ns[0])[ok].astype(np.int64),
        positions=np.asarray(mission.positions[0])[ok],
        values=np.asarray(mission.values[0])[ok],
    )


def variant_missions(singles: dict, config: CompareConfig) -> list[DecisionSchedule]:
    """Launch-schedule variants: carrier 0 starts at 0 s, the others at seeded offsets; seeded phase."""
    rng = np.random.default_rng(config.seed + 1000)
    tracks = [track_of(m) for m in singles.values()]
    out = []
    for _ in range(config.variants):
        offsets = np.concatenate([[0.0], np.sort(rng.uniform(0.0, config.max_offset, len(tracks) - 1))])
        phase = float(rng.uniform(0.0, config.interval))
        shifted = [
            ValueTrack(
                t.carrier,
                t.stamps_ns - t.stamps_ns[0] + round((off + phase) * 1e9),
                t.positions,
                t.values,
            )
            for t, off in zip(tracks, offsets, strict=True)
        ]
        out.append(by_interval(shifted, config.interval, config.stages, start_ns=0))
    return out


def team_problem(schedule: DecisionSchedule, singles: dict, passengers: int, radius: float):
    """Problem of a team mission: per-carrier transferred histogram priors, 30 m overlaps."""
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.fitting import fit_histogram
    from marsupial_deploy_ros.planning.problem import Problem

    priors = []
    for c in schedule.carriers:
        others = [_values(m) for o, m in singles.items() if o != c] or [_values(singles[c])]
        priors.append(fit_histogram(np.concatenate(others)))
    conflicts = Conflicts.from_positions(schedule.positions, radius, schedule.valid)
    return Problem.stationary(
        list(schedule.carriers), passengers, schedule.values.shape[1], priors, conflicts, schedule.valid
    )


def schedule_of(mission) -> DecisionSchedule:
    """The team recording as a schedule."""
    return DecisionSchedule(
        carriers=tuple(mission.carriers),
        values=np.asarray(mission.values, dtype=np.float64),
        valid=np.asarray(mission.valid, dtype=bool),
        positions=np.nan_to_num(np.asarray(mission.positions, dtype=np.float64)),
        stamps_ns=np.asarray(mission.stamps_ns, dtype=np.int64),
    )


def chapter4(singles: dict, team, config: CompareConfig) -> dict:
    """Features captured per algorithm over missions x seeds (see the module docstring)."""
    from marsupial_deploy_ros.planning.evaluation import evaluate_one

    missions = [schedule_of(team), *variant_missions(singles, config)]
    algorithms = list(CH4_ALGORITHMS) + [a for a in config.extra if a not in CH4_ALGORITHMS]
    deterministic = {"ssap", "oracle"}
    results: dict[str, list[float]] = {a: [] for a in [*algorithms, "oracle"]}
    per_mission: list[dict] = []
    deployments: dict[str, np.ndarray] = {}
    shown: dict[str, float] = {}
    for mi, sched in enumerate(missions):
        problem = team_problem(sched, singles, config.team_passengers, config.conflict_radius)
        obs = np.where(sched.valid, sched.values, np.nan)
        row: dict = {
            "mission": "team" if mi == 0 else f"variant{mi}",
            "valid": sched.valid.sum(axis=1).tolist(),
        }
        for a in [*algorithms, "oracle"]:
            seeds = 1 if a in deterministic else config.seeds
            got = []
            for s in range(seeds):
                opts = {"iterations": config.iterations} if a.startswith("mcts") else {}
                res = evaluate_one(problem, a, obs, config.seed + s, **opts)
                got.append(res.reward)
                if mi == 0 and s == 0:
                    deployments[a] = res.deployments
                    shown[a] = res.reward
                if res.label:
                    row.setdefault("labels", {})[a] = res.label
            results[a].extend(got)
            row[a] = float(np.mean(got))
        per_mission.append(row)
    table = {}
    for a, vals in results.items():
        mean, sem = mean_sem(vals)
        table[a] = {"mean": mean, "sem": sem, "runs": len(vals), "thesis": THESIS_CH4.get(a)}
    return {
        "table": table,
        "missions": per_mission,
        "deployments": deployments,
        "shown": shown,
        "base": missions[0],
    }


# ------------------------------------------------------------------------------------------ figure


def plot_map(singles: dict, ch4: dict, out: Path, scan: str | Path | None) -> Path:
    """Scan from above, carrier paths, decision points coloured by value, each algorithm's deployments."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = None
    if scan is not None and Path(scan).exists():
        from marsupial_deploy_ros.subt.grid import load_scan

        points = load_scan(scan)
    base: DecisionSchedule = ch4["base"]
    algos = list(ch4["deployments"])
    panels = 1 + len(algos)
    cols = 4
    rows = math.ceil(panels / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 7.0 * rows), squeeze=False)
    colours = ["tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown"]
    vmax = max(float(np.nanmax(_values(m))) for m in singles.values())

    every = np.concatenate([np.asarray(m.positions[0]) for m in singles.values()])
    lo = np.nanmin(every, axis=0) - 10.0
    hi = np.nanmax(every, axis=0) + 10.0

    def background(ax) -> None:
        if points is not None:
            sub = points[:: max(1, len(points) // 60000)]
            ax.scatter(sub[:, 0], sub[:, 1], s=0.2, c="0.8", linewidths=0, rasterized=True)
        for k, m in enumerate(singles.values()):
            pos = np.asarray(m.positions[0])
            ax.plot(pos[:, 0], pos[:, 1], "-", lw=1.0, color=colours[k % 5], alpha=0.8, label=m.carriers[0])
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel("x (m, DARPA frame)")
        ax.set_ylabel("y (m)")

    ax = axes[0][0]
    background(ax)
    for m in singles.values():
        pos = np.asarray(m.positions[0])
        sc = ax.scatter(
            pos[:, 0], pos[:, 1], c=m.values[0], s=10, cmap="viridis", vmin=0, vmax=vmax, zorder=3
        )
    fig.colorbar(sc, ax=ax, shrink=0.6, label="frontier value")
    ax.set_title("scan, carrier paths, one-carrier\ndecision points (every 2.5 m)", fontsize=10)
    ax.legend(loc="upper right", fontsize=8)
    for i, a in enumerate(algos):
        ax = axes[(i + 1) // cols][(i + 1) % cols]
        background(ax)
        ok = base.valid
        ax.scatter(
            base.positions[ok][:, 0],
            base.positions[ok][:, 1],
            c=base.values[ok],
            s=14,
            cmap="viridis",
            vmin=0,
            vmax=vmax,
            zorder=3,
        )
        dep = ch4["deployments"][a]
        for c in range(dep.shape[0]):
            js = np.flatnonzero(dep[c])
            ax.scatter(
                base.positions[c, js, 0],
                base.positions[c, js, 1],
                marker="*",
                s=220,
                facecolors="none",
                edgecolors=colours[c % 5],
                linewidths=1.8,
                zorder=4,
            )
        ax.set_title(
            f"{a}: team mission, first seed\n{ch4['shown'][a]:.0f} features "
            f"(mean over all runs {ch4['table'][a]['mean']:.0f})",
            fontsize=10,
        )
    for k in range(panels, rows * cols):
        axes[k // cols][k % cols].axis("off")
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


# ------------------------------------------------------------------------------------------ report


def markdown(ch3: dict, ch4: dict, config: CompareConfig) -> str:
    """The two tables as Markdown."""
    lines = ["### Chapter 3: one carrier, % of oracle", ""]
    rs = list(config.passengers)
    lines.append("| algorithm | mean % of oracle | SEM | cases | " + " | ".join(f"R={r}" for r in rs) + " |")
    lines.append("|---|---|---|---|" + "---|" * len(rs))
    order = sorted(ch3["table"], key=lambda k: -ch3["table"][k]["mean_pct"])
    for name in order:
        t = ch3["table"][name]
        per = " | ".join(f"{t['by_passengers'].get(r, float('nan')):.1f}" for r in rs)
        lines.append(f"| {name} | {t['mean_pct']:.1f} | {t['sem']:.1f} | {t['cases']} | {per} |")
    t3 = ch3["table"]
    if "ssap_cmp" in t3 and "ssap_poisson" in t3 and t3["ssap_poisson"]["mean_pct"] > 0:
        gain = 100.0 * (t3["ssap_cmp"]["mean_pct"] / t3["ssap_poisson"]["mean_pct"] - 1.0)
        lines += [
            "",
            f"SSAP-CMP vs SSAP-Poisson: {gain:+.1f}% (thesis: +18%; CMP 87%, histogram 91% of oracle).",
        ]
    lines += ["", "### Chapter 4: three carriers, features captured", ""]
    lines.append("| algorithm | mean features | SEM | runs | thesis |")
    lines.append("|---|---|---|---|---|")
    for a, t in sorted(ch4["table"].items(), key=lambda kv: -kv[1]["mean"]):
        thesis = "" if t["thesis"] is None else str(t["thesis"])
        lines.append(f"| {a} | {t['mean']:.1f} | {t['sem']:.1f} | {t['runs']} | {thesis} |")
    lines += ["", "Per mission (mean over seeds):", ""]
    algos = [a for a in ch4["table"]]
    lines.append("| mission | valid stages | " + " | ".join(algos) + " |")
    lines.append("|---|---|" + "---|" * len(algos))
    for row in ch4["missions"]:
        vals = " | ".join(f"{row[a]:.1f}" for a in algos)
        lines.append(f"| {row['mission']} | {row['valid']} | {vals} |")
    return "\n".join(lines)


def compare(
    data: str | Path | None,
    out: str | Path,
    config: CompareConfig = CompareConfig(),
    scan: str | Path | None = None,
) -> dict:
    """Run both chapters, write Markdown + PNG to `out`; returns tables, markdown and file names."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SubtError(f"--out: {out} exists and is not a directory") from None
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SubtError(f"--out: cannot create {out}: {exc.strerror}") from None
    singles, team = load_recordings(data, config.prefix)
    ch3 = chapter3(singles, config)
    ch4 = chapter4(singles, team, config)
    text = markdown(ch3, ch4, config)
    md = out / "subt_compare.md"
    md.write_text(text + "\n")
    png = plot_map(singles, ch4, out / "subt_map.png", scan if scan is not None else SHARED_SCAN)
    tables = {
        "chapter3": {"table": ch3["table"], "cases": ch3["cases"], "fits": ch3["fits"]},
        "chapter4": {"table": ch4["table"], "missions": ch4["missions"]},
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in config.__dict__.items()},
    }
    return {"tables": tables, "markdown": text, "files": [str(md), str(png)]}
