"""`marsupial-deploy benchmark`: speed (planning.benchmark) and optimality (planning.optimality)."""

from __future__ import annotations

import argparse
import importlib
from typing import Any

from marsupial_deploy_ros.cli._common import pos_int, seed, write_json


def _optimality_module():
    try:
        return importlib.import_module("marsupial_deploy_ros.planning.optimality")
    except ModuleNotFoundError as exc:
        if exc.name == "marsupial_deploy_ros.planning.optimality":
            return None
        raise


def _speed_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--decisions", type=pos_int, default=20, help="decisions timed per planner (20)")
    p.add_argument("--quality-trials", type=pos_int, default=10, help="trials for the reward comparison (10)")
    p.add_argument("--iterations", type=pos_int, default=10_000, help="MCTS iterations per decision (10000)")
    p.add_argument("--seed", type=seed, default=0, help="seed (0)")
    p.add_argument("--json", metavar="OUT", help="also write the measured figures as JSON ('-' = stdout)")


def register(subparsers: Any) -> None:
    p = subparsers.add_parser("benchmark", help="speed and optimality benchmarks (make bench)")
    sub = p.add_subparsers(dest="benchmark", required=True, metavar="WHICH")
    s = sub.add_parser("speed", help="thresholds, batched vs faithful MCTS, 20-carrier scale")
    _speed_args(s)
    s.set_defaults(func=run_speed)
    opt = _optimality_module()
    o = sub.add_parser("optimality", help="planners against the exact Bayes optimum (planning.optimality)")
    if opt is not None:
        opt.add_arguments(o)
    o.set_defaults(func=run_optimality)
    lp = sub.add_parser(
        "learning",
        help="learning the prior and random horizons: SubT, synthetic, hazard, latency (docs/learning.md)",
    )
    lp.add_argument(
        "--parts",
        default="subt,synthetic,hazard,latency",
        help="comma-separated parts: subt, synthetic, hazard, latency (default all)",
    )
    lp.add_argument("--permutations", type=pos_int, default=10, help="SubT trials per carrier (10)")
    lp.add_argument("--synthetic-trials", type=pos_int, default=300, help="synthetic worlds (300)")
    lp.add_argument("--hazard-trials", type=pos_int, default=2000, help="missions per hazard (2000)")
    lp.add_argument("--seed", type=seed, default=0, help="seed (0)")
    lp.add_argument("--out", metavar="MD", help="also write the markdown tables to MD")
    lp.add_argument("--json", metavar="OUT", help="also write the measured figures as JSON ('-' = stdout)")
    lp.set_defaults(func=run_learning)
    a = sub.add_parser("all", help="speed, then optimality (default options)")
    _speed_args(a)
    a.set_defaults(func=run_all)


def run_speed(args: argparse.Namespace) -> int:
    from marsupial_deploy_ros.planning.benchmark import speed

    if args.json and args.json != "-":
        from pathlib import Path

        from marsupial_deploy_ros.planning.errors import PlanningError

        target = Path(args.json)
        if target.is_dir() or not target.parent.is_dir():
            raise PlanningError(f"--json: cannot write {target}") from None
    rep = speed(args.decisions, args.quality_trials, args.iterations, args.seed)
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

    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    known = ("subt", "synthetic", "hazard", "latency")
    for part in parts:
        if part not in known:
            raise PlanningError(f"--parts: unknown part {part!r} (one of {', '.join(known)})") from None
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

        Path(args.out).write_text(text + "\n", encoding="utf-8")
    if args.json:
        write_json(results, args.json)
    return 0


def run_optimality(args: argparse.Namespace) -> int:
    opt = _optimality_module()
    if opt is None:
        print("benchmark optimality: marsupial_deploy_ros.planning.optimality is not available")
        return 1
    from marsupial_deploy_ros.planning.evaluation import check_seed

    check_seed(getattr(args, "seed", 0), "--seed")  # numpy generators reject negative seeds
    return int(opt.run(args) or 0)


def run_all(args: argparse.Namespace) -> int:
    status = run_speed(args)
    opt = _optimality_module()
    if opt is None:
        print("benchmark optimality: marsupial_deploy_ros.planning.optimality is not available")
        return status or 1
    parser = argparse.ArgumentParser(prog="marsupial-deploy benchmark optimality")
    opt.add_arguments(parser)
    print()
    return status or int(opt.run(parser.parse_args([])) or 0)
