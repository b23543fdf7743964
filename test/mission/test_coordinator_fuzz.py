"""Hypothesis: any stream of points and clock ticks keeps the coordinator's promises."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mission_helpers import make_config

from marsupial_deploy_ros.mission.coordinator import Coordinator, PointIn

CARRIERS = ("c0", "c1", "c2")
PASSENGERS = (1, 2, 2)
STAGES = 6

values = st.one_of(
    st.integers(0, 12).map(float),
    st.sampled_from([math.nan, math.inf, -math.inf, -1.0, 0.0, 1e300]),
    st.floats(allow_nan=True, allow_infinity=True),
)
events = st.one_of(
    st.tuples(
        st.just("point"),
        st.sampled_from([*CARRIERS, *CARRIERS, "", "ghost"]),
        st.integers(-1, STAGES + 1),
        st.booleans(),
        values,
        st.one_of(st.none(), st.integers(0, 3)),
    ),
    st.tuples(st.just("tick"), st.floats(0.0, 3.0)),
)


@settings(
    max_examples=200,
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)
@given(stream=st.lists(events, max_size=80), algorithm=st.sampled_from(["ssap", "random", "rollout_ssap"]))
def test_any_stream_keeps_payload_validity_and_idempotence(stream, algorithm) -> None:
    coord = Coordinator(make_config(algorithm=algorithm, stage_timeout=1.0, seed=2))
    now = 0.0
    first: dict[tuple[str, int], object] = {}
    accepted_valid: dict[tuple[str, int], bool] = {}
    for event in stream:
        if event[0] == "tick":
            now += event[1]
            out = coord.on_tick(now)
        else:
            _, cid, stage, valid, value, remaining = event
            key = (cid, stage)
            malformed = valid and not (math.isfinite(value) and value >= 0)  # ignored, takes no slot
            if (
                cid in CARRIERS
                and 0 <= stage < STAGES
                and key not in accepted_valid
                and stage >= coord.stage
                and not malformed
            ):
                accepted_valid[key] = bool(valid)
            out = coord.on_point(PointIn(cid, stage, valid, value, (0.0, 0.0, 0.0), remaining), now)
        for cmd in out:
            key = (cmd.carrier_id, cmd.stage)
            if key in first:
                assert cmd == first[key]  # a command, once decided, never changes
            first[key] = cmd
            if cmd.deploy:  # only at a point that arrived valid with a usable value
                assert accepted_valid.get(key), (key, cmd)
                assert math.isfinite(cmd.value) and cmd.value >= 0
        dep = coord.deployments
        assert np.all(dep.sum(axis=1) <= np.array(PASSENGERS))
        assert np.all(coord.remaining >= 0)
        for r in coord.drain_reports():
            assert r.level in ("info", "warning", "error") and r.field and "\n" not in r.line()
    # every decided stage produced one command per carrier
    for j in range(coord.stage):
        assert all((c, j) in first for c in CARRIERS)
