"""Fit a prior to recorded decision-point values (thesis Sec. 3.3.3: Poisson, CMP by MSE, histogram).

Values come from a list, a CSV column (``file.csv:column`` or ``column=``), a YAML/JSON file (a list
of numbers, ``values: [...]``, or a scenario's ``observations``), or a rosbag2 recording of
DecisionPoint messages (the values of the valid points).
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from scipy import optimize, special

from marsupial_deploy_ros.io.files import brief, read_text
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.priors import (
    CMP,
    CMP_EXACT_MODE,
    Histogram,
    Poisson,
    cmp_log_normaliser,
    prior_from_spec,
)

FIT_FAMILIES = ("poisson", "cmp", "histogram")
CMP_METHODS = ("mse", "mle")
# Search box of the CMP fit: lam in [1e-6, 1e3], nu in [1e-2, 5] (and mode lam^(1/nu) <= CMP_EXACT_MODE).
LOG_LAM_BOUNDS = (math.log(1e-6), math.log(1e3))
LOG_NU_BOUNDS = (math.log(1e-2), math.log(5.0))


def _check_values(values: Any, field: str = "values", integer: bool = False) -> np.ndarray:
    if isinstance(values, str | bytes) or not isinstance(values, Sequence | np.ndarray):
        raise PlanningError(f"{field}: must be a list of numbers, got {type(values).__name__}") from None
    arr = np.empty(len(values))
    for i, v in enumerate(values):
        if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
            raise PlanningError(f"{field}[{i}]: must be a number, got {brief(v)}") from None
        x = float(v)
        if not math.isfinite(x):
            raise PlanningError(f"{field}[{i}]: must be finite, got {x}") from None
        if x < 0:
            raise PlanningError(f"{field}[{i}]: must be >= 0, got {v}") from None
        if integer and not x.is_integer():
            raise PlanningError(
                f"{field}[{i}]: Poisson/CMP fits need integer counts, got {v} (use --family histogram)"
            ) from None
        arr[i] = x
    if arr.size == 0:
        raise PlanningError(f"{field}: no values to fit") from None
    return arr


def fit_poisson(values: Sequence[float]) -> Poisson:
    """Maximum-likelihood Poisson: lam = the sample mean."""
    x = _check_values(values, integer=True)
    lam = float(x.mean())
    if lam <= 0:
        raise PlanningError("values: all zero; a Poisson prior needs lam > 0") from None
    return prior_from_spec({"family": "poisson", "lam": lam})  # type: ignore[return-value]


def fit_histogram(values: Sequence[float]) -> Histogram:
    """The empirical distribution of the values (the thesis's SSAP-Hist prior)."""
    x = _check_values(values)
    return prior_from_spec({"family": "histogram", "values": x.tolist()})  # type: ignore[return-value]


def _cmp_logpmf(x: np.ndarray, log_lam: float, nu: float) -> np.ndarray:
    lam = math.exp(log_lam)
    return x * log_lam - nu * special.gammaln(x + 1.0) - cmp_log_normaliser(lam, nu)


def _feasible(theta: np.ndarray) -> bool:
    log_lam, log_nu = float(theta[0]), float(theta[1])
    return (
        LOG_LAM_BOUNDS[0] <= log_lam <= LOG_LAM_BOUNDS[1]
        and LOG_NU_BOUNDS[0] <= log_nu <= LOG_NU_BOUNDS[1]
        and log_lam / math.exp(log_nu) <= math.log(CMP_EXACT_MODE)
    )


def _start(x: np.ndarray) -> np.ndarray:
    """Moment-based start: mean ~ lam^(1/nu) - (nu-1)/(2nu), var ~ lam^(1/nu)/nu."""
    mean, var = float(x.mean()), float(x.var())
    nu = min(5.0, max(0.05, mean / var)) if var > 0 else 5.0
    base = max(mean + (nu - 1) / (2 * nu), 1e-3)
    log_lam = min(max(nu * math.log(base), LOG_LAM_BOUNDS[0]), LOG_LAM_BOUNDS[1])
    return np.array([log_lam, math.log(nu)])


def fit_cmp(values: Sequence[float], method: str = "mse") -> CMP:
    """CMP(lam, nu) fitted by ``mse`` (mean-squared error between the CMP pmf and the histogram on
    0..max(values), the thesis's method) or ``mle`` (maximum likelihood)."""
    if method not in CMP_METHODS:
        raise PlanningError(f"method: must be one of {', '.join(CMP_METHODS)}, got {brief(method)}") from None
    x = _check_values(values, integer=True)
    if float(x.max()) == 0:
        raise PlanningError("values: all zero; a CMP prior needs lam > 0") from None
    grid = np.arange(0, int(x.max()) + 1, dtype=np.float64)
    freq = np.bincount(x.astype(np.int64), minlength=grid.size) / x.size
    counts = np.bincount(x.astype(np.int64), minlength=grid.size).astype(np.float64)
    seen = counts > 0

    def objective(theta: np.ndarray) -> float:
        if not _feasible(theta):
            return 1e30
        log_lam, nu = float(theta[0]), math.exp(float(theta[1]))
        if method == "mse":
            pmf = np.exp(_cmp_logpmf(grid, log_lam, nu))
            return float(np.mean((pmf - freq) ** 2))
        lp = _cmp_logpmf(grid[seen], log_lam, nu)
        return float(-np.dot(counts[seen], lp) / x.size)

    starts = [_start(x), np.array([math.log(max(float(x.mean()), 1e-3)), 0.0])]
    best: tuple[float, np.ndarray] | None = None
    scale = 1e6 if method == "mse" else 1.0  # keep Nelder-Mead's tolerances meaningful
    for s0 in starts:
        s0 = np.array([np.clip(s0[0], *LOG_LAM_BOUNDS), np.clip(s0[1], *LOG_NU_BOUNDS)])
        if not _feasible(s0):
            continue
        res = optimize.minimize(
            lambda t: objective(t) * scale,
            s0,
            method="Nelder-Mead",
            options={"xatol": 1e-7, "fatol": 1e-12, "maxiter": 4000},
        )
        val = objective(res.x)
        if best is None or val < best[0]:
            best = (val, res.x)
    if best is None or best[0] >= 1e30:
        raise PlanningError("values: the CMP fit found no feasible parameters") from None
    lam, nu = math.exp(float(best[1][0])), math.exp(float(best[1][1]))
    return prior_from_spec({"family": "cmp", "lam": lam, "nu": nu})  # type: ignore[return-value]


def fit_prior(values: Sequence[float], family: str, method: str = "mse"):
    """Dispatch to fit_poisson / fit_cmp / fit_histogram by family name."""
    if family == "poisson":
        return fit_poisson(values)
    if family == "cmp":
        return fit_cmp(values, method)
    if family == "histogram":
        return fit_histogram(values)
    raise PlanningError(f"family: must be one of {', '.join(FIT_FAMILIES)}, got {brief(family)}") from None


# -- value sources ------------------------------------------------------------------------------------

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
    from marsupial_deploy_ros.io.bags import read_decision_points

    records = read_decision_points(str(path))
    return np.asarray([r.value for r in records if r.valid and math.isfinite(r.value)], dtype=np.float64)


def _values_from_structured(path: Path) -> np.ndarray:
    from marsupial_deploy_ros.io.files import read_structured
    from marsupial_deploy_ros.planning.scenario import scenario_from_dict

    data = read_structured(path)
    if isinstance(data, dict) and "observations" in data:
        sc = scenario_from_dict(data, source=str(path))
        vals = np.concatenate([t[~np.isnan(t)] for t in sc.trials or []]) if sc.trials else np.empty(0)
        return vals
    if isinstance(data, dict) and "values" in data:
        data = data["values"]
    return _check_values(data, f"{path}")


def load_values(source: Any, column: str | None = None) -> np.ndarray:
    """Values to fit from a list, ``file.csv[:column]``, a YAML/JSON file, or a recording (.mcap/.db3 or a
    rosbag2 directory)."""
    if not isinstance(source, str | Path):
        return _check_values(source)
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
        values = _values_from_structured(p)
    else:
        values = values_from_csv(p, column)
    if values.size == 0:
        raise PlanningError(f"{text}: no valid values found") from None
    return values
