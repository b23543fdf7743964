"""`marsupial-deploy benchmark comms`: a tiny run writes the table, JSON and plot; bad options exit 2."""

from __future__ import annotations

import json

from marsupial_deploy_ros.cli import main
from marsupial_deploy_ros.experiments import decentralized


def test_tiny_run_writes_table_json_plot(tmp_path, capsys):
    out, md, png = tmp_path / "r.json", tmp_path / "t.md", tmp_path / "p.png"
    argv = [
        "benchmark", "comms", "--trials", "2", "--samples", "8", "--rollout-samples", "8",
        "--overlaps", "5", "--losses", "0,1", "--delays", "0,1", "--scale-carriers", "3",
        "--scale-stages", "12", "--quiet", "--json", str(out), "--markdown", str(md), "--plot", str(png),
    ]  # fmt: skip
    assert main(argv) == 0
    report = json.loads(out.read_text())
    part = report["fig42"]["5"]["planners"]
    assert set(part) == {
        "ssap", "ssap_conflict", "rollout_ssap",
        "dec_rollout loss=0 delay=0", "dec_rollout loss=0 delay=1", "dec_rollout loss=1 delay=0",
    }  # fmt: skip
    assert len(part["ssap"]["rewards"]) == 2
    assert report["scale"]["deployed"] == report["scale"]["payload"]
    assert report["scale"]["decisions"] == 3 * 12 and report["scale"]["cpu_max_ms"] >= 0
    assert "| CPU time (ms) |" in md.read_text()
    assert "vs rollout_ssap" in md.read_text() and png.stat().st_size > 1000
    assert "Fig. 4.2, 5 overlaps" in capsys.readouterr().out


def test_bad_options_exit_2(capsys):
    assert main(["benchmark", "comms", "--losses", "0,2", "--skip", "subt,scale"]) == 2
    assert "loss" in capsys.readouterr().err
    assert main(["benchmark", "comms", "--skip", "nope"]) == 2
    assert "skip" in capsys.readouterr().err


def test_cells_skip_delays_at_total_loss():
    s = decentralized.Settings(losses=(0.0, 1.0), delays=(0, 2))
    assert s.cells == [(0.0, 0), (0.0, 2), (1.0, 0)]


def test_settings_counts_and_budgets_have_the_core_limits():
    import pytest

    from marsupial_deploy_ros.planning.errors import PlanningError

    cases = [
        ({"trials": 0}, "trials: must be >= 1, got 0"),
        ({"trials": 1_000_001}, "trials: must be <= 1000000, got 1000001"),
        ({"samples": 10_000_001}, "samples: must be <= 10000000, got 10000001"),
        ({"rollout_samples": 0}, "rollout_samples: must be >= 1, got 0"),
        ({"scale_carriers": 0}, "scale_carriers: must be >= 1, got 0"),
        (
            {"scale_stages": 10**6},
            "scale_stages: 20 carriers x 1000000 stages = 20000000 decision points (limit 20000)",
        ),
        (
            {"skip": ("x" * 500,)},
            "skip: unknown part '" + "x" * 27 + "..." + "x" * 28 + "' (parts: fig42, subt, scale)",
        ),
    ]
    for changes, message in cases:
        with pytest.raises(PlanningError) as err:
            decentralized.Settings(**changes)
        assert str(err.value) == message
