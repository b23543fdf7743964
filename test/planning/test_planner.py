"""The planner registry: one option-checking path for every planner, one-line errors naming the option."""

from __future__ import annotations

import dataclasses

import pytest

from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.planner import is_hindsight, load_planners, make_planner, planner_names
from marsupial_deploy_ros.planning.planners.mcts import Final, Normalize, RandomRollout, SSAPRollout
from marsupial_deploy_ros.planning.planners.rollout import BasePolicy


def test_every_planner_is_a_dataclass_built_from_its_fields():
    for name in planner_names():
        planner = make_planner(name, seed=3, iterations=5, time_budget=0.5)
        assert dataclasses.is_dataclass(planner) and planner.name == name
        assert is_hindsight(planner) == (name in ("oracle", "partition_oracle"))
        entry = load_planners()[name]
        assert set(entry.options) <= {f.name for f in dataclasses.fields(entry.cls)}


def test_budgets_go_to_the_field_each_planner_names():
    assert make_planner("mcts_ssap", iterations=7).iterations == 7
    assert make_planner("rollout_ssap", iterations=7).samples == 7
    assert make_planner("rollout_ssap").samples == 256 and make_planner("lookahead_ssap").samples == 32
    assert make_planner("oracle", time_budget=2.5).time_budget == 2.5
    assert make_planner("oracle").time_budget == 10.0
    assert make_planner("random", seed=4).seed == 4


def test_strings_are_parsed_once_into_enums_and_numbers():
    p = make_planner("mcts_ssap", normalize="sum", final="visits", c="0.5", max_children=8.0)
    assert p.normalize is Normalize.SUM and p.final is Final.VISITS
    assert p.exploration == 0.5 and p.max_children == 8 and isinstance(p.max_children, int)
    assert isinstance(p.rollout, SSAPRollout) and isinstance(
        make_planner("mcts_random").rollout, RandomRollout
    )
    assert make_planner("rollout_ssap", base="marginal").base is BasePolicy.MARGINAL
    assert make_planner("ssap_conflict", base=BasePolicy.MARGINAL).base is BasePolicy.MARGINAL


@pytest.mark.parametrize(
    ("name", "options", "message"),
    [
        ("ssap", {"exploration": 1.0}, r"^exploration: unknown option for ssap \(known: none\)$"),
        ("mcts_ssap", {"rollout": "random"}, r"^rollout: unknown option for mcts_ssap"),
        ("mcts_ssap", {"normalize": "max"}, r"^normalize: must be one of deployment, sum, got 'max'$"),
        ("mcts_ssap", {"max_children": 2.5}, r"^max_children: must be an integer, got 2\.5$"),
        ("mcts_ssap", {"c": "big"}, r"^c: must be a number, got 'big'$"),
        ("rollout_ssap", {"samples": 3}, r"^samples: unknown option for rollout_ssap"),
        ("exact", {"max_support": True}, r"^max_support: must be an integer, got True$"),
        ("lookahead_ssap", {"inner": 0}, r"^inner: must be >= 1"),
    ],
)
def test_bad_options_give_one_line_naming_the_option(name, options, message):
    with pytest.raises(PlanningError, match=message):
        make_planner(name, iterations=3, **options)


def test_unknown_planner_lists_the_known_ones():
    with pytest.raises(PlanningError, match=r"^algorithm: unknown planner 'nope' \(known: .*mcts_ssap.*\)$"):
        make_planner("nope")
