"""Random horizons: a carrier's mission may end after any stage (battery, comms, an order to return).

A Horizon gives the per-stage hazard h_j = P(the mission ends after stage j | stage j was reached),
from a constant hazard, a list of per-stage hazards, or a distribution over the number of stages N.
A mission that ends early deploys nothing more; the passengers still aboard are reported, and the
reward counts only what was deployed. SSAP with a random horizon is SSAP with a survival factor
s = 1 - h in the recurrence (``compute_thresholds(..., survival=...)``): with n stages remaining,

    table[n+1, r] = s_{n+1} E[clip(X_n, table[n, r], table[n, r-1])],

because a stage k steps ahead is reached with probability prod(s), which scales its value, and
E[clip(cX, ca, cb)] = c E[clip(X, a, b)]. With every s = 1 (a known N) it is today's recurrence.
The optimal expected value from the first stage is the sum of the unscaled terms (``values[N, R]``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from marsupial_deploy_ros.planning.errors import PlanningError, brief, carrier_index


@dataclass(frozen=True)
class Horizon:
    """Per-stage hazards h_j (j = 0, 1, ...; the last one repeats); h_j = 1 ends the mission surely."""

    hazards: tuple[float, ...] = (0.0,)

    def hazard(self, stage: int) -> float:
        """h at ``stage`` (the last given hazard applies beyond the list)."""
        return self.hazards[min(stage, len(self.hazards) - 1)]

    @property
    def known(self) -> bool:
        """True when the mission surely reaches every scheduled stage (every hazard 0)."""
        return all(h == 0.0 for h in self.hazards)

    def reach(self, stages: int) -> np.ndarray:
        """(stages,) P(stage j is reached); stage 0 always is."""
        h = np.array([self.hazard(j) for j in range(max(stages - 1, 0))], dtype=np.float64)
        return np.concatenate([[1.0], np.cumprod(1.0 - h)])[:stages]

    def survival(self, valid: np.ndarray) -> np.ndarray:
        """(k,) for the k valid stages of a schedule row: P(reach the next valid stage | reached this one)
        (1 for the last valid stage, where it is unused)."""
        idx = np.flatnonzero(np.asarray(valid, dtype=bool))
        out = np.ones(idx.size)
        for i in range(idx.size - 1):
            out[i] = float(np.prod([1.0 - self.hazard(j) for j in range(idx[i], idx[i + 1])]))
        return out

    def sample_last(self, rng: np.random.Generator, stages: int) -> int:
        """The last stage reached in one mission of ``stages`` scheduled stages (stages - 1 = all)."""
        if self.known:
            return stages - 1
        u = rng.random(max(stages - 1, 0))
        h = np.array([self.hazard(j) for j in range(stages - 1)])
        ends = np.flatnonzero(u < h)
        return int(ends[0]) if ends.size else stages - 1

    def to_spec(self) -> float | list[float]:
        """A number for a constant hazard, else the per-stage list."""
        return self.hazards[0] if len(self.hazards) == 1 else list(self.hazards)


KNOWN = Horizon()


def constant(hazard: float) -> Horizon:
    """The same hazard after every stage."""
    return horizon_from_spec(hazard)


def from_distribution(stages: Sequence[int], probs: Sequence[float], field: str = "hazard") -> Horizon:
    """The hazards of a distribution over N: h_j = P(N = j + 1) / P(N >= j + 1)."""
    return horizon_from_spec({"stages": list(stages), "probs": list(probs)}, field)


def _hazard_number(v: Any, field: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
        raise PlanningError(f"{field}: must be a number in [0, 1], got {brief(v)}") from None
    x = float(v)
    if not (0.0 <= x <= 1.0):
        raise PlanningError(f"{field}: must be in [0, 1], got {brief(v)}") from None
    return x


def horizon_from_spec(spec: Any, field: str = "hazard") -> Horizon:
    """A Horizon from a hazard h, a list of per-stage hazards, or {stages: [N...], probs: [...]}."""
    if isinstance(spec, Horizon):
        return spec
    if spec is None:
        return KNOWN
    if isinstance(spec, Mapping):
        if set(spec) != {"stages", "probs"}:
            raise PlanningError(
                f"{field}: a distribution over N is {{stages: [N, ...], probs: [p, ...]}}, got keys "
                f"{brief(sorted(map(str, spec)))}"
            ) from None
        ns, ps = spec["stages"], spec["probs"]
        for key, seq in (("stages", ns), ("probs", ps)):
            if isinstance(seq, str | bytes | Mapping) or not isinstance(seq, Sequence) or not seq:
                raise PlanningError(f"{field}.{key}: must be a non-empty list") from None
        if len(ns) != len(ps):
            raise PlanningError(f"{field}.probs: has {len(ps)} entries but stages has {len(ns)}") from None
        counts: dict[int, float] = {}
        for i, (n, p) in enumerate(zip(ns, ps, strict=True)):
            if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1 or n > 1_000_000:
                raise PlanningError(
                    f"{field}.stages[{i}]: must be an integer in 1..1000000, got {brief(n)}"
                ) from None
            if int(n) in counts:
                raise PlanningError(f"{field}.stages[{i}]: {n} given twice") from None
            counts[int(n)] = _hazard_number(p, f"{field}.probs[{i}]")
        total = sum(counts.values())
        if abs(total - 1.0) > 1e-6:
            raise PlanningError(f"{field}.probs: must sum to 1, got {total:.9g}") from None
        top = max(n for n, p in counts.items() if p > 0)
        pmf = np.array([counts.get(k, 0.0) for k in range(1, top + 1)]) / total
        at_least = np.concatenate([np.cumsum(pmf[::-1])[::-1]])  # P(N >= k), k = 1..top
        with np.errstate(invalid="ignore", divide="ignore"):
            h = np.where(at_least > 0, pmf / at_least, 1.0)
        h = np.clip(h, 0.0, 1.0)
        h[-1] = 1.0
        return Horizon(tuple(float(v) for v in h))
    if isinstance(spec, Sequence) and not isinstance(spec, str | bytes):
        if not spec:
            raise PlanningError(f"{field}: must not be an empty list") from None
        return Horizon(tuple(_hazard_number(v, f"{field}[{i}]") for i, v in enumerate(spec)))
    h = _hazard_number(spec, field)
    if h == 1.0:
        raise PlanningError(
            f"{field}: a constant hazard must be < 1 (the mission would end at once)"
        ) from None
    return Horizon((h,))


def horizons_from_spec(spec: Any, carriers: Sequence[str], field: str = "hazard") -> tuple[Horizon, ...]:
    """One Horizon per carrier from a ``hazard`` spec: one spec for every carrier, or a mapping carrier
    -> spec. A mapping is per carrier unless a key is stages or probs and names no carrier: a
    distribution over N, whose own check names a mistyped or missing key; a carrier a per-carrier
    mapping leaves out has the known horizon, and a key naming no carrier is refused."""
    ids = tuple(str(c) for c in carriers)
    if isinstance(spec, Mapping) and not {"stages", "probs"} - set(ids) & set(map(str, spec)):
        by = {str(k): v for k, v in spec.items()}
        for k in spec:
            carrier_index(k, ids, field)
        return tuple(horizon_from_spec(by.get(c), f"{field}.{c}") for c in ids)
    return (horizon_from_spec(spec, field),) * len(ids)


def parse_hazard(text: str, field: str = "--hazard") -> Horizon:
    """A hazard from its compact text: ``0.05`` or ``0.1;0.1;0.5`` (per stage). The YAML/JSON forms are
    user input, read by ``io.specs.hazard_from_text``."""
    text = text.strip()
    parts = [p for p in text.split(";") if p.strip()]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        raise PlanningError(f"{field}: not a number: {brief(text)}") from None
    if not values or any(math.isnan(v) for v in values):
        raise PlanningError(f"{field}: not a number: {brief(text)}") from None
    return horizon_from_spec(values[0] if len(values) == 1 else values, field)


def sample_alive(
    horizons: Sequence[Horizon], stage: int, stages: int, rng: np.random.Generator, size: int
) -> np.ndarray | None:
    """(C, stages, size) bool: whether each carrier's mission still runs at each stage in each of
    ``size`` sampled futures, given that ``stage`` was reached (True up to it); None when every
    horizon is known (nothing to sample)."""
    if all(h.known for h in horizons):
        return None
    out = np.ones((len(horizons), stages, size), dtype=bool)
    for c, h in enumerate(horizons):
        if h.known:
            continue
        for s in range(stage + 1, stages):
            out[c, s] = out[c, s - 1] & (rng.random(size) >= h.hazard(s - 1))
    return out
