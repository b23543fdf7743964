"""dec_rollout: decentralized rollout planning, each carrier choosing only its own action.

At stage j carrier i knows its own values (stages <= j), its own deployments and passengers left,
and, from every teammate k, the last message it has heard (``comms``): k's stage t, passengers left,
deployments up to t, and an *intent* ``q[s]`` = the probability that k deploys at stage s > t, taken
from k's own rollouts. Teammates are modelled by a product distribution (Dec-MCTS, Best et al. 2019):
k deploys at each unknown stage s independently with probability q[s], never beyond its passengers
left. A teammate not heard from is modelled by its base policy under the prior: the per-stage
deployment probabilities of its SSAP thresholds, estimated once per problem. So a carrier learns of a
teammate's deployment late (the message is delayed) or never (lost), and plans over that uncertainty.

Carrier i scores "deploy now" and "go on" by the mean team reward (conflicts x / (1 + k), as the
evaluation counts them) over S sampled futures shared by both choices: its own later values drawn
from its priors, its later decisions by its SSAP thresholds (``future``), teammates' deployments
drawn from their distributions. Only the points that matter to carrier i's choice are simulated:
its own points and the teammates' points that conflict with them. Forced and impossible deployments
follow the stage view; a carrier with no conflicting point follows plain SSAP. After deciding, the
carrier's intent is the deployment frequency of its own later stages in the rollouts of its choice.

Each carrier draws its futures from its own random stream (seed, carrier index), so its decisions
depend only on its own row and its inbox, never on how many teammates decided before it: a carrier
planning alone on its robot (`reset`, `receive`, `decide_carrier`) makes the decisions `decide` makes.
"""

from __future__ import annotations

import enum
import time
from dataclasses import dataclass, field

import numpy as np

from marsupial_deploy_ros.planning.comms import NEVER, Comms
from marsupial_deploy_ros.planning.errors import PlanningError, at_least, brief
from marsupial_deploy_ros.planning.planner import register_planner
from marsupial_deploy_ros.planning.priors import PointPriors
from marsupial_deploy_ros.planning.problem import Problem, StageState
from marsupial_deploy_ros.planning.stage_view import StageView, deploy_masks, ssap_deploy, stages_left

DEFAULT_SAMPLES = 256
# Stages simulated after the current one (0 = to the end); the SSAP value of the passengers left
# stands for the stages beyond.
DEFAULT_HORIZON = 20


class OwnFuture(enum.Enum):
    """How a carrier's rollouts play its own later stages."""

    SSAP = "ssap"  # its SSAP thresholds on the raw value (the final reward still counts conflicts)
    THESIS = "thesis"  # x / (1 + k) against the threshold, k = conflicting deployments so far


# Prior samples behind the base-policy deployment probabilities of a teammate not heard from.
PRIOR_SAMPLES = 2048


@dataclass(frozen=True)
class FleetMessage:
    """What a carrier tells its teammates after deciding ``stage`` (the fleet topic's content)."""

    carrier: int
    stage: int  # t: the last stage decided
    remaining: int  # passengers left after stage t
    deployed: tuple[int, ...]  # stages <= t at which it deployed
    intent: np.ndarray  # (N,) probability of deploying at each stage > t (0 at stages <= t)


def base_policy_marginals(problem: Problem, samples: int, seed: int) -> np.ndarray:
    """(C, N) probability that each carrier's SSAP (thresholds under its prior, no conflicts) deploys
    at each stage of the schedule, estimated from ``samples`` prior draws."""
    C, N = problem.n_carriers, problem.stages
    valid = np.asarray(problem.valid, dtype=bool)
    table = problem.tables.arrays(valid, 0)[0]
    left = stages_left(valid)
    rng = np.random.default_rng(seed)
    r = np.repeat(np.asarray(problem.passengers, dtype=np.int64)[None, :], samples, axis=0)
    out = np.zeros((C, N))
    cidx = np.arange(C)
    for s in range(N):
        x = np.empty((samples, C))
        for c in range(C):
            x[:, c] = problem.priors[c][s].draw(rng, samples)
        allowed, forced = deploy_masks(valid[:, s], r, left[:, s])
        th = table[cidx, left[:, s], np.minimum(r, table.shape[2] - 1)]
        act = ssap_deploy(x, th, allowed, forced)
        out[:, s] = act.mean(axis=0)
        r -= act
    return out


@dataclass
class _Window:
    """The points of carrier i's decision at stage j over stages < ``hi``: its deployed past points
    and its stages j..hi-1 (``own``), the teammates' points conflicting with them (``q``)."""

    own_stage: np.ndarray  # (M,) own stages, past deployed ones first
    q_carrier: np.ndarray  # (Q,) teammates' carriers
    q_stage: np.ndarray  # (Q,) their stages
    adj: np.ndarray  # (M + Q, M + Q) float32 adjacency over own + q
    before: np.ndarray  # (Q, M) float32: q conflicts with the own point and is at an earlier stage
    own_adj: np.ndarray | None  # (M, M) float32 own-own conflicts at earlier stages, None if none


def _window(adj: np.ndarray, N: int, i: int, past: np.ndarray, j: int, hi: int) -> _Window:
    own_stage = np.concatenate([past, np.arange(j, hi)])
    own = i * N + own_stage
    near = adj[own].any(axis=0)
    near[i * N : (i + 1) * N] = False
    q = np.flatnonzero(near)
    q = q[q % N < hi]
    pts = np.concatenate([own, q])
    sub = adj[np.ix_(pts, pts)]
    q_stage = q % N
    before = sub[own.size :, : own.size] & (q_stage[:, None] < own_stage[None, :])
    own_sub = sub[: own.size, : own.size] & (own_stage[:, None] < own_stage[None, :])
    return _Window(
        own_stage,
        q // N,
        q_stage,
        sub.astype(np.float32),
        before.astype(np.float32),
        own_sub.astype(np.float32) if own_sub.any() else None,
    )


def draw_values(problem: Problem, rng: np.random.Generator, carriers, stages, samples: int) -> np.ndarray:
    """(samples, len(stages)) values of the points (carriers[m], stages[m]) from their priors, one
    draw per distinct prior."""
    points = [problem.priors[int(c)][int(s)] for c, s in zip(carriers, stages, strict=True)]
    return PointPriors(points).draw(rng, samples)


def _rows(a: np.ndarray, times: int) -> np.ndarray:
    """``a`` stacked ``times`` times along the rows (``a`` itself for once)."""
    return a if times == 1 else np.tile(a, (times, 1))


@dataclass
class DecentralizedPlanner:
    """dec_rollout: per-carrier rollout over teammates' communicated intents (module docstring).

    ``comms`` = the communication model (None: every message arrives at the next stage); its drop
    sequence is drawn from ``seed``. ``samples`` = futures per carrier decision; ``horizon`` = stages
    simulated after the current one (0 = all), the stage view's SSAP value standing for the rest;
    ``future`` = how the rollouts play the carrier's own later stages (OwnFuture).
    """

    samples: int = DEFAULT_SAMPLES
    comms: Comms | None = None
    horizon: int = DEFAULT_HORIZON
    future: OwnFuture = OwnFuture.SSAP
    seed: int = 0
    name: str = "dec_rollout"
    last_info: dict = field(default_factory=dict, init=False)
    _rngs: list[np.random.Generator] = field(default_factory=list, init=False, repr=False)
    _problem: Problem | None = field(default=None, init=False, repr=False)
    _next_stage: int = field(default=0, init=False, repr=False)  # the stage the mission expects next

    def __post_init__(self) -> None:
        at_least("iterations", self.samples, 1, "samples")
        at_least("horizon", self.horizon, 0, "stages")
        if self.comms is not None and not isinstance(self.comms, Comms):
            raise PlanningError(f"comms: must be a communication model, got {brief(self.comms)}") from None

    # -- mission bookkeeping ---------------------------------------------------------------------------
    def reset(self, problem: Problem) -> None:
        """Start a mission: draw its message fates, forget every message, restart each carrier's
        random stream."""
        C, N = problem.n_carriers, problem.stages
        comms = self.comms or Comms()
        self._problem = problem
        self._arrival = comms.arrivals(problem.carriers, N, int(self.seed))
        self._adj = np.asarray(problem.conflicts.adjacency, dtype=bool)
        self._prior = base_policy_marginals(problem, PRIOR_SAMPLES, int(self.seed))
        self._pending: list[tuple[int, int, FleetMessage]] = []  # (arrival, receiver, message)
        self._heard: list[dict[int, FleetMessage]] = [{} for _ in range(C)]
        self._intent = [np.zeros(N) for _ in range(C)]
        self._rngs = [np.random.default_rng((int(self.seed), 1, c)) for c in range(C)]
        self._next_stage = 0

    def _same_mission(self, problem: Problem) -> bool:
        """``problem`` differs from the mission's at most in its conflicts (a mission coordinator
        rebuilds its problem as positions arrive): the inboxes, intents and streams stay."""
        old = self._problem
        if old is None:
            return False
        if old is problem:
            return True
        return (
            tuple(old.carriers) == tuple(problem.carriers)
            and old.stages == problem.stages
            and np.array_equal(old.passengers, problem.passengers)
            and np.array_equal(old.valid, problem.valid)
            and all(
                a is b
                for ra, rb in zip(old.priors, problem.priors, strict=True)
                for a, b in zip(ra, rb, strict=True)
            )
            and old.horizons == problem.horizons
            and old.learning == problem.learning
        )

    def messages(self, state: StageState) -> list[FleetMessage]:
        """The messages the carriers send after stage ``state.stage - 1`` (their broadcast)."""
        t = state.stage - 1
        dep = np.asarray(state.deployed, dtype=bool)
        return [
            FleetMessage(
                a,
                t,
                int(state.remaining[a]),
                tuple(int(s) for s in np.flatnonzero(dep[a, : t + 1])),
                self._intent[a],
            )
            for a in range(state.n_carriers)
        ]

    def heard(self, carrier: int) -> dict[int, FleetMessage]:
        """The last message carrier ``carrier`` holds from each teammate it has heard from."""
        return dict(self._heard[carrier])

    def receive(self, carrier: int, message: FleetMessage) -> None:
        """Carrier ``carrier`` hears ``message``; an older one than what it holds is ignored."""
        held = self._heard[carrier].get(message.carrier)
        if held is None or held.stage < message.stage:
            self._heard[carrier][message.carrier] = message

    def _exchange(self, state: StageState) -> None:
        j = state.stage
        if j > 0:
            for msg in self.messages(state):
                for b in range(state.n_carriers):
                    due = int(self._arrival[j - 1, msg.carrier, b])
                    if b != msg.carrier and due != NEVER:
                        self._pending.append((due, b, msg))
        keep = []
        for due, b, msg in self._pending:
            if due <= j:
                self.receive(b, msg)
            else:
                keep.append((due, b, msg))
        self._pending = keep

    # -- deciding --------------------------------------------------------------------------------------
    def decide(self, problem: Problem, state: StageState) -> np.ndarray:
        if state.stage == 0 or state.stage != self._next_stage or not self._same_mission(problem):
            self.reset(problem)
        elif problem is not self._problem:  # the same mission with conflicts known from new positions
            self._problem = problem
            self._adj = np.asarray(problem.conflicts.adjacency, dtype=bool)
        self._exchange(state)
        view = StageView.of(problem, state)
        C = problem.n_carriers
        action = np.zeros(C, dtype=bool)
        seconds = np.zeros(C)
        cpu = np.zeros(C)
        for i in range(C):
            t0, c0 = time.perf_counter(), time.thread_time()
            action[i], self._intent[i] = self.decide_carrier(problem, view, state, i)
            seconds[i] = time.perf_counter() - t0
            cpu[i] = time.thread_time() - c0
        self._next_stage = state.stage + 1
        self.last_info = {
            "threshold": view.threshold_now(),
            "heard": [len(h) for h in self._heard],
            "carrier_seconds": seconds,  # wall time of each carrier's own decision
            "carrier_cpu_seconds": cpu,  # its CPU time (the wall time less any time the thread waited)
        }
        return action

    def decide_carrier(
        self, problem: Problem, view: StageView, state: StageState, i: int
    ) -> tuple[bool, np.ndarray]:
        """Carrier i's own action at ``view.stage`` and its intent, from its own row and its inbox."""
        j, N = view.stage, problem.stages
        hi = N if not self.horizon else min(N, j + 1 + int(self.horizon))
        if view.passengers[i] <= 0:  # nothing left to deploy: no rollout can deploy either
            intent = np.zeros(N)
            intent[hi:] = self._prior[i, hi:]
            return False, intent
        past = np.flatnonzero(np.asarray(state.deployed[i, :j], dtype=bool))
        win = _window(self._adj, N, i, past, j, hi)
        if not view.allowed[i]:
            choices = [False]
        elif view.forced[i]:
            choices = [True]
        elif win.q_stage.size == 0 and win.own_adj is None:
            choices = [bool(view.ssap_action(np.asarray(state.observed[:, j]))[i])]
        else:
            choices = [False, True]
        S = int(self.samples)
        rng = self._rngs[i]
        M, P = win.own_stage.size, past.size
        # own values: observed up to j, drawn after
        x_own = np.zeros((S, M))
        x_own[:, : P + 1] = np.nan_to_num(np.asarray(state.observed[i, win.own_stage[: P + 1]]), nan=0.0)
        later = np.flatnonzero(view.valid[i, win.own_stage[P + 1 :]]) + P + 1
        if later.size:
            x_own[:, later] = draw_values(problem, rng, [i] * later.size, win.own_stage[later], S)
        # teammates' conflicting points: values from the priors, deployments from what i heard
        x_q = draw_values(problem, rng, win.q_carrier, win.q_stage, S)
        d_q = np.zeros((S, win.q_stage.size), dtype=bool)
        for k in np.unique(win.q_carrier):
            cols = np.flatnonzero(win.q_carrier == k)
            d_q[:, cols] = self._teammate(problem, i, int(k), S, hi)[:, win.q_stage[cols]]
        if self.future is OwnFuture.THESIS:
            k_q = d_q.astype(np.float32) @ win.before
        else:
            k_q = np.zeros((S, win.own_stage.size), dtype=np.float32)
        # every choice on the same S futures, simulated in one batch: rows [a * S, (a + 1) * S) = choice a
        A = len(choices)
        now = np.repeat(np.asarray(choices, dtype=bool), S)
        dep = np.zeros((A * S, M), dtype=bool)
        dep[:, :P] = True
        dep[:, P] = now
        r0 = int(view.passengers[i]) - now.astype(np.int64)
        tail = self._own_future(view, i, win, _rows(x_own, A), dep, _rows(k_q, A), r0, hi)
        both = np.concatenate([dep, _rows(d_q, A)], axis=1)
        k = both.astype(np.float32) @ win.adj
        xs = _rows(np.concatenate([x_own, x_q], axis=1), A)
        reward = np.where(both, xs / (1.0 + k), 0.0).sum(axis=1) + tail
        means = reward.reshape(A, S).mean(axis=1)
        best = int(np.argmax(means))
        intent = np.zeros(N)
        intent[hi:] = self._prior[i, hi:]  # beyond the horizon: the base policy under the prior
        intent[win.own_stage[P + 1 :]] = dep[best * S : (best + 1) * S, P + 1 :].mean(axis=0)
        return choices[best], intent

    def _own_future(
        self,
        view: StageView,
        i: int,
        win: _Window,
        x: np.ndarray,
        dep: np.ndarray,
        k_q: np.ndarray,
        r0: np.ndarray,
        hi: int,
    ) -> np.ndarray:
        """Fill ``dep`` at the own stages after the current one with carrier i's SSAP (OwnFuture)
        (in place), each row starting with ``r0`` passengers after the current stage; return (rows,)
        the SSAP expected reward of the passengers left at stage ``hi``."""
        P = int(np.count_nonzero(win.own_stage < view.stage))
        r = np.array(r0, dtype=np.int64)
        table = view.thresholds[i]
        left = view.stages_left[i]
        rmax = table.shape[1] - 1
        for m in range(P + 1, win.own_stage.size):
            s = int(win.own_stage[m])
            if not view.valid[i, s]:
                continue
            if not r.any():
                break
            k = k_q[:, m]
            if win.own_adj is not None and self.future is OwnFuture.THESIS:
                k = k + dep[:, :m].astype(np.float32) @ win.own_adj[:m, m]
            allowed, forced = deploy_masks(True, r, left[s])
            act = ssap_deploy(x[:, m] / (1.0 + k), table[left[s], np.minimum(r, rmax)], allowed, forced)
            dep[:, m] = act
            r -= act
        return view.values[i, left[hi], np.minimum(r, rmax)]

    def _teammate(self, problem: Problem, i: int, k: int, S: int, hi: int) -> np.ndarray:
        """(S, N) sampled deployments of teammate k at stages < ``hi`` as carrier i believes them."""
        N = problem.stages
        msg = self._heard[i].get(k)
        out = np.zeros((S, N), dtype=bool)
        if msg is None:
            p, start, r = self._prior[k], 0, int(problem.passengers[k])
        else:
            out[:, list(msg.deployed)] = True
            p, start, r = msg.intent, msg.stage + 1, msg.remaining
        if r <= 0 or start >= hi:
            return out
        draw = self._rngs[i].random((S, hi - start)) < p[None, start:hi]
        draw &= np.cumsum(draw, axis=1) <= r
        out[:, start:hi] = draw
        return out


register_planner("dec_rollout", DecentralizedPlanner, iterations="samples")
