"""A seeded junk flood through the Coordinator: every real point decided, every passenger deployed,
bounded reports and bounded memory for rejected points."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
from mission_helpers import make_config

from marsupial_deploy_ros.mission.coordinator import Coordinator, PointIn

REPORT_BURST = 10  # documented: at most 10 reports per carrier and field in any second


def junk(rng: np.random.Generator, carriers: tuple[str, ...], stages: int, decided: int) -> PointIn:
    cid = carriers[int(rng.integers(len(carriers)))]
    kind = int(rng.integers(7))
    if kind == 0:
        return PointIn(f"intruder{int(rng.integers(10**9))}", 0, True, 1.0)
    if kind == 1:
        return PointIn(cid, int(rng.integers(stages, 2**32)), True, 1.0)  # distinct stages, out of range
    if kind == 2:
        return PointIn(cid, -int(rng.integers(1, 2**31)), True, 1.0)
    if kind == 3:  # a malformed point for any stage of the mission: must not take a real point's place
        return PointIn(cid, int(rng.integers(stages)), True, [math.nan, -1.0, math.inf][int(rng.integers(3))])
    if kind == 4 and decided > 0:  # a point for an already decided stage: its command is sent again
        return PointIn(cid, int(rng.integers(decided)), False, 0.0)
    if kind == 5:
        return PointIn(cid, int(rng.integers(stages)), "yes", 1.0)  # type: ignore[arg-type]
    return PointIn("", int(rng.integers(stages)), True, 1.0)


def test_junk_interleaved_with_real_points_loses_none() -> None:
    rng = np.random.default_rng(7)
    cfg = make_config(carrier_ids=["c0", "c1", "c2"], passengers=[2, 2, 2], num_stages=12, stage_timeout=1e6)
    coord = Coordinator(cfg)
    values = rng.poisson(4.0, size=(3, 12)).astype(float)
    decided: dict[tuple[str, int], object] = {}
    now = 0.0
    for j in range(12):
        for c, cid in enumerate(coord.carriers):
            for _ in range(int(rng.integers(200, 600))):
                now += 1e-4
                for cmd in coord.on_point(junk(rng, coord.carriers, 12, coord.stage), now):
                    decided.setdefault((cmd.carrier_id, cmd.stage), cmd)
                coord.on_tick(now)
            for cmd in coord.on_point(PointIn(cid, j, True, float(values[c, j])), now):
                decided.setdefault((cmd.carrier_id, cmd.stage), cmd)
    assert coord.finished and len(decided) == 36
    for (cid, j), cmd in decided.items():  # each stage decided on the real value, not counted invalid
        assert cmd.value == values[coord.carriers.index(cid), j]
    assert coord.counters["timeouts"] == 0
    np.testing.assert_array_equal(coord.remaining, 0)  # every passenger deployed
    reports = coord.drain_reports()
    # a flood costs counters, not log lines: at most REPORT_BURST per (carrier, field) per second
    assert len(reports) <= REPORT_BURST * 4 * 6 * 2 + 100, len(reports)
    assert coord.counters["reports_suppressed"] > 0


def test_the_report_limit_is_the_documented_one() -> None:
    from marsupial_deploy_ros.mission import coordinator

    assert (coordinator.REPORT_BURST, coordinator.REPORT_PERIOD) == (REPORT_BURST, 1.0)


def test_memory_for_rejected_points_is_bounded() -> None:
    rng = np.random.default_rng(3)
    coord = Coordinator(make_config(num_stages=10))

    def flood(n: int) -> None:
        for _ in range(n):
            coord.on_point(junk(rng, coord.carriers, 10, coord.stage), 0.0)
        coord.drain_reports()

    flood(2_000)  # warm up
    tracemalloc.start()
    try:
        flood(20_000)
        first, _ = tracemalloc.get_traced_memory()
        flood(100_000)
        second, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # 100,000 more junk points (most with distinct stages) may not grow memory: 380 bytes each would be 38 MB
    assert second - first < 200_000, (first, second)
