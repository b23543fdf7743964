"""`marsupial-deploy`: the command-line interface.

One module per subcommand; each defines ``register(subparsers)`` that adds its parser and sets
``func`` to a callable ``(args) -> int``. Errors of the core (PlanningError, MissionError,
RecordingError, ...) become one line on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

# Subcommand modules, in the order `--help` lists them.
SUBCOMMANDS = (
    "evaluate",
    "thresholds",
    "fit_prior",
    "reproduce",
    "benchmark",
    "bound",
    "subt",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="marsupial-deploy",
        description="Deployment planning for marsupial robot teams (SSAP, MCTS-SSAP, closed-loop).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMANDS:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 2 bad input, 1 other failure)."""
    from marsupial_deploy_ros.errors import USER_ERRORS

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except USER_ERRORS as exc:
        print(f"marsupial-deploy {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("marsupial-deploy: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (e.g. `| head`): quiet exit; point stdout at devnull so the
        # interpreter's final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
