"""reproduce: set-ups, overlap generation, tables and plots at a tiny size."""

from __future__ import annotations

import json

import pytest

from marsupial_deploy_ros.experiments import reproduce as rp
from marsupial_deploy_ros.experiments.instances import fig42_problem
from marsupial_deploy_ros.planning.errors import PlanningError


def test_tiny_run_tables_and_plots(tmp_path):
    settings = rp.Settings(
        trials_ch3=2,
        trials_ch4=2,
        iterations=32,
        overlaps=(0, 4),
        carriers=(2,),
        passengers_ch3=(1, 3),
    )
    results = rp.run(settings, progress=False)
    ch3 = results["ch3"]
    for R in ("1", "3"):
        assert ch3[R]["oracle"]["pct_oracle"] == pytest.approx(100.0)
        for alg in rp.CH3_ALGORITHMS:
            assert ch3[R][alg]["pct_oracle"] <= 100.0 + 1e-9
    # R = 1: partition Cayley-Moser is SSAP (one partition)
    assert ch3["1"]["partition_cayley_moser"]["mean"] == pytest.approx(ch3["1"]["ssap"]["mean"])
    assert set(results["4.2"]["rows"]) == {"0", "4"}
    assert set(results["4.3"]["rows"]) == {"2"}
    assert len(results["4.2"]["overlaps"]["4"]) == 4
    # the bound column: an upper bound on the optimum, so no planner is above 100% of it beyond noise
    for row in results["4.2"]["rows"].values():
        assert row["bound"]["mean"] > 0
        for alg in rp.CH4_ALGORITHMS:
            assert row[alg]["pct_bound"] <= 100.0 + 3 * row[alg]["pct_bound_sem"] + 1e-9
            assert row[alg]["pct_bound_plain"] <= 100.0 + 3 * row[alg]["pct_bound_plain_sem"] + 1e-9
    # the fraction is controlled by the bound's penalty: without conflicts SSAP is optimal and its
    # controlled reward is the optimum on every trial, so it is at 100% with zero spread
    ssap = results["4.2"]["rows"]["0"]["ssap"]
    assert ssap["pct_bound"] == pytest.approx(100.0) and ssap["pct_bound_sem"] == pytest.approx(0.0, abs=1e-9)
    assert ssap["pct_bound_plain_sem"] > 0
    # the one Fig. 4.2 generator: the overlaps the tables were made with are fig42_problem's
    expected = fig42_problem(4, settings.seed).conflicts.overlaps
    assert results["4.2"]["overlaps"]["4"] == [[list(map(int, sorted(p))) for p in o] for o in expected]
    files = rp.write_outputs(results, tmp_path, "marsupial-deploy reproduce --tiny")
    names = {f.name for f in files}
    assert {"results.json", "results.md", "fig3_3.png", "fig3_4.png", "fig4_2.png", "fig4_3.png"} <= names
    assert json.loads((tmp_path / "results.json").read_text())["settings"]["iterations"] == 32
    md = (tmp_path / "results.md").read_text()
    assert "Fig. 4.2" in md and "marsupial-deploy reproduce --tiny" in md
    assert "upper bound" in md and "% of the upper bound" in md and "controlled" in md


def test_parse_arguments():
    assert rp.parse_figures("4.2") == ("4.2",)
    assert rp.parse_figures("3.3") == ("3.3", "3.4")
    assert rp.parse_grid("0-20:5", "--overlaps", 0, 20) == (0, 5, 10, 15, 20)
    assert rp.parse_grid("2,4,3", "--carriers", 1, 2000) == (2, 3, 4)
    with pytest.raises(PlanningError, match="--figures"):
        rp.parse_figures("9.9")
    with pytest.raises(PlanningError, match="--carriers"):
        rp.parse_grid("0", "--carriers", 1, 2000)
    with pytest.raises(PlanningError, match="--overlaps"):
        rp.parse_grid("a-b", "--overlaps", 0, 20)
    # a bound beyond the maximum is refused before the range is listed (no MemoryError)
    assert rp.MAX_CARRIERS == 2000
    for text in ("0-1000000000000", "5,21", "0-21:3", "30-40"):
        with pytest.raises(PlanningError, match=r"^--overlaps: values must be in 0\.\.20, got '"):
            rp.parse_grid(text, "--overlaps", 0, 20)
    for text in ("0-5:0", "0-5:-1", "x" * 10**5):
        with pytest.raises(PlanningError) as err:
            rp.parse_grid(text, "--overlaps", 0, 20)
        assert str(err.value).startswith("--overlaps: expected integers") and len(str(err.value)) < 140
    with pytest.raises(PlanningError, match=r"^--overlaps: no values in '5-4'$"):
        rp.parse_grid("5-4", "--overlaps", 0, 20)
