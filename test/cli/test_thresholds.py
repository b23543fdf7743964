"""`marsupial-deploy thresholds` through cli.main and once through the console script."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from marsupial_deploy_ros.cli import main
from marsupial_deploy_ros.planning.priors import cmp, poisson
from marsupial_deploy_ros.planning.ssap import compute_thresholds

ROOT = Path(__file__).resolve().parents[2]


def test_json_to_stdout_matches_compute_thresholds(capsys):
    assert (
        main(["thresholds", "--prior", "poisson:lam=4", "--stages", "60", "--passengers", "3", "--json", "-"])
        == 0
    )
    data = json.loads(capsys.readouterr().out)
    th = compute_thresholds(poisson(4.0), 60, 3)
    assert data["expected_value"] == pytest.approx(th.expected_value)
    assert sorted(map(int, data["thresholds"])) == list(range(1, 61))
    for n in (60, 10, 4):
        np.testing.assert_allclose(data["thresholds"][str(n)], th.table[n, 1:], rtol=1e-12)
    assert data["thresholds"]["1"] == [None, None, None]  # forced
    assert data["thresholds"]["3"][2] is None and data["thresholds"]["3"][1] is not None
    assert data["prior"] == {"family": "poisson", "lam": 4.0}


def test_json_to_file_and_table(tmp_path, capsys):
    out = tmp_path / "t.json"
    assert (
        main(
            [
                "thresholds",
                "--prior",
                "cmp:lam=3,nu=0.7",
                "--stages",
                "5",
                "--passengers",
                "2",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    assert capsys.readouterr().out == ""
    data = json.loads(out.read_text())
    assert data["expected_value"] == pytest.approx(compute_thresholds(cmp(3.0, 0.7), 5, 2).expected_value)
    assert main(["thresholds", "--prior", "poisson:lam=4", "--stages", "6", "--passengers", "3"]) == 0
    text = capsys.readouterr().out
    th = compute_thresholds(poisson(4.0), 6, 3)
    assert f"{th.expected_value:.6f}" in text
    row6 = next(line for line in text.splitlines() if line.split() and line.split()[0] == "6")
    assert row6.split()[1:] == [f"{v:.4f}" for v in th.table[6, 1:]]
    row1 = next(line for line in text.splitlines() if line.split() and line.split()[0] == "1")
    assert row1.split()[1:] == ["forced"] * 3


def test_prior_from_a_spec_file(tmp_path, capsys):
    spec = tmp_path / "prior.json"
    spec.write_text(json.dumps({"family": "pmf", "support": [0, 10], "probs": [0.5, 0.5]}))
    assert (
        main(["thresholds", "--prior", str(spec), "--stages", "2", "--passengers", "1", "--json", "-"]) == 0
    )
    data = json.loads(capsys.readouterr().out)
    assert data["thresholds"]["2"] == [5.0]
    assert data["expected_value"] == pytest.approx(7.5)  # E[max(X, 5)]


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["--prior", "poisson:lam=-1", "--stages", "3", "--passengers", "1"],
            "prior.lam: must be > 0, got -1",
        ),
        (
            ["--prior", "gamma:k=1", "--stages", "3", "--passengers", "1"],
            "prior.family: unknown family 'gamma'",
        ),
        (
            ["--prior", "poisson:lam=2", "--stages", "3", "--passengers", "4"],
            "passengers: 4 passengers but only 3",
        ),
        (["--prior", "poisson:lam", "--stages", "3", "--passengers", "1"], "expected key=value"),
    ],
)
def test_bad_input_is_one_line_exit_2(argv, message, capsys):
    assert main(["thresholds", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err


BIG = "1" + "0" * 80  # a user's huge integer is quoted briefly (planning.errors.brief), never whole
SHOWN = "100000000000000000...0000000000000000000"
NEGATIVE = "-10000000000000000...0000000000000000000"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["--stages", BIG, "--passengers", "2"],
            f"stages: a {SHOWN} x 2 threshold table is too large (limit 50000000 cells)",
        ),
        (["--stages", "3", "--passengers", BIG], f"--passengers: {SHOWN} passengers but only 3 --stages"),
    ],
)
def test_a_huge_integer_option_is_quoted_briefly(argv, message, capsys):
    assert main(["thresholds", "--prior", "poisson:lam=4", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and BIG not in err and len(err) < 200


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["thresholds", "--prior", "poisson:lam=4", "--stages", "-" + BIG, "--passengers", "2"],
            "argument --stages: must be >= 0, got " + NEGATIVE,
        ),
        (
            ["evaluate", "x.yaml", "-a", "ssap", "--trials", "-" + BIG],
            "argument --trials: must be >= 1, got -1",
        ),
        (
            ["evaluate", "x.yaml", "-a", "ssap", "--seed", "-" + BIG],
            "argument --seed: must be an integer >= 0",
        ),
        (
            ["evaluate", "x.yaml", "-a", "mcts_ssap", "--time-budget", "-" + BIG],
            "must be a number > 0, got '-1",
        ),
        (["bound", "x.yaml", "--trials", "-" + BIG], "argument --trials: must be >= 1, got -1"),
    ],
)
def test_a_huge_integer_refused_by_the_option_parser_is_quoted_briefly(argv, message, capsys):
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    last = capsys.readouterr().err.splitlines()[-1]
    assert message in last and "..." in last and len(last) < 160


def test_console_script_subprocess(tmp_path):
    exe = Path(sys.executable).parent / "marsupial-deploy"
    if not exe.exists():
        exe = ROOT / ".venv" / "bin" / "marsupial-deploy"
    res = subprocess.run(
        [
            str(exe),
            "thresholds",
            "--prior",
            "poisson:lam=4",
            "--stages",
            "60",
            "--passengers",
            "3",
            "--json",
            "-",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    data = json.loads(res.stdout)
    assert data["expected_value"] == pytest.approx(compute_thresholds(poisson(4.0), 60, 3).expected_value)
    bad = subprocess.run(
        [str(exe), "thresholds", "--prior", "poisson:lam=0", "--stages", "3", "--passengers", "1"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert bad.returncode == 2 and bad.stderr.strip().endswith("prior.lam: must be > 0, got 0")
    assert bad.stderr.count("\n") == 1
