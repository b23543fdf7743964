"""Argument helpers shared by the subcommands: checked number types and ``--json OUT|-`` output."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from marsupial_deploy_ros.io.files import brief
from marsupial_deploy_ros.planning.errors import PlanningError


def _convert(text: str, kind: type) -> Any:
    try:
        return kind(text)
    except ValueError:
        what = "an integer" if kind is int else "a number"
        raise argparse.ArgumentTypeError(f"must be {what}, got {brief(text)}") from None


def checked(kind: type, test: Callable[[Any], bool], need: str, *, show_text: bool = False) -> Callable:
    """An argparse type: ``kind(text)`` that passes `test`, else "must be <need>, got <value>".

    `show_text` quotes the text as given in the message (else the converted value is shown); either
    through `brief`, so a huge number is quoted in a bounded prefix.
    """

    def parse(text: str) -> Any:
        value = _convert(text, kind)
        if not test(value):
            shown = brief(text if show_text else value)
            raise argparse.ArgumentTypeError(f"must be {need}, got {shown}")
        return value

    parse.__name__ = kind.__name__
    return parse


# evaluate / reproduce / benchmark / thresholds
pos_int = checked(int, lambda v: v >= 1, ">= 1")
nonneg_int = checked(int, lambda v: v >= 0, ">= 0")
seed = checked(int, lambda v: v >= 0, "an integer >= 0")  # numpy generators reject negative seeds
pos_float = checked(float, lambda v: math.isfinite(v) and v > 0, "a number > 0", show_text=True)


def path_text(text: str) -> str:
    """An argparse type for a file or directory name: an empty or blank one is refused ("must be a
    path, got ''"); it would otherwise name the current directory, or be taken for "not given"."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"must be a path, got {brief(text)}")
    return text


def _check_options(args: argparse.Namespace, names: tuple[str, ...], check: Callable[..., Any]) -> None:
    """``check(value, "--option-name")`` for each of ``names`` (attributes of ``args``) that is set."""
    for name in names:
        value = getattr(args, name)
        if value is not None:
            check(value, "--" + name.replace("_", "-"))


def check_trial_counts(args: argparse.Namespace, *names: str) -> None:
    """The trial counts among ``args`` (attribute names; unset ones skipped) within the core's one
    limit (``planning.evaluation.check_trials``), checked before a command does any work; the
    PlanningError names the option (``--trials: must be <= 1000000, got ...``)."""
    from marsupial_deploy_ros.planning.evaluation import check_trials

    _check_options(args, names, check_trials)


def check_iteration_counts(args: argparse.Namespace, *names: str) -> None:
    """Per-decision iteration budgets (MCTS iterations, sampled futures) among ``args`` within the
    core's limit (``planning.planner.check_iterations``: 1..MAX_ITERATIONS), as ``check_trial_counts``."""
    from marsupial_deploy_ros.planning.planner import check_iterations

    _check_options(args, names, check_iterations)


def check_time_budgets(args: argparse.Namespace, *names: str) -> None:
    """Per-decision time budgets among ``args`` within the core's limit
    (``planning.planner.check_time_budget``: (0, MAX_TIME_BUDGET] seconds), as ``check_trial_counts``."""
    from marsupial_deploy_ros.planning.planner import check_time_budget

    _check_options(args, names, check_time_budget)


def option_names(args: argparse.Namespace, *fields: str) -> dict[str, str]:
    """``{field: "--field-with-dashes"}`` for the fields that are options of ``args`` (dest = field)."""
    return {f: "--" + f.replace("_", "-") for f in fields if hasattr(args, f)}


@contextmanager
def as_options(names: Mapping[str, str]) -> Iterator[None]:
    """A user error raised inside whose message starts with a core field of `names` (``field: ...``)
    is raised again naming what the user typed instead (``--option: ...``), the rest of the core's
    wording kept; any other error passes unchanged."""
    from marsupial_deploy_ros.errors import USER_ERRORS

    try:
        yield
    except USER_ERRORS as exc:
        field, sep, rest = str(exc).partition(": ")
        if not sep or field not in names:
            raise
        raise type(exc)(f"{names[field]}: {rest}") from None


def add_executor_arguments(parser: argparse.ArgumentParser) -> None:
    """--workers N (local processes) and --scheduler ADDRESS (a Dask cluster) for the sweeps."""
    parser.add_argument("--workers", type=pos_int, default=1, help="worker processes (default 1)")
    parser.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        default=None,
        help="run the sweep on the Dask scheduler at ADDRESS (e.g. tcp://host:8786) instead of --workers",
    )


def check_output_file(out: str | None, option: str) -> None:
    """Refuse, before a command does any work, an output file it could not write at its end: a
    directory, a path whose parent is no directory, or one not writable ('-' = stdout, None = not
    asked for). One-line PlanningError "<option>: cannot write <out>: <why>"."""
    if not out or out == "-":
        return
    p = Path(out)
    try:
        if p.is_dir():
            why = "is a directory"
        elif not p.parent.is_dir():
            why = "no such directory" if not p.parent.exists() else "its parent is not a directory"
        elif not os.access(p if p.exists() else p.parent, os.W_OK):
            why = "permission denied"
        else:
            return
    except OSError as exc:  # e.g. a name too long
        why = str(exc.strerror)
    raise PlanningError(f"{option}: cannot write {brief(out, 120)}: {why}") from None


def check_image_format(out: str, option: str) -> None:
    """An image file name whose suffix matplotlib can write (none = its default, PNG); else a
    one-line PlanningError naming `option`, before the run whose end draws the image."""
    suffix = Path(out).suffix.lstrip(".").lower()
    if not suffix:
        return
    from matplotlib.backend_bases import FigureCanvasBase

    formats = FigureCanvasBase.get_supported_filetypes()
    if suffix not in formats:
        raise PlanningError(
            f"{option}: cannot draw a .{brief(suffix)[1:-1]} image (formats: {', '.join(sorted(formats))})"
        ) from None


def check_output_files(args: argparse.Namespace, *names: str) -> None:
    """`check_output_file` for each of ``names`` (attributes of ``args``; the option is --name)."""
    _check_options(args, names, check_output_file)


def write_json(data: Any, out: str) -> None:
    """JSON to a file, or to stdout for '-'; PlanningError naming --json when the file cannot be written."""
    text = json.dumps(data, indent=2) + "\n"
    if out == "-":
        sys.stdout.write(text)
        return
    try:
        Path(out).write_text(text, encoding="utf-8")
    except OSError as exc:
        raise PlanningError(f"--json: cannot write {out}: {exc.strerror}") from None


class ProgressBar:
    """A core progress callback ``(done, total)`` drawn as a tqdm bar on stderr (first report to close)."""

    def __init__(self, desc: str, unit: str = "cell") -> None:
        self.desc, self.unit = desc, unit
        self._bar: Any = None

    def __call__(self, done: float, total: float) -> None:
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(  # starts at `done`: the rate counts the work seen while the bar shows
                total=total,
                initial=done,
                desc=self.desc,
                unit=self.unit,
                unit_scale=True,
                file=sys.stderr,
                leave=False,
            )
        self._bar.total = total
        self._bar.n = done
        self._bar.refresh()

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
