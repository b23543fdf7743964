"""Measurements of learning the prior and of planning for a random horizon (docs/learning.md).

- ``subt``: each SubT carrier's recorded values, SSAP with (a) its own histogram, (b) a histogram
  borrowed from another carrier, (c) the carrier's Poisson fit scaled by 0.5 and by 2, and (d) (b) and
  (c) as the start of learning (a Dirichlet prior with pseudo-count ``weight`` whose base is that pmf,
  the borrowed histogram also at the pseudo-count of its own values; a ``normal_gamma`` learner), and
  as references fixed Normal, negative binomial and log-normal fits to the carrier's own values.
  Trials: the recorded order and ``permutations - 1`` seeded random orders of the same values (the
  values SSAP assumes exchangeable). Every variant runs on the same trials (paired); scores are % of
  the true-histogram policy's reward, with the paired SEM, and the same ratio on the recorded order
  alone and on the random orders alone.
- ``synthetic``: Poisson worlds with lam drawn from a Gamma hyperprior; SSAP with the true lam,
  with the fixed prior predictive (learning off), learning from the hyperprior, and learning from a
  wrong start (the hyperprior's mean scaled by 0.5 and 2 at the same pseudo-count).
- ``hazard``: the thesis's chapter-3 set-up (Poisson(4), N = 60, R = 3) with a per-stage hazard h:
  hazard-aware SSAP against fixed-N SSAP on the same missions (values and ends), the expected value
  (closed form for the aware policy) and the fraction of missions ending with passengers aboard.
- ``bayes``: small instances with a Dirichlet hyperprior, where the Bayes optimum (the posterior in the
  state, planners.exact.bayes_value) and the exact values of learning and fixed-prior SSAP are computed
  without sampling.
- ``bayes_fleet``: two carriers with conflicts and a shared Dirichlet hyperprior: the exact Bayes
  optimum (planners.exact.BayesSolver) against the planners learning per carrier, per team and not at
  all, on the same trials drawn from the hyperprior.
- ``latency``: decide time of a planner with learning on (prepared between decision points, and cold)
  and off on the same missions, and the preparation's time.
- ``order`` (not in the default parts): whether the SubT recordings are exchangeable in time, and the
  recorded order against random orders for learners started from the carrier's own values.
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from marsupial_deploy_ros.experiments.sweep import evaluate
from marsupial_deploy_ros.planning.evaluation import sample_ends, sample_trials
from marsupial_deploy_ros.planning.problem import Problem

if TYPE_CHECKING:
    from marsupial_deploy_ros.planning.learning import UncertainPrior
    from marsupial_deploy_ros.planning.priors import Prior


@dataclass(frozen=True)
class LearningConfig:
    """What to run (defaults = docs/learning.md)."""

    passengers: tuple[int, ...] = (1, 3, 5)
    permutations: int = 10
    weights: tuple[float, ...] = (1.0, 5.0, 20.0)
    poisson_weights: tuple[float, ...] = (1.0, 20.0)
    normal_gamma_weights: tuple[float, ...] = (1.0, 5.0)
    # normal_gamma pseudo-counts from the Poisson-fit starts (x 0.5, x 2), one carrier and team
    wrong_start_weights: tuple[float, ...] = (0.3, 1.0, 5.0)
    seed: int = 0
    synthetic_trials: int = 300
    synthetic_stages: int = 60
    synthetic_passengers: int = 3
    shape: float = 2.0
    rate: float = 0.25
    hazard_trials: int = 2000
    hazards: tuple[float, ...] = (0.0, 0.02, 0.05, 0.1)
    order_trials: int = 99  # random orders (and draws with replacement) per SubT carrier in ``order``


def _paired(values: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """100 x mean(values) / mean(reference) and its SEM by the delta method over paired trials."""
    ref = float(reference.mean())
    ratio = values / ref
    return 100.0 * float(ratio.mean()), 100.0 * float(
        (values - reference * values.mean() / ref).std(ddof=1) / ref / math.sqrt(values.size)
    )


def _points(diff: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """A paired reward difference in points of the reference's mean reward: 100 x mean(diff) /
    mean(reference) and its SEM."""
    pts = 100.0 / float(reference.mean())
    return pts * float(diff.mean()), pts * float(diff.std(ddof=1)) / math.sqrt(diff.size)


def _orders(values: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    """100 x the reward ratio on the first trial (the recorded order) and on the others (random
    orders; NaN when there are none)."""
    rest = 100.0 * float(values[1:].mean() / reference[1:].mean()) if values.size > 1 else math.nan
    return 100.0 * float(values[0] / reference[0]), rest


def _start_of(name: str) -> str | None:
    """The fixed-prior variant a learning variant starts from (its name in ``subt_table``), or None."""
    if not name.startswith("learn "):
        return None
    start = name.rsplit(" from ", 1)[1]
    if start.startswith("borrowed ("):
        return "borrowed histogram" + start[len("borrowed") :]
    if start.startswith(("Poisson fit x ", "team Poisson fit x ")):
        return "wrong: " + start
    return None


def _rewards(problem: Problem, trials: Sequence[np.ndarray], algorithm: str = "ssap") -> np.ndarray:
    return evaluate(problem, algorithm, list(trials), seed=0).rewards


def _learners(start_mean: float, start_var: float, weights: Sequence[float]) -> dict[float, UncertainPrior]:
    """The normal_gamma learners from a start with this mean and variance, per weight."""
    from marsupial_deploy_ros.planning.learning import normal_gamma

    return {w: normal_gamma(start_mean, max(start_var, 1e-6), w) for w in weights}


def _moment_fit(values: np.ndarray, family: str) -> Prior:
    """A fixed pmf on the integers with the values' moments: ``nbinom`` (negative binomial with their
    mean and variance; Poisson with their mean when the variance is not above it) or ``lognormal``
    (the mean and SD of log values, each integer k holding the mass of [k - 1/2, k + 1/2)), cut where
    less than 1e-12 of the mass is left."""
    from scipy import stats

    from marsupial_deploy_ros.planning.priors import pmf, poisson

    if family == "nbinom":
        m, var = float(values.mean()), float(values.var())
        if var <= m:
            return poisson(m)
        size = m * m / (var - m)
        dist = stats.nbinom(size, size / (size + m))
        k = np.arange(0.0, float(dist.ppf(1.0 - 1e-12)) + 1.0)
        probs = dist.pmf(k)
    else:
        logs = np.log(values[values > 0])
        dist = stats.lognorm(float(logs.std()), scale=math.exp(float(logs.mean())))
        k = np.arange(0.0, math.ceil(float(dist.ppf(1.0 - 1e-12))) + 1.0)
        probs = np.diff(dist.cdf(np.concatenate([[0.0], k + 0.5])))
    keep = probs > 0
    return pmf(k[keep], probs[keep] / probs[keep].sum())


def _team(carriers: list, values: dict, trials: dict, prior_of, r: int) -> dict:
    """Per carrier, the rewards of its own deployments when every carrier learns one shared prior from
    the whole team's values (``learning: team``; no conflicts, each carrier its own recorded stages)."""
    from marsupial_deploy_ros.planning.conflicts import Conflicts

    n_max = max(values[c].size for c in carriers)
    valid = np.zeros((len(carriers), n_max), dtype=bool)
    for i, c in enumerate(carriers):
        valid[i, : values[c].size] = True
    prior = prior_of()
    problem = Problem.stationary(
        list(carriers), r, n_max, prior, Conflicts.none(len(carriers), n_max), valid, learning="team"
    )
    obs = []
    for k in range(len(trials[carriers[0]])):
        t = np.full((len(carriers), n_max), np.nan)
        for i, c in enumerate(carriers):
            t[i, : values[c].size] = trials[c][k][0]
        obs.append(t)
    res = evaluate(problem, "ssap", obs, seed=0)
    out = {c: np.zeros(len(obs)) for c in carriers}
    for k, trial in enumerate(res.trials):
        for i, c in enumerate(carriers):
            out[c][k] = float(np.nansum(np.where(trial.deployments[i], obs[k][i], 0.0)))
    return out


def subt(config: LearningConfig, data=None) -> dict:
    """SubT table: per prior variant, % of the true-histogram policy (mean over carriers, passengers)."""
    from marsupial_deploy_ros.subt.compare import _values, load_recordings

    singles, _team_mission = load_recordings(data)
    return subt_table({c: _values(m) for c, m in singles.items()}, config)


def subt_table(values: dict[str, np.ndarray], config: LearningConfig) -> dict:
    """The SubT table for these carriers' recorded values (in recorded order; at least two carriers)."""
    from marsupial_deploy_ros.planning.fitting import fit_histogram, fit_poisson
    from marsupial_deploy_ros.planning.priors import poisson, prior_from_spec

    carriers = list(values)
    rows: dict[str, list[tuple[float, ...]]] = {}
    cases = []
    rng = np.random.default_rng(config.seed)
    trials = {
        c: [values[c][None, :]]
        + [rng.permutation(values[c])[None, :] for _ in range(config.permutations - 1)]
        for c in carriers
    }
    lams = {c: fit_poisson(values[c]).lam for c in carriers}
    # learning: team from a wrong start, shared by the carriers: the start is the team's Poisson fit scaled
    pooled = np.concatenate([values[c] for c in carriers])
    team_rewards = {}
    team_starts = {}
    for scale in (0.5, 2.0):
        m = fit_poisson(pooled).lam * scale
        team_starts[f"wrong: team Poisson fit x {scale:g}"] = poisson(m)
        for w, prior in _learners(m, m, config.wrong_start_weights).items():
            for r in config.passengers:
                key = f"learn (normal_gamma, weight {w:g}, learning: team) from team Poisson fit x {scale:g}"
                team_rewards[(key, r)] = _team(carriers, values, trials, lambda prior=prior: prior, r)
    for c in carriers:
        v = values[c]
        n = v.size
        lam = lams[c]
        variants = {"true histogram": fit_histogram(v)}
        variants["fixed Normal fit (true mean and variance)"] = prior_from_spec(
            {"family": "normal", "mean": float(v.mean()), "std": float(v.std())}
        )
        variants["fixed negative binomial fit (true mean and variance)"] = _moment_fit(v, "nbinom")
        variants["fixed log-normal fit (true mean and SD of log values)"] = _moment_fit(v, "lognormal")
        for w, prior in _learners(float(v.mean()), float(v.var()), config.normal_gamma_weights).items():
            variants[f"learn (normal_gamma, weight {w:g}) from the true mean and variance"] = prior
        for o in carriers:
            if o == c:
                continue
            variants[f"borrowed histogram ({o})"] = fit_histogram(values[o])
            for w in config.weights:
                variants[f"learn (dirichlet, weight {w:g}) from borrowed ({o})"] = prior_from_spec(
                    {"family": "dirichlet", "values": values[o].tolist(), "weight": w}
                )
            # the borrowed histogram trusted like the values it was estimated from
            variants[f"learn (dirichlet, weight = its count) from borrowed ({o})"] = prior_from_spec(
                {"family": "dirichlet", "values": values[o].tolist(), "weight": float(values[o].size)}
            )
            borrowed_moments = (float(values[o].mean()), float(values[o].var()))
            for w, prior in _learners(*borrowed_moments, config.normal_gamma_weights).items():
                variants[f"learn (normal_gamma, weight {w:g}) from borrowed ({o})"] = prior
        for scale in (0.5, 2.0):
            wrong = poisson(lam * scale)
            variants[f"wrong: Poisson fit x {scale:g}"] = wrong
            sv, sp = wrong.support()
            for w in config.poisson_weights:
                variants[f"learn (dirichlet, weight {w:g}) from Poisson fit x {scale:g}"] = prior_from_spec(
                    {
                        "family": "dirichlet",
                        "support": sv.tolist(),
                        "probs": (sp / sp.sum()).tolist(),
                        "weight": w,
                    }
                )
            for w, prior in _learners(lam * scale, lam * scale, config.wrong_start_weights).items():
                variants[f"learn (normal_gamma, weight {w:g}) from Poisson fit x {scale:g}"] = prior
        for r in config.passengers:
            if r > n:
                continue
            rewards = {
                name: _rewards(Problem.stationary([c], r, n, prior), trials[c])
                for name, prior in variants.items()
            }
            for name, prior in team_starts.items():  # each carrier alone with the team's fixed start
                rewards[name] = _rewards(Problem.stationary([c], r, n, prior), trials[c])
            for (key, rr), per in team_rewards.items():
                if rr == r:
                    rewards[key] = per[c]
            ref = rewards["true histogram"]
            for name, rew in rewards.items():
                key = name.rsplit(" (", 1)[0] if name.endswith(tuple(f"({o})" for o in carriers)) else name
                start = _start_of(name)
                if start is None:
                    gain = (math.nan, math.nan)
                else:  # points of the true-histogram reward gained over the fixed start, paired
                    gain = _points(rew - rewards[start], ref)
                rows.setdefault(key, []).append(_paired(rew, ref) + _orders(rew, ref) + gain)
            cases.append({"carrier": c, "passengers": r, "stages": n, "true_reward": float(ref.mean())})
    table = {}
    for name, vals in rows.items():
        pct, sem, recorded, shuffled, gain, gain_sem = (np.array(col) for col in zip(*vals, strict=True))
        table[name] = {
            "mean_pct": float(pct.mean()),
            "min_pct": float(pct.min()),
            "sem": float(math.sqrt(float((sem**2).sum())) / pct.size),
            "cases": int(pct.size),
            "recorded_pct": float(recorded.mean()),
            "random_pct": float(shuffled.mean()),
            "gain_over_start": float(gain.mean()),
            "gain_sem": float(math.sqrt(float((gain_sem**2).sum())) / pct.size),
        }
    return {"table": table, "cases": cases}


def subt_order(config: LearningConfig, data=None, orders: int = 49) -> dict:
    """Are the SubT recordings exchangeable in time, and what does their order cost learners?

    - ``carriers``: Kendall's tau between each carrier's values and their stage, with scipy's
      two-sided p-value (under exchangeability every order is equally likely and tau is near 0).
    - ``rows``: per case (carrier, passengers R) and learner started from the carrier's own values
      (the ``normal_gamma`` learners from its true mean and variance, and the Dirichlet whose base is
      its own histogram at the weight of its count: a start that is the truth, trusted like the
      values it was estimated from), the reward over that of SSAP with the true histogram on the
      recorded order and on each of ``orders`` seeded random orders (a stream apart from ``subt``'s
      trials); ``rank_p``: the fraction of the ``orders + 1`` orders (the recorded one included) on
      which the learner does no better than on the recorded one, a one-sided permutation p-value
      (under exchangeability the recorded order is one more random order).
    - ``borrowed``: the Dirichlet learner from another carrier's histogram at the weight of its
      count minus the fixed borrowed histogram, in points of the true-histogram policy's reward
      (paired SEM), on those random orders (draws without replacement from the recording, as in
      ``subt``) and on as many draws with replacement (i.i.d. from the carrier's histogram)."""
    from marsupial_deploy_ros.subt.compare import _values, load_recordings

    singles, _team_mission = load_recordings(data)
    return subt_order_table({c: _values(m) for c, m in singles.items()}, config, orders)


def subt_order_table(values: dict[str, np.ndarray], config: LearningConfig, orders: int) -> dict:
    """``subt_order`` for these carriers' recorded values (in recorded order; at least two carriers)."""
    from scipy import stats

    from marsupial_deploy_ros.planning.fitting import fit_histogram
    from marsupial_deploy_ros.planning.priors import prior_from_spec

    def dirichlet_from(v: np.ndarray) -> Prior:
        return prior_from_spec({"family": "dirichlet", "values": v.tolist(), "weight": float(v.size)})

    rng = np.random.default_rng([config.seed, 1])
    carriers, rows = [], []
    borrowed: dict[str, list[tuple[float, float]]] = {"random orders": [], "draws with replacement": []}
    for c, v in values.items():
        tau = stats.kendalltau(np.arange(v.size), v)
        carriers.append(
            {"carrier": c, "values": int(v.size), "tau": float(tau.statistic), "p": float(tau.pvalue)}
        )
        shuffled = [rng.permutation(v)[None, :] for _ in range(orders)]
        draws = [rng.choice(v, v.size)[None, :] for _ in range(orders)]
        learners = {
            f"learn (normal_gamma, weight {w:g}) from the true mean and variance": prior
            for w, prior in _learners(float(v.mean()), float(v.var()), config.normal_gamma_weights).items()
        }
        learners["learn (dirichlet, weight = its count) from the true histogram"] = dirichlet_from(v)
        for r in config.passengers:
            if r > v.size:
                continue

            def rewards(prior: Prior, trials: list, r: int = r, n: int = v.size, c: str = c) -> np.ndarray:
                return _rewards(Problem.stationary([c], r, n, prior), trials)

            truth = fit_histogram(v)
            ref = rewards(truth, [v[None, :], *shuffled])
            for name, prior in learners.items():
                ratio = 100.0 * rewards(prior, [v[None, :], *shuffled]) / ref
                rows.append(
                    {
                        "carrier": c,
                        "passengers": r,
                        "learner": name,
                        "recorded_pct": float(ratio[0]),
                        "random_median_pct": float(np.median(ratio[1:])),
                        "random_min_pct": float(ratio[1:].min()),
                        "rank_p": float((ratio <= ratio[0]).sum() / ratio.size),
                    }
                )
            refs = {"random orders": ref[1:], "draws with replacement": rewards(truth, draws)}
            for o in values:
                if o == c:
                    continue
                for kind, trials in (("random orders", shuffled), ("draws with replacement", draws)):
                    d = rewards(dirichlet_from(values[o]), trials) - rewards(fit_histogram(values[o]), trials)
                    borrowed[kind].append(_points(d, refs[kind]))
    summary = {
        kind: {
            "points": float(np.mean([m for m, _ in cells])),
            "sem": float(math.sqrt(sum(e * e for _, e in cells)) / len(cells)),
            "cases": len(cells),
        }
        for kind, cells in borrowed.items()
    }
    return {"orders": orders, "carriers": carriers, "rows": rows, "borrowed": summary}


def synthetic(config: LearningConfig) -> dict:
    """Synthetic Poisson worlds, lam ~ Gamma(shape, rate): % of the true-lam policy."""
    from marsupial_deploy_ros.planning.learning import poisson_gamma
    from marsupial_deploy_ros.planning.priors import poisson

    hyper = poisson_gamma(config.shape, config.rate)
    N, R = config.synthetic_stages, config.synthetic_passengers
    rng = np.random.default_rng(config.seed)
    lams = rng.gamma(config.shape, 1.0 / config.rate, config.synthetic_trials)
    lams = np.maximum(lams, 1e-6)
    trials = [rng.poisson(lam, N).astype(np.float64)[None, :] for lam in lams]
    true = np.array(
        [
            _rewards(Problem.stationary(1, R, N, poisson(float(lam))), [t])[0]
            for lam, t in zip(lams, trials, strict=True)
        ]
    )
    variants = {
        "fixed prior predictive (learning off)": Problem.stationary(1, R, N, hyper, learning="off"),
        "learning from the hyperprior": Problem.stationary(1, R, N, hyper),
    }
    for scale in (0.5, 2.0):
        wrong = poisson_gamma(config.shape, config.rate / scale)  # same pseudo-count, mean x scale
        variants[f"fixed wrong start (mean x {scale:g})"] = Problem.stationary(1, R, N, wrong, learning="off")
        variants[f"learning from wrong start (mean x {scale:g})"] = Problem.stationary(1, R, N, wrong)
    table = {"true lam": {"mean_pct": 100.0, "sem": 0.0, "mean_reward": float(true.mean())}}
    for name, prob in variants.items():
        rew = _rewards(prob, trials)
        pct, sem = _paired(rew, true)
        table[name] = {"mean_pct": pct, "sem": sem, "mean_reward": float(rew.mean())}
    return {"table": table, "trials": len(trials), "stages": N, "passengers": R}


def hazard(config: LearningConfig) -> dict:
    """Chapter-3 set-up with a hazard: aware vs fixed-N SSAP on the same missions."""
    from marsupial_deploy_ros.planning.priors import poisson
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    N, R, lam = 60, 3, 4.0
    rows = []
    base = Problem.stationary(1, R, N, poisson(lam))
    trials = sample_trials(base, config.hazard_trials, config.seed)
    for h in config.hazards:
        aware = Problem.stationary(1, R, N, poisson(lam), hazard=h)
        ends = sample_ends(aware, len(trials), config.seed)
        res_a = evaluate(aware, "ssap", trials, seed=config.seed, ends=ends)
        res_f = evaluate(base, "ssap", trials, seed=config.seed, ends=ends)
        a, f = res_a.rewards, res_f.rewards
        d = a - f
        closed = compute_thresholds(poisson(lam), N, R, survival=1.0 - h if h else None).expected_value
        rows.append(
            {
                "hazard": h,
                "aware_mean": float(a.mean()),
                "aware_sem": float(a.std(ddof=1) / math.sqrt(a.size)),
                "aware_closed_form": float(closed),
                "fixed_mean": float(f.mean()),
                "fixed_sem": float(f.std(ddof=1) / math.sqrt(f.size)),
                "gain": float(d.mean()),
                "gain_sem": float(d.std(ddof=1) / math.sqrt(d.size)),
                "aware_aboard_pct": 100.0 * float(np.mean([t.aboard[0] > 0 for t in res_a.trials])),
                "fixed_aboard_pct": 100.0 * float(np.mean([t.aboard[0] > 0 for t in res_f.trials])),
            }
        )
    return {"rows": rows, "trials": len(trials), "stages": N, "passengers": R, "lam": lam}


def bayes(instances: Sequence[tuple[int, int]] = ((6, 2), (8, 2), (8, 3), (10, 3))) -> dict:
    """Exact values under the hyperprior Dirichlet(0.5 x 5) on {0, 1, 2, 4, 8}: % of the Bayes optimum."""
    from marsupial_deploy_ros.planning.learning import dirichlet
    from marsupial_deploy_ros.planning.planners.exact import bayes_value
    from marsupial_deploy_ros.planning.ssap import compute_thresholds

    prior = dirichlet([0, 1, 2, 4, 8], [0.5] * 5)
    rows = []
    for n_stages, r in instances:
        fixed_th = compute_thresholds(prior, n_stages, r)
        best = bayes_value(prior, n_stages, r)
        learn = bayes_value(
            prior,
            n_stages,
            r,
            policy=lambda post, n, k, x: bool(x > compute_thresholds(post, n, k).table[n, k]),
        )
        fixed = bayes_value(
            prior, n_stages, r, policy=lambda post, n, k, x, th=fixed_th: bool(x > th.table[n, k])
        )
        rows.append(
            {
                "stages": n_stages,
                "passengers": r,
                "bayes_optimum": best,
                "learning_ssap": learn,
                "fixed_ssap": fixed,
                "learning_pct": 100 * learn / best,
                "fixed_pct": 100 * fixed / best,
            }
        )
    return {"prior": prior.to_spec(), "rows": rows}


def bayes_fleet(
    instances: Sequence[tuple[int, tuple[int, ...]]] = ((4, (1, 1)), (5, (1, 2)), (6, (2, 2))),
    trials: int = 400,
    seed: int = 0,
    algorithms: Sequence[str] = ("ssap", "ssap_conflict", "rollout_ssap"),
) -> dict:
    """Two carriers sharing the hyperprior Dirichlet(0.5 x 5) on {0, 1, 2, 4, 8} (one world per trial,
    drawn from it), carrier b's stage j + 1 overlapping carrier a's stage j (j = 0, 2, 4, ...): the
    exact Bayes optimum (planners.exact.BayesSolver), and on the same sampled trials the exact planner (that
    optimum's policy) and each planner learning from its own carrier's values, from the team's, and
    with the fixed prior predictive (learning off): mean reward, and % of the Bayes optimum as the
    ratio to the exact planner's reward on the same trials (its expectation is the optimum), with the
    paired SEM."""
    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.learning import dirichlet
    from marsupial_deploy_ros.planning.planners.exact import BayesSolver

    prior = dirichlet([0, 1, 2, 4, 8], [0.5] * 5)
    rows = []
    for n_stages, passengers in instances:
        overlaps = [((0, j), (1, j + 1)) for j in range(0, n_stages - 1, 2)]
        conflicts = Conflicts.from_overlaps(overlaps, 2, n_stages)
        valid = np.ones((2, n_stages), dtype=bool)

        def make(
            learning: str, n_stages: int = n_stages, passengers=passengers, conflicts=conflicts, valid=valid
        ):
            priors = ((prior,) * n_stages,) * 2
            return Problem(("a", "b"), passengers, n_stages, priors, conflicts, valid, learning=learning)

        problems = {mode: make(mode) for mode in ("carrier", "team", "off")}
        t0 = time.perf_counter()
        optimum = BayesSolver(problems["carrier"]).initial_value()
        solve_s = time.perf_counter() - t0
        obs = sample_trials(problems["carrier"], trials, seed)
        reference = _rewards(problems["carrier"], obs, "exact")
        cases = [("exact", "carrier")] + [(a, m) for a in algorithms for m in ("carrier", "team", "off")]
        for alg, mode in cases:
            got = reference if alg == "exact" else _rewards(problems[mode], obs, alg)
            pct, sem = _paired(got, reference)
            rows.append(
                {
                    "stages": n_stages,
                    "passengers": list(passengers),
                    "bayes_optimum": optimum,
                    "solve_seconds": solve_s,
                    "algorithm": alg,
                    "learning": "bayes" if alg == "exact" else mode,
                    "mean_reward": float(got.mean()),
                    "sem_reward": float(got.std(ddof=1) / math.sqrt(got.size)),
                    "pct_of_optimum": pct,  # of the exact planner's reward on the same trials
                    "sem_pct": sem,
                }
            )
    return {"prior": prior.to_spec(), "trials": trials, "rows": rows}


def latency(
    algorithms: Sequence[str] = ("ssap", "ssap_conflict", "rollout_ssap", "mcts_ssap"),
    overlaps: int = 10,
    trials: int = 10,
    iterations: int = 2000,
    seed: int = 0,
    learners: Sequence[str] = (
        "poisson_gamma:shape=8,rate=2",
        "cmp_refit:lam=4,nu=1,weight=10",
        "cmp_refit:lam=4,nu=1,weight=10@team",
    ),
) -> list[dict]:
    """Median decide time per learning prior and algorithm on the thesis's Fig. 4.2 instance (4 carriers
    x 3 passengers x 10 stages, ``overlaps`` overlaps) with the prior Poisson(4) fixed and with each of
    ``learners`` (specs, predictive mean 4 before any value) learning from each carrier's values
    (``spec@team``: from the whole team's, ``learning: team``), on the same missions (drawn from
    poisson_gamma(8, 2)). Learning is timed twice: ``prepared``, with ``evaluation.prepare_stage``
    run before the first decision (``prepare_start_ms``) and after each decision (as the planner
    node does between decision points; its own time is ``prepare_ms``, the median per stage), and
    ``cold``, without it. Each
    (learner, algorithm) gets fresh problems (the posterior tables are cached across its missions)
    and each run of a mission its own memo of posteriors, empty at the start; the stages of a
    mission are stepped together, the three decisions of a stage back to back (their order rotating
    by mission) after the previous stage's preparation, so that they meet the same machine state.
    The decisions of the prepared and the cold runs are compared (``same_decisions``). The very
    first decision (``*_first_decision_ms``) computes the fixed prior's table, or warms up the
    posterior tables (cold), or reads the prepared ones."""
    from marsupial_deploy_ros.experiments.instances import fig42_problem
    from marsupial_deploy_ros.planning.evaluation import (
        before_start,
        decide_stage,
        prepare_last,
        prepare_stage,
        stage_state,
    )
    from marsupial_deploy_ros.planning.learning import poisson_gamma, use_memo
    from marsupial_deploy_ros.planning.planner import make_planner
    from marsupial_deploy_ros.planning.priors import parse_prior

    def with_prior(fixed: Problem, learner, learning: str = "carrier") -> Problem:
        priors = tuple((learner,) * fixed.stages for _ in fixed.carriers)
        return Problem(
            fixed.carriers,
            fixed.passengers,
            fixed.stages,
            priors,
            fixed.conflicts,
            fixed.valid,
            learning=learning,
        )

    base = fig42_problem(overlaps, seed)
    obs = sample_trials(with_prior(base, poisson_gamma(8.0, 2.0)), trials, seed)
    out = []
    kept = use_memo(OrderedDict())
    try:
        for name in learners:
            spec, _, mode = name.partition("@")
            labels = ("fixed", "cold", "prepared") + (("spread",) if mode == "team" else ())
            for alg in algorithms:
                learner = parse_prior(spec)
                problems = {"fixed": fig42_problem(overlaps, seed)}
                for label in labels[1:]:
                    problems[label] = with_prior(problems["fixed"], learner, mode or "carrier")
                its = iterations if alg.startswith("mcts") else None
                times: dict[str, list[float]] = {label: [] for label in labels}
                prep: list[float] = []
                prep_start: list[float] = []
                prep_last: list[float] = []
                same = spread_same = True
                for i, t in enumerate(obs):
                    memos: dict = {label: OrderedDict() for label in labels}  # each run's own, empty
                    planners = {label: make_planner(alg, seed=seed + i, iterations=its) for label in labels}
                    dep = {label: np.zeros(t.shape, dtype=bool) for label in labels}
                    k = i % len(labels)
                    order = labels[k:] + labels[:k]
                    use_memo(memos["prepared"])
                    t0 = time.perf_counter()
                    prepare_stage(
                        problems["prepared"], planners["prepared"], before_start(problems["prepared"])
                    )
                    prep_start.append(time.perf_counter() - t0)
                    if "spread" in labels:
                        use_memo(memos["spread"])
                        prepare_stage(
                            problems["spread"], planners["spread"], before_start(problems["spread"])
                        )
                    for j in range(base.stages):
                        if "spread" in labels:  # the stage's last point comes after the others
                            use_memo(memos["spread"])
                            late = np.flatnonzero(base.valid[:, j])
                            m = int(late[(i + j) % late.size])
                            early = t.copy()
                            early[m, j] = np.nan
                            part = stage_state(problems["spread"], early, dep["spread"], j)
                            part.valid[m, j] = base.valid[m, j]
                            t0 = time.perf_counter()
                            prepare_last(problems["spread"], planners["spread"], part, m)
                            prep_last.append(time.perf_counter() - t0)
                        states = {}
                        for label in order:
                            prob = problems[label]
                            use_memo(memos[label])
                            states[label] = stage_state(prob, t, dep[label], j)
                            t0 = time.perf_counter()
                            dep[label][:, j] = decide_stage(prob, planners[label], states[label])
                            times[label].append(time.perf_counter() - t0)
                        if j + 1 < base.stages:
                            use_memo(memos["prepared"])
                            t0 = time.perf_counter()
                            prepare_stage(problems["prepared"], planners["prepared"], states["prepared"])
                            prep.append(time.perf_counter() - t0)
                            if "spread" in labels:
                                use_memo(memos["spread"])
                                prepare_stage(problems["spread"], planners["spread"], states["spread"])
                    same = same and bool(np.array_equal(dep["cold"], dep["prepared"]))
                    if "spread" in labels:
                        spread_same = spread_same and bool(np.array_equal(dep["cold"], dep["spread"]))
                med = {label: 1e3 * float(np.median(secs)) for label, secs in times.items()}
                used = {}
                for label in labels[2:]:  # the share of the posterior updates taken prepared
                    refitted, taken = problems[label].tables.posteriors.updates
                    used[label] = 100.0 * taken / (refitted + taken) if refitted + taken else None
                out.append(
                    {
                        "algorithm": alg,
                        "learner": spec.split(":")[0] + (f" ({mode})" if mode else ""),
                        "fixed_ms": med["fixed"],
                        "learning_ms": med["prepared"],
                        "learning_cold_ms": med["cold"],
                        "prepare_ms": 1e3 * float(np.median(prep)),
                        "prepare_start_ms": 1e3 * float(np.median(prep_start)),
                        "fixed_first_decision_ms": 1e3 * times["fixed"][0],
                        "learning_first_decision_ms": 1e3 * times["prepared"][0],
                        "cold_first_decision_ms": 1e3 * times["cold"][0],
                        "ratio": med["prepared"] / med["fixed"],
                        "cold_ratio": med["cold"] / med["fixed"],
                        "same_decisions": same,
                        "prepared_pct": used["prepared"],
                    }
                )
                if "spread" in labels:
                    out.append(
                        {
                            **out[-1],
                            "learner": out[-1]["learner"][:-1] + ", last point late)",
                            "learning_ms": med["spread"],
                            "prepare_ms": 1e3 * float(np.median(prep_last)),
                            "learning_first_decision_ms": 1e3 * times["spread"][0],
                            "ratio": med["spread"] / med["fixed"],
                            "same_decisions": spread_same,
                            "prepared_pct": used["spread"],
                        }
                    )
    finally:
        use_memo(kept)
    return out


def markdown(results: dict, command: str) -> str:
    """The docs/learning.md tables."""
    lines = [f"Regenerate: `{command}` ({results.get('wall_seconds', 0):.0f} s).", ""]
    if "subt" in results:
        lines += [
            "| prior (SSAP, one carrier, SubT) | % of true-histogram policy | min over cases | SEM | cases "
            "| recorded order | random orders | vs fixed start (points, paired SEM) |",
            "|---|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for name, row in results["subt"]["table"].items():
            gain = row.get("gain_over_start", math.nan)
            vs_start = "" if math.isnan(gain) else f"{gain:+.1f} ± {row['gain_sem']:.1f}"
            cells = (
                f"{row['mean_pct']:.1f} | {row['min_pct']:.1f} | {row['sem']:.1f} | {row['cases']}"
                f" | {row.get('recorded_pct', math.nan):.1f} | {row.get('random_pct', math.nan):.1f}"
                f" | {vs_start}"
            )
            lines.append(f"| {name} | {cells} |")
        lines.append("")
    if "synthetic" in results:
        s = results["synthetic"]
        lines += [
            f"Synthetic Poisson worlds (lam ~ hyperprior), N = {s['stages']}, R = {s['passengers']}, "
            f"{s['trials']} worlds:",
            "",
            "| policy | % of true-lam policy | SEM (paired) | mean reward |",
            "|---|---:|---:|---:|",
        ]
        for name, row in s["table"].items():
            lines.append(f"| {name} | {row['mean_pct']:.1f} | {row['sem']:.1f} | {row['mean_reward']:.2f} |")
        lines.append("")
    if "hazard" in results:
        hz = results["hazard"]
        lines += [
            f"Hazard, chapter-3 set-up (Poisson({hz['lam']:g}), N = {hz['stages']}, R = {hz['passengers']}), "
            f"{hz['trials']} missions (same values and ends for both policies):",
            "",
            "| hazard h | aware SSAP | closed form | fixed-N SSAP | gain (paired) | ended with passengers:"
            " aware | fixed-N |",
            "|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for r in hz["rows"]:
            aware = f"{r['aware_mean']:.3f} ± {r['aware_sem']:.3f}"
            fixed = f"{r['fixed_mean']:.3f} ± {r['fixed_sem']:.3f}"
            gain = f"{r['gain']:+.3f} ± {r['gain_sem']:.3f}"
            lines.append(
                f"| {r['hazard']:g} | {aware} | {r['aware_closed_form']:.3f} | {fixed} | {gain} | "
                f"{r['aware_aboard_pct']:.1f}% | {r['fixed_aboard_pct']:.1f}% |"
            )
        lines.append("")
    if "bayes" in results:
        lines += [
            "Exact values under a Dirichlet hyperprior (concentration 0.5 on {0, 1, 2, 4, 8}), one carrier:",
            "",
            "| N | R | Bayes optimum | learning SSAP | % | fixed-prior SSAP | % |",
            "|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for r in results["bayes"]["rows"]:
            head = (
                f"| {r['stages']} | {r['passengers']} | {r['bayes_optimum']:.4f} | {r['learning_ssap']:.4f}"
            )
            lines.append(f"{head} | {r['learning_pct']:.1f} | {r['fixed_ssap']:.4f} | {r['fixed_pct']:.1f} |")
        lines.append("")
    if "bayes_fleet" in results:
        bf = results["bayes_fleet"]
        lines += [
            "Two carriers (b's stage j + 1 overlaps a's stage j, j = 0, 2, ...), one Dirichlet(0.5 x 5) "
            f"world on {{0, 1, 2, 4, 8}} per trial, {bf['trials']} trials (the same for every row):",
            "",
            "| N | R | Bayes optimum | policy | learning | mean reward | % of Bayes optimum | SEM (paired) |",
            "|---:|---|---:|---|---|---:|---:|---:|",
        ]
        for r in bf["rows"]:
            head = f"| {r['stages']} | {','.join(map(str, r['passengers']))} | {r['bayes_optimum']:.3f}"
            mean = f"{r['mean_reward']:.3f} ± {r['sem_reward']:.3f}"
            lines.append(
                f"{head} | {r['algorithm']} | {r['learning']} | {mean}"
                f" | {r['pct_of_optimum']:.1f} | {r['sem_pct']:.1f} |"
            )
        lines.append("")
    if "order" in results:
        od = results["order"]
        lines += [
            "| carrier | values | Kendall tau (value vs stage) | p |",
            "|---|---:|---:|---:|",
        ]
        for r in od["carriers"]:
            lines.append(f"| {r['carrier']} | {r['values']} | {r['tau']:+.3f} | {r['p']:.1e} |")
        lines += [
            "",
            f"| carrier | R | learner (started right) | recorded order (%) | {od['orders']} random orders: "
            "median (%) | min (%) | rank p (recorded among all) |",
            "|---|---:|---|---:|---:|---:|---:|",
        ]
        for r in od["rows"]:
            lines.append(
                f"| {r['carrier']} | {r['passengers']} | {r['learner']} | {r['recorded_pct']:.1f} "
                f"| {r['random_median_pct']:.1f} | {r['random_min_pct']:.1f} | {r['rank_p']:.2f} |"
            )
        lines += [
            "",
            "| learn (dirichlet, weight = its count) from borrowed, against the fixed borrowed histogram "
            "| points (paired SEM) | cases |",
            "|---|---:|---:|",
        ]
        for kind, b in od["borrowed"].items():
            lines.append(f"| {od['orders']} {kind} | {b['points']:+.2f} ± {b['sem']:.2f} | {b['cases']} |")
        lines.append("")
    if "latency" in results:
        lines += [
            "| planner | learning prior | decide, fixed prior (ms) | decide, learning, prepared (ms) | ratio "
            "| decide, learning, cold (ms) | ratio | prepare, per stage (ms) | prepare, start (ms) "
            "| same decisions | prepared posteriors used (%) "
            "| first decision, fixed / prepared / cold (ms) |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|",
        ]
        for r in results["latency"]:
            first = (
                f"{r['fixed_first_decision_ms']:.1f} / {r['learning_first_decision_ms']:.1f}"
                f" / {r['cold_first_decision_ms']:.1f}"
            )
            lines.append(
                f"| {r['algorithm']} | {r['learner']} | {r['fixed_ms']:.2f} "
                f"| {r['learning_ms']:.2f} | {r['ratio']:.2f} "
                f"| {r['learning_cold_ms']:.2f} | {r['cold_ratio']:.2f} | {r['prepare_ms']:.2f} "
                f"| {r['prepare_start_ms']:.2f} | {'yes' if r['same_decisions'] else 'no'} "
                f"| {'–' if r['prepared_pct'] is None else format(r['prepared_pct'], '.0f')} | {first} |"
            )
        lines.append("")
    return "\n".join(lines)


def run(parts: Sequence[str], config: LearningConfig) -> dict:
    """Run the named parts (subt, synthetic, hazard, bayes, bayes_fleet, latency, order) and time the
    whole."""
    t0 = time.perf_counter()
    out: dict = {}
    for part in parts:
        if part == "subt":
            out["subt"] = subt(config)
        elif part == "synthetic":
            out["synthetic"] = synthetic(config)
        elif part == "hazard":
            out["hazard"] = hazard(config)
        elif part == "bayes":
            out["bayes"] = bayes()
        elif part == "bayes_fleet":
            out["bayes_fleet"] = bayes_fleet(seed=config.seed)
        elif part == "latency":
            out["latency"] = latency(seed=config.seed)
        elif part == "order":
            out["order"] = subt_order(config, orders=config.order_trials)
    out["wall_seconds"] = time.perf_counter() - t0
    return out


__all__ = [
    "LearningConfig",
    "bayes",
    "bayes_fleet",
    "hazard",
    "latency",
    "markdown",
    "run",
    "subt",
    "subt_order",
    "subt_order_table",
    "subt_table",
    "synthetic",
]
