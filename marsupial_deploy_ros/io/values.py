"""Values to fit a prior to, read from a list, a CSV column, a YAML/JSON file or a rosbag2 recording.

Sources: a sequence of numbers; ``file.csv[:column]`` (or ``column=``); a YAML/JSON file holding a
list of numbers, ``values: [...]`` or a scenario's ``observations``; a recording (.mcap/.db3 or a
rosbag2 directory) of DecisionPoint messages, whose valid points' values count.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from marsupial_deploy_ros.io.bags import read_decision_points
from marsupial_deploy_ros.io.files import brief, read_structured, read_text
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.fitting import check_values
from marsupial_deploy_ros.planning.scenario import scenario_from_dict

RECORDING_SUFFIXES = (".mcap", ".db3")


def _split_column(source: str) -> tuple[str, str | None]:
    """``file.csv:column`` -> (file.csv, column) unless the whole string is an existing path."""
    if Path(source).exists() or ":" not in source:
        return source, None
    path, _, column = source.rpartition(":")
    return path, column or None


def values_from_csv(path: str | Path, column: str | None = None) -> np.ndarray:
    """Numbers of one CSV column (by header name or 0-based index); empty, nan and null cells are skipped.

    Without a column the file must have a single column (with or without a header).
    """
    p = Path(path)
    text = read_text(p, "values file")
    try:
        rows = [r for r in csv.reader(io.StringIO(text, newline="")) if any(cell.strip() for cell in r)]
    except csv.Error as exc:
        raise PlanningError(f"{p}: not a CSV file ({brief(str(exc), 80)})") from None
    if not rows:
        raise PlanningError(f"{p}: empty CSV file") from None

    def is_number(text: str) -> bool:
        try:
            float(text)
        except ValueError:
            return False
        return True

    header = None if all(is_number(c) or not c.strip() for c in rows[0]) else [c.strip() for c in rows[0]]
    body = rows[1:] if header is not None else rows
    if column is None:
        width = max(len(r) for r in rows)
        if width != 1:
            names = ", ".join(header) if header else f"0..{width - 1}"
            raise PlanningError(f"{p}: has {width} columns; choose one with --column ({names})") from None
        idx = 0
    elif header is not None and column in header:
        idx = header.index(column)
    elif column.isdigit():
        idx = int(column)
    else:
        known = ", ".join(header) if header else "no header"
        raise PlanningError(f"{p}:{column}: no such column ({known})") from None
    out: list[float] = []
    for line, row in enumerate(body, start=2 if header is not None else 1):
        cell = row[idx].strip() if idx < len(row) else ""
        if cell == "" or cell.lower() in ("nan", "null", "none"):
            continue
        try:
            out.append(float(cell))
        except ValueError:
            raise PlanningError(f"{p}:{column or idx} line {line}: not a number: {brief(cell)}") from None
    return np.asarray(out)


def values_from_recording(path: str | Path) -> np.ndarray:
    """Values of the valid DecisionPoint records of a rosbag2 recording (io.bags.read_decision_points)."""
    records = read_decision_points(str(path))
    return np.asarray([r.value for r in records if r.valid and math.isfinite(r.value)], dtype=np.float64)


def _values_from_structured(path: Path) -> np.ndarray:
    data = read_structured(path)
    if isinstance(data, dict) and "observations" in data:
        sc = scenario_from_dict(data, source=str(path))
        vals = np.concatenate([t[~np.isnan(t)] for t in sc.trials or []]) if sc.trials else np.empty(0)
        return vals
    if isinstance(data, dict) and "values" in data:
        data = data["values"]
    return check_values(data, f"{path}")


def load_values(source: Any, column: str | None = None) -> np.ndarray:
    """Values to fit from a list, ``file.csv[:column]``, a YAML/JSON file, or a recording (.mcap/.db3 or a
    rosbag2 directory)."""
    if not isinstance(source, str | Path):
        return check_values(source)
    text = str(source)
    path_text, col = _split_column(text)
    column = column or col
    p = Path(path_text)
    if not p.exists():
        raise PlanningError(f"{p}: no such file") from None
    if p.is_dir() or p.suffix.lower() in RECORDING_SUFFIXES:
        if column is not None:
            raise PlanningError(f"{p}: a recording has no columns (drop --column)") from None
        values = values_from_recording(p)
    elif p.suffix.lower() in (".yaml", ".yml", ".json"):
        if column is not None:
            raise PlanningError(f"{p}: a YAML/JSON file has no columns (drop --column)") from None
        values = _values_from_structured(p)
    else:
        values = values_from_csv(p, column)
    if values.size == 0:
        raise PlanningError(f"{text}: no valid values found") from None
    return values
