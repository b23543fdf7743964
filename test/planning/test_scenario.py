"""Scenario files: the issue's format, round trip, and one-line errors naming the field."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from marsupial_deploy_ros.io.specs import load_scenario
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.priors import CMP, Normal, Poisson
from marsupial_deploy_ros.planning.scenario import scenario_from_dict, scenario_to_dict

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "config" / "scenarios" / "example.yaml"

BASE = {
    "carriers": ["r1", "r2", "r3"],
    "passengers": 3,
    "stages": 10,
    "prior": {"family": "poisson", "lam": 4.0},
    "overlaps": [[["r1", 3], ["r2", 7], ["r3", 6]], [["r1", 6], ["r3", 3]]],
}


def with_(**changes):
    data = copy.deepcopy(BASE)
    for k, v in changes.items():
        if v is None:
            data.pop(k, None)
        else:
            data[k] = v
    return data


def test_example_scenario_loads():
    sc = load_scenario(EXAMPLE)
    p = sc.problem
    assert sc.name == "example" and sc.source == str(EXAMPLE)
    assert p.carriers == ("r1", "r2", "r3") and p.stages == 10
    np.testing.assert_array_equal(p.passengers, [3, 3, 3])
    assert isinstance(p.priors[0][0], Poisson) and p.priors[0][0].lam == 4.0
    assert p.conflicts.overlaps == (frozenset({(0, 3), (1, 7), (2, 6)}), frozenset({(0, 6), (2, 3)}))
    assert sc.trials is not None and len(sc.trials) == 1
    t = sc.trials[0]
    assert t.shape == (3, 10)
    assert np.isnan(t[1, 0]) and np.isnan(t[2, 8]) and np.isnan(t[2, 9])
    np.testing.assert_array_equal(p.valid, ~np.isnan(t))
    assert t[0, 3] == 7.0


def test_round_trip_yaml_and_json(tmp_path):
    sc = load_scenario(EXAMPLE)
    data = scenario_to_dict(sc)
    for name, dump in (("s.yaml", yaml.safe_dump), ("s.json", json.dumps)):
        path = tmp_path / name
        path.write_text(dump(data))
        again = load_scenario(path)
        assert scenario_to_dict(again) == data
        np.testing.assert_array_equal(again.problem.conflicts.adjacency, sc.problem.conflicts.adjacency)
        np.testing.assert_array_equal(again.trials[0], sc.trials[0])
        np.testing.assert_array_equal(again.problem.valid, sc.problem.valid)


def test_optional_forms():
    data = with_(
        passengers={"r1": 3, "r2": 2, "r3": 1},
        prior={
            "r1": {"family": "cmp", "lam": 3, "nu": 0.7},
            "r2": {"family": "poisson", "lam": 2},
            "r3": [{"family": "normal", "mean": float(j), "std": 1.0} for j in range(10)],
        },
        observations=[
            {c: [1] * 10 for c in ("r1", "r2", "r3")},
            {c: [2] * 10 for c in ("r1", "r2", "r3")},
        ],
        name="multi",
    )
    sc = scenario_from_dict(data)
    np.testing.assert_array_equal(sc.problem.passengers, [3, 2, 1])
    assert isinstance(sc.problem.priors[0][5], CMP)
    assert isinstance(sc.problem.priors[2][4], Normal) and sc.problem.priors[2][4].mean() == 4.0
    assert not sc.problem.is_stationary
    assert len(sc.trials) == 2 and sc.trials[1][0, 0] == 2.0
    again = scenario_from_dict(scenario_to_dict(sc))
    assert scenario_to_dict(again) == scenario_to_dict(sc)


def test_no_observations_and_valid_schedule():
    valid = {c: [True] * 10 for c in ("r1", "r2", "r3")}
    valid["r2"][0] = False
    sc = scenario_from_dict(with_(valid=valid, overlaps=None))
    assert sc.trials is None and not sc.problem.conflicts.any
    assert not sc.problem.valid[1, 0] and sc.problem.valid.sum() == 29
    assert scenario_to_dict(sc)["valid"] == valid


def test_conflict_radius_with_positions():
    positions = {
        "r1": [[float(j * 10), 0.0, 0.0] for j in range(10)],
        "r2": [[float(j * 10), 25.0] for j in range(10)],  # 2-D allowed, z = 0
        "r3": [None] * 9 + [[0.0, 0.0, 0.0]],
    }
    sc = scenario_from_dict(with_(overlaps=None, conflict_radius=30, positions=positions))
    adj = sc.problem.conflicts.adjacency
    assert adj[0 * 10 + 2, 1 * 10 + 2]  # 25 m apart
    assert adj[0 * 10 + 2, 1 * 10 + 3]  # sqrt(100 + 625) < 30
    assert not adj[0 * 10 + 2, 1 * 10 + 5]
    assert adj[2 * 10 + 9, 0 * 10 + 0] and not adj[0 * 10 + 0, 0 * 10 + 1]
    assert sc.positions.shape == (3, 10, 3) and np.isnan(sc.positions[2, 0]).all()
    assert sc.conflict_radius == 30.0
    again = scenario_from_dict(scenario_to_dict(sc))
    np.testing.assert_array_equal(again.problem.conflicts.adjacency, adj)


def test_invalid_stage_conflicts_are_dropped_with_positions():
    positions = {c: [[0.0, 0.0, 0.0]] * 10 for c in ("r1", "r2", "r3")}
    obs = {c: [1] * 10 for c in ("r1", "r2", "r3")}
    obs["r2"][4] = None
    sc = scenario_from_dict(with_(overlaps=None, conflict_radius=1, positions=positions, observations=obs))
    adj = sc.problem.conflicts.adjacency
    assert not adj[1 * 10 + 4].any() and adj[0 * 10 + 4, 2 * 10 + 4]


OBS_OK = {c: [1] * 10 for c in ("r1", "r2", "r3")}


def obs_with(carrier, index, value):
    o = copy.deepcopy(OBS_OK)
    o[carrier][index] = value
    return o


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (with_(carriers=None), r"^carriers: missing$"),
        (with_(stages=None), r"^stages: missing$"),
        (with_(passengers=None), r"^passengers: missing$"),
        (with_(prior=None), r"^prior: missing$"),
        (with_(stages="ten"), r"^stages: must be an integer, got 'ten'$"),
        (with_(stages=0), r"^stages: must be >= 1, got 0$"),
        (with_(carriers="r1"), r"^carriers: must be a non-empty list"),
        (with_(carriers=["r1", "r1", "r2"]), r"^carriers: duplicate carrier id 'r1'$"),
        (with_(passengers=11), r"^passengers\.r1: 11 passengers but only 10 valid stages$"),
        (with_(passengers={"r1": 1, "r2": 1}), r"^passengers\.r3: missing$"),
        (
            with_(passengers={"r1": 1, "r2": 1, "r3": 1, "r4": 1}),
            r"^passengers: unknown carrier 'r4' \(carriers: r1, r2, r3\)$",
        ),
        (with_(passengers=-1), r"^passengers: must be >= 0"),
        (with_(prior={"family": "zipf", "a": 2}), r"^prior\.family: unknown family 'zipf'"),
        (with_(prior={"family": "poisson", "lam": -1}), r"^prior\.lam: must be > 0, got -1$"),
        (with_(prior={"family": "poisson"}), r"^prior\.lam: missing$"),
        (with_(prior={"r1": {"family": "poisson", "lam": 1}}), r"^prior\.r2: missing$"),
        (
            with_(
                prior={
                    "r1": {"family": "poisson", "lam": 1},
                    "r2": {"family": "poisson", "lam": 1},
                    "r3": [{"family": "poisson", "lam": 1}],
                }
            ),
            r"^prior\.r3: must have 10 entries",
        ),
        (with_(overlaps=[[["r9", 3]]]), r"^overlaps\[0\]\[0\]: unknown carrier 'r9'"),
        (with_(overlaps=[[["r1", 3]], [["r2", 10]]]), r"^overlaps\[1\]\[0\]: stage 10 out of range 0\.\.9$"),
        (with_(overlaps=[[["r1", "3"]]]), r"^overlaps\[0\]\[0\]: stage must be an integer"),
        (with_(observations=obs_with("r2", 4, -1)), r"^observations\.r2\[4\]: negative observation -1$"),
        (with_(observations=obs_with("r2", 4, float("nan"))), r"^observations\.r2\[4\]: NaN observation"),
        (with_(observations=obs_with("r2", 4, "x")), r"^observations\.r2\[4\]: must be a number or null"),
        (with_(observations=obs_with("r2", 4, float("inf"))), r"^observations\.r2\[4\]: must be finite"),
        (with_(observations={"r1": [1] * 10, "r2": [1] * 10}), r"^observations\.r3: missing$"),
        (with_(observations={**OBS_OK, "r1": [1] * 9}), r"^observations\.r1: must have 10 entries"),
        (
            with_(observations={**OBS_OK, "r4": [1] * 10}),
            r"^observations: unknown carrier 'r4' \(carriers: r1, r2, r3\)$",
        ),
        (
            with_(observations=[OBS_OK, obs_with("r3", 2, None)]),
            r"^observations\[1\]\.r3\[2\]: null here disagrees with observations\[0\]",
        ),
        (with_(observations="1,2"), r"^observations: must be a mapping"),
        (
            with_(observations={c: [None] * 8 + [1, 1] for c in ("r1", "r2", "r3")}),
            r"^passengers\.r1: 3 passengers but only 2 valid stages$",
        ),
        (
            with_(valid={c: [True] * 10 for c in ("r1", "r2", "r3")}, observations=obs_with("r1", 0, None)),
            r"^observations\.r1\[0\]: null here disagrees with valid",
        ),
        (
            with_(valid={"r1": [1] * 10, "r2": [True] * 10, "r3": [True] * 10}),
            r"^valid\.r1\[0\]: must be true or false",
        ),
        (with_(conflict_radius=30), r"^conflict_radius: give either overlaps or conflict_radius"),
        (with_(overlaps=None, conflict_radius=30), r"^conflict_radius: needs positions"),
        (
            with_(overlaps=None, conflict_radius=-3, positions={c: [None] * 10 for c in ("r1", "r2", "r3")}),
            r"^conflict_radius: must be a finite number >= 0",
        ),
        (
            with_(positions={"r1": [[0, 0, "a"]] * 10, "r2": [None] * 10, "r3": [None] * 10}),
            r"^positions\.r1\[0\]\[2\]: must be a finite number",
        ),
        (
            with_(positions={"r1": [[0]] * 10, "r2": [None] * 10, "r3": [None] * 10}),
            r"^positions\.r1\[0\]: must be \[x, y, z\]",
        ),
        (with_(extra=1), r"^extra: unknown scenario field"),
        (with_(name=5), r"^name: must be a string"),
        ([1, 2], r"^scenario: must be a mapping"),
    ],
)
def test_bad_scenarios_name_the_field(data, message):
    with pytest.raises(PlanningError, match=message) as info:
        scenario_from_dict(data)
    assert "\n" not in str(info.value)


def test_numeric_carrier_ids_are_ids_not_indices():
    data = {
        "carriers": [1, 2],
        "passengers": {1: 1, 2: 1},
        "stages": 3,
        "prior": {"family": "poisson", "lam": 1},
        "overlaps": [[[2, 0], [1, 2]]],
        "observations": {1: [1, 2, 3], 2: [4, 5, 6]},
    }
    sc = scenario_from_dict(data)
    assert sc.problem.carriers == ("1", "2")
    assert sc.problem.conflicts.overlaps == (frozenset({(1, 0), (0, 2)}),)
    with pytest.raises(PlanningError, match=r"^overlaps\[0\]\[0\]: unknown carrier '0'"):
        scenario_from_dict({**data, "overlaps": [[[0, 0]]]})


def test_size_limits():
    with pytest.raises(PlanningError, match=r"^stages: 3 carriers x 100000 stages = 300000 decision points"):
        scenario_from_dict(with_(stages=100_000, overlaps=None))
    with pytest.raises(PlanningError, match=r"^passengers: must be <= 1000000"):
        scenario_from_dict(with_(passengers=10**30))
