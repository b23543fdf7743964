"""The learning benchmark's latency part: one row per learning prior and planner (decide times fixed,
learning prepared and cold, the preparation's time), in the docs table."""

from __future__ import annotations

import math

from marsupial_deploy_ros.experiments.learning import latency, markdown


def test_latency_rows_per_learner_and_planner(monkeypatch):
    import marsupial_deploy_ros.planning.learning as learning

    monkeypatch.setattr(learning, "PREPARED_MULTISETS", 16)  # the rows, not the figures: keep it fast
    monkeypatch.setattr(learning, "PREPARED_VALUES", 8)
    rows = latency(algorithms=("ssap",), overlaps=2, trials=1)
    assert [(r["learner"], r["algorithm"]) for r in rows] == [
        ("poisson_gamma", "ssap"),
        ("cmp_refit", "ssap"),
        ("cmp_refit (team)", "ssap"),
        ("cmp_refit (team, last point late)", "ssap"),
    ]
    for r in rows:
        assert (
            r["fixed_ms"] > 0 and r["learning_ms"] > 0 and r["learning_cold_ms"] > 0 and r["prepare_ms"] > 0
        )
        assert r["prepare_start_ms"] > 0 and r["cold_first_decision_ms"] > 0
        assert math.isclose(r["ratio"], r["learning_ms"] / r["fixed_ms"])
        assert math.isclose(r["cold_ratio"], r["learning_cold_ms"] / r["fixed_ms"])
        assert r["same_decisions"] is True
    # the share of chained posterior updates taken prepared: none chain with poisson_gamma
    assert rows[0]["prepared_pct"] is None
    assert all(0.0 <= r["prepared_pct"] <= 100.0 for r in rows[1:])
    assert (
        rows[3]["fixed_ms"] == rows[2]["fixed_ms"]
        and rows[3]["learning_cold_ms"] == rows[2]["learning_cold_ms"]
    )
    table = markdown({"latency": rows}, "cmd")
    assert "| ssap | poisson_gamma |" in table and "| ssap | cmp_refit |" in table
    assert "| ssap | cmp_refit (team) |" in table and "| ssap | cmp_refit (team, last point late) |" in table
    assert "| yes | – |" in table
