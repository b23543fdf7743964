"""`thresholds --hazard / --observed` and `evaluate` on scenarios with a hazard and an uncertain prior."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from marsupial_deploy_ros.cli import main
from marsupial_deploy_ros.planning.learning import poisson_gamma
from marsupial_deploy_ros.planning.priors import poisson
from marsupial_deploy_ros.planning.ssap import compute_thresholds


def test_thresholds_hazard_json(capsys):
    args = ["thresholds", "--prior", "poisson:lam=4", "--stages", "30", "--passengers", "3"]
    assert main([*args, "--hazard", "0.05", "--json", "-"]) == 0
    data = json.loads(capsys.readouterr().out)
    th = compute_thresholds(poisson(4.0), 30, 3, survival=0.95)
    assert data["hazard"] == 0.05
    assert data["expected_value"] == pytest.approx(th.expected_value, rel=1e-12)
    np.testing.assert_allclose(data["thresholds"]["30"], th.table[30, 1:], rtol=1e-12)
    # Hazard 0 is the known horizon, identical to no --hazard.
    assert main([*args, "--hazard", "0", "--json", "-"]) == 0
    zero = json.loads(capsys.readouterr().out)
    assert main([*args, "--json", "-"]) == 0
    assert zero["thresholds"] == json.loads(capsys.readouterr().out)["thresholds"]


def test_thresholds_observed_uses_the_posterior(capsys):
    args = ["thresholds", "--prior", "poisson_gamma:shape=8,rate=2", "--stages", "10", "--passengers", "2"]
    assert main([*args, "--observed", "3;9;8", "--json", "-"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["prior"] == {"family": "poisson_gamma", "shape": 28.0, "rate": 5.0}
    th = compute_thresholds(poisson_gamma(8, 2).posterior([3, 9, 8]), 10, 2)
    np.testing.assert_allclose(data["thresholds"]["10"], th.table[10, 1:], rtol=1e-12)


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--hazard", "1.5"], "--hazard: must be in [0, 1]"),
        (["--hazard", "x"], "--hazard: not a number"),
        (["--observed", "1;2"], "--observed: needs an uncertain prior"),
    ],
)
def test_thresholds_bad_flags_one_line(capsys, extra, message):
    args = ["thresholds", "--prior", "poisson:lam=4", "--stages", "5", "--passengers", "1"]
    assert main([*args, *extra]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_evaluate_reports_ends_and_passengers_aboard(tmp_path, capsys):
    scenario = tmp_path / "s.yaml"
    scenario.write_text(
        yaml.safe_dump(
            {
                "carriers": ["a", "b"],
                "passengers": 2,
                "stages": 10,
                "prior": {"family": "poisson_gamma", "shape": 8, "rate": 2},
                "hazard": {"a": 0.2, "b": 0.0},
                "learning": "team",
            }
        )
    )
    assert main(["evaluate", str(scenario), "-a", "ssap", "--trials", "30", "--json", "-"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert 0 < data["ended_with_passengers"] < 1
    for t in data["trials"]:
        assert t["last"]["b"] == 9
        deployed = {c: sum(1 for cc, _ in t["deployments"] if cc == c) for c in ("a", "b")}
        assert all(deployed[c] + t["aboard"][c] == 2 for c in ("a", "b"))
        assert all(j <= t["last"][c] for c, j in t["deployments"])
    assert main(["evaluate", str(scenario), "-a", "ssap", "--trials", "5"]) == 0
    assert "ended with passengers" in capsys.readouterr().out


def test_fit_prior_emits_the_hyperprior_form(tmp_path, capsys):
    values = tmp_path / "v.yaml"
    values.write_text("values: [2, 4, 4, 6]\n")
    assert main(["fit-prior", str(values), "--family", "poisson", "--hyperprior", "10", "--json", "-"]) == 0
    spec = json.loads(capsys.readouterr().out)
    assert spec == {"family": "poisson_gamma", "shape": 40.0, "rate": 10.0}  # predictive mean 4
    assert main(["fit-prior", str(values), "--family", "histogram", "--hyperprior", "8", "--json", "-"]) == 0
    spec = json.loads(capsys.readouterr().out)
    assert spec == {"family": "dirichlet", "support": [2.0, 4.0, 6.0], "concentration": [2.0, 4.0, 2.0]}
    assert main(["fit-prior", str(values), "--family", "cmp", "--hyperprior", "5", "--json", "-"]) == 0
    spec = json.loads(capsys.readouterr().out)
    assert spec["family"] == "cmp_refit" and spec["weight"] == 5.0
    # The emitted spec is a prior the thresholds command (and scenarios, and the node) accept.
    out = tmp_path / "p.json"
    out.write_text(json.dumps(spec))
    assert main(["thresholds", "--prior", str(out), "--stages", "5", "--passengers", "1"]) == 0
    capsys.readouterr()
    assert main(["fit-prior", str(values), "--family", "poisson", "--hyperprior", "0"]) == 2
    assert "fit-prior: error: --hyperprior: must be a number > 0, got 0.0" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("prior", "message"),
    [
        (
            "cmp_refit:lam=1e-7,nu=1",
            "prior.lam: must be in [1e-06, 1000] for cmp_refit (the refit's box), got 1e-07",
        ),
        (
            "cmp_refit:lam=2,nu=0.005,weight=3",
            "prior.nu: must be in [0.01, 5] for cmp_refit (the refit's box), got 0.005",
        ),
    ],
)
def test_a_cmp_refit_start_outside_the_refits_box_is_one_line_exit_2(tmp_path, capsys, prior, message):
    """From the command line and from a scenario file alike."""
    assert main(["thresholds", "--prior", prior, "--stages", "5", "--passengers", "1"]) == 2
    err = capsys.readouterr().err
    assert err.strip().endswith(message) and err.count("\n") == 1 and "Traceback" not in err
    spec = dict(item.split("=") for item in prior.split(":")[1].split(","))
    scenario = tmp_path / "s.yaml"
    scenario.write_text(
        yaml.safe_dump(
            {
                "carriers": ["a", "b"],
                "passengers": 1,
                "stages": 4,
                "prior": {"family": "cmp_refit", **{k: float(v) for k, v in spec.items()}},
            }
        )
    )
    assert main(["evaluate", str(scenario), "-a", "ssap", "--trials", "2"]) == 2
    err = capsys.readouterr().err
    assert err.strip().endswith(message) and err.count("\n") == 1 and "Traceback" not in err
