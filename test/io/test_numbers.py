"""An integer beyond float64's range in user input: one line naming its field, exit 2, never a traceback.

Every route: a YAML/JSON document (io.files, all files the package reads), the CLI's spec syntax
(compact and inline YAML), fit-prior's value files and the planner node's parameters (through its
config function).
"""

from __future__ import annotations

import sys

import pytest

from marsupial_deploy_ros.cli import main
from marsupial_deploy_ros.io.files import FileError, load_json, load_yaml
from marsupial_deploy_ros.mission.config import config_from_parameters
from marsupial_deploy_ros.mission.errors import MissionError

BIG = "1" + "0" * 400  # within the interpreter's digit limit, beyond float64 (about 1.8e308)
QUOTED = "100000000000000000...0000000000000000000"  # BIG through brief
TOO_LARGE = f"number too large ({QUOTED}, beyond float64)"


def _refused(load, text: str) -> str:
    with pytest.raises(FileError) as info:
        load(text, "doc")
    return str(info.value)


def test_loaders_refuse_an_integer_beyond_float64_naming_its_path() -> None:
    assert _refused(load_yaml, f"prior: {{family: poisson, lam: {BIG}}}") == f"doc: prior.lam: {TOO_LARGE}"
    negative = _refused(load_json, f'{{"a": [0, {{"b": -{BIG}}}]}}')
    assert negative.startswith("doc: a[1].b: number too large (-1")
    assert _refused(load_yaml, BIG) == f"doc: {TOO_LARGE}"  # the whole document
    assert _refused(load_yaml, f"a: &s [1, {BIG}]\nb: *s\n").startswith("doc: a[1]: ")  # shared: first place
    assert _refused(load_yaml, f"{{{BIG}: x}}").startswith("doc: 100000000000000000...")  # a key
    hexadecimal = _refused(load_yaml, "x: 0x" + "f" * 300)  # no digit limit for hexadecimal
    assert hexadecimal.startswith("doc: x: number too large")
    assert "\n" not in _refused(load_yaml, f"!!set {{{BIG}: null}}")
    # the boundary is float(): the largest integer that converts is kept, twice it is refused
    largest = int(sys.float_info.max)
    assert load_yaml(f"x: {largest}") == {"x": largest} and load_json(f"[{-largest}]") == [-largest]
    assert _refused(load_json, f"[{2 * largest}]").startswith("doc: [0]: number too large")
    # digits in strings and long float mantissas are not integers
    assert load_json(f'{{"s": "{BIG}", "f": 1.{"0" * 400}}}') == {"s": BIG, "f": 1.0}
    assert load_yaml(f"s: '{BIG}'") == {"s": BIG}


def _cli(argv: list[str], capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    return err


THRESHOLDS = ["thresholds", "--stages", "3", "--passengers", "1"]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--prior", f"{{family: poisson, lam: {BIG}}}"], f"prior.lam: {TOO_LARGE}"),
        (["--prior", "poisson:lam=4", "--hazard", f"[{BIG}, 0.1]"], f"--hazard[0]: {TOO_LARGE}"),
        (["--prior", "poisson:lam=4", "--hazard", f"{{stages: [3], probs: [{BIG}]}}"], "--hazard.probs[0]: "),
        (["--prior", f"poisson:lam={BIG}"], "prior.lam: must be finite, got inf"),  # compact: float(text)
        (["--prior", "poisson:lam=4", "--hazard", BIG], "--hazard: must be in [0, 1], got inf"),
        (["--prior", "cmp_refit:lam=3,nu=0.7", "--observed", f"{BIG};1"], "observed: learning needs finite"),
    ],
)
def test_cli_spec_syntax(argv: list[str], message: str, capsys) -> None:
    assert message in _cli([*THRESHOLDS, *argv], capsys)


def test_cli_files(tmp_path, capsys) -> None:
    scenario = tmp_path / "big.yaml"
    scenario.write_text(
        f"name: x\ncarriers: [r1]\npassengers: 1\nstages: 3\nprior: {{family: poisson, lam: {BIG}}}\n"
    )
    assert f"{scenario}: prior.lam: {TOO_LARGE}" in _cli(["evaluate", str(scenario), "-a", "ssap"], capsys)
    prior = tmp_path / "prior.json"
    prior.write_text(f'{{"family": "cmp_refit", "lam": 3, "nu": 0.7, "observed": [1, {BIG}]}}')
    assert f"{prior}: observed[1]: {TOO_LARGE}" in _cli([*THRESHOLDS, "--prior", str(prior)], capsys)
    values = tmp_path / "values.yaml"
    values.write_text(f"values: [1, 2, {BIG}]\n")
    fit = _cli(["fit-prior", str(values), "--family", "poisson"], capsys)
    assert f"{values}: values[2]: {TOO_LARGE}" in fit


BASE = {"carrier_ids": ["c0", "c1"], "passengers": [1], "num_stages": 5, "prior": "poisson:lam=4"}


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"prior": f"{{family: poisson, lam: {BIG}}}"}, f"parameter 'prior': prior.lam: {TOO_LARGE}"),
        ({"hazard": f"{{c0: {BIG}, c1: 0.1}}"}, f"parameter 'hazard': hazard.c0: {TOO_LARGE}"),
        ({"hazard": f"[{BIG}]"}, f"parameter 'hazard': hazard[0]: {TOO_LARGE}"),
        ({"overlaps": f"[[[c0, {BIG}], [c1, 1]]]"}, f"parameter 'overlaps': overlaps[0][0][1]: {TOO_LARGE}"),
        ({"conflict_radius": int(BIG)}, f"parameter 'conflict_radius': {TOO_LARGE}"),  # a double
        ({"seed": int(BIG)}, f"parameter 'seed': must be 0 <= x <= 9223372036854775807, got {QUOTED}"),
    ],
)
def test_node_parameters(changes: dict, message: str) -> None:
    with pytest.raises(MissionError) as info:
        config_from_parameters({**BASE, **changes})
    assert str(info.value) == message
