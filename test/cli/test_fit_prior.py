"""`marsupial-deploy fit-prior`: the printed spec is a valid scenario prior."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from marsupial_deploy_ros.cli import main
from marsupial_deploy_ros.planning.fitting import fit_cmp
from marsupial_deploy_ros.planning.priors import prior_from_spec
from marsupial_deploy_ros.planning.scenario import scenario_from_dict

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def csv_file(tmp_path):
    values = np.random.default_rng(4).poisson(6.0, 300)
    f = tmp_path / "values.csv"
    f.write_text("stage,value\n" + "".join(f"{i},{v}\n" for i, v in enumerate(values)))
    return f, values


def test_poisson_json_stdout(csv_file, capsys):
    f, values = csv_file
    assert main(["fit-prior", f"{f}:value", "--family", "poisson", "--json", "-"]) == 0
    spec = json.loads(capsys.readouterr().out)
    assert spec == {"family": "poisson", "lam": pytest.approx(values.mean())}
    prior_from_spec(spec)


def test_cmp_methods_and_column_flag(csv_file, tmp_path, capsys):
    f, values = csv_file
    for method in ("mse", "mle"):
        out = tmp_path / f"{method}.json"
        assert (
            main(
                [
                    "fit-prior",
                    str(f),
                    "--column",
                    "value",
                    "--family",
                    "cmp",
                    "--method",
                    method,
                    "--json",
                    str(out),
                ]
            )
            == 0
        )
        spec = json.loads(out.read_text())
        want = fit_cmp(values, method)
        assert spec["family"] == "cmp"
        assert spec["lam"] == pytest.approx(want.lam) and spec["nu"] == pytest.approx(want.nu)
        # usable as a scenario prior
        sc = scenario_from_dict({"carriers": ["a"], "passengers": 1, "stages": 3, "prior": spec})
        assert sc.problem.priors[0][0].to_spec() == spec


def test_readable_output_is_a_yaml_prior(csv_file, capsys):
    f, values = csv_file
    assert main(["fit-prior", f"{f}:value", "--family", "histogram"]) == 0
    text = capsys.readouterr().out
    line = next(x for x in text.splitlines() if x.startswith("prior: "))
    spec = yaml.safe_load(line)["prior"]
    assert spec["family"] == "histogram" and sorted(spec["values"]) == sorted(map(float, values))
    assert f"values: {values.size}" in text


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["missing.csv", "--family", "poisson"], "no such file"),
        (["{csv}", "--family", "poisson"], "has 2 columns; choose one with --column (stage, value)"),
        (["{csv}:nope", "--family", "poisson"], "no such column"),
    ],
)
def test_errors_exit_2(argv, message, csv_file, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    f, _ = csv_file
    argv = [a.replace("{csv}", str(f)) for a in argv]
    assert main(["fit-prior", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err


def test_cli_choices_match_the_fitting_module():
    from marsupial_deploy_ros.cli import fit_prior
    from marsupial_deploy_ros.planning import fitting

    assert fit_prior.FIT_FAMILIES == fitting.FIT_FAMILIES
    assert fit_prior.CMP_METHODS == fitting.CMP_METHODS


def test_console_script_subprocess(csv_file):
    f, values = csv_file
    exe = Path(sys.executable).parent / "marsupial-deploy"
    if not exe.exists():
        exe = ROOT / ".venv" / "bin" / "marsupial-deploy"
    res = subprocess.run(
        [str(exe), "fit-prior", f"{f}:value", "--family", "poisson", "--json", "-"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["lam"] == pytest.approx(values.mean())
