"""`marsupial-deploy bound`: JSON fields, summary, one-line errors."""

from __future__ import annotations

import json

import pytest

from marsupial_deploy_ros.cli import main

SCENARIO = "config/scenarios/example.yaml"


def test_json_has_the_bound_the_oracle_and_the_trials(capsys):
    assert main(["bound", SCENARIO, "--trials", "6", "--seed", "3", "--json", "-"]) == 0
    data = json.loads(capsys.readouterr().out)
    for key in ("upper_bound", "sem", "oracle", "trials", "ci95", "exact_trials"):
        assert key in data
    assert data["trials"] == 6 and data["seed"] == 3
    assert data["upper_bound"] <= data["oracle"] + 3 * data["oracle_sem"]


def test_summary_and_json_file(tmp_path, capsys):
    assert main(["bound", SCENARIO, "--trials", "3"]) == 0
    assert "upper bound" in capsys.readouterr().out
    out = tmp_path / "b.json"
    assert main(["bound", SCENARIO, "--trials", "3", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["trials"] == 3


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["bound", "missing.yaml"], "no such scenario file"),
        (["bound", SCENARIO, "--json", "/nonexistent-dir/x.json", "--trials", "2"], "--json"),
    ],
)
def test_bad_input_is_one_line_exit_2(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err and "Traceback" not in err


@pytest.mark.parametrize("flag", [["--trials", "0"], ["--seed", "-1"], ["--node-budget", "x"]])
def test_bad_numbers_are_argparse_errors(flag, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["bound", SCENARIO, *flag])
    assert exc.value.code == 2
    assert "Traceback" not in capsys.readouterr().err


def test_penalty_choice_is_reported_and_checked(capsys):
    assert main(["bound", SCENARIO, "--trials", "3", "--penalty", "share", "--json", "-"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["penalty"] == "share" and data["pilot"] == {}
    assert main(["bound", SCENARIO, "--trials", "3", "--penalty", "none", "--json", "-"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["upper_bound"] == pytest.approx(data["oracle"])
    assert main(["bound", SCENARIO, "--trials", "3", "--penalty", "blind"]) == 2
    err = capsys.readouterr().err.strip()
    assert "penalty" in err and "\n" not in err


def test_binned_penalty_from_the_command_line(capsys):
    """--penalty binned --bins K: the binned optimum's value function as the penalty, every trial solved."""
    argv = ["bound", SCENARIO, "--trials", "4", "--penalty", "binned", "--bins", "3", "--json", "-"]
    assert main(argv) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["penalty"] == "binned@3" and data["exact_trials"] == 4
    assert main(["bound", SCENARIO, "--trials", "2", "--penalty", "binned", "--bins", "11"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("got 11") and "bins: " in err and "\n" not in err
    assert main(["bound", SCENARIO, "--trials", "2", "--penalty", "binned", "--penalty-scale", "0.5"]) == 2
    assert "penalty_scale: " in capsys.readouterr().err
