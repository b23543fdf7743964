"""The carrier-id rule in fleet_relay and carrier_simulator (no ROS graph): one line naming the parameter."""

from __future__ import annotations

import pytest

from marsupial_deploy_ros.mission.errors import MissionError
from marsupial_deploy_ros.nodes.fleet_relay import PARAMETERS, relay_settings

DEFAULTS = {p.name: p.default for p in PARAMETERS}


def settings(**values):
    return relay_settings({**DEFAULTS, "carrier_ids": ["a", "b"], "num_stages": 3, **values})


def test_good_settings():
    carriers, stages, _comms = settings()
    assert carriers == ("a", "b") and stages == 3


@pytest.mark.parametrize(
    ("ids", "line"),
    [
        (["", "b"], "parameter 'carrier_ids': empty carrier id"),
        ([" ", "b"], "parameter 'carrier_ids': carrier id ' ' is not a ROS name token"),
        (["a/b"], "parameter 'carrier_ids': carrier id 'a/b' is not a ROS name token"),
    ],
)
def test_a_carrier_id_that_cannot_name_a_topic_is_refused(ids, line):
    # was: rclpy's InvalidTopicNameException on the relay's inbox topic, naming no parameter
    with pytest.raises(MissionError) as err:
        settings(carrier_ids=ids)
    assert str(err.value).startswith(line) and "\n" not in str(err.value)


def test_the_simulator_checks_its_carrier_ids_by_the_same_rule():
    # was: rclpy's InvalidTopicNameException on ' /decision_point', naming no parameter
    from marsupial_deploy_ros.nodes.carrier_simulator import simulator_config

    with pytest.raises(MissionError, match=r"^parameter 'carrier_ids': carrier id ' ' is not a ROS name"):
        simulator_config({"carrier_ids": [" ", "b"], "passengers": [1], "num_stages": 3})
