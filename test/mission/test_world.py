"""The 2D Poisson world (mission.world): counts in a disk, values Poisson(lam), determinism."""

from __future__ import annotations

import numpy as np

from marsupial_deploy_ros.mission.world import PoissonWorld, carrier_paths, simulate_mission


def test_world_counts_features_in_disk():
    world = PoissonWorld(np.array([[0.0, 0.0], [0.9, 0.0], [1.1, 0.0], [0.0, -1.0]]), 1.0)
    assert world.count((0.0, 0.0, 5.0)) == 3
    assert world.count((2.0, 0.0)) == 1  # only (1.1, 0) is within 1 m


def test_values_are_poisson_lam():
    lam = 4.0
    values = np.concatenate([simulate_mission(3, 10, lam, seed).values.ravel() for seed in range(150)])
    se = np.sqrt(lam / values.size)
    assert abs(values.mean() - lam) < 5 * se
    assert abs(values.var() - lam) < 0.6  # Poisson: variance = mean


def test_deterministic_and_forced_invalid():
    inv = np.zeros((2, 6), dtype=bool)
    inv[1, :2] = True
    a = simulate_mission(2, 6, 3.0, 9, invalid=inv)
    b = simulate_mission(2, 6, 3.0, 9, invalid=inv)
    np.testing.assert_array_equal(a.values, b.values)
    assert not a.valid[1, :2].any() and np.isnan(a.values[1, :2]).all()
    paths = carrier_paths(2, 6, np.random.default_rng(0), step=2.5)
    steps = np.linalg.norm(np.diff(paths[:, :, :2], axis=1), axis=2)
    np.testing.assert_allclose(steps, 2.5)
