"""Append-only, fsync'd journal of the commands the planner published; recovery after a restart.

Format: JSON lines (UTF-8, one object per line, non-finite floats written as null).

* line 1 ``{"kind": "header", "version": 1, "fingerprint": ..., "config": {...}}`` ties the file to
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
* ``{"kind": "resume", "stage": j}`` marks a restart (informative).

Recovery reads the stages back in order; a torn last line (the planner was killed while writing)
is dropped and cut off the file, since its commands were never published. Any other damage is a
MissionError: the planner refuses to guess what it has deployed.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from marsupial_deploy_ros.mission.errors import MissionError

VERSION = 1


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


def _clean(value: Any) -> Any:
    """JSON-safe copy: non-finite floats -> None, tuples -> lists, numpy scalars -> Python."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if hasattr(value, "item") and not isinstance(value, int | float):
        value = value.item()  # numpy scalar
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return value


def _float(value: Any) -> float:
    return float("nan") if value is None else float(value)


class Journal:
    """The journal file of one mission; `open` recovers what it already holds."""

    def __init__(self, path: Path, handle: Any) -> None:
        self.path = path
        self._handle = handle

    @classmethod
    def open(
        cls, path: str | os.PathLike[str], fingerprint: str, config: dict[str, Any], carriers: int
    ) -> tuple[Journal, list[StageEntry], list[str]]:
        """Open (or create) the journal at `path`; return it, the recovered stages and notes.

        Notes are one-line remarks for the log (e.g. a torn last line that was dropped).
        """
        path = Path(path)
        notes: list[str] = []
        entries: list[StageEntry] = []
        if path.is_dir():
            raise MissionError(f"journal: {path} is a directory")
        try:
            data = path.read_bytes() if path.exists() else b""
        except OSError as exc:
            raise MissionError(f"journal: cannot read {path}: {exc.strerror}") from None
        good_end = 0
        header_seen = False
        pos = 0
        line_no = 0
        while pos < len(data):
            end = data.find(b"\n", pos)
            line_no += 1
            last = end < 0 or end == len(data) - 1
            raw = data[pos:] if end < 0 else data[pos:end]
            try:
                record = json.loads(raw.decode("utf-8"))
                if not isinstance(record, dict):
                    raise ValueError("not an object")
                if end < 0:
                    raise ValueError("no newline")  # an unterminated line is torn, whatever it parses to
            except (ValueError, UnicodeDecodeError):
                if last and header_seen:  # never cut a file that is not (yet) ours
                    notes.append(f"journal: dropped a torn last line ({len(raw)} bytes) of {path}")
                    break
                raise MissionError(
                    f"journal: line {line_no} of {path} is damaged (not a JSON object)"
                ) from None
            pos = len(data) if end < 0 else end + 1
            kind = record.get("kind")
            if not header_seen:
                if kind != "header":
                    raise MissionError(f"journal: {path} does not start with a header line")
                if record.get("fingerprint") != fingerprint:
                    raise MissionError(
                        f"journal: {path} belongs to another configuration (fingerprint "
                        f"{record.get('fingerprint')} != {fingerprint}); use a new journal path"
                    )
                header_seen = True
            elif kind == "stage":
                entries.append(cls._entry(record, len(entries), carriers, path, line_no))
            elif kind == "resume":
                pass
            else:
                raise MissionError(f"journal: line {line_no} of {path} has unknown kind {kind!r}")
            good_end = pos
        try:
            if good_end < len(data):
                with open(path, "r+b") as fh:  # cut the torn tail so appends start on a fresh line
                    fh.truncate(good_end)
                    fh.flush()
                    os.fsync(fh.fileno())
            new = not header_seen
            if new and path.parent and not path.parent.exists():
                path.parent.mkdir(parents=True, exist_ok=True)
            handle = open(path, "ab")
        except OSError as exc:
            raise MissionError(f"journal: cannot write {path}: {exc.strerror}") from None
        journal = cls(path, handle)
        if new:
            journal._append(
                {"kind": "header", "version": VERSION, "fingerprint": fingerprint, "config": config}
            )
            _fsync_dir(path.parent)
        elif entries:
            journal._append({"kind": "resume", "stage": len(entries)})
        return journal, entries, notes

    @staticmethod
    def _entry(record: dict[str, Any], expected: int, carriers: int, path: Path, line_no: int) -> StageEntry:
        where = f"journal: line {line_no} of {path}"
        try:
            stage = int(record["stage"])
            commands = tuple(dict(c) for c in record["commands"])
            valid = tuple(bool(v) for v in record["valid"])
            positions = tuple(
                None if p is None else (_float(p[0]), _float(p[1]), _float(p[2])) for p in record["positions"]
            )
            returned = tuple(tuple(int(k) for k in r) for r in record.get("returned", ()))
            ended = tuple(bool(v) for v in record.get("ended", ()))
            for c in commands:
                c["stage"] = int(c["stage"])
                c["deploy"] = bool(c["deploy"])
                for key in ("value", "threshold", "expected_reward"):
                    c[key] = _float(c.get(key))
                c["carrier_id"] = str(c["carrier_id"])
                c["algorithm"] = str(c.get("algorithm", ""))
        except (KeyError, TypeError, ValueError, IndexError):
            raise MissionError(f"{where}: malformed stage record") from None
        if stage != expected:
            raise MissionError(f"{where}: stage {stage} out of order (expected {expected})")
        if not (len(commands) == len(valid) == len(positions) == carriers):
            raise MissionError(f"{where}: {len(commands)} commands for {carriers} carriers")
        if returned and len(returned) != carriers:
            raise MissionError(f"{where}: 'returned' lists {len(returned)} carriers, not {carriers}")
        if any(k >= stage or k < 0 for r in returned for k in r):
            raise MissionError(f"{where}: 'returned' names a stage that is not an earlier one")
        if len(ended) not in (0, carriers):
            raise MissionError(f"{where}: 'ended' lists {len(ended)} carriers, not {carriers}")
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

    def _append(self, record: dict[str, Any]) -> None:
        line = json.dumps(_clean(record), separators=(",", ":"), allow_nan=False) + "\n"
        try:
            self._handle.write(line.encode("utf-8"))
            self._handle.flush()
            os.fsync(self._handle.fileno())
        except OSError as exc:
            raise MissionError(f"journal: cannot write {self.path}: {exc.strerror}") from None

    def close(self) -> None:
        """Close the file (everything written is already on disk)."""
        try:
            self._handle.close()
        except OSError:
            pass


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
