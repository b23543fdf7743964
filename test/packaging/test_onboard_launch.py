"""launch/carrier_onboard.launch.py and config/onboard.yaml, checked without the launch runtime: the
executables are console scripts, the files are installed, each node's section of the params file
is `/**/<node name>` (any carrier namespace), and the shipped parameters pass the nodes' schemas."""

from __future__ import annotations

import ast

import pytest
import yaml
from packaging_helpers import PACKAGE, ROOT, console_scripts, installed_data_files

from marsupial_deploy_ros.mission.parameters import validate

LAUNCH = ROOT / "launch" / "carrier_onboard.launch.py"
CONFIG = ROOT / "config" / "onboard.yaml"


def node_calls() -> list[dict[str, object]]:
    out = []
    for n in ast.walk(ast.parse(LAUNCH.read_text())):
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "Node":
            out.append({k.arg: k.value for k in n.keywords})
    return out


def test_executables_are_console_scripts_and_files_are_installed():
    scripts = console_scripts()
    names = set()
    for call in node_calls():
        exe = ast.literal_eval(call["executable"])
        assert exe in scripts, exe
        names.add(ast.literal_eval(call["name"]))
        assert isinstance(call["namespace"], ast.Name)  # the carrier's namespace
    assert names == {"frontier_value_source", "passenger_release", "carrier_planner"}
    installed = installed_data_files()
    assert f"share/{PACKAGE}/launch/carrier_onboard.launch.py" in installed
    assert f"share/{PACKAGE}/config/onboard.yaml" in installed


@pytest.mark.ros
def test_shipped_parameters_pass_the_schemas():
    from marsupial_deploy_ros.nodes import carrier_planner, frontier_value_source, passenger_release

    data = yaml.safe_load(CONFIG.read_text())
    for module in (frontier_value_source, passenger_release, carrier_planner):
        values = validate(module.PARAMETERS, data[f"/**/{module.NODE_NAME}"]["ros__parameters"])
        assert values  # every name known, every value in range
    release = data["/**/passenger_release"]["ros__parameters"]
    passenger_release.release_settings(validate(passenger_release.PARAMETERS, release))
    planner = data["/**/carrier_planner"]["ros__parameters"]
    carrier_planner.carrier_config(validate(carrier_planner.PARAMETERS, planner))
