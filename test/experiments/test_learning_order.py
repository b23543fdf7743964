"""benchmark learning, order part: Kendall's tau per carrier, the recorded order's rank among random
orders for learners started from the carrier's own values, and the borrowed-start cells, checked
against an independent computation on small carriers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from marsupial_deploy_ros.experiments import learning as lb
from marsupial_deploy_ros.experiments.sweep import evaluate
from marsupial_deploy_ros.planning.fitting import fit_histogram
from marsupial_deploy_ros.planning.priors import prior_from_spec
from marsupial_deploy_ros.planning.problem import Problem

TINY = lb.LearningConfig(passengers=(2,), normal_gamma_weights=(1.0,))
ORDERS = 3


def _carriers() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(3)
    rising = np.sort(rng.poisson(30, 12)).astype(np.float64)  # a trend: not exchangeable in time
    return {"a": rising, "b": rng.poisson(40, 10).astype(np.float64)}


def _rewards(c: str, v: np.ndarray, prior, trials: list) -> np.ndarray:
    return evaluate(Problem.stationary([c], 2, v.size, prior), "ssap", trials, seed=0).rewards


@pytest.fixture(scope="module")
def table() -> dict:
    return lb.subt_order_table(_carriers(), TINY, ORDERS)


def test_tau_rows_and_markdown(table: dict) -> None:
    values = _carriers()
    for row in table["carriers"]:
        want = stats.kendalltau(np.arange(values[row["carrier"]].size), values[row["carrier"]])
        assert row["tau"] == pytest.approx(want.statistic) and row["p"] == pytest.approx(want.pvalue)
    assert table["carriers"][0]["tau"] > 0.9  # the sorted carrier
    assert [(r["carrier"], r["learner"].split(" from ")[0]) for r in table["rows"]] == [
        (c, name)
        for c in ("a", "b")
        for name in ("learn (normal_gamma, weight 1)", "learn (dirichlet, weight = its count)")
    ]
    assert table["borrowed"]["random orders"]["cases"] == 2
    text = lb.markdown({"order": table}, "cmd")
    assert "| a | 12 |" in text and f"{ORDERS} draws with replacement" in text


def test_rank_and_borrowed_cells_recomputed(table: dict) -> None:
    """The trials are the recorded order, then per carrier ORDERS permutations and ORDERS draws with
    replacement from one seeded stream; rank p counts the orders doing no better than the recorded."""
    values = _carriers()
    rng = np.random.default_rng([TINY.seed, 1])
    cells = []
    for c, v in values.items():
        shuffled = [rng.permutation(v)[None, :] for _ in range(ORDERS)]
        draws = [rng.choice(v, v.size)[None, :] for _ in range(ORDERS)]
        trials = [v[None, :], *shuffled]
        learner = prior_from_spec({"family": "dirichlet", "values": v.tolist(), "weight": float(v.size)})
        ratio = 100.0 * _rewards(c, v, learner, trials) / _rewards(c, v, fit_histogram(v), trials)
        row = next(r for r in table["rows"] if r["carrier"] == c and "dirichlet" in r["learner"])
        assert row["recorded_pct"] == pytest.approx(ratio[0])
        assert row["random_median_pct"] == pytest.approx(float(np.median(ratio[1:])))
        assert row["rank_p"] == pytest.approx(float(np.mean(ratio <= ratio[0])))
        o = "b" if c == "a" else "a"
        start = prior_from_spec(
            {"family": "dirichlet", "values": values[o].tolist(), "weight": float(values[o].size)}
        )
        d = _rewards(c, v, start, draws) - _rewards(c, v, fit_histogram(values[o]), draws)
        ref = _rewards(c, v, fit_histogram(v), draws).mean()
        cells.append((100.0 * d.mean() / ref, 100.0 * d.std(ddof=1) / math.sqrt(d.size) / ref))
    got = table["borrowed"]["draws with replacement"]
    assert got["points"] == pytest.approx(np.mean([m for m, _ in cells]))
    assert got["sem"] == pytest.approx(math.sqrt(sum(e * e for _, e in cells)) / len(cells))
