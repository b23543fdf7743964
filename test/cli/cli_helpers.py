"""Running `marsupial-deploy` for its exit status and stderr: in this process, or many runs in one
child process (for inputs that must not be able to take the test runner down with them).

A fresh interpreter per run costs seconds here (numpy/scipy imports, the ROS wheels' re-exec), so the
one-line-error checks run ``cli.main`` directly; one test per console script still starts the real
script (test_thresholds, test_fit_prior).
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Run:
    """Exit status and stderr of one `marsupial-deploy ARGV` run."""

    returncode: int
    stderr: str


def run_main(argv: Sequence[str], capfd) -> Run:
    """``cli.main(argv)`` in this process; stderr captured at the file descriptor (`capfd`).

    Warnings are shown as a fresh interpreter shows them (pytest would otherwise record them out of
    sight), so "one line, no warning" is checked as strictly as in a subprocess.
    """
    from marsupial_deploy_ros.cli import main

    capfd.readouterr()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")
        try:
            code = main(list(argv))
        except SystemExit as exc:  # argparse's own errors
            code = exc.code if isinstance(exc.code, int) else 1
    err = capfd.readouterr().err
    err += "".join(warnings.formatwarning(w.message, w.category, w.filename, w.lineno) for w in caught)
    return Run(int(code), err)


# The child: runs every argv of a JSON list in turn with fd 2 redirected to a file per run and an
# alarm per run, and appends one JSON line per run (status, stderr, timed out) to the results file.
_CHILD = r"""
import json, os, signal, sys, tempfile, traceback

class _Timeout(BaseException):
    pass

def _alarm(signum, frame):
    raise _Timeout

from marsupial_deploy_ros.cli import build_parser, main

build_parser()  # the subcommands' imports, outside every run's alarm
signal.signal(signal.SIGALRM, _alarm)
runs, timeout, results = json.loads(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
saved = os.dup(2)
for argv in runs:
    with tempfile.TemporaryFile() as err:
        sys.stderr.flush()
        os.dup2(err.fileno(), 2)
        timed_out = False
        signal.alarm(timeout)
        try:
            try:
                code = main(argv)
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else 1
        except _Timeout:
            timed_out, code = True, None
        except BaseException:
            traceback.print_exc()
            code = 1
        finally:
            signal.alarm(0)
            sys.stderr.flush()
            os.dup2(saved, 2)
        err.seek(0)
        text = err.read().decode(errors="replace")
    with open(results, "a") as fh:
        fh.write(json.dumps({"code": code, "stderr": text, "timeout": timed_out}) + "\n")
"""


def run_in_child(
    runs: Sequence[Sequence[str]], timeout: int = 60, memory: int | None = None
) -> list[Run | None]:
    """Every argv of `runs` through ``cli.main`` in ONE fresh interpreter, in order.

    Each run has `timeout` seconds (an alarm in the child; a run that blocks is ``None``) and the
    child an address-space limit of `memory` bytes, so a reader that blows up fails its test
    instead of the machine. Stderr is captured at file descriptor 2, per run.
    """

    def limit() -> None:
        if memory is not None:
            resource.setrlimit(resource.RLIMIT_AS, (memory, memory))

    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    with tempfile.TemporaryDirectory() as tmp:
        results = Path(tmp) / "runs.jsonl"
        results.touch()
        argv = [json.dumps([list(map(str, r)) for r in runs]), str(timeout), str(results)]
        proc = subprocess.run(
            [sys.executable, "-c", _CHILD, *argv],
            capture_output=True,
            text=True,
            timeout=timeout * len(runs) + 120,
            preexec_fn=limit,
            env=env,
        )
        lines = [json.loads(line) for line in results.read_text().splitlines()]
    out: list[Run | None] = [None if r["timeout"] else Run(r["code"], r["stderr"]) for r in lines]
    assert len(out) == len(runs), (proc.returncode, proc.stderr[-2000:])
    return out
