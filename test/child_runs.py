"""Console scripts run for their exit status and stderr: `marsupial-deploy` in this process, or many
runs of one script in one child process (inputs that must not take the test runner down with them,
node start-up that needs a process of its own).

A fresh interpreter per run costs seconds (numpy/scipy and rclpy imports, the ROS wheels' re-exec),
so the one-line-error checks run the script's function; tests that are about the process itself
(the console script file, Ctrl-C, a node's whole life) still start one per run.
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
    """Exit status, stderr and stdout of one console script run."""

    returncode: int
    stderr: str
    stdout: str = ""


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


def one_error_line(run: Run, command: str) -> str:
    """The one stderr line of a refused `marsupial-deploy COMMAND` run, after its
    ``marsupial-deploy COMMAND: error: `` prefix; asserts exit 2, no traceback and nothing else."""
    assert run.returncode == 2 and "Traceback" not in run.stderr, run.stderr
    lines = run.stderr.splitlines()
    assert len(lines) == 1, lines
    prefix = f"marsupial-deploy {command}: error: "
    assert lines[0].startswith(prefix)
    return lines[0][len(prefix) :]


# The child: imports the script's function, then calls it once per argv of a JSON list (as
# sys.argv, the way the console script sees it) with fds 1 and 2 redirected to files per run and an
# alarm per run, and appends one JSON line per run (status, stderr, stdout, timed out) to the results.
_CHILD = r"""
import importlib, json, os, signal, sys, tempfile, traceback

class _Timeout(BaseException):
    pass

def _alarm(signum, frame):
    raise _Timeout

target, runs, timeout, results = sys.argv[1], json.loads(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
module, _, name = target.partition(":")
script = getattr(importlib.import_module(module), name)
for extra in sys.argv[5:]:
    importlib.import_module(extra)  # imports outside every run's alarm
saved = os.dup(1), os.dup(2)
for argv in runs:
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(out.fileno(), 1)
        os.dup2(err.fileno(), 2)
        timed_out = False
        sys.argv = argv
        signal.signal(signal.SIGALRM, _alarm)
        signal.alarm(timeout)
        try:
            try:
                code = script()
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else 1
        except _Timeout:
            timed_out, code = True, None
        except BaseException:
            traceback.print_exc()
            code = 1
        finally:
            signal.alarm(0)
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
        texts = []
        for fh in (err, out):
            fh.seek(0)
            texts.append(fh.read().decode(errors="replace"))
    record = {"code": code, "stderr": texts[0], "stdout": texts[1], "timeout": timed_out}
    with open(results, "a") as fh:
        fh.write(json.dumps(record) + "\n")
"""

CLI = "marsupial_deploy_ros.cli:main"  # what the `marsupial-deploy` console script calls


def run_in_child(
    runs: Sequence[Sequence[str]],
    target: str = CLI,
    timeout: int = 60,
    memory: int | None = None,
    env: dict[str, str] | None = None,
    preload: Sequence[str] | None = None,
) -> list[Run | None]:
    """Every argv of `runs` (argv[0] the script name) through the console script function
    `target` ("module:function", called with sys.argv = argv) in ONE fresh interpreter, in order.

    Each run has `timeout` seconds (an alarm in the child; a run that blocks is ``None``) and the
    child an address-space limit of `memory` bytes, so a reader that blows up fails its test
    instead of the machine. Stdout and stderr are captured at file descriptors 1 and 2, per run.
    `preload` modules are imported before the first run (outside the alarms); by default the
    CLI's subcommands.
    """
    if preload is None:
        from marsupial_deploy_ros.cli import SUBCOMMANDS

        preload = [f"marsupial_deploy_ros.cli.{name}" for name in SUBCOMMANDS] if target == CLI else []

    def limit() -> None:
        if memory is not None:
            resource.setrlimit(resource.RLIMIT_AS, (memory, memory))

    env = dict(os.environ if env is None else env, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    with tempfile.TemporaryDirectory() as tmp:
        results = Path(tmp) / "runs.jsonl"
        results.touch()
        argv = [target, json.dumps([list(map(str, r)) for r in runs]), str(timeout), str(results)]
        proc = subprocess.run(
            [sys.executable, "-c", _CHILD, *argv, *preload],
            capture_output=True,
            text=True,
            timeout=timeout * len(runs) + 120,
            preexec_fn=limit,
            env=env,
        )
        lines = [json.loads(line) for line in results.read_text().splitlines()]
    out: list[Run | None] = [
        None if r["timeout"] else Run(r["code"], r["stderr"], r["stdout"]) for r in lines
    ]
    assert len(out) == len(runs), (proc.returncode, proc.stderr[-2000:])
    return out
