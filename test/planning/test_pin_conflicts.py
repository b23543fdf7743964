"""Conflicts pinned at the edges the rewards depend on: id and index carriers, scenario ids, stage
forms, positions in blocks and in 2-D, the size limit, and rewards against plain loops."""

from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest
from pin_helpers import BIG, message, mission_reward

from marsupial_deploy_ros.planning import conflicts as conflicts_module
from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError, brief


def test_ids_only_reads_integers_as_carrier_names():
    ids = ["1", "0"]
    cf = Conflicts.from_overlaps([[[1, 0], [0, 2]]], ids, 3, ids_only=True)
    # "1" is carrier index 0, "0" is index 1
    assert cf.overlaps == (frozenset({(0, 0), (1, 2)}),)
    as_index = Conflicts.from_overlaps([[[1, 0], [0, 2]]], ids, 3)
    assert as_index.overlaps == (frozenset({(1, 0), (0, 2)}),)
    with pytest.raises(PlanningError, match=r"^overlaps\[0\]\[0\]: unknown carrier '5'"):
        Conflicts.from_overlaps([[[5, 0]]], ids, 3, ids_only=True)


def test_integer_count_carriers_floats_as_stages_and_single_points():
    cf = Conflicts.from_overlaps([[[0, 1.0], [1, np.int64(2)]], [[1, 0]]], 2, 3)
    assert cf.carriers == 2 and cf.stages == 3
    assert cf.adjacency[cf.point_index(0, 1), cf.point_index(1, 2)]
    assert cf.adjacency.sum() == 2  # the one-point overlap conflicts with nothing
    assert cf.overlaps[1] == frozenset({(1, 0)})
    with pytest.raises(PlanningError, match=r"^overlaps\[0\]\[0\]: carrier index 2 out of range 0\.\.1$"):
        Conflicts.from_overlaps([[[2, 0]]], 2, 3)
    with pytest.raises(PlanningError, match=r"^overlaps\[0\]\[1\]: carrier index 5 out of range 0\.\.4$"):
        Conflicts.from_overlaps([[[0, 0], [5, 0]]], 5, 3)
    with pytest.raises(PlanningError, match=r"^overlaps\[0\]\[0\]: carrier must be an id string, got True"):
        Conflicts.from_overlaps([[[True, 0]]], 2, 3)
    with pytest.raises(PlanningError, match=r"^overlaps\[0\]\[0\]: stage must be an integer, got True"):
        Conflicts.from_overlaps([[[0, True]]], 2, 3)
    with pytest.raises(PlanningError, match=r"^scenario\.overlaps: must be a list"):
        Conflicts.from_overlaps(5, 2, 3, field="scenario.overlaps")


def test_same_carrier_points_of_one_overlap_conflict():
    cf = Conflicts.from_overlaps([[[0, 0], [0, 2]]], 1, 3)
    deployed = np.array([[True, False, True]])
    assert cf.reward(np.array([[4.0, 0.0, 6.0]]), deployed) == pytest.approx(5.0)
    np.testing.assert_array_equal(cf.neighbours(0, 0), [[0, 2]])
    assert cf.neighbours(0, 1).shape == (0, 2)


def test_point_limit(monkeypatch):
    monkeypatch.setattr(conflicts_module, "MAX_POINTS", 6)
    assert Conflicts.none(2, 3).adjacency.shape == (6, 6)  # 6 points: the limit is allowed
    Conflicts.from_overlaps([], 2, 3)
    limit = r"^stages: 2 carriers x 4 stages = 8 decision points \(limit 6\)$"
    with pytest.raises(PlanningError, match=limit):
        Conflicts.none(2, 4)
    with pytest.raises(PlanningError, match=r"decision points"):
        Conflicts.from_overlaps([], 7, 1)
    with pytest.raises(PlanningError, match=r"decision points"):
        Conflicts.from_positions(np.zeros((7, 1, 2)), 1.0)


def pairwise(pos, radius, valid):
    c_count, n = pos.shape[:2]
    adj = np.zeros((c_count * n, c_count * n), dtype=bool)
    flat = pos.reshape(c_count * n, -1)
    ok = np.isfinite(flat).all(axis=1) & valid.reshape(-1)
    idx = np.flatnonzero(ok)
    dist = np.sqrt(((flat[idx, None, :] - flat[None, idx, :]) ** 2).sum(axis=2))
    owner = idx // n
    adj[np.ix_(idx, idx)] = (dist <= radius) & (owner[:, None] != owner[None, :])
    return adj


def test_positions_in_several_row_blocks_match_a_pairwise_loop():
    # 3 x 900 points, ~2430 valid: the distance matrix is built in two row blocks (4e6 // 2430 rows).
    n = 900
    rng = np.random.default_rng(0)
    pos = np.cumsum(rng.normal(0.0, 1.0, (3, n, 2)), axis=1)
    pos[1, 5] = np.nan
    valid = rng.random((3, n)) < 0.9
    assert np.isfinite(pos).all(axis=2)[valid].sum() > 2000
    cf = Conflicts.from_positions(pos, 1.5, valid)
    want = pairwise(pos, 1.5, valid)
    np.testing.assert_array_equal(cf.adjacency, want)
    pairs = {frozenset({(int(a // n), int(a % n)), (int(b // n), int(b % n))}) for a, b in np.argwhere(want)}
    assert set(cf.overlaps) == pairs and len(cf.overlaps) == len(pairs)


def test_radius_boundary_zero_radius_and_three_dimensions():
    pos = np.zeros((2, 2, 3))
    pos[1, 0] = (0.0, 3.0, 4.0)  # 5 m from (0, 0) and from c0's stage-1 point
    pos[1, 1] = (0.0, 0.0, 0.0)  # same place as c0's points
    cf = Conflicts.from_positions(pos, 5.0)
    assert cf.adjacency[0 * 2 + 0, 1 * 2 + 0] and cf.adjacency[1 * 2 + 0, 0 * 2 + 1]
    zero = Conflicts.from_positions(pos, 0)
    assert zero.adjacency.sum() == 4  # only the coincident pairs (c0 s0 / s1 with c1 s1)
    assert not zero.adjacency[0, 2]
    with pytest.raises(PlanningError, match=r"^radius_m: must be a number, got '1'$"):
        Conflicts.from_positions(pos, "1", field="radius_m")
    with pytest.raises(PlanningError, match=r"^conflict_radius: must be a finite number >= 0, got inf$"):
        Conflicts.from_positions(pos, float("inf"))


def test_batch_rewards_equal_plain_loops():
    rng = np.random.default_rng(3)
    overlaps = [[[int(c), int(rng.integers(5))] for c in rng.choice(3, 2, replace=False)] for _ in range(5)]
    cf = Conflicts.from_overlaps(overlaps, 3, 5)
    values = rng.integers(0, 9, (6, 3, 5)).astype(float)
    deployed = rng.random((6, 3, 5)) < 0.4
    values[~deployed] = np.nan  # values where nothing deployed do not count
    got = cf.reward_batch(values, deployed)
    for b in range(6):
        want = mission_reward(np.nan_to_num(values[b]), deployed[b], cf.adjacency)
        assert got[b] == pytest.approx(want)
        assert cf.reward(values[b], deployed[b]) == pytest.approx(want)
        k = cf.penalty_count(deployed[b])
        for c, j in zip(*np.nonzero(deployed[b]), strict=True):
            p = c * 5 + j
            assert k[c, j] == sum(deployed[b].reshape(-1)[q] for q in np.flatnonzero(cf.adjacency[p]))
    assert cf.penalty_count(deployed).shape == (6, 3, 5)


def test_stage_beyond_the_end_is_refused():
    with pytest.raises(PlanningError, match=r"^overlaps\[0\]\[1\]: stage 5 out of range 0\.\.2$"):
        Conflicts.from_overlaps([[[0, 0], [1, 5]]], 2, 3)


def test_conflicts_are_frozen_values_compared_by_identity():
    cf = Conflicts.none(2, 3)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cf.carriers = 3  # type: ignore[misc]
    same = Conflicts.none(2, 3)
    assert cf == cf and cf != same  # caches key on the object, never on array contents
    assert len({cf, same}) == 2
    assert Conflicts(np.zeros((0, 0), dtype=bool), ()).carriers == 0


def test_adjacency_is_checked_and_stored_as_bool():
    cf = Conflicts(np.eye(4, dtype=int)[::-1], (), 2, 2)
    assert cf.adjacency.dtype == bool
    with pytest.raises(PlanningError, match=r"^conflicts\.adjacency: must be square, got shape \(4, 2\)$"):
        Conflicts(np.zeros((4, 2), dtype=bool), (), 2, 2)
    with pytest.raises(PlanningError, match=r"must be square"):
        Conflicts(np.zeros(4, dtype=bool), (), 2, 2)
    # more than two axes is not square either, even with the first two equal to the points
    with pytest.raises(PlanningError, match=r"^conflicts\.adjacency: must be square, got shape \(4, 4, 1\)$"):
        Conflicts(np.zeros((4, 4, 1), dtype=bool), (), 2, 2)


def test_a_position_coordinate_is_a_finite_number_within_range():
    from marsupial_deploy_ros.planning.conflicts import check_coordinate

    for value, want in ((3, 3.0), (-2.5, -2.5), (np.int32(7), 7.0), (np.float32(0.5), 0.5), (1e12, 1e12)):
        got = check_coordinate(value, "positions.a[0]")
        assert got == want and type(got) is float
    for value in (True, "1", None, [1.0]):
        with pytest.raises(PlanningError, match=r"^positions\.a\[0\]: must be a finite number, got "):
            check_coordinate(value, "positions.a[0]")
    for value in (float("nan"), float("inf"), -1.0001e12):
        with pytest.raises(PlanningError, match=r"^pos\[0\]: must be a finite number within \+-1e\+12"):
            check_coordinate(value, "pos[0]")


def test_positions_beyond_the_coordinate_limit_are_refused():
    from marsupial_deploy_ros.planning.conflicts import MAX_COORDINATE

    pos = np.zeros((2, 3, 2))
    pos[1, 2, 0] = -2 * MAX_COORDINATE
    with pytest.raises(PlanningError, match=r"^positions: point \(1, 2\) lies beyond \+-1e\+12 m"):
        Conflicts.from_positions(pos, 1.0)
    pos[1, 2, 0] = 1e12 + 1  # the documented limit is 1e12 m
    with pytest.raises(PlanningError, match=r"^positions: point \(1, 2\) lies beyond"):
        Conflicts.from_positions(pos, 1.0)
    pos[1, 2, 0] = MAX_COORDINATE  # on the limit: accepted
    pos[0, 1, 1] = np.nan  # a point without a position takes part in no overlap
    conflicts = Conflicts.from_positions(pos, 1.0)
    assert conflicts.adjacency[0 * 3 + 0, 1 * 3 + 0] and not conflicts.adjacency[0 * 3 + 1].any()


def test_radius_limit_and_usable_positions_at_their_edges():
    from marsupial_deploy_ros.planning.conflicts import (
        MAX_COORDINATE,
        MAX_RADIUS,
        check_radius,
        usable_position,
    )

    assert check_radius(MAX_RADIUS) == MAX_RADIUS and check_radius(0) == 0.0
    message = r"^radius: must be a finite number <= 1e\+12 \(metres\), got 1\.1e\+12$"
    with pytest.raises(PlanningError, match=message):
        check_radius(1.1e12, "radius")
    with pytest.raises(PlanningError, match=r"^conflict_radius: must be a finite number >= 0, got -1\.0$"):
        check_radius(-1)
    assert usable_position([0.0, -1.0, MAX_COORDINATE]) and usable_position((np.float32(1), 2, 3))
    for bad in (
        [0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0],
        [0.0, np.nan, 0.0],
        [np.inf, 0.0, 0.0],
        [0.0, 0.0, -MAX_COORDINATE * (1 + 1e-9)],
        [0.0, "x", 0.0],
        [0.0, None, 0.0],
        [10**400, 0.0, 0.0],
        None,
        5.0,
    ):
        assert usable_position(bad) is False, bad


def test_of_several_points_beyond_the_limit_the_first_in_carrier_stage_order_is_named():
    from marsupial_deploy_ros.planning.conflicts import MAX_COORDINATE

    pos = np.zeros((2, 3, 3))
    pos[0, 2, 1] = 3 * MAX_COORDINATE
    pos[1, 0, 2] = -3 * MAX_COORDINATE
    with pytest.raises(PlanningError, match=r"^positions: point \(0, 2\) lies beyond \+-1e\+12 m"):
        Conflicts.from_positions(pos, 1.0)


@pytest.mark.parametrize("shape", [(2, 3), (2, 3, 3, 1), (2, 3, 2, 2), (2, 3, 1), (2, 3, 4), (6,)])
def test_positions_of_any_other_shape_than_c_n_2_or_3_are_refused(shape):
    # a 4-D array whose third axis has 2 or 3 entries is refused too, not read as extra coordinates
    message = rf"^positions: must have shape \(C, N, 3\), got {re.escape(str(shape))}$"
    with pytest.raises(PlanningError, match=message):
        Conflicts.from_positions(np.zeros(shape), 1.0)


def test_the_point_limit_is_20000_decision_points():
    # the documented size: 20,000 points (C * N) are accepted, one more is refused
    from marsupial_deploy_ros.planning.conflicts import check_points

    check_points(2, 10_000)
    check_points(1, 20_000)
    limit = r"^stages: 1 carriers x 20001 stages = 20001 decision points \(limit 20000\)$"
    with pytest.raises(PlanningError, match=limit):
        check_points(1, 20_001)
    # the field the caller's input names, and a huge count quoted (never 401 digits, never a failure
    # to write an integer beyond the interpreter's digit limit)
    limit = r"^num_stages: 3 carriers x 10000 stages = 30000 decision points \(limit 20000\)$"
    with pytest.raises(PlanningError, match=limit):
        check_points(3, 10_000, "num_stages")
    for huge in (10**400, 10**5000):
        with pytest.raises(PlanningError) as err:
            check_points(2, huge, "num_stages")
        stages, _, tail = str(err.value).partition(" carriers x ")[2].partition(" stages = ")
        assert str(err.value).startswith("num_stages: 2 carriers x ")
        assert stages == brief(huge) and tail == f"{brief(2 * huge)} decision points (limit 20000)"
        assert len(str(err.value)) < 200


def test_an_empty_conflict_structure_has_no_carriers_and_no_stages():
    cf = Conflicts(np.zeros((0, 0), dtype=bool), ())
    assert (cf.carriers, cf.stages) == (0, 0) and not cf.any


def test_a_huge_stage_count_is_quoted_briefly():
    from marsupial_deploy_ros.planning.conflicts import MAX_POINTS, check_points

    text = message(check_points, 2, 10**80)
    assert text == f"stages: 2 carriers x {BIG} stages = 2{BIG[1:]} decision points (limit {MAX_POINTS})"
