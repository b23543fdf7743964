"""planning.errors: brief's quotation; at_least and positive, the planners' one range check."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.planning.errors import PlanningError, at_least, brief, positive


@pytest.mark.parametrize("value", [1, 2, 1.0, 1e300, np.int64(1), np.float32(1.5)])
def test_at_least_takes_every_number_at_or_above_its_bound(value):
    assert at_least("iterations", value, 1) is None


@pytest.mark.parametrize(
    ("value", "shown"),
    [
        (0, "0"),
        (-1, "-1"),
        (0.5, "0.5"),
        (np.int64(0), "0"),
        (np.float64(0.25), "0.25"),
        (float("nan"), "nan"),
        (True, "True"),
        (np.bool_(True), "True"),
        ("abc", "'abc'"),
        ("5", "'5'"),
        (None, "None"),
        ([3], "[3]"),
    ],
)
def test_at_least_refuses_in_one_line_naming_the_field(value, shown):
    with pytest.raises(PlanningError) as err:
        at_least("iterations", value, 1, "samples")
    assert str(err.value) == f"iterations: must be >= 1 samples, got {shown}"
    assert err.value.__suppress_context__ and err.value.__cause__ is None


def test_at_least_on_integers_beyond_the_digit_limit():
    at_least("iterations", 10**5000, 1)
    with pytest.raises(PlanningError, match=r"^iterations: must be >= 1, got <int>$"):
        at_least("iterations", -(10**5000), 1)


def test_at_least_without_a_unit_and_at_a_zero_bound():
    at_least("keep", 0, 0)
    with pytest.raises(PlanningError, match=r"^keep: must be >= 0, got -1$"):
        at_least("keep", -1, 0)
    with pytest.raises(PlanningError, match=r"^keep: must be >= 0, got False$"):
        at_least("keep", False, 0)
    with pytest.raises(PlanningError, match=r"^max_actions: must be >= 2, got 1$"):
        at_least("max_actions", 1, 2)


@pytest.mark.parametrize("value", [1e-300, 0.5, 3, np.float64(2.0)])
def test_positive_takes_every_number_above_zero(value):
    assert positive("time_budget", value, "seconds") is None


@pytest.mark.parametrize(
    ("value", "shown"),
    [
        (0, "0"),
        (0.0, "0.0"),
        (-0.5, "-0.5"),
        (float("nan"), "nan"),
        (True, "True"),
        ("x", "'x'"),
        (None, "None"),
    ],
)
def test_positive_refuses_in_one_line_naming_the_field(value, shown):
    with pytest.raises(PlanningError) as err:
        positive("time_budget", value, "seconds")
    assert str(err.value) == f"time_budget: must be > 0 seconds, got {shown}"
    assert err.value.__suppress_context__ and err.value.__cause__ is None
    with pytest.raises(PlanningError, match=rf"^time_budget: must be > 0, got {shown}$"):
        positive("time_budget", value)


def test_positive_with_an_upper_bound_includes_it():
    positive("first_share", 1, at_most=1)
    positive("first_share", 1e-9, at_most=1)
    for bad, shown in ((0, "0"), (1.0000001, "1.0000001"), (2, "2"), (float("nan"), "nan"), (True, "True")):
        with pytest.raises(PlanningError, match=rf"^first_share: must be in \(0, 1\], got {shown}$"):
            positive("first_share", bad, at_most=1)
    with pytest.raises(PlanningError, match=r"^share: must be in \(0, 0.5\] of the budget, got 0.75$"):
        positive("share", 0.75, "of the budget", at_most=0.5)


def test_brief_cuts_a_long_quotation_to_its_limit_with_an_ellipsis():
    assert brief("x" * 30) == repr("x" * 30)
    assert brief("y" * 200, limit=20) == "'" + "y" * 16 + "..."  # limit - 3 characters, then "..."
    assert brief(list(range(100)), limit=10) == "[0, 1, ..."
    shown = {"k1": "a" * 20, "k2": "b" * 20, "k3": "c" * 20}  # a repr of 78 characters, none elided
    assert brief(shown) == repr(shown)[:57] + "..."  # 60 in all by default


def test_brief_shows_four_items_and_three_levels():
    assert brief([1, 2, 3, 4]) == "[1, 2, 3, 4]"
    assert brief([1, 2, 3, 4, 5]) == "[1, 2, 3, 4, ...]"
    assert brief({"a": 1, "b": 2, "c": 3, "d": 4, "e": 5}) == "{'a': 1, 'b': 2, 'c': 3, 'd': 4, ...}"
    assert brief([[[1]]]) == "[[[1]]]"
    assert brief([[[[1]]]]) == "[[[[...]]]]"


def test_positive_takes_its_unit_and_bound_by_keyword_only_the_bound():
    positive(field="time_budget", value=0.5, unit="seconds")
    positive("first_share", 0.5, at_most=1)
    with pytest.raises(TypeError):
        positive("first_share", 0.5, "", 1)  # at_most is keyword-only: never taken for a unit's neighbour


@pytest.mark.parametrize(
    ("value", "shown"),
    [
        (np.int64(0), "0"),
        (np.int32(-7), "-7"),
        (np.uint8(255), "255"),
        (np.float64(0.5), "0.5"),
        (np.float32(1.5), "1.5"),
        (np.float64("nan"), "nan"),
        (np.bool_(False), "False"),
        (np.str_("ab"), "'ab'"),
    ],
)
def test_brief_quotes_a_numpy_scalar_as_the_python_value_it_holds(value, shown):
    assert brief(value) == shown


def test_brief_keeps_an_array_and_cuts_a_long_numpy_string():
    assert brief(np.array([1, 2])) == "array([1, 2])"
    assert brief(np.str_("x" * 500)) == brief("x" * 500) == "'" + "x" * 27 + "..." + "x" * 28 + "'"


def test_at_least_with_an_upper_bound_includes_both_ends_and_states_the_range():
    at_least("max_children", 2, 2, at_most=4096)
    at_least("max_children", 4096, 2, at_most=4096)
    at_least("keep", 0, 0, at_most=8)
    huge = 10**400
    for bad, shown in ((1, "1"), (4097, "4097"), (huge, brief(huge)), (float("nan"), "nan"), (True, "True")):
        with pytest.raises(PlanningError) as err:
            at_least("max_children", bad, 2, at_most=4096)
        assert str(err.value) == f"max_children: must be in [2, 4096], got {shown}"
        assert err.value.__suppress_context__ and err.value.__cause__ is None
    with pytest.raises(PlanningError, match=r"^rounds: must be in \[1, 4\] rounds, got 5$"):
        at_least("rounds", 5, 1, "rounds", at_most=4)
    with pytest.raises(TypeError):
        at_least("keep", 1, 0, "", 8)  # at_most is keyword-only, as positive's


def test_brief_quotes_a_huge_integer_in_forty_characters():
    # reprlib's maxlong: the leading and trailing digits around "...", 40 characters in all, sign included
    assert brief(10**400) == "1" + "0" * 17 + "..." + "0" * 19
    assert brief(-(10**100)) == "-1" + "0" * 16 + "..." + "0" * 19
    assert len(brief(10**400)) == len(brief(-(10**100))) == 40
    assert brief(10**39) == str(10**39)  # 40 digits: quoted whole
