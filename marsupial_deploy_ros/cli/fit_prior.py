"""`marsupial-deploy fit-prior`: fit a prior to recorded values; prints a spec usable as a scenario prior."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from marsupial_deploy_ros.cli._common import path_text

# Same as planning.fitting.FIT_FAMILIES / CMP_METHODS (a test checks), kept here so that building the
# parser does not import scipy.optimize.
FIT_FAMILIES = ("poisson", "cmp", "histogram")
CMP_METHODS = ("mse", "mle")
# Fields of the learning priors --hyperprior gives (poisson_gamma, cmp_refit, dirichlet) that the core's
# errors name
HYPERPRIOR_FIELDS = ("shape", "rate", "lam", "nu", "weight", "support", "concentration")


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "fit-prior",
        help="fit a Poisson / CMP / histogram prior to values from a CSV, YAML/JSON or recording",
        description=(
            "Fit a prior to decision-point values. FILE is a CSV (FILE.csv:COLUMN or --column), a YAML/JSON "
            "list / {values: [...]} / scenario with observations, or a rosbag2 recording (.mcap, .db3 or "
            "its directory; the values of the valid DecisionPoint messages)."
        ),
    )
    p.add_argument("file", type=path_text, metavar="FILE", help="values source")
    p.add_argument("--family", required=True, choices=FIT_FAMILIES, help="prior family to fit")
    p.add_argument(
        "--method",
        choices=CMP_METHODS,
        default="mse",
        help="CMP only: mse = least squares to the histogram (the thesis), mle = maximum likelihood",
    )
    p.add_argument("--column", help="CSV column (header name or 0-based index)")
    p.add_argument(
        "--hyperprior",
        type=float,
        metavar="WEIGHT",
        help="emit the uncertain (learning) form, trusting the fit like WEIGHT observations: poisson -> "
        "poisson_gamma, histogram -> dirichlet, cmp -> cmp_refit",
    )
    p.add_argument(
        "--json",
        type=path_text,
        metavar="OUT",
        help="write the fitted prior spec as JSON to OUT ('-' = stdout)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from marsupial_deploy_ros.cli._common import as_options, check_output_files, write_json
    from marsupial_deploy_ros.io.values import load_values
    from marsupial_deploy_ros.planning.fitting import fit_prior, hyperprior_of

    check_output_files(args, "json")
    values = load_values(args.file, args.column)
    prior = fit_prior(values, args.family, args.method)
    if args.hyperprior is not None:
        # the core names the weight, or a field of the learning prior it gives: the user typed --hyperprior
        names = {f"prior.{k}": f"--hyperprior (the learning prior's {k})" for k in HYPERPRIOR_FIELDS}
        names |= {"weight": "--hyperprior", "prior": "--hyperprior (the learning prior it gives)"}
        with as_options(names):
            prior = hyperprior_of(prior, args.hyperprior)
    spec = prior.to_spec()
    if args.json:
        write_json(spec, args.json)
        return 0
    import yaml

    print(f"values: {values.size} (mean {float(np.mean(values)):.4f}, variance {float(np.var(values)):.4f})")
    note = f" ({args.method})" if args.family == "cmp" else ""
    form = f" as {spec['family']} (weight {args.hyperprior:g})" if args.hyperprior is not None else ""
    print(f"fitted {args.family}{note}{form}; scenario prior:")
    print("prior: " + yaml.safe_dump(spec, default_flow_style=True, sort_keys=False, width=1 << 20).strip())
    return 0
