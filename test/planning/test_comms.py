"""planning.comms: the text and mapping forms, one-line errors, and the seeded fate of each message."""

from __future__ import annotations

import numpy as np
import pytest

from marsupial_deploy_ros.planning.comms import (
    NEVER,
    Comms,
    Link,
    comms_from_dict,
    comms_to_dict,
    parse_comms,
)
from marsupial_deploy_ros.planning.errors import PlanningError

IDS = ("r1", "r2", "r3")


def test_text_form():
    c = parse_comms("loss=0.5, delay=2,blackout=3-5,blackout=8-8")
    assert c.default == Link(0.5, 2, ((3, 5), (8, 8)))
    assert parse_comms("").perfect and not c.perfect


@pytest.mark.parametrize(
    ("text", "word"),
    [
        ("loss=1.5", "loss"),
        ("loss=x", "loss"),
        ("delay=-1", "delay"),
        ("delay=0.5", "delay"),
        ("blackout=5-3", "blackouts[0]"),
        ("blackout=5", "blackouts[0]"),
        ("speed=3", "speed"),
        ("loss", "loss"),
        ("loss=0.1,loss=0.2", "twice"),
    ],
)
def test_text_errors_name_the_key(text, word):
    with pytest.raises(PlanningError) as err:
        parse_comms(text)
    msg = str(err.value)
    assert word in msg and "\n" not in msg and msg.startswith("--comms")


def test_mapping_form_round_trips():
    data = {
        "loss": 0.25,
        "delay": 1,
        "blackouts": [[2, 3]],
        "links": [{"between": ["r1", "r3"], "loss": 1.0}],
    }
    c = comms_from_dict(data)
    assert c.link(IDS, 0, 2).loss == 1.0 and c.link(IDS, 2, 0).loss == 1.0
    assert c.link(IDS, 0, 1) == Link(0.25, 1, ((2, 3),))
    assert comms_from_dict(comms_to_dict(c)) == c


@pytest.mark.parametrize(
    ("data", "word"),
    [
        ([1, 2], "comms"),
        ({"los": 0.1}, "comms.los"),
        ({"links": [{"between": ["r1"]}]}, "comms.links[0].between"),
        ({"links": [{"between": ["r1", "r1"]}]}, "comms.links[0].between"),
        ({"links": [{"between": ["r1", "r2"], "loss": -1}]}, "comms.links[0].loss"),
        ({"blackouts": [[1]]}, "comms.blackouts[0]"),
    ],
)
def test_mapping_errors(data, word):
    with pytest.raises(PlanningError, match=word.replace("[", r"\[").replace("]", r"\]")):
        comms_from_dict(data)


def test_unknown_link_carrier():
    c = comms_from_dict({"links": [{"between": ["r1", "r9"], "loss": 1.0}]})
    with pytest.raises(PlanningError, match="r9"):
        c.arrivals(IDS, 5, 0)


def test_arrivals_delay_loss_blackout():
    N = 12
    a = Comms(Link(0.0, 2)).arrivals(IDS, N, 0)
    assert a.shape == (N, 3, 3)
    assert np.all(a[:, 0, 1] == np.arange(N) + 3)
    assert np.all(a[:, 1, 1] == NEVER)
    assert np.all(Comms(Link(1.0)).arrivals(IDS, N, 0)[:, 0, 1] == NEVER)
    b = Comms(Link(0.0, 1, ((4, 6),))).arrivals(IDS, N, 0)
    lost = b[:, 0, 1] == NEVER
    # delay 1: sent at s, due at s + 2; lost when sent (4..6) or due (sent 2..4) during the blackout
    assert np.flatnonzero(lost).tolist() == [2, 3, 4, 5, 6]


def test_pair_override_only_that_pair():
    c = comms_from_dict({"loss": 0.0, "links": [{"between": ["r2", "r3"], "loss": 1.0}]})
    a = c.arrivals(IDS, 6, 3)
    assert np.all(a[:, 1, 2] == NEVER) and np.all(a[:, 2, 1] == NEVER)
    assert np.all(a[:, 0, 1] == np.arange(6) + 1)


def test_seeded_and_coupled_across_loss():
    """One uniform per message: the same seed gives the same fates, and a message lost at a lower loss
    is lost at every higher one."""
    lo = Comms(Link(0.25)).arrivals(IDS, 200, 7)
    hi = Comms(Link(0.5)).arrivals(IDS, 200, 7)
    assert np.array_equal(lo, Comms(Link(0.25)).arrivals(IDS, 200, 7))
    assert not np.array_equal(lo, Comms(Link(0.25)).arrivals(IDS, 200, 8))
    assert np.all((lo == NEVER) <= (hi == NEVER))
    off = ~np.eye(3, dtype=bool)
    rate = (hi == NEVER)[:, off].mean()
    assert 0.4 < rate < 0.6
