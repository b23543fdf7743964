"""Scenario files, and the prior and hazard texts that name a file or hold YAML/JSON: the input layer
in front of the core's parsers.

The core (``planning/``) takes parsed data and compact text only: ``scenario_from_dict``,
``priors.parse_prior`` (``poisson:lam=4``) and ``horizon.parse_hazard`` (``0.05``, ``0.1;0.2``). Every
file and YAML text goes through the bounded reader (``io.files``) here. Errors are one line naming the
field: ``PlanningError`` for a bad value, ``FileError`` for a file that cannot be read.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from marsupial_deploy_ros.io.files import FileError, NumberError, load_yaml, read_structured
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.horizon import Horizon, horizon_from_spec, parse_hazard
from marsupial_deploy_ros.planning.priors import Prior, parse_prior, prior_from_spec
from marsupial_deploy_ros.planning.scenario import Scenario, scenario_from_dict

# Suffixes of a prior text that names a file holding a spec.
SPEC_FILE_SUFFIXES = (".yaml", ".yml", ".json")


def load_scenario(path: str | Path) -> Scenario:
    """Read a YAML or JSON scenario file (JSON by the .json suffix, otherwise YAML)."""
    p = Path(path)
    return scenario_from_dict(read_structured(p, "scenario file"), source=str(p))


def parse_yaml_text(text: str, field: str) -> Any:
    """Parsed inline YAML/JSON text (e.g. a prior given as a mapping); one-line PlanningError naming field."""
    try:
        return load_yaml(text, field)
    except NumberError as exc:  # a valid text holding an integer beyond float64: name it under field
        raise PlanningError(exc.under(field)) from None
    except FileError as exc:
        raise PlanningError(f"{field}: not a valid YAML/JSON mapping ({exc})") from None


def prior_from_text(text: str, field: str = "prior", what: str = "prior file") -> Prior:
    """A prior from user text: the name of a YAML/JSON file holding a spec (``*.yaml``, ``*.yml``,
    ``*.json``; ``what`` names it in a FileError), a YAML/JSON mapping (``{family: poisson, lam: 4}``),
    or the compact form of ``priors.parse_prior``."""
    if isinstance(text, str):
        stripped = text.strip()
        if not stripped.startswith("{") and stripped.lower().endswith(SPEC_FILE_SUFFIXES):
            return prior_from_spec(read_structured(Path(stripped), what), field)
        if stripped.startswith("{"):
            return prior_from_spec(parse_yaml_text(stripped, field), field)
    return parse_prior(text, field)


def hazard_from_text(text: str, field: str = "--hazard") -> Horizon:
    """A hazard from user text: YAML/JSON (``[0.1, 0.3]``, ``{stages: [8, 10], probs: [0.3, 0.7]}``) or
    the compact form of ``horizon.parse_hazard`` (``0.05``, ``0.1;0.1;0.5``)."""
    stripped = text.strip()
    if stripped.startswith(("{", "[")):
        return horizon_from_spec(parse_yaml_text(stripped, field), field)
    return parse_hazard(text, field)
