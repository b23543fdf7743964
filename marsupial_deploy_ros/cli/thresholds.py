"""`marsupial-deploy thresholds`: SSAP thresholds and the optimal expected value for one carrier."""

from __future__ import annotations

import argparse
import math
from typing import Any

from marsupial_deploy_ros.cli._common import as_options, check_output_files, nonneg_int, path_text, write_json
from marsupial_deploy_ros.planning.errors import PlanningError, brief


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "thresholds",
        help="SSAP deployment thresholds (recurrence 3.4) for one carrier",
        description=(
            "Print the SSAP thresholds table[n, r] (deploy iff the value > threshold, with n valid stages "
            "remaining and r passengers left; forced when r >= n) and the optimal expected reward."
        ),
    )
    p.add_argument(
        "--prior",
        required=True,
        help='prior: "poisson:lam=4", "cmp:lam=3,nu=0.7", "normal:mean=1,std=2", '
        '"pmf:support=0;1;2,probs=0.2;0.3;0.5", or a YAML/JSON file holding a prior spec (fit-prior --json)',
    )
    p.add_argument("--stages", required=True, type=nonneg_int, help="N, the number of (valid) stages")
    p.add_argument("--passengers", required=True, type=nonneg_int, help="R, passengers to deploy")
    p.add_argument(
        "--hazard",
        metavar="H",
        help="random horizon: the mission may end after any stage with probability H (0 <= H < 1); or "
        'per-stage hazards "h0;h1;...", or a distribution over N "{stages: [8, 10], probs: [0.3, 0.7]}"',
    )
    p.add_argument(
        "--observed",
        metavar="X;X;...",
        help="with an uncertain prior (poisson_gamma, dirichlet, cmp_refit, normal_gamma): the values seen "
        "so far; the thresholds are those of the posterior predictive",
    )
    p.add_argument(
        "--json", type=path_text, metavar="OUT", help="write JSON to OUT ('-' = stdout) instead of the table"
    )
    p.set_defaults(func=run)


def load_prior_arg(text: str):
    """A prior from the command line: a file holding a spec, or the compact/YAML text form."""
    from marsupial_deploy_ros.io.files import FileError
    from marsupial_deploy_ros.io.specs import prior_from_text

    try:
        return prior_from_text(text, "prior", "prior spec file")
    except FileError as exc:
        raise PlanningError(f"--prior: {exc}") from None


def _cell(v: float) -> str:
    if math.isinf(v):
        return "forced" if v < 0 else "never"
    return f"{v:.4f}"


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from marsupial_deploy_ros.io.specs import hazard_from_text
    from marsupial_deploy_ros.planning.horizon import KNOWN
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    check_output_files(args, "json")
    with as_options({"prior": "--prior"}):
        prior = load_prior_arg(args.prior)
    if args.passengers > args.stages:
        raise PlanningError(
            f"--passengers: {brief(args.passengers)} passengers but only {brief(args.stages)} --stages"
        ) from None
    if args.observed is not None:
        if not hasattr(prior, "posterior"):
            raise PlanningError(
                "--observed: needs an uncertain prior (poisson_gamma, dirichlet, cmp_refit, normal_gamma)"
            ) from None
        try:
            seen = [float(v) for v in args.observed.replace(",", ";").split(";") if v.strip()]
        except ValueError:
            raise PlanningError(f"--observed: not a list of numbers: {brief(args.observed)}") from None
        prior = prior.posterior(seen)
    horizon = hazard_from_text(args.hazard) if args.hazard is not None else KNOWN
    survival = None if horizon.known else horizon.survival(np.ones(args.stages, dtype=bool))
    with as_options({"stages": "--stages", "passengers": "--passengers"}):
        th = compute_thresholds(prior, args.stages, args.passengers, survival=survival)
    if args.json:
        data = th.as_dict()
        data.update({"prior": prior.to_spec(), "stages": args.stages, "passengers": args.passengers})
        if not horizon.known:
            data["hazard"] = horizon.to_spec()
        write_json(data, args.json)
        return 0
    spec = prior.to_spec()
    params = ", ".join(f"{k}={v}" for k, v in spec.items() if k != "family" and not isinstance(v, list))
    hz = "" if horizon.known else f"  hazard {horizon.to_spec()}"
    print(f"prior: {spec['family']}({params})  stages N={args.stages}  passengers R={args.passengers}{hz}")
    print(f"optimal expected reward: {th.expected_value:.6f}")
    print(
        "deploy iff value > threshold[n, r] (n = valid stages remaining incl. this one, r = passengers left)"
    )
    r_max = args.passengers
    header = "n".rjust(6) + "".join(f"r={r}".rjust(11) for r in range(1, r_max + 1))
    print(header)
    for n in range(args.stages, 0, -1):
        print(str(n).rjust(6) + "".join(_cell(float(th.table[n, r])).rjust(11) for r in range(1, r_max + 1)))
    return 0
