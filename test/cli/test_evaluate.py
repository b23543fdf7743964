"""`marsupial-deploy evaluate`: JSON shape, sampled trials echoed, one-line errors with exit 2."""

from __future__ import annotations

import json

import pytest
from child_runs import run_main

from marsupial_deploy_ros.cli import main

SCENARIO = """
carriers: [r1, r2, r3]
passengers: 2
stages: 6
prior: {family: poisson, lam: 4.0}
overlaps: [[[r1, 3], [r2, 4], [r3, 2]], [[r1, 1], [r3, 3]]]
observations:
  r1: [3, 5, 2, 7, 4, 1]
  r2: [null, 4, 6, 2, 3, 8]
  r3: [2, 3, 4, 5, 1, 9]
"""


@pytest.fixture
def scenario(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(SCENARIO)
    return path


def test_json_shape(scenario, capsys):
    assert (
        main(["evaluate", str(scenario), "--algorithm", "mcts_ssap", "--iterations", "200", "--json", "-"])
        == 0
    )
    data = json.loads(capsys.readouterr().out)
    assert set(data) == {"algorithm", "mean_reward", "sem", "trials"}
    assert data["algorithm"] == "mcts_ssap"
    (trial,) = data["trials"]
    assert set(trial) == {"observations", "deployments", "reward"}
    assert trial["observations"]["r2"][0] is None
    assert trial["observations"]["r1"] == [3, 5, 2, 7, 4, 1]
    per = {c: sum(1 for d in trial["deployments"] if d[0] == c) for c in ("r1", "r2", "r3")}
    assert per == {"r1": 2, "r2": 2, "r3": 2}
    assert ["r2", 0] not in trial["deployments"]
    assert data["mean_reward"] == pytest.approx(trial["reward"])


def test_sampled_trials_are_echoed_and_seeded(scenario, tmp_path):
    out1, out2 = tmp_path / "a.json", tmp_path / "b.json"
    for out in (out1, out2):
        assert (
            main(
                ["evaluate", str(scenario), "-a", "ssap", "--trials", "4", "--seed", "5", "--json", str(out)]
            )
            == 0
        )
    a, b = json.loads(out1.read_text()), json.loads(out2.read_text())
    assert a == b and len(a["trials"]) == 4
    assert a["trials"][0]["observations"]["r1"] == [3, 5, 2, 7, 4, 1]
    for t in a["trials"][1:]:
        assert t["observations"]["r2"][0] is None  # invalid stage kept in sampled trials
        assert all(isinstance(v, int) for v in t["observations"]["r1"])


def test_summary(scenario, capsys):
    assert main(["evaluate", str(scenario), "-a", "random"]) == 0
    out = capsys.readouterr().out
    assert "reward" in out and "random" in out


@pytest.mark.parametrize(
    ("text", "field"),
    [
        (SCENARIO.replace("[r1, 1]", "[r9, 1]"), "r9"),
        (SCENARIO.replace("[r1, 3]", "[r1, 60]"), "stage"),
        (SCENARIO.replace("[3, 5, 2", "[-3, 5, 2"), "r1"),
        (SCENARIO.replace("passengers: 2", "passengers: 9"), "passengers"),
        (SCENARIO.replace("poisson", "zeta"), "family"),
        (SCENARIO.replace("stages: 6\n", ""), "stages"),
    ],
)
def test_bad_scenario_exit_2_one_line(tmp_path, text, field, capfd):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    proc = run_main(["evaluate", str(path), "-a", "ssap"], capfd)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0]
    assert "Traceback" not in proc.stderr


def test_unknown_algorithm_exit_2(scenario, capsys):
    assert main(["evaluate", str(scenario), "-a", "nope"]) == 2
    assert "algorithm" in capsys.readouterr().err
