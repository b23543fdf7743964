"""Upper bound on the Bayes-optimal value by information relaxation (Brown, Smith & Sun, OR 2010).

Per sampled trial the planner is allowed to see every value in advance (the hindsight problem) but
pays a penalty for using that future information. With an approximate value function V, carrier c's
penalty after its action at stage t is

    phi_c(t, r', k) = V_c(t + 1, r', k, x_{c, t+1}) - E_x[V_c(t + 1, r', k, x)],

r' its passengers left after stage t and k the deployments already made (at stages <= t, at values
observed by then to be >= a multiple of the prior mean) at points that conflict with its point at stage
t + 1. Both are fixed before x_{c,t+1} is drawn, so every term has mean zero under any
non-anticipative policy; hence E[max over feasible deployment sets of (reward - penalty)] is at least
the optimal expected reward, for *any* V. V_c is a per-carrier SSAP value over the effective reward
b * x / (1 + k) (``Penalty.CONFLICT``: k counted, b the expected share a point keeps from conflicting
deployments at the same or later stages along the conflict-aware base policy, measured on trials of
their own; ``Penalty.SHARE``: k = 0, b the share from all conflicts; ``Penalty.SSAP``: b = 1, k = 0,
conflict-blind). Without conflicts each is the true value function and the bound is exact with zero
variance. The constant term V_c(0, D_c, x_{c,0}) - E[V_c(0, D_c, x)] (mean zero as well) is
subtracted too; it only reduces variance. ``Penalty.AUTO`` picks one on pilot trials of their own. The
inner problem is ``baselines.hindsight_solve``, the hindsight oracle's branch and bound (zero penalty:
the oracle).
"""

from __future__ import annotations

import dataclasses
import enum
import math
import numbers
import time
from dataclasses import dataclass, field

import numpy as np

from marsupial_deploy_ros.experiments.sweep import mean_sem
from marsupial_deploy_ros.planning.conflicts import Conflicts
from marsupial_deploy_ros.planning.errors import PlanningError, brief
from marsupial_deploy_ros.planning.evaluation import (
    check_observations,
    check_seed,
    deployable,
    run_trial,
    sample_trials,
)
from marsupial_deploy_ros.planning.planner import make_planner
from marsupial_deploy_ros.planning.planners.baselines import (
    NODE_BUDGET,
    PathPenalty,
    check_node_budget,
    hindsight_solve,
    oracle_solve,
)
from marsupial_deploy_ros.planning.planners.binned import DEFAULT_BINS
from marsupial_deploy_ros.planning.problem import Problem
from marsupial_deploy_ros.planning.stage_view import stages_left

# Search nodes per reported trial: NODE_BUDGET by default, at most MAX_NODE_BUDGET (the one rule:
# baselines.check_node_budget); never a clock, so the bound does not depend on load.
SHARE_TRIALS = 200  # base-policy trials that estimate each point's expected share b
SHARE_SEED = 1_000_003  # their seed, apart from any reported trials'
PILOT_TRIALS = 8  # trials on which Penalty.AUTO compares the candidates
PILOT_SEED = 1_000_004
PILOT_NODES = 20_000  # search nodes per pilot trial (a node budget: the choice does not depend on load)
CV_TRIALS = 2_000  # trials that estimate the mean of the pilots' control variate (conflict-free oracle)
# The largest penalty scale, either sign. Any finite scale keeps the penalty's mean zero, so every one
# gives a valid bound, but the useful ones are near 1 (1 is exact without conflicts): the bound's
# spread grows with the scale, and at 100 it is already a hundred times the penalty's own, so a larger
# scale is a typo that prints absurd bounds (and, far enough, overflows).
MAX_PENALTY_SCALE = 100.0


def check_penalty_scale(scale: object, field: str = "penalty_scale") -> float:
    """The one rule of a penalty scale (every penalty's, and the CLI's ``--penalty-scale``): a number in
    [-MAX_PENALTY_SCALE, MAX_PENALTY_SCALE], 0 the hindsight oracle; else one PlanningError naming
    `field`. Returns it as a float."""
    if isinstance(scale, bool) or not isinstance(scale, numbers.Real) or not abs(scale) <= MAX_PENALTY_SCALE:
        top = f"{MAX_PENALTY_SCALE:g}"
        raise PlanningError(f"{field}: must be a number in [-{top}, {top}], got {brief(scale)}") from None
    return float(scale)


class Penalty(enum.Enum):
    """The approximate value function the penalty is built from."""

    AUTO = "auto"  # one of the others, chosen on pilot trials of their own (``choose_penalty``)
    CONFLICT = "conflict"  # b * x / (1 + k): k the conflicting deployments made, b later ones' share
    LOSS = "loss"  # CONFLICT minus what the deployment takes from the k it conflicts with (their values)
    SHARE = "share"  # b * x: b the expected share of each point (all its conflicts)
    SSAP = "ssap"  # x: per-carrier SSAP values, conflicts ignored
    NONE = "none"  # no penalty: the plain hindsight oracle
    BINNED = "binned"  # the joint value function of the binned mission's optimum (planners.binned)


COUNT_ABOVE = 1.0  # CONFLICT counts conflicting deployments at values >= this multiple of the prior mean
# AUTO's candidates (kind, count_above), in order of preference
CANDIDATES = (
    (Penalty.CONFLICT, COUNT_ABOVE),
    (Penalty.CONFLICT, 1.5),
    (Penalty.SHARE, 0.0),
    (Penalty.SSAP, 0.0),
    (Penalty.NONE, 0.0),
)


# -- the penalty -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class BaseStats:
    """What the conflict-aware base policy (``ssap_conflict``) does, on trials of its own."""

    share: np.ndarray  # (C, N) mean of 1 / (1 + k), k the point's conflicting deployments
    share_later: np.ndarray  # (C, N) the same, k counting deployments at the same or later stages
    # (C, N) where the point is deployed, the mean of 1 / ((1 + k) (2 + k)): the part of its value one
    # more conflicting deployment takes (1/2 where the base policy never deploys there)
    loss: np.ndarray | None = None

    @classmethod
    def of(cls, problem: Problem, trials: int = SHARE_TRIALS, seed: int = SHARE_SEED) -> BaseStats:
        C, N = len(problem.carriers), problem.stages
        adj = np.asarray(problem.conflicts.adjacency, dtype=bool)
        stage = np.tile(np.arange(N), C)
        later = adj & (stage[None, :] >= stage[:, None])
        share, share_later = np.zeros(C * N), np.zeros(C * N)
        loss, deployed = np.zeros(C * N), np.zeros(C * N)
        planner = make_planner("ssap_conflict")
        for obs in sample_trials(problem, trials, seed):
            flat = run_trial(problem, planner, obs).deployments.reshape(-1)
            k = adj[:, flat].sum(axis=1)
            share += 1.0 / (1.0 + k)
            share_later += 1.0 / (1.0 + later[:, flat].sum(axis=1))
            loss += np.where(flat, 1.0 / ((1.0 + k) * (2.0 + k)), 0.0)
            deployed += flat
        loss = np.divide(loss, deployed, out=np.full(C * N, 0.5), where=deployed > 0)
        return cls((share / trials).reshape(C, N), (share_later / trials).reshape(C, N), loss.reshape(C, N))


def _stage_value(x: float, a: float, nxt: np.ndarray, n: int, offset: float = 0.0) -> np.ndarray:
    """V(r, x) for r = 0..D at a stage with gain a * x - offset, continuation nxt (D + 1,), n stages left."""
    out = np.zeros(nxt.size)
    g = a * x - offset
    for r in range(1, nxt.size):
        if r > n:
            out[r] = -math.inf  # more passengers than valid stages: unreachable
        elif r == n:
            out[r] = g + nxt[r - 1]
        else:
            out[r] = max(g + nxt[r - 1], nxt[r])
    return out


def _expected_stage_value(prior, a: float, nxt: np.ndarray, n: int, offset: float = 0.0) -> np.ndarray:
    """E_x[V(r, x)] for r = 0..D (``_stage_value`` with x drawn from ``prior``, a >= 0)."""
    out = np.zeros(nxt.size)
    mean = float(prior.mean())
    for r in range(1, nxt.size):
        if r > n:
            out[r] = -math.inf
        elif r == n:
            out[r] = a * mean - offset + nxt[r - 1]
        elif a <= 0:
            out[r] = max(nxt[r - 1] - offset, nxt[r])
        else:  # E[max(a X + A, B)] = B + a (E[max(X, z)] - z), z = (B - A) / a, A = nxt[r - 1] - offset
            z = (nxt[r] - nxt[r - 1] + offset) / a
            out[r] = nxt[r] + a * (float(prior.expect_clip(z, math.inf)) - z)
    return out


@dataclass(frozen=True)
class ValuePenalty:
    """Per-carrier value tables over the effective reward share * x / (1 + k) (module docstring).

    ``values[c][t, r]``: E[V_c] at the start of stage t with r passengers left (k = 0); ``counted``
    (``Penalty.CONFLICT``): per (c, t) the flat indices of the points at stages <= t that conflict with
    (c, t + 1), whose deployments are its k."""

    problem: Problem
    kind: Penalty
    share: np.ndarray  # (C, N)
    values: tuple[np.ndarray, ...]  # per carrier (N + 1, D_c + 1)
    counted: tuple[tuple[tuple[int, ...], ...], ...] = ()
    count_above: float = 0.0  # count only points whose value is >= this multiple of their prior's mean
    loss: np.ndarray | None = None  # LOSS: (C, N) the base policy's ``BaseStats.loss``

    @classmethod
    def for_problem(
        cls,
        problem: Problem,
        kind: Penalty | str = Penalty.CONFLICT,
        count_above: float = COUNT_ABOVE,
        stats: BaseStats | None = None,
    ) -> ValuePenalty:
        """The penalty of ``kind``; CONFLICT counts deployments at values >= ``count_above`` times the
        point's prior mean (0: all; a value is observed by then, so the count stays non-anticipative,
        and the rarely deployed low values, left out, keep the search small). ``stats``: the base
        policy's, when already measured for this problem."""
        if not all(h.known for h in problem.horizons):
            raise PlanningError("hazard: the bound needs the known horizon (a random one is not modelled)")
        if any(hasattr(p, "sample_world") for row in problem.priors for p in row):
            raise PlanningError(
                "priors: the bound needs fixed priors, not uncertain (learning) ones"
            ) from None
        C, N = len(problem.carriers), problem.stages
        kind = Penalty(kind)
        adj = np.asarray(problem.conflicts.adjacency, dtype=bool)
        share = np.ones((C, N))
        loss = None
        if kind in (Penalty.SHARE, Penalty.CONFLICT, Penalty.LOSS) and adj.any():
            stats = stats or BaseStats.of(problem)
            share = stats.share if kind is Penalty.SHARE else stats.share_later
            if kind is Penalty.LOSS:
                loss = stats.loss if stats.loss is not None else np.full((C, N), 0.5)
        valid = np.asarray(problem.valid, dtype=bool)
        n_left = stages_left(valid)
        tables = []
        for c in range(C):
            w = np.zeros((N + 1, int(problem.passengers[c]) + 1))
            if kind is not Penalty.NONE:
                for t in range(N - 1, -1, -1):
                    w[t] = w[t + 1]
                    if valid[c, t]:
                        prior = problem.priors[c][t]
                        w[t] = _expected_stage_value(prior, share[c, t], w[t + 1], int(n_left[c, t]))
            tables.append(w)
        counted: tuple = ()
        if kind in (Penalty.CONFLICT, Penalty.LOSS) and adj.any():
            stage = np.tile(np.arange(N), C)
            counted = tuple(
                tuple(
                    tuple(int(q) for q in np.flatnonzero(adj[c * N + t + 1] & (stage <= t)))
                    if t + 1 < N
                    else ()
                    for t in range(N)
                )
                for c in range(C)
            )
        return cls(problem, kind, share, tuple(tables), counted, float(count_above), loss)

    @property
    def label(self) -> str:
        """'conflict' (counting values >= COUNT_ABOVE x the prior mean), 'conflict@1.5', 'share', ..."""
        if self.kind in (Penalty.CONFLICT, Penalty.LOSS) and self.counted and self.count_above != COUNT_ABOVE:
            return f"{self.kind.value}@{self.count_above:g}"
        return self.kind.value

    def path_penalty(self, observations: np.ndarray, scale: float = 1.0) -> tuple[PathPenalty, float]:
        """(penalty of one trial's hindsight problem, constant): scale * phi, scale * the stage-0 term;
        phi[c, t, r', k] = V_c(t + 1, r', k, x) - E V_c(t + 1, r', k, .)."""
        prob = self.problem
        obs = np.asarray(observations, dtype=float)
        C, N = obs.shape
        counted = self.counted
        flat = obs.reshape(-1)
        if counted and self.count_above > 0:  # x_q of a counted q is observed by stage t: F_t-measurable
            means = np.array([[float(pr.mean()) for pr in row] for row in prob.priors]).reshape(-1)
            keep = np.nan_to_num(flat, nan=-np.inf) >= self.count_above * means
            counted = tuple(tuple(tuple(q for q in pts if keep[q]) for pts in row) for row in counted)
        kmax = max((len(p) for row in counted for p in row), default=0)
        phi = np.zeros((C, N, int(max(prob.passengers, default=0)) + 1, kmax + 1))
        if self.kind is Penalty.NONE:
            return PathPenalty(phi), 0.0
        valid = deployable(prob, obs)
        n_left = stages_left(np.asarray(prob.valid, dtype=bool))
        constant = 0.0
        for c in range(C):
            w = self.values[c]
            d = w.shape[1] - 1
            for t in range(-1, N - 1):
                s = t + 1
                if not valid[c, s]:
                    continue  # nothing observed: V is its mean, the term is 0
                n = int(n_left[c, s])
                ks = len(counted[c][t]) + 1 if counted and t >= 0 else 1
                # LOSS: each of the k takes the mean of what one more conflict takes from the counted
                # points (their observed values: F_t-measurable)
                each = 0.0
                if self.loss is not None and ks > 1:
                    pts = list(counted[c][t])
                    each = float(np.mean(flat[pts] * self.loss.reshape(-1)[pts]))
                for k in range(ks):
                    share = self.share[c, s] / (1.0 + k)
                    off = k * each
                    v = _stage_value(obs[c, s], share, w[s + 1], n, off)
                    mean = (
                        w[s] if k == 0 else _expected_stage_value(prob.priors[c][s], share, w[s + 1], n, off)
                    )
                    with np.errstate(invalid="ignore"):
                        diff = np.where(np.isfinite(v) & np.isfinite(mean), v - mean, 0.0)
                    if t < 0:
                        constant += float(diff[d])
                    else:
                        phi[c, t, : d + 1, k] = diff
        return PathPenalty(scale * phi, counted), scale * constant


@dataclass(frozen=True)
class MixedPenalty:
    """sum_i w_i * penalty_i: any weights keep the mean zero (each term has it), so every mix is a
    valid penalty, the one of the approximate value function sum_i w_i V_i. The bound is convex in
    the weights, so a mix can be tighter than each part. At most one part counts conflicts (k)."""

    parts: tuple[tuple[ValuePenalty, float], ...]

    def __post_init__(self) -> None:
        if not self.parts or len({id(p.problem) for p, _ in self.parts}) != 1:
            raise PlanningError("penalty: a mix needs parts of one problem") from None
        if sum(1 for p, _ in self.parts if p.counted) > 1:
            raise PlanningError("penalty: at most one part of a mix may count conflicts") from None

    @property
    def problem(self) -> Problem:
        return self.parts[0][0].problem

    @property
    def label(self) -> str:
        """'mix(conflict 0.75, share 0.25)': the parts with nonzero weight ('none' if there is none)."""
        used = [f"{p.label} {w:g}" for p, w in self.parts if w != 0]
        return f"mix({', '.join(used)})" if used else Penalty.NONE.value

    def path_penalty(self, observations: np.ndarray, scale: float = 1.0) -> tuple[PathPenalty, float]:
        """The weighted sum of the parts' path penalties (the k axis broadcast over the parts without)."""
        paths = [p.path_penalty(observations, scale * w) for p, w in self.parts]
        kmax = max(path.phi.shape[3] for path, _ in paths)
        phi = np.zeros((*paths[0][0].phi.shape[:3], kmax))
        counted: tuple = ()
        constant = 0.0
        for path, c in paths:
            phi = phi + path.phi  # a part without counts has a k axis of length 1
            constant += c
            counted = counted or path.counted
        return PathPenalty(phi, counted), constant


@dataclass(frozen=True)
class BinnedPenalty:
    """The penalty from the Bayes optimum of the mission with each prior cut into ``bins`` bins
    (``planners.binned``): a value function of the whole team's state, not one per carrier. Its inner
    problem is a dynamic program over the binned solver's states, solved exactly on every trial."""

    problem: Problem
    bins: int = DEFAULT_BINS
    counted: tuple = ()

    @property
    def label(self) -> str:
        return f"{Penalty.BINNED.value}@{self.bins}"

    def mission(self):
        from marsupial_deploy_ros.planning.planners.binned import binned_mission

        return binned_mission(self.problem, self.bins)

    @staticmethod
    def check_scale(scale: float) -> None:
        """Refuse (one line) any scale but 1: the dynamic program charges the penalty as it is."""
        if check_penalty_scale(scale) != 1.0:
            raise PlanningError("penalty_scale: the binned penalty is used at scale 1 only") from None

    def trial_value(self, observations: np.ndarray, scale: float = 1.0) -> float:
        """The best penalised reward of one trial (``scale`` must be 1: ``check_scale``)."""
        from marsupial_deploy_ros.planning.planners.binned import binned_hindsight

        self.check_scale(scale)
        return binned_hindsight(self.mission(), observations)

    def path_charge(self, observations: np.ndarray, deployments: np.ndarray) -> float:
        """The penalty a deployment set pays on one trial (first stage's term included)."""
        from marsupial_deploy_ros.planning.planners.binned import binned_path_penalty

        return binned_path_penalty(self.mission(), observations, deployments)


# -- the bound over trials --------------------------------------------------------------------------
@dataclass
class BoundResult:
    upper_bound: float  # mean over trials of the penalised hindsight value
    sem: float
    oracle: float  # mean of the plain hindsight oracle (zero penalty) on the same trials
    oracle_sem: float
    trials: int
    exact_trials: int  # inner problems solved to optimality (others use their valid node bound)
    values: list[float]
    oracle_values: list[float]
    seconds: float
    scale: float = 1.0
    penalty: str = Penalty.CONFLICT.value  # the penalty's label (``ValuePenalty.label``)
    pilot: dict[str, float] = field(default_factory=dict)  # AUTO: each candidate's pilot bound
    pilot_se: dict[str, float] = field(default_factory=dict)  # AUTO: the standard error of each
    value_penalty: ValuePenalty | MixedPenalty | BinnedPenalty | None = field(
        default=None, repr=False, compare=False
    )

    def as_dict(self) -> dict:
        return {
            "upper_bound": self.upper_bound,
            "sem": self.sem,
            "ci95": [self.upper_bound - 1.96 * self.sem, self.upper_bound + 1.96 * self.sem],
            "oracle": self.oracle,
            "oracle_sem": self.oracle_sem,
            "trials": self.trials,
            "exact_trials": self.exact_trials,
            "penalty": self.penalty,
            "penalty_scale": self.scale,
            "pilot": dict(self.pilot),
            "pilot_se": dict(self.pilot_se),
            "seconds": self.seconds,
        }


def controlled_reward(
    penalty: ValuePenalty | MixedPenalty | BinnedPenalty,
    observations: np.ndarray,
    deployments: np.ndarray,
    reward: float,
    scale: float = 1.0,
) -> float:
    """A non-anticipative planner's reward on one trial minus the penalty its own path pays.

    Every penalty term has mean zero along any real planner, so this has the planner's expected
    reward as its mean; where V is close to the value function it cancels most of the trial's luck
    (without conflicts, and for an optimal planner, it is the optimum on every trial). A control
    variate for a planner's fraction of the bound, paired with the bound's trials."""
    prob = penalty.problem
    scale = check_penalty_scale(scale)
    obs = check_observations(prob, observations)
    if isinstance(penalty, BinnedPenalty):
        return float(reward) - scale * penalty.path_charge(obs, np.asarray(deployments, dtype=bool))
    path, constant = penalty.path_penalty(obs, scale)
    return float(reward) - path.charge(np.asarray(deployments, dtype=bool), prob.passengers) - constant


def _solve(problem: Problem, obs: np.ndarray, pen: ValuePenalty | MixedPenalty, scale: float, **budget):
    path, constant = pen.path_penalty(obs, scale)
    res = hindsight_solve(problem, obs, path, **budget)
    return res.value - constant, res


def trial_bound(problem: Problem, observations: np.ndarray, penalty: ValuePenalty | None, **budget) -> float:
    """Penalised hindsight value of one trial (``penalty`` None: the hindsight oracle's reward)."""
    obs = check_observations(problem, observations)
    if penalty is None:
        return float(hindsight_solve(problem, obs, **budget).reward)
    return _solve(problem, obs, penalty, 1.0, **budget)[0]


def pilot_estimate(
    values: np.ndarray, control: np.ndarray, control_mean: float, control_mean_se: float = 0.0
) -> tuple[float, float]:
    """(estimate, standard error) of the mean of ``values`` (one per pilot trial) with the control
    variate ``control`` (paired with them), whose mean is ``control_mean`` (itself estimated with
    standard error ``control_mean_se``).

    The estimate is the least-squares line of the values on the control, read at the control's mean:
    mean(values) - beta (mean(control) - control_mean). Its variance is the line's there,
    s^2 (1/n + (control_mean - mean(control))^2 / Sxx) with s^2 the residual variance on n - 2
    degrees of freedom, plus beta^2 control_mean_se^2. Without spread in the control (or with fewer
    than 3 pilots): the plain mean and its standard error."""
    v = np.asarray(values, dtype=float)
    y = np.asarray(control, dtype=float)
    n = v.size
    sxx = float(np.sum((y - y.mean()) ** 2))
    if n < 3 or sxx <= 0:
        return float(v.mean()), float(np.std(v, ddof=1) / math.sqrt(n)) if n > 1 else 0.0
    beta = float(np.sum((v - v.mean()) * (y - y.mean()))) / sxx
    gap = float(control_mean) - float(y.mean())
    residual = v - v.mean() - beta * (y - y.mean())
    s2 = float(residual @ residual) / (n - 2)
    var = s2 * (1.0 / n + gap * gap / sxx) + beta * beta * float(control_mean_se) ** 2
    return float(v.mean() + beta * gap), math.sqrt(var)


def pick_candidate(
    values: dict[str, np.ndarray], control: np.ndarray, control_mean: float, control_mean_se: float = 0.0
) -> tuple[str, dict[str, float], dict[str, float]]:
    """The candidate chosen from their pilot values (label -> one value per pilot, in order of
    preference), with each one's pilot bound and its standard error (``pilot_estimate``).

    Down the list, a candidate replaces the current choice when it is better on the pilots: lower by
    more than one standard error of the paired difference (their values' difference, trial by trial,
    with the same control variate), or lower in both its pilot bound and its standard error (better
    and more precise). A noisier candidate has to lead by more than the noise of the comparison, so
    a few lucky pilots do not make it win."""
    y = np.asarray(control, dtype=float)
    means: dict[str, float] = {}
    errors: dict[str, float] = {}
    for label, v in values.items():
        means[label], errors[label] = pilot_estimate(v, y, control_mean, control_mean_se)
    labels = list(values)
    choice = labels[0]
    for label in labels[1:]:
        diff = np.asarray(values[label], dtype=float) - np.asarray(values[choice], dtype=float)
        lead, lead_se = pilot_estimate(diff, y, control_mean, control_mean_se)
        precise = means[label] < means[choice] and errors[label] < errors[choice]
        if lead < -lead_se or precise:
            choice = label
    return choice, means, errors


def choose_penalty(
    problem: Problem, scale: float = 1.0, *, node_budget: int = NODE_BUDGET, avoid_seed: int | None = None
) -> tuple[ValuePenalty, dict[str, float], dict[str, float]]:
    """The candidate penalty (``CANDIDATES``, the plain oracle among them) that ``pick_candidate``
    chooses on ``PILOT_TRIALS`` pilot trials.

    A candidate's pilot bound is its mean over the pilots with a control variate (``pilot_estimate``):
    minus beta times the pilots' mean excess of the conflict-free hindsight oracle (each carrier's best
    values) over that oracle's mean on ``CV_TRIALS`` other trials, beta fitted on the pilots. It
    removes most of the trials' luck; its standard error is what is left. The plain oracle's values
    carry every conflict's luck, so it must lead by more than that noise. The pilot and
    control-variate trials have seeds of their own (not ``avoid_seed``, the reported trials'), so the
    choice is independent of the reported trials and their bound stays valid whichever wins. Pilot
    searches stop after ``PILOT_NODES`` nodes each and never on the clock (the choice does not depend
    on the machine's load): a penalty whose search does not finish loses by its looser bound. Returns
    the choice and each candidate's pilot bound and its standard error."""
    scale = check_penalty_scale(scale)
    node_budget = check_node_budget(node_budget)
    seeds = [s for s in (PILOT_SEED, PILOT_SEED + 1, PILOT_SEED + 2) if s != avoid_seed]
    pilot = sample_trials(problem, PILOT_TRIALS, seeds[0])
    C, N = len(problem.carriers), problem.stages
    free = dataclasses.replace(problem, conflicts=Conflicts.none(C, N))
    y = np.array([oracle_solve(free, o).reward for o in pilot])
    y_cv = np.array([oracle_solve(free, o).reward for o in sample_trials(problem, CV_TRIALS, seeds[1])])
    y_mean, y_mean_se = mean_sem(y_cv)
    adj = np.asarray(problem.conflicts.adjacency, dtype=bool)
    stats = BaseStats.of(problem) if adj.any() else None
    budget = {"node_budget": min(node_budget, PILOT_NODES), "time_budget": math.inf}
    penalties = {}
    values = {}
    for kind, above in CANDIDATES:
        pen = ValuePenalty.for_problem(problem, kind, above, stats)
        penalties[pen.label] = pen
        values[pen.label] = np.array([_solve(problem, o, pen, scale, **budget)[0] for o in pilot])
    choice, means, errors = pick_candidate(values, y, y_mean, y_mean_se)
    return penalties[choice], means, errors


def upper_bound(
    problem: Problem,
    trials: list[np.ndarray] | int = 100,
    seed: int = 0,
    *,
    node_budget: int = NODE_BUDGET,
    scale: float = 1.0,
    penalty: Penalty | str = Penalty.AUTO,
    bins: int = DEFAULT_BINS,
) -> BoundResult:
    """The information-relaxation upper bound and the plain oracle on the same trials.

    Every search (pilot or reported) stops after its node budget only, never on the clock, so the
    same trials give the same bound on any machine at any load. ``penalty`` AUTO picks the candidate
    on pilot trials (``choose_penalty``); BINNED (never chosen by AUTO: its solve can take minutes) uses
    ``BinnedPenalty(problem, bins)``. ``scale`` multiplies the penalty: any scale keeps its mean
    zero, so every scale gives a valid bound; choose it on other trials than the ones reported, or
    the choice itself biases the bound down."""
    check_seed(seed)
    scale = check_penalty_scale(scale)
    node_budget = check_node_budget(node_budget)
    try:
        kind = Penalty(penalty)
    except ValueError:
        choices = ", ".join(p.value for p in Penalty)
        raise PlanningError(f"penalty: must be one of {choices}, got {brief(penalty)}") from None
    if isinstance(trials, int):
        if trials < 1:
            raise PlanningError(f"trials: must be >= 1, got {brief(trials)}") from None
        trials = sample_trials(problem, trials, seed)
    if not trials:
        raise PlanningError("trials: need at least one trial") from None
    trials = [check_observations(problem, obs) for obs in trials]
    start = time.perf_counter()
    pilot: dict[str, float] = {}
    pilot_se: dict[str, float] = {}
    pen: ValuePenalty | BinnedPenalty
    if kind is Penalty.AUTO:
        pen, pilot, pilot_se = choose_penalty(problem, scale, node_budget=node_budget, avoid_seed=seed)
    elif kind is Penalty.BINNED:
        pen = BinnedPenalty(problem, bins)
        pen.check_scale(scale)  # before the binned mission is solved (minutes on a large one)
        pen.mission()  # refuses (one line) what the binned solver cannot take, before any trial
    else:
        pen = ValuePenalty.for_problem(problem, kind)
    budget = {"node_budget": node_budget, "time_budget": math.inf}
    values, oracle_values, exact = [], [], 0
    for obs in trials:
        if isinstance(pen, BinnedPenalty):
            values.append(pen.trial_value(obs, scale))
            exact += 1  # a dynamic program: always solved to the end
        else:
            value, res = _solve(problem, obs, pen, scale, **budget)
            values.append(value)
            exact += int(res.exact)
        oracle_values.append(float(hindsight_solve(problem, obs, **budget).reward))
    ub, sem = mean_sem(values)
    om, osem = mean_sem(oracle_values)
    return BoundResult(
        float(ub),
        float(sem),
        float(om),
        float(osem),
        len(values),
        exact,
        values,
        oracle_values,
        time.perf_counter() - start,
        float(scale),
        pen.label,
        pilot,
        pilot_se,
        pen,
    )
