"""Fuzz scenario files and every CLI command with hypothesis: no traceback ever reaches the user.

Every `marsupial-deploy` subcommand is discovered from the parser itself (so new options are fuzzed
too) and called in-process with generated arguments: numbers of every sign and size, NaN/inf,
garbage text, missing files, directories, damaged recordings and random scenario files. A call
may succeed, print one error line and return 2, or be stopped by argparse (SystemExit); any other
exception is a traceback the user would have seen. Long (valid) runs are cut by a short timer.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import signal
import traceback
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from marsupial_deploy_ros.cli import build_parser, main
from marsupial_deploy_ros.errors import USER_ERRORS
from marsupial_deploy_ros.io.specs import load_scenario
from marsupial_deploy_ros.mission.config import config_from_parameters
from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.planning.errors import PlanningError

CALL_SECONDS = 1.0  # a call still running after this is valid work, not an error: stop it
FUZZ = settings(
    max_examples=40,
    deadline=None,
    database=None,
    derandomize=True,  # the same examples on every run: `make test` does not flap
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


class _Stop(BaseException):
    """Raised by the timer; BaseException so `except Exception` in the code under test lets it pass."""


@contextlib.contextmanager
def _time_limit(seconds: float):
    """Raise _Stop in the call after ``seconds``, and again every 0.05 s until it returns.

    The repeat matters: a stop that lands in a finaliser (``__del__``, a weakref callback) is
    swallowed by Python ("Exception ignored in ..."), and a one-shot timer would then let the call
    run unbounded.
    """
    active = True

    def handler(signum, frame):
        if not active:
            return
        f = frame
        while f is not None:
            # Never cut an import half-way (it would poison sys.modules), a finaliser (the stop would
            # be swallowed as "Exception ignored") or pytest's unraisable-exception hook: retry soon.
            code = f.f_code
            if (
                "importlib._bootstrap" in code.co_filename
                or "unraisableexception" in code.co_filename
                or "weakref" in code.co_filename
                or code.co_name in ("__del__", "_unraisablehook")
            ):
                return  # the interval timer fires again in 0.05 s
            f = f.f_back
        raise _Stop

    old = signal.signal(signal.SIGALRM, handler)
    signal.setitimer(signal.ITIMER_REAL, seconds, 0.05)
    try:
        yield
    finally:
        active = False
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def run_cli(argv: list[str]) -> tuple[int | None, str]:
    """Run marsupial-deploy in-process; return (exit status or None if cut by the timer, stderr)."""
    err = io.StringIO()
    status: int | None
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            with _time_limit(CALL_SECONDS):
                status = main(argv)
        except SystemExit as exc:  # argparse usage errors, --help
            status = exc.code if isinstance(exc.code, int) else 2
        except _Stop:
            status = None
        except Exception:  # what the user would have seen
            status = -1
            err.write(traceback.format_exc())
    return status, err.getvalue()


# ----------------------------------------------------------------------------- the CLI surface


def subcommands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    found: dict[str, argparse.ArgumentParser] = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            found.update(action.choices)
    return found


def nested(
    parser: argparse.ArgumentParser, prefix: tuple[str, ...] = ()
) -> list[tuple[tuple[str, ...], Any]]:
    """(command path, parser) for every leaf command, e.g. (("benchmark", "speed"), p)."""
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        return [(prefix, parser)]
    out = []
    for sub in subs:
        for name, p in sub.choices.items():
            out.extend(nested(p, (*prefix, name)))
    return out


COMMANDS = [(path, p) for name, top in subcommands().items() for path, p in nested(top, (name,))]


@pytest.fixture(scope="module", autouse=True)
def _preimport() -> None:
    """Import the heavy modules the commands use before any call can be cut by the timer."""
    import importlib

    for name in ("scipy.stats", "scipy.optimize", "scipy.ndimage", "scipy.special", "matplotlib.pyplot"):
        with contextlib.suppress(ImportError):
            importlib.import_module(name)


@pytest.fixture
def fuzz_files(tmp_path_factory) -> list[str]:
    """Paths of nasty inputs: missing, directory, empty, garbage, damaged MCAP/sqlite3, odd YAML.

    Fresh for every command (a command may write its output over one of them)."""
    d = tmp_path_factory.mktemp("fuzz")
    files = {
        "empty.yaml": b"",
        "garbage.yaml": b"\x00\xff\xfe not yaml: [",
        "list.yaml": b"- 1\n- 2\n",
        "scenario_bad.yaml": b"carriers: []\npassengers: -1\nstages: 0\nprior: {family: nope}\n",
        "scenario_ok.yaml": yaml.safe_dump(
            {"carriers": ["a", "b"], "passengers": 1, "stages": 3, "prior": {"family": "poisson", "lam": 2}}
        ).encode(),
        "truncated.mcap": b"\x89MCAP0\r\n\x01\x02\x03",
        "damaged.db3": b"SQLite format 3\x00" + b"\x00" * 50,
        "values.csv": b"1,2,x\n,,\nnan,-1\n",
        "utf16.yaml": "carriers: [a]".encode("utf-16"),
    }
    paths = []
    for name, data in files.items():
        p = d / name
        p.write_bytes(data)
        paths.append(str(p))
    (d / "adir").mkdir()
    paths += [str(d / "adir"), str(d / "missing.yaml"), str(d / "missing.mcap")]
    return paths


def _value_strategy(action: argparse.Action, files: list[str]) -> st.SearchStrategy[str]:
    numbers = st.one_of(
        st.integers(-(10**12), 10**12).map(str),
        st.sampled_from(["0", "-1", "1", "2", "nan", "inf", "-inf", "1e308", "3.5", "-0.0", "", " "]),
        st.floats(allow_nan=True, allow_infinity=True).map(repr),
    )
    text = st.text(st.characters(blacklist_categories=("Cs",)), max_size=30)
    specs = st.sampled_from(
        [
            "poisson:lam=4",
            "poisson:lam=-1",
            "cmp:lam=3,nu=0.7",
            "cmp:nu=0",
            "normal:mean=1,std=0",
            "histogram:values=",
            "pmf:support=1;2,probs=0.5",
            "zeta:s=2",
            "{family: poisson}",
            ":",
            "poisson:lam",
        ]
    )
    options = [numbers, text, specs, st.sampled_from(files)]
    if action.choices:
        options.insert(0, st.sampled_from([str(c) for c in action.choices]))
    return st.one_of(*options)


def _argv_strategy(path: tuple[str, ...], parser: argparse.ArgumentParser, files: list[str]):
    actions = [
        a for a in parser._actions if not isinstance(a, argparse._HelpAction | argparse._SubParsersAction)
    ]

    @st.composite
    def build(draw) -> list[str]:
        argv = list(path)
        for action in actions:
            if not action.option_strings:  # positional
                n = 1 if action.nargs in (None, "?", 1) else draw(st.integers(0, 3))
                argv += [draw(_value_strategy(action, files)) for _ in range(n)]
                continue
            if not draw(st.booleans()):
                continue
            flag = action.option_strings[-1]
            if action.nargs == 0:
                argv.append(flag)
            elif action.nargs in ("*", "+") or isinstance(action.nargs, int):
                k = draw(st.integers(0, 3))
                argv += [flag] + [draw(_value_strategy(action, files)) for _ in range(k)]
            else:
                argv += [flag, draw(_value_strategy(action, files))]
        return argv

    return build()


def test_every_subcommand_is_fuzzed() -> None:
    assert COMMANDS, "no subcommands registered"


@pytest.mark.slow
@pytest.mark.parametrize(("path", "parser"), COMMANDS, ids=[" ".join(p) for p, _ in COMMANDS])
def test_cli_never_shows_a_traceback(path, parser, fuzz_files, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # anything a command writes lands here

    @FUZZ
    @given(argv=_argv_strategy(path, parser, fuzz_files))
    def check(argv: list[str]) -> None:
        status, err = run_cli(argv)
        assert "Traceback" not in err, (argv, err)
        assert status in (None, 0, 1, 2), (argv, status, err)
        if status == 2 and err.strip():
            # one line from our error handler, or argparse's usage + error lines
            lines = [line for line in err.strip().splitlines() if line.strip()]
            assert lines[-1].startswith(("marsupial-deploy", "usage:")), (argv, err)

    check()


# ----------------------------------------------------------------------------- scenario files

ids = st.one_of(st.sampled_from(["r1", "r2", "a", "", "1", "x y"]), st.integers(-2, 3), st.none())
scalars = st.one_of(
    st.integers(-3, 12),
    st.floats(allow_nan=True, allow_infinity=True),
    st.booleans(),
    st.none(),
    st.text(max_size=5),
)
prior_specs = st.one_of(
    st.fixed_dictionaries({"family": st.sampled_from(["poisson", "cmp", "normal", "nope"]), "lam": scalars}),
    st.fixed_dictionaries({"family": st.just("cmp"), "lam": scalars, "nu": scalars}),
    st.fixed_dictionaries({"family": st.just("histogram"), "values": st.lists(scalars, max_size=4)}),
    st.fixed_dictionaries(
        {
            "family": st.just("pmf"),
            "support": st.lists(scalars, max_size=3),
            "probs": st.lists(scalars, max_size=3),
        }
    ),
    scalars,
)
rows = st.lists(st.one_of(st.integers(0, 9), st.none(), scalars), max_size=6)
scenario_dicts = st.fixed_dictionaries(
    {},
    optional={
        "carriers": st.one_of(st.lists(ids, max_size=3), scalars),
        "passengers": st.one_of(
            scalars, st.dictionaries(st.sampled_from(["r1", "r2", "zz"]), scalars, max_size=2)
        ),
        "stages": scalars,
        "prior": prior_specs,
        "overlaps": st.one_of(
            st.lists(st.lists(st.lists(st.one_of(ids, scalars), max_size=3), max_size=3)), scalars
        ),
        "conflict_radius": scalars,
        "positions": st.one_of(
            st.dictionaries(
                st.sampled_from(["r1", "r2"]), st.lists(st.lists(scalars, max_size=3), max_size=4)
            ),
            scalars,
        ),
        "observations": st.one_of(st.dictionaries(st.sampled_from(["r1", "r2"]), rows, max_size=2), scalars),
        "valid": st.one_of(st.dictionaries(st.sampled_from(["r1", "r2"]), rows, max_size=2), scalars),
        "name": scalars,
        "extra": scalars,
    },
)


@settings(
    max_examples=150,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(data=scenario_dicts, as_json=st.booleans())
def test_scenario_files_fail_only_with_one_line(data, as_json, tmp_path_factory) -> None:
    path: Path = tmp_path_factory.mktemp("scn") / ("s.json" if as_json else "s.yaml")
    import json

    text = json.dumps(data) if as_json else yaml.safe_dump(data)
    path.write_text(text)
    try:
        load_scenario(path)
    except PlanningError as exc:
        assert "\n" not in str(exc) and str(exc)
    try:
        config_from_parameters({"scenario": str(path), "algorithm": "ssap"})
    except MissionError as exc:
        assert str(exc).startswith("parameter '") and "\n" not in str(exc)


@settings(max_examples=150, deadline=None, database=None, derandomize=True)
@given(
    params=st.dictionaries(
        st.sampled_from(
            [
                "carrier_ids",
                "passengers",
                "num_stages",
                "prior",
                "algorithm",
                "iterations",
                "time_budget",
                "exploration",
                "conflict_radius",
                "overlaps",
                "stage_timeout",
                "seed",
                "journal",
                "bogus",
            ]
        ),
        st.one_of(scalars, st.lists(st.one_of(st.sampled_from(["c0", "c1", ""]), scalars), max_size=3)),
        max_size=8,
    )
)
def test_planner_parameters_fail_only_with_one_line(params) -> None:
    try:
        config_from_parameters(params)
    except USER_ERRORS as exc:
        assert isinstance(exc, MissionError), exc
        assert str(exc).startswith("parameter '") and "\n" not in str(exc)


EDGE_VALUES = ("-1", "nan", "@file", "@dir")


def _edge_cases() -> list[tuple[tuple[str, ...], list[str]]]:
    """One option at a time set to an edge value, for every value-taking option of every command."""
    cases = []
    for path, parser in COMMANDS:
        positionals = [a for a in parser._actions if not a.option_strings and a.nargs not in ("*", "?")]
        for action in parser._actions:
            if not action.option_strings or action.nargs == 0 or isinstance(action, argparse._HelpAction):
                continue
            if action.choices:
                continue  # argparse itself rejects values outside the choices
            for value in EDGE_VALUES:
                cases.append((path, [action.option_strings[-1], value], len(positionals)))
    return cases


EDGES = _edge_cases()


@pytest.mark.slow
@pytest.mark.parametrize(
    ("path", "option", "positionals"), EDGES, ids=[f"{' '.join(p)} {' '.join(o)}" for p, o, _ in EDGES]
)
def test_every_option_edge_value_gives_no_traceback(
    path, option, positionals, fuzz_files, tmp_path, monkeypatch
):
    """Deterministic companion of the fuzz: each option alone at -1, NaN, an existing file, a directory."""
    monkeypatch.chdir(tmp_path)
    existing = tmp_path / "existing.yaml"
    existing.write_text("x: 1\n")
    (tmp_path / "a_dir").mkdir()
    value = {"@file": str(existing), "@dir": str(tmp_path / "a_dir")}.get(option[1], option[1])
    scenario = next(f for f in fuzz_files if f.endswith("scenario_ok.yaml"))
    argv = [*path, *([scenario] * positionals), option[0], value]
    status, err = run_cli(argv)
    assert "Traceback" not in err, (argv, err)
    assert status in (None, 0, 1, 2), (argv, status, err)


def test_one_command_parser_equals_the_full_one() -> None:
    """The table of commands per module is complete, and a one-module parser parses as the full one."""
    from marsupial_deploy_ros.cli import SUBCOMMANDS

    full = build_parser()
    sub = next(a for a in full._actions if isinstance(a, argparse._SubParsersAction))
    assert sorted(sub.choices) == sorted(c for cs in SUBCOMMANDS.values() for c in cs)
    for command, full_parser in sub.choices.items():
        one = build_parser(command)
        one_sub = next(a for a in one._actions if isinstance(a, argparse._SubParsersAction))
        assert command in one_sub.choices
        assert len(one_sub.choices) < len(sub.choices)
        mine = one_sub.choices[command]
        assert [a.option_strings for a in mine._actions] == [a.option_strings for a in full_parser._actions]
        assert [a.default for a in mine._actions] == [a.default for a in full_parser._actions]
