"""The rule "a key names a carrier of the problem" (``planning.errors.carrier_index``): every user-facing
route that reads carrier ids refuses an unknown one with the same one-line message naming its field."""

from __future__ import annotations

import copy
import json

import pytest
from child_runs import run_main

from marsupial_deploy_ros.mission.config import config_from_parameters
from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.planning.errors import PlanningError, carrier_index
from marsupial_deploy_ros.planning.priors import poisson
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.scenario import scenario_from_dict

CARRIERS = ("r1", "r2", "r3")
LIST = "(carriers: r1, r2, r3)"
POISSON = {"family": "poisson", "lam": 4.0}
BASE = {"carriers": list(CARRIERS), "passengers": 1, "stages": 4, "prior": POISSON}


def unknown(field: str, key: str = "r9") -> str:
    return f"{field}: unknown carrier '{key}' {LIST}"


def test_carrier_index_maps_ids_and_refuses_others_on_one_line():
    assert [carrier_index(c, CARRIERS, "f") for c in CARRIERS] == [0, 1, 2]
    assert carrier_index(1, ("0", "1"), "f") == 1  # a key is compared as its str: YAML reads 1 as an int
    with pytest.raises(PlanningError) as err:
        carrier_index("r9", CARRIERS, "f")
    assert str(err.value) == unknown("f")
    assert err.value.__cause__ is None and err.value.__suppress_context__  # raised `from None`
    with pytest.raises(PlanningError) as err:
        carrier_index(3, ["0", "1"], "f")
    assert str(err.value) == "f: unknown carrier 3 (carriers: 0, 1)"
    with pytest.raises(PlanningError) as err:
        carrier_index("a\nb" * 1000, CARRIERS, "f")  # a hostile key is quoted briefly, on one line
    text = str(err.value)
    assert "\n" not in text and len(text) < 120 and text.endswith(LIST)


def scenario(**changes):
    data = copy.deepcopy(BASE)
    data.update(changes)
    return data


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (scenario(hazard={"r1": 0.1, "r9": 0.1}), unknown("hazard")),
        (scenario(comms={"links": [{"between": ["r1", "r9"], "loss": 1.0}]}), unknown("comms.links")),
        (scenario(passengers={"r1": 1, "r2": 1, "r3": 1, "r9": 1}), unknown("passengers")),
        (scenario(valid={c: [True] * 4 for c in (*CARRIERS, "r9")}), unknown("valid")),
        (
            scenario(positions={c: [[0.0, 0.0, 0.0]] * 4 for c in (*CARRIERS, "r9")}, conflict_radius=1.0),
            unknown("positions"),
        ),
        (scenario(overlaps=[[["r1", 0], ["r9", 1]]]), unknown("overlaps[0][1]")),
        (scenario(observations={c: [1] * 4 for c in (*CARRIERS, "r9")}), unknown("observations")),
    ],
)
def test_scenario_fields(data, message):
    with pytest.raises(PlanningError) as err:
        scenario_from_dict(data)
    assert str(err.value) == message


def test_problem_constructor():
    with pytest.raises(PlanningError) as err:
        Problem.stationary(CARRIERS, {"r1": 1, "r2": 1, "r3": 1, "r9": 1}, 4, poisson(4.0))
    assert str(err.value) == unknown("passengers")
    with pytest.raises(PlanningError) as err:
        Problem.stationary(CARRIERS, 1, 4, poisson(4.0), hazard={"r9": 0.1})
    assert str(err.value) == unknown("hazard")
    problem = Problem.stationary(CARRIERS, 1, 4, poisson(4.0))
    assert problem.carrier_index("r3") == 2
    with pytest.raises(PlanningError) as err:
        problem.carrier_index("r9")
    assert str(err.value) == unknown("carrier")


NODE = {"carrier_ids": list(CARRIERS), "passengers": [1], "num_stages": 4, "prior": "poisson:lam=4"}


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        # the parameter's name stands for the field, as in every parameter error
        ({"hazard": json.dumps({"r1": 0.1, "r9": 0.1})}, f"parameter 'hazard': unknown carrier 'r9' {LIST}"),
        (
            {"overlaps": json.dumps([[["r1", 0], ["r9", 1]]])},
            "parameter 'overlaps': " + unknown("overlaps[0][1]"),
        ),
    ],
)
def test_node_parameters(changes, message):
    assert config_from_parameters(NODE).carrier_ids == CARRIERS
    with pytest.raises(MissionError) as err:
        config_from_parameters({**NODE, **changes})
    assert str(err.value) == message


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"hazard": {"r1": 0.1, "zz": 0.1}}, "hazard"),
        ({"passengers": {"r1": 1, "r2": 1, "r3": 1, "zz": 1}}, "passengers"),
        ({"comms": {"links": [{"between": ["r1", "zz"], "loss": 1.0}]}}, "comms.links"),
    ],
)
def test_evaluate_exits_2_with_one_line(tmp_path, capfd, changes, field):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(scenario(**changes)))
    proc = run_main(["evaluate", str(path), "-a", "ssap"], capfd)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [f"marsupial-deploy evaluate: error: {unknown(field, 'zz')}"]


@pytest.mark.parametrize(
    "prior",
    [
        {"r1": POISSON, "r2": POISSON, "r3": POISSON, "r9": POISSON},
        {"r1": POISSON, "r9": POISSON},  # the mapping form of a mistyped carrier
        {"r1": "poisson:lam=4", "r9": "poisson:lam=5"},  # the compact texts of a mistyped carrier
        {"r9": [POISSON] * 4},
    ],
)
def test_a_per_carrier_prior_naming_an_unknown_carrier(prior):
    # a prior mapping without family is per carrier when a key names a carrier or a value is a prior
    with pytest.raises(PlanningError) as err:
        scenario_from_dict(scenario(prior=prior))
    assert str(err.value) == unknown("prior")


def test_the_mission_layer_words_an_unknown_carrier_alike():
    from marsupial_deploy_ros.mission.coordinator import Announcement, Coordinator, PointIn
    from marsupial_deploy_ros.planning.errors import unknown_carrier

    assert unknown_carrier("r9", CARRIERS) == f"unknown carrier 'r9' {LIST}"
    coord = Coordinator(config_from_parameters(NODE))
    with pytest.raises(MissionError) as err:
        coord.thresholds("r9")
    assert str(err.value) == unknown("carrier_id")
    coord.on_point(PointIn("r9", 0, True, 1.0), 0.0)
    (rep,) = [r for r in coord.drain_reports() if r.field == "carrier_id"]
    assert rep.line() == unknown("carrier_id") + "; point ignored"
    coord.on_announcement(Announcement("r9", 0, True, local=True), now=0.0)
    (rep,) = [r for r in coord.drain_reports() if r.field == "carrier_id"]
    assert rep.line() == unknown("carrier_id") + "; announcement ignored"
