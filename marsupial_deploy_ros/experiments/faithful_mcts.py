"""MCTS-SSAP as thesis Alg. 2 writes it: one rollout per iteration in pure Python (the speed baseline).

Per iteration: select by UCT, expand one child, sample one future, roll out SSAP and score in pure
Python, backpropagate. The tree, its children and the rollout rules are those of the batched
``planning.planners.mcts`` planner, so the two differ only in how the work is batched. Importing this
module registers the planner ``mcts_ssap_loop``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from marsupial_deploy_ros.planning.planner import register_planner
from marsupial_deploy_ros.planning.planners.mcts import (
    MCTSSearch,
    RandomRollout,
    SSAPRollout,
    _build_context,
    _Context,
    _Node,
    _ProblemData,
)
from marsupial_deploy_ros.planning.problem import Problem, StageState


class _LoopNode(_Node):
    """A tree node with its actions and statistics as Python lists (the loop's pure-Python UCT)."""

    __slots__ = ("N_list", "W_list", "actions_list")

    def __init__(self, ctx: _Context, stage: int, r: np.ndarray, rng, max_children: int) -> None:
        super().__init__(ctx, stage, r, rng, max_children)
        self.actions_list = self.actions.tolist()
        self.N_list = [0] * len(self.actions_list)
        self.W_list = [0.0] * len(self.actions_list)


@dataclass
class MCTSLoopPlanner(MCTSSearch):
    """Thesis Alg. 2 as written (see module docstring); same tree and rollout rules as MCTSPlanner."""

    name: str = "mcts_ssap_loop"
    _neighbours: list = field(default_factory=list, init=False, repr=False)

    def problem_data(self, problem: Problem) -> _ProblemData:
        """The search's problem data, plus each point's conflicting points as a list."""
        if self._data is None or self._data.problem is not problem:
            adjacency = np.asarray(problem.conflicts.adjacency, dtype=bool)
            self._neighbours = [np.flatnonzero(row).tolist() for row in adjacency]
        return super().problem_data(problem)

    def _rollout(self, ctx: _Context, path, r0, deployed0, x, valid, nrem, table_rows) -> float:
        C, N, j = ctx.C, ctx.N, ctx.stage
        dep = set(deployed0)
        r = list(r0)
        rows = self._neighbours
        rnd = self._rng.random if isinstance(self.rollout, RandomRollout) else None
        for s in range(j, N):
            d = s - j
            imposed = path[d][0].actions_list[path[d][1]] if d < len(path) else None
            new = []
            for c in range(C):
                if not valid[c][s] or r[c] <= 0:
                    continue
                p = c * N + s
                if imposed is not None:
                    go = imposed[c]
                elif r[c] >= nrem[c][s]:
                    go = True
                elif rnd is not None:
                    go = rnd() < 0.5
                else:
                    k = 0
                    for q in rows[p]:
                        if q in dep:
                            k += 1
                    go = x[p] / (1 + k) > table_rows[c][nrem[c][s]][r[c]]
                if go:
                    new.append(p)
                    r[c] -= 1
            dep.update(new)
        total = 0.0
        for p in dep:
            k = 0
            for q in rows[p]:
                if q in dep:
                    k += 1
            total += x[p] / (1 + k)
        return total

    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        t0 = time.perf_counter()
        ctx = _build_context(problem, state, self.problem_data(problem))
        valid = ctx.valid.tolist()
        nrem = ctx.nrem.tolist()
        table_rows = ctx.table.tolist()
        rng = self._rng
        j = ctx.stage
        r0 = [int(v) for v in state.remaining]
        deployed0 = np.flatnonzero(np.asarray(state.deployed, dtype=bool).reshape(-1)).tolist()
        root = _LoopNode(ctx, j, np.asarray(r0), rng, self.max_children)
        A = root.actions.shape[0]
        if A == 1:
            self.last_info = {"iterations": 0}
            return root.actions[0].copy()
        obs = ctx.observed.reshape(-1).tolist()
        c = self.exploration
        done = 0
        while True:
            if self.iterations is not None and done >= self.iterations:
                break
            if self.time_budget is not None and done > 0 and time.perf_counter() - t0 > self.time_budget:
                break
            # selection + expansion (pure Python lists)
            node = root
            path = []
            while not node.terminal and node.actions.shape[0]:
                if node.next < len(node.actions_list):
                    i = int(node.order[node.next])
                    node.next += 1
                    child = _LoopNode(ctx, node.stage + 1, node.r - node.actions[i], rng, self.max_children)
                    node.children[i] = child
                    path.append((node, i))
                    break
                lt = math.log(node.total)
                best, besti = -math.inf, 0
                for i2, (ni, wi) in enumerate(zip(node.N_list, node.W_list, strict=True)):
                    sc = wi / ni + c * math.sqrt(lt / ni)
                    if sc > best:
                        best, besti = sc, i2
                path.append((node, besti))
                node = node.children[besti]
            # sample one future, rollout, score
            x = list(obs)
            for prior, idx in ctx.groups:
                vals = prior.sample(rng, idx.size).tolist()
                for p, v in zip(idx.tolist(), vals, strict=True):
                    x[p] = v
            v = self._rollout(ctx, path, r0, deployed0, x, valid, nrem, table_rows) / ctx.norm
            for node, i in path:
                node.N_list[i] += 1
                node.W_list[i] += v
                node.total += 1
            done += 1
        means = [w / n if n else -math.inf for n, w in zip(root.N_list, root.W_list, strict=True)]
        best = int(np.argmax(means))
        self.last_info = {"iterations": done, "value": means[best] * ctx.norm, "children": A}
        return root.actions[best].copy()


register_planner(
    "mcts_ssap_loop",
    MCTSLoopPlanner,
    iterations="iterations",
    fixed={"rollout": SSAPRollout()},
    aliases={"c": "exploration"},
)
