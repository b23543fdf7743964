"""Problem / StageState (the rules that follow from a state are tested in test_stage_view.py)."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.priors import normal, poisson
from marsupial_deploy_ros.planning.problem import Problem, check_passengers_fit
from marsupial_deploy_ros.planning.ssap import compute_thresholds

NAN = np.nan


def make(valid=None, passengers=2, carriers=("a", "b", "c"), stages=5):
    return Problem.stationary(
        list(carriers), passengers, stages, {"family": "poisson", "lam": 3.0}, valid=valid
    )


def test_stationary_builds_shared_priors_and_defaults():
    p = make()
    assert p.carriers == ("a", "b", "c") and p.stages == 5 and p.n_carriers == 3
    np.testing.assert_array_equal(p.passengers, [2, 2, 2])
    assert p.valid.shape == (3, 5) and p.valid.all()
    assert p.is_stationary
    assert all(prior is p.priors[0][0] for row in p.priors for prior in row)
    assert not p.conflicts.any
    assert p.carrier_index("b") == 1
    with pytest.raises(PlanningError, match=r"^carrier: unknown carrier 'z' \(carriers: a, b, c\)$"):
        p.carrier_index("z")
    q = Problem.stationary(2, {"0": 1, "1": 3}, 4, poisson(2.0))
    assert q.carriers == ("0", "1")
    np.testing.assert_array_equal(q.passengers, [1, 3])
    r = Problem.stationary(["x", "y"], [1, 2], 3, [poisson(1.0), normal(2.0, 1.0)])
    assert r.priors[1][0].mean() == 2.0 and not r.is_stationary


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"passengers": 6}, r"^passengers\.a: 6 passengers but only 5 valid stages$"),
        ({"passengers": -1}, r"^passengers: must be >= 0"),
        ({"passengers": {"a": 1, "b": 1}}, r"^passengers\.c: missing$"),
        (
            {"passengers": {"a": 1, "b": 1, "c": 1, "d": 1}},
            r"^passengers: unknown carrier 'd' \(carriers: a, b, c\)$",
        ),
        ({"passengers": [1, 2]}, r"^passengers: 2 values given for 3 carriers$"),
        ({"passengers": 1.5}, r"^passengers: must be an integer"),
        ({"carriers": ("a", "a")}, r"^carriers: duplicate carrier id 'a'$"),
        ({"carriers": ()}, r"^carriers: must list at least one carrier$"),
        ({"stages": 0}, r"^stages: must be an integer >= 1"),
    ],
)
def test_problem_errors(kwargs, message):
    with pytest.raises(PlanningError, match=message):
        make(**kwargs)


def test_passengers_checked_against_the_valid_schedule():
    valid = np.ones((3, 5), dtype=bool)
    valid[1, :4] = False
    with pytest.raises(PlanningError, match=r"^passengers\.b: 2 passengers but only 1 valid stages$"):
        make(valid=valid)


def test_check_passengers_fit_counts_the_marked_stages():
    # The one rule the problem and the hindsight planners apply: passengers <= the stages marked.
    check_passengers_fit("a", 2, np.array([True, False, True]))  # as many as marked: accepted
    check_passengers_fit("a", 0, np.zeros(3, dtype=bool))
    with pytest.raises(PlanningError, match=r"^passengers\.a: 3 passengers but only 2 valid stages$"):
        check_passengers_fit("a", 3, np.array([True, False, True]))
    with pytest.raises(PlanningError, match=r"^passengers\.r1: 1 passengers but only 0 valid stages$"):
        check_passengers_fit("r1", np.int64(1), np.zeros(4, dtype=bool))


def test_initial_state_observe_and_after():
    valid = np.ones((3, 5), dtype=bool)
    valid[2, 0] = False
    p = make(valid=valid)
    s = p.initial_state(np.array([4.0, NAN, 7.0]))
    assert s.stage == 0 and not s.done
    # NaN makes b invalid now; c is invalid by schedule so its value is dropped.
    np.testing.assert_array_equal(s.valid[:, 0], [True, False, False])
    np.testing.assert_array_equal(s.values_now(), [4.0, NAN, NAN])
    assert np.all(np.isnan(s.observed[:, 1:]))
    np.testing.assert_array_equal(s.remaining, [2, 2, 2])
    np.testing.assert_array_equal(s.remaining_valid(), [5, 4, 4])
    assert not p.valid[2, 0] and p.valid[1, 0]  # the schedule itself is untouched
    s1 = s.after(np.array([True, False, False]), np.array([1.0, 2.0, 3.0]))
    assert s1.stage == 1
    np.testing.assert_array_equal(s1.deployed[:, 0], [True, False, False])
    np.testing.assert_array_equal(s1.remaining, [1, 2, 2])
    np.testing.assert_array_equal(s1.observed[:, 1], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(s1.observed[:, 0], s.observed[:, 0])
    assert not s.deployed.any()  # states are values: after() copies
    s2 = s1.after(np.zeros(3, bool), np.array([5.0, 5.0, 5.0]), np.array([True, False, True]))
    np.testing.assert_array_equal(s2.valid[:, 2], [True, False, True])
    assert np.isnan(s2.observed[1, 2])
    end = s2
    for _ in range(3):
        end = end.after(np.zeros(3, bool))
    assert end.stage == 5 and end.done
    with pytest.raises(PlanningError, match="action: must have 3 entries"):
        s.after(np.zeros(2, bool))
    with pytest.raises(PlanningError, match="observed: must have 3 values"):
        p.initial_state(np.zeros(4))


def test_problem_thresholds_follow_the_schedule():
    valid = np.ones((2, 6), dtype=bool)
    valid[1, [0, 3]] = False
    p = Problem.stationary(["a", "b"], 2, 6, poisson(3.0), valid=valid)
    np.testing.assert_allclose(p.thresholds(0).table, compute_thresholds(poisson(3.0), 6, 2).table)
    np.testing.assert_allclose(p.thresholds(1).table, compute_thresholds(poisson(3.0), 4, 2).table)
    assert p.thresholds(1) is p.thresholds(1)  # cached


def test_problem_validates_shapes():
    pr = poisson(1.0)
    with pytest.raises(PlanningError, match=r"^priors: must be 2 rows of 3 priors$"):
        Problem(("a", "b"), np.array([1, 1]), 3, ((pr,) * 3,), Conflicts.none(2, 3))
    with pytest.raises(PlanningError, match=r"^conflicts: built for 2 carriers x 4 stages"):
        Problem(("a", "b"), np.array([1, 1]), 3, ((pr,) * 3,) * 2, Conflicts.none(2, 4))
    with pytest.raises(PlanningError, match=r"^valid: must have shape \(2, 3\)"):
        Problem(
            ("a", "b"), np.array([1, 1]), 3, ((pr,) * 3,) * 2, Conflicts.none(2, 3), np.ones((2, 2), bool)
        )
