"""Frontier definition and the knowledge map on small hand-built grids with known answers."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from marsupial_deploy_ros.subt.errors import SubtError
from marsupial_deploy_ros.subt.frontiers import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    FrontierRule,
    KnowledgeMap,
    frontier_mask,
)


def brute_frontier(state: np.ndarray) -> np.ndarray:
    """Independent definition: free and some 6-neighbour unknown or off the grid."""
    out = np.zeros(state.shape, dtype=bool)
    for idx in itertools.product(*(range(s) for s in state.shape)):
        if state[idx] != FREE:
            continue
        for axis, d in itertools.product(range(3), (-1, 1)):
            n = list(idx)
            n[axis] += d
            if not 0 <= n[axis] < state.shape[axis] or state[tuple(n)] == UNKNOWN:
                out[idx] = True
                break
    return out


def test_frontier_known_cube():
    # 5x5x5 all free except one unknown cell in the middle: its 6 face neighbours are frontiers,
    # plus every free cell on the grid's boundary (beyond the map is unknown).
    state = np.full((5, 5, 5), FREE, dtype=np.uint8)
    state[2, 2, 2] = UNKNOWN
    mask = frontier_mask(state)
    inner = mask[1:4, 1:4, 1:4]
    expected_inner = np.zeros((3, 3, 3), dtype=bool)
    for axis, d in itertools.product(range(3), (-1, 1)):
        n = [1, 1, 1]
        n[axis] += d
        expected_inner[tuple(n)] = True
    assert np.array_equal(inner, expected_inner)
    assert mask.sum() == 6 + (125 - 27)  # all 98 boundary cells are free with an off-grid neighbour


def test_occupied_and_diagonal_neighbours_do_not_make_frontiers():
    state = np.full((3, 3, 3), FREE, dtype=np.uint8)
    state[0, 0, 0] = UNKNOWN  # only diagonal to the centre
    state[1, 1, 0] = OCCUPIED
    mask = frontier_mask(np.pad(state, 1, constant_values=OCCUPIED))[1:-1, 1:-1, 1:-1]
    assert not mask[1, 1, 1]  # centre: neighbours free/occupied only
    assert mask[1, 0, 0] and mask[0, 1, 0] and mask[0, 0, 1]  # face neighbours of the unknown cell
    assert mask.sum() == 3


def test_frontier_matches_brute_force_on_random_grids():
    rng = np.random.default_rng(3)
    for _ in range(20):
        state = rng.choice([UNKNOWN, FREE, OCCUPIED], size=(4, 5, 3), p=[0.3, 0.5, 0.2]).astype(np.uint8)
        assert np.array_equal(frontier_mask(state), brute_frontier(state))


def _map_with_state(state: np.ndarray, resolution: float = 1.0) -> KnowledgeMap:
    km = KnowledgeMap(np.zeros(3), resolution, state.shape)
    km._free[:-1] = (state == FREE).ravel()
    km._hit[:-1] = (state == OCCUPIED).ravel()
    return km


def test_value_counts_only_above_or_below_the_robot_and_within_radius():
    # 21 x 21 x 9 unit cells, all free, surrounded by occupied so only planted holes make frontiers.
    state = np.full((21, 21, 9), FREE, dtype=np.uint8)
    state[0, :, :] = state[-1, :, :] = OCCUPIED
    state[:, 0, :] = state[:, -1, :] = OCCUPIED
    state[:, :, 0] = state[:, :, -1] = OCCUPIED
    robot = np.array([10.5, 10.5, 3.5])  # centre of cell (10, 10, 3)
    state[10, 10, 6] = UNKNOWN  # 3 m above: its 5 free face neighbours (one is above at z=7)
    state[14, 10, 3] = UNKNOWN  # level with the robot: frontiers at the same height are ignored
    km = _map_with_state(state)
    # hole above: (9,10,6),(11,10,6),(10,9,6),(10,11,6) at dz=+3, (10,10,5) dz=+2, (10,10,7) dz=+4 -> 6;
    # side hole: of its neighbours only (14,10,2) (dz=-1 < -0.1) counts; (14,10,4) has dz=+1, not > 1 -> 1
    assert km.value(robot) == 7
    state2 = state.copy()
    state2[10, 10, 6] = FREE
    assert _map_with_state(state2).value(robot) == 1
    # radius: a 2 m radius keeps the hole 3 m above out of reach
    assert km.value(robot, FrontierRule(radius=2.5)) == 1  # only (10,10,5) at distance 2
    # stricter 'above' drops the cells 2 and 3 m above
    assert (
        km.value(robot, FrontierRule(above=3.5)) == 1 + 1
    )  # (10,10,7) at dz=4 and the one below the side hole


def test_integrate_marks_ray_cells_free_and_return_cell_occupied():
    km = KnowledgeMap(np.zeros(3), 1.0, (10, 3, 3))
    km.integrate(np.array([0.5, 1.5, 1.5]), np.array([[7.5, 1.5, 1.5]]))
    state = km.state()
    assert state[7, 1, 1] == OCCUPIED
    assert np.all(state[0:7, 1, 1] == FREE)
    assert np.all(state[8:, 1, 1] == UNKNOWN)
    assert (state == FREE).sum() == 7 and (state == OCCUPIED).sum() == 1
    # occupied wins: a later ray passing through the hit cell does not free it
    km.integrate(np.array([0.5, 1.5, 1.5]), np.array([[9.5, 1.5, 1.5]]))
    state = km.state()
    assert state[7, 1, 1] == OCCUPIED and state[8, 1, 1] == FREE and state[9, 1, 1] == OCCUPIED


def test_points_outside_the_map_are_ignored():
    km = KnowledgeMap(np.zeros(3), 1.0, (4, 4, 4))
    km.integrate(np.array([0.5, 0.5, 0.5]), np.array([[20.0, 0.5, 0.5]]))
    state = km.state()
    assert (state == OCCUPIED).sum() == 0
    assert np.all(state[:, 0, 0] == FREE)


def test_rule_validation():
    with pytest.raises(SubtError, match=r"frontier\.radius"):
        FrontierRule(radius=0)
    with pytest.raises(SubtError, match="resolution"):
        KnowledgeMap(np.zeros(3), 0.0, (2, 2, 2))
