"""subt-compare on the shipped recordings at a tiny size: tables, invariants, files."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from marsupial_deploy_ros.cli import main
from marsupial_deploy_ros.subt.compare import CompareConfig, load_recordings, variant_missions


@pytest.fixture(scope="module")
def compared(tmp_path_factory) -> dict:
    """One `marsupial-deploy subt-compare` run at a tiny size: its stdout, tables and output dir."""
    out = tmp_path_factory.mktemp("subt") / "cmp"
    argv = ["subt-compare", "--out", str(out), "--variants", "1", "--seeds", "1", "--iterations", "50"]
    stdout = io.StringIO()
    with contextlib.redirect_stdout(stdout):
        code = main([*argv, "--passengers", "1", "2"])
    return {"code": code, "text": stdout.getvalue(), "out": out}


def test_chapter3_oracle_is_the_top_r_sum_and_bounds_everything(compared):
    singles, _team = load_recordings(None)
    ch3 = json.loads((compared["out"] / "subt_compare.json").read_text())["chapter3"]
    assert {case["passengers"] for case in ch3["cases"]} == {1, 2}
    for case in ch3["cases"]:
        m = singles[case["carrier"]]
        top = np.sort(m.values[0][m.valid[0]])[::-1][: case["passengers"]].sum()
        assert case["oracle"] == top  # no conflicts for one carrier: the best R values in hindsight
    for name, row in ch3["table"].items():
        assert 0 < row["mean_pct"] <= 100.0 + 1e-9, name
    assert ch3["table"]["partition_oracle"]["by_passengers"]["1"] == 100.0  # one partition = the oracle
    # every ordered pair of carriers is a transfer case
    assert ch3["table"]["ssap_histogram_transfer"]["cases"] == 2 * ch3["table"]["ssap_histogram"]["cases"]


def test_variants_are_seeded_launch_schedules():
    singles, _team = load_recordings(None)
    a = variant_missions(singles, CompareConfig(variants=2, seed=4))
    b = variant_missions(singles, CompareConfig(variants=2, seed=4))
    assert all(
        np.array_equal(x.valid, y.valid) and np.allclose(x.positions, y.positions)
        for x, y in zip(a, b, strict=True)
    )
    assert not np.array_equal(a[0].valid, a[1].valid) or not np.allclose(a[0].positions, a[1].positions)
    for sched in a:
        assert sched.values.shape == (3, 19) and sched.valid[0, 0]  # carrier r1 starts at 0 s


def test_subt_compare_cli_writes_tables_and_map(compared):
    out = compared["out"]
    assert compared["code"] == 0
    text = compared["text"]
    assert "Chapter 3" in text and "Chapter 4" in text and "mcts_ssap" in text
    tables = json.loads((out / "subt_compare.json").read_text())
    ch4 = tables["chapter4"]["table"]
    assert set(ch4) >= {"mcts_ssap", "ssap", "mcts_random", "random", "oracle"}
    assert ch4["mcts_ssap"]["runs"] == 2  # team recording + one variant, one seed
    assert (out / "subt_map.png").stat().st_size > 10_000
    assert (out / "subt_compare.md").read_text().startswith("### Chapter 3")
