"""Scenario files pinned at their corners: each field's check at its bounds (the error names the field),
the optional fields (hazard, learning, comms) through scenario_to_dict and back, and the choices of
the mapping form (one number or one per carrier, one trial or a list, valid only when it says more)."""

from __future__ import annotations

import copy
import dataclasses
import re

import numpy as np
import pytest
from per_carrier_hazard import CARRIERS, HORIZONS, SPEC, UNKNOWN, UNKNOWN_MESSAGE

from marsupial_deploy_ros.planning.conflicts import MAX_POINTS
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.horizon import KNOWN, Horizon
from marsupial_deploy_ros.planning.priors import poisson
from marsupial_deploy_ros.planning.scenario import (
    scenario_from_dict,
    scenario_to_dict,
)

IDS = ("r1", "r2")
BASE = {"carriers": list(IDS), "passengers": 1, "stages": 3, "prior": {"family": "poisson", "lam": 2.0}}


def make(**changes):
    data = copy.deepcopy(BASE)
    data.update(changes)
    return data


def fails(data, message):
    with pytest.raises(PlanningError, match=message) as info:
        scenario_from_dict(data)
    assert "\n" not in str(info.value)


def round_trip(data):
    sc = scenario_from_dict(data)
    out = scenario_to_dict(sc)
    again = scenario_from_dict(out)
    assert scenario_to_dict(again) == out
    return sc, out, again


def test_integer_fields_at_their_bounds():
    assert scenario_from_dict(make(stages=3.0)).problem.stages == 3  # an integral float is an integer
    one = scenario_from_dict(make(stages=1, passengers=0))
    assert one.problem.stages == 1  # the minimum itself
    assert scenario_to_dict(one)["prior"] == {"family": "poisson", "lam": 2.0}  # its one stage's prior
    fails(make(stages=2.5), r"^stages: must be an integer, got 2\.5$")
    fails(make(stages=True), r"^stages: must be an integer, got True$")
    fails(make(stages=0), r"^stages: must be >= 1, got 0$")
    # the size limit: exactly MAX_POINTS decision points pass, one stage more is refused
    fine = scenario_from_dict(make(stages=MAX_POINTS // 2, passengers=0))
    assert fine.problem.stages * fine.problem.n_carriers == MAX_POINTS
    fails(make(stages=MAX_POINTS // 2 + 1), rf"^stages: 2 carriers x {MAX_POINTS // 2 + 1} stages = ")
    # checked on the product, before any field sized by the stages (a bad one is not reached)
    fails(make(stages=MAX_POINTS // 2 + 1, passengers=-1), rf"^stages: 2 carriers x {MAX_POINTS // 2 + 1} ")


@pytest.mark.parametrize(
    ("carriers", "message"),
    [
        (["r1", True], r"^carriers\[1\]: must be a non-empty string id, got True$"),
        (["r1", ""], r"^carriers\[1\]: must be a non-empty string id, got ''$"),
        ([1.5], r"^carriers\[0\]: must be a non-empty string id, got 1\.5$"),
        ([], r"^carriers: must be a non-empty list of carrier ids"),
        ({"r1": 1}, r"^carriers: must be a non-empty list of carrier ids"),
        (["a", "b", "c", "b"], r"^carriers: duplicate carrier id 'b'$"),  # the repeated one, not the first id
    ],
)
def test_carrier_ids_checked_one_by_one(carriers, message):
    fails(make(carriers=carriers), message)


def test_per_carrier_fields_must_be_mappings_and_rows_lists():
    fails(make(valid=[True, True, True]), r"^valid: must be a mapping carrier -> list, got list$")
    fails(make(positions="here"), r"^positions: must be a mapping carrier -> list, got str$")
    fails(make(valid={"r1": "ttt", "r2": [True] * 3}), r"^valid\.r1: must be a list of 3 entries, got str$")
    fails(
        make(valid={"r1": {"a": 1}, "r2": [True] * 3}), r"^valid\.r1: must be a list of 3 entries, got dict$"
    )
    fails(make(valid={"r1": 5, "r2": [True] * 3}), r"^valid\.r1: must be a list of 3 entries, got int$")
    fails(
        make(valid={"r1": [True] * 4, "r2": [True] * 3}),
        r"^valid\.r1: must have 3 entries \(one per stage\), got 4$",
    )
    fails(make(observations=[]), r"^observations: must be a mapping carrier -> values or a non-empty list")
    fails(make(observations="123"), r"^observations: must be a mapping carrier -> values or a non-empty list")


def test_observation_values_at_their_bounds():
    sc = scenario_from_dict(
        make(observations={"r1": [0, 2.5, None], "r2": [np.int64(1), np.float32(3.0), 4]})
    )
    t = sc.trials[0]
    assert t[0, 0] == 0.0 and t[0, 1] == 2.5 and np.isnan(t[0, 2]) and t[1].tolist() == [1.0, 3.0, 4.0]
    assert sc.problem.valid.tolist() == [[True, True, False], [True, True, True]]
    fails(
        make(observations={"r1": [0, True, 1], "r2": [1, 1, 1]}),
        r"^observations\.r1\[1\]: must be a number or null, got True$",
    )
    fails(
        make(observations={"r1": [0, -0.5, 1], "r2": [1, 1, 1]}),
        r"^observations\.r1\[1\]: negative observation -0\.5$",
    )


def test_a_schedule_disagreement_names_the_first_cell_and_what_is_there():
    one = {"r1": [1, 1, 1], "r2": [1, 1, 1]}
    other = {"r1": [1, 1, 1], "r2": [1, 1, 5]}
    other_null = {"r1": [1, None, 1], "r2": [1, 1, None]}
    fails(
        make(observations=[one, other, other_null]),
        r"^observations\[2\]\.r1\[1\]: null here disagrees with observations\[0\] \(the validity",
    )
    gap = {"r1": [1, None, 1], "r2": [1, 1, 1]}
    fails(
        make(observations=[gap, one]),
        r"^observations\[1\]\.r1\[1\]: a value here disagrees with observations\[0\]",
    )
    valid = {"r1": [True, False, True], "r2": [True, True, True]}
    fails(make(valid=valid, observations=one), r"^observations\.r1\[1\]: a value here disagrees with valid ")
    sc = scenario_from_dict(make(valid=valid, observations=[gap, gap]))
    assert len(sc.trials) == 2 and sc.problem.valid.tolist() == [[True, False, True], [True, True, True]]


def test_positions_two_or_three_coordinates():
    pos = {"r1": [[1, 2], [1, 2, 3], None], "r2": [None, None, [0.5, 0, 0]]}
    sc = scenario_from_dict(make(positions=pos))
    p = sc.positions
    assert p[0, 0].tolist() == [1.0, 2.0, 0.0] and p[0, 1].tolist() == [1.0, 2.0, 3.0]
    assert np.isnan(p[0, 2]).all() and np.isnan(p[1, :2]).all() and p[1, 2].tolist() == [0.5, 0.0, 0.0]
    fails(
        make(positions={"r1": [[1, 2, 3, 4], None, None], "r2": [None] * 3}),
        r"^positions\.r1\[0\]: must be \[x, y, z\]",
    )
    fails(
        make(positions={"r1": [None, "xy", None], "r2": [None] * 3}),
        r"^positions\.r1\[1\]: must be \[x, y, z\]",
    )
    fails(
        make(positions={"r1": [None, {"x": 1, "y": 2}, None], "r2": [None] * 3}),
        r"^positions\.r1\[1\]: must be \[x, y, z\]",
    )
    # positions without a radius give no conflicts; the round trip writes the known points only
    assert not sc.problem.conflicts.any
    out = scenario_to_dict(sc)
    assert out["positions"] == {"r1": [[1, 2, 0], [1, 2, 3], None], "r2": [None, None, [0.5, 0, 0]]}
    assert "conflict_radius" not in out and "overlaps" not in out


def test_a_zero_radius_conflicts_only_equal_points():
    pos = {"r1": [[0, 0, 0], [5, 0, 0], None], "r2": [[0, 0, 0], [5, 0, 1e-9], None]}
    sc = scenario_from_dict(make(positions=pos, conflict_radius=0))
    adj = sc.problem.conflicts.adjacency
    assert adj[0, 3] and not adj[1, 4] and sc.conflict_radius == 0.0
    assert scenario_to_dict(sc)["conflict_radius"] == 0.0


def test_hazard_per_carrier_and_shared():
    sc = scenario_from_dict(make(hazard={"r1": 0.1, "r2": [0.2, 0.3]}))
    assert sc.problem.horizons == (Horizon((0.1,)), Horizon((0.2, 0.3)))
    assert scenario_to_dict(sc)["hazard"] == {"r1": 0.1, "r2": [0.2, 0.3]}
    left_out = scenario_from_dict(make(hazard={"r1": 0.1}))
    assert left_out.problem.horizons == (Horizon((0.1,)), KNOWN)  # r2 left out: the known horizon
    assert scenario_to_dict(left_out)["hazard"] == {"r1": 0.1, "r2": 0.0}
    fails(make(hazard={"r1": 0.1, "r2": 2.0}), r"^hazard\.r2: ")
    same = scenario_from_dict(make(hazard={"r1": 0.1, "r2": 0.1}))
    assert scenario_to_dict(same)["hazard"] == 0.1  # equal horizons: written once
    # a distribution over N is one spec for every carrier, not a per-carrier mapping
    dist = scenario_from_dict(make(hazard={"stages": [2, 3], "probs": [0.5, 0.5]}))
    assert dist.problem.horizons[0] == dist.problem.horizons[1] and dist.problem.has_hazard
    *_, again = round_trip(make(hazard={"stages": [2, 3], "probs": [0.5, 0.5]}))
    assert again.problem.horizons == dist.problem.horizons
    assert "hazard" not in scenario_to_dict(scenario_from_dict(make(hazard=0.0)))  # known: not written


def test_a_one_carrier_hazard_is_written_as_its_spec():
    sc, out, again = round_trip(make(carriers=["r1"], hazard=[0.1, 0.2]))
    assert out["hazard"] == [0.1, 0.2] and again.problem.horizons == sc.problem.horizons


def test_the_per_carrier_hazard_rule_of_every_reader():
    three = make(carriers=list(CARRIERS))
    sc = scenario_from_dict({**three, "hazard": SPEC})
    assert sc.problem.horizons == HORIZONS
    assert scenario_from_dict(scenario_to_dict(sc)).problem.horizons == HORIZONS
    fails({**three, "hazard": UNKNOWN}, "^" + UNKNOWN_MESSAGE)


def test_learning_and_comms_round_trip():
    prior = {"family": "poisson_gamma", "shape": 4.0, "rate": 2.0}
    _, out, again = round_trip(make(prior=prior, learning="team"))
    assert out["learning"] == "team" and again.problem.learning == "team"
    assert "learning" not in scenario_to_dict(scenario_from_dict(make(prior=prior)))  # the default
    comms = {"loss": 0.25, "delay": 1, "links": [{"between": ["r1", "r2"], "loss": 0.5}]}
    sc, out, again = round_trip(make(comms=comms))
    assert sc.comms.default.loss == 0.25 and sc.comms.default.delay == 1
    assert sc.comms.links[0].between == ("r1", "r2") and sc.comms.links[0].link.loss == 0.5
    assert out["comms"]["loss"] == 0.25 and again.comms.links[0].link.loss == 0.5
    assert "comms" not in scenario_to_dict(scenario_from_dict(make()))
    with pytest.raises(PlanningError, match=r"^comms\.links: unknown carrier 'r9'"):
        scenario_from_dict(make(comms={"links": [{"between": ["r1", "r9"], "loss": 0.5}]}))


def test_the_mapping_form_writes_each_field_in_its_shortest_form():
    out = scenario_to_dict(scenario_from_dict(make(passengers={"r1": 1, "r2": 1})))
    assert out["passengers"] == 1 and out["prior"] == {"family": "poisson", "lam": 2.0}
    assert "name" not in out and "valid" not in out and "observations" not in out
    per = {
        "r1": {"family": "poisson", "lam": 2.0},
        "r2": [{"family": "poisson", "lam": float(j + 1)} for j in range(3)],
    }
    sc, out, again = round_trip(make(passengers={"r1": 1, "r2": 2}, prior=per, name="x"))
    assert out["passengers"] == {"r1": 1, "r2": 2} and out["name"] == "x"
    assert out["prior"]["r1"] == {"family": "poisson", "lam": 2.0}  # one prior for every stage: one spec
    assert [p["lam"] for p in out["prior"]["r2"]] == [1.0, 2.0, 3.0]
    assert again.problem.priors[1][2].lam == 3.0
    # values: integers as ints, others as floats; one trial as a mapping, several as a list
    sc = scenario_from_dict(make(observations={"r1": [1, 2.5, None], "r2": [2**53, 0, 1]}))
    obs = scenario_to_dict(sc)["observations"]
    assert obs == {"r1": [1, 2.5, None], "r2": [float(2**53), 0, 1]}
    assert type(obs["r1"][0]) is int and type(obs["r2"][0]) is float and "valid" not in scenario_to_dict(sc)
    two = scenario_to_dict(scenario_from_dict(make(observations=[{"r1": [1, 1, 1], "r2": [2, 2, 2]}] * 2)))
    assert two["observations"] == [{"r1": [1, 1, 1], "r2": [2, 2, 2]}] * 2


def test_a_prior_mapping_without_family_is_per_carrier_when_a_key_or_a_value_says_so():
    spec = {"family": "poisson", "lam": 1}
    unknown = r"^prior: unknown carrier 'r3' \(carriers: r1, r2\)$"
    # a key naming a carrier makes it per carrier, whatever the values: a mistyped key is named
    fails(make(prior={"r1": "poisson:lam=4", "r3": "poisson:lam=5"}), unknown)
    fails(make(prior={"r1": spec, "lam": 2}), r"^prior: unknown carrier 'lam' \(carriers: r1, r2\)$")
    # so does a value that is a prior: a spec mapping, a Prior, a list holding one (a list or a tuple)
    fails(make(prior={"r3": spec}), unknown)
    fails(make(prior={"r3": poisson(1.0)}), unknown)
    fails(make(prior={"r3": [3, spec]}), unknown)
    fails(make(prior={"r3": (spec,)}), unknown)
    # else it is one spec: numbers, lists of numbers or text are a spec's values
    fails(make(prior={}), r"^prior\.family: missing \(one of ")
    fails(make(prior={"lam": 2}), r"^prior\.family: missing \(one of ")
    fails(make(prior={"values": [1, 2]}), r"^prior\.family: missing \(one of ")
    fails(make(prior={"r3": "poisson:lam=4"}), r"^prior\.family: missing \(one of ")
    # the per-carrier form names every carrier; one with family is one spec however its keys read
    fails(make(prior={"r1": spec}), r"^prior\.r2: missing$")
    fails(make(prior={"family": "poisson", "r1": spec}), r"^prior\.r1: unknown field for family poisson")
    sc = scenario_from_dict(make(prior={"r1": spec, "r2": [spec, spec, {"family": "poisson", "lam": 2}]}))
    assert sc.problem.priors[0][2].lam == 1.0 and sc.problem.priors[1][2].lam == 2.0
    # a carrier named "family" still has the shared spec read as one prior
    sc = scenario_from_dict(make(carriers=["family", "r2"], prior={"family": "poisson", "lam": 3.0}))
    assert sc.problem.priors[0][0].lam == 3.0 and sc.problem.priors[1][0] is sc.problem.priors[0][0]


def test_a_huge_integer_is_quoted_briefly():
    big = "-10000000000000000...0000000000000000000"  # -10**80 through planning.errors.brief
    fails(make(stages=-(10**80)), rf"^stages: must be >= 1, got {re.escape(big)}$")
    obs = {"r1": [-(10**80), 1, 1], "r2": [1, 1, 1]}
    fails(make(observations=obs), rf"^observations\.r1\[0\]: negative observation {re.escape(big)}$")


def test_the_parser_compiles_without_warnings():
    # scenario.py compiles cleanly (no SyntaxWarning, e.g. an `is` comparison with a literal).
    import warnings
    from pathlib import Path

    from marsupial_deploy_ros.planning import scenario as scenario_module

    path = Path(scenario_module.__file__)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        compile(path.read_text(encoding="utf-8"), str(path), "exec")
    fails(make(carriers=["r1", ""]), r"^carriers\[1\]: must be a non-empty string id, got ''$")


def test_a_scenario_is_frozen():
    scenario = scenario_from_dict(make())
    with pytest.raises(dataclasses.FrozenInstanceError):
        scenario.name = "other"


def test_written_values_are_integers_where_whole_below_two_to_the_53():
    big = float(2**53)
    sc = scenario_from_dict(
        make(
            observations={"r1": [3.0, 2.5, 1e16], "r2": [big, big - 1, 0.0]},
            positions={"r1": [[1.0, 2.0, 0.0]] * 3, "r2": [[0.5, 4.0, 0.0]] * 3},
            conflict_radius=1.0,
        )
    )
    out = scenario_to_dict(sc)
    obs = out["observations"]
    assert [type(v) for v in obs["r1"]] == [int, float, float] and obs["r1"][0] == 3
    assert [type(v) for v in obs["r2"]] == [float, int, int] and obs["r2"][1] == 2**53 - 1
    assert [type(v) for v in out["positions"]["r1"][0]] == [int, int, int]
    assert [type(v) for v in out["positions"]["r2"][0]] == [float, int, int]


def test_rows_of_more_than_256_stages_are_compared_by_length():
    # one entry per stage, compared by value: 300 entries for 300 stages are accepted
    n = 300
    valid = [j % 7 != 3 for j in range(n)]
    row = [float(j % 5) if valid[j] else None for j in range(n)]
    sc = scenario_from_dict(
        make(stages=n, valid={"r1": valid, "r2": [True] * n}, observations={"r1": row, "r2": [1.0] * n})
    )
    np.testing.assert_array_equal(sc.problem.valid[0], valid)
    assert sc.problem.valid[1].all() and len(sc.trials) == 1 and sc.trials[0].shape == (2, n)
    np.testing.assert_array_equal(sc.trials[0][0], [np.nan if v is None else v for v in row])
    fails(make(stages=n, valid={"r1": valid[:-1], "r2": [True] * n}), rf"^valid\.r1: must have {n} entries")
