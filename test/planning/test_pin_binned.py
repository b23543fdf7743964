"""exact_binned's bins pinned: which bin holds a value whose mass interval straddles a bin edge or has
its middle on one, the last bin when the mass's middle rounds to 1, a support of fewer values than bins,
the bounds of the ``bins`` option, the binned missions shared while among the last few used, and the
bound of a mission with a single feasible deployment set."""

from __future__ import annotations

import pytest

from marsupial_deploy_ros.experiments.instances import fig42_problem
from marsupial_deploy_ros.planning.planners.binned import BinnedMission, Bins, binned_mission, check_bins
from marsupial_deploy_ros.planning.planners.exact import MAX_SUPPORT
from marsupial_deploy_ros.planning.priors import pmf, prior_from_spec
from marsupial_deploy_ros.planning.problem import Problem


def test_a_value_goes_to_the_bin_of_its_mass_middle():
    """Value 1 holds the mass [0.2, 0.7): its middle 0.45 is below the edge 1/2 (bin 0), although most
    of its mass lies above it."""
    b = Bins.of(pmf([0, 1, 2], [0.2, 0.5, 0.3]), 2)
    assert b.bin_of.tolist() == [0, 0, 1]
    assert b.masses == pytest.approx([0.7, 0.3])
    assert b.means == pytest.approx([0.5 / 0.7, 2.0])


def test_a_last_value_of_negligible_mass_stays_in_the_last_bin():
    """The last value's mass middle rounds to exactly 1: it is in bin K - 1, never in a bin K of its own."""
    b = Bins.of(pmf([0, 1, 2, 3, 4], [0.25, 0.25, 0.25, 0.25 - 1e-20, 1e-20]), 2)
    assert b.bin_of.tolist() == [0, 0, 1, 1, 1]
    assert b.masses == pytest.approx([0.5, 0.5])
    assert b.means == pytest.approx([0.5, 2.5])


def test_a_support_of_fewer_values_than_bins_is_kept_value_by_value():
    """Three values, four bins: a bin per value, although the mass middles of the two light ones
    (0.025 and 0.075) fall in the same quarter."""
    b = Bins.of(pmf([0, 1, 2], [0.05, 0.05, 0.9]), 4)
    assert b.bin_of.tolist() == [0, 1, 2]
    assert b.means.tolist() == [0.0, 1.0, 2.0]
    assert b.masses == pytest.approx([0.05, 0.05, 0.9])


def test_the_bound_of_a_forced_mission_is_its_one_set_s_reward_minus_charge():
    """Two passengers, two stages: both deploy, so a trial's bound is that set's reward minus its charge,
    although the penalised value before the first stage's term is negative. Bins {0} and {1, 10} (mean
    7; the binned mean 4.2); values 0, then 1 (seen as 7): reward 1, charge (U0 - W0) + (U1 - W1) =
    (0 + 4.2 - 8.4) + (7 - 4.2) = -1.4, bound 2.4."""
    import numpy as np

    from marsupial_deploy_ros.planning.planners.binned import binned_hindsight, binned_path_penalty

    m = binned_mission(Problem.stationary(["a"], 2, 2, pmf([0, 1, 10], [0.4, 0.2, 0.4])), 2)
    obs = np.array([[0.0, 1.0]])
    assert binned_path_penalty(m, obs, np.ones((1, 2), dtype=bool)) == pytest.approx(-1.4, abs=1e-12)
    assert binned_hindsight(m, obs) == pytest.approx(2.4, abs=1e-12)


def test_one_bin_holds_the_whole_mass():
    b = Bins.of(pmf([0, 1, 2, 4], [0.25, 0.25, 0.25, 0.25]), 1)
    assert b.masses.tolist() == pytest.approx([1.0])
    assert b.means.tolist() == pytest.approx([1.75])


@pytest.mark.parametrize("good", [1, 4, MAX_SUPPORT])
def test_bins_bounds_are_accepted(good):
    assert check_bins(good) == good


def test_a_mass_middle_on_a_bin_edge_is_in_the_bin_above():
    """Counts 3, 10, 7, 4 of 24: value 1's mass is [3/24, 13/24), its middle exactly 1/3, the lower edge
    of bin 1 of 3 (a histogram's probabilities sum to 1 only up to rounding, as they are renormalised)."""
    values = [0] * 3 + [1] * 10 + [2] * 7 + [3] * 4
    b = Bins.of(prior_from_spec({"family": "histogram", "values": values}), 3)
    assert b.bin_of.tolist() == [0, 1, 2, 2]
    assert b.masses == pytest.approx([3 / 24, 10 / 24, 11 / 24])


def test_binned_missions_are_shared_while_among_the_last_four_used():
    """The same problem and bins give the same mission (so the exact solver's memo, keyed by its binned
    problem, is reused) until four other missions were used since."""
    base = fig42_problem(4, 0, carriers=2, passengers=1, stages=3)
    prior = pmf([0, 1, 2, 4, 6], [0.3, 0.2, 0.2, 0.2, 0.1])
    first = Problem.stationary(base.carriers, 1, 3, prior, base.conflicts)
    m = binned_mission(first, 2)
    assert binned_mission(first, 2) is m
    o1, o2, o3 = (Problem.stationary(base.carriers, 1, 3, prior, base.conflicts) for _ in range(3))
    for other, bins in [(first, 3), (o1, 2), (o2, 2)]:
        assert binned_mission(other, bins) is not m
    assert binned_mission(first, 2) is m  # three others used since its last use
    for other, bins in [(o3, 2), (o1, 3), (o2, 3), (o3, 3)]:
        binned_mission(other, bins)
    assert binned_mission(first, 2) is not m  # four others used since


def test_bins_and_missions_are_immutable_and_missions_compare_by_identity():
    """Bins are shared by every point of a prior and a mission is the exact solver's cache key: neither
    can be changed, and two missions built apart are different objects that compare unequal."""
    import dataclasses

    b = Bins.of(pmf([0, 1, 2], [0.2, 0.5, 0.3]), 2)
    with pytest.raises(dataclasses.FrozenInstanceError):
        b.means = b.means  # type: ignore[misc]
    base = fig42_problem(4, 0, carriers=2, passengers=1, stages=3)
    p = Problem.stationary(base.carriers, 1, 3, pmf([0, 1, 2, 4], [0.3, 0.3, 0.2, 0.2]), base.conflicts)
    one, two = BinnedMission.of(p, 2), BinnedMission.of(p, 2)
    assert one == one and one != two and hash(one) != hash(two)
    with pytest.raises(dataclasses.FrozenInstanceError):
        one.coarse = two.coarse  # type: ignore[misc]
    assert one.coarse is not two.coarse


def test_the_bound_ends_at_the_last_stage_of_a_long_mission():
    """More stages than Python caches small integers for (the last stage's index is a fresh int): the
    penalty after the last stage is 0, and without binning the bound is the optimum on every trial."""
    from marsupial_deploy_ros.planning.evaluation import sample_trials
    from marsupial_deploy_ros.planning.planners.binned import binned_hindsight
    from marsupial_deploy_ros.planning.planners.exact import exact_value

    p = Problem.stationary(["a"], 1, 300, pmf([0, 3], [0.9, 0.1]))
    m = binned_mission(p, 2)
    vstar = exact_value(p)
    for obs in sample_trials(p, 2, 4):
        assert binned_hindsight(m, obs) == pytest.approx(vstar, rel=1e-9)


def test_the_default_is_four_bins_for_the_planner_and_the_bound():
    """The documented default (planners.md, bound.md, ``--bins``): four bins, in the planner and in the
    bound's penalty, which the bound's label names."""
    from marsupial_deploy_ros.experiments.bound import BinnedPenalty, upper_bound
    from marsupial_deploy_ros.planning.planner import make_planner

    p = Problem.stationary(["a"], 1, 2, pmf([0, 1, 2, 3, 4, 5], [1 / 6] * 6))
    assert make_planner("exact_binned").bins == 4 and BinnedPenalty(p).bins == 4
    assert upper_bound(p, 1, penalty="binned").penalty == "binned@4"


def test_a_conflicting_deployment_banks_its_share_of_an_odd_value():
    """Two carriers forced to deploy at one conflicting point each, values 3 and 3: the set banks
    3/2 + 3/2 = 3, its charge is U0 - W0 = 3 - 2, so the bound is 2, the optimum (no binning)."""
    import numpy as np

    from marsupial_deploy_ros.planning.conflicts import Conflicts
    from marsupial_deploy_ros.planning.planners.binned import binned_hindsight, binned_path_penalty
    from marsupial_deploy_ros.planning.planners.exact import exact_value

    conflicts = Conflicts.from_overlaps([[[0, 0], [1, 0]]], 2, 1)
    p = Problem.stationary(2, 1, 1, pmf([1, 3], [0.5, 0.5]), conflicts)
    m = binned_mission(p, 2)
    obs = np.array([[3.0], [3.0]])
    assert binned_path_penalty(m, obs, np.ones((2, 1), dtype=bool)) == pytest.approx(1.0, abs=1e-12)
    assert binned_hindsight(m, obs) == pytest.approx(2.0, abs=1e-12) == exact_value(p)
