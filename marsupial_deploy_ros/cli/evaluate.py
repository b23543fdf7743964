"""`marsupial-deploy evaluate`: run a planner on a scenario's trials and score it (with conflicts).

Trials are the scenario's observations (one mapping = one trial); when ``--trials K`` asks for
more, the rest are sampled from the priors with ``--seed`` and echoed in the JSON. Trial i runs a
fresh planner seeded ``seed + i`` through ``planning.evaluation`` (the same stepping as the node).
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from marsupial_deploy_ros.cli._common import (
    ProgressBar,
    as_options,
    check_iteration_counts,
    check_output_files,
    check_time_budgets,
    check_trial_counts,
    option_names,
    path_text,
    pos_float,
    pos_int,
    seed,
    write_json,
)
from marsupial_deploy_ros.planning.errors import PlanningError


def register(subparsers: Any) -> None:
    from marsupial_deploy_ros.planning.planner import MAX_ITERATIONS, MAX_TIME_BUDGET

    p = subparsers.add_parser(
        "evaluate",
        help="evaluate a deployment planner on a scenario file",
        description=(
            "Run ALG on the scenario's observation trials (sampling more from the prior with --seed when "
            "--trials asks for more) and report the mean reward with conflicts, its standard error, and "
            "each trial's deployments."
        ),
    )
    p.add_argument("scenario", type=path_text, metavar="SCENARIO", help="scenario YAML or JSON file")
    p.add_argument(
        "--algorithm", "-a", required=True, metavar="ALG", help="planner name (e.g. mcts_ssap, ssap)"
    )
    p.add_argument(
        "--trials",
        type=pos_int,
        metavar="K",
        help="number of trials (default: the scenario's observation trials, or 10 when it has none)",
    )
    p.add_argument("--seed", type=seed, default=0, help="seed for sampled trials and planners (default 0)")
    budget = p.add_mutually_exclusive_group()
    budget.add_argument(
        "--iterations",
        type=pos_int,
        metavar="I",
        help=f"MCTS iterations (or sampled futures) per decision, at most {MAX_ITERATIONS}",
    )
    budget.add_argument(
        "--time-budget",
        type=pos_float,
        metavar="SECONDS",
        help=f"seconds per decision, at most {MAX_TIME_BUDGET:g}",
    )
    p.add_argument(
        "--comms",
        metavar="SPEC",
        help=(
            "communication model for decentralized planners, e.g. loss=0.5,delay=1,blackout=3-5 "
            "(default: the scenario's comms field, else every message arrives)"
        ),
    )
    p.add_argument("--workers", type=pos_int, default=1, help="processes for trials (default 1)")
    p.add_argument(
        "--json",
        type=path_text,
        metavar="OUT",
        help="write JSON to OUT ('-' = stdout) instead of the summary",
    )
    p.set_defaults(func=run)


def _none_nan(v: float) -> float | int | None:
    if np.isnan(v):
        return None
    return int(v) if float(v).is_integer() else float(v)


def build_trials(scenario, count: int | None, seed: int) -> list[np.ndarray]:
    """The scenario's trials, first ``count`` of them, topped up with trials sampled with ``seed``."""
    from marsupial_deploy_ros.planning.evaluation import sample_trials

    given = list(scenario.trials or [])
    if count is None:
        count = len(given) or 10
    trials = given[:count]
    if len(trials) < count:
        trials += sample_trials(scenario.problem, count - len(trials), seed)
    return trials


def result_to_json(problem, result) -> dict:
    """The contract JSON: algorithm, mean_reward, sem, trials [{observations, deployments, reward}];
    with a random horizon each trial also has ``last`` (the last stage each carrier reached) and
    ``aboard`` (passengers still carried at the end), and the summary ``ended_with_passengers``."""
    ids = problem.carriers
    hazard = problem.has_hazard

    def trial(t) -> dict:
        out = {
            "observations": {cid: [_none_nan(v) for v in t.observations[c]] for c, cid in enumerate(ids)},
            "deployments": [[ids[int(c)], int(j)] for c, j in zip(*np.nonzero(t.deployments), strict=True)],
            "reward": t.reward,
        }
        if hazard:
            out["last"] = {cid: int(t.last[c]) for c, cid in enumerate(ids)}
            out["aboard"] = {cid: int(t.aboard[c]) for c, cid in enumerate(ids)}
        return out

    data = {
        "algorithm": result.algorithm,
        "mean_reward": result.mean_reward,
        "sem": result.sem,
        "trials": [trial(t) for t in result.trials],
    }
    if hazard:
        data["ended_with_passengers"] = ended_with_passengers(result)
    return data


def ended_with_passengers(result) -> float:
    """Fraction of (trial, carrier) missions that ended with a passenger still aboard."""
    aboard = np.array([t.aboard for t in result.trials])
    return float((aboard > 0).mean()) if aboard.size else 0.0


def run(args: argparse.Namespace) -> int:
    from marsupial_deploy_ros.experiments import faithful_mcts  # noqa: F401  (registers mcts_ssap_loop)
    from marsupial_deploy_ros.experiments.sweep import evaluate
    from marsupial_deploy_ros.io.specs import load_scenario
    from marsupial_deploy_ros.planning.comms import comms_to_dict, parse_comms
    from marsupial_deploy_ros.planning.planner import load_planners, make_planner

    check_trial_counts(args, "trials")
    check_output_files(args, "json")
    check_iteration_counts(args, "iterations")
    check_time_budgets(args, "time_budget")
    scenario = load_scenario(args.scenario)
    problem = scenario.problem
    options: dict[str, Any] = {}
    comms = parse_comms(args.comms) if args.comms is not None else scenario.comms
    if comms is not None and args.algorithm in load_planners():
        if "comms" in load_planners()[args.algorithm].options:
            comms.arrivals(problem.carriers, 1, 0)  # checks the carrier ids of its links
            options["comms"] = comms
        elif args.comms is not None:
            raise PlanningError(
                f"--comms: {args.algorithm} plans centrally and does not model communication "
                "(decentralized: dec_rollout)"
            ) from None
    # Check the algorithm name and budget before sampling anything.
    with as_options(option_names(args, "algorithm", "iterations", "time_budget")):
        make_planner(
            args.algorithm,
            seed=args.seed,
            iterations=args.iterations,
            time_budget=args.time_budget,
            **options,
        )
    trials = build_trials(scenario, args.trials, args.seed)
    if not trials:
        raise PlanningError("trials: nothing to evaluate") from None
    if "solve_progress" in load_planners()[args.algorithm].options and args.workers == 1:
        options["solve_progress"] = ProgressBar(f"{args.algorithm} solve")  # drawn once solving takes > 1 s
    try:
        result = evaluate(
            problem,
            args.algorithm,
            trials,
            seed=args.seed,
            iterations=args.iterations,
            time_budget=args.time_budget,
            workers=args.workers,
            **options,
        )
    finally:
        if "solve_progress" in options:
            options["solve_progress"].close()
    if args.json:
        write_json(result_to_json(problem, result), args.json)
        return 0
    ids = problem.carriers
    print(f"scenario   {scenario.source}")
    print(f"algorithm  {result.algorithm}")
    print(f"trials     {len(result.trials)} (seed {args.seed})")
    if "comms" in options:
        print(f"comms      {comms_to_dict(options['comms'])}")
    print(f"reward     {result.mean_reward:.4f} +- {result.sem:.4f} (mean +- SEM, with conflicts)")
    if problem.has_hazard:
        print(
            f"aboard     {100 * ended_with_passengers(result):.1f}% of carrier missions ended with passengers"
        )
    seconds = [s for t in result.trials for s in t.decide_seconds]
    if seconds:
        print(f"decide     median {1e3 * float(np.median(seconds)):.2f} ms, max {1e3 * max(seconds):.2f} ms")
    for i, t in enumerate(result.trials[:20]):
        deps = ", ".join(f"{ids[int(c)]}@{int(j)}" for c, j in zip(*np.nonzero(t.deployments), strict=True))
        print(f"  trial {i:3d}  reward {t.reward:9.3f}  deployments {deps}")
    if len(result.trials) > 20:
        print(f"  ... {len(result.trials) - 20} more trials (use --json for all)")
    return 0
