"""benchmark learning, SubT part: the table's scores are the paired reward ratios they say they are."""

from __future__ import annotations

import math

import numpy as np
import pytest

from marsupial_deploy_ros.experiments import learning as lb
from marsupial_deploy_ros.experiments.sweep import evaluate
from marsupial_deploy_ros.planning.fitting import fit_histogram, fit_poisson
from marsupial_deploy_ros.planning.learning import DirichletPmf
from marsupial_deploy_ros.planning.priors import poisson, prior_from_spec
from marsupial_deploy_ros.planning.problem import Problem

TINY = lb.LearningConfig(
    passengers=(2,),
    permutations=3,
    weights=(1.0,),
    poisson_weights=(1.0,),
    normal_gamma_weights=(1.0,),
    wrong_start_weights=(1.0,),
)


def _carriers() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(5)
    return {
        c: rng.poisson(lam, n).astype(np.float64)
        for c, lam, n in (("a", 30, 12), ("b", 40, 10), ("c", 25, 14))
    }


def _trials(values: dict[str, np.ndarray], config: lb.LearningConfig) -> dict[str, list[np.ndarray]]:
    """The trials subt_table plays: the recorded order, then seeded permutations (carrier by carrier)."""
    rng = np.random.default_rng(config.seed)
    return {
        c: [v[None, :]] + [rng.permutation(v)[None, :] for _ in range(config.permutations - 1)]
        for c, v in values.items()
    }


def test_orders_splits_the_recorded_order_from_the_random_ones() -> None:
    got = lb._orders(np.array([2.0, 3.0, 5.0]), np.array([4.0, 4.0, 4.0]))
    assert got == pytest.approx((50.0, 100.0))
    recorded, rest = lb._orders(np.array([3.0]), np.array([4.0]))
    assert recorded == pytest.approx(75.0) and math.isnan(rest)


@pytest.fixture(scope="module")
def table() -> dict:
    return lb.subt_table(_carriers(), TINY)


def test_rows_and_case_counts(table: dict) -> None:
    rows = table["table"]
    n_cases = 3 * len(TINY.passengers)
    assert rows["true histogram"]["cases"] == n_cases
    for name in ("borrowed histogram", "learn (dirichlet, weight = its count) from borrowed"):
        assert rows[name]["cases"] == 2 * n_cases  # two borrowed histograms per carrier
    for key in ("mean_pct", "min_pct", "recorded_pct", "random_pct"):
        assert rows["true histogram"][key] == pytest.approx(100.0)
    for scale in ("0.5", "2"):
        assert f"learn (normal_gamma, weight 1, learning: team) from team Poisson fit x {scale}" in rows
    text = lb.markdown({"subt": table}, "cmd")
    assert "| recorded order | random orders |" in text


def test_recorded_and_random_scores_are_the_paired_ratios(table: dict) -> None:
    """Recompute one row independently: the wrong start Poisson fit x 2, from the same trials."""
    values = _carriers()
    trials = _trials(values, TINY)
    recorded, shuffled, overall = [], [], []
    for c, v in values.items():
        for r in TINY.passengers:
            ref = evaluate(
                Problem.stationary([c], r, v.size, fit_histogram(v)), "ssap", trials[c], seed=0
            ).rewards
            wrong = poisson(2.0 * fit_poisson(v).lam)
            got = evaluate(Problem.stationary([c], r, v.size, wrong), "ssap", trials[c], seed=0).rewards
            recorded.append(got[0] / ref[0])
            shuffled.append(got[1:].mean() / ref[1:].mean())
            overall.append(got.mean() / ref.mean())
    row = table["table"]["wrong: Poisson fit x 2"]
    assert row["recorded_pct"] == pytest.approx(100.0 * np.mean(recorded))
    assert row["random_pct"] == pytest.approx(100.0 * np.mean(shuffled))
    assert row["mean_pct"] == pytest.approx(100.0 * np.mean(overall))
    assert row["min_pct"] == pytest.approx(100.0 * np.min(overall))


def test_gain_over_the_fixed_start_is_the_paired_difference(table: dict) -> None:
    """The normal_gamma learner from Poisson fit x 0.5 against that fixed start, recomputed."""
    from marsupial_deploy_ros.planning.learning import normal_gamma

    values = _carriers()
    trials = _trials(values, TINY)
    gains, sems = [], []
    for c, v in values.items():
        lam = 0.5 * fit_poisson(v).lam
        for r in TINY.passengers:

            def play(prior, c=c, r=r, v=v) -> np.ndarray:
                return evaluate(Problem.stationary([c], r, v.size, prior), "ssap", trials[c], seed=0).rewards

            ref = play(fit_histogram(v))
            d = play(normal_gamma(lam, lam, 1.0)) - play(poisson(lam))
            gains.append(100.0 * d.mean() / ref.mean())
            sems.append(100.0 * d.std(ddof=1) / math.sqrt(d.size) / ref.mean())
    row = table["table"]["learn (normal_gamma, weight 1) from Poisson fit x 0.5"]
    assert row["gain_over_start"] == pytest.approx(np.mean(gains))
    assert row["gain_sem"] == pytest.approx(math.sqrt(np.sum(np.square(sems))) / len(sems))
    assert math.isnan(table["table"]["wrong: Poisson fit x 0.5"]["gain_over_start"])
    for name in ("wrong: team Poisson fit x 0.5", "wrong: team Poisson fit x 2"):
        assert table["table"][name]["cases"] == 3 * len(TINY.passengers)
    assert lb._start_of("learn (dirichlet, weight 5) from borrowed (r2)") == "borrowed histogram (r2)"
    assert lb._start_of("learn (normal_gamma, weight 1) from Poisson fit x 2") == "wrong: Poisson fit x 2"
    team = "learn (normal_gamma, weight 1, learning: team) from team Poisson fit x 0.5"
    assert lb._start_of(team) == "wrong: team Poisson fit x 0.5"
    assert lb._start_of("learn (normal_gamma, weight 1) from the true mean and variance") is None


def test_count_weighted_dirichlet_trusts_the_borrowed_histogram_like_its_values() -> None:
    """The borrowed histogram at the pseudo-count of its own values: concentration = the counts."""
    v = _carriers()["b"]
    prior = prior_from_spec({"family": "dirichlet", "values": v.tolist(), "weight": float(v.size)})
    assert isinstance(prior, DirichletPmf)
    support, counts = np.unique(v, return_counts=True)
    assert prior.atoms == pytest.approx(support.tolist())
    assert prior.concentration == pytest.approx(counts.tolist())


def test_moment_fits_match_scipy() -> None:
    """The fixed negative binomial has the values' mean and variance; the log-normal's integer k holds
    the mass of [k - 1/2, k + 1/2) of the log-normal with the log values' mean and SD."""
    from scipy import stats

    v = np.array([120.0, 300, 410, 95, 640, 220, 510, 380, 180, 760])
    support, probs = lb._moment_fit(v, "nbinom").support()
    mean = float(np.dot(support, probs))
    assert mean == pytest.approx(v.mean(), rel=1e-9)
    assert float(np.dot((support - mean) ** 2, probs)) == pytest.approx(v.var(), rel=1e-6)
    support, probs = lb._moment_fit(v, "lognormal").support()
    logs = np.log(v)
    dist = stats.lognorm(logs.std(), scale=math.exp(logs.mean()))
    cdf = np.cumsum(probs)
    for k in (100, 250, 400, 900):
        assert cdf[np.searchsorted(support, k)] == pytest.approx(dist.cdf(k + 0.5), abs=1e-9)
