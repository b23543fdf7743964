"""Optimality benchmark: every planner against the Bayes-optimal ``exact`` policy.

Part 1, random small instances (instances.random_instance, seeds seed..seed+K-1): for every
instance, the exact optimum V* = E[reward of the Bayes-optimal policy] is computed; every planner
runs the *same* sampled observation trials (a fresh planner per trial, seeded seed + trial, as in
``evaluate``). Two paired estimates of a planner's fraction of the optimum are reported:

- reward ratio: 1 + mean_t(R_planner,t - R_exact,t) / V*, the exact policy's reward on the same
  trial as a control variate (the ratio of mean rewards, with the pairing removing most noise);
- regret ratio: 1 - mean_t(sum_j [V*(s_j) - Q*(s_j, a_j)]) / V*, summing the exact one-step loss of
  each decision the planner took (performance-difference lemma; unbiased for the same quantity,
  far less noisy, and 1 exactly for ``exact``).

Mean +- standard error over instances; seconds per decision (mean over all decisions).

Part 2, the thesis's Fig. 4.2 set-up (4 carriers, D = 3, N = 10, Poisson(4), k random overlaps)
and part 3, the SubT Alpha 3-carrier scenario (if shipped): the closed-loop planners against
``mcts_ssap`` with 10,000 iterations on the same trials: paired mean difference +- SE and time per
decision. Output: a Markdown table (stdout and/or file) and JSON.

Run: ``marsupial-deploy benchmark optimality`` or ``python -m marsupial_deploy_ros.experiments.optimality``.
"""

from __future__ import annotations

import contextlib
import json
import math
import sys
import time
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from marsupial_deploy_ros.experiments.bound import Penalty, controlled_reward, upper_bound
from marsupial_deploy_ros.experiments.instances import (
    check_overlaps,
    describe,
    fig42_problem,
    random_instance,
)
from marsupial_deploy_ros.experiments.sweep import executor_for, mean_sem, run_jobs
from marsupial_deploy_ros.planning.errors import PlanningError, at_least, brief
from marsupial_deploy_ros.planning.evaluation import check_trials, decide_stage, sample_trials, stage_state
from marsupial_deploy_ros.planning.planner import check_iterations, make_planner
from marsupial_deploy_ros.planning.planners.binned import DEFAULT_BINS, check_bins
from marsupial_deploy_ros.planning.planners.exact import cached_solver


@dataclass
class Settings:
    """What to run; the defaults are the documented benchmark."""

    instances: int = 20
    trials: int = 30
    seed: int = 0
    planners: str = "exact,rollout_fleet,lookahead_ssap,rollout_ssap,mcts_ssap,ssap_conflict,ssap,random"
    mcts_iterations: int = 10_000
    closed_loop: str = "rollout_fleet,lookahead_ssap,rollout_ssap,rollout_ssap:iterations=2048"
    fig42_overlaps: list[int] = field(default_factory=lambda: [0, 5, 10, 15, 20])
    fig42_trials: int = 30
    subt_scenario: str | None = None
    subt_trials: int = 30
    subt_seeds: int = 5
    subt_penalty: str = "auto"  # the SubT part's bound (experiments.bound.Penalty; "binned": subt_bins bins)
    subt_bins: int = DEFAULT_BINS
    skip: str = ""
    json_out: str | None = None
    markdown: str | None = None
    progress: bool = True
    workers: int = 1
    scheduler: str | None = None


DEFAULT_PLANNERS = Settings.planners
DEFAULT_CLOSED_LOOP = Settings.closed_loop
SUBT_SCENARIOS = ("subt_alpha_3carriers.yaml", "subt_alpha_team.yaml")


def _parse_spec(spec: str, mcts_iterations: int, field: str = "planners") -> tuple[str, str, dict]:
    """'name' or 'name:key=value:key=value' -> (label, name, options); mcts gets the iteration budget.
    A malformed option is a PlanningError naming `field` (the list it came from)."""
    parts = spec.strip().split(":")
    name, options = parts[0], {}
    for item in parts[1:]:
        if "=" not in item:
            raise PlanningError(f"{field}: option {brief(item)} of {brief(name)} must be key=value") from None
        key, value = item.split("=", 1)
        try:
            options[key] = int(value)
        except ValueError:
            try:
                options[key] = float(value)
            except ValueError:
                options[key] = value
    if name.startswith("mcts") and "iterations" not in options:
        options["iterations"] = mcts_iterations
    label = spec.strip()
    if name.startswith("mcts") and ":" not in spec:
        label = f"{name} ({options['iterations']} it)"
    return label, name, options


def _planner(name: str, options: dict, seed: int):
    opts = dict(options)
    iterations = opts.pop("iterations", None)
    time_budget = opts.pop("time_budget", None)
    return make_planner(name, seed=seed, iterations=iterations, time_budget=time_budget, **opts)


def run_with_regret(
    problem, planner, observations: np.ndarray, solver=None
) -> tuple[float, float, list[float]]:
    """One trial stepped exactly like evaluation.run_trial; returns (reward, regret, decide seconds).

    ``regret`` sums V*(s_j) - Q*(s_j, a_j) over the decisions (NaN without a solver).
    """
    return run_stepped(problem, planner, observations, solver)[:3]


def run_stepped(
    problem, planner, observations: np.ndarray, solver=None
) -> tuple[float, float, list[float], np.ndarray]:
    """``run_with_regret`` with the deployments (C, N) made, as a fourth element."""
    obs = np.asarray(observations, dtype=float)
    C, N = len(problem.carriers), problem.stages
    dep = np.zeros((C, N), dtype=bool)
    seconds, regret = [], 0.0
    for j in range(N):
        state = stage_state(problem, obs, dep, j)
        t0 = time.perf_counter()
        action = decide_stage(problem, planner, state)
        seconds.append(time.perf_counter() - t0)
        if solver is not None:
            active = solver.active_from_history(j, state.remaining, state.deployed)
            qs = dict(solver.q_at(j, state.remaining, active, state.observed))
            regret += max(qs.values()) - qs[tuple(int(c) for c in np.flatnonzero(action))]
        dep[:, j] = action
    reward = float(problem.conflicts.reward(np.nan_to_num(obs, nan=0.0), dep))
    return reward, (regret if solver is not None else math.nan), seconds, dep


def _ms(seconds: list[float]) -> float:
    return 1000.0 * float(np.mean(seconds)) if seconds else math.nan


def _progress(enabled: bool, text: str) -> None:
    if enabled:
        print(text, file=sys.stderr, flush=True)


def _instance(job: tuple) -> dict:
    """One random small instance: the exact optimum and every planner on the same trials."""
    args, specs, i = job
    problem = random_instance(args.seed + i)
    t0 = time.perf_counter()
    solver = cached_solver(problem, problem.valid)
    v_star = solver.initial_value()
    solve_s = time.perf_counter() - t0
    trials = sample_trials(problem, args.trials, args.seed + 10_000 + i)
    exact_planner = make_planner("exact")
    exact_rewards = np.array([run_with_regret(problem, exact_planner, o)[0] for o in trials])
    row = {"seed": args.seed + i, **describe(problem), "v_star": v_star, "solve_seconds": solve_s}
    row["exact_mean_reward"] = float(exact_rewards.mean())
    bound = upper_bound(problem, trials)
    row["bound"] = {"upper_bound": bound.upper_bound, "sem": bound.sem, "oracle": bound.oracle}
    row["planners"] = {}
    acc = {label: ([], [], []) for label, _, _ in specs}
    for t, obs in enumerate(trials):  # trial-major: machine load hits every planner alike
        for label, name, options in specs:
            planner = _planner(name, options, args.seed + t)
            reward, regret, secs = run_with_regret(problem, planner, obs, solver)
            acc[label][0].append(reward)
            acc[label][1].append(regret)
            acc[label][2].extend(secs)
    for label, _, _ in specs:
        rewards, regrets, seconds = acc[label]
        diff = np.array(rewards) - exact_rewards
        row["planners"][label] = {
            "mean_reward": float(np.mean(rewards)),
            "reward_ratio": 1.0 + float(diff.mean()) / v_star,
            "regret_ratio": 1.0 - float(np.mean(regrets)) / v_star,
            "ms_per_decision": _ms(seconds),
            "seconds": seconds,
        }
    summary = " ".join(f"{lab}={row['planners'][lab]['regret_ratio']:.4f}" for lab, _, _ in specs)
    _progress(args.progress, f"[optimality] instance {i + 1}/{args.instances} V*={v_star:.3f} {summary}")
    return row


def optimality_part(args: Settings, specs, executor: Executor | None = None) -> dict:
    """Part 1: random small instances against the exact optimum."""
    per_planner = {label: {"reward_ratio": [], "regret_ratio": [], "seconds": []} for label, _, _ in specs}
    rows = sorted(
        run_jobs(_instance, [(args, specs, i) for i in range(args.instances)], executor),
        key=lambda row: row["seed"],
    )
    instances = []
    bound_ratio, oracle_ratio = [], []
    for row in rows:
        bound_ratio.append(row["bound"]["upper_bound"] / row["v_star"])
        oracle_ratio.append(row["bound"]["oracle"] / row["v_star"])
        for label, _, _ in specs:
            entry = row["planners"][label]
            per_planner[label]["reward_ratio"].append(entry["reward_ratio"])
            per_planner[label]["regret_ratio"].append(entry["regret_ratio"])
            per_planner[label]["seconds"].extend(entry.pop("seconds"))
        instances.append(row)
    table = {}
    for label, _, _ in specs:
        d = per_planner[label]
        rr, rr_se = mean_sem(d["reward_ratio"])
        gr, gr_se = mean_sem(d["regret_ratio"])
        table[label] = {
            "reward_ratio": rr,
            "reward_ratio_se": rr_se,
            "regret_ratio": gr,
            "regret_ratio_se": gr_se,
            "min_regret_ratio": float(np.min(d["regret_ratio"])) if d["regret_ratio"] else math.nan,
            "ms_per_decision": _ms(d["seconds"]),
            "median_ms_per_decision": 1000.0 * float(np.median(d["seconds"])) if d["seconds"] else math.nan,
        }
    bm, bse = mean_sem(bound_ratio)
    om, ose = mean_sem(oracle_ratio)
    bounds = {
        "bound_ratio": bm,
        "bound_ratio_se": bse,
        "max_bound_ratio": float(np.max(bound_ratio)),
        "oracle_ratio": om,
        "oracle_ratio_se": ose,
    }
    return {
        "instances": instances,
        "summary": table,
        "bounds": bounds,
        "trials": args.trials,
        "count": args.instances,
    }


def paired_part(
    problem,
    trials,
    specs,
    reference: str,
    seed: int,
    progress: bool,
    tag: str,
    bound: bool = True,
    penalty: str = "auto",
    bins: int = DEFAULT_BINS,
) -> dict:
    """Planners on the same trials; paired differences against ``reference`` (a label in specs).

    ``bound``: also the upper bound on the optimum and each planner's fraction of it (trials sampled
    from the priors only; the bound says nothing about one recorded trial), its reward controlled by
    the bound's penalty along its own path (``bound.controlled_reward``: the same mean, less noise);
    ``fraction_of_bound_plain`` is the uncontrolled fraction. ``penalty`` and ``bins``: the bound's
    (``bound.upper_bound``)."""
    rewards = {label: [] for label, _, _ in specs}
    seconds = {label: [] for label, _, _ in specs}
    paths = {label: [] for label, _, _ in specs}
    for t, obs in enumerate(trials):  # trial-major: machine load hits every planner alike
        for label, name, options in specs:
            reward, _, secs, dep = run_stepped(problem, _planner(name, options, seed + t), obs)
            rewards[label].append(reward)
            seconds[label].extend(secs)
            paths[label].append(dep)
    for label, _, _ in specs:
        rewards[label] = np.array(rewards[label])
        _progress(
            progress,
            f"[{tag}] {label}: mean {rewards[label].mean():.3f}, {_ms(seconds[label]):.1f} ms/decision",
        )
    result = upper_bound(problem, trials, penalty=penalty, bins=bins) if bound else None
    if result is not None:
        _progress(progress, f"[{tag}] upper bound {result.upper_bound:.3f} +- {result.sem:.3f}")
    out = {}
    for label, _, _ in specs:
        m, se = mean_sem(rewards[label])
        entry = {
            "mean_reward": m,
            "sem": se,
            "ms_per_decision": _ms(seconds[label]),
            "rewards": [float(v) for v in rewards[label]],
        }
        if result is not None:
            bound_values = np.array(result.values)
            fm, fse = mean_sem(rewards[label] - bound_values)  # paired: shared noise
            pen = result.value_penalty
            controlled = np.array(
                [
                    controlled_reward(pen, obs, dep, r, result.scale)
                    for obs, dep, r in zip(trials, paths[label], rewards[label], strict=True)
                ]
            )
            cm, cse = mean_sem(controlled - bound_values)
            entry.update(
                fraction_of_bound=1.0 + cm / result.upper_bound,
                fraction_of_bound_se=cse / result.upper_bound,
                fraction_of_bound_plain=1.0 + fm / result.upper_bound,
                fraction_of_bound_plain_se=fse / result.upper_bound,
                controlled_mean_reward=float(controlled.mean()),
            )
        if label != reference:
            dm, dse = mean_sem(rewards[label] - rewards[reference])
            entry.update(diff_vs_reference=dm, diff_se=dse)
        out[label] = entry
    part = {"reference": reference, "trials": len(trials), "planners": out}
    if result is not None:
        part["bound"] = {**result.as_dict(), "values": [float(v) for v in result.values]}
    return part


def _fig42(job: tuple) -> tuple[int, dict]:
    args, specs, reference, k = job
    problem = fig42_problem(k, seed=args.seed)
    trials = sample_trials(problem, args.fig42_trials, args.seed + 20_000 + k)
    return k, paired_part(problem, trials, specs, reference, args.seed, args.progress, f"fig4.2 k={k}")


def fig42_part(args: Settings, specs, reference, executor: Executor | None = None) -> dict:
    """Part 2: the Fig. 4.2 set-up at each overlap count, paired against ``reference``."""
    jobs = [(args, specs, reference, k) for k in args.fig42_overlaps]
    done = dict(run_jobs(_fig42, jobs, executor))
    return {str(k): done[k] for k in args.fig42_overlaps}


def pooled(part: dict) -> dict:
    """Paired differences vs the reference pooled over every overlap count (one row 'all')."""
    first = next(iter(part.values()))
    ref = first["reference"]
    out = {}
    for label in first["planners"]:
        rewards = np.concatenate([np.array(res["planners"][label]["rewards"]) for res in part.values()])
        base = np.concatenate([np.array(res["planners"][ref]["rewards"]) for res in part.values()])
        m, se = mean_sem(rewards)
        dm, dse = mean_sem(rewards - base)
        ms = float(np.mean([res["planners"][label]["ms_per_decision"] for res in part.values()]))
        out[label] = {
            "mean_reward": m,
            "sem": se,
            "diff_vs_reference": dm,
            "diff_se": dse,
            "ms_per_decision": ms,
        }
    return {"reference": ref, "trials": len(base), "planners": out}


def subt_part(args, specs, reference) -> dict | None:
    from marsupial_deploy_ros.io.specs import load_scenario

    path = Path(args.subt_scenario) if args.subt_scenario else None
    if path is None:
        root = Path(__file__).resolve().parents[2] / "config" / "scenarios"
        for name in SUBT_SCENARIOS:
            if (root / name).exists():
                path = root / name
                break
    if path is None or not path.exists():
        _progress(args.progress, "[subt] no SubT 3-carrier scenario found; skipped")
        return None
    scenario = load_scenario(path)
    problem = scenario.problem
    out = {"scenario": str(path.name)}
    if scenario.trials:
        rec = paired_part(
            problem,
            list(scenario.trials) * args.subt_seeds,
            specs,
            reference,
            args.seed,
            args.progress,
            "subt recorded",
            bound=False,
        )
        rec["note"] = f"recorded trial(s) x {args.subt_seeds} planner seeds"
        out["recorded"] = rec
    trials = sample_trials(problem, args.subt_trials, args.seed + 30_000)
    out["sampled"] = paired_part(
        problem,
        trials,
        specs,
        reference,
        args.seed,
        args.progress,
        "subt sampled",
        penalty=args.subt_penalty,
        bins=args.subt_bins,
    )
    return out


def _bound_cell(res: dict) -> str:
    b = res.get("bound")
    return f"{b['upper_bound']:.2f} ± {b['sem']:.2f} ({b['penalty']})" if b else "—"


def _certified(res: dict) -> str:
    """The best planner's fraction of the bound: it is at least that close to the optimum."""
    fractions = {k: e["fraction_of_bound"] for k, e in res["planners"].items() if "fraction_of_bound" in e}
    if not fractions:
        return "—"
    best = max(fractions, key=lambda k: fractions[k])
    return f"{100 * fractions[best]:.1f}% ({best})"


def _fraction(entry: dict) -> str:
    """' (97.1 ± 0.4%)': a planner's mean reward as a fraction of the upper bound (paired SE)."""
    if "fraction_of_bound" not in entry:
        return ""
    return f" ({100 * entry['fraction_of_bound']:.1f} ± {100 * entry['fraction_of_bound_se']:.1f}%)"


def markdown(result: dict) -> str:
    lines = []
    opt = result.get("optimality")
    if opt:
        lines += [
            f"Random small instances: {opt['count']} instances x {opt['trials']} paired trials "
            "(fraction of the exact Bayes optimum, mean ± SE over instances).",
            "",
            "| planner | regret ratio | reward ratio | worst instance | ms / decision |",
            "|---|---|---|---|---|",
        ]
        for label, row in opt["summary"].items():
            lines.append(
                f"| {label} | {row['regret_ratio']:.4f} ± {row['regret_ratio_se']:.4f} | "
                f"{row['reward_ratio']:.4f} ± {row['reward_ratio_se']:.4f} | {row['min_regret_ratio']:.4f} | "
                f"{row['ms_per_decision']:.2f} |"
            )
        b = opt.get("bounds")
        if b:
            lines += [
                "",
                f"Upper bound (information relaxation, auto penalty) / V*: {b['bound_ratio']:.4f} ± "
                f"{b['bound_ratio_se']:.4f} (worst {b['max_bound_ratio']:.4f}); plain hindsight oracle / V*: "
                f"{b['oracle_ratio']:.4f} ± {b['oracle_ratio_se']:.4f}.",
            ]
        lines.append("")
    for key, title in (("fig42", "Fig. 4.2 set-up (4 carriers, D = 3, N = 10)"),):
        part = result.get(key)
        if not part:
            continue
        ref = next(iter(part.values()))["reference"]
        labels = list(next(iter(part.values()))["planners"])
        lines += [
            f"{title}: paired difference vs {ref} (same trials), mean ± SE; ms / decision in brackets; "
            "in parentheses the fraction of the upper bound on the optimum (at least that close to optimal).",
            "",
            "| overlaps | upper bound (penalty) | " + " | ".join(labels) + " | best certified |",
            "|---|---|" + "---|" * len(labels) + "---|",
        ]
        for k, res in part.items():
            cells = [_bound_cell(res)]
            for label in labels:
                e = res["planners"][label]
                if label == ref:
                    cells.append(f"{e['mean_reward']:.2f} ± {e['sem']:.2f} [{e['ms_per_decision']:.1f}]")
                else:
                    cells.append(
                        f"{e['diff_vs_reference']:+.2f} ± {e['diff_se']:.2f} [{e['ms_per_decision']:.1f}]"
                    )
                cells[-1] += _fraction(e)
            cells.append(_certified(res))
            lines.append(f"| {k} | " + " | ".join(cells) + " |")
        pool = result.get(f"{key}_pooled")
        if pool:
            cells = ["—"]
            for label in labels:
                e = pool["planners"][label]
                if label == ref:
                    cells.append(f"{e['mean_reward']:.2f} ± {e['sem']:.2f} [{e['ms_per_decision']:.1f}]")
                else:
                    cells.append(
                        f"{e['diff_vs_reference']:+.2f} ± {e['diff_se']:.2f} [{e['ms_per_decision']:.1f}]"
                    )
            lines.append(f"| all ({pool['trials']} paired) | " + " | ".join(cells) + " | — |")
        lines.append("")
    subt = result.get("subt")
    if subt:
        for sub in ("recorded", "sampled"):
            if sub not in subt:
                continue
            res = subt[sub]
            lines += [
                f"SubT {subt['scenario']} ({sub}, {res['trials']} trials): "
                f"paired difference vs {res['reference']}; upper bound on the optimum {_bound_cell(res)}"
                + (f"; best certified {_certified(res)}." if res.get("bound") else "."),
                "",
                "| planner | mean reward | diff vs reference | fraction of the bound | ms / decision |",
                "|---|---|---|---|---|",
            ]
            for label, e in res["planners"].items():
                diff = (
                    "—"
                    if label == res["reference"]
                    else f"{e['diff_vs_reference']:+.2f} ± {e['diff_se']:.2f}"
                )
                frac = _fraction(e).strip(" ()") or "—"
                lines.append(
                    f"| {label} | {e['mean_reward']:.2f} ± {e['sem']:.2f} | {diff} | {frac} | "
                    f"{e['ms_per_decision']:.1f} |"
                )
            lines.append("")
    return "\n".join(lines)


def _planner_list(text: str, field: str, mcts_iterations: int) -> list[tuple[str, str, dict]]:
    """A comma list of planner specs, each made once (its name and options checked) before any work;
    a PlanningError names `field`."""
    specs = [_parse_spec(s, mcts_iterations, field) for s in text.split(",") if s.strip()]
    if not specs:
        raise PlanningError(f"{field}: must name at least one planner, got {brief(text)}")
    for _, name, options in specs:
        try:
            _planner(name, options, 0)
        except PlanningError as exc:
            raise PlanningError(f"{field}: {str(exc).removeprefix('algorithm: ')}") from None
    return specs


@dataclass(frozen=True)
class Checked:
    """What ``check`` derived from valid Settings."""

    skip: frozenset[str]
    subt_penalty: Penalty
    specs: list[tuple[str, str, dict]]
    mcts_ref: tuple[str, str, dict]
    closed: list[tuple[str, str, dict]]


def check(args: Settings) -> Checked:
    """Every setting checked before any work; a PlanningError names the Settings field."""
    for name in ("instances", "trials", "fig42_trials", "subt_trials", "subt_seeds"):
        at_least(name, getattr(args, name), 1)  # each a count of trials, instances or seeds
        check_trials(getattr(args, name), name)
    check_iterations(args.mcts_iterations, "mcts_iterations")
    for k in args.fig42_overlaps:
        check_overlaps(k, "fig42_overlaps")
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    unknown = skip - {"optimality", "fig42", "subt"}
    if unknown:
        raise PlanningError(
            f"skip: unknown part {brief(sorted(unknown)[0])} (optimality, fig42, subt)"
        ) from None
    try:
        subt_penalty = Penalty(args.subt_penalty)
    except ValueError:
        choices = ", ".join(p.value for p in Penalty)
        raise PlanningError(
            f"subt_penalty: must be one of {choices}, got {brief(args.subt_penalty)}"
        ) from None
    try:  # given, it must be valid even when the penalty is not binned
        check_bins(args.subt_bins)
    except PlanningError as exc:
        raise PlanningError(f"subt_{exc}") from None  # "subt_bins: must be ..."
    return Checked(
        frozenset(skip),
        subt_penalty,
        _planner_list(args.planners, "planners", args.mcts_iterations),
        _parse_spec("mcts_ssap", args.mcts_iterations),
        _planner_list(args.closed_loop, "closed_loop", args.mcts_iterations),
    )


def run(args: Settings, executor: Executor | None = None) -> int:
    """Run the benchmark parts on ``executor`` (default: ``executor_for(args.workers, args.scheduler)``)
    after ``check``; prints the Markdown table; returns 0."""
    checked = check(args)
    skip, specs, mcts_ref, closed = checked.skip, checked.specs, checked.mcts_ref, checked.closed
    result: dict = {"argv": sys.argv[1:]}
    t0 = time.perf_counter()
    with contextlib.ExitStack() as stack:
        if executor is None:
            executor = stack.enter_context(executor_for(args.workers, args.scheduler))
        if "optimality" not in skip:
            result["optimality"] = optimality_part(args, specs, executor)
        if "fig42" not in skip and args.fig42_overlaps:
            result["fig42"] = fig42_part(args, [mcts_ref, *closed], mcts_ref[0], executor)
            result["fig42_pooled"] = pooled(result["fig42"])
    if "subt" not in skip:
        subt = subt_part(args, [mcts_ref, *closed], mcts_ref[0])
        if subt is not None:
            result["subt"] = subt
    result["seconds"] = time.perf_counter() - t0
    text = markdown(result)
    if args.json_out != "-":
        print(text)
    if args.markdown:
        Path(args.markdown).write_text(text + "\n")
    if args.json_out:
        payload = json.dumps(result, indent=2, default=float)
        if args.json_out == "-":
            print(payload)
        else:
            Path(args.json_out).write_text(payload + "\n")
    return 0
