"""Conflicts: adjacency from overlaps / positions and the x / (1 + k) reward, against direct loops."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError

CARRIERS = ["r1", "r2", "r3"]


def direct_reward(overlaps, values, deployed):
    """Sum over deployed points of x / (1 + k), k = other deployed points sharing an overlap (a loop)."""
    points = [(c, j) for c, j in zip(*np.nonzero(deployed), strict=True)]
    total = 0.0
    for p in points:
        k = sum(1 for q in points if q != p and any(p in o and q in o for o in overlaps))
        total += values[p] / (1 + k)
    return total


def test_from_overlaps_issue_example():
    cf = Conflicts.from_overlaps([[["r1", 3], ["r2", 7], ["r3", 6]], [["r1", 6], ["r3", 3]]], CARRIERS, 10)
    assert cf.carriers == 3 and cf.stages == 10
    assert cf.adjacency.shape == (30, 30)
    assert not np.any(np.diag(cf.adjacency))
    np.testing.assert_array_equal(cf.adjacency, cf.adjacency.T)
    assert cf.adjacency[cf.point_index(0, 3), cf.point_index(1, 7)]
    assert cf.adjacency[cf.point_index(0, 6), cf.point_index(2, 3)]
    assert not cf.adjacency[cf.point_index(0, 3), cf.point_index(0, 6)]
    assert cf.adjacency.sum() == 2 * 3 + 2
    assert cf.overlaps == (frozenset({(0, 3), (1, 7), (2, 6)}), frozenset({(0, 6), (2, 3)}))
    np.testing.assert_array_equal(cf.neighbours(0, 3), [[1, 7], [2, 6]])
    assert cf.any


def test_thesis_one_over_p_for_a_single_overlap():
    cf = Conflicts.from_overlaps([[[0, 1], [1, 1], [2, 2]]], 3, 4)
    values = np.full((3, 4), 9.0)
    deployed = np.zeros((3, 4), dtype=bool)
    deployed[0, 1] = deployed[1, 1] = deployed[2, 2] = True
    assert cf.reward(values, deployed) == pytest.approx(9.0)  # 3 x 9/3
    deployed[2, 2] = False
    deployed[2, 0] = True
    assert cf.reward(values, deployed) == pytest.approx(9.0 / 2 * 2 + 9.0)
    np.testing.assert_array_equal(cf.penalty_count(deployed)[0], [0, 1, 0, 0])


def test_penalty_counts_points_sharing_any_overlap_once():
    # (0,0) shares two overlaps with (1,0): still one conflicting point.
    cf = Conflicts.from_overlaps([[["a", 0], ["b", 0]], [["a", 0], ["b", 0], ["c", 1]]], ["a", "b", "c"], 2)
    d = np.array([[True, False], [True, False], [False, True]])
    np.testing.assert_array_equal(cf.penalty_count(d), [[2, 0], [2, 0], [0, 2]])
    v = np.array([[6.0, np.nan], [3.0, np.nan], [np.nan, 8.0]])
    assert cf.reward(v, d) == pytest.approx(6 / 3 + 3 / 3 + 8 / 3)


@settings(max_examples=50, deadline=None)
@given(
    data=st.data(),
    n_c=st.integers(1, 4),
    n_s=st.integers(1, 6),
)
def test_reward_matches_direct_loop(data, n_c, n_s):
    point = st.tuples(st.integers(0, n_c - 1), st.integers(0, n_s - 1))
    overlaps = data.draw(st.lists(st.lists(point, min_size=1, max_size=5), max_size=5))
    cf = Conflicts.from_overlaps([[list(p) for p in o] for o in overlaps], n_c, n_s)
    sets = [set(o) for o in overlaps]
    batch = 4
    rng = np.random.default_rng(data.draw(st.integers(0, 10_000)))
    values = rng.integers(0, 10, size=(batch, n_c, n_s)).astype(float)
    deployed = rng.random((batch, n_c, n_s)) < 0.4
    got = cf.reward_batch(values, deployed)
    assert got.shape == (batch,)
    for b in range(batch):
        want = direct_reward(sets, values[b], deployed[b])
        assert got[b] == pytest.approx(want)
        assert cf.reward(values[b], deployed[b]) == pytest.approx(want)
    k = cf.penalty_count(deployed)
    assert k.shape == deployed.shape


def test_from_positions_matches_pairwise_loop():
    rng = np.random.default_rng(2)
    pos = rng.uniform(0, 100, size=(3, 8, 3))
    pos[1, 2] = np.nan
    valid = np.ones((3, 8), dtype=bool)
    valid[2, 5] = False
    radius = 30.0
    cf = Conflicts.from_positions(pos, radius, valid)
    for (c1, j1), (c2, j2) in itertools.product(itertools.product(range(3), range(8)), repeat=2):
        near = (
            c1 != c2
            and valid[c1, j1]
            and valid[c2, j2]
            and np.all(np.isfinite(pos[c1, j1]))
            and np.all(np.isfinite(pos[c2, j2]))
            and np.linalg.norm(pos[c1, j1] - pos[c2, j2]) <= radius
        )
        assert cf.adjacency[c1 * 8 + j1, c2 * 8 + j2] == near
    assert len(cf.overlaps) == cf.adjacency.sum() // 2
    assert all(len(o) == 2 for o in cf.overlaps)


def test_from_positions_same_carrier_never_conflicts_and_radius_inclusive():
    pos = np.zeros((2, 2, 3))
    pos[1, :, 0] = [30.0, 30.0001]
    cf = Conflicts.from_positions(pos, 30.0)
    assert not cf.adjacency[0, 1]  # same carrier, same place
    assert cf.adjacency[0, 2] and not cf.adjacency[0, 3]
    cf2 = Conflicts.from_positions(pos[:, :, :2], 30.0)  # 2-D positions work too
    np.testing.assert_array_equal(cf.adjacency, cf2.adjacency)


def test_none_has_no_penalty():
    cf = Conflicts.none(2, 3)
    d = np.ones((2, 3), dtype=bool)
    assert cf.reward(np.full((2, 3), 2.0), d) == 12.0
    assert not cf.any and cf.overlaps == ()


@pytest.mark.parametrize(
    ("overlaps", "message"),
    [
        ([[["r9", 1]]], r"^overlaps\[0\]\[0\]: unknown carrier 'r9' \(carriers: r1, r2, r3\)$"),
        ([[["r1", 1]], [["r2", 10]]], r"^overlaps\[1\]\[0\]: stage 10 out of range 0\.\.9$"),
        ([[["r1", -1]]], r"^overlaps\[0\]\[0\]: stage -1 out of range"),
        ([[["r1", 1.5]]], r"^overlaps\[0\]\[0\]: stage must be an integer"),
        ([[["r1"]]], r"^overlaps\[0\]\[0\]: must be \[carrier, stage\]"),
        ([["r1", 1]], r"^overlaps\[0\]\[0\]: must be \[carrier, stage\]"),
        ([5], r"^overlaps\[0\]: must be a list of \[carrier, stage\] points"),
        ("r1", r"^overlaps: must be a list of overlaps"),
        ([[[7, 1]]], r"^overlaps\[0\]\[0\]: carrier index 7 out of range"),
        ([[[None, 1]]], r"^overlaps\[0\]\[0\]: carrier must be an id string"),
    ],
)
def test_overlap_errors_name_the_field(overlaps, message):
    with pytest.raises(PlanningError, match=message):
        Conflicts.from_overlaps(overlaps, CARRIERS, 10)


def test_position_errors():
    with pytest.raises(PlanningError, match=r"^positions: must have shape"):
        Conflicts.from_positions(np.zeros((2, 3)), 1.0)
    with pytest.raises(PlanningError, match=r"^conflict_radius: must be a finite number >= 0"):
        Conflicts.from_positions(np.zeros((2, 3, 3)), -1.0)
    with pytest.raises(PlanningError, match=r"^conflicts.adjacency: shape"):
        Conflicts(np.zeros((4, 4), dtype=bool), (), 3, 2)
