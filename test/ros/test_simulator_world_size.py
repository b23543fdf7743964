"""carrier_simulator: a world too large to draw (a mistyped lam, step or sensing_radius) is one line
naming the parameters, exit 2 (numpy's "lam value too large" or an OverflowError before)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from child_runs import run_in_child

from marsupial_deploy_ros.mission.world import MAX_FEATURES, PoissonWorld, simulate_mission


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"lam": 1e30}, "the world would hold about 4.63e+30 features"),
        ({"lam": 4.0, "step": 1e30}, "the world would hold about"),
        ({"lam": 4.0, "sensing_radius": 1e200}, "the world's feature count overflows"),
        ({"lam": 4.0, "sensing_radius": 1e-200}, "the world's feature count overflows"),
        ({"lam": 4.0, "step": 1.7e308}, "the world's feature count overflows"),
    ],
)
def test_a_world_beyond_the_feature_limit_is_refused(kwargs, message):
    with pytest.raises(ValueError) as err:
        simulate_mission(1, 3, seed=0, **kwargs)
    assert str(err.value).startswith(message) and f"(at most {MAX_FEATURES:g}" in str(err.value)


def test_a_large_world_within_the_limit_is_drawn():
    # a box of area pi r^2 holds lam features on average: 1e5 of them, within MAX_FEATURES
    rng = np.random.default_rng(0)
    r = 1.0
    side = math.sqrt(math.pi) * r  # box area pi r^2: mean = lam
    world = PoissonWorld.sample(rng, np.zeros(2), np.full(2, side), 1e5, r)
    assert 0.9e5 < len(world.features) < 1.1e5


def test_the_node_names_the_parameters():
    base = ["carrier_simulator", "--ros-args", "-p", "carrier_ids:=[a]", "-p", "passengers:=[1]"]
    runs = [[*base, "-p", "step:=1e30"], [*base, "-p", "sensing_radius:=1e200"]]
    for run in run_in_child(runs, "marsupial_deploy_ros.nodes.console:carrier_simulator", timeout=30):
        assert run is not None and run.returncode == 2, run
        lines = run.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in run.stderr, run.stderr
        assert lines[0].startswith(
            "carrier_simulator: error: parameters 'lam', 'sensing_radius', 'step', 'num_stages': the world"
        ), lines[0]
