"""Problem pinned where a change would go unnoticed elsewhere: per-stage thresholds over the valid
schedule against a brute-force stopping program, joint-action order and limits, constructor limits,
and the state transitions' copies."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from per_carrier_hazard import CARRIERS, HORIZONS, SPEC, UNKNOWN, UNKNOWN_MESSAGE
from pin_helpers import BIG, NEG, message, single_carrier_dp

from marsupial_deploy_ros.planning import stage_view as stage_view_module
from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError, brief
from marsupial_deploy_ros.planning.priors import pmf, poisson
from marsupial_deploy_ros.planning.problem import MAX_STAGES, Problem, StageState
from marsupial_deploy_ros.planning.stage_view import StageView


def feasible_joint_actions(prob, state):
    return StageView.of(prob, state).joint_actions()


def forced_mask(prob, state):
    return StageView.of(prob, state).forced


def allowed_mask(prob, state):
    return StageView.of(prob, state).allowed


def per_stage(valid=None):
    rows = []
    for c in range(2):
        rows.append(tuple(pmf([b, b + 4], [0.6, 0.4]) for b in (50.0, 0.0, 20.0, 90.0, 5.0)[c:] + (1.0,) * c))
    return Problem(("a", "b"), np.array([2, 1]), 5, tuple(rows), Conflicts.none(2, 5), valid)


@pytest.mark.parametrize("gaps", [False, True])
def test_per_stage_thresholds_follow_each_stages_prior_over_the_schedule(gaps):
    valid = None
    if gaps:
        valid = np.ones((2, 5), dtype=bool)
        valid[0, 1] = valid[1, 3] = False
    prob = per_stage(valid)
    assert not prob.is_stationary
    for c in range(2):
        stages = np.flatnonzero(prob.valid[c])
        supports = [tuple(map(list, prob.priors[c][j].support())) for j in stages]
        r_max = int(prob.passengers[c])
        value, threshold = single_carrier_dp(supports, r_max)
        th = prob.thresholds(c)
        n_max = len(stages)
        assert th.table.shape == (n_max + 1, r_max + 1)
        for n in range(1, n_max + 1):
            for r in range(1, r_max + 1):
                want = threshold(n_max - n, r)
                assert th.table[n, r] == (want if math.isinf(want) else pytest.approx(want)), (c, n, r)
        assert th.expected_value == pytest.approx(value(0, r_max))


def test_stationary_rows_share_one_table_with_equal_priors():
    prob = Problem.stationary(2, [1, 2], 6, poisson(3.0))
    assert prob.is_stationary
    assert prob.thresholds(0).table.shape == (7, 2) and prob.thresholds(1).table.shape == (7, 3)
    # one prior object per carrier: both carriers stationary, but not the same object -> not stationary
    two = Problem.stationary(2, 1, 6, [poisson(3.0), poisson(3.0)])
    assert not two.is_stationary
    np.testing.assert_allclose(two.thresholds(0).table, two.thresholds(1).table)


def test_joint_actions_in_binary_order_carrier_zero_lowest():
    prob = Problem.stationary(3, 1, 2, poisson(2.0))
    state = prob.initial_state(np.array([1.0, 1.0, 1.0]))
    acts = feasible_joint_actions(prob, state)
    want = [[(i >> c) & 1 for c in range(3)] for i in range(8)]
    assert acts.astype(int).tolist() == want


def test_joint_action_limit(monkeypatch):
    prob = Problem.stationary(3, 1, 2, poisson(2.0))
    state = prob.initial_state(np.array([1.0, 1.0, 1.0]))
    monkeypatch.setattr(stage_view_module, "MAX_JOINT_ACTIONS", 8)
    assert feasible_joint_actions(prob, state).shape == (8, 3)  # 2^3 = the limit: allowed
    monkeypatch.setattr(stage_view_module, "MAX_JOINT_ACTIONS", 7)
    with pytest.raises(PlanningError, match=r"^carriers: 3 carriers free to deploy at stage 0 give 8"):
        feasible_joint_actions(prob, state)


def test_no_free_carrier_gives_the_forced_action_only():
    prob = Problem.stationary(2, 1, 2, poisson(2.0))
    state = StageState(1, np.ones((2, 2)), np.ones((2, 2), bool), np.array([[True, False], [False, False]]),
                       np.array([0, 1]))
    assert forced_mask(prob, state).tolist() == [False, True]
    assert allowed_mask(prob, state).tolist() == [False, True]
    assert feasible_joint_actions(prob, state).tolist() == [[False, True]]


def test_forced_needs_a_passenger_and_validity_now():
    prob = Problem.stationary(2, 1, 3, poisson(2.0))
    valid = np.array([[True, True, False], [True, False, True]])
    state = StageState(1, np.ones((2, 3)), valid, np.zeros((2, 3), bool), np.array([1, 1]))
    # a: 1 left, 1 valid stage left (this one) -> forced; b: invalid now -> neither
    assert forced_mask(prob, state).tolist() == [True, False]
    state = StageState(1, np.ones((2, 3)), valid, np.zeros((2, 3), bool), np.array([0, 1]))
    assert forced_mask(prob, state).tolist() == [False, False]  # 0 >= 0 stages, but no passenger


def test_stationary_constructor_limits():
    with pytest.raises(PlanningError, match=rf"^stages: must be <= {MAX_STAGES}"):
        Problem.stationary(1, 1, MAX_STAGES + 1, poisson(2.0))
    with pytest.raises(PlanningError, match=rf"^passengers: must be <= {MAX_STAGES}"):
        Problem.stationary(1, MAX_STAGES + 1, 3, poisson(2.0))
    with pytest.raises(PlanningError, match=r"^stages: must be an integer >= 1"):
        Problem.stationary(1, 1, True, poisson(2.0))
    with pytest.raises(PlanningError, match=r"^prior: 1 priors given for 2 carriers$"):
        Problem.stationary(2, 1, 3, [poisson(2.0)])
    with pytest.raises(PlanningError, match=r"^prior\[1\]\.lam: must be > 0"):
        Problem.stationary(2, 1, 3, [poisson(2.0), {"family": "poisson", "lam": 0}])
    with pytest.raises(PlanningError, match=r"^passengers\.1: must be an integer, got True$"):
        Problem.stationary(2, [1, True], 3, poisson(2.0))
    ok = Problem.stationary(["x"], 2.0, 3, {"family": "poisson", "lam": 2})
    assert ok.passengers.tolist() == [2] and ok.passengers.dtype == np.int64
    assert Problem.stationary(1, np.array([1]), 3, poisson(2.0)).passengers.tolist() == [1]
    assert Problem.stationary(1, 0, 3, poisson(2.0)).passengers.tolist() == [0]


def test_direct_constructor_checks():
    pr = poisson(1.0)
    with pytest.raises(PlanningError, match=r"^passengers: must be 2 integers"):
        Problem(("a", "b"), np.array([1.0, 1.0]), 3, ((pr,) * 3,) * 2, Conflicts.none(2, 3))
    with pytest.raises(PlanningError, match=r"^passengers\.b: must be >= 0, got -1$"):
        Problem(("a", "b"), np.array([1, -1]), 3, ((pr,) * 3,) * 2, Conflicts.none(2, 3))
    with pytest.raises(PlanningError, match=r"^priors: must be 2 rows of 3 priors$"):
        Problem(("a", "b"), np.array([1, 1]), 3, ((pr,) * 3, (pr,) * 2), Conflicts.none(2, 3))
    p = Problem([1, 2], np.array([1, 1]), np.int64(3), ((pr,) * 3,) * 2, Conflicts.none(2, 3))
    assert p.carriers == ("1", "2") and p.stages == 3 and type(p.stages) is int
    assert not p.valid.flags.writeable and not p.passengers.flags.writeable


def test_observe_overrides_validity_and_after_copies():
    prob = Problem.stationary(2, 1, 3, poisson(2.0))
    state = prob.initial_state(np.array([4.0, 5.0]), valid=np.array([True, False]))
    assert state.valid[:, 0].tolist() == [True, False]
    assert state.values_now()[0] == 4.0 and math.isnan(state.values_now()[1])
    with pytest.raises(PlanningError, match=r"^valid: must have 2 values"):
        state.observe(None, np.array([True]))
    again = state.observe(None)  # keeps the current values and validity
    np.testing.assert_array_equal(again.observed, state.observed)
    nxt = state.after(np.array([True, False]), np.array([1.0, 2.0]))
    assert nxt.remaining.tolist() == [0, 1] and nxt.deployed[:, 0].tolist() == [True, False]
    nxt.observed[0, 0] = 99.0
    assert state.observed[0, 0] == 4.0
    last = nxt.after(np.zeros(2, bool), np.array([3.0, 3.0])).after(np.zeros(2, bool), np.array([7.0, 7.0]))
    assert last.done and last.observed[:, 2].tolist() == [3.0, 3.0]  # values beyond the end are dropped
    assert last.n_carriers == 2 and last.stages == 3


def test_many_carriers():
    # counts above CPython's small-integer cache: identity and equality of ints differ there
    prob = Problem.stationary(300, 1, 2, poisson(2.0))
    assert prob.n_carriers == 300 and prob.conflicts.carriers == 300
    with pytest.raises(PlanningError, match=r"^carriers: duplicate carrier id '7'$"):
        Problem.stationary([str(c) for c in range(299)] + ["7"], 1, 2, poisson(2.0))


def test_states_are_values_compared_by_identity():
    prob = Problem.stationary(2, 1, 3, poisson(2.0))
    state = prob.initial_state(np.array([1.0, 2.0]))
    same = state.observe(None)
    assert state == state and state != same
    assert len({state, same}) == 2


def test_limits_and_checks_at_their_edges():
    """The size limit is 1,000,000 (inclusive): a million passengers pass the size check and are then
    refused for lack of stages. Stages must be a true integer; conflicts must match both dimensions."""
    with pytest.raises(PlanningError, match=r"^passengers\.0: 1000000 passengers but only 3 valid stages$"):
        Problem.stationary(1, 1_000_000, 3, poisson(2.0))
    with pytest.raises(PlanningError, match=r"^passengers: must be <= 1000000, got 1000001$"):
        Problem.stationary(1, 1_000_001, 3, poisson(2.0))
    # huge integers are quoted (never hundreds of digits, never a failure to write one out)
    for huge in (10**400, 10**5000):
        shown, negative = re.escape(brief(huge)), re.escape(brief(-huge))
        with pytest.raises(PlanningError, match=rf"^stages: must be <= 1000000, got {shown}$"):
            Problem.stationary(1, 1, huge, poisson(2.0))
        with pytest.raises(PlanningError, match=rf"^passengers: must be <= 1000000, got {shown}$"):
            Problem.stationary(1, huge, 3, poisson(2.0))
        with pytest.raises(PlanningError, match=rf"^passengers\.b: must be >= 0, got {negative}$"):
            Problem.stationary(["a", "b"], {"a": 1, "b": -huge}, 3, poisson(2.0))
    pr = poisson(1.0)
    for stages in (2.5, True, 3.0):
        with pytest.raises(PlanningError, match=r"^stages: must be an integer >= 1, got "):
            Problem(("a",), np.array([1]), stages, ((pr,) * 3,), Conflicts.none(1, 3))
    for conflicts in (Conflicts.none(1, 2), Conflicts.none(1, 4), Conflicts.none(2, 3)):
        with pytest.raises(PlanningError, match=r"^conflicts: built for \d carriers x \d stages"):
            Problem(("a",), np.array([1]), 3, ((pr,) * 3,), conflicts)


def test_a_stage_state_is_frozen():
    import dataclasses

    state = Problem.stationary(2, 1, 3, poisson(2.0)).initial_state(np.array([4.0, 5.0]))
    with pytest.raises(dataclasses.FrozenInstanceError):
        state.stage = 1


def test_a_problem_is_frozen():
    import dataclasses

    prob = Problem.stationary(2, 1, 3, poisson(2.0))
    with pytest.raises(dataclasses.FrozenInstanceError):
        prob.stages = 4
    assert prob.stages == 3


def test_the_stage_limit_is_inclusive():
    # MAX_STAGES stages pass the stage limit; the decision-point limit then refuses them
    points = r"^stages: 1 carriers x 1000000 stages = 1000000 decision points \(limit 20000\)$"
    with pytest.raises(PlanningError, match=points):
        Problem.stationary(1, 1, MAX_STAGES, poisson(2.0))


def test_one_horizon_per_carrier_or_one_for_all():
    from marsupial_deploy_ros.planning.horizon import KNOWN, constant

    pr = poisson(1.0)
    rows = ((pr,) * 3,) * 2
    for horizons in ((KNOWN,), (KNOWN, KNOWN, KNOWN)):
        with pytest.raises(PlanningError, match=rf"^hazard: {len(horizons)} horizons given for 2 carriers$"):
            Problem(("a", "b"), np.array([1, 1]), 3, rows, Conflicts.none(2, 3), horizons=horizons)
    assert not Problem(("a", "b"), np.array([1, 1]), 3, rows, Conflicts.none(2, 3)).has_hazard
    assert not Problem.stationary(2, 1, 3, pr, hazard=0.0).has_hazard
    one = Problem(
        ("a", "b"), np.array([1, 1]), 3, rows, Conflicts.none(2, 3), horizons=(KNOWN, constant(0.25))
    )
    assert one.has_hazard and one.horizons[1].hazards == (0.25,)
    assert one.survival(0) is None and one.survival(1).tolist() == [0.75, 0.75, 1.0]
    every = Problem(("a", "b"), np.array([1, 1]), 3, rows, Conflicts.none(2, 3), horizons=constant(0.5))
    assert every.has_hazard and [h.hazards for h in every.horizons] == [(0.5,), (0.5,)]


def test_stationary_checks_the_stages_before_the_hazard():
    with pytest.raises(PlanningError, match=r"^stages: must be an integer >= 1, got 0$"):
        Problem.stationary(1, 0, 0, poisson(2.0), hazard={"nobody": 0.1})
    with pytest.raises(PlanningError, match=r"^hazard: unknown carrier 'nobody' \(carriers: 0\)$"):
        Problem.stationary(1, 0, 1, poisson(2.0), hazard={"nobody": 0.1})


def test_one_carrier_is_stationary_with_one_prior_and_counts_are_checked_both_ways():
    assert Problem.stationary(1, 1, 3, poisson(2.0)).is_stationary
    assert Problem.stationary(1, 1, 1, poisson(2.0)).is_stationary  # one stage: its only prior
    two = Problem(("a",), np.array([1]), 2, ((poisson(2.0), poisson(2.0)),), Conflicts.none(1, 2))
    assert not two.is_stationary  # equal priors, but two objects
    # one stage: the first stage's prior is the only one each carrier has
    assert Problem.stationary(2, 1, 1, poisson(2.0)).is_stationary
    assert not Problem.stationary(2, 1, 1, [poisson(2.0), poisson(3.0)]).is_stationary
    state = Problem.stationary(2, 1, 3, poisson(2.0)).initial_state(np.array([4.0, 5.0]))
    for bad in (np.array([True]), np.array([True, True, True])):
        with pytest.raises(PlanningError, match=rf"^valid: must have 2 values, got \({bad.size},\)"):
            state.observe(None, bad)
        with pytest.raises(PlanningError, match=rf"^observed: must have 2 values, got \({bad.size},\)"):
            state.observe(bad.astype(float))


def test_passenger_counts_of_more_than_256_carriers():
    # the counts are compared by value (len() of more than 256 items is a fresh int object each time)
    prob = Problem.stationary(300, [1] * 300, 2, poisson(2.0))
    assert prob.n_carriers == 300 and prob.passengers.tolist() == [1] * 300
    with pytest.raises(PlanningError, match=r"^passengers: 299 values given for 300 carriers$"):
        Problem.stationary(300, [1] * 299, 2, poisson(2.0))


def test_an_uncertain_prior_is_one_object_over_the_stages_and_learns_unless_off():
    from marsupial_deploy_ros.planning.learning import DirichletPmf, dirichlet

    world = dirichlet([1.0, 3.0], [1.0, 1.0])
    other = dirichlet([1.0, 3.0], [2.0, 1.0])
    fixed = pmf([0, 1], [0.5, 0.5])
    conf = Conflicts.none(2, 2)
    message = r"^prior\.b: an uncertain \(learning\) prior must be the same at every stage$"
    with pytest.raises(PlanningError, match=message):
        Problem(("a", "b"), (1, 1), 2, ((fixed, fixed), (world, other)), conf)
    with pytest.raises(PlanningError, match=r"^prior\.a: an uncertain"):
        Problem(("a", "b"), (1, 1), 2, ((world, fixed), (fixed, fixed)), conf)
    # one object, not two equal ones (the posterior is the object's): equal specs are still refused
    twin = DirichletPmf([1.0, 3.0], [1.0, 1.0])
    assert twin == world and twin is not world
    with pytest.raises(PlanningError, match=message):
        Problem(("a", "b"), (1, 1), 2, ((fixed, fixed), (world, twin)), conf)
    # a one-stage row holds its uncertain prior once
    assert Problem(("a",), (1,), 1, ((world,),), Conflicts.none(1, 1)).learns
    # certain priors may differ per stage; an uncertain one held at every stage is fine
    mixed = Problem(("a", "b"), (1, 1), 2, ((fixed, pmf([2], [1.0])), (world, world)), conf)
    assert mixed.learns and not mixed.is_stationary
    assert not Problem(("a", "b"), (1, 1), 2, ((fixed, fixed), (world, world)), conf, learning="off").learns
    assert not Problem.stationary(2, 1, 2, fixed).learns
    assert Problem.stationary(2, 1, 2, [fixed, world]).learns
    assert Problem.stationary(2, 1, 2, world, learning="team").learns


def test_the_per_carrier_hazard_rule_of_every_reader():
    assert Problem.stationary(CARRIERS, 1, 3, poisson(2.0), hazard=SPEC).horizons == HORIZONS
    with pytest.raises(PlanningError, match="^" + UNKNOWN_MESSAGE):
        Problem.stationary(CARRIERS, 1, 3, poisson(2.0), hazard=UNKNOWN)


def test_a_hazard_per_carrier_by_id():
    prob = Problem.stationary(("a", "b", "c"), 1, 3, poisson(2.0), hazard={"b": 0.25, "c": None})
    assert [h.known for h in prob.horizons] == [True, False, True]
    assert prob.has_hazard and prob.survival(0) is None and prob.survival(2) is None
    assert prob.survival(1).tolist() == pytest.approx([0.75, 0.75, 1.0])
    with pytest.raises(PlanningError, match=r"^hazard: unknown carrier 'd' \(carriers: a, b, c\)$"):
        Problem.stationary(("a", "b", "c"), 1, 3, poisson(2.0), hazard={"b": 0.25, "d": 0.1})
    with pytest.raises(PlanningError, match=r"^hazard\.b: "):
        Problem.stationary(("a", "b", "c"), 1, 3, poisson(2.0), hazard={"b": 2.0})
    # {stages, probs} is one distribution over N for every carrier, not carrier ids
    over_n = {"stages": [2, 3], "probs": [0.5, 0.5]}
    spread = Problem.stationary(("a", "b"), 1, 3, poisson(2.0), hazard=over_n)
    assert not any(h.known for h in spread.horizons) and spread.horizons[0] is spread.horizons[1]


def test_one_prior_per_carrier_for_many_carriers():
    """The count check compares numbers, not objects (ints above 256 are distinct objects)."""
    priors = [poisson(1.0 + (c % 3)) for c in range(300)]
    prob = Problem.stationary(300, 1, 2, priors)
    assert prob.n_carriers == 300 and prob.priors[299][1] is priors[299]
    with pytest.raises(PlanningError, match=r"^prior: 299 priors given for 300 carriers$"):
        Problem.stationary(300, 1, 2, priors[:299])


def test_problems_are_compared_by_identity_and_hashable():
    """Caches key on the problem object: two equal-looking problems are two keys."""
    prob = Problem.stationary(2, 1, 3, poisson(2.0))
    twin = Problem.stationary(2, 1, 3, poisson(2.0))
    assert prob == prob and prob != twin
    assert len({prob, twin, prob}) == 2


def test_observe_raises_no_floating_point_warning():
    prob = Problem.stationary(2, 1, 3, poisson(2.0))
    with np.errstate(all="raise"):
        state = prob.initial_state(np.array([1.0, np.nan]))
    assert state.valid[:, 0].tolist() == [True, False] and np.isnan(state.observed[1, 0])


def test_more_priors_than_carriers_are_refused_with_one_line():
    with pytest.raises(PlanningError, match=r"^prior: 3 priors given for 2 carriers$"):
        Problem.stationary(2, 1, 3, [poisson(1.0), poisson(2.0), poisson(3.0)])


def test_conflicts_of_many_stages_are_compared_by_count_not_identity():
    stages = int("300")  # another int object than the conflicts' own count (ints above 256 are not shared)
    conflicts = Conflicts.none(1, int("300"))
    assert conflicts.stages == stages and conflicts.stages is not stages
    prob = Problem(("a",), np.array([0]), stages, ((poisson(2.0),) * stages,), conflicts)
    assert prob.stages == 300


def test_a_state_past_the_last_stage_is_done():
    def state(stage):
        ones = np.ones((1, 2))
        return StageState(stage, ones, ones.astype(bool), np.zeros((1, 2), bool), np.array([0]))

    assert [state(j).done for j in range(4)] == [False, False, True, True]


def test_the_first_carrier_missing_from_passengers_is_named():
    with pytest.raises(PlanningError, match=r"^passengers\.b: missing$"):
        Problem.stationary(("a", "b", "c"), {"a": 1}, 3, poisson(2.0))


def test_a_huge_integer_is_quoted_briefly():
    stages = message(Problem.stationary, ("a",), 1, 10**80, poisson(2.0))
    assert stages == f"stages: must be <= {MAX_STAGES}, got {BIG}"
    negative = message(Problem.stationary, ("a",), -(10**80), 4, poisson(2.0))
    assert negative == f"passengers: must be >= 0, got {NEG}"
    big = message(Problem.stationary, ("a", "b"), {"a": 1, "b": 10**80}, 4, poisson(2.0))
    assert big == f"passengers.b: must be <= {MAX_STAGES}, got {BIG}"
