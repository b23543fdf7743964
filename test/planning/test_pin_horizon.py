"""Pins of the random horizon: hazards, reach and survival worked by hand, the sampled mission ends and
alive masks against the same random stream drawn here, and every spec check at its boundary."""

from __future__ import annotations

import numpy as np
import pytest
from per_carrier_hazard import CARRIERS, HORIZONS, SPEC, UNKNOWN, UNKNOWN_MESSAGE
from pin_helpers import BIG, NEG, message

from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.horizon import (
    KNOWN,
    Horizon,
    constant,
    from_distribution,
    horizon_from_spec,
    horizons_from_spec,
    parse_hazard,
    sample_alive,
)


def test_hazard_index_and_known():
    h = Horizon((0.1, 0.2, 0.3))
    assert [h.hazard(j) for j in range(6)] == [0.1, 0.2, 0.3, 0.3, 0.3, 0.3]
    assert KNOWN.hazards == (0.0,) and KNOWN.known
    assert Horizon((0.0, 0.0)).known
    assert not Horizon((0.0, 0.5)).known and not Horizon((0.5, 0.0)).known
    assert not Horizon((1e-300,)).known


def test_reach_by_hand():
    h = Horizon((0.1, 0.5))
    # stage 0 always; then (1 - 0.1), then (1 - 0.1)(1 - 0.5), then the last hazard repeats
    assert h.reach(4).tolist() == pytest.approx([1.0, 0.9, 0.45, 0.225], rel=1e-15)
    assert h.reach(1).tolist() == [1.0]
    assert h.reach(0).tolist() == []
    assert h.reach(2).tolist() == pytest.approx([1.0, 0.9], rel=1e-15)


@pytest.mark.parametrize("stages", [3.0, np.float64(3.0)])
def test_reach_takes_a_whole_number_of_stages(stages):
    """A stage count that is not an int is a TypeError saying an integer is needed (range's own)."""
    with pytest.raises(TypeError, match="cannot be interpreted as an integer"):
        Horizon((0.1, 0.5)).reach(stages)


def test_survival_over_schedule_gaps_by_hand():
    h = Horizon((0.1, 0.2, 0.5, 0.25))
    valid = np.array([True, False, True, True, False, False, True])
    # valid stages 0, 2, 3, 6: survival from 0 to 2 is (1-0.1)(1-0.2); 2 to 3 is (1-0.5);
    # 3 to 6 is (1-0.25)^3; the last one is 1 (unused)
    want = [0.9 * 0.8, 0.5, 0.75**3, 1.0]
    assert h.survival(valid).tolist() == pytest.approx(want, rel=1e-15)
    assert h.survival(np.array([False, True])).tolist() == [1.0]
    assert h.survival(np.zeros(3, dtype=bool)).tolist() == []
    # the schedule row may be any truthy array
    assert h.survival(np.array([1, 0, 1])).tolist() == pytest.approx([0.9 * 0.8, 1.0], rel=1e-15)


def test_sample_last_uses_the_hazards_of_the_stages_before():
    h = Horizon((0.0, 0.3, 0.6, 0.2))
    stages = 6
    for seed in range(40):
        rng = np.random.default_rng(seed)
        got = h.sample_last(rng, stages)
        u = np.random.default_rng(seed).random(stages - 1)
        hz = [h.hazard(j) for j in range(stages - 1)]
        want = next((j for j in range(stages - 1) if u[j] < hz[j]), stages - 1)
        assert got == want
    # a certain end after stage 1 (the mission has stages 0 and 1)
    assert Horizon((0.0, 1.0)).sample_last(np.random.default_rng(0), 5) == 1
    # a known horizon draws nothing from the stream and reaches the last stage
    rng = np.random.default_rng(3)
    assert KNOWN.sample_last(rng, 7) == 6
    assert rng.random() == np.random.default_rng(3).random()
    # no scheduled stage: the last stage reached is -1, as for a known horizon
    assert Horizon((0.5,)).sample_last(np.random.default_rng(0), 0) == -1 == KNOWN.sample_last(rng, 0)
    # one scheduled stage: nothing to draw, the stream is untouched
    rng = np.random.default_rng(5)
    assert Horizon((0.5,)).sample_last(rng, 1) == 0
    assert rng.random() == np.random.default_rng(5).random()


def test_to_spec_forms():
    assert Horizon((0.25,)).to_spec() == 0.25
    assert Horizon((0.25, 0.5)).to_spec() == [0.25, 0.5]
    assert horizon_from_spec(Horizon((0.25, 0.5)).to_spec()) == Horizon((0.25, 0.5))
    assert Horizon(()).to_spec() == []  # a number only for exactly one hazard


def test_constructors():
    assert constant(0.2) == Horizon((0.2,))
    assert constant(0.0) == Horizon((0.0,)) and constant(0.0).known
    h = from_distribution([2, 4], [0.5, 0.5])
    # P(N=1)=0, P(N=2)=.5, P(N=3)=0, P(N=4)=.5: h = 0, .5/1, 0/.5, 1
    assert h.hazards == pytest.approx((0.0, 0.5, 0.0, 1.0), abs=1e-15)
    assert h.reach(6).tolist() == pytest.approx([1, 1, 0.5, 0.5, 0, 0], abs=1e-15)
    with pytest.raises(PlanningError, match=r"^N\.probs: must sum to 1"):
        from_distribution([2], [0.5], field="N")
    spec = Horizon((0.1,))
    assert horizon_from_spec(spec) is spec


def test_distribution_hazards_by_hand():
    # P(N=1)=.1, P(N=2)=.2, P(N=3)=.3, P(N=5)=.4 (N=4 impossible)
    h = horizon_from_spec({"stages": [3, 1, 5, 2], "probs": [0.3, 0.1, 0.4, 0.2]})
    want = (0.1 / 1.0, 0.2 / 0.9, 0.3 / 0.7, 0.0 / 0.4, 1.0)
    assert h.hazards == pytest.approx(want, rel=1e-12, abs=1e-15)
    assert len(h.hazards) == 5
    # a stage count with probability 0 beyond the last possible one adds no hazard
    h2 = horizon_from_spec({"stages": [2, 7], "probs": [1.0, 0.0]})
    assert h2.hazards == pytest.approx((0.0, 1.0), abs=1e-15)
    # sums within 1e-6 of 1 are accepted and renormalised
    h3 = horizon_from_spec({"stages": [1, 2], "probs": [0.5, 0.5 + 9e-7]})
    assert h3.hazards[0] == pytest.approx(0.5 / (1 + 9e-7), rel=1e-12)
    assert h3.hazards[-1] == 1.0
    with pytest.raises(PlanningError, match=r"must sum to 1, got 1\.0000011"):
        horizon_from_spec({"stages": [1, 2], "probs": [0.5, 0.5 + 1.1e-6]})
    with pytest.raises(PlanningError, match=r"must sum to 1, got 0\.9999989"):
        horizon_from_spec({"stages": [1, 2], "probs": [0.5, 0.5 - 1.1e-6]})
    # numpy integers are stage counts; N = 1,000,000 is the largest
    h4 = horizon_from_spec({"stages": [np.int64(1)], "probs": [1.0]})
    assert h4.hazards == (1.0,)
    # N = 1,000,000 is the largest stage count (here with probability 0, so the hazards stay short)
    assert horizon_from_spec({"stages": [1_000_000, 2], "probs": [0, 1]}).hazards == (0.0, 1.0)


@pytest.mark.parametrize(
    ("spec", "match"),
    [
        (
            {"stages": [2], "probs": [1], "x": 1},
            r"^hazard: a distribution over N is .*got keys \['probs', 'stages', 'x'\]",
        ),
        ({"stages": [2]}, r"^hazard: a distribution over N"),
        ({"stages": "2", "probs": [1]}, r"^hazard\.stages: must be a non-empty list"),
        ({"stages": [], "probs": []}, r"^hazard\.stages: must be a non-empty list"),
        ({"stages": [2], "probs": {"a": 1}}, r"^hazard\.probs: must be a non-empty list"),
        ({"stages": [2], "probs": 1}, r"^hazard\.probs: must be a non-empty list"),
        ({"stages": [2], "probs": b"1"}, r"^hazard\.probs: must be a non-empty list"),
        ({"stages": [2, 3], "probs": [1]}, r"^hazard\.probs: has 1 entries but stages has 2"),
        ({"stages": [2], "probs": [0.5, 0.5]}, r"^hazard\.probs: has 2 entries but stages has 1"),
        ({"stages": [True], "probs": [1]}, r"^hazard\.stages\[0\]: must be an integer in 1\.\.1000000"),
        ({"stages": [2.0], "probs": [1]}, r"^hazard\.stages\[0\]: must be an integer"),
        ({"stages": [2, 0], "probs": [1, 0]}, r"^hazard\.stages\[1\]: must be an integer"),
        ({"stages": [1_000_001], "probs": [1]}, r"^hazard\.stages\[0\]: must be an integer"),
        ({"stages": [3, 3], "probs": [0.5, 0.5]}, r"^hazard\.stages\[1\]: 3 given twice"),
        ({"stages": [2, 3], "probs": [1.5, -0.5]}, r"^hazard\.probs\[0\]: must be in \[0, 1\]"),
        ({"stages": [2, 3], "probs": [1, True]}, r"^hazard\.probs\[1\]: must be a number in \[0, 1\]"),
        ([0.1, "x"], r"^hazard\[1\]: must be a number in \[0, 1\], got 'x'"),
        ([0.1, -0.1], r"^hazard\[1\]: must be in \[0, 1\]"),
        ([0.1, 1.0000001], r"^hazard\[1\]: must be in \[0, 1\]"),
        ([], r"^hazard: must not be an empty list"),
        (True, r"^hazard: must be a number in \[0, 1\], got True"),
        ("0.1", r"^hazard: must be a number"),
        (-1e-12, r"^hazard: must be in \[0, 1\]"),
        (1.0, r"^hazard: a constant hazard must be < 1"),
        (np.float64(1.0), r"^hazard: a constant hazard must be < 1"),
    ],
)
def test_bad_specs_name_the_field(spec, match):
    with pytest.raises(PlanningError, match=match):
        horizon_from_spec(spec)


def test_good_specs_at_the_boundaries():
    assert horizon_from_spec([0.0, 1.0]).hazards == (0.0, 1.0)  # a list may end surely
    assert horizon_from_spec((1, 0)).hazards == (1.0, 0.0)
    assert horizon_from_spec(np.float32(0.5)).hazards == (0.5,)
    assert horizon_from_spec(np.int64(0)).hazards == (0.0,)
    assert horizon_from_spec(0).hazards == (0.0,)
    assert horizon_from_spec(0.999999).hazards == (0.999999,)
    assert horizon_from_spec({"stages": [2, 3], "probs": [0, 1]}).hazards == pytest.approx((0, 0, 1))


def test_parse_hazard_forms():
    assert parse_hazard("  0.25 ").hazards == (0.25,)
    assert parse_hazard("0.1;0.2;").hazards == (0.1, 0.2)
    assert parse_hazard("0.1; ;0.2").hazards == (0.1, 0.2)
    for text in ("[0.1, 0.3]", "{stages: [1, 2], probs: [0.5, 0.5]}"):  # YAML is io.specs' to read
        with pytest.raises(PlanningError, match=r"^--hazard: not a number"):
            parse_hazard(text)
    with pytest.raises(
        PlanningError, match=r"^--hazard: must be < 1|^--hazard: a constant hazard must be < 1"
    ):
        parse_hazard("1")
    with pytest.raises(PlanningError, match=r"^-h\[1\]: must be in \[0, 1\]"):
        parse_hazard("0.1;2", field="-h")
    for bad in ("", ";", "nan", "0.1;nan", "0.1;x"):
        with pytest.raises(PlanningError, match=r"^--hazard: not a number"):
            parse_hazard(bad)


def test_a_draw_equal_to_the_hazard_survives_the_stage_in_both_samplers():
    # the mission ends after stage j when its uniform draw u_j < h_j (P = h_j): a draw equal to the hazard
    # survives, in sample_last as in sample_alive (survival: u >= h)
    u = np.random.default_rng(7).random(3)
    h = Horizon((float(u[0]), 0.0, 0.0))
    assert h.sample_last(np.random.default_rng(7), 4) == 3
    alive = sample_alive([h], 0, 2, np.random.default_rng(7), 1)
    assert alive is not None and alive[0, 1, 0]
    assert Horizon((float(np.nextafter(u[0], 1.0)), 0.0, 0.0)).sample_last(np.random.default_rng(7), 4) == 0


def test_sample_alive_against_the_same_stream():
    hz = [Horizon((0.3,)), KNOWN, Horizon((0.0, 0.5, 0.9))]
    stage, stages, size = 1, 5, 64
    got = sample_alive(hz, stage, stages, np.random.default_rng(4), size)
    assert got is not None and got.shape == (3, stages, size) and got.dtype == bool
    rng = np.random.default_rng(4)
    want = np.ones((3, stages, size), dtype=bool)
    for c in (0, 2):  # the known carrier draws nothing
        for s in range(stage + 1, stages):
            u = rng.random(size)
            want[c, s] = want[c, s - 1] & (u >= hz[c].hazard(s - 1))
    assert np.array_equal(got, want)
    assert got[1].all() and got[:, : stage + 1].all()
    assert sample_alive([KNOWN, Horizon((0.0,))], 0, 4, np.random.default_rng(0), 3) is None
    # a certain end after stage 0: every future stage is dead
    dead = sample_alive([Horizon((1.0,))], 0, 3, np.random.default_rng(0), 5)
    assert dead[0, 0].all() and not dead[0, 1:].any()
    # hazard 0 then 1: every future survives stage 1 and none stage 2
    alive = sample_alive([Horizon((0.0, 1.0))], 0, 3, np.random.default_rng(0), 4)
    assert alive[0, 1].all() and not alive[0, 2].any()


def test_sample_alive_warns_nothing():
    """Dead futures (False) are combined without numpy warnings (no division by a False)."""
    with np.errstate(all="raise"):
        alive = sample_alive((Horizon((0.5,)), Horizon((1.0,))), 0, 4, np.random.default_rng(0), 8)
    assert not alive[1, 1:].any() and not alive[0].all()


def test_a_hazard_mapping_is_per_carrier_and_a_carrier_left_out_has_the_known_horizon():
    assert horizons_from_spec(SPEC, CARRIERS) == HORIZONS
    assert horizons_from_spec({}, CARRIERS) == (KNOWN,) * 3
    assert horizons_from_spec(None, CARRIERS) == (KNOWN,) * 3
    assert horizons_from_spec(0.05, CARRIERS) == (Horizon((0.05,)),) * 3
    assert horizons_from_spec([0.1, 0.2], CARRIERS) == (Horizon((0.1, 0.2)),) * 3
    assert horizons_from_spec({1: 0.25}, ("0", "1")) == (KNOWN, Horizon((0.25,)))  # ids by their text
    # {stages, probs} is one distribution over N for every carrier
    over_n = {"stages": [2, 3], "probs": [0.5, 0.5]}
    assert horizons_from_spec(over_n, CARRIERS) == (Horizon((0.0, 0.5, 1.0)),) * 3


def test_a_hazard_key_naming_no_carrier_is_refused_by_name():
    with pytest.raises(PlanningError, match="^" + UNKNOWN_MESSAGE):
        horizons_from_spec(UNKNOWN, CARRIERS)
    with pytest.raises(PlanningError, match=r"^hazard: unknown carrier 'prob' \(carriers: r1, r2, r3\)$"):
        horizons_from_spec({"r1": 0.1, "prob": [1.0]}, CARRIERS)


@pytest.mark.parametrize(
    ("spec", "keys"),
    [
        ({"stages": [2, 3]}, "['stages']"),
        ({"probs": [1.0]}, "['probs']"),
        ({"stage": [2], "probs": [1.0]}, "['probs', 'stage']"),
        ({"stages": [2], "prob": [1.0]}, "['prob', 'stages']"),
        ({"stages": [2], "probs": [1.0], "r1": 0.1}, "['probs', 'r1', 'stages']"),
    ],
)
def test_a_mapping_with_stages_or_probs_naming_no_carrier_is_a_distribution_over_n(spec, keys):
    # a mistyped or missing key of a distribution is named as such, not as an unknown carrier
    with pytest.raises(PlanningError) as err:
        horizons_from_spec(spec, CARRIERS)
    form = "{stages: [N, ...], probs: [p, ...]}"
    assert str(err.value) == f"hazard: a distribution over N is {form}, got keys {keys}"


def test_a_carrier_named_stages_or_probs_keeps_its_per_carrier_hazard():
    ids = ("stages", "r2")
    assert horizons_from_spec({"stages": 0.5}, ids) == (Horizon((0.5,)), KNOWN)
    assert horizons_from_spec({"stages": 0.5, "probs": 0.25}, ("stages", "probs")) == (
        Horizon((0.5,)),
        Horizon((0.25,)),
    )
    assert horizons_from_spec({"stages": [2], "probs": [1.0]}, ids) == (Horizon((0.0, 1.0)),) * 2
    with pytest.raises(PlanningError, match=r"^hazard: a distribution over N is .* keys \['probs', 'r2'\]$"):
        horizons_from_spec({"r2": 0.1, "probs": [1.0]}, ids)
    huge = {f"k{i}": 0.1 for i in range(10_000)} | {"stages": [2]}
    text = message(lambda s: horizons_from_spec(s, CARRIERS), huge)
    assert text.startswith("hazard: a distribution over N is") and len(text) < 200
    with pytest.raises(PlanningError, match=r"^h: unknown carrier 'r9' \("):
        horizons_from_spec(UNKNOWN, CARRIERS, "h")
    with pytest.raises(PlanningError, match=r"^hazard\.r3: must be in \[0, 1\], got 2$"):
        horizons_from_spec({"r3": 2}, CARRIERS)
    with pytest.raises(PlanningError, match=r"^h: must be in \[0, 1\], got 2$"):
        horizons_from_spec(2, CARRIERS, "h")


def test_a_huge_integer_is_quoted_briefly():
    assert message(horizon_from_spec, 10**80) == f"hazard: must be in [0, 1], got {BIG}"
    assert message(horizon_from_spec, [0.1, -(10**80)]) == f"hazard[1]: must be in [0, 1], got {NEG}"
    over_n = message(horizon_from_spec, {"stages": [10**80], "probs": [1.0]})
    assert over_n == f"hazard.stages[0]: must be an integer in 1..1000000, got {BIG}"
    text = message(horizon_from_spec, "x" * 10**5)  # not a number: quoted briefly too
    assert text.startswith("hazard: must be a number in [0, 1], got 'xxx") and len(text) < 110
