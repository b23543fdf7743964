"""`marsupial-deploy reproduce`: the thesis's Figs. 3.3/3.4/4.2/4.3 as PNG plots + Markdown/JSON tables."""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path
from typing import Any

from marsupial_deploy_ros.cli._common import (
    add_executor_arguments,
    check_iteration_counts,
    check_trial_counts,
    path_text,
    pos_int,
    seed,
)


def register(subparsers: Any) -> None:
    from marsupial_deploy_ros.experiments.instances import MAX_OVERLAPS
    from marsupial_deploy_ros.experiments.reproduce import MAX_CARRIERS
    from marsupial_deploy_ros.planning.planner import MAX_ITERATIONS

    p = subparsers.add_parser(
        "reproduce",
        help="reproduce the thesis's simulated comparisons (Figs. 3.3, 3.4, 4.2, 4.3)",
        description=(
            "Run every algorithm of the thesis's Poisson experiments on shared observation trials and write "
            "PNG plots, results.md and results.json to --out. Defaults are the thesis's sizes."
        ),
    )
    p.add_argument("--figures", default="3.3,3.4,4.2,4.3", help="comma list of 3.3, 3.4, 4.2, 4.3")
    p.add_argument(
        "--trials", type=pos_int, help="trials per point for every figure (default 150 ch. 3, 50 ch. 4)"
    )
    p.add_argument(
        "--iterations",
        type=pos_int,
        default=10_000,
        help=f"MCTS iterations per stage (10000; at most {MAX_ITERATIONS})",
    )
    p.add_argument(
        "--overlaps",
        default="0-20",
        help=f"Fig. 4.2 overlap counts, e.g. '0-20' or '0-20:2' (each at most {MAX_OVERLAPS})",
    )
    p.add_argument(
        "--carriers",
        default="2-6",
        help=f"Fig. 4.3 carrier counts (default 2-6; each at most {MAX_CARRIERS})",
    )
    add_executor_arguments(p)
    p.add_argument("--seed", type=seed, default=0, help="seed (default 0)")
    p.add_argument(
        "--out", type=path_text, default="out/reproduce", help="output directory (default out/reproduce)"
    )
    p.add_argument(
        "--mcts-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra MCTS planner option, e.g. normalize=sum or exploration=0.5 (repeatable)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _options(items: list[str]) -> dict:
    """KEY=VALUE strings -> dict (numbers parsed); checked by make_planner before any work."""
    from marsupial_deploy_ros.planning.errors import PlanningError, brief
    from marsupial_deploy_ros.planning.planner import make_planner

    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise PlanningError(f"--mcts-option: expected KEY=VALUE, got {brief(item)}") from None
        try:
            out[key.strip()] = int(value) if value.strip().lstrip("-").isdigit() else float(value)
        except ValueError:
            out[key.strip()] = value.strip()
    try:
        for name in ("mcts_ssap", "mcts_random"):
            make_planner(name, iterations=1, **out)
    except PlanningError as exc:
        raise PlanningError(f"--mcts-option: {exc}") from None
    return out


def run(args: argparse.Namespace) -> int:
    from marsupial_deploy_ros.experiments import reproduce as rp
    from marsupial_deploy_ros.experiments.instances import MAX_OVERLAPS
    from marsupial_deploy_ros.planning.errors import PlanningError

    check_trial_counts(args, "trials")
    check_iteration_counts(args, "iterations")
    settings = rp.Settings(
        figures=rp.parse_figures(args.figures),
        iterations=args.iterations,
        overlaps=rp.parse_grid(args.overlaps, "--overlaps", 0, MAX_OVERLAPS),
        carriers=rp.parse_grid(args.carriers, "--carriers", 1, rp.MAX_CARRIERS),
        seed=args.seed,
        workers=args.workers,
        scheduler=args.scheduler,
        mcts_options=_options(args.mcts_option),
    )
    if args.trials:
        settings.trials_ch3 = settings.trials_ch4 = args.trials
    # every option checked, then the output directory: a refused run leaves nothing behind, and a
    # directory that cannot be made fails before hours of work, not after
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PlanningError(f"--out: cannot create directory {out}: {exc.strerror or exc}") from None
    results = rp.run(settings, progress=not args.no_progress)
    command = "marsupial-deploy reproduce " + shlex.join(sys.argv[2:] if len(sys.argv) > 2 else [])
    files = rp.write_outputs(results, out, command.strip())
    print(rp.markdown(results, command.strip()))
    for f in files:
        print(f"wrote {f}")
    return 0
