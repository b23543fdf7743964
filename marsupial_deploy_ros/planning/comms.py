"""A seeded communication model between carriers: per-link message loss, delay and blackouts.

A carrier broadcasts one message after deciding each stage. The message carrier a sends after stage s
reaches carrier b when deciding stage ``s + 1 + delay`` unless it is lost: with probability ``loss``,
or because it was sent or falls due during a blackout of the link. Each (sender, receiver) link has
the mission-wide ``Link`` unless a ``LinkOverride`` names the pair. ``Comms.arrivals`` draws the whole
mission's fate of every message at once from one seed, so the same seed gives the same drop sequence
whatever the planner does.

Text form (``evaluate --comms``): ``loss=0.5,delay=1,blackout=3-5`` (``blackout`` may repeat; stages
inclusive). Mapping form (a scenario's ``comms`` field) adds per-pair overrides::

    comms: {loss: 0.25, delay: 1, blackouts: [[3, 5]],
            links: [{between: [r1, r3], loss: 1.0}]}
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from marsupial_deploy_ros.planning.errors import PlanningError, brief, carrier_index

# Largest accepted delay, in stages.
MAX_DELAY = 1_000_000
# A message that never arrives.
NEVER = np.iinfo(np.int64).max


@dataclass(frozen=True)
class Link:
    """One direction of a carrier pair: loss probability, delay in stages, blackout stage intervals."""

    loss: float = 0.0
    delay: int = 0
    blackouts: tuple[tuple[int, int], ...] = ()

    def __post_init__(self) -> None:
        check_link(self.loss, self.delay, self.blackouts, "comms")

    def blacked_out(self, stages: np.ndarray) -> np.ndarray:
        """Boolean mask of ``stages`` that fall inside a blackout interval (inclusive)."""
        out = np.zeros(np.shape(stages), dtype=bool)
        for lo, hi in self.blackouts:
            out |= (stages >= lo) & (stages <= hi)
        return out


@dataclass(frozen=True)
class LinkOverride:
    """The link between two carriers (by id), both directions."""

    between: tuple[str, str]
    link: Link

    def __post_init__(self) -> None:
        check_between(self.between, "comms.links.between")


@dataclass(frozen=True)
class Comms:
    """The communication model of a mission: the default link and per-pair overrides."""

    default: Link = field(default_factory=Link)
    links: tuple[LinkOverride, ...] = ()

    @property
    def perfect(self) -> bool:
        """True when every message arrives at the next stage."""
        return self.default == Link() and all(o.link == Link() for o in self.links)

    def link(self, carriers: Sequence[str], a: int, b: int) -> Link:
        """The link from carrier index a to carrier index b."""
        pair = {carriers[a], carriers[b]}
        for o in reversed(self.links):
            if set(o.between) == pair:
                return o.link
        return self.default

    def arrivals(self, carriers: Sequence[str], stages: int, seed: int) -> np.ndarray:
        """(N, C, C) int64: ``[s, a, b]`` = the stage at which b first may use a's stage-s message.

        ``NEVER`` for a lost message and on the diagonal. One uniform draw per message from ``seed``.
        """
        ids = [str(c) for c in carriers]
        for o in self.links:
            for cid in o.between:
                carrier_index(cid, ids, "comms.links")
        C, N = len(ids), int(stages)
        u = np.random.default_rng(seed).random((N, C, C))
        sent = np.arange(N)
        out = np.full((N, C, C), NEVER, dtype=np.int64)
        for a in range(C):
            for b in range(C):
                if a == b:
                    continue
                lk = self.link(ids, a, b)
                due = sent + 1 + lk.delay
                lost = (u[:, a, b] < lk.loss) | lk.blacked_out(sent) | lk.blacked_out(due)
                out[:, a, b] = np.where(lost, NEVER, due)
        return out


def check_link(loss: Any, delay: Any, blackouts: Any, where: str) -> None:
    """Ranges of a link's fields; one-line PlanningError naming the field."""
    if isinstance(loss, bool) or not isinstance(loss, int | float) or not math.isfinite(float(loss)):
        raise PlanningError(f"{where}.loss: must be a number in [0, 1], got {brief(loss)}") from None
    if not 0.0 <= float(loss) <= 1.0:
        raise PlanningError(f"{where}.loss: must be in [0, 1], got {loss}") from None
    if isinstance(delay, bool) or not isinstance(delay, int) or not 0 <= delay <= MAX_DELAY:
        raise PlanningError(
            f"{where}.delay: must be an integer number of stages in 0..{MAX_DELAY}, got {brief(delay)}"
        ) from None
    for i, iv in enumerate(blackouts):
        ok = (
            isinstance(iv, tuple)
            and len(iv) == 2
            and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in iv)
        )
        if not ok or iv[0] > iv[1]:
            raise PlanningError(
                f"{where}.blackouts[{i}]: must be [first, last] stages, 0 <= first <= last, got {brief(iv)}"
            ) from None


def check_between(pair: Any, where: str) -> tuple[str, str]:
    """The two different carrier ids an override names (an override of one carrier with itself would
    never apply); one-line PlanningError naming the field."""
    if isinstance(pair, str | bytes) or not isinstance(pair, Sequence) or len(pair) != 2:
        raise PlanningError(f"{where}: must be two carrier ids, got {brief(pair)}") from None
    a, b = (str(v) for v in pair)
    if a == b:
        raise PlanningError(f"{where}: must name two different carriers, got {brief(a)} twice") from None
    return a, b


def _int(value: Any, where: str) -> int:
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, str):
        try:
            return int(value.strip())
        except ValueError:
            raise PlanningError(f"{where}: must be an integer, got {brief(value)}") from None
    if isinstance(value, bool) or not isinstance(value, int):
        raise PlanningError(f"{where}: must be an integer, got {brief(value)}") from None
    return value


def _float(value: Any, where: str) -> float:
    if isinstance(value, str):
        try:
            return float(value.strip())
        except ValueError:
            raise PlanningError(f"{where}: must be a number, got {brief(value)}") from None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise PlanningError(f"{where}: must be a number, got {brief(value)}") from None
    return float(value)


def _interval(value: Any, where: str) -> tuple[int, int]:
    if isinstance(value, str):
        parts = value.split("-")
        if len(parts) != 2:
            raise PlanningError(f"{where}: must be FIRST-LAST stages, got {brief(value)}") from None
        return _int(parts[0], where), _int(parts[1], where)
    if isinstance(value, str | bytes | Mapping) or not isinstance(value, Sequence) or len(value) != 2:
        raise PlanningError(f"{where}: must be [first, last] stages, got {brief(value)}") from None
    return _int(value[0], where), _int(value[1], where)


def _link(data: Mapping, where: str, extra: tuple[str, ...] = ()) -> Link:
    known = ("loss", "delay", "blackouts", *extra)
    for key in data:
        if key not in known:
            raise PlanningError(f"{where}.{key}: unknown comms field (fields: {', '.join(known)})") from None
    raw = data.get("blackouts") or []
    if isinstance(raw, str | bytes | Mapping) or not isinstance(raw, Sequence):
        raise PlanningError(f"{where}.blackouts: must be a list of [first, last] stages") from None
    blackouts = tuple(_interval(iv, f"{where}.blackouts[{i}]") for i, iv in enumerate(raw))
    loss = _float(data.get("loss", 0.0), f"{where}.loss")
    delay = _int(data.get("delay", 0), f"{where}.delay")
    check_link(loss, delay, blackouts, where)
    return Link(loss, delay, blackouts)


def comms_from_dict(data: Any, where: str = "comms") -> Comms:
    """The mapping form (a scenario's ``comms`` field) as a Comms; one-line errors naming the field."""
    if not isinstance(data, Mapping):
        raise PlanningError(f"{where}: must be a mapping (loss, delay, blackouts, links)") from None
    default = _link(data, where, ("links",))
    links_raw = data.get("links") or []
    if isinstance(links_raw, str | bytes | Mapping) or not isinstance(links_raw, Sequence):
        raise PlanningError(f"{where}.links: must be a list of {{between: [a, b], ...}}") from None
    links = []
    for i, item in enumerate(links_raw):
        at = f"{where}.links[{i}]"
        if not isinstance(item, Mapping):
            raise PlanningError(f"{at}: must be a mapping with between: [a, b]") from None
        a, b = check_between(item.get("between"), f"{at}.between")
        rest = {k: v for k, v in item.items() if k != "between"}
        links.append(LinkOverride((a, b), _link(rest, at)))
    return Comms(default, tuple(links))


def parse_comms(text: str, where: str = "--comms") -> Comms:
    """The text form ``loss=0.5,delay=1,blackout=3-5`` as a Comms; one-line errors naming the key."""
    data: dict[str, Any] = {"blackouts": []}
    for item in (t.strip() for t in str(text).split(",")):
        if not item:
            continue
        if "=" not in item:
            raise PlanningError(f"{where}: {brief(item)} must be key=value (loss, delay, blackout)") from None
        key, value = (v.strip() for v in item.split("=", 1))
        if key == "blackout":
            data["blackouts"].append(value)
        elif key in ("loss", "delay"):
            if key in data:
                raise PlanningError(f"{where}: {key} given twice") from None
            data[key] = value
        else:
            raise PlanningError(f"{where}: unknown key {brief(key)} (keys: loss, delay, blackout)") from None
    return comms_from_dict(data, where)


def comms_to_dict(comms: Comms) -> dict:
    """The mapping form of ``comms`` (inverse of ``comms_from_dict``)."""

    def one(lk: Link) -> dict:
        return {"loss": lk.loss, "delay": lk.delay, "blackouts": [list(iv) for iv in lk.blackouts]}

    out = one(comms.default)
    if comms.links:
        out["links"] = [{"between": list(o.between), **one(o.link)} for o in comms.links]
    return out
