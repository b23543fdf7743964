"""The planner registry pinned field by field: what ``PlannerEntry.build`` sets (name, seed, budgets,
fixed fields, aliases), how ``_convert`` turns an option into its field's type, and the budget checks
of ``make_planner`` at their boundaries."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np
import pytest

from marsupial_deploy_ros.planning import planner as registry
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.planner import (
    MAX_ITERATIONS,
    MAX_TIME_BUDGET,
    PLANNER_MODULES,
    HindsightPlanner,
    Planner,
    PlannerEntry,
    _convert,
    check_iterations,
    check_time_budget,
    is_hindsight,
    load_planners,
    make_planner,
    planner_names,
    register_planner,
)


class Mode(enum.Enum):
    FAST = "fast"
    SLOW = "slow"


@dataclass
class Toy:
    """Every kind of field the registry converts."""

    count: int = 1
    scale: float = 1.0
    flag: bool = False
    mode: Mode = Mode.FAST
    limit: int | None = None
    budget: int = 10
    policy: str = "plain"
    seed: int = 0
    time_budget: float | None = None
    name: str = "toy"
    last_info: dict = field(default_factory=dict, init=False)

    def decide(self, problem, state):
        return np.zeros(1, dtype=bool)


@dataclass
class Bare:
    """No name, seed or time budget fields: the registry must not pass them."""

    width: int = 2


def entry(**kw) -> PlannerEntry:
    return PlannerEntry("toy_fixed", Toy, **kw)


def test_options_leave_out_the_report_the_registry_and_the_fixed_fields():
    e = entry(iterations="budget", fixed={"policy": "special"}, aliases={"n": "count"})
    assert sorted(e.options) == ["count", "flag", "limit", "mode", "scale"]
    assert sorted(PlannerEntry("bare", Bare).options) == ["width"]
    assert sorted(PlannerEntry("toy", Toy).options) == [
        "budget",
        "count",
        "flag",
        "limit",
        "mode",
        "policy",
        "scale",
    ]


def test_build_sets_name_seed_budgets_fixed_fields_and_aliases():
    e = entry(iterations="budget", fixed={"policy": "special"}, aliases={"n": "count"})
    toy = e.build(7, 3, 0.25, {"n": "4", "scale": 2})
    assert (toy.name, toy.seed, toy.budget, toy.time_budget) == ("toy_fixed", 7, 3, 0.25)
    assert toy.policy == "special" and toy.count == 4 and isinstance(toy.count, int)
    assert toy.scale == 2.0 and isinstance(toy.scale, float)
    # no budget given: the dataclass defaults stay
    toy = e.build(0, None, None, {})
    assert (toy.budget, toy.time_budget, toy.count) == (10, None, 1)
    # an entry without an iterations field ignores the common budget
    assert PlannerEntry("toy", Toy).build(0, 5, None, {}).budget == 10
    # a class without name / seed / time_budget fields is built with its options only
    assert PlannerEntry("bare", Bare).build(3, 9, 1.0, {"width": 5}) == Bare(5)


def test_unknown_options_list_the_known_ones_and_the_aliases_sorted():
    e = entry(iterations="budget", fixed={"policy": "special"}, aliases={"n": "count"})
    known = "count, flag, limit, mode, n, scale"
    with pytest.raises(PlanningError, match=rf"^policy: unknown option for toy_fixed \(known: {known}\)$"):
        e.build(0, None, None, {"policy": "x"})
    with pytest.raises(PlanningError, match=r"^budget: unknown option for toy_fixed"):
        e.build(0, None, None, {"budget": 3})
    with pytest.raises(PlanningError, match=r"^last_info: unknown option for toy_fixed"):
        e.build(0, None, None, {"last_info": {}})


def test_register_planner_stores_the_entry():
    saved = dict(load_planners())
    try:
        register_planner(
            "toy_registered", Toy, iterations="budget", fixed={"policy": "p"}, aliases={"n": "count"}
        )
        e = registry.PLANNERS["toy_registered"]
        assert (e.name, e.cls, e.iterations) == ("toy_registered", Toy, "budget")
        assert e.fixed == {"policy": "p"} and e.aliases == {"n": "count"}
        plain = PlannerEntry("x", Toy)
        register_planner("toy_plain", Toy)
        assert registry.PLANNERS["toy_plain"] == PlannerEntry("toy_plain", Toy, None, {}, {})
        assert plain.fixed == {} and plain.aliases == {}
        built = make_planner("toy_registered", seed=2, iterations=6, n=3)
        assert isinstance(built, Toy) and (built.budget, built.count, built.seed, built.policy) == (
            6,
            3,
            2,
            "p",
        )
        registry.PLANNERS.clear()
        none = r"^algorithm: unknown planner 'ssap' \(known: \(none registered\)\)$"
        with pytest.raises(PlanningError, match=none):
            make_planner("ssap")
    finally:
        registry.PLANNERS.clear()
        registry.PLANNERS.update(saved)


def test_register_planner_takes_its_name_and_class_by_position_or_keyword_and_the_rest_by_keyword():
    saved = dict(load_planners())
    try:
        register_planner(name="toy_keywords", cls=Toy)
        assert registry.PLANNERS["toy_keywords"] == PlannerEntry("toy_keywords", Toy, None, {}, {})
        with pytest.raises(TypeError):  # the iteration field by position: refused, never taken as one
            register_planner("toy_positional", Toy, "budget")
        assert "toy_positional" not in registry.PLANNERS
    finally:
        registry.PLANNERS.clear()
        registry.PLANNERS.update(saved)


def test_the_entry_is_frozen():
    e = entry()
    with pytest.raises(AttributeError):
        e.name = "other"


@pytest.mark.parametrize(
    ("value", "hint", "want"),
    [
        ("7", int, 7),
        (" 7 ", int, 7),
        (8.0, int, 8),
        (np.int32(5), int, 5),
        ("2.5", float, 2.5),
        (3, float, 3.0),
        (np.float32(0.5), float, 0.5),
        (np.int64(4), float, 4.0),
        (True, bool, True),
        (np.bool_(False), bool, False),
        ("slow", Mode, Mode.SLOW),
        (Mode.FAST, Mode, Mode.FAST),
        (None, int | None, None),
        ("3", int | None, 3),
        ("abc", str, "abc"),
    ],
)
def test_convert_gives_the_fields_type(value, hint, want):
    got = _convert("opt", value, hint)
    assert got == want and type(got) is type(want)


@pytest.mark.parametrize(
    ("value", "hint", "message"),
    [
        ("x", int, r"^opt: must be an integer, got 'x'$"),
        ("1.5", int, r"^opt: must be an integer, got '1.5'$"),
        (2.5, int, r"^opt: must be an integer, got 2\.5$"),
        (True, int, r"^opt: must be an integer, got True$"),
        ([1], int, r"^opt: must be an integer, got \[1\]$"),
        ("x", float, r"^opt: must be a number, got 'x'$"),
        (False, float, r"^opt: must be a number, got False$"),
        ([1.0], float, r"^opt: must be a number, got \[1\.0\]$"),
        (1, bool, r"^opt: must be true or false, got 1$"),
        ("true", bool, r"^opt: must be true or false, got 'true'$"),
        ("fastest", Mode, r"^opt: must be one of fast, slow, got 'fastest'$"),
        (None, int, r"^opt: must be an integer, got None$"),
    ],
)
def test_convert_refuses_with_one_line_naming_the_option(value, hint, message):
    with pytest.raises(PlanningError, match=message):
        _convert("opt", value, hint)


def test_iteration_and_time_budgets_at_their_limits():
    assert make_planner("mcts_ssap", iterations=1).iterations == 1
    for bad in (0, -1, True):
        with pytest.raises(PlanningError, match=rf"^iterations: must be >= 1, got {bad!r}$"):
            make_planner("mcts_ssap", iterations=bad)
    assert make_planner("oracle", time_budget=1e-9).time_budget == 1e-9
    for bad in (0, -0.5, float("nan"), float("inf"), 3600.5, 1e80, 10**400):
        with pytest.raises(PlanningError, match=r"^time_budget: must be in \(0, 3600.0\] seconds, got "):
            make_planner("oracle", time_budget=bad)


def test_the_budgets_upper_limits_are_the_documented_ones_inclusive():
    # ten million iterations (or sampled futures) and an hour per decision: the planner node's
    # parameter ranges and every command's flags
    assert (MAX_ITERATIONS, MAX_TIME_BUDGET) == (10_000_000, 3600.0)
    assert make_planner("mcts_ssap", iterations=10_000_000).iterations == 10_000_000
    assert make_planner("rollout_ssap", iterations=10_000_000).samples == 10_000_000
    assert make_planner("oracle", time_budget=3600.0).time_budget == 3600.0
    assert make_planner("rollout_ssap", time_budget=3600).time_budget == 3600.0
    huge = "100000000000000000...000"
    for bad, shown in ((10_000_001, "10000001"), (1e13, "10000000000000.0"), (10**400, huge)):
        with pytest.raises(PlanningError) as err:
            make_planner("mcts_ssap", iterations=bad)
        assert str(err.value).startswith(f"iterations: must be <= 10000000, got {shown}")
        assert len(str(err.value)) < 120
    over = r"^time_budget: must be in \(0, 3600.0\] seconds, got 3600.000001$"
    with pytest.raises(PlanningError, match=over):
        make_planner("rollout_ssap", time_budget=3600.000001)
    with pytest.raises(PlanningError, match=r"^--time-budget: must be in \(0, 3600.0\] seconds, got 7200$"):
        check_time_budget(7200, "--time-budget")
    with pytest.raises(PlanningError, match=r"^--iterations: must be <= 10000000, got 10000001$"):
        check_iterations(10_000_001, "--iterations")
    with pytest.raises(PlanningError, match=r"^--iterations: must be >= 1, got 0$"):
        check_iterations(0, "--iterations")
    assert check_iterations(np.int64(10_000_000)) is None and check_time_budget(np.float64(1.5)) is None


def test_the_registry_loads_every_planner_module_once():
    names = planner_names()
    assert names == sorted(load_planners())
    assert load_planners() is registry.PLANNERS
    for want in ("ssap", "random", "oracle", "mcts_ssap", "exact", "rollout_ssap", "dec_rollout"):
        assert want in names
    modules = {e.cls.__module__ for e in load_planners().values()}
    assert set(PLANNER_MODULES) <= modules
    # Only the experiments add planners of their own (the thesis-faithful MCTS loop), once imported.
    assert all(m in PLANNER_MODULES or m.startswith("marsupial_deploy_ros.experiments.") for m in modules)


def test_protocols_and_hindsight_are_told_apart():
    online, offline = make_planner("ssap"), make_planner("oracle")
    assert isinstance(online, Planner) and not isinstance(online, HindsightPlanner)
    assert isinstance(offline, HindsightPlanner) and not isinstance(offline, Planner)
    assert not is_hindsight(online) and is_hindsight(offline)

    class Both:
        name = "both"

        def decide(self, problem, state): ...

        def solve(self, problem, observations): ...

    assert not is_hindsight(Both())


def test_the_default_seed_is_zero():
    assert make_planner("random").seed == 0 == make_planner("mcts_ssap").seed


def test_a_fixed_registry_field_is_never_an_option():
    """Fixing one of the fields the registry sets (name, seed, time_budget) keeps it out of the options."""
    e = entry(fixed={"time_budget": 2.0, "seed": 4})
    assert "time_budget" not in e.options and "seed" not in e.options
    assert sorted(e.options) == ["budget", "count", "flag", "limit", "mode", "policy", "scale"]


@pytest.mark.parametrize(
    ("name", "options", "message"),
    [
        ("rollout_ssap", {"max_actions": 1}, "max_actions: must be in [2, 1048576], got 1"),
        ("lookahead_ssap", {"prune_samples": 0}, "prune_samples: must be >= 1, got 0"),
        ("rollout_fleet", {"rounds": 0}, "rounds: must be in [1, 20000], got 0"),
        ("mcts_ssap", {"leaves_per_batch": 0}, "leaves_per_batch: must be in [1, 4096], got 0"),
        ("dec_rollout", {"horizon": -1}, "horizon: must be >= 0 stages, got -1"),
        ("rollout_nested", {"first_share": 0}, "first_share: must be in (0, 1], got 0.0"),
        ("rollout_nested", {"keep": 0}, "keep: must be in [1, 1048576], got 0"),
        ("rollout_ssap", {"iterations": "abc"}, "iterations: must be >= 1, got 'abc'"),
        (
            "mcts_ssap",
            {"iterations": None, "time_budget": "x"},
            "time_budget: must be in (0, 3600.0] seconds, got 'x'",
        ),
        ("rollout_fleet", {"time_budget": True}, "time_budget: must be in (0, 3600.0] seconds, got True"),
        ("dec_rollout", {"iterations": float("nan")}, "iterations: must be >= 1, got nan"),
    ],
)
def test_every_planner_family_refuses_an_option_out_of_range_in_one_line(name, options, message):
    with pytest.raises(PlanningError) as err:
        make_planner(name, **options)
    assert str(err.value) == message
    assert err.value.__suppress_context__ and err.value.__cause__ is None


@pytest.mark.parametrize(
    ("name", "option", "field"),
    [
        ("rollout_nested", "samples", "samples"),
        ("rollout_nested", "inner", "inner"),
        ("lookahead_ssap", "inner", "inner"),
        ("lookahead_ssap", "prune_samples", "prune_samples"),
        ("rollout_fleet", "min_samples", "min_samples"),
        ("rollout_nested", "min_samples", "min_samples"),
        ("mcts_ssap", "rollouts_per_leaf", "rollouts_per_leaf"),
    ],
)
def test_every_sample_count_option_has_the_iteration_budgets_upper_limit(name, option, field):
    """Sampled futures or rollouts per decision, set as an option, are at most MAX_ITERATIONS (inclusive;
    a larger count is one line naming the option, not a run that goes on for ever or fills the memory);
    their lower limits stay their planners' own."""
    assert getattr(make_planner(name, **{option: 10_000_000}), field) == 10_000_000
    for bad, shown in (
        (10_000_001, "10000001"),
        ("10000001", "10000001"),
        (10**400, "100000000000000000...000"),
    ):
        with pytest.raises(PlanningError) as err:
            make_planner(name, **{option: bad})
        assert str(err.value).startswith(f"{option}: must be <= 10000000, got {shown}")
        assert err.value.__suppress_context__ and err.value.__cause__ is None


def test_an_unset_sample_count_is_not_a_budget():
    assert make_planner("lookahead_ssap", inner=None).inner is None
    assert make_planner("mcts_ssap", rollouts_per_leaf=None).rollouts_per_leaf is None


@pytest.mark.parametrize(
    ("name", "option", "limit", "low"),
    [
        ("mcts_ssap", "max_children", 4096, "in [2, 4096]"),
        ("mcts_random", "leaves_per_batch", 4096, "in [1, 4096]"),
        ("rollout_ssap", "max_actions", 1 << 20, "in [2, 1048576]"),
        ("lookahead_ssap", "max_actions", 1 << 20, "in [2, 1048576]"),
        ("lookahead_ssap", "keep", 1 << 20, "in [0, 1048576]"),
        ("rollout_fleet", "max_actions", 1 << 20, "in [2, 1048576]"),
        ("rollout_fleet", "rounds", 20_000, "in [1, 20000]"),
        ("rollout_nested", "rounds", 20_000, "in [1, 20000]"),
        ("rollout_nested", "keep", 1 << 20, "in [1, 1048576]"),
        ("oracle", "node_budget", 20_000_000, "an integer in 0..20000000"),
    ],
)
def test_every_cap_option_has_an_upper_limit_checked_by_its_class(name, option, limit, low):
    """Candidates, rounds, batches and search nodes have an upper limit as the budgets do: the largest
    is accepted, one more is one line stating the range, and the planner class itself refuses it (the
    check make_planner runs), so constructing the class directly bypasses nothing."""
    entry = registry.load_planners()[name]
    assert getattr(make_planner(name, **{option: limit}), option) == limit
    for bad in (limit + 1, 10**12):
        with pytest.raises(PlanningError) as err:
            make_planner(name, **{option: bad})
        assert str(err.value) == f"{option}: must be {low}, got {bad}"
        assert err.value.__suppress_context__ and err.value.__cause__ is None
        with pytest.raises(PlanningError) as direct:
            entry.cls(**{**entry.fixed, option: bad})
        assert str(direct.value) == str(err.value)
