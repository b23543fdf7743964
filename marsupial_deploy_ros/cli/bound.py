"""`marsupial-deploy bound`: a certified upper bound on a scenario's Bayes-optimal expected reward.

Trials are sampled from the scenario's priors with ``--seed`` (the bound is on the optimum *for the
priors*, so recorded observations are not used); see ``experiments.bound`` for the method.
"""

from __future__ import annotations

import argparse
from typing import Any

from marsupial_deploy_ros.cli._common import (
    as_options,
    check_output_files,
    check_trial_counts,
    nonneg_int,
    path_text,
    pos_int,
    seed,
    write_json,
)


def register(subparsers: Any) -> None:
    from marsupial_deploy_ros.experiments.bound import MAX_PENALTY_SCALE
    from marsupial_deploy_ros.planning.planners.baselines import MAX_NODE_BUDGET, NODE_BUDGET
    from marsupial_deploy_ros.planning.planners.binned import DEFAULT_BINS, MAX_SUPPORT

    p = subparsers.add_parser(
        "bound",
        help="upper bound on the Bayes-optimal value (information relaxation)",
        description=(
            "Sample K trials from the scenario's priors and solve each trial's hindsight problem with a "
            "penalty for using future information (a martingale penalty from a conflict-aware value "
            "function). The mean is an upper bound on the expected reward of any planner; the plain "
            "hindsight oracle on the same trials is printed for comparison."
        ),
    )
    p.add_argument("scenario", type=path_text, metavar="SCENARIO", help="scenario YAML or JSON file")
    p.add_argument("--trials", type=pos_int, default=100, metavar="K", help="sampled trials (default 100)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the sampled trials (default 0)")
    p.add_argument(
        "--node-budget",
        type=nonneg_int,
        default=NODE_BUDGET,
        metavar="NODES",
        help=(
            f"branch-and-bound nodes per trial (default {NODE_BUDGET}, at most {MAX_NODE_BUDGET}); a cut "
            "search still gives a valid bound"
        ),
    )
    p.add_argument(
        "--penalty",
        default="auto",
        metavar="KIND",
        help=(
            "value function of the penalty: auto (default: chosen on pilot trials of their own), "
            "conflict, loss, share, ssap, none (the hindsight oracle), or binned (the value function of "
            "the exact optimum with each prior cut into --bins bins: the whole team's state)"
        ),
    )
    p.add_argument(
        "--bins",
        type=pos_int,
        default=DEFAULT_BINS,
        metavar="K",
        help=(
            f"bins per prior for --penalty binned (default {DEFAULT_BINS}; at most {MAX_SUPPORT}, the exact "
            "solver's support)"
        ),
    )
    p.add_argument(
        "--penalty-scale",
        type=float,
        default=1.0,
        metavar="S",
        help=(
            f"multiply the penalty by S (default 1; every S is valid, 0 = hindsight oracle; "
            f"|S| at most {MAX_PENALTY_SCALE:g})"
        ),
    )
    p.add_argument(
        "--json",
        type=path_text,
        metavar="OUT",
        help="write JSON to OUT ('-' = stdout) instead of the summary",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from marsupial_deploy_ros.experiments.bound import check_penalty_scale, upper_bound
    from marsupial_deploy_ros.io.specs import load_scenario
    from marsupial_deploy_ros.planning.planners.baselines import check_node_budget
    from marsupial_deploy_ros.planning.planners.binned import check_bins

    check_trial_counts(args, "trials")
    check_output_files(args, "json")
    check_node_budget(args.node_budget, "--node-budget")
    check_penalty_scale(args.penalty_scale, "--penalty-scale")
    with as_options({"bins": "--bins"}):
        check_bins(args.bins)  # given, it must be valid even when --penalty does not use it
    scenario = load_scenario(args.scenario)
    with as_options({"penalty": "--penalty", "bins": "--bins"}):
        result = upper_bound(
            scenario.problem,
            args.trials,
            args.seed,
            node_budget=args.node_budget,
            scale=args.penalty_scale,
            penalty=args.penalty,
            bins=args.bins,
        )
    data = {"scenario": scenario.source, "seed": args.seed, **result.as_dict()}
    if args.json:
        write_json(data, args.json)
        return 0
    lo, hi = data["ci95"]
    print(f"scenario     {scenario.source}")
    print(f"trials       {result.trials} sampled from the priors (seed {args.seed})")
    print(f"upper bound  {result.upper_bound:.4f} +- {result.sem:.4f} (95% CI {lo:.4f} .. {hi:.4f})")
    print(f"oracle       {result.oracle:.4f} +- {result.oracle_sem:.4f} (hindsight, no penalty)")
    pilot = ", ".join(f"{k} {v:.2f} +- {result.pilot_se.get(k, 0.0):.2f}" for k, v in result.pilot.items())
    print(f"penalty      {result.penalty}" + (f" (pilot bounds: {pilot})" if pilot else ""))
    if result.exact_trials < result.trials:
        print(f"note         {result.trials - result.exact_trials} trials hit the node budget (still valid)")
    print(f"seconds      {result.seconds:.2f}")
    return 0
