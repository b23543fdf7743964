"""`marsupial-deploy thresholds`: SSAP thresholds and the optimal expected value for one carrier."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from marsupial_deploy_ros.cli._common import nonneg_int, write_json
from marsupial_deploy_ros.planning.errors import PlanningError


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
    p.add_argument("--json", metavar="OUT", help="write JSON to OUT ('-' = stdout) instead of the table")
    p.set_defaults(func=run)


def load_prior_arg(text: str):
    """A prior from the command line: a file holding a spec, or the compact/YAML text form."""
    from marsupial_deploy_ros.planning.priors import parse_prior, prior_from_spec

    path = Path(text)
    if path.suffix.lower() in (".json", ".yaml", ".yml") and path.is_file():
        from marsupial_deploy_ros.io.files import FileError, read_structured

        try:
            spec = read_structured(path, "prior spec file")
        except FileError as exc:
            raise PlanningError(f"--prior: {exc}") from None
        return prior_from_spec(spec, "prior")
    return parse_prior(text)


def _cell(v: float) -> str:
    if math.isinf(v):
        return "forced" if v < 0 else "never"
    return f"{v:.4f}"


def run(args: argparse.Namespace) -> int:
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    prior = load_prior_arg(args.prior)
    if args.passengers > args.stages:
        raise PlanningError(
            f"passengers: {args.passengers} passengers but only {args.stages} stages"
        ) from None
    th = compute_thresholds(prior, args.stages, args.passengers)
    if args.json:
        data = th.as_dict()
        data.update({"prior": prior.to_spec(), "stages": args.stages, "passengers": args.passengers})
        write_json(data, args.json)
        return 0
    spec = prior.to_spec()
    brief = ", ".join(f"{k}={v}" for k, v in spec.items() if k != "family" and not isinstance(v, list))
    print(f"prior: {spec['family']}({brief})  stages N={args.stages}  passengers R={args.passengers}")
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
