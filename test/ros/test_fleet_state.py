"""FleetState: the record conversion round-trips and the serialized size is the documented one."""

from __future__ import annotations

import pytest

from marsupial_deploy_ros.io.messages import FleetStateRecord, fill_fleet_state, fleet_state_from_msg


def record(stages: int, deployed: int, carrier: str = "r1") -> FleetStateRecord:
    intent = tuple(0.0 if s <= 4 else 0.25 for s in range(stages))
    return FleetStateRecord(10**9 + 5, carrier, 1, 4, True, True, 1, tuple(range(deployed)), intent, 6.0)


def test_round_trip():
    from marsupial_deploy_msgs.msg import FleetState

    r = record(10, 3)
    assert fleet_state_from_msg(fill_fleet_state(FleetState(), r)) == r


@pytest.mark.parametrize(("stages", "deployed", "carrier", "size"), [(10, 3, "r1", 116), (200, 3, "r1", 876)])
def test_size_is_the_documented_one(stages, deployed, carrier, size):
    """docs/decentralized.md: 116 bytes at N = 10, D = 3 for carrier r1; 876 bytes at N = 200."""
    from marsupial_deploy_msgs.msg import FleetState
    from rclpy.serialization import serialize_message

    data = serialize_message(fill_fleet_state(FleetState(), record(stages, deployed, carrier)))
    assert len(data) == size


def test_a_bad_count_names_the_field():
    from marsupial_deploy_msgs.msg import FleetState

    from marsupial_deploy_ros.io.errors import RecordingError

    bad = FleetStateRecord(0, "r1", 1, 4, False, True, -1, (), ())
    with pytest.raises(RecordingError, match="passengers_remaining"):
        fill_fleet_state(FleetState(), bad)
