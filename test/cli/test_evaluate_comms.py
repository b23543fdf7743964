"""`marsupial-deploy evaluate --comms` and the scenario's comms field: runs, overrides, one-line errors."""

from __future__ import annotations

import json

import pytest
from child_runs import run_main

from marsupial_deploy_ros.cli import main
from marsupial_deploy_ros.io.specs import load_scenario
from marsupial_deploy_ros.planning.scenario import scenario_from_dict, scenario_to_dict

SCENARIO = """
carriers: [r1, r2, r3]
passengers: 2
stages: 6
prior: {family: poisson, lam: 4.0}
overlaps: [[[r1, 3], [r2, 4], [r3, 2]], [[r1, 1], [r3, 3]]]
comms: {loss: 1.0, links: [{between: [r1, r2], loss: 0.0, delay: 1}]}
"""


@pytest.fixture
def scenario(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(SCENARIO)
    return path


def _json(capsys, *argv) -> dict:
    assert main(["evaluate", *map(str, argv), "--json", "-"]) == 0
    return json.loads(capsys.readouterr().out)


def test_scenario_comms_and_override(scenario, capsys):
    base = ["-a", "dec_rollout", "--trials", "4", "--iterations", "16", "--seed", "3"]
    from_file = _json(capsys, scenario, *base)
    same = _json(capsys, scenario, *base, "--comms", "loss=1.0")
    for data in (from_file, same):
        assert all(
            sum(1 for d in t["deployments"] if d[0] == c) == 2
            for t in data["trials"]
            for c in ("r1", "r2", "r3")
        )
    # without the r1-r2 link the decisions may differ, but both runs are complete and seeded
    assert _json(capsys, scenario, *base) == from_file
    assert same["algorithm"] == "dec_rollout"


def test_scenario_round_trip_keeps_comms(scenario):
    sc = load_scenario(scenario)
    assert sc.comms is not None and sc.comms.default.loss == 1.0
    again = scenario_from_dict(scenario_to_dict(sc))
    assert again.comms == sc.comms


def test_central_planner_ignores_the_scenario_field(scenario):
    assert main(["evaluate", str(scenario), "-a", "ssap", "--trials", "2"]) == 0


@pytest.mark.parametrize(
    ("argv", "text", "word"),
    [
        (["-a", "ssap", "--comms", "loss=0.5"], SCENARIO, "--comms"),
        (["-a", "dec_rollout", "--comms", "loss=7"], SCENARIO, "--comms.loss"),
        (["-a", "dec_rollout", "--comms", "delay=x"], SCENARIO, "--comms.delay"),
        (["-a", "dec_rollout"], SCENARIO.replace("loss: 1.0,", "lost: 1.0,"), "comms.lost"),
        (["-a", "dec_rollout"], SCENARIO.replace("[r1, r2]", "[r1, r7]"), "r7"),
    ],
)
def test_errors_exit_2_one_line(tmp_path, argv, text, word, capfd):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    proc = run_main(["evaluate", str(path), *argv], capfd)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and word in lines[0], proc.stderr
    assert "Traceback" not in proc.stderr
