"""Append-only, fsync'd journal of the commands the planner published; recovery after a restart.

Format: JSON lines (UTF-8, one object per line, every line ends with a newline). Numbers are JSON
numbers; a non-finite float is the string ``"inf"``, ``"-inf"`` or ``"nan"``, so what is read back is
exactly what was written (a command re-sent after a restart is identical to the first).

* line 1 ``{"kind": "header", "version": 3, "fingerprint": ..., "config": {...}}`` ties the file to
  one mission configuration (`PlannerConfig.fingerprint`); a restart with another configuration is
  refused with a MissionError naming the journal.
* then one ``{"kind": "stage", "stage": j, "commands": [...], "valid": [...], "positions": [...]}``
  line per decided stage, holding every carrier's command for that stage (carrier_id, stage, deploy,
  value, threshold, expected_reward, algorithm) and what the planner observed; an optional
  ``"returned"`` (per carrier, earlier stages whose deployment did not happen: the carrier reported
  more passengers aboard than the planner counted) is applied before the stage; an optional ``"ended"``
  (per carrier) marks the carriers whose mission ended with that stage (DecisionPoint ``last``). The
  observed values are all a learning planner's posterior depends on, so a restart resumes with the
  same posterior. A stage is one line,
  written and fsync'd *before* its commands are published (write-ahead), so a stage is either
  wholly in the journal or was never published.
* ``{"kind": "announced", "carrier_id": c, "facts": [{"stage": k, "deploy": b, "local": l, "value": x}, ...],
  "returned": [...], "overrides": [...]}`` (version 3) records what a carrier announced it did
  (FleetState): each fact is its decision at stage k, by itself when ``local``, with the value it
  saw there (``"nan"`` when unknown); ``returned`` are earlier commanded deployments of that carrier
  that cannot have happened (it would hold more than its payload); the optional ``overrides`` are
  the stages whose issued command the facts contradict (the carrier's word won; a warning). Written
  before the facts are applied, in arrival order among the stage lines, and replayed in that order.
* ``{"kind": "resume", "stage": j, "pid": p}`` marks a restart (informative).

Version 2 files (without announcements) are read as they are; new files are version 3.

Reading is strict: every field has its type (``deploy`` a JSON boolean, ``stage`` an integer, ...),
and only a last line *without* its newline counts as torn (the planner was killed while writing
it): it is dropped and cut off the file, since its commands were never published. A torn header
(killed while creating the file) is replaced by a fresh one. Any other damage, a complete line
included, is a MissionError naming the journal and the line: the planner refuses to guess what it
has deployed.

One planner at a time: `Journal.open` takes an exclusive lock (``fcntl.lockf``) on
``<journal>.lock``, which holds the pid of the planner using it; a second planner on the same
journal gets a MissionError naming that pid.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from marsupial_deploy_ros.io.files import FileError, brief, check_file, load_json, read_bytes
from marsupial_deploy_ros.mission.errors import MissionError

VERSION = 3
READABLE_VERSIONS = (2, 3)
MAX_JOURNAL_BYTES = 256 * 1024 * 1024
_NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}
_HEADER_PREFIX = b'{"kind":"header"'
_COMMAND_KEYS = ("carrier_id", "stage", "deploy", "value", "threshold", "expected_reward", "algorithm")
_ANNOUNCED_KEYS = ("kind", "carrier_id", "facts", "returned")
_FACT_KEYS = ("stage", "deploy", "local", "value")


@dataclass(frozen=True)
class StageEntry:
    """One decided stage as recovered from the journal."""

    stage: int
    commands: tuple[dict[str, Any], ...]  # one per carrier, in carrier order
    valid: tuple[bool, ...]
    positions: tuple[tuple[float, float, float] | None, ...]
    # per carrier: earlier stages whose deployment did not happen (the carrier reported more aboard)
    returned: tuple[tuple[int, ...], ...] = ()
    ended: tuple[bool, ...] = ()  # carriers whose mission ended with this stage (empty: none)


@dataclass(frozen=True)
class Fact:
    """One decision a carrier announced it made: at `stage` it deployed (or not), by itself when
    `local`; `value` is what it saw there (NaN when unknown)."""

    stage: int
    deploy: bool
    local: bool
    value: float = math.nan


@dataclass(frozen=True)
class AnnouncedEntry:
    """One carrier announcement as recovered from the journal (see the module docstring)."""

    carrier_id: str
    facts: tuple[Fact, ...]
    returned: tuple[int, ...] = ()
    overrides: tuple[int, ...] = ()  # stages whose issued command the facts contradict


def _clean(value: Any) -> Any:
    """JSON-safe copy: non-finite floats -> "inf"/"-inf"/"nan", tuples -> lists, numpy scalars -> Python."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if hasattr(value, "item") and not isinstance(value, int | float):
        value = value.item()  # numpy scalar
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


class _Bad(Exception):
    """A record does not fit the schema (the message says which field)."""


def _number(value: Any, field: str) -> float:
    if isinstance(value, str) and value in _NON_FINITE:
        return _NON_FINITE[value]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _Bad(f"{field} must be a number or \"inf\"/\"-inf\"/\"nan\", got {brief(value)}")
    return float(value)


def _integer(value: Any, field: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise _Bad(f"{field} must be an integer, got {brief(value)}")
    return value


def _boolean(value: Any, field: str) -> bool:
    if not isinstance(value, bool):
        raise _Bad(f"{field} must be true or false, got {brief(value)}")
    return value


def _string(value: Any, field: str) -> str:
    if not isinstance(value, str):
        raise _Bad(f"{field} must be a string, got {brief(value)}")
    return value


def _list(value: Any, field: str, length: int) -> list[Any]:
    if not isinstance(value, list) or len(value) != length:
        raise _Bad(f"{field} must be a list of {length}, got {brief(value)}")
    return value


def _keys(record: dict[str, Any], keys: tuple[str, ...], field: str) -> None:
    if set(record) != set(keys):
        extra = sorted(set(record) - set(keys))
        missing = sorted(set(keys) - set(record))
        what = f"unknown field {brief(extra[0])}" if extra else f"missing field {missing[0]!r}"
        raise _Bad(f"{field}: {what}")


def _command(raw: Any, field: str) -> dict[str, Any]:
    if not isinstance(raw, dict):
        raise _Bad(f"{field} must be an object, got {brief(raw)}")
    _keys(raw, _COMMAND_KEYS, field)
    return {
        "carrier_id": _string(raw["carrier_id"], f"{field}.carrier_id"),
        "stage": _integer(raw["stage"], f"{field}.stage"),
        "deploy": _boolean(raw["deploy"], f"{field}.deploy"),
        "value": _number(raw["value"], f"{field}.value"),
        "threshold": _number(raw["threshold"], f"{field}.threshold"),
        "expected_reward": _number(raw["expected_reward"], f"{field}.expected_reward"),
        "algorithm": _string(raw["algorithm"], f"{field}.algorithm"),
    }


def _position(raw: Any, field: str) -> tuple[float, float, float] | None:
    if raw is None:
        return None
    xyz = _list(raw, field, 3)
    out = tuple(_number(v, f"{field}[{k}]") for k, v in enumerate(xyz))
    if not all(math.isfinite(v) for v in out):
        raise _Bad(f"{field} must be finite or null")
    return out  # type: ignore[return-value]


class Journal:
    """The journal file of one mission; `open` recovers what it already holds."""

    def __init__(self, path: Path, handle: Any, lock: int | None = None) -> None:
        self.path = path
        self._handle = handle
        self._lock = lock

    @classmethod
    def open(
        cls, path: str | os.PathLike[str], fingerprint: str, config: dict[str, Any], carriers: int
    ) -> tuple[Journal, list[StageEntry | AnnouncedEntry], list[str]]:
        """Lock, open (or create) the journal at `path`; return it, the recovered records (decided
        stages and announcements, in file order) and notes.

        Notes are one-line remarks for the log (e.g. a torn last line that was dropped).
        """
        path = Path(path)
        try:
            exists = check_file(path, "journal") is not None
        except FileError as exc:
            raise MissionError(f"journal: {exc}") from None
        if not exists and path.parent and not path.parent.exists():
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise MissionError(f"journal: cannot create {path.parent}: {exc.strerror}") from None
        lock = _lock(path)
        try:
            return cls._open_locked(path, lock, fingerprint, config, carriers)
        except BaseException:
            os.close(lock)
            raise

    @classmethod
    def _open_locked(
        cls, path: Path, lock: int, fingerprint: str, config: dict[str, Any], carriers: int
    ) -> tuple[Journal, list[StageEntry | AnnouncedEntry], list[str]]:
        notes: list[str] = []
        entries: list[StageEntry | AnnouncedEntry] = []
        stages = 0
        version = VERSION
        try:
            data = read_bytes(path, "journal", MAX_JOURNAL_BYTES) if path.exists() else b""
        except FileError as exc:
            raise MissionError(f"journal: {exc}") from None
        good_end = 0
        header_seen = False
        pos = 0
        line_no = 0
        while pos < len(data):
            end = data.find(b"\n", pos)
            line_no += 1
            where = f"journal: line {line_no} of {path}"
            if end < 0:  # no newline: killed while writing this line, so it was never published
                raw = data[pos:]
                if header_seen:
                    notes.append(f"journal: dropped a torn last line ({len(raw)} bytes) of {path}")
                elif _HEADER_PREFIX.startswith(raw) or raw.startswith(_HEADER_PREFIX):
                    notes.append(f"journal: replaced a torn header ({len(raw)} bytes) of {path}")
                else:  # never cut a file that is not (yet) ours
                    raise MissionError(f"{where} is not a journal header")
                break
            raw = data[pos:end]
            try:
                record = load_json(raw.decode("utf-8"), where)
            except (FileError, UnicodeDecodeError):
                raise MissionError(f"{where} is damaged (not JSON)") from None
            if not isinstance(record, dict):
                raise MissionError(f"{where} is damaged (not a JSON object)")
            pos = end + 1
            kind = record.get("kind")
            try:
                if not header_seen:
                    if kind != "header":
                        raise MissionError(f"journal: {path} does not start with a header line")
                    version = cls._header(record, fingerprint, path)
                    header_seen = True
                elif kind == "stage":
                    entries.append(cls._entry(record, stages, carriers, where))
                    stages += 1
                elif kind == "announced" and version >= 3:
                    entries.append(cls._announced(record, stages))
                elif kind == "resume":
                    _integer(record.get("stage"), "stage")
                else:
                    raise _Bad(f"unknown kind {brief(kind)}")
            except _Bad as exc:
                raise MissionError(f"{where} is damaged ({exc})") from None
            good_end = pos
        try:
            if good_end < len(data):
                with open(path, "r+b") as fh:  # cut the torn tail so appends start on a fresh line
                    fh.truncate(good_end)
                    fh.flush()
                    os.fsync(fh.fileno())
            handle = open(path, "ab")
        except OSError as exc:
            raise MissionError(f"journal: cannot write {path}: {exc.strerror}") from None
        journal = cls(path, handle, lock)
        if not header_seen:
            journal._append(
                {"kind": "header", "version": VERSION, "fingerprint": fingerprint, "config": config}
            )
            _fsync_dir(path.parent)
        elif entries:
            journal._append({"kind": "resume", "stage": stages, "pid": os.getpid()})
        return journal, entries, notes

    @staticmethod
    def _header(record: dict[str, Any], fingerprint: str, path: Path) -> int:
        version = record.get("version")
        if isinstance(version, bool) or version not in READABLE_VERSIONS:
            readable = ", ".join(map(str, READABLE_VERSIONS))
            raise MissionError(
                f"journal: {path} has format version {brief(version)} (this planner reads {readable}); "
                "use a new journal path"
            )
        if record.get("fingerprint") != fingerprint:
            raise MissionError(
                f"journal: {path} belongs to another configuration (fingerprint "
                f"{brief(record.get('fingerprint'))} != {fingerprint}); use a new journal path"
            )
        return int(version)

    @staticmethod
    def _announced(record: dict[str, Any], stages: int) -> AnnouncedEntry:
        _keys(record, _ANNOUNCED_KEYS + (("overrides",) if "overrides" in record else ()), "announced record")
        carrier = _string(record["carrier_id"], "carrier_id")
        raw = record["facts"]
        if not isinstance(raw, list) or not raw:
            raise _Bad(f"facts must be a non-empty list, got {brief(raw)}")
        facts = []
        for i, f in enumerate(raw):
            if not isinstance(f, dict):
                raise _Bad(f"facts[{i}] must be an object, got {brief(f)}")
            _keys(f, _FACT_KEYS, f"facts[{i}]")
            stage = _integer(f["stage"], f"facts[{i}].stage")
            if stage < 0:
                raise _Bad(f"facts[{i}].stage must be >= 0, got {stage}")
            facts.append(
                Fact(
                    stage,
                    _boolean(f["deploy"], f"facts[{i}].deploy"),
                    _boolean(f["local"], f"facts[{i}].local"),
                    _number(f["value"], f"facts[{i}].value"),
                )
            )
        back = record["returned"]
        if not isinstance(back, list):
            raise _Bad(f"returned must be a list, got {brief(back)}")
        returned = tuple(_integer(k, f"returned[{i}]") for i, k in enumerate(back))
        if any(not 0 <= k < stages for k in returned):
            raise _Bad("returned names a stage that is not a decided one")
        overrides: tuple[int, ...] = ()
        if "overrides" in record:
            raw = record["overrides"]
            if not isinstance(raw, list):
                raise _Bad(f"overrides must be a list, got {brief(raw)}")
            overrides = tuple(_integer(k, f"overrides[{i}]") for i, k in enumerate(raw))
            if any(k not in {f.stage for f in facts} or k >= stages for k in overrides):
                raise _Bad("overrides names a stage that is not a decided one among its facts")
        return AnnouncedEntry(carrier, tuple(facts), returned, overrides)

    @staticmethod
    def _entry(record: dict[str, Any], expected: int, carriers: int, where: str) -> StageEntry:
        keys = ("kind", "stage", "commands", "valid", "positions")
        keys += tuple(k for k in ("returned", "ended") if k in record)
        _keys(record, keys, "stage record")
        stage = _integer(record["stage"], "stage")
        commands = tuple(
            _command(c, f"commands[{i}]")
            for i, c in enumerate(_list(record["commands"], "commands", carriers))
        )
        valid = tuple(
            _boolean(v, f"valid[{i}]") for i, v in enumerate(_list(record["valid"], "valid", carriers))
        )
        positions = tuple(
            _position(p, f"positions[{i}]")
            for i, p in enumerate(_list(record["positions"], "positions", carriers))
        )
        returned: tuple[tuple[int, ...], ...] = ()
        if "returned" in record:
            returned = tuple(
                tuple(_integer(k, f"returned[{i}][]") for k in _list(r, f"returned[{i}]", len(r or [])))
                for i, r in enumerate(_list(record["returned"], "returned", carriers))
            )
        ended: tuple[bool, ...] = ()
        if "ended" in record:
            ended = tuple(
                _boolean(v, f"ended[{i}]") for i, v in enumerate(_list(record["ended"], "ended", carriers))
            )
        if stage != expected:
            raise MissionError(f"{where}: stage {stage} out of order (expected {expected})")
        if any(k >= stage or k < 0 for r in returned for k in r):
            raise MissionError(f"{where}: 'returned' names a stage that is not an earlier one")
        return StageEntry(stage, commands, valid, positions, returned, ended)

    def append_stage(
        self,
        stage: int,
        commands: list[dict[str, Any]],
        valid: list[bool],
        positions: list[tuple[float, float, float] | None],
        returned: list[list[int]] | None = None,
        ended: list[bool] | None = None,
    ) -> None:
        """Write one decided stage and fsync it (call before publishing its commands).

        `returned`: per carrier, the earlier stages whose deployment the carrier's reported count
        showed did not happen (written only when there are any).
        """
        record: dict[str, Any] = {
            "kind": "stage",
            "stage": stage,
            "commands": commands,
            "valid": valid,
            "positions": positions,
        }
        if returned and any(returned):
            record["returned"] = returned
        if ended is not None and any(ended):
            record["ended"] = ended
        self._append(record)

    def append_announced(
        self, carrier_id: str, facts: list[Fact], returned: list[int], overrides: list[int] | None = None
    ) -> None:
        """Write one carrier announcement's new facts and fsync it (call before applying them);
        `overrides` (written only when there are any): the stages whose issued command they contradict."""
        record: dict[str, Any] = {
            "kind": "announced",
            "carrier_id": carrier_id,
            "facts": [
                {"stage": f.stage, "deploy": f.deploy, "local": f.local, "value": f.value} for f in facts
            ],
            "returned": list(returned),
        }
        if overrides:
            record["overrides"] = list(overrides)
        self._append(record)

    def _append(self, record: dict[str, Any]) -> None:
        line = json.dumps(_clean(record), separators=(",", ":"), allow_nan=False) + "\n"
        try:
            self._handle.write(line.encode("utf-8"))
            self._handle.flush()
            os.fsync(self._handle.fileno())
        except OSError as exc:
            raise MissionError(f"journal: cannot write {self.path}: {exc.strerror}") from None

    def close(self) -> None:
        """Close the file (everything written is already on disk) and release the lock."""
        try:
            self._handle.close()
        except OSError:
            pass
        if self._lock is not None:
            os.close(self._lock)
            self._lock = None


def lock_path(path: Path) -> Path:
    """The lock file next to a journal: ``<journal>.lock``."""
    return path.with_name(path.name + ".lock")


def _lock(path: Path) -> int:
    """An exclusive lock on `lock_path(path)` holding our pid; MissionError naming the holder."""
    lpath = lock_path(path)
    try:
        fd = os.open(lpath, os.O_RDWR | os.O_CREAT | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0), 0o644)
    except OSError as exc:
        raise MissionError(f"journal: cannot create the lock file {lpath}: {exc.strerror}") from None
    try:
        if not os.path.isfile(lpath) or not _regular(fd):
            raise MissionError(f"journal: lock file {lpath} is not a regular file")
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
            holder = text if text.isdigit() else "unknown"
            raise MissionError(
                f"journal: {path} is in use by another planner (pid {holder}, lock {lpath})"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    except BaseException:
        os.close(fd)
        raise
    return fd


def _regular(fd: int) -> bool:
    import stat

    return stat.S_ISREG(os.fstat(fd).st_mode)


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory or ".", os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def rotate(path: str | Path) -> Path | None:
    """Keep a finished mission's journal: rename `path` to ``<path>.<k>`` (the first unused k >= 1)
    so the next mission starts a new file; None when there is no journal file. Never overwrites."""
    path = Path(path)
    if not path.exists():
        return None
    k = 1
    while True:
        target = path.with_name(f"{path.name}.{k}")
        try:
            os.link(path, target)  # fails if target exists: no race can overwrite a kept journal
        except FileExistsError:
            k += 1
            continue
        except OSError as exc:
            raise MissionError(f"journal: cannot keep {path} as {target}: {exc.strerror}") from None
        os.unlink(path)
        _fsync_dir(path.parent)
        return target
