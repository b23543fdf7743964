"""Reading the values to fit: CSV columns, YAML/JSON lists and scenarios, recordings."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.io.values import load_values, values_from_csv
from marsupial_deploy_ros.planning.errors import PlanningError


def test_values_from_csv(tmp_path):
    f = tmp_path / "v.csv"
    f.write_text("stage,value,other\n0,3,x\n1,,y\n2,nan,z\n3,5,w\n")
    np.testing.assert_array_equal(values_from_csv(f, "value"), [3.0, 5.0])
    np.testing.assert_array_equal(values_from_csv(f, "0"), [0, 1, 2, 3])
    np.testing.assert_array_equal(load_values(f"{f}:value"), [3.0, 5.0])
    np.testing.assert_array_equal(load_values(str(f), column="value"), [3.0, 5.0])
    with pytest.raises(
        PlanningError, match=r"has 3 columns; choose one with --column \(stage, value, other\)"
    ):
        load_values(str(f))
    with pytest.raises(PlanningError, match=r"v\.csv:nope: no such column"):
        load_values(f"{f}:nope")
    with pytest.raises(PlanningError, match=r"v\.csv:other line 2: not a number: 'x'"):
        values_from_csv(f, "other")
    single = tmp_path / "s.csv"
    single.write_text("4\n5\n\n6\n")
    np.testing.assert_array_equal(load_values(single), [4, 5, 6])
    with pytest.raises(PlanningError, match="no such file"):
        load_values(str(tmp_path / "missing.csv"))
    empty = tmp_path / "e.csv"
    empty.write_text("value\n\n")
    with pytest.raises(PlanningError, match="no valid values found"):
        load_values(f"{empty}:value")


def test_values_from_yaml_json_and_scenario(tmp_path):
    (tmp_path / "a.yaml").write_text("[1, 2, 3]\n")
    np.testing.assert_array_equal(load_values(tmp_path / "a.yaml"), [1, 2, 3])
    (tmp_path / "b.json").write_text('{"values": [4, 5]}')
    np.testing.assert_array_equal(load_values(tmp_path / "b.json"), [4, 5])
    (tmp_path / "c.yaml").write_text(
        "carriers: [a, b]\npassengers: 1\nstages: 3\nprior: {family: poisson, lam: 2}\n"
        "observations: {a: [1, null, 3], b: [4, 5, 6]}\n"
    )
    np.testing.assert_array_equal(np.sort(load_values(tmp_path / "c.yaml")), [1, 3, 4, 5, 6])
    np.testing.assert_array_equal(load_values([1, 2]), [1, 2])


def test_values_from_recording(tmp_path):
    recording = pytest.importorskip("marsupial_deploy_ros.io.bags")
    if not hasattr(recording, "write_decision_points"):
        pytest.skip("recording writer not available")
    records = [
        recording.DecisionPointRecord(
            stamp_ns=1000 + i,
            carrier_id="r1",
            stage=i,
            valid=i != 2,
            value=float(v),
            position=(0.0, 0.0, 0.0),
        )
        for i, v in enumerate([3, 4, 0, 7])
    ]
    path = recording.write_decision_points(tmp_path / "points", records)
    got = load_values(str(path))
    np.testing.assert_array_equal(np.sort(got), [3, 4, 7])
    with pytest.raises(PlanningError, match="a recording has no columns"):
        load_values(str(path), column="value")
