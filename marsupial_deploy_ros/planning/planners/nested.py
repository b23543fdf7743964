"""rollout_nested: a two-level rollout whose base policy is rollout_fleet itself.

At stage j, ``rollout_fleet`` scores its candidate joint actions as usual (``samples`` futures, its
base policies); the ``keep`` best of them are then each applied and followed to the end of the
mission by ``rollout_fleet`` (``inner`` futures per decision) on ``rollouts`` sampled futures, the
same futures and the same inner planner seed for every candidate (common random numbers), and the
candidate with the best mean final reward is taken (with ``confidence`` > 0, only when it leads
rollout_fleet's own choice by more than that many paired standard errors over those futures; the
default 0 takes the best mean, which measured better, see docs/planners.md). A rollout is never worse
in expectation than its base policy (policy improvement), up to sampling noise; here the base policy
is the package's strongest closed-loop planner, so the second level measures and takes what
rollout_fleet leaves on the table. It is slow by design: about keep * rollouts * (stages left)
rollout_fleet decisions per decision.

With more candidates than ``max_actions`` (large fleets) it takes rollout_fleet's decision (its
coordinate rounds). ``keep`` = 1 is rollout_fleet exactly (the same futures, the same decisions).
``time_budget``: a decision ends within the budget, up to one inner rollout_fleet decision's overrun
(and the first level's probe batch of ``min_samples`` futures, which rollout_fleet always scores). The
first level's futures are sized by rollout_fleet's rule to ``first_share`` of the budget; the nested
futures are then followed one at a time (every kept candidate on each), the clock read before each
future and before each inner decision; a future not finished by the deadline is discarded, and with
none finished the decision is the first level's choice (rollout_fleet's on those futures). Without a
budget all ``rollouts`` futures are used.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from marsupial_deploy_ros.planning.errors import at_least, positive
from marsupial_deploy_ros.planning.evaluation import decide_stage, stage_state
from marsupial_deploy_ros.planning.planner import register_planner
from marsupial_deploy_ros.planning.planners.rollout import (
    FleetRolloutPlanner,
    _fixed_and_free,
    sample_futures,
)
from marsupial_deploy_ros.planning.problem import Problem, StageState
from marsupial_deploy_ros.planning.stage_view import MAX_JOINT_ACTIONS, enumerate_actions


@dataclass
class NestedRolloutPlanner(FleetRolloutPlanner):
    """rollout_nested: rollout_fleet's ``keep`` best candidates re-scored by rollouts of rollout_fleet
    itself (module docstring). The other fields are rollout_fleet's and apply to both levels, except
    ``samples`` (the first level's futures; the inner decisions use ``inner``) and ``time_budget`` (the
    whole decision's, ``first_share`` of it for the first level's futures; module docstring).
    ``last_info["rollouts"]`` is the number of nested futures used (0: rollout_fleet's choice)."""

    rollouts: int = 32
    keep: int = 4
    inner: int = 128
    confidence: float = 0.0
    first_share: float = 0.5
    name: str = "rollout_nested"
    _inner: FleetRolloutPlanner = field(init=False, repr=False)
    _nested_rng: np.random.Generator = field(init=False, repr=False)
    samples_option: ClassVar[str] = "samples"  # an option of its own here (iterations sets ``rollouts``)

    def __post_init__(self) -> None:
        for key in ("rollouts", "inner"):
            at_least(key, getattr(self, key), 1)
        at_least("keep", self.keep, 1, at_most=MAX_JOINT_ACTIONS)  # as lookahead_ssap's keep
        at_least("confidence", self.confidence, 0, "standard errors")
        positive("first_share", self.first_share, at_most=1)
        super().__post_init__()
        self._inner = FleetRolloutPlanner(
            samples=int(self.inner),
            seed=self.seed,
            max_actions=self.max_actions,
            futures=self.futures,
            horizon=self.horizon,
            rounds=self.rounds,
            min_samples=self.min_samples,
        )
        self._nested_rng = np.random.default_rng([self.seed, 1])

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        start = time.perf_counter()
        ctxs = [make(problem, state) for make in self._contexts.values()]
        ctx = ctxs[0]
        for other in ctxs[1:]:
            other.windows = ctx.windows
        base, _fixed, free = _fixed_and_free(ctx)
        if (1 << free.size) > self.max_actions:
            return super().decide(problem, state)  # large fleets: rollout_fleet's coordinate rounds
        info = {"threshold": ctx.view.threshold_now(), "candidates": 1, "samples": 0, "rollouts": 0}
        if free.size == 0:
            self.last_info = info
            return base
        acts = enumerate_actions(base, free)
        end = self._end(ctx)
        deadline, first = None, None
        if self.time_budget is not None:
            deadline = start + float(self.time_budget)
            first = start + float(self.first_share) * float(self.time_budget)
        x = self._sized(ctxs, acts, end, first, 1)  # rollout_fleet's futures: ``samples`` without a budget
        means = self._score(ctxs, acts, x, end)
        order = np.argsort(-means, kind="stable")[: int(self.keep)]
        kept = acts[order]
        info.update(candidates=len(acts), samples=int(x.shape[0]), expected_reward=float(means[order[0]]))
        best = 0  # rollout_fleet's own choice
        if len(kept) > 1:
            rewards = self.nested_rewards(problem, state, kept, deadline)
            info.update(rollouts=int(rewards.shape[1]))
            if rewards.shape[1] > 0:  # else no nested future finished before the deadline
                means = rewards.mean(axis=1)
                best = int(np.argmax(means))
                lead = rewards[best] - rewards[0]  # over rollout_fleet's own choice, paired by future
                se = float(lead.std(ddof=1)) / np.sqrt(lead.size) if lead.size > 1 else 0.0
                if not float(lead.mean()) > float(self.confidence) * se:
                    best = 0
                info.update(nested_reward=float(means[best]), switched=best > 0)
        self.last_info = info
        return np.asarray(kept[best], dtype=bool)

    def nested_rewards(
        self,
        problem: Problem,
        state: StageState,
        candidates: np.ndarray,
        deadline: float | None = None,
    ) -> np.ndarray:
        """(K, F) final mission reward of each candidate action (K, C) at ``state.stage`` followed by
        rollout_fleet with ``inner`` futures, on each of F sampled futures (the same for every
        candidate): F = ``rollouts``, or the futures finished before ``deadline`` (0 to ``rollouts``;
        the clock is read before each future and each inner decision, and a future not finished when it
        reads ``deadline`` or later is discarded). ``rollouts`` futures are drawn whatever the deadline."""
        ctx = next(iter(self._contexts.values()))(problem, state)
        j, C, N, valid = state.stage, ctx.C, ctx.N, ctx.valid
        futures = sample_futures(ctx, self._nested_rng, int(self.rollouts))
        later = np.zeros((C, N), dtype=bool)
        later[:, j + 1 :] = True
        rewards = np.zeros((len(candidates), len(futures)))

        def late() -> bool:
            return deadline is not None and time.perf_counter() >= deadline

        for f, future in enumerate(futures):
            if late():
                return rewards[:, :f]
            obs = np.array(state.observed, dtype=float)
            obs[later] = future.reshape(C, N)[later]
            obs[later & ~valid] = np.nan
            for i, action in enumerate(candidates):
                dep = np.array(state.deployed, dtype=bool)
                dep[:, j] = action
                self._inner.rng = np.random.default_rng([self.seed, 2, j, f])
                for s in range(j + 1, N):
                    if late():
                        return rewards[:, :f]  # future f unfinished: discarded
                    dep[:, s] = decide_stage(problem, self._inner, stage_state(problem, obs, dep, s))
                rewards[i, f] = float(problem.conflicts.reward(np.nan_to_num(obs, nan=0.0), dep))
        return rewards


register_planner("rollout_nested", NestedRolloutPlanner, iterations="rollouts")
