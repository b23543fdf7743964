"""PlannerConfig validation: every bad parameter is one MissionError line naming it."""

from __future__ import annotations

import pytest

from marsupial_deploy_ros.mission.config import (
    DEFAULT_ALGORITHM,
    PARAMETERS,
    TUNABLE,
    PlannerConfig,
    config_from_parameters,
    retune,
)
from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.mission.parameters import Kind

BASE = {
    "carrier_ids": ["c0", "c1"],
    "passengers": [1, 2],
    "num_stages": 5,
    "prior": "poisson:lam=4",
    "algorithm": "ssap",
}


def make(**changes) -> PlannerConfig:
    params = {**BASE, **changes}
    params = {k: v for k, v in params.items() if v is not ...}
    return config_from_parameters(params)


def test_parameters_table_is_complete_and_typed() -> None:
    names = [p.name for p in PARAMETERS]
    assert len(names) == len(set(names))
    for required in (
        "carrier_ids",
        "passengers",
        "num_stages",
        "prior",
        "prior_recording",
        "algorithm",
        "iterations",
        "time_budget",
        "exploration",
        "conflict_radius",
        "overlaps",
        "scenario",
        "stage_timeout",
        "seed",
        "journal",
    ):
        assert required in names
    for p in PARAMETERS:
        assert p.description and p.kind in Kind
        assert p.check(p.default) == p.default
    assert set(TUNABLE) == {"stage_timeout", "algorithm", "iterations", "time_budget", "exploration"}
    # The defaults alone describe no mission: carrier_ids is required.
    with pytest.raises(MissionError, match="parameter 'carrier_ids'"):
        config_from_parameters({p.name: p.default for p in PARAMETERS})


def test_valid_config_fields() -> None:
    cfg = make()
    assert cfg.carrier_ids == ("c0", "c1")
    assert cfg.passengers == (1, 2)
    assert cfg.num_stages == 5
    assert cfg.algorithm == "ssap"
    assert cfg.iterations is None and cfg.time_budget is None and cfg.exploration is None
    assert cfg.prior.mean() == pytest.approx(4.0)
    assert cfg.overlaps is None and cfg.scenario is None


def test_default_algorithm_is_a_registered_online_planner() -> None:
    cfg = make(algorithm=...)
    assert cfg.algorithm == DEFAULT_ALGORITHM
    assert callable(cfg.new_planner().decide)


def test_one_passenger_count_applies_to_every_carrier() -> None:
    assert make(passengers=2).passengers == (2, 2)
    assert make(passengers=[3]).passengers == (3, 3)


def test_float_integers_and_int_doubles_are_accepted() -> None:
    cfg = make(num_stages=5.0, stage_timeout=2, seed=3)
    assert cfg.num_stages == 5 and cfg.stage_timeout == 2.0 and cfg.seed == 3


@pytest.mark.parametrize(
    ("changes", "name"),
    [
        ({"carrier_ids": []}, "carrier_ids"),
        ({"carrier_ids": ...}, "carrier_ids"),
        ({"carrier_ids": ["c0", ""]}, "carrier_ids"),
        ({"carrier_ids": ["c0", "c0"]}, "carrier_ids"),
        ({"carrier_ids": ["c0", "1bad"]}, "carrier_ids"),
        ({"carrier_ids": [1, 2]}, "carrier_ids"),
        ({"carrier_ids": 7}, "carrier_ids"),
        ({"passengers": ...}, "passengers"),
        ({"passengers": [1, 2, 3]}, "passengers"),
        ({"passengers": [1, 6]}, "passengers"),  # more passengers than stages
        ({"passengers": [-1, 1]}, "passengers"),
        ({"passengers": "two"}, "passengers"),
        ({"passengers": [1.5, 1]}, "passengers"),
        ({"passengers": True}, "passengers"),
        ({"num_stages": ...}, "num_stages"),
        ({"num_stages": 0}, "num_stages"),
        ({"num_stages": "5"}, "num_stages"),
        ({"num_stages": 2.5}, "num_stages"),
        ({"prior": "zeta:s=2"}, "prior"),  # unknown prior family
        ({"prior": "poisson:lam=-1"}, "prior"),
        ({"prior": ""}, "prior"),
        ({"prior": 4}, "prior"),
        ({"algorithm": "no_such_planner"}, "algorithm"),
        ({"algorithm": "oracle"}, "algorithm"),  # hindsight planner cannot run online
        ({"iterations": -5}, "iterations"),
        ({"iterations": "many"}, "iterations"),
        ({"time_budget": -0.1}, "time_budget"),
        ({"time_budget": float("nan")}, "time_budget"),
        ({"exploration": -1.0}, "exploration"),
        ({"conflict_radius": -1.0}, "conflict_radius"),
        ({"conflict_radius": "far"}, "conflict_radius"),
        ({"stage_timeout": 0.0}, "stage_timeout"),
        ({"stage_timeout": True}, "stage_timeout"),
        ({"seed": -1}, "seed"),
        ({"exploration": 2.0}, "exploration"),  # ssap takes no exploration constant
        ({"overlaps": "[[[c0, 0], [c9, 1]]]"}, "overlaps"),
        ({"overlaps": "{a: 1}"}, "overlaps"),
        ({"overlaps": "[[[c0, 0], [c1, 1]]]", "conflict_radius": 1.0}, "overlaps"),
        ({"overlaps": "[unclosed"}, "overlaps"),
        ({"scenario": "/nonexistent/scenario.yaml"}, "scenario"),
        ({"journal": 5}, "journal"),
        ({"pasengers": 2}, "pasengers"),  # typo: unknown parameter
    ],
)
def test_bad_parameter_is_one_line_naming_it(changes: dict, name: str) -> None:
    with pytest.raises(MissionError) as info:
        make(**changes)
    message = str(info.value)
    assert message.startswith(f"parameter '{name}':"), message
    assert "\n" not in message


def test_explicit_overlaps_parse(tmp_path) -> None:
    cfg = make(overlaps='[[["c0", 0], ["c1", 1]]]')
    problem = cfg.problem()
    adj = problem.conflicts.adjacency
    n = cfg.num_stages
    assert adj[0 * n + 0, 1 * n + 1] and adj[1 * n + 1, 0 * n + 0]
    assert adj.sum() == 2


def test_problem_matches_parameters() -> None:
    cfg = make()
    problem = cfg.problem()
    assert tuple(problem.carriers) == ("c0", "c1")
    assert list(problem.passengers) == [1, 2]
    assert problem.stages == 5
    assert problem.valid.all()


def test_fingerprint_changes_with_the_mission_not_the_timeout() -> None:
    assert make().fingerprint() == make(stage_timeout=9.0).fingerprint()
    assert make().fingerprint() != make(passengers=[2, 2]).fingerprint()
    assert make().fingerprint() != make(prior="poisson:lam=5").fingerprint()


def _write_recording(path, values) -> None:
    from marsupial_deploy_ros.io.bags import write_decision_points
    from marsupial_deploy_ros.io.messages import DecisionPointRecord

    records = [
        DecisionPointRecord(stamp_ns=1000 + j, carrier_id="c0", stage=j, valid=True, value=float(v))
        for j, v in enumerate(values)
    ]
    records.append(
        DecisionPointRecord(stamp_ns=5000, carrier_id="c0", stage=len(values), valid=False, value=99.0)
    )
    write_decision_points(path, records)


def test_prior_fitted_from_a_recording(tmp_path) -> None:
    path = tmp_path / "points.mcap"
    values = [2, 5, 3, 6, 4, 4]
    _write_recording(path, values)
    cfg = make(prior="poisson", prior_recording=str(path))
    assert cfg.prior.mean() == pytest.approx(sum(values) / len(values))  # Poisson MLE = sample mean
    assert cfg.fingerprint() != make().fingerprint()


@pytest.mark.parametrize("content", [b"", b"\x89MCAP0\r\n\x00\x01", b"not a bag"])
def test_damaged_prior_recording_is_one_line(tmp_path, content) -> None:
    path = tmp_path / "points.mcap"
    path.write_bytes(content)
    with pytest.raises(MissionError) as info:
        make(prior="poisson", prior_recording=str(path))
    assert str(info.value).startswith("parameter 'prior_recording':") and "\n" not in str(info.value)


def test_prior_recording_needs_a_fittable_family(tmp_path) -> None:
    path = tmp_path / "points.mcap"
    _write_recording(path, [1, 2, 3])
    with pytest.raises(MissionError, match=r"^parameter 'prior':"):
        make(prior="normal:mean=1,std=1", prior_recording=str(path))
    with pytest.raises(MissionError, match=r"^parameter 'prior_recording':"):
        make(prior="poisson", prior_recording=str(tmp_path / "missing.mcap"))


def test_exact_with_a_prior_wider_than_it_holds_is_refused_at_start() -> None:
    """The node refuses at start what `evaluate -a exact` refuses before its first solve."""
    message = (
        r"^parameter 'algorithm': prior: \{'family': 'poisson', 'lam': 4\.0\} has 29 values \(carrier c0, "
        r"stage 0\) and the exact planner holds at most max_support=10; give a pmf of at most 10 values or "
        r"a larger max_support$"
    )
    with pytest.raises(MissionError, match=message):
        make(algorithm="exact")
    assert make(algorithm="exact", prior="pmf:support=0;2;5,probs=0.5;0.3;0.2").algorithm == "exact"
    with pytest.raises(MissionError, match=message):
        retune(make(), {"algorithm": "exact"})  # switching to exact while the node runs: refused alike
    hazard = r"^parameter 'algorithm': hazard: the exact solver needs known horizons"
    with pytest.raises(MissionError, match=hazard):
        make(algorithm="exact", prior="pmf:support=0;2;5,probs=0.5;0.3;0.2", hazard="0.1")


def test_num_stages_has_the_problem_size_limits() -> None:
    """num_stages is refused by the core's own size rules (MAX_STAGES, then MAX_POINTS decision points
    for carriers x stages) in one line naming it, a huge integer quoted, never kept in the config."""
    from marsupial_deploy_ros.planning.conflicts import MAX_POINTS
    from marsupial_deploy_ros.planning.errors import brief
    from marsupial_deploy_ros.planning.problem import MAX_STAGES

    one = {"carrier_ids": ["a"], "passengers": [2], "prior": "poisson:lam=4", "algorithm": ...}
    cases = [
        (10**400, f"must be 0 <= x <= {MAX_STAGES}, got {brief(10**400)}"),
        (10**5000, f"must be 0 <= x <= {MAX_STAGES}, got <int>"),
        (MAX_STAGES + 1, f"must be 0 <= x <= {MAX_STAGES}, got {MAX_STAGES + 1}"),
        (
            MAX_POINTS + 1,
            f"1 carriers x {MAX_POINTS + 1} stages = {MAX_POINTS + 1} decision points (limit 20000)",
        ),
    ]
    for stages, message in cases:
        with pytest.raises(MissionError) as info:
            make(**one, num_stages=stages)
        assert str(info.value) == f"parameter 'num_stages': {message}"
    assert make(**one, num_stages=MAX_POINTS).num_stages == MAX_POINTS
    with pytest.raises(MissionError) as info:
        make(carrier_ids=["a", "b"], num_stages=MAX_POINTS // 2 + 1)
    assert str(info.value) == (
        "parameter 'num_stages': 2 carriers x 10001 stages = 20002 decision points (limit 20000)"
    )
    assert make(carrier_ids=["a", "b"], num_stages=MAX_POINTS // 2).num_stages == MAX_POINTS // 2


def test_huge_passenger_counts_are_quoted() -> None:
    from marsupial_deploy_ros.planning.errors import brief

    for huge in (10**400, 10**5000):
        with pytest.raises(MissionError) as info:
            make(passengers=[huge])
        assert str(info.value) == (
            f"parameter 'passengers': {brief(huge)} passengers but only 5 stages for carrier 'c0'"
        )


def test_the_budget_parameters_have_the_planner_limits() -> None:
    """iterations and time_budget: the descriptor ranges are planning.planner's MAX_ITERATIONS and
    MAX_TIME_BUDGET (make_planner's and every command's limits), inclusive; one step beyond is one line."""
    from marsupial_deploy_ros.planning.planner import MAX_ITERATIONS, MAX_TIME_BUDGET

    by = {p.name: p for p in PARAMETERS}
    assert (by["iterations"].maximum, by["time_budget"].maximum) == (MAX_ITERATIONS, MAX_TIME_BUDGET)
    assert make(algorithm="mcts_ssap", iterations=MAX_ITERATIONS).iterations == MAX_ITERATIONS
    assert make(algorithm="mcts_ssap", time_budget=MAX_TIME_BUDGET).time_budget == MAX_TIME_BUDGET
    for changes in ({"iterations": MAX_ITERATIONS + 1}, {"time_budget": 3600.5}, {"time_budget": 1e80}):
        with pytest.raises(MissionError) as info:
            make(algorithm="mcts_ssap", **changes)
        (name,) = changes
        assert str(info.value).startswith(f"parameter '{name}': must be 0") and "\n" not in str(info.value)
