"""exact_binned's bins pinned: which bin holds a value whose mass interval straddles a bin edge, the
last bin when the mass's middle rounds to 1, and the bounds of the ``bins`` option."""

from __future__ import annotations

import pytest

from marsupial_deploy_ros.planning.planners.binned import Bins, check_bins
from marsupial_deploy_ros.planning.planners.exact import MAX_SUPPORT
from marsupial_deploy_ros.planning.priors import pmf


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


def test_one_bin_holds_the_whole_mass():
    b = Bins.of(pmf([0, 1, 2, 4], [0.25, 0.25, 0.25, 0.25]), 1)
    assert b.masses.tolist() == pytest.approx([1.0])
    assert b.means.tolist() == pytest.approx([1.75])


@pytest.mark.parametrize("good", [1, 4, MAX_SUPPORT])
def test_bins_bounds_are_accepted(good):
    assert check_bins(good) == good
