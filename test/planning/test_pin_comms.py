"""planning.comms pinned: every field's accepted range at its edges, each parser's exact result, and
the fate of every message against the model's rule written out here (one uniform per message)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from marsupial_deploy_ros.planning.comms import (
    MAX_DELAY,
    NEVER,
    Comms,
    Link,
    LinkOverride,
    check_link,
    comms_from_dict,
    comms_to_dict,
    parse_comms,
)
from marsupial_deploy_ros.planning.errors import PlanningError, brief

IDS = ("r1", "r2", "r3")


def expected_arrivals(comms: Comms, carriers, stages: int, seed: int) -> np.ndarray:
    """The model's rule by plain loops: b may use a's stage-s message at s + 1 + delay unless its
    uniform is below the loss or s or s + 1 + delay lies in a blackout (inclusive)."""
    u = np.random.default_rng(seed).random((stages, len(carriers), len(carriers)))
    out = np.full(u.shape, NEVER, dtype=np.int64)
    for s in range(stages):
        for a in range(len(carriers)):
            for b in range(len(carriers)):
                if a == b:
                    continue
                lk = comms.default
                for o in comms.links:  # the last override naming the pair wins
                    if set(o.between) == {carriers[a], carriers[b]}:
                        lk = o.link
                due = s + 1 + lk.delay
                dark = any(lo <= t <= hi for lo, hi in lk.blackouts for t in (s, due))
                if not (u[s, a, b] < lk.loss or dark):
                    out[s, a, b] = due
    return out


def test_defaults_are_the_perfect_link() -> None:
    lk = Link()
    assert (lk.loss, lk.delay, lk.blackouts) == (0.0, 0, ())
    assert Comms().default == lk and Comms().links == ()
    assert Comms().perfect
    a = Comms().arrivals(IDS, 4, 0)
    assert a[:, 0, 1].tolist() == [1, 2, 3, 4]  # every message arrives at the next stage


def test_perfect_needs_every_link_perfect() -> None:
    same = LinkOverride(("r1", "r2"), Link())
    assert Comms(Link(), (same,)).perfect
    assert not Comms(Link(), (same, LinkOverride(("r2", "r3"), Link(delay=1)))).perfect
    assert not Comms(Link(0.1), (same,)).perfect
    assert not Comms(Link(blackouts=((2, 2),))).perfect


def test_the_model_objects_are_frozen_and_hashable() -> None:
    lk = Link(0.5, 1, ((1, 2),))
    ov = LinkOverride(("r1", "r2"), lk)
    cm = Comms(lk, (ov,))
    for obj, name in ((lk, "loss"), (ov, "link"), (cm, "default")):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(obj, name, None)
    assert len({lk, Link(0.5, 1, ((1, 2),))}) == 1 and hash(ov) == hash(LinkOverride(("r1", "r2"), lk))
    assert {cm: 1}[Comms(lk, (ov,))] == 1


def test_blacked_out_is_inclusive_at_both_ends_and_joins_intervals() -> None:
    stages = np.arange(12)
    lk = Link(blackouts=((3, 5), (8, 8)))
    assert np.flatnonzero(lk.blacked_out(stages)).tolist() == [3, 4, 5, 8]
    assert Link(blackouts=((0, 0),)).blacked_out(stages).tolist() == [True] + [False] * 11
    assert not Link().blacked_out(stages).any()
    assert lk.blacked_out(np.array([[5, 6], [7, 8]])).tolist() == [[True, False], [False, True]]


def test_the_last_override_naming_a_pair_wins_in_both_directions() -> None:
    first, second = Link(loss=0.25), Link(loss=0.75)
    c = Comms(Link(delay=3), (LinkOverride(("r1", "r2"), first), LinkOverride(("r2", "r1"), second)))
    assert c.link(IDS, 0, 1) is second and c.link(IDS, 1, 0) is second
    assert c.link(IDS, 0, 2) is c.default and c.link(IDS, 2, 1) is c.default


@pytest.mark.parametrize(
    "comms",
    [
        Comms(Link(0.3, 2, ((4, 6),))),
        Comms(Link(0.0, 1, ((0, 1), (9, 9))), (LinkOverride(("r3", "r1"), Link(0.6, 0, ((5, 7),))),)),
        Comms(Link(1.0)),
    ],
)
def test_arrivals_equal_the_rule_written_out(comms) -> None:
    for seed in (0, 5):
        got = comms.arrivals(IDS, 11, seed)
        assert got.dtype == np.int64 and got.shape == (11, 3, 3)
        assert np.array_equal(got, expected_arrivals(comms, IDS, 11, seed))


def test_a_loss_equal_to_the_draw_keeps_the_message() -> None:
    """A message is lost when its uniform is strictly below the loss."""
    u = np.random.default_rng(3).random((4, 2, 2))
    loss = float(u[1, 0, 1])
    a = Comms(Link(loss)).arrivals(["x", "y"], 4, 3)
    assert a[1, 0, 1] == 2
    want = np.where(u[:, 0, 1] < loss, NEVER, np.arange(4) + 1)
    assert a[:, 0, 1].tolist() == want.tolist()


def test_carrier_ids_are_compared_as_strings() -> None:
    c = comms_from_dict({"links": [{"between": [1, 2], "loss": 1.0}]})
    assert c.links[0].between == ("1", "2")
    a = c.arrivals([1, 2, 3], 3, 0)
    assert (a[:, 0, 1] == NEVER).all() and a[:, 0, 2].tolist() == [1, 2, 3]


def test_an_unknown_carrier_in_any_link_is_named() -> None:
    c = Comms(links=(LinkOverride(("r1", "r2"), Link()), LinkOverride(("r3", "r7"), Link())))
    with pytest.raises(PlanningError) as err:
        c.arrivals(IDS, 3, 0)
    assert str(err.value) == "comms.links: unknown carrier 'r7' (carriers: r1, r2, r3)"


@pytest.mark.parametrize("loss", [0.0, 1.0, 0, 1, 0.5])
def test_loss_edges_accepted(loss) -> None:
    assert Link(loss).loss == loss


@pytest.mark.parametrize("loss", [True, "0.5", None, float("nan"), float("inf"), -1e-12, 1.0 + 1e-12, 2])
def test_loss_outside_refused(loss) -> None:
    with pytest.raises(PlanningError, match=r"^comms\.loss: must be "):
        Link(loss)


@pytest.mark.parametrize("delay", [0, 1, MAX_DELAY])
def test_delay_edges_accepted(delay) -> None:
    assert Link(delay=delay).delay == delay


@pytest.mark.parametrize("delay", [-1, MAX_DELAY + 1, True, 1.0, "1", None])
def test_delay_outside_refused(delay) -> None:
    # the message states the allowed range, for a value above it as for one below
    with pytest.raises(PlanningError) as err:
        Link(delay=delay)
    assert str(err.value) == (
        f"comms.delay: must be an integer number of stages in 0..1000000, got {brief(delay)}"
    )


def test_max_delay_is_a_million_stages() -> None:
    assert MAX_DELAY == 1_000_000


@pytest.mark.parametrize("iv", [(0, 0), (3, 3), (2, 9)])
def test_blackout_edges_accepted(iv) -> None:
    assert Link(blackouts=(iv,)).blackouts == (iv,)


@pytest.mark.parametrize(
    "iv", [[3, 5], (3,), (3, 5, 7), (True, 5), (3, 5.0), (-1, 2), (0, -1), (5, 3), (4, 3)]
)
def test_blackout_outside_refused(iv) -> None:
    with pytest.raises(PlanningError, match=r"^comms\.blackouts\[1\]: must be \[first, last\] stages"):
        Link(blackouts=((0, 1), iv))


def test_check_link_names_its_place() -> None:
    check_link(0.5, 2, ((1, 2),), "here")  # fine: no error
    with pytest.raises(PlanningError, match=r"^here\.loss"):
        check_link(3.0, 0, (), "here")
    with pytest.raises(PlanningError, match=r"^here\.delay"):
        check_link(0.0, -3, (), "here")


def test_text_form_exact() -> None:
    c = parse_comms(" loss = 0.25 ,, delay = 3 , blackout = 1 - 2,blackout=7-9,")
    assert c == Comms(Link(0.25, 3, ((1, 2), (7, 9))))
    assert parse_comms("delay=2").default == Link(0.0, 2)
    assert parse_comms("loss=1").default == Link(1.0)
    assert parse_comms("blackout=4-4,loss=0.5").default == Link(0.5, 0, ((4, 4),))
    assert parse_comms(",,") == Comms()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("loss=0.5=1", "--comms.loss: must be a number, got '0.5=1'"),
        ("delay=1,delay=1", "--comms: delay given twice"),
        ("loss=0.1,blackout=1-2,loss=0.1", "--comms: loss given twice"),
        ("speed=3", "--comms: unknown key 'speed' (keys: loss, delay, blackout)"),
        ("bandwidth=1-2", "--comms: unknown key 'bandwidth' (keys: loss, delay, blackout)"),  # < "blackout"
        ("blackouts=1-2", "--comms: unknown key 'blackouts' (keys: loss, delay, blackout)"),  # > "blackout"
        ("loss=0.1,delay", "--comms: 'delay' must be key=value (loss, delay, blackout)"),
        ("blackout=1-2-3", "--comms.blackouts[0]: must be FIRST-LAST stages, got '1-2-3'"),
        ("blackout=1-2,blackout=x-3", "--comms.blackouts[1]: must be an integer, got 'x'"),
        ("delay=2.5", "--comms.delay: must be an integer, got '2.5'"),
    ],
)
def test_text_errors_exact(text, message) -> None:
    with pytest.raises(PlanningError) as err:
        parse_comms(text)
    assert str(err.value) == message


def test_text_form_names_its_place() -> None:
    with pytest.raises(PlanningError, match=r"^--x: unknown key"):
        parse_comms("speed=1", "--x")


def test_mapping_form_exact() -> None:
    data = {
        "loss": 0.5,
        "delay": 2.0,
        "blackouts": [[1, 2], (4, 5.0), "7-8"],
        "links": [
            {"between": ("r1", "r2")},
            {"between": ["r2", "r3"], "loss": "0.75", "delay": "1", "blackouts": ["0-0"]},
        ],
    }
    c = comms_from_dict(data)
    assert c.default == Link(0.5, 2, ((1, 2), (4, 5), (7, 8)))
    assert c.links == (
        LinkOverride(("r1", "r2"), Link()),
        LinkOverride(("r2", "r3"), Link(0.75, 1, ((0, 0),))),
    )
    assert comms_to_dict(c) == {
        "loss": 0.5,
        "delay": 2,
        "blackouts": [[1, 2], [4, 5], [7, 8]],
        "links": [
            {"between": ["r1", "r2"], "loss": 0.0, "delay": 0, "blackouts": []},
            {"between": ["r2", "r3"], "loss": 0.75, "delay": 1, "blackouts": [[0, 0]]},
        ],
    }
    assert comms_from_dict(comms_to_dict(c)) == c


def test_mapping_defaults_and_empty_lists() -> None:
    assert comms_from_dict({}) == Comms()
    assert comms_from_dict({"blackouts": None, "links": None}) == Comms()
    assert comms_from_dict({"blackouts": [], "links": []}) == Comms()
    assert comms_to_dict(Comms()) == {"loss": 0.0, "delay": 0, "blackouts": []}
    assert comms_to_dict(Comms(Link(0.2))) == {"loss": 0.2, "delay": 0, "blackouts": []}


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ([], "comms: must be a mapping (loss, delay, blackouts, links)"),
        ({"loss": 0.1, "los": 1}, "comms.los: unknown comms field (fields: loss, delay, blackouts, links)"),
        ({"links": [{"between": ["r1", "r2"], "links": []}]},
         "comms.links[0].links: unknown comms field (fields: loss, delay, blackouts)"),
        ({"blackouts": "1-2"}, "comms.blackouts: must be a list of [first, last] stages"),
        ({"blackouts": {"a": 1}}, "comms.blackouts: must be a list of [first, last] stages"),
        ({"blackouts": 3}, "comms.blackouts: must be a list of [first, last] stages"),
        ({"blackouts": [[1, 2], [1, 2, 3]]},
         "comms.blackouts[1]: must be [first, last] stages, got [1, 2, 3]"),
        ({"blackouts": [b"12"]}, "comms.blackouts[0]: must be [first, last] stages, got b'12'"),
        ({"blackouts": [{0: 1, 1: 2}]}, "comms.blackouts[0]: must be [first, last] stages, got {0: 1, 1: 2}"),
        ({"blackouts": [[1.5, 2]]}, "comms.blackouts[0]: must be an integer, got 1.5"),
        ({"blackouts": [[True, 2]]}, "comms.blackouts[0]: must be an integer, got True"),
        ({"blackouts": [[None, 2]]}, "comms.blackouts[0]: must be an integer, got None"),
        ({"loss": True}, "comms.loss: must be a number, got True"),
        ({"loss": None}, "comms.loss: must be a number, got None"),
        ({"loss": "x"}, "comms.loss: must be a number, got 'x'"),
        ({"delay": True}, "comms.delay: must be an integer, got True"),
        ({"delay": -2}, "comms.delay: must be an integer number of stages in 0..1000000, got -2"),
        ({"links": "r1,r2"}, "comms.links: must be a list of {between: [a, b], ...}"),
        ({"links": {"between": ["r1", "r2"]}}, "comms.links: must be a list of {between: [a, b], ...}"),
        ({"links": 5}, "comms.links: must be a list of {between: [a, b], ...}"),
        ({"links": [{"between": ["r1", "r2"]}, ["r1"]]},
         "comms.links[1]: must be a mapping with between: [a, b]"),
        ({"links": [{"between": "r1"}]}, "comms.links[0].between: must be two carrier ids, got 'r1'"),
        ({"links": [{"between": b"r1"}]}, "comms.links[0].between: must be two carrier ids, got b'r1'"),
        ({"links": [{"between": 7}]}, "comms.links[0].between: must be two carrier ids, got 7"),
        ({"links": [{"between": ["a", "b", "c"]}]},
         "comms.links[0].between: must be two carrier ids, got ['a', 'b', 'c']"),
        ({"links": [{"between": ["a", "a"]}]},
         "comms.links[0].between: must name two different carriers, got 'a' twice"),
        ({"links": [{"between": ["a", "b"], "loss": 2}]}, "comms.links[0].loss: must be in [0, 1], got 2.0"),
    ],
)
def test_mapping_errors_exact(data, message) -> None:
    with pytest.raises(PlanningError) as err:
        comms_from_dict(data)
    assert str(err.value) == message


def test_mapping_form_names_its_place() -> None:
    with pytest.raises(PlanningError, match=r"^scenario\.comms\.loss"):
        comms_from_dict({"loss": 5}, "scenario.comms")


def test_a_links_between_key_read_from_a_file_is_its_pair() -> None:
    """Keys parsed from a file are new string objects: compared by value."""
    between = "".join(["betw", "een"])  # built at run time, as a parser builds it
    assert between == "between" and id(between) != id("between")
    c = comms_from_dict({"links": [{between: ["r1", "r2"], "loss": 1.0}]})
    assert c.links == (LinkOverride(("r1", "r2"), Link(1.0)),)


def test_overlapping_blackouts_join() -> None:
    lk = Link(blackouts=((3, 5), (4, 7), (5, 5)))
    assert np.flatnonzero(lk.blacked_out(np.arange(10))).tolist() == [3, 4, 5, 6, 7]
    a = Comms(lk).arrivals(IDS, 10, 0)[:, 0, 1]
    assert np.flatnonzero(a == NEVER).tolist() == [2, 3, 4, 5, 6, 7]  # sent or due (s + 1) in 3..7


def test_a_pair_of_equal_ids_read_from_a_file_is_refused() -> None:
    a, b = "".join(["r", "1"]), "".join(["r", "1"])  # equal ids, two string objects (as a parser makes)
    assert a == b and id(a) != id(b)
    with pytest.raises(PlanningError, match=r"must name two different carriers, got 'r1' twice$"):
        comms_from_dict({"links": [{"between": [a, b]}]})


def test_a_carriers_link_to_itself_is_the_default() -> None:
    c = Comms(Link(delay=2), (LinkOverride(("r1", "r2"), Link(loss=1.0)),))
    assert c.link(IDS, 0, 0) is c.default and c.link(IDS, 1, 1) is c.default
    assert c.link(["r1", "r1"], 0, 1) is c.default  # one id twice is not the pair r1, r2



def test_an_override_applies_to_exactly_the_pair_it_names() -> None:
    # An override naming another pair, even one sharing a carrier, is not the link of (a, b): the
    # default is.
    ids = ["a", "b", "c"]
    for between in (("a", "c"), ("c", "b")):
        comms = Comms(Link(0.0, 1), (LinkOverride(between, Link(1.0, 0)),))
        assert comms.link(ids, 0, 1) == Link(0.0, 1) == comms.link(ids, 1, 0)
        assert comms.arrivals(ids, 2, 0)[:, 0, 1].tolist() == [2, 3]


@pytest.mark.parametrize(
    ("between", "message"),
    [
        (("a", "a"), "comms.links.between: must name two different carriers, got 'a' twice"),
        (("r1",), "comms.links.between: must be two carrier ids, got ('r1',)"),
        (("a", "b", "c"), "comms.links.between: must be two carrier ids, got ('a', 'b', 'c')"),
        ("ab", "comms.links.between: must be two carrier ids, got 'ab'"),
    ],
)
def test_an_override_built_in_python_names_two_different_carriers(between, message) -> None:
    # Such an override would never apply (no link joins a carrier to itself): refused, not ignored.
    with pytest.raises(PlanningError) as err:
        LinkOverride(between, Link(1.0))
    assert str(err.value) == message
