"""Helpers for mission tests (imported by name; test/mission has no __init__.py)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from marsupial_deploy_ros.mission.config import config_from_parameters
from marsupial_deploy_ros.mission.coordinator import CommandOut, Coordinator, PointIn


def make_config(**changes):
    params = {
        "carrier_ids": ["c0", "c1", "c2"],
        "passengers": [1, 2, 2],
        "num_stages": 6,
        "prior": "poisson:lam=4",
        "algorithm": "ssap",
        "stage_timeout": 1.0,
    }
    params.update(changes)
    return config_from_parameters(params)


def point(
    carrier: str, stage: int, value: float, valid: bool = True, remaining=None, position=(0.0, 0.0, 0.0)
):
    return PointIn(carrier, stage, valid, value, position, remaining)


def feed_stage(
    coord: Coordinator, stage: int, values: Sequence[float], now: float = 0.0, skip: Sequence[int] = ()
) -> list[CommandOut]:
    """Send one point per carrier (NaN = invalid) for `stage`; return the commands produced."""
    out: list[CommandOut] = []
    for c, cid in enumerate(coord.carriers):
        if c in skip:
            continue
        x = float(values[c])
        out.extend(coord.on_point(point(cid, stage, 0.0 if np.isnan(x) else x, valid=not np.isnan(x)), now))
    return out


def feed_mission(coord: Coordinator, observations: np.ndarray) -> list[CommandOut]:
    out: list[CommandOut] = []
    for j in range(observations.shape[1]):
        out.extend(feed_stage(coord, j, observations[:, j], now=float(j)))
    return out
