"""Planner parameters -> validated PlannerConfig (one-line MissionError naming the parameter).

The deploy_planner node declares every entry of `PARAMETERS` (mission.parameters.ParameterSpec:
typed, ranged, read-only unless tunable) and passes the resulting ``{name: value}`` dict to
`config_from_parameters`. A missing key takes its default; an unknown key, a wrong type or a bad
value raises ``MissionError("parameter '<name>': ...")``. `retune` applies the tunables
(`TUNABLE`) to a running mission's config.

Two ways to describe the mission:

* ``scenario: path/to/file.yaml`` -- the scenario (io.specs.load_scenario) fixes carriers,
  passengers, stages, priors, conflicts and the validity schedule exactly as
  ``marsupial-deploy evaluate --scenario`` sees them. ``carrier_ids`` / ``passengers`` /
  ``num_stages`` may be left unset or must agree; ``prior`` / ``prior_recording`` / ``overlaps`` /
  ``conflict_radius`` must be left at their defaults.
* otherwise ``carrier_ids``, ``passengers`` (one int per carrier, or one int for all) and
  ``num_stages`` are required; the prior is ``prior`` (a spec string such as ``poisson:lam=4``,
  ``cmp:lam=3,nu=0.7``, parsed by io.specs.prior_from_text) or, with ``prior_recording``, the
  family named by ``prior`` fitted to that recording's valid values; conflicts come from explicit
  ``overlaps`` (YAML/JSON text) or from ``conflict_radius`` on the positions carriers report.
  Future stages are assumed valid unless a carrier reports otherwise.

`PlannerConfig.problem()` builds the static Problem, `PlannerConfig.new_planner()` the planner
(``make_planner(algorithm, seed=seed, iterations=..., time_budget=..., exploration=...)``, the same
call `evaluate` makes for its trial 0), `PlannerConfig.fingerprint()` the hash a journal is tied to.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from marsupial_deploy_ros.io.files import brief
from marsupial_deploy_ros.io.share import Resource, resolve
from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.mission.parameters import Kind, ParameterSpec, fail, validate
from marsupial_deploy_ros.planning.conflicts import MAX_RADIUS, check_points
from marsupial_deploy_ros.planning.planner import MAX_ITERATIONS, MAX_TIME_BUDGET
from marsupial_deploy_ros.planning.planners.mcts import MAX_EXPLORATION
from marsupial_deploy_ros.planning.problem import MAX_STAGES

DEFAULT_ALGORITHM = "rollout_fleet"
DEFAULT_PRIOR = "poisson:lam=4"

# A carrier id becomes a topic namespace (/<carrier_id>/decision_point): one ROS name token.
_CARRIER_ID = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec(
        "carrier_ids",
        [],
        Kind.STRING_ARRAY,
        "carrier ids, one topic namespace each (required without scenario)",
    ),
    ParameterSpec(
        "passengers",
        [],
        Kind.INTEGER_ARRAY,
        "passengers per carrier, in carrier_ids order; one value applies to every carrier",
        minimum=0,
    ),
    ParameterSpec(
        "num_stages",
        0,
        Kind.INTEGER,
        "number of stages N (required without scenario)",
        minimum=0,
        maximum=MAX_STAGES,
    ),
    ParameterSpec(
        "prior",
        DEFAULT_PRIOR,
        Kind.STRING,
        "value prior spec, e.g. poisson:lam=4, cmp:lam=3,nu=0.7, poisson_gamma:shape=8,rate=2 (learns), "
        "or a YAML/JSON file holding one (e.g. a previous mission's prior_out)",
    ),
    ParameterSpec(
        "learning",
        "carrier",
        Kind.STRING,
        "with an uncertain prior: carrier (each learns from its own values), team (from all), off",
    ),
    ParameterSpec(
        "prior_out",
        "",
        Kind.STRING,
        "file the posterior of an uncertain prior is written to at mission end (empty = none)",
    ),
    ParameterSpec(
        "hazard",
        "",
        Kind.STRING,
        "random horizon: the mission may end after any stage with this probability, e.g. 0.05; per stage "
        "'0.1;0.2', a distribution over N '{stages: [8, 10], probs: [0.3, 0.7]}', or per carrier "
        "'{r1: 0.05}' (a carrier left out has the known horizon, a key naming no carrier is refused); "
        "empty = the known horizon",
    ),
    ParameterSpec(
        "prior_recording",
        "",
        Kind.STRING,
        "rosbag2 recording (path or installed name) whose valid values the family of 'prior' is fitted to "
        "(empty = use 'prior')",
    ),
    ParameterSpec(
        "algorithm",
        DEFAULT_ALGORITHM,
        Kind.STRING,
        "online planner name (see marsupial-deploy evaluate --help)",
        tunable=True,
    ),
    ParameterSpec(
        "iterations",
        0,
        Kind.INTEGER,
        "planner iterations per decision (0 = planner default)",
        minimum=0,
        maximum=MAX_ITERATIONS,
        tunable=True,
    ),
    ParameterSpec(
        "time_budget",
        0.0,
        Kind.DOUBLE,
        "planner time budget per decision in seconds (0 = none)",
        minimum=0.0,
        maximum=MAX_TIME_BUDGET,
        tunable=True,
    ),
    ParameterSpec(
        "exploration",
        0.0,
        Kind.DOUBLE,
        "MCTS exploration constant (0 = planner default)",
        minimum=0.0,
        maximum=float(MAX_EXPLORATION),  # a DOUBLE parameter: its range is a float
        tunable=True,
    ),
    ParameterSpec(
        "conflict_radius",
        0.0,
        Kind.DOUBLE,
        "points closer than this (m) overlap (0 = no position conflicts)",
        minimum=0.0,
        maximum=MAX_RADIUS,
    ),
    ParameterSpec(
        "overlaps",
        "",
        Kind.STRING,
        "explicit overlaps as YAML/JSON, a list of overlaps, each a list of [carrier_id, stage] points",
    ),
    ParameterSpec(
        "scenario",
        "",
        Kind.STRING,
        "scenario file (path or installed name) fixing carriers/passengers/stages/prior/conflicts/validity",
    ),
    ParameterSpec(
        "stage_timeout",
        5.0,
        Kind.DOUBLE,
        "seconds (node clock) to wait for the other carriers after a stage's first point; missing ones "
        "count invalid",
        minimum=0.0,
        exclusive_minimum=True,
        maximum=1e6,
        tunable=True,
    ),
    ParameterSpec(
        "seed", 0, Kind.INTEGER, "planner random seed (same as evaluate --seed)", minimum=0, maximum=2**63 - 1
    ),
    ParameterSpec("journal", "", Kind.STRING, "append-only journal file for restart recovery (empty = none)"),
    ParameterSpec(
        "trust_carrier_counts",
        False,
        Kind.BOOL,
        "a carrier-reported passengers_remaining larger than the planner's count is the truth (carriers "
        "running passenger_release); off for recordings, whose counts do not follow the commands",
    ),
)

#: The mission parameters that may change while the planner runs (from the next decision on).
TUNABLE = tuple(p.name for p in PARAMETERS if p.tunable)

_BY_NAME = {p.name: p for p in PARAMETERS}


@dataclass(frozen=True)
class PlannerConfig:
    """Validated planner configuration; carrier_ids/passengers/num_stages are final (scenario applied)."""

    carrier_ids: tuple[str, ...]
    passengers: tuple[int, ...]
    num_stages: int
    prior_text: str  # the spec the prior came from ("" when a scenario fixes the priors)
    prior_recording: str
    algorithm: str
    iterations: int | None
    time_budget: float | None
    exploration: float | None
    conflict_radius: float
    overlaps: Any  # parsed overlaps (list) or None
    scenario_path: str
    stage_timeout: float
    seed: int
    journal: str
    trust_carrier_counts: bool = False
    learning: str = "carrier"
    prior_out: str = ""
    hazard_text: str = ""
    horizons: Any = field(default=None, compare=False, repr=False)  # planning.horizon specs (None: known)
    prior: Any = field(default=None, compare=False, repr=False)  # planning.priors.Prior (None with scenario)
    scenario: Any = field(default=None, compare=False, repr=False)  # planning.scenario.Scenario or None
    raw: Mapping[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def problem(self, positions: Any = None, valid: Any = None) -> Any:
        """The Problem the planner sees: the scenario's, or built from the parameters.

        `positions` ((C, N, 3), NaN where unknown) adds conflicts by `conflict_radius` between the
        points of different carriers (only where `valid`, if given); without a
        scenario every stage is valid in the schedule (reports update `StageState.valid`).
        """
        if self.scenario is not None:
            return self.scenario.problem
        from marsupial_deploy_ros.planning.conflicts import Conflicts
        from marsupial_deploy_ros.planning.problem import Problem

        conflicts = None
        if self.overlaps is not None:
            conflicts = Conflicts.from_overlaps(self.overlaps, self.carrier_ids, self.num_stages)
        elif self.conflict_radius > 0 and positions is not None:
            conflicts = Conflicts.from_positions(positions, self.conflict_radius, valid)
        return Problem.stationary(
            self.carrier_ids,
            list(self.passengers),
            self.num_stages,
            self.prior,
            conflicts=conflicts,
            hazard=self.horizons,
            learning=self.learning,
        )

    def new_planner(self) -> Any:
        """A fresh planner, made exactly as `evaluate` makes the one for trial 0."""
        from marsupial_deploy_ros.planning.planner import make_planner

        options: dict[str, Any] = {}
        if self.exploration is not None:
            options["exploration"] = self.exploration
        return make_planner(
            self.algorithm,
            seed=self.seed,
            iterations=self.iterations,
            time_budget=self.time_budget,
            **options,
        )

    @property
    def positions_matter(self) -> bool:
        """True when conflicts are derived from reported positions (Problem rebuilt as they arrive)."""
        return self.scenario is None and self.overlaps is None and self.conflict_radius > 0

    def fingerprint(self) -> str:
        """sha256 over everything that defines the mission and its decisions (journal identity)."""
        scenario_digest = ""
        if self.scenario_path:
            from marsupial_deploy_ros.io.files import FileError, read_bytes

            try:
                scenario_digest = hashlib.sha256(read_bytes(self.scenario_path, "scenario file")).hexdigest()
            except FileError:
                scenario_digest = "unreadable"
        data = {
            "carrier_ids": list(self.carrier_ids),
            "passengers": list(self.passengers),
            "num_stages": self.num_stages,
            "prior": self.prior_text,
            "prior_recording": self.prior_recording,
            "learning": self.learning,
            "hazard": self.hazard_text,
            "conflict_radius": self.conflict_radius,
            "overlaps": self.overlaps,
            "scenario": scenario_digest,
        }
        text = json.dumps(data, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def summary(self) -> dict[str, Any]:
        """Plain dict of the configuration (journal header, diagnostics)."""
        return {
            "carrier_ids": list(self.carrier_ids),
            "passengers": list(self.passengers),
            "num_stages": self.num_stages,
            "prior": self.prior_text,
            "prior_recording": self.prior_recording,
            "learning": self.learning,
            "prior_out": self.prior_out,
            "hazard": self.hazard_text,
            "algorithm": self.algorithm,
            "iterations": self.iterations,
            "time_budget": self.time_budget,
            "exploration": self.exploration,
            "conflict_radius": self.conflict_radius,
            "overlaps": self.overlaps,
            "scenario": self.scenario_path,
            "stage_timeout": self.stage_timeout,
            "seed": self.seed,
        }


def _is_file_spec(text: str) -> bool:
    return Path(text.strip()).suffix.lower() in (".yaml", ".yml", ".json")


def _parse_hazard(text: str, carriers: tuple[str, ...]) -> Any:
    """The ``hazard`` parameter: None (known horizon), a Horizon, or carrier -> Horizon (a mapping read
    by ``horizon.horizons_from_spec``)."""
    from marsupial_deploy_ros.io.specs import hazard_from_text
    from marsupial_deploy_ros.planning.errors import PlanningError
    from marsupial_deploy_ros.planning.horizon import horizons_from_spec

    if not text.strip():
        return None
    try:
        if text.strip().startswith("{"):
            from marsupial_deploy_ros.io.files import FileError, NumberError, load_yaml

            try:
                data = load_yaml(text, "hazard")
            except NumberError as exc:
                raise fail("hazard", exc.under("hazard")) from None
            except FileError as exc:
                raise fail("hazard", f"not YAML/JSON: {str(exc).removeprefix('hazard: ')}") from None
            return dict(zip(carriers, horizons_from_spec(data, carriers), strict=True))
        return hazard_from_text(text, "hazard")
    except PlanningError as exc:
        raise fail("hazard", str(exc)) from None


def _parse_prior(name: str, text: str) -> Any:
    from marsupial_deploy_ros.io.specs import prior_from_text
    from marsupial_deploy_ros.planning.errors import PlanningError

    try:
        return prior_from_text(text)
    except PlanningError as exc:
        raise fail(name, str(exc)) from None
    except Exception as exc:  # a parser bug must still not become a traceback for the user
        raise fail(name, f"cannot parse {brief(text)}: {exc}") from None


def _fit_prior(family_text: str, path: str) -> Any:
    """Fit the family named by `family_text` (poisson, cmp, histogram) to a recording's valid values.

    The same fit as ``marsupial-deploy fit-prior`` (fitting.fit_prior on io.values.values_from_recording).
    """
    from marsupial_deploy_ros.errors import USER_ERRORS
    from marsupial_deploy_ros.io.values import values_from_recording
    from marsupial_deploy_ros.planning import fitting

    family = family_text.split(":", 1)[0].strip().lower() or "poisson"
    if family not in getattr(fitting, "FIT_FAMILIES", ("poisson", "cmp", "histogram")):
        raise fail("prior", f"cannot fit family {brief(family)} to a recording (poisson, cmp or histogram)")
    if not Path(path).exists():
        raise fail("prior_recording", f"no such file: {path}")
    try:
        values = values_from_recording(path)
        if len(values) == 0:
            raise fail("prior_recording", f"{path} holds no valid decision-point values")
        return fitting.fit_prior(values, family)
    except MissionError:
        raise
    except USER_ERRORS as exc:
        raise fail("prior_recording", str(exc)) from None


def _parse_overlaps(text: str) -> Any:
    from marsupial_deploy_ros.io.files import FileError, NumberError, load_yaml

    try:
        data = load_yaml(text, "overlaps")
    except NumberError as exc:
        raise fail("overlaps", exc.under("overlaps")) from None
    except FileError as exc:
        raise fail("overlaps", f"not YAML/JSON: {exc}") from None
    if data is None:
        return None
    if not isinstance(data, list):
        raise fail("overlaps", f"expected a list of overlaps, got {type(data).__name__}")
    return data


def config_from_parameters(params: Mapping[str, Any]) -> PlannerConfig:
    """Validate node parameters (missing keys take their defaults) and build a PlannerConfig.

    Raises MissionError with one line naming the parameter for unknown keys, wrong types, an empty
    carrier list, more passengers than stages, an unknown prior family or algorithm, and so on.
    """
    if not isinstance(params, Mapping):
        raise MissionError(f"parameters: expected a mapping, got {type(params).__name__}")
    v = validate(PARAMETERS, params)
    # a path, or the name of a scenario / recording installed with the package
    v["scenario"] = resolve(v["scenario"], Resource.SCENARIO)
    v["prior_recording"] = resolve(v["prior_recording"], Resource.RECORDING)
    from marsupial_deploy_ros.planning.errors import PlanningError
    from marsupial_deploy_ros.planning.learning import check_learning

    try:
        learning = check_learning(v["learning"])
    except PlanningError as exc:
        raise fail("learning", str(exc)) from None

    overlaps = _parse_overlaps(v["overlaps"]) if v["overlaps"].strip() else None
    if overlaps is not None and v["conflict_radius"] > 0:
        raise fail("overlaps", "give either overlaps or conflict_radius, not both")

    scenario = None
    prior = None
    prior_text = v["prior"]
    if v["scenario"]:
        scenario = _load_scenario(v["scenario"])
        problem = scenario.problem
        carriers = tuple(str(c) for c in problem.carriers)
        passengers = tuple(int(p) for p in problem.passengers)
        stages = int(problem.stages)
        if v["carrier_ids"] and tuple(v["carrier_ids"]) != carriers:
            raise fail("carrier_ids", f"{v['carrier_ids']} differ from the scenario's {list(carriers)}")
        given = v["passengers"]
        if given and given != list(passengers) and not (len(given) == 1 and set(passengers) == set(given)):
            raise fail("passengers", f"{given} differ from the scenario's {list(passengers)}")
        if v["num_stages"] and v["num_stages"] != stages:
            raise fail("num_stages", f"{v['num_stages']} differs from the scenario's {stages}")
        for name in ("prior", "prior_recording", "overlaps", "conflict_radius", "hazard", "learning"):
            if v[name] != _BY_NAME[name].default:
                raise fail(name, "the scenario fixes it; leave it at its default")
        prior_text = ""
        for c in carriers:
            check_carrier_id(c, "scenario")
    else:
        carriers = tuple(v["carrier_ids"])
        if not carriers:
            raise fail("carrier_ids", "required: a non-empty list of carrier ids (or give 'scenario')")
        for c in carriers:
            check_carrier_id(c)
        if len(set(carriers)) != len(carriers):
            dupes = sorted({c for c in carriers if carriers.count(c) > 1})
            raise fail("carrier_ids", f"duplicate carrier id {brief(dupes[0])}")
        stages = v["num_stages"]
        if stages < 1:
            raise fail("num_stages", f"required: an integer >= 1, got {stages}")
        try:
            check_points(len(carriers), stages, "num_stages")
        except PlanningError as exc:
            raise fail("num_stages", str(exc)) from None
        given = v["passengers"]
        if not given:
            raise fail("passengers", "required: one integer per carrier (or one integer for all)")
        elif len(given) == 1:
            passengers = (given[0],) * len(carriers)
        elif len(given) != len(carriers):
            raise fail("passengers", f"{len(given)} values for {len(carriers)} carriers")
        else:
            passengers = tuple(given)
        for c, p in zip(carriers, passengers, strict=True):
            if p < 0:
                raise fail("passengers", f"must be >= 0, got {brief(p)} for carrier {brief(c)}")
            if p > stages:
                raise fail(
                    "passengers", f"{brief(p)} passengers but only {stages} stages for carrier {brief(c)}"
                )
        if v["prior_recording"]:
            prior = _fit_prior(v["prior"], v["prior_recording"])
            prior_text = _prior_spec_text(prior, v["prior"])
        else:
            if not prior_text.strip():
                raise fail("prior", "required: a prior spec such as poisson:lam=4")
            prior = _parse_prior("prior", prior_text)
            if _is_file_spec(prior_text):  # pin the journal to the file's content, not its name
                prior_text = _prior_spec_text(prior, prior_text)
        if overlaps is not None:
            _check_overlaps(overlaps, carriers, stages)

    horizons = _parse_hazard(v["hazard"], carriers) if scenario is None else None
    if v["prior_out"]:
        from marsupial_deploy_ros.planning.learning import is_uncertain

        uncertain = prior if scenario is None else scenario.problem.priors[0][0]
        if not is_uncertain(uncertain):
            raise fail(
                "prior_out", "needs an uncertain prior (poisson_gamma, dirichlet, cmp_refit, normal_gamma)"
            )
        _check_prior_out(str(v["prior_out"]))
    if v["journal"] and not str(v["journal"]).strip():
        raise fail("journal", f"must be a path (empty = none), got {brief(v['journal'])}")
    config = PlannerConfig(
        carrier_ids=carriers,
        passengers=passengers,
        num_stages=stages,
        prior_text=prior_text,
        prior_recording=v["prior_recording"],
        algorithm=v["algorithm"],
        iterations=v["iterations"] or None,
        time_budget=v["time_budget"] or None,
        exploration=v["exploration"] or None,
        conflict_radius=v["conflict_radius"],
        overlaps=overlaps,
        scenario_path=v["scenario"],
        stage_timeout=v["stage_timeout"],
        seed=v["seed"],
        journal=v["journal"],
        trust_carrier_counts=bool(v["trust_carrier_counts"]),
        learning=learning if scenario is None else scenario.problem.learning,
        prior_out=v["prior_out"],
        hazard_text=v["hazard"],
        horizons=horizons,
        prior=prior,
        scenario=scenario,
        raw=dict(v),
    )
    _check_algorithm(config)
    return config


def retune(config: PlannerConfig, changes: Mapping[str, object]) -> PlannerConfig:
    """`config` with new values of tunable parameters (validated as at start-up); MissionError.

    Structural parameters cannot change here: they define the mission (and its journal)."""
    specs = {p.name: p for p in PARAMETERS}
    updates: dict[str, object] = {}
    for name, raw in changes.items():
        spec = specs.get(name)
        if spec is None or not spec.tunable:
            raise fail(name, "read-only while the node runs (restart or reconfigure the node)")
        value = spec.check(raw)
        if name in ("iterations", "time_budget", "exploration"):
            value = value or None  # 0 = the planner's default, as at start-up
        updates[name] = value
    new = replace(config, **updates, raw={**config.raw, **{k: specs[k].check(v) for k, v in changes.items()}})
    _check_algorithm(new)
    return new


def _check_prior_out(path: str) -> None:
    """At start-up, not when the mission ends: nothing at `path` or a regular file (the posterior
    replaces it with a rename, which would replace a device or a FIFO too).
    A missing directory is the coordinator's error report at the end (it may be made meanwhile)."""
    from marsupial_deploy_ros.io.files import FileError, check_file

    if not path.strip():
        raise fail("prior_out", f"must be a path (empty = not written), got {brief(path)}")
    try:
        check_file(path, "prior_out")
    except FileError as exc:
        raise fail("prior_out", f"{exc}; not replaced") from None


def check_carrier_id(carrier: str, name: str = "carrier_ids") -> None:
    """The one rule for a carrier id (a ROS name token: it names topics); a ParameterError names `name`."""
    if not carrier:
        raise fail(name, "empty carrier id")
    if not _CARRIER_ID.match(carrier):
        raise fail(
            name,
            f"carrier id {brief(carrier)} is not a ROS name token (letters, digits, _; no leading digit)",
        )


def _load_scenario(path: str) -> Any:
    from marsupial_deploy_ros.errors import USER_ERRORS
    from marsupial_deploy_ros.io.specs import load_scenario

    try:
        return load_scenario(path)
    except USER_ERRORS as exc:
        raise fail("scenario", str(exc)) from None
    except Exception as exc:  # never a traceback for a bad file
        raise fail("scenario", f"cannot load {path}: {type(exc).__name__}: {exc}") from None


def _prior_spec_text(prior: Any, fallback: str) -> str:
    try:
        spec = prior.to_spec()
    except Exception:
        return fallback
    return json.dumps(spec, sort_keys=True, default=str)


def _check_overlaps(overlaps: Any, carriers: tuple[str, ...], stages: int) -> None:
    from marsupial_deploy_ros.errors import USER_ERRORS
    from marsupial_deploy_ros.planning.conflicts import Conflicts

    try:
        Conflicts.from_overlaps(overlaps, carriers, stages)
    except USER_ERRORS as exc:
        raise fail("overlaps", str(exc)) from None
    except Exception as exc:
        raise fail("overlaps", f"{type(exc).__name__}: {exc}") from None


def _check_algorithm(config: PlannerConfig) -> None:
    """The algorithm must exist and be an online planner (hindsight planners cannot run live), and a
    planner with a ``check_problem`` must accept the mission's problem (exact: a prior it holds whole)."""
    from marsupial_deploy_ros.errors import USER_ERRORS

    try:
        planner = config.new_planner()
    except USER_ERRORS as exc:
        name = "exploration" if "exploration" in str(exc) else "algorithm"
        raise fail(name, str(exc)) from None
    except TypeError as exc:
        raise fail("algorithm", f"{brief(config.algorithm)} rejects the options: {exc}") from None
    if not callable(getattr(planner, "decide", None)):
        raise fail(
            "algorithm", f"{brief(config.algorithm)} is an offline (hindsight) planner; use an online one"
        )
    check = getattr(planner, "check_problem", None)
    if check is not None:
        try:
            check(config.problem())
        except USER_ERRORS as exc:
            raise fail("algorithm", str(exc)) from None
