"""Mutation score of each core module against its own tests (cosmic-ray), one module at a time.

Usage: python tools/mutation/run.py [--module NAME ...] [--sample N] [--seed S] [--config FILE]

For each module of the config (tools/mutation/modules.toml) the package and its tests are copied into
a scratch directory (the working tree is never mutated), cosmic-ray lists every mutant of the module,
a seeded sample of them is run against the module's tests, and the survivors' diffs are written to
build/mutation/<module>.survivors.diff. Prints a score per module and the total.
Mutants listed under [[equivalent]] in the config (cannot change behaviour) are reported apart.
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import random
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_CONFIG = ROOT / "tools" / "mutation" / "modules.toml"
OUT = ROOT / "build" / "mutation"
COSMIC_RAY = (sys.executable, "-m", "cosmic_ray.cli")


class ConfigError(Exception):
    """A bad mutation config: the message names the key."""


@dataclass
class Score:
    name: str
    total: int = 0
    run: int = 0
    killed: int = 0
    timeout: int = 0
    survived: int = 0
    equivalent: int = 0
    annotations: int = 0
    incompetent: int = 0
    survivors: list[str] = field(default_factory=list)
    equivalent_diffs: list[str] = field(default_factory=list)

    @property
    def score(self) -> float:
        counted = self.killed + self.survived
        return 100.0 * self.killed / counted if counted else float("nan")


def load_config(path: Path) -> dict:
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{path}: {exc}") from None
    modules = data.get("modules")
    if not isinstance(modules, dict) or not modules:
        raise ConfigError(f"{path}: [modules.NAME] tables missing")
    for name, mod in modules.items():
        for key in ("path", "tests"):
            if key not in mod:
                raise ConfigError(f"{path}: modules.{name}.{key} missing")
    return data


def check_paths(config_path: Path, name: str, mod: dict) -> None:
    for rel in [mod["path"], *(t.split("::")[0] for t in mod["tests"])]:  # a test may be a node id
        if not (ROOT / rel).is_file():
            raise ConfigError(f"{config_path}: modules.{name}: {rel} does not exist (moved? fix the config)")


def _equivalent(config: dict, name: str) -> list[dict]:
    return [e for e in config.get("equivalent", []) if e.get("module") in (name, "*")]


def _changed_lines(diff: str) -> tuple[str, str]:
    """(removed line, added line) of a one-line cosmic-ray diff, stripped."""
    minus = [ln[1:].strip() for ln in diff.splitlines() if ln.startswith("-") and not ln.startswith("---")]
    plus = [ln[1:].strip() for ln in diff.splitlines() if ln.startswith("+") and not ln.startswith("+++")]
    return (minus[0] if minus else "", plus[0] if plus else "")


def _matches(entry: dict, before: str, after: str) -> bool:
    """An [[equivalent]] entry: `before` (the exact line) or `before_contains` (a part of it), and
    `after` (the exact mutated line, a list of them, or "*" for any mutant of that line)."""
    if "before_contains" in entry:
        hit = entry["before_contains"].strip() in before
    else:
        hit = entry.get("before", "").strip() == before
    want = entry.get("after", "")
    if isinstance(want, list):
        return hit and after in {w.strip() for w in want}
    return hit and (want.strip() == "*" or want.strip() == after)


def _is_equivalent(diff: str, entries: list[dict]) -> bool:
    """Some entry matches the mutated line; an entry's optional `context` (a part of the diff's
    unchanged lines) tells apart lines of the same text in different places of a module."""
    before, after = _changed_lines(diff)
    return any(_matches(e, before, after) and e.get("context", "") in diff for e in entries)


def _order(item) -> tuple:
    """A stable order of work items (job ids are random): position, operator, occurrence."""
    m = item.mutations[0]
    return (str(m.module_path), tuple(m.start_pos), tuple(m.end_pos), m.operator_name, m.occurrence)


def annotation_spans(source: str) -> list[tuple[tuple[int, int], tuple[int, int]]]:
    """(start, end) (line, column) of every annotation, when the module postpones their evaluation.

    With ``from __future__ import annotations`` an annotation is a string that nothing in the package
    evaluates, so a mutant inside one cannot change behaviour; without the import there are none.
    """
    tree = ast.parse(source)
    future = any(
        isinstance(node, ast.ImportFrom) and node.module == "__future__"
        and any(a.name == "annotations" for a in node.names)
        for node in tree.body
    )
    if not future:
        return []
    spans = []
    for node in ast.walk(tree):
        ann = None
        if isinstance(node, ast.arg | ast.AnnAssign):
            ann = node.annotation
        elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            ann = node.returns
        if ann is not None:
            spans.append(((ann.lineno, ann.col_offset), (ann.end_lineno, ann.end_col_offset)))
    return spans


def _in_annotation(item, spans) -> bool:
    m = item.mutations[0]
    start, end = tuple(m.start_pos), tuple(m.end_pos)
    return any(lo <= start and end <= hi for lo, hi in spans)


def _scratch_copy(dest: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", ".hypothesis")
    shutil.copytree(ROOT / "marsupial_deploy_ros", dest / "marsupial_deploy_ros", ignore=ignore)
    shutil.copytree(ROOT / "test", dest / "test", ignore=ignore)
    for name in ("pyproject.toml", "setup.cfg"):
        shutil.copy2(ROOT / name, dest / name)


def run_module(name: str, mod: dict, config: dict, sample: int, seed: int, timeout: float) -> Score:
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import TestOutcome, WorkerOutcome, WorkResult

    score = Score(name)
    tests = " ".join(shlex.quote(t) for t in mod["tests"])
    command = f"{shlex.quote(sys.executable)} -m pytest -x -q -p no:cacheprovider {tests}"
    with tempfile.TemporaryDirectory(prefix=f"mutation-{name}-") as tmp:
        work = Path(tmp)
        _scratch_copy(work)
        env = dict(os.environ, PYTHONPATH=str(work), PYTHONDONTWRITEBYTECODE="1")
        t0 = time.perf_counter()
        base = subprocess.run(shlex.split(command), cwd=work, env=env, capture_output=True, text=True)
        baseline = time.perf_counter() - t0
        if base.returncode != 0:
            print(base.stdout[-3000:], file=sys.stderr)
            raise ConfigError(f"modules.{name}: its tests fail before any mutation")
        cfg = work / "cosmic-ray.toml"
        cfg.write_text(
            "[cosmic-ray]\n"
            f"module-path = {mod['path']!r}\n"
            f"timeout = {max(timeout, 5 * baseline):.1f}\n"
            "excluded-modules = []\n"
            f"test-command = {command!r}\n"
            "[cosmic-ray.distributor]\nname = \"local\"\n",
            encoding="utf-8",
        )
        session = work / "session.sqlite"
        subprocess.run(
            [*COSMIC_RAY, "init", str(cfg), str(session)],
            cwd=work, env=env, check=True,
        )
        spans = annotation_spans((ROOT / mod["path"]).read_text(encoding="utf-8"))
        with use_db(str(session), WorkDB.Mode.open) as db:
            items = sorted(db.work_items, key=_order)
            score.total = len(items)
            notes = [w.job_id for w in items if _in_annotation(w, spans)]
            score.annotations = len(notes)
            if notes:
                db.set_multiple_results(
                    notes, WorkResult(worker_outcome=WorkerOutcome.SKIPPED, output="annotation")
                )
            items = [w for w in items if not _in_annotation(w, spans)]
            rng = random.Random(f"{seed}:{name}")
            chosen = set(rng.sample(range(len(items)), min(sample, len(items)))) if sample else None
            skip = [w.job_id for i, w in enumerate(items) if chosen is not None and i not in chosen]
            if skip:
                db.set_multiple_results(
                    skip, WorkResult(worker_outcome=WorkerOutcome.SKIPPED, output="not sampled")
                )
        est = (len(items) - len(skip)) * baseline
        print(
            f"[{name}] {score.total} mutants ({score.annotations} in annotations, not run), "
            f"running {len(items) - len(skip)} "
            f"(tests take {baseline:.1f} s each: ~{est / 60:.0f} min)",
            flush=True,
        )
        subprocess.run(
            [*COSMIC_RAY, "exec", str(cfg), str(session)],
            cwd=work, env=env, check=True,
        )
        entries = _equivalent(config, name)
        with use_db(str(session), WorkDB.Mode.open) as db:
            for _item, result in db.completed_work_items:
                if result.worker_outcome == WorkerOutcome.SKIPPED:
                    continue
                if result.worker_outcome == WorkerOutcome.NO_TEST:
                    continue
                score.run += 1
                diff = result.diff or ""
                if result.test_outcome == TestOutcome.SURVIVED:
                    if _is_equivalent(diff, entries):
                        score.equivalent += 1
                        score.equivalent_diffs.append(diff)
                    else:
                        score.survived += 1
                        score.survivors.append(diff)
                elif result.test_outcome == TestOutcome.INCOMPETENT:
                    score.incompetent += 1
                    score.killed += 1
                else:
                    score.killed += 1
                    if (result.output or "") == "timeout":
                        score.timeout += 1
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{name}.survivors.diff").write_text("\n\n".join(score.survivors), encoding="utf-8")
    record = {k: getattr(score, k) for k in ("name", "total", "annotations", "run", "killed", "timeout")}
    record["surviving_diffs"] = score.survivors + score.equivalent_diffs
    (OUT / f"{name}.json").write_text(json.dumps(record, indent=1), encoding="utf-8")
    print(
        f"[{name}] killed {score.killed} of {score.killed + score.survived} "
        f"({score.equivalent} equivalent apart): {score.score:.1f}%",
        flush=True,
    )
    return score


def rescore(name: str, config: dict) -> Score:
    """The score of the last run of ``name`` with the equivalents of the config as it is now."""
    data = json.loads((OUT / f"{name}.json").read_text(encoding="utf-8"))
    score = Score(
        name, total=data["total"], run=data["run"], killed=data["killed"], timeout=data["timeout"],
        annotations=data["annotations"],
    )
    entries = _equivalent(config, name)
    for diff in data["surviving_diffs"]:
        if _is_equivalent(diff, entries):
            score.equivalent += 1
        else:
            score.survived += 1
            score.survivors.append(diff)
    return score


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--module", action="append", help="module name from the config (repeatable)")
    parser.add_argument("--sample", type=int, help="mutants per module (0 = all; default from config)")
    parser.add_argument("--seed", type=int, help="sampling seed (default from config)")
    parser.add_argument(
        "--report", action="store_true",
        help="no run: the table of the last run's build/mutation/<module>.json, with today's equivalents",
    )
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config)
        settings = config.get("settings", {})
        sample = int(settings.get("sample", 0) if args.sample is None else args.sample)
        seed = int(settings.get("seed", 0) if args.seed is None else args.seed)
        timeout = float(settings.get("timeout", 120))
        names = args.module or list(config["modules"])
        unknown = [n for n in names if n not in config["modules"]]
        if unknown:
            raise ConfigError(f"module: unknown {unknown[0]!r} (known: {', '.join(config['modules'])})")
        if args.report:
            scores = [rescore(n, config) for n in names if (OUT / f"{n}.json").is_file()]
        else:
            for n in names:
                check_paths(args.config, n, config["modules"][n])
            scores = [run_module(n, config["modules"][n], config, sample, seed, timeout) for n in names]
    except ConfigError as exc:
        print(f"mutation: {exc}", file=sys.stderr)
        return 2
    except subprocess.CalledProcessError as exc:
        print(f"mutation: cosmic-ray failed ({exc})", file=sys.stderr)
        return 2
    print()
    cols = ("module", "mutants", "annot.", "run", "killed", "survived", "equiv.", "score")
    line = "{:<12} {:>8} {:>7} {:>5} {:>7} {:>9} {:>7} {:>7}"
    print(line.format(*cols))
    for s in scores:
        print(line.format(s.name, s.total, s.annotations, s.run, s.killed, s.survived, s.equivalent,
                          f"{s.score:.1f}%"))
    killed = sum(s.killed for s in scores)
    survived = sum(s.survived for s in scores)
    total = 100.0 * killed / (killed + survived) if killed + survived else float("nan")
    sums = [sum(getattr(s, k) for s in scores) for k in ("total", "annotations", "run")]
    equiv = sum(s.equivalent for s in scores)
    print(line.format("total", *sums, killed, survived, equiv, f"{total:.1f}%"))
    print(f"survivors' diffs: {OUT.relative_to(ROOT)}/<module>.survivors.diff")
    return 0


if __name__ == "__main__":
    sys.exit(main())
