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

# Subcommand modules, in the order `--help` lists them, with the commands each one registers.
SUBCOMMANDS: dict[str, tuple[str, ...]] = {
    "evaluate": ("evaluate",),
    "thresholds": ("thresholds",),
    "fit_prior": ("fit-prior",),
    "reproduce": ("reproduce",),
    "benchmark": ("benchmark",),
    "bound": ("bound",),
    "subt": ("subt-recordings", "frontier-counts", "subt-compare"),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every subcommand, or only of ``command``'s module when it names one.

    Registering one module keeps a run from importing the others (the benchmark's experiments
    cost about a CPU-second); the parser of that command is the same either way.
    """
    parser = argparse.ArgumentParser(
        prog="marsupial-deploy",
        description="Deployment planning for marsupial robot teams (SSAP, MCTS-SSAP, closed-loop).",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    chosen = [m for m, commands in SUBCOMMANDS.items() if command in commands]
    for name in chosen or SUBCOMMANDS:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (0 ok, 2 bad input, 1 other failure)."""
    from marsupial_deploy_ros.errors import USER_ERRORS

    args_list = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(args_list[0] if args_list else None)
    args = parser.parse_args(args_list)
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
    except OSError as exc:
        if exc.filename is None:
            raise
        # A path the user gave that the system refuses (a name too long, a loop of links, ...),
        # met by a check outside the readers' own: one line naming it.
        from marsupial_deploy_ros.planning.errors import brief

        name = brief(os.fsdecode(exc.filename), 120)
        print(f"marsupial-deploy {args.command}: error: {name}: {exc.strerror}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
