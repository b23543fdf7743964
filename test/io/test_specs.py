"""The input layer in front of the core's parsers: scenario files, and prior/hazard texts naming a
file or holding YAML/JSON, read through the bounded reader with one-line errors naming the field."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from marsupial_deploy_ros.io.files import FileError
from marsupial_deploy_ros.io.specs import hazard_from_text, load_scenario, parse_yaml_text, prior_from_text
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.horizon import Horizon, parse_hazard
from marsupial_deploy_ros.planning.priors import parse_prior
from marsupial_deploy_ros.planning.scenario import scenario_from_dict, scenario_to_dict

IDS = ("r1", "r2")
BASE = {"carriers": list(IDS), "passengers": 1, "stages": 3, "prior": {"family": "poisson", "lam": 2.0}}


def test_scenario_file_errors(tmp_path):
    with pytest.raises(FileError, match="no such scenario file"):
        load_scenario(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("carriers: [r1\nstages: 3\n")
    with pytest.raises(FileError, match=r"bad\.yaml: invalid YAML at line"):
        load_scenario(bad)
    badj = tmp_path / "bad.json"
    badj.write_text("{")
    with pytest.raises(FileError, match=r"bad\.json: invalid JSON at line 1"):
        load_scenario(badj)
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    with pytest.raises(PlanningError, match="must be a mapping"):
        load_scenario(empty)


def test_scenario_files_load_by_their_suffix_and_name_their_source(tmp_path):
    data = {**BASE, "observations": {"r1": [1, None, 3], "r2": [0, 2, 2]}, "hazard": 0.1, "name": "f"}
    for name, text in (("s.yml", yaml.safe_dump(data)), ("s.json", json.dumps(data))):
        path = tmp_path / name
        path.write_text(text)
        sc = load_scenario(str(path))
        assert sc.source == str(path) and sc.name == "f" and sc.problem.carriers == IDS
        assert np.isnan(sc.trials[0][0, 1]) and sc.trials[0][1].tolist() == [0.0, 2.0, 2.0]
        assert scenario_to_dict(sc) == scenario_to_dict(scenario_from_dict(data))
    (tmp_path / "yaml.json").write_text("carriers: [r1]\n")  # a .json file is read as JSON only
    with pytest.raises(FileError, match=r"yaml\.json: invalid JSON"):
        load_scenario(tmp_path / "yaml.json")


def test_parse_yaml_text_returns_the_mapping_or_names_the_field():
    assert parse_yaml_text("{family: poisson, lam: 3}", "prior") == {"family": "poisson", "lam": 3}
    with pytest.raises(PlanningError, match=r"^my\.field: not a valid YAML/JSON mapping \(") as info:
        parse_yaml_text("{family: [", "my.field")
    assert "\n" not in str(info.value)


def test_a_prior_mapping_text_is_its_spec():
    assert prior_from_text('{"family": "poisson", "lam": 2}').to_spec() == {"family": "poisson", "lam": 2.0}
    want = {"family": "cmp", "lam": 2.0, "nu": 1.5}
    assert prior_from_text(" {family: cmp, lam: 2, nu: 1.5}").to_spec() == want
    with pytest.raises(PlanningError, match=r"^prior: not a valid YAML/JSON mapping"):
        prior_from_text("{family: [")
    with pytest.raises(PlanningError, match=r"^r2\.lam: must be > 0"):
        prior_from_text("{family: poisson, lam: -1}", "r2")


def test_a_prior_file_name_is_read_as_its_spec(tmp_path):
    files = (
        ("p.yaml", "family: poisson\nlam: 2.5\n", {"family": "poisson", "lam": 2.5}),
        ("p.JSON", '{"family": "cmp", "lam": 2, "nu": 1.5}', {"family": "cmp", "lam": 2.0, "nu": 1.5}),
    )
    for name, text, want in files:
        path = tmp_path / name
        path.write_text(text)
        assert prior_from_text(f"  {path}  ").to_spec() == want
    with pytest.raises(PlanningError, match=r"^r1\.lam: must be > 0"):
        (tmp_path / "bad.yml").write_text("family: poisson\nlam: -1\n")
        prior_from_text(str(tmp_path / "bad.yml"), "r1")
    with pytest.raises(FileError, match=r"no such spec file"):
        prior_from_text(str(tmp_path / "missing.yaml"), what="spec file")


def test_compact_prior_and_hazard_texts_are_the_cores():
    for text in ("poisson:lam=4", "cmp:lam=3,nu=0.7", "dirichlet:support=[0,1,2],concentration=[1,1,1]"):
        assert prior_from_text(text) is parse_prior(text) or prior_from_text(text) == parse_prior(text)
    with pytest.raises(PlanningError, match=r"^scenario\.prior: expected key=value, got '=3'"):
        prior_from_text("poisson:=3", "scenario.prior")
    assert hazard_from_text(" 0.05 ") == parse_hazard("0.05") == Horizon((0.05,))
    assert hazard_from_text("0.1;0.2").hazards == (0.1, 0.2)
    with pytest.raises(PlanningError, match=r"^-h\[1\]: must be in \[0, 1\]"):
        hazard_from_text("0.1;2", "-h")


def test_a_hazard_yaml_text_is_its_spec():
    assert hazard_from_text("[0.1, 0.3]").hazards == (0.1, 0.3)
    assert hazard_from_text(" {stages: [1, 2], probs: [0.5, 0.5]}").hazards == pytest.approx((0.5, 1.0))
    assert hazard_from_text("{stages: [2], probs: [1]}").hazards == (0.0, 1.0)
    with pytest.raises(PlanningError, match=r"^--hazard: not a valid YAML/JSON mapping"):
        hazard_from_text("[0.1,")
    with pytest.raises(PlanningError, match=r"^hz\[1\]: must be in \[0, 1\]"):
        hazard_from_text("[0.1, 2]", "hz")
