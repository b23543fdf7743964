"""MCTS-SSAP pinned by its decisions, its reported numbers and the effect of every option, on a
hand-built conflict whose Bayes values are known in closed form."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from pin_helpers import mission_reward

from marsupial_deploy_ros.experiments import faithful_mcts  # noqa: F401  (registers mcts_ssap_loop)
from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.evaluation import run_trial, sample_trials, stage_state
from marsupial_deploy_ros.planning.horizon import horizon_from_spec
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.priors import normal, pmf, poisson
from marsupial_deploy_ros.planning.problem import Problem

COIN = pmf([0, 1], [0.5, 0.5])
FIRST = pmf([9, 10], [0.5, 0.5])
MCTS = ("mcts_ssap", "mcts_random", "mcts_ssap_loop")


def clash(stages=3):
    """Two carriers with one passenger each; only their stage-0 points overlap.

    Seeing (10, 9) at stage 0: c0 alone is worth 10 + 0.75 (the 0.75 of one passenger over two coin
    stages), c1 alone 9.75, both 9.5, nobody 1.5.
    """
    conflicts = Conflicts.from_overlaps([[[0, 0], [1, 0]]], 2, stages)
    row = (FIRST, *([COIN] * (stages - 1)))
    return Problem(("0", "1"), np.array([1, 1]), stages, (row, row), conflicts)


def first_state(problem, values):
    obs = np.full((problem.n_carriers, problem.stages), np.nan)
    obs[:, 0] = values
    return stage_state(problem, obs, np.zeros(obs.shape, dtype=bool), 0)


@pytest.mark.parametrize("algorithm", MCTS)
def test_the_best_first_action_and_its_value(algorithm):
    prob = clash()
    planner = make_planner(algorithm, seed=1, iterations=1000)
    action = planner.decide(prob, first_state(prob, [10.0, 9.0]))
    assert action.tolist() == [True, False]
    info = planner.last_info
    assert info["iterations"] == 1000
    assert info["children"] == 4
    # open-loop: the subtree's fixed later actions can only lose against the closed-loop 10.75
    assert 10.2 < info["value"] <= 10.75 + 0.05


@pytest.mark.parametrize("algorithm", ["mcts_ssap", "mcts_random"])
def test_reported_thresholds_and_per_carrier_rewards(algorithm):
    prob = clash()
    planner = make_planner(algorithm, seed=1, iterations=1000)
    planner.decide(prob, first_state(prob, [10.0, 9.0]))
    info = planner.last_info
    # SSAP thresholds with 3 stages left and 1 passenger: the value of waiting, 0.75 for both
    assert info["threshold"].tolist() == pytest.approx([0.75, 0.75])
    assert info["expected_reward"][0] == pytest.approx(10.0)  # c0 banks its 10, no conflict left
    assert 0.3 < info["expected_reward"][1] <= 0.8
    assert info["expected_reward"].sum() == pytest.approx(info["value"])
    assert info["visits"].sum() == 1000
    assert info["best"] == int(np.argmax(info["visits"]))


def test_forced_and_blocked_carriers_need_no_search():
    prob = clash(stages=2)
    obs = np.array([[10.0, 1.0], [9.0, 0.0]])
    dep = np.array([[True, False], [False, False]])
    state = stage_state(prob, obs, dep, 1)  # c0 has no passenger; c1 is forced at its last stage
    for algorithm in MCTS:
        planner = make_planner(algorithm, seed=0, iterations=50)
        assert planner.decide(prob, state).tolist() == [False, True]
        assert planner.last_info["iterations"] == 0
    planner = make_planner("mcts_ssap", seed=0, iterations=50)
    planner.decide(prob, state)
    assert planner.last_info["threshold"][0] == math.inf  # no passenger: nothing to beat


def test_exploration_constant_spreads_the_visits():
    prob = clash()
    state = first_state(prob, [10.0, 9.0])
    shares = {}
    for c in (1e-9, 5.0):  # about greedy (exploration must be > 0), then wide
        planner = make_planner("mcts_ssap", seed=1, iterations=2000, c=c)
        assert planner.decide(prob, state).tolist() == [True, False]
        v = planner.last_info["visits"]
        shares[c] = v.max() / v.sum()
    assert shares[1e-9] > 0.9 > 0.6 > shares[5.0]
    assert make_planner("mcts_ssap", exploration=0.3).exploration == 0.3


def test_normalisation_only_rescales_the_exploration():
    # "sum" divides by q90 only, "deployment" by q90 x passengers (2): with exploration doubled under
    # "deployment" the UCT scores are proportional, so the search is the same.
    prob = clash()
    state = first_state(prob, [10.0, 9.0])
    a = make_planner("mcts_ssap", seed=3, iterations=640, normalize="sum", c=0.2)
    b = make_planner("mcts_ssap", seed=3, iterations=640, normalize="deployment", c=0.1)
    a.decide(prob, state)
    b.decide(prob, state)
    np.testing.assert_array_equal(a.last_info["visits"], b.last_info["visits"])
    assert a.last_info["value"] == pytest.approx(b.last_info["value"])
    c = make_planner("mcts_ssap", seed=3, iterations=640, normalize="sum", c=0.1)
    c.decide(prob, state)
    assert not np.array_equal(a.last_info["visits"], c.last_info["visits"])


def test_final_child_by_visits_or_by_mean():
    prob = clash()
    state = first_state(prob, [10.0, 9.0])
    planner = make_planner("mcts_ssap", seed=0, iterations=300, final="visits", c=50.0)
    planner.decide(prob, state)
    info = planner.last_info
    assert info["best"] == int(np.argmax(info["visits"]))


@pytest.mark.parametrize(("iterations", "per_leaf"), [(100, 1), (1250, 2), (10_000, 16), (50_000, 16)])
def test_rollouts_per_leaf_scale_with_the_budget(iterations, per_leaf):
    prob = clash()
    planner = make_planner("mcts_ssap", seed=0, iterations=iterations, leaves_per_batch=64)
    if iterations > 2000:  # only the reported shape is checked for big budgets
        from marsupial_deploy_ros.planning.planners.mcts import rollouts_per_leaf_for

        assert rollouts_per_leaf_for(iterations) == per_leaf
        return
    planner.decide(prob, first_state(prob, [10.0, 9.0]))
    assert planner.last_info["rollouts_per_leaf"] == per_leaf
    assert planner.last_info["leaves"] == math.ceil(iterations / per_leaf)
    assert planner.last_info["iterations"] == iterations


def test_explicit_rollouts_per_leaf_and_batch_size():
    prob = clash()
    planner = make_planner("mcts_ssap", seed=0, iterations=100, rollouts_per_leaf=8, leaves_per_batch=3)
    planner.decide(prob, first_state(prob, [10.0, 9.0]))
    assert planner.last_info["rollouts_per_leaf"] == 8
    assert planner.last_info["leaves"] == 13  # ceil(100 / 8): the last leaf gets the 4 left over
    assert planner.last_info["iterations"] == 100


def test_max_children_caps_sampled_root_actions():
    C, N = 9, 3
    prob = Problem.stationary(C, 1, N, poisson(4.0), Conflicts.from_overlaps([[[0, 0], [1, 0]]], C, N))
    obs = np.full((C, N), np.nan)
    obs[:, 0] = 6.0
    state = stage_state(prob, obs, np.zeros((C, N), dtype=bool), 0)
    planner = make_planner("mcts_ssap", seed=0, iterations=400, max_children=16)
    action = planner.decide(prob, state)
    assert planner.last_info["children"] <= 16
    assert len(planner.last_info["visits"]) <= 16
    assert action.dtype == bool and action.shape == (C,)


@pytest.mark.parametrize("algorithm", ["mcts_ssap", "mcts_ssap_loop"])
def test_a_time_budget_is_spent(algorithm):
    prob = clash()
    planner = make_planner(algorithm, seed=0, time_budget=0.2)
    start = time.perf_counter()
    planner.decide(prob, first_state(prob, [10.0, 9.0]))
    assert time.perf_counter() - start >= 0.1
    assert planner.last_info["iterations"] > 64


def test_trial_rewards_are_the_conflict_rewards_and_payloads_hold():
    overlaps = [[[0, 1], [1, 2]], [[0, 3], [1, 3], [2, 0]]]
    prob = Problem.stationary(3, 2, 5, poisson(3.0), Conflicts.from_overlaps(overlaps, 3, 5))
    for t, obs in enumerate(sample_trials(prob, 2, seed=5)):
        res = run_trial(prob, make_planner("mcts_ssap", seed=t, iterations=200), obs)
        assert res.deployments.sum(axis=1).tolist() == [2, 2, 2]
        assert res.reward == pytest.approx(mission_reward(obs, res.deployments, prob.conflicts.adjacency))


def test_continuous_prior_rollouts():
    prob = Problem.stationary(1, 1, 4, normal(5.0, 1.0))
    planner = make_planner("mcts_ssap", seed=0, iterations=400)
    obs = np.full((1, 4), np.nan)
    obs[0, 0] = 9.0  # far above any later value: deploy now
    assert planner.decide(prob, stage_state(prob, obs, np.zeros((1, 4), bool), 0)).tolist() == [True]
    obs[0, 0] = 1.0
    assert planner.decide(prob, stage_state(prob, obs, np.zeros((1, 4), bool), 0)).tolist() == [False]


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"normalize": "max"}, r"^normalize: must be one of deployment, sum"),
        ({"final": "best"}, r"^final: must be one of mean, visits"),
        ({"leaves_per_batch": 0}, r"^leaves_per_batch: must be in \[1, 4096\], got 0$"),
        ({"rollouts_per_leaf": 0}, r"^rollouts_per_leaf: must be >= 1"),
        ({"depth": 2}, r"^depth: unknown option for mcts_ssap \(known: c, exploration, "),
        ({"c": -1}, r"^exploration: must be in \(0, 1000000\], got -1\.0$"),
        ({"exploration": 0}, r"^exploration: must be in \(0, 1000000\], got 0\.0$"),
        ({"c": float("inf")}, r"^exploration: must be in \(0, 1000000\], got inf$"),
        ({"c": 1e6 * (1 + 1e-15)}, r"^exploration: must be in \(0, 1000000\]"),
        ({"c": "nan"}, r"^exploration: must be in \(0, 1000000\], got nan$"),
        ({"max_children": 0}, r"^max_children: must be in \[2, 4096\], got 0$"),
        ({"max_children": 1}, r"^max_children: must be in \[2, 4096\], got 1$"),
        ({"max_children": 4097}, r"^max_children: must be in \[2, 4096\], got 4097$"),
        ({"max_children": 2**20}, r"^max_children: must be in \[2, 4096\], got 1048576$"),
        ({"leaves_per_batch": 4097}, r"^leaves_per_batch: must be in \[1, 4096\], got 4097$"),
        ({"leaves_per_batch": 10**12}, r"^leaves_per_batch: must be in \[1, 4096\], got 1000000000000$"),
    ],
)
def test_options_are_checked(options, message):
    with pytest.raises(PlanningError, match=message):
        make_planner("mcts_ssap", **options)


def test_option_ranges_include_their_ends():
    # The smallest and largest max_children (forced-only + SSAP candidates; MAX_CHILDREN), the largest
    # leaves_per_batch and the largest exploration still plan.
    from marsupial_deploy_ros.planning.planners.mcts import (
        MAX_CHILDREN,
        MAX_EXPLORATION,
        MAX_LEAVES_PER_BATCH,
    )

    assert (MAX_CHILDREN, MAX_LEAVES_PER_BATCH, MAX_EXPLORATION) == (4096, 4096, 1_000_000)
    prob = clash()
    for options in (
        {"c": 1e6},
        {"c": 5e-324},
        {"max_children": 2},
        {"exploration": 1e6, "max_children": 2},
        {"max_children": 4096, "leaves_per_batch": 4096},
    ):
        planner = make_planner("mcts_ssap", seed=0, iterations=64, **options)
        action = planner.decide(prob, first_state(prob, [10.0, 9.0]))
        assert action.shape == (2,) and action.dtype == bool


def test_loop_options_are_checked():
    with pytest.raises(PlanningError, match=r"^normalize: must be one of"):
        make_planner("mcts_ssap_loop", normalize="max")
    with pytest.raises(PlanningError, match=r"^final: unknown option for mcts_ssap_loop \(known: "):
        make_planner("mcts_ssap_loop", final="mean")
    with pytest.raises(PlanningError, match=r"^seed: must be an integer >= 0"):
        make_planner("mcts_ssap", seed=-2)


# -- certain futures: every estimate is exact ----------------------------------------------------------


def certain(*values):
    return tuple(pmf([v], [1.0]) for v in values)


@pytest.mark.parametrize("algorithm", ["mcts_ssap", "mcts_ssap_loop"])
@pytest.mark.parametrize(("now", "later", "deploy", "value"), [(5.0, (8.0,), False, 8.0),
                                                               (9.0, (8.0,), True, 9.0),
                                                               (5.0, (3.0, 8.0), False, 8.0),
                                                               (5.0, (6.0, 8.0), False, 8.0)])
def test_one_carrier_with_certain_later_values(algorithm, now, later, deploy, value):
    stages = 1 + len(later)
    prob = Problem(("a",), np.array([1]), stages, ((pmf([0, 30], [0.5, 0.5]), *certain(*later)),),
                   Conflicts.none(1, stages))
    planner = make_planner(algorithm, seed=0, iterations=400)
    obs = np.full((1, stages), np.nan)
    obs[0, 0] = now
    action = planner.decide(prob, stage_state(prob, obs, np.zeros((1, stages), dtype=bool), 0))
    assert action.tolist() == [deploy]
    if stages == 2:  # the waiting child has one (forced) continuation: its mean is exact
        assert planner.last_info["value"] == pytest.approx(value)
    else:  # open loop: the mean mixes the plans tried below the child, each at most the best plan
        assert now < planner.last_info["value"] <= value + 1e-9


def clash_with_certain_futures(c1_next):
    """c0 sees 22, c1 sees 0 at stage 0; (c0, 0) overlaps (c1, 1); later values are certain:
    c0 then 3 and 4, c1 then ``c1_next`` and 4 (one passenger each)."""
    first = pmf([0, 30], [0.5, 0.5])
    priors = ((first, *certain(3.0, 4.0)), (first, *certain(c1_next, 4.0)))
    conflicts = Conflicts.from_overlaps([[[0, 0], [1, 1]]], 2, 3)
    return Problem(("c0", "c1"), np.array([1, 1]), 3, priors, conflicts)


@pytest.mark.parametrize("algorithm", ["mcts_ssap", "mcts_ssap_loop"])
@pytest.mark.parametrize(
    ("c1_next", "action", "value", "per_carrier"),
    [
        # c0 now, then SSAP with conflicts: c1's 7 / 2 = 3.5 < 4 waits for the 4 -> 22 + 4 = 26
        (7.0, [True, False], 26.0, [22.0, 4.0]),
        # 9 / 2 = 4.5 > 4 deploys into the conflict: 11 + 4.5 = 15.5 < both now (22 + 0)
        (9.0, [True, True], 22.0, [22.0, 0.0]),
    ],
)
def test_first_rollouts_score_the_root_actions_exactly(algorithm, c1_next, action, value, per_carrier):
    # 4 root actions x 8 rollouts each, all in the first batch: every root child is scored by the
    # SSAP rollout policy alone (by hand: nobody now 11 or 13, c1 now 0 + 4).
    prob = clash_with_certain_futures(c1_next)
    obs = np.full((2, 3), np.nan)
    obs[:, 0] = [22.0, 0.0]
    state = stage_state(prob, obs, np.zeros((2, 3), dtype=bool), 0)
    options = {"rollouts_per_leaf": 8, "leaves_per_batch": 4} if algorithm == "mcts_ssap" else {}
    planner = make_planner(algorithm, seed=0, iterations=32 if algorithm == "mcts_ssap" else 4, **options)
    assert planner.decide(prob, state).tolist() == action
    assert planner.last_info["value"] == pytest.approx(value)
    if algorithm == "mcts_ssap":
        assert planner.last_info["expected_reward"].tolist() == pytest.approx(per_carrier)
        assert planner.last_info["visits"].tolist() == [8, 8, 8, 8]


def test_rollout_samples_follow_the_prior():
    # Waiting is worth E[X] = 1 of a uniform {0, 1, 2}; deploying now 0.9.
    prob = Problem(("a",), np.array([1]), 2, ((pmf([0, 30], [0.5, 0.5]), pmf([0, 1, 2], [1 / 3] * 3)),),
                   Conflicts.none(1, 2))
    obs = np.array([[0.9, np.nan]])
    for algorithm in ("mcts_ssap", "mcts_ssap_loop"):
        planner = make_planner(algorithm, seed=0, iterations=3000)
        assert planner.decide(prob, stage_state(prob, obs, np.zeros((1, 2), bool), 0)).tolist() == [False]
        assert planner.last_info["value"] == pytest.approx(1.0, abs=0.06)


def test_many_carriers_keep_the_ssap_action_among_sampled_children():
    # 12 free carriers: 4096 joint actions > max_children, so the root samples its children; the
    # per-carrier SSAP action (deploy the 100s, wait on the 0s) is always one of them, and it is best.
    C = 12
    prob = Problem.stationary(C, 1, 2, poisson(4.0), Conflicts.from_overlaps([[[0, 1], [1, 1]]], C, 2))
    obs = np.full((C, 2), np.nan)
    obs[:, 0] = [100.0, 0.0] * 6
    state = stage_state(prob, obs, np.zeros((C, 2), dtype=bool), 0)
    planner = make_planner("mcts_ssap", seed=0, iterations=600, max_children=32)
    action = planner.decide(prob, state)
    assert action.tolist() == [True, False] * 6
    assert planner.last_info["children"] <= 32


@pytest.mark.parametrize(("normalize", "c"), [("deployment", 0.5), ("sum", 0.05), ("deployment", 2.0)])
def test_root_visits_follow_uct_on_two_certain_arms(normalize, c):
    """One leaf and one rollout per round: the root's visits are plain UCT (thesis (4.2)) on two
    arms with certain rewards, replayed here: score = W / N + c * sqrt(ln(total) / N)."""
    prob = Problem(("a",), np.array([1]), 2, ((pmf([0, 30], [0.5, 0.5]), pmf([8], [1.0])),),
                   Conflicts.none(1, 2))
    obs = np.array([[5.0, np.nan]])
    iterations = 60
    planner = make_planner("mcts_ssap", seed=0, iterations=iterations, c=c, normalize=normalize,
                           leaves_per_batch=1, rollouts_per_leaf=1)
    planner.decide(prob, stage_state(prob, obs, np.zeros((1, 2), dtype=bool), 0))
    norm = (30 + 8) / 2  # mean 90th percentile of the priors (x 1 passenger for "deployment")
    reward = np.array([8.0, 5.0]) / norm  # root actions in binary order: wait, deploy
    visits, wins, total = np.ones(2), reward.copy(), 2.0
    for _ in range(iterations - 2):
        i = int(np.argmax(wins / visits + c * np.sqrt(math.log(total) / visits)))
        visits[i] += 1
        wins[i] += reward[i]
        total += 1
    assert planner.last_info["visits"].tolist() == visits.tolist()


def test_the_last_stages_of_a_long_mission():
    # stage numbers above CPython's small-integer cache: the tree must still end at the last stage
    prob = Problem.stationary(1, 1, 300, poisson(4.0))
    obs = np.full((1, 300), np.nan)
    obs[0, :299] = 1.0
    state = stage_state(prob, obs, np.zeros((1, 300), dtype=bool), 298)
    planner = make_planner("mcts_ssap", seed=0, iterations=200)
    assert planner.decide(prob, state).tolist() == [False]  # 1 now, E[Poisson(4)] = 4 at the last stage
    assert planner.last_info["value"] == pytest.approx(4.0, abs=0.5)


def test_a_partly_filled_last_leaf_counts_only_its_rollouts(monkeypatch):
    """The pending visits a descent adds are taken back to the rollouts actually run: 100 iterations
    of 8 per leaf leave a last leaf of 4, and every node's total (UCT's log term) still equals the
    visits of its children, which equal their scored rollouts."""
    from marsupial_deploy_ros.planning.planners import mcts

    nodes = {}
    select = mcts._select

    def recording(root, *args):
        path = select(root, *args)
        for node, _, _ in path:
            nodes[id(node)] = node
        return path

    monkeypatch.setattr(mcts, "_select", recording)
    prob = clash()
    planner = make_planner("mcts_ssap", seed=0, iterations=100, rollouts_per_leaf=8, leaves_per_batch=3)
    planner.decide(prob, first_state(prob, [10.0, 9.0]))
    assert planner.last_info["leaves"] == 13 and len(nodes) > 1
    root_total = max(node.total for node in nodes.values())
    assert root_total == 100
    for node in nodes.values():
        assert node.total == node.N.sum() == node.S.sum()


def test_a_time_budget_starts_with_a_small_calibrating_batch(monkeypatch):
    """Under a time budget the cost per rollout is unknown at first: the first batch is two leaves'
    rollouts, however many leaves a batch may hold, and later batches are sized from its cost."""
    from marsupial_deploy_ros.planning.planners import mcts

    sizes = []
    batch = mcts.rollout_batch

    def recording(ctx, rng, imposed, *args):
        sizes.append(imposed.shape[2])
        return batch(ctx, rng, imposed, *args)

    monkeypatch.setattr(mcts, "rollout_batch", recording)
    prob = clash()
    planner = make_planner(
        "mcts_ssap", seed=0, time_budget=0.3, rollouts_per_leaf=4, leaves_per_batch=16
    )
    planner.decide(prob, first_state(prob, [10.0, 9.0]))
    assert sizes[0] == 2 * 4 and len(sizes) > 1


def test_normalisation_falls_back_to_one_when_the_quantiles_are_zero():
    from marsupial_deploy_ros.planning.planners.mcts import Normalize, _ProblemData

    mostly_zero = Problem.stationary(2, 1, 3, pmf([0, 5], [0.95, 0.05]))  # 90% quantile 0
    assert _ProblemData.of(mostly_zero, Normalize.SUM).norm == 1.0
    assert _ProblemData.of(mostly_zero, Normalize.DEPLOYMENT).norm == 2.0  # x 2 passengers
    assert _ProblemData.of(clash(), Normalize.SUM).norm == pytest.approx((10 + 1) / 2)
    # a quantile in (0, 1] is kept as it is: values below one are rescaled up, not left as they are
    small = Problem.stationary(2, 1, 3, pmf([0.0, 0.25, 0.5], [0.4, 0.4, 0.2]))
    assert _ProblemData.of(small, Normalize.SUM).norm == 0.5
    assert _ProblemData.of(small, Normalize.DEPLOYMENT).norm == 1.0  # x 2 passengers


def test_a_past_deployment_of_another_carrier_counts_against_a_future_point():
    # c1 deployed at stage 0, whose point overlaps c0's stage 2; at stage 1 c0 sees 5, and its certain
    # 8 at stage 2 would be worth 8 / 2 = 4 there, so it deploys now. The rollouts clear the deployments
    # of the stages still to come only: had they cleared c1's stage 0 too, waiting would look worth 8.
    first = pmf([0, 30], [0.5, 0.5])
    priors = ((first, first, *certain(8.0)), (first, first, first))
    overlap = Conflicts.from_overlaps([[[0, 2], [1, 0]]], 2, 3)
    prob = Problem(("c0", "c1"), np.array([1, 1]), 3, priors, overlap)
    obs = np.array([[0.0, 5.0, np.nan], [30.0, 0.0, np.nan]])
    deployed = np.array([[False, False, False], [True, False, False]])
    planner = make_planner("mcts_ssap", seed=0, iterations=200)
    action = planner.decide(prob, stage_state(prob, obs, deployed, 1))
    assert action.tolist() == [True, False]
    assert planner.last_info["expected_reward"][0] == pytest.approx(5.0)


def test_rollouts_follow_the_imposed_actions_only_to_their_depth():
    # One carrier, one passenger: 1 now, a certain 10 next. Rollout 0 imposes "deploy now" (depth 1);
    # rollout 1 (depth 0) follows SSAP and waits for the 10, whatever the imposed array holds there.
    from marsupial_deploy_ros.planning.planners import mcts

    prob = Problem(("0",), np.array([1]), 2, ((pmf([1], [1.0]), pmf([10], [1.0])),), Conflicts.none(1, 2))
    ctx = mcts._build_context(prob, first_state(prob, [1.0]), mcts._ProblemData.of(prob, mcts.Normalize.SUM))
    imposed = np.ones((1, 1, 2), dtype=bool)
    x = np.array([[1.0, 1.0], [10.0, 10.0]])
    rng, depth, dep0 = np.random.default_rng(0), np.array([1, 0]), np.zeros((1, 2), dtype=bool)
    per_c, _ = mcts.rollout_batch(ctx, rng, imposed, depth, np.array([1]), dep0, mcts.SSAPRollout(), x)
    assert per_c[:, 0].tolist() == [1.0, 10.0]


@pytest.mark.parametrize(("hazard", "action"), [(0.0, [False, True]), (0.99, [True, True])])
def test_a_mission_likely_to_end_deploys_now(hazard, action):
    # Both see 1 now; their certain 10s at the next stage overlap. With the known horizon one waits
    # (1 + 10 = 11); when the mission ends after this stage with probability 0.99, waiting is worth
    # 0.01 x 10 and both deploy now (2).
    conflicts = Conflicts.from_overlaps([[[0, 1], [1, 1]]], 2, 2)
    row = (pmf([1], [1.0]), pmf([10], [1.0]))
    horizon = horizon_from_spec(hazard)
    prob = Problem(("0", "1"), np.array([1, 1]), 2, (row, row), conflicts, horizons=horizon)
    planner = make_planner("mcts_ssap", seed=0, iterations=400)
    got = planner.decide(prob, first_state(prob, [1.0, 1.0]))
    assert sorted(got.tolist()) == action


def test_a_new_childs_pending_visits_carry_its_parents_mean(monkeypatch):
    """Within a batch, the visits a leaf adds before its rollouts are scored carry a virtual value:
    for a child expanded now, the parent's mean so far (its UCT score is then that of an average child)."""
    from marsupial_deploy_ros.planning.planners import mcts

    expansions = []
    select = mcts._select

    def recording(root, ctx, rng, c, max_children, m):
        before = (root.next, float(root.W.sum()), int(root.total))
        path = select(root, ctx, rng, c, max_children, m)
        if root.next > before[0] and before[2] > 0:
            expansions.append((path[0][2], before[1] / before[2]))
        return path

    monkeypatch.setattr(mcts, "_select", recording)
    prob = clash()
    planner = make_planner("mcts_ssap", seed=0, iterations=64, rollouts_per_leaf=2, leaves_per_batch=1)
    planner.decide(prob, first_state(prob, [10.0, 9.0]))
    assert len(expansions) >= 2
    assert [est for est, _ in expansions] == pytest.approx([mean for _, mean in expansions])
    assert any(mean > 0 for _, mean in expansions)


def test_a_shallower_rollout_in_the_batch_follows_its_policy_below_its_depth():
    # One carrier, one passenger, certain 1, 10, 20. Rollout 0 (depth 1) imposes "wait" at stage 0 and
    # then follows SSAP: it waits past the 10 for the 20 (forced at the last stage). Rollout 1
    # (depth 3) imposes wait, deploy, wait: the 10. The imposed array's stage-2 column of rollout 0
    # (False) lies below its depth and is never applied.
    from marsupial_deploy_ros.planning.planners import mcts

    prob = Problem(("0",), np.array([1]), 3, (certain(1.0, 10.0, 20.0),), Conflicts.none(1, 3))
    ctx = mcts._build_context(prob, first_state(prob, [1.0]), mcts._ProblemData.of(prob, mcts.Normalize.SUM))
    imposed = np.zeros((3, 1, 2), dtype=bool)
    imposed[1, 0, 1] = True
    x = np.array([[1.0, 1.0], [10.0, 10.0], [20.0, 20.0]])
    rng, depth, dep0 = np.random.default_rng(0), np.array([1, 3]), np.zeros((1, 3), dtype=bool)
    per_c, _ = mcts.rollout_batch(ctx, rng, imposed, depth, np.array([1]), dep0, mcts.SSAPRollout(), x)
    assert per_c[:, 0].tolist() == [20.0, 10.0]


def test_one_rollout_follows_imposed_actions_deeper_than_the_batch_is_wide():
    # The instance above, one rollout (a batch of 1) imposing wait, deploy, wait (depth 3): the 10.
    from marsupial_deploy_ros.planning.planners import mcts

    prob = Problem(("0",), np.array([1]), 3, (certain(1.0, 10.0, 20.0),), Conflicts.none(1, 3))
    ctx = mcts._build_context(prob, first_state(prob, [1.0]), mcts._ProblemData.of(prob, mcts.Normalize.SUM))
    imposed = np.zeros((3, 1, 1), dtype=bool)
    imposed[1, 0, 0] = True
    x = np.array([[1.0], [10.0], [20.0]])
    rng, depth, dep0 = np.random.default_rng(0), np.array([3]), np.zeros((1, 3), dtype=bool)
    per_c, _ = mcts.rollout_batch(ctx, rng, imposed, depth, np.array([1]), dep0, mcts.SSAPRollout(), x)
    assert per_c[:, 0].tolist() == [10.0]


def test_sampled_children_are_distinct_feasible_actions_after_the_first_candidates():
    # Three free carriers, 8 joint actions > max_children = 4: the node is sampled. Its first rows
    # are the forced-only action and the extra (SSAP) one; every later row is drawn, distinct.
    from marsupial_deploy_ros.planning.planners import mcts

    prob = Problem.stationary(3, 1, 3, COIN)
    ctx = mcts._build_context(
        prob, first_state(prob, [1.0, 0.0, 0.0]), mcts._ProblemData.of(prob, mcts.Normalize.SUM)
    )
    rng = np.random.default_rng(0)
    extra = np.array([True, False, False])
    node = mcts._Node(ctx, 0, np.array([1, 1, 1]), rng, 4, extra=extra)
    assert node.cap == 4 and node.lazy is not None
    for i in range(4):
        assert node.sample_child(i, rng)
    rows = [tuple(a) for a in node.actions.tolist()]
    assert rows[:2] == [(False, False, False), (True, False, False)]
    assert len(set(rows)) == 4


def test_the_returned_child_is_a_scored_one():
    # Every value is 0, so every scored child's mean is 0; with one rollout only one root child is
    # scored, and an unscored child (no mean) is never returned, whatever the expansion order.
    prob = Problem.stationary(2, 1, 2, pmf([0], [1.0]), Conflicts.from_overlaps([[[0, 0], [1, 0]]], 2, 2))
    for seed in range(6):
        planner = make_planner("mcts_ssap", seed=seed, iterations=1)
        planner.decide(prob, first_state(prob, [0.0, 0.0]))
        info = planner.last_info
        assert info["visits"].tolist().count(1) == 1 and info["visits"][info["best"]] == 1, seed


def test_a_stage_no_carrier_can_deploy_at_is_skipped_not_the_end():
    # One carrier, one passenger, stage 1 invalid: the rollout that waits at stage 0 takes the 10 at 2.
    from marsupial_deploy_ros.planning.planners import mcts

    valid = np.array([[True, False, True]])
    prob = Problem(("0",), np.array([1]), 3, (certain(1.0, 50.0, 10.0),), Conflicts.none(1, 3), valid)
    ctx = mcts._build_context(prob, first_state(prob, [1.0]), mcts._ProblemData.of(prob, mcts.Normalize.SUM))
    imposed = np.zeros((1, 1, 1), dtype=bool)
    rng, depth, dep0 = np.random.default_rng(0), np.array([1]), np.zeros((1, 3), dtype=bool)
    per_c, _ = mcts.rollout_batch(ctx, rng, imposed, depth, np.array([1]), dep0, mcts.SSAPRollout())
    assert per_c.tolist() == [[10.0]]


class _Zeros:
    """A stand-in generator whose uniform draws are all 0: every sampled action deploys every free carrier."""

    def random(self, size):
        return np.zeros(size)


def test_a_sampled_node_keeps_the_children_it_has_when_no_new_action_is_found():
    # Two free carriers (4 joint actions > max_children = 3): rows 0 and 1 are the forced-only action
    # and the extra one (both deploy); every draw repeats the extra one, so after 64 tries row 2
    # stays unfilled and the node shrinks to its 2 children.
    from marsupial_deploy_ros.planning.planners import mcts

    prob = Problem.stationary(2, 1, 3, COIN)
    ctx = mcts._build_context(
        prob, first_state(prob, [1.0, 1.0]), mcts._ProblemData.of(prob, mcts.Normalize.SUM)
    )
    node = mcts._Node(ctx, 0, np.array([1, 1]), np.random.default_rng(0), 3, extra=np.array([True, True]))
    assert node.cap == 3 and node.sample_child(1, _Zeros())
    assert not node.sample_child(2, _Zeros())
    assert node.cap == 2 and node.actions.tolist() == [[False, False], [True, True]]
    assert len(node.N) == len(node.S) == len(node.W) == len(node.children) == 2


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"iterations": 0}, "iterations: must be >= 1, got 0"),
        ({"iterations": None, "time_budget": 0.0}, "time_budget: must be > 0 seconds, got 0.0"),
        ({"iterations": None, "time_budget": -1.0}, "time_budget: must be > 0 seconds, got -1.0"),
        ({"leaves_per_batch": 0}, "leaves_per_batch: must be in [1, 4096], got 0"),
        ({"leaves_per_batch": 4097}, "leaves_per_batch: must be in [1, 4096], got 4097"),
        ({"max_children": 4097}, "max_children: must be in [2, 4096], got 4097"),
        ({"rollouts_per_leaf": 0}, "rollouts_per_leaf: must be >= 1, got 0"),
        ({"iterations": True}, "iterations: must be >= 1, got True"),  # a count is never a bool
        ({"iterations": None, "time_budget": True}, "time_budget: must be > 0 seconds, got True"),
        ({"leaves_per_batch": "8"}, "leaves_per_batch: must be in [1, 4096], got '8'"),
    ],
)
def test_the_planner_class_checks_its_options(options, message):
    from marsupial_deploy_ros.planning.planners.mcts import MCTSPlanner

    with pytest.raises(PlanningError) as err:
        MCTSPlanner(**options)
    assert str(err.value) == message
    lowest = MCTSPlanner(iterations=1, leaves_per_batch=1, rollouts_per_leaf=1)
    assert (lowest.iterations, lowest.time_budget) == (1, None)
    assert MCTSPlanner(time_budget=1e-3).iterations is None  # a time budget alone: no iteration cap
    assert MCTSPlanner().iterations == 10_000


class _RolloutClock:
    """A clock that moves only in rollout batches: ``cost`` seconds per rollout."""

    def __init__(self, batch, cost):
        self.now, self.cost, self._batch = 0.0, cost, batch
        self.sizes: list[int] = []

    def perf_counter(self):
        return self.now

    def rollout_batch(self, ctx, rng, imposed, *args):
        self.sizes.append(imposed.shape[2])
        self.now += self.cost * imposed.shape[2]
        return self._batch(ctx, rng, imposed, *args)


@pytest.mark.parametrize(("budget", "per_leaf", "leaves"), [(1.0, 4, 16), (0.25, 2, 32), (0.05, 4, 16)])
def test_time_budget_batches_take_half_the_time_left(monkeypatch, budget, per_leaf, leaves):
    # The search plans for 97% of the budget: a first batch of two leaves' rollouts times the cost
    # per rollout; each later batch takes half the time left (at most a full batch, at least one
    # rollout), and the search stops when less than one leaf's rollouts fit.
    from marsupial_deploy_ros.planning.planners import mcts

    cost = 1.0 / 1024  # a power of two: the arithmetic is exact
    clock = _RolloutClock(mcts.rollout_batch, cost)
    monkeypatch.setattr(mcts, "time", clock)
    monkeypatch.setattr(mcts, "rollout_batch", clock.rollout_batch)
    prob = clash()
    planner = make_planner(
        "mcts_ssap", seed=0, time_budget=budget, rollouts_per_leaf=per_leaf, leaves_per_batch=leaves
    )
    planner.decide(prob, first_state(prob, [10.0, 9.0]))
    want, used = [2 * per_leaf], 2 * per_leaf
    while True:
        fit = int(0.5 * (0.97 * budget - used * cost) / cost)
        if fit < min(per_leaf, leaves * per_leaf):
            break
        want.append(min(leaves * per_leaf, fit))
        used += want[-1]
    assert clock.sizes == want
    assert planner.last_info["iterations"] == sum(want)


def test_a_learning_carrier_samples_its_futures_from_its_posterior_predictive():
    # Dirichlet over {0, 10} with concentration (1, 1): the prior predictive mean is 5; after its own
    # 10, c0's is 10 x 2/3, after its own 0, c1's is 10 x 1/3.
    from marsupial_deploy_ros.planning.learning import dirichlet
    from marsupial_deploy_ros.planning.planners import mcts

    clash = Conflicts.from_overlaps([[[0, 0], [1, 0]]], 2, 4)
    prob = Problem.stationary(2, 1, 4, dirichlet([0, 10], [1, 1]), clash)
    data = mcts._ProblemData.of(prob, mcts.Normalize.SUM)
    ctx = mcts._build_context(prob, first_state(prob, [10.0, 0.0]), data)
    x = mcts.sample_futures(ctx, np.random.default_rng(0), 6000).reshape(2, 4, -1)
    assert x[:, 0].tolist() == [[10.0] * 6000, [0.0] * 6000]
    assert x[0, 1:].mean() == pytest.approx(20 / 3, abs=0.2)
    assert x[1, 1:].mean() == pytest.approx(10 / 3, abs=0.2)


def test_random_rollouts_deploy_each_free_carrier_with_probability_one_half():
    from marsupial_deploy_ros.planning.planners import mcts

    prob = clash()
    data = mcts._ProblemData.of(prob, mcts.Normalize.SUM)
    ctx = mcts._build_context(prob, first_state(prob, [10.0, 9.0]), data)
    allowed = np.ones((2, 4000), dtype=bool)
    allowed[0, :2000] = False
    forced = np.zeros((2, 4000), dtype=bool)
    forced[1] = True
    r, rng = np.ones((2, 4000), dtype=int), np.random.default_rng(0)
    act = mcts.RandomRollout().act(ctx, 1, None, None, r, allowed, forced, rng)
    assert not act[0, :2000].any() and act[1].all()  # not allowed: never; forced: always
    assert act[0, 2000:].mean() == pytest.approx(0.5, abs=0.04)


def test_deployment_normalisation_counts_every_passenger_once():
    from marsupial_deploy_ros.planning.planners.mcts import Normalize, _ProblemData

    one = Problem.stationary(1, 1, 3, pmf([0, 10], [0.5, 0.5]))  # 90% quantile 10
    assert _ProblemData.of(one, Normalize.DEPLOYMENT).norm == 10.0
    none = Problem.stationary(2, 0, 3, pmf([0, 10], [0.5, 0.5]))
    assert _ProblemData.of(none, Normalize.DEPLOYMENT).norm == 10.0  # no passenger: x 1
    row = (pmf([0, 10], [0.5, 0.5]),) * 3
    five = Problem(("a", "b"), np.array([2, 3]), 3, (row, row), Conflicts.none(2, 3))
    assert _ProblemData.of(five, Normalize.DEPLOYMENT).norm == 50.0


def test_the_default_exploration_constant_is_the_thesis_one():
    from marsupial_deploy_ros.planning.planners.mcts import MCTSPlanner

    assert MCTSPlanner().exploration == pytest.approx(0.0707106781186548)  # 0.05 * sqrt(2)
    assert make_planner("mcts_ssap").exploration == MCTSPlanner().exploration


@pytest.mark.parametrize(("max_children", "enumerated"), [(4, True), (3, False)])
def test_children_are_enumerated_up_to_max_children(max_children, enumerated):
    # Two free carriers: 4 joint actions, all enumerated when max_children allows 4, else sampled.
    from marsupial_deploy_ros.planning.planners import mcts

    prob = clash()
    data = mcts._ProblemData.of(prob, mcts.Normalize.SUM)
    ctx = mcts._build_context(prob, first_state(prob, [10.0, 9.0]), data)
    acts, lazy = mcts._feasible_children(ctx, 0, np.array([1, 1]), np.random.default_rng(0), max_children)
    assert (lazy is None) is enumerated
    if enumerated:
        assert sorted(map(tuple, acts.tolist())) == [(0, 0), (0, 1), (1, 0), (1, 1)]
    else:
        assert acts.tolist() == [[False, False]]  # the forced-only action first; the rest drawn later


@pytest.mark.parametrize("stage", [1, 2, 3])
def test_futures_keep_the_values_seen_up_to_the_stage_and_sample_the_later_ones(stage):
    # Rollouts from stage j see the observed values at stages <= j (the current one included) and
    # draw the later ones from the priors (here a coin of 0 and 10).
    from marsupial_deploy_ros.planning.planners import mcts

    N = 5
    prob = Problem.stationary(2, 2, N, pmf([0, 10], [0.5, 0.5]))
    obs = np.array([[1.0, 2.0, 3.0, 4.0, 5.0], [6.0, 7.0, 8.0, 9.0, 11.0]])
    state = stage_state(prob, obs, np.zeros((2, N), dtype=bool), stage)
    ctx = mcts._build_context(prob, state, mcts._ProblemData.of(prob, mcts.Normalize.SUM))
    x = mcts.sample_futures(ctx, np.random.default_rng(1), 3000).reshape(2, N, -1)
    for c in range(2):
        for s in range(stage + 1):
            assert (x[c, s] == obs[c, s]).all(), (c, s)
        later = x[c, stage + 1 :]
        assert set(np.unique(later).tolist()) == {0.0, 10.0}
        assert later.mean() == pytest.approx(5.0, abs=0.3)


def test_random_rollouts_draw_each_free_carrier_from_the_stream():
    # A free carrier deploys where its uniform of the rollout stream is below 1/2 (the draws of the
    # same stream, made here), as a boolean action.
    from marsupial_deploy_ros.planning.planners import mcts

    prob = clash()
    data = mcts._ProblemData.of(prob, mcts.Normalize.SUM)
    ctx = mcts._build_context(prob, first_state(prob, [10.0, 9.0]), data)
    allowed = np.ones((2, 64), dtype=bool)
    allowed[1, :8] = False
    forced = np.zeros((2, 64), dtype=bool)
    forced[0, :4] = True
    r = np.ones((2, 64), dtype=int)
    act = mcts.RandomRollout().act(ctx, 1, None, None, r, allowed, forced, np.random.default_rng(5))
    u = np.random.default_rng(5).random((2, 64))
    want = [[bool(allowed[c, b] and (forced[c, b] or u[c, b] < 0.5)) for b in range(64)] for c in range(2)]
    assert act.dtype == bool and act.tolist() == want


@pytest.mark.parametrize(
    ("extra", "want"),
    [([0, 0], [[0, 0]]), ([1, 0], [[0, 0], [1, 0]]), ([1, 1], [[0, 0], [1, 1]]), ([0, 1], [[0, 0], [0, 1]])],
)
def test_sampled_children_start_with_the_forced_only_action_and_a_distinct_extra(extra, want):
    # Children sampled (max_children 3 < 4 joint actions): the first candidates are the forced-only
    # action and the extra one (the base policy's, made feasible) when it differs, as boolean rows.
    from marsupial_deploy_ros.planning.planners import mcts

    prob = clash()
    data = mcts._ProblemData.of(prob, mcts.Normalize.SUM)
    ctx = mcts._build_context(prob, first_state(prob, [10.0, 9.0]), data)
    acts, lazy = mcts._feasible_children(
        ctx, 0, np.array([1, 1]), np.random.default_rng(0), 3, extra=np.array(extra, dtype=bool)
    )
    assert acts.dtype == bool and acts.tolist() == [[bool(v) for v in row] for row in want]
    assert lazy is not None and len(lazy[2]) == len(want)


def test_the_extra_first_child_deploys_the_forced_carriers():
    # Carrier 0 must deploy (its last valid stage); the base action leaving it idle is made feasible.
    from marsupial_deploy_ros.planning.planners import mcts

    valid = np.ones((3, 3), dtype=bool)
    valid[0, 1:] = False
    prob = Problem(("a", "b", "c"), np.array([1, 1, 1]), 3, ((COIN,) * 3,) * 3, Conflicts.none(3, 3), valid)
    state = stage_state(prob, np.full((3, 3), 1.0), np.zeros((3, 3), dtype=bool), 0)
    ctx = mcts._build_context(prob, state, mcts._ProblemData.of(prob, mcts.Normalize.SUM))
    for extra, second in (([0, 1, 0], [True, True, False]), ([1, 0, 1], [True, False, True])):
        acts, lazy = mcts._feasible_children(
            ctx, 0, np.array([1, 1, 1]), np.random.default_rng(0), 3, extra=np.array(extra, dtype=bool)
        )
        assert acts.tolist() == [[True, False, False], second] and len(lazy[2]) == 2


@pytest.mark.parametrize(("free", "enumerated"), [(20, True), (21, False)])
def test_up_to_20_free_carriers_are_enumerated_when_max_children_allows(free, enumerated):
    # 2^20 joint actions are enumerated when max_children allows them all; 21 free carriers are always
    # sampled, whatever max_children says.
    from marsupial_deploy_ros.planning.planners import mcts

    prob = Problem.stationary(free, 1, 2, poisson(4.0))
    obs = np.full((free, 2), np.nan)
    obs[:, 0] = 4.0
    state = stage_state(prob, obs, np.zeros((free, 2), bool), 0)
    ctx = mcts._build_context(prob, state, mcts._ProblemData.of(prob, mcts.Normalize.SUM))
    acts, lazy = mcts._feasible_children(ctx, 0, np.ones(free, int), np.random.default_rng(0), 1 << free)
    assert (lazy is None) is enumerated
    assert acts.shape == ((1 << free, free) if enumerated else (1, free))


def test_the_sampled_ssap_candidate_keeps_only_allowed_carriers():
    # c2 has no passenger left: the SSAP candidate (everyone) is cut to the allowed carriers, in bools
    # and without a warning.
    import warnings

    from marsupial_deploy_ros.planning.planners import mcts

    prob = Problem.stationary(3, 1, 3, poisson(4.0))
    obs = np.full((3, 3), np.nan)
    obs[:, 0] = 4.0
    state = stage_state(prob, obs, np.zeros((3, 3), bool), 0)
    ctx = mcts._build_context(prob, state, mcts._ProblemData.of(prob, mcts.Normalize.SUM))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        acts, lazy = mcts._feasible_children(
            ctx, 0, np.array([1, 1, 0]), np.random.default_rng(0), 2, extra=np.ones(3, bool)
        )
    assert lazy is not None
    assert acts.tolist() == [[False, False, False], [True, True, False]]
