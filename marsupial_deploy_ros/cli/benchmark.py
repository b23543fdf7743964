"""`marsupial-deploy benchmark`: speed (experiments.benchmark) and optimality (experiments.optimality)."""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

from marsupial_deploy_ros.cli._common import (
    add_executor_arguments,
    as_options,
    check_image_format,
    check_iteration_counts,
    check_output_file,
    check_output_files,
    check_trial_counts,
    nonneg_int,
    option_names,
    path_text,
    pos_int,
    seed,
    write_json,
)
from marsupial_deploy_ros.planning.errors import brief
from marsupial_deploy_ros.planning.planner import MAX_ITERATIONS


def _int_list(text: str) -> list[int]:
    """A non-empty comma list of integers (argparse names the option of a refused one)."""
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    if not values:
        raise argparse.ArgumentTypeError(
            f"must be comma-separated integers (at least one), got {brief(text)}"
        )
    return values


def _speed_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--decisions", type=pos_int, default=20, help="decisions timed per planner (20)")
    p.add_argument("--quality-trials", type=pos_int, default=10, help="trials for the reward comparison (10)")
    p.add_argument(
        "--iterations",
        type=pos_int,
        default=10_000,
        help=f"MCTS iterations per decision (10000; <= {MAX_ITERATIONS})",
    )
    p.add_argument("--fleet-trials", type=pos_int, default=30, help="rollout_fleet's paired trials (30)")
    p.add_argument(
        "--fleet-missions",
        type=nonneg_int,
        default=0,
        help="paired 20 x 200 missions of rollout_fleet (0; ~4 min each)",
    )
    p.add_argument("--seed", type=seed, default=0, help="seed (0)")
    p.add_argument(
        "--json", type=path_text, metavar="OUT", help="also write the measured figures as JSON ('-' = stdout)"
    )


def _optimality_args(parser: argparse.ArgumentParser) -> None:
    """Options of `marsupial-deploy benchmark optimality` (the fields of experiments.optimality.Settings)."""
    from marsupial_deploy_ros.experiments.optimality import Settings

    d = Settings()
    parser.add_argument(
        "--instances", type=pos_int, default=d.instances, help="random small instances (default 20)"
    )
    parser.add_argument(
        "--trials", type=pos_int, default=d.trials, help="paired trials per instance (default 30)"
    )
    parser.add_argument(
        "--seed", type=seed, default=d.seed, help="seed of instances, trials and planners (default 0)"
    )
    parser.add_argument(
        "--planners",
        default=d.planners,
        help=f"comma list, options as name:key=value (rollout_ssap:iterations=1024); default {d.planners}",
    )
    parser.add_argument(
        "--mcts-iterations",
        type=pos_int,
        default=d.mcts_iterations,
        help=f"mcts_ssap iterations per decision (default {d.mcts_iterations}; at most {MAX_ITERATIONS})",
    )
    parser.add_argument(
        "--closed-loop",
        default=d.closed_loop,
        help=f"planners compared with mcts_ssap (default {d.closed_loop})",
    )
    parser.add_argument(
        "--fig42-overlaps",
        type=_int_list,
        default=list(d.fig42_overlaps),
        help="Fig. 4.2 overlap counts (0,5,10,15,20)",
    )
    parser.add_argument(
        "--fig42-trials", type=pos_int, default=d.fig42_trials, help="Fig. 4.2 trials per overlap count (30)"
    )
    parser.add_argument(
        "--subt-scenario", type=path_text, default=None, help="SubT 3-carrier scenario (default: shipped)"
    )
    parser.add_argument(
        "--subt-trials", type=pos_int, default=d.subt_trials, help="SubT trials sampled from its priors (30)"
    )
    parser.add_argument(
        "--subt-seeds", type=pos_int, default=d.subt_seeds, help="planner seeds on each recorded trial (5)"
    )
    parser.add_argument(
        "--subt-penalty",
        default=d.subt_penalty,
        metavar="KIND",
        help="penalty of the SubT part's bound, as in `bound --penalty` (auto; binned: --subt-bins bins)",
    )
    parser.add_argument(
        "--subt-bins",
        type=int,
        default=d.subt_bins,
        metavar="K",
        help=f"bins of --subt-penalty binned ({d.subt_bins})",
    )
    parser.add_argument("--skip", default="", help="comma list of parts to skip: optimality,fig42,subt")
    parser.add_argument(
        "--json", type=path_text, dest="json_out", default=None, help="write the JSON here ('-' = stdout)"
    )
    parser.add_argument(
        "--markdown", type=path_text, default=None, help="also write the Markdown table to this file"
    )
    parser.add_argument("--quiet", dest="progress", action="store_false", help="no progress lines on stderr")
    add_executor_arguments(parser)


def _float_list(text: str) -> list[float]:
    """A non-empty comma list of numbers (argparse names the option of a refused one)."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        values = []
    if not values:
        raise argparse.ArgumentTypeError(f"must be comma-separated numbers (at least one), got {brief(text)}")
    return values


def _comms_args(p: argparse.ArgumentParser) -> None:
    """Options of `marsupial-deploy benchmark comms` (experiments.decentralized.Settings)."""
    p.add_argument("--trials", type=pos_int, default=30, help="paired trials per instance (30)")
    p.add_argument("--seed", type=seed, default=0, help="seed of trials and planners (0)")
    p.add_argument(
        "--losses",
        type=_float_list,
        default=[0.0, 0.25, 0.5, 0.9, 1.0],
        help="message losses (0,0.25,0.5,0.9,1)",
    )
    p.add_argument("--delays", type=_int_list, default=[0, 1, 2], help="message delays in stages (0,1,2)")
    p.add_argument(
        "--overlaps", type=_int_list, default=[5, 10, 20], help="Fig. 4.2 overlap counts (5,10,20)"
    )
    p.add_argument(
        "--samples",
        type=pos_int,
        default=256,
        help=f"dec_rollout futures per decision (256; <= {MAX_ITERATIONS})",
    )
    p.add_argument(
        "--rollout-samples",
        type=pos_int,
        default=256,
        help=f"rollout_ssap futures (256; <= {MAX_ITERATIONS})",
    )
    p.add_argument(
        "--subt-scenario", type=path_text, default=None, help="SubT team scenario (default: shipped)"
    )
    p.add_argument("--scale-carriers", type=pos_int, default=20, help="carriers of the timing part (20)")
    p.add_argument("--scale-stages", type=pos_int, default=200, help="stages of the timing part (200)")
    p.add_argument("--skip", default="", help="comma list of parts to skip: fig42,subt,scale")
    p.add_argument("--workers", type=pos_int, default=1, help="processes for trials (1)")
    p.add_argument(
        "--json", type=path_text, metavar="OUT", help="write the measured figures as JSON ('-' = stdout)"
    )
    p.add_argument("--markdown", type=path_text, metavar="OUT", help="also write the Markdown table to OUT")
    p.add_argument("--plot", type=path_text, metavar="PNG", help="also write the reward-vs-loss plot to PNG")
    p.add_argument("--quiet", dest="progress", action="store_false", help="no progress lines on stderr")


def run_comms(args: argparse.Namespace) -> int:
    from pathlib import Path

    from marsupial_deploy_ros.experiments import decentralized

    check_trial_counts(args, "trials")
    check_iteration_counts(args, "samples", "rollout_samples")
    check_output_files(args, "json", "markdown", "plot")
    if args.plot:
        check_image_format(args.plot, "--plot")
    # the Settings' checks name their fields; the user typed the options
    fields = ("trials", "samples", "rollout_samples", "overlaps", "scale_carriers", "scale_stages", "skip")
    names = {**option_names(args, *fields, "workers"), "comms.loss": "--losses", "comms.delay": "--delays"}
    with as_options(names):
        settings = decentralized.Settings(
            trials=args.trials,
            seed=args.seed,
            losses=tuple(args.losses),
            delays=tuple(args.delays),
            overlaps=tuple(args.overlaps),
            samples=args.samples,
            rollout_samples=args.rollout_samples,
            subt_scenario=args.subt_scenario,
            scale_carriers=args.scale_carriers,
            scale_stages=args.scale_stages,
            skip=tuple(s.strip() for s in args.skip.split(",") if s.strip()),
            workers=args.workers,
            progress=args.progress,
        )
    report = decentralized.run(settings)
    table = decentralized.markdown(report)
    if args.json != "-":
        print(table)
    if args.markdown:
        Path(args.markdown).write_text(table + "\n")
    if args.plot:
        decentralized.plot(report, args.plot, settings.delays)
    if args.json:
        write_json(report, args.json)
    return 0


def optimality_settings(args: argparse.Namespace):
    """The parsed options as experiments.optimality.Settings."""
    from marsupial_deploy_ros.experiments.optimality import Settings

    return Settings(**{f.name: getattr(args, f.name) for f in dataclasses.fields(Settings)})


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("benchmark", help="speed and optimality benchmarks (make bench)")
    sub = p.add_subparsers(dest="benchmark", required=True, metavar="WHICH")
    s = sub.add_parser("speed", help="thresholds, batched vs faithful MCTS, 20-carrier scale")
    _speed_args(s)
    s.set_defaults(func=run_speed)
    o = sub.add_parser("optimality", help="planners against the exact Bayes optimum (experiments.optimality)")
    _optimality_args(o)
    o.set_defaults(func=run_optimality)
    lp = sub.add_parser(
        "learning",
        help="learning the prior and random horizons: SubT, synthetic, hazard, latency (docs/learning.md)",
    )
    lp.add_argument(
        "--parts",
        default="subt,synthetic,hazard,bayes,bayes_fleet,latency",
        help="comma-separated parts: subt, synthetic, hazard, bayes, bayes_fleet, latency (the default: "
        "all of these), order (the SubT recorded order against random orders)",
    )
    lp.add_argument("--permutations", type=pos_int, default=10, help="SubT trials per carrier (10)")
    lp.add_argument("--synthetic-trials", type=pos_int, default=300, help="synthetic worlds (300)")
    lp.add_argument("--hazard-trials", type=pos_int, default=2000, help="missions per hazard (2000)")
    lp.add_argument("--seed", type=seed, default=0, help="seed (0)")
    lp.add_argument("--out", type=path_text, metavar="MD", help="also write the markdown tables to MD")
    lp.add_argument(
        "--json", type=path_text, metavar="OUT", help="also write the measured figures as JSON ('-' = stdout)"
    )
    lp.set_defaults(func=run_learning)
    c = sub.add_parser("comms", help="decentralized dec_rollout vs central planners under message loss")
    _comms_args(c)
    c.set_defaults(func=run_comms)
    a = sub.add_parser("all", help="speed, then optimality (default options)")
    _speed_args(a)
    a.set_defaults(func=run_all)


def run_speed(args: argparse.Namespace) -> int:
    from marsupial_deploy_ros.experiments.benchmark import speed

    check_trial_counts(args, "decisions", "quality_trials", "fleet_trials", "fleet_missions")
    check_iteration_counts(args, "iterations")
    check_output_files(args, "json")
    rep = speed(
        args.decisions,
        args.quality_trials,
        args.iterations,
        args.seed,
        args.fleet_trials,
        args.fleet_missions,
    )
    if args.json != "-":
        print(rep.table())
    if args.json:
        write_json({"rows": [r.__dict__ for r in rep.rows], "data": rep.data}, args.json)
    return 0


def run_learning(args: argparse.Namespace) -> int:
    import shlex
    import sys

    from marsupial_deploy_ros.experiments.learning import LearningConfig, markdown, run
    from marsupial_deploy_ros.planning.errors import PlanningError

    check_trial_counts(args, "permutations", "synthetic_trials", "hazard_trials")
    check_output_files(args, "out", "json")
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    if not parts:
        raise PlanningError(f"--parts: must name at least one part, got {brief(args.parts)}")
    known = ("subt", "synthetic", "hazard", "bayes", "bayes_fleet", "latency", "order")
    for part in parts:
        if part not in known:
            raise PlanningError(f"--parts: unknown part {brief(part)} (one of {', '.join(known)})") from None
    config = LearningConfig(
        permutations=args.permutations,
        synthetic_trials=args.synthetic_trials,
        hazard_trials=args.hazard_trials,
        seed=args.seed,
    )
    results = run(parts, config)
    command = "marsupial-deploy benchmark learning " + " ".join(shlex.quote(a) for a in sys.argv[3:])
    text = markdown(results, command.strip())
    if args.json != "-":
        print(text)
    if args.out:
        from pathlib import Path

        # the text echoes the command line: a non-UTF-8 path in it is written back as its bytes
        Path(args.out).write_text(text + "\n", encoding="utf-8", errors="surrogateescape")
    if args.json:
        write_json(results, args.json)
    return 0


def run_optimality(args: argparse.Namespace) -> int:
    from marsupial_deploy_ros.experiments import optimality
    from marsupial_deploy_ros.planning.evaluation import check_seed

    check_seed(getattr(args, "seed", 0), "--seed")  # numpy generators reject negative seeds
    check_trial_counts(args, "instances", "trials", "fig42_trials", "subt_trials", "subt_seeds")
    check_iteration_counts(args, "mcts_iterations")
    check_output_files(args, "markdown")
    check_output_file(args.json_out, "--json")
    settings = optimality_settings(args)
    fields = ("fig42_overlaps", "skip", "subt_penalty", "subt_bins", "planners", "closed_loop", "workers")
    with as_options(option_names(args, *fields)):  # the checks name Settings fields, the user typed options
        optimality.check(settings)
    return int(optimality.run(settings) or 0)


def run_all(args: argparse.Namespace) -> int:
    from marsupial_deploy_ros.experiments import optimality

    status = run_speed(args)
    print()
    return status or int(optimality.run(optimality.Settings()) or 0)
