"""instances: the random small-instance generator's ranges, seeding and prior; the Fig. 4.2 set-up."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from marsupial_deploy_ros.experiments.instances import (
    describe,
    fig42_problem,
    random_instance,
    random_instances,
    truncated_poisson,
)
from marsupial_deploy_ros.planning.errors import PlanningError


def test_random_instances_respect_the_issue_ranges():
    lams = []
    for prob in random_instances(60, seed=0):
        C, N = len(prob.carriers), prob.stages
        assert 2 <= C <= 3 and 5 <= N <= 7
        assert len(set(prob.passengers.tolist())) == 1 and 1 <= prob.passengers[0] <= 3
        assert 3 <= len(prob.conflicts.overlaps) <= 5
        for overlap in prob.conflicts.overlaps:
            carriers = [c for c, _ in overlap]
            assert len(carriers) == len(set(carriers)) >= 2  # distinct carriers, no self-conflict
        values, probs = prob.priors[0][0].support()
        assert len(values) == 10 and probs.sum() == pytest.approx(1.0)
        lams.append(float(np.dot(values, probs)))
    assert 1.9 < min(lams) and max(lams) < 4.1


def test_seeded_and_distinct():
    a, b, c = random_instance(5), random_instance(5), random_instance(6)
    assert describe(a) == describe(b)
    assert describe(a) != describe(c)


def test_truncated_poisson_is_the_renormalised_top_ten():
    prior = truncated_poisson(3.0)
    values, probs = prior.support()
    x = np.arange(40)
    p = stats.poisson.pmf(x, 3.0)
    top = np.sort(np.argsort(-p)[:10])
    assert values.tolist() == top.tolist()
    assert probs == pytest.approx(p[top] / p[top].sum())
    with pytest.raises(PlanningError, match="lam"):
        truncated_poisson(0.0)


def test_fig42_setup():
    prob = fig42_problem(10, seed=3)
    assert len(prob.carriers) == 4 and prob.stages == 10 and prob.passengers.tolist() == [3] * 4
    assert len(prob.conflicts.overlaps) == 10 and prob.conflicts.any
    assert prob.priors[0][0].to_spec() == {"family": "poisson", "lam": 4.0}
    assert describe(fig42_problem(10, seed=3)) == describe(prob)
    assert not fig42_problem(0).conflicts.any
    with pytest.raises(PlanningError, match="overlaps"):
        fig42_problem(-1)


def test_fig42_overlaps_follow_the_thesis_definition():
    """2..C points of distinct carriers at uniformly random stages; k + 1 overlaps extend k's."""
    sizes = set()
    for seed in range(20):
        prob = fig42_problem(20, seed=seed)
        for overlap in prob.conflicts.overlaps:
            carriers = [c for c, _ in overlap]
            assert len(carriers) == len(set(carriers)) and 2 <= len(carriers) <= 4
            assert all(0 <= j < 10 for _, j in overlap)
            sizes.add(len(carriers))
        fewer = fig42_problem(5, seed=seed).conflicts.overlaps
        assert set(fewer) <= set(prob.conflicts.overlaps)
    assert sizes == {2, 3, 4}
    capped = fig42_problem(50, seed=1, carriers=20, stages=30, max_size=3)
    assert max(len(o) for o in capped.conflicts.overlaps) <= 3
