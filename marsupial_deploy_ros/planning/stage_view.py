"""One view of a stage: who may and who must deploy, the SSAP thresholds in force, the joint actions.

Every planner, the stepping function (``evaluation.decide_stage``) and the mission coordinator read
these rules from here, so a rule is written once:

- stages left: ``n[c, s]`` = carrier c's valid stages >= s (the current one included);
- allowed: valid now and a passenger left; forced: allowed and ``r >= n`` (every valid stage left
  must deploy);
- the SSAP test: an allowed carrier deploys iff it is forced or its value beats the threshold;
- joint actions: the free carriers (allowed, not forced) in binary order, carrier ``free[0]`` the
  lowest bit, the others as the base action says (or by size, the exact solvers' tie-break order);
- threshold tables ``[C, N + 1, R + 1]`` from one cache per problem (``ThresholdTables``).

Threshold tables follow the actual validity schedule: with n valid stages left, row n uses the prior
of the stage being decided, so a carrier whose priors differ by stage (non-stationary) has the table
of the priors at its valid stages >= the current stage, in stage order. That table is exact for every
later stage of the same schedule too (row n always names the stage with n valid stages left), which
is why one table per (schedule, stage) serves a whole rollout. A carrier with one prior for all its
stages has one table, whatever the schedule: row n depends on n only.

A learning planner (planning.learning) plans with the posterior predictive of an uncertain prior given
the values seen so far: the view carries those priors (``StageView.priors``) and the tables are those
of the posterior, cached by its state; carriers learning Poisson-Gamma priors from their own values
read the warmed-up tables by the posterior's sufficient statistics (count, sum) at a decision. A
random horizon (planning.horizon) adds its survival factors to the recurrence.
"""

from __future__ import annotations

import math
from collections.abc import Generator, Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from marsupial_deploy_ros.planning.errors import PlanningError
from marsupial_deploy_ros.planning.ssap import Thresholds, batch_thresholds, compute_thresholds

if TYPE_CHECKING:
    from marsupial_deploy_ros.planning.learning import PosteriorCache
    from marsupial_deploy_ros.planning.priors import Prior
    from marsupial_deploy_ros.planning.problem import Problem, StageState

# enumerate_actions refuses to list more than this many joint actions.
MAX_JOINT_ACTIONS = 1 << 20
# Entries kept by each memo of ThresholdTables before it starts afresh.
_MEMO_LIMIT = 1024
# Posterior tables kept, and the table cells one warm-up of a Poisson-Gamma prior may compute.
_POSTERIOR_LIMIT = 65_536
WARM_CELLS = 1_000_000


def stages_left(valid: np.ndarray) -> np.ndarray:
    """(C, N + 1) int64: ``[c, s]`` = carrier c's valid stages >= s; column N is 0."""
    v = np.asarray(valid, dtype=bool)
    out = np.zeros((v.shape[0], v.shape[1] + 1), dtype=np.int64)
    out[:, :-1] = np.cumsum(v[:, ::-1], axis=1)[:, ::-1]
    return out


def deploy_masks(
    valid_now: np.ndarray, passengers: np.ndarray, left: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(allowed, forced), broadcast over the inputs: valid now with a passenger left; and r >= n.

    ``passengers`` = r, passengers left; ``left`` = n, valid stages left (the current one included).
    """
    allowed = valid_now & (passengers > 0)
    return allowed, allowed & (passengers >= left)


def _entry(table: np.ndarray, values: np.ndarray, nc: int, rc: int) -> tuple[float, float]:
    """(threshold, value) of a carrier with nc valid stages and rc passengers left, from its tables
    (rows n, columns r): (inf, 0.0) when none of its rows or columns holds them."""
    if 0 < nc < table.shape[0] and rc < table.shape[1]:
        return table.item(nc, rc), values.item(nc, rc)
    return math.inf, 0.0


def ssap_deploy(x: np.ndarray, threshold: np.ndarray, allowed: np.ndarray, forced: np.ndarray) -> np.ndarray:
    """The SSAP test (thesis Alg. 1): an allowed carrier deploys iff forced or x > threshold (NaN x never)."""
    return allowed & (forced | (x > threshold))


def enumerate_actions(
    base: np.ndarray,
    free: np.ndarray,
    limit: int | None = None,
    stage: int | None = None,
    *,
    by_size: bool = False,
) -> np.ndarray:
    """(2^F, C) bool: ``base`` (C,) with the F ``free`` carriers set to every bit pattern.

    Row k sets carrier ``free[i]`` to bit i of k, so row 0 leaves every free carrier idle. More than
    ``limit`` (default MAX_JOINT_ACTIONS) rows is refused (``stage`` only names where in the message).
    ``by_size``: the same rows by how many free carriers deploy, then lexicographically by which
    (``itertools.combinations`` over ``free``: {}, {f0}, {f1}, ..., {f0, f1}, {f0, f2}, ...). It is the
    exact solvers' tie-break rule: they play the first of the joint actions with the best value, so
    of equally good ones the one deploying the fewest passengers, then the lowest carriers.
    """
    limit = MAX_JOINT_ACTIONS if limit is None else limit
    count = 1 << int(free.size)
    if count > limit:
        where = "" if stage is None else f" at stage {stage}"
        raise PlanningError(
            f"carriers: {free.size} carriers free to deploy{where} give {count} joint actions (limit {limit})"
        ) from None
    acts = np.repeat(np.asarray(base, dtype=bool)[None, :], count, axis=0)
    if free.size:
        acts[:, free] = ((np.arange(count)[:, None] >> np.arange(free.size)[None, :]) & 1).astype(bool)
        if by_size:
            # lexsort: the last key first; a deploying free[0] (False under ~) sorts before an idle one
            keys = [~acts[:, c] for c in free[::-1]] + [acts[:, free].sum(axis=1)]
            acts = acts[np.lexsort(keys)]
    return acts


class ThresholdTables:
    """The threshold cache of one problem: SSAP tables by prior sequence, and the ``[C, N + 1, R + 1]``
    arrays of a (schedule, stage).

    ``Problem.tables`` holds one per problem; the priors are the problem's, so their ids are stable
    keys for its lifetime. A sequence of one prior object is computed once for the problem's N stages
    and sliced: its rows n <= len are those of the shorter table.
    """

    def __init__(self, problem: Problem) -> None:
        self.problem = problem
        self._by_priors: dict[tuple, Thresholds] = {}
        self._arrays: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        # posterior priors keyed by id above: held while their entries live, so an id is never reused
        self._keep: list = []
        # posterior tables by (posterior state, passengers, survival): rows 0..n computed so far
        self._posterior: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        self._warmed: dict[tuple, object] = {}  # (id(prior), passengers, survival) -> prior, warmed up
        # tables of the posteriors prepared for the next decision: key as _posterior -> (posterior, table)
        self._prepared: dict[tuple, tuple[object, tuple[np.ndarray, np.ndarray]]] = {}
        # the same by carrier and value: (stage, values before it as bytes, per carrier (value ->
        # table, its table without a value)); None when some carrier is not prepared
        self._ready: tuple[int, bytes, list] | None = None
        # warmed-up tables of a Poisson-Gamma prior learnt by one carrier under a known horizon:
        # (id(prior), passengers) -> [count] -> (tables, values) (sums, rows, R + 1), None = not warmed
        self._by_count: dict[tuple, list] = {}
        self._uniform = tuple(
            all(p is row[0] for p in row) for row in problem.priors
        )  # carrier c has one prior for every stage
        self._known = tuple(h.known for h in problem.horizons)
        self._passengers = tuple(int(r) for r in problem.passengers)
        # per carrier, its key of _by_count (None: a random horizon, never there)
        self._tags = tuple(
            (id(row[0]), r) if known else None
            for row, r, known in zip(problem.priors, self._passengers, self._known, strict=True)
        )

    @cached_property
    def posteriors(self) -> PosteriorCache:
        """The problem's learning planners' posterior predictives by state (``learning.PosteriorCache``)."""
        from marsupial_deploy_ros.planning.learning import PosteriorCache

        return PosteriorCache(self.problem)

    def for_priors(
        self, priors: Sequence[Prior], passengers: int, survival: float | tuple | None = None
    ) -> Thresholds:
        """Thresholds for ``passengers`` over the stages whose priors are ``priors``, in stage order;
        ``survival``: a random horizon's factor (one number: rows depend on n only) or one per stage."""
        seq = tuple(priors)
        n = len(seq)
        if n and all(p is seq[0] for p in seq) and not isinstance(survival, tuple):
            key: tuple = ("one", id(seq[0]), passengers, n, survival)
            th = self._by_priors.get(key)
            if th is None:
                stages = self.problem.stages
                full = self._by_priors.get(("one", id(seq[0]), passengers, stages, survival))
                if full is None:
                    full = self._store(
                        ("one", id(seq[0]), passengers, stages, survival),
                        compute_thresholds(seq[0], stages, passengers, survival=survival),
                    )
                    self._keep.append(seq[0])
                th = (
                    full
                    if n == stages
                    else self._store(key, Thresholds(full.table[: n + 1], full.values[: n + 1]))
                )
            return th
        key = ("seq", tuple(id(p) for p in seq), passengers, survival)
        th = self._by_priors.get(key)
        if th is None:
            th = self._store(key, compute_thresholds(list(seq), n, passengers, survival=survival))
            self._keep.extend(seq)
        return th

    def carrier(self, c: int, valid: np.ndarray, stage: int, prior: Prior | None = None) -> Thresholds:
        """Carrier c's thresholds over its valid stages >= ``stage`` of the schedule ``valid`` (C, N);
        ``prior`` (a posterior predictive) replaces the carrier's prior at every one of them."""
        priors = self.problem.priors[c]
        idx = [j for j in range(stage, self.problem.stages) if valid[c, j]]
        seq = [prior if prior is not None else priors[j] for j in idx]
        return self.for_priors(seq, int(self.problem.passengers[c]), self._survival(c, valid, stage, idx))

    def _survival(self, c: int, valid: np.ndarray, stage: int, idx: list[int]) -> float | tuple | None:
        """The random horizon's survival factors for carrier c's valid stages ``idx`` (>= ``stage``)."""
        horizon = self.problem.horizons[c]
        if horizon.known:
            return None
        if len(horizon.hazards) == 1 and bool(np.all(valid[c, stage:])):
            return 1.0 - horizon.hazards[0]  # rows depend on n only
        rest = np.zeros(self.problem.stages, dtype=bool)
        rest[idx] = True
        return tuple(float(v) for v in horizon.survival(rest)) if idx else None

    def arrays(self, valid: np.ndarray, stage: int, priors: Sequence = ()) -> tuple[np.ndarray, np.ndarray]:
        """(thresholds, values), each (C, N + 1, R + 1) read-only, for deciding at ``stage`` or later.

        ``[c, n, r]`` = the carrier's table at n valid stages left and r passengers, R = the largest
        payload. Row 0 (no valid stage left) and the columns beyond a carrier's payload hold +inf
        thresholds and 0 values; so do the rows beyond its valid stages left, except for a carrier with
        one prior object for every stage under a known horizon and no posterior, whose rows n = 1..N
        are all its prior's (row n depends on n only). ``priors`` (per carrier, None = its own) are a
        learning planner's posterior predictives.
        """
        problem = self.problem
        C, N = problem.n_carriers, problem.stages
        valid = np.asarray(valid, dtype=bool)
        priors = tuple(priors) or (None,) * C
        plain = all(self._uniform) and not problem.has_hazard and all(p is None for p in priors)
        key = ("all",) if plain else (valid.tobytes(), stage, tuple(id(p) for p in priors))
        hit = self._arrays.get(key)
        if hit is not None:
            return hit
        rmax = int(np.max(problem.passengers)) if C else 0
        table = np.full((C, N + 1, rmax + 1), np.inf)
        values = np.zeros((C, N + 1, rmax + 1))
        for c, (th_table, th_values) in enumerate(
            self._carrier_tables(valid, stage, priors, plain, cut=True)
        ):
            rows, cols = th_table.shape
            table[c, 1:rows, :cols] = th_table[1:]
            values[c, 1:rows, :cols] = th_values[1:]
        table.setflags(write=False)
        values.setflags(write=False)
        if len(self._arrays) >= _MEMO_LIMIT:
            self._arrays.clear()
        self._arrays[key] = (table, values)
        if plain is False:
            self._keep.extend(p for p in priors if p is not None)
        return table, values

    def entries(
        self, valid: np.ndarray, stage: int, priors: Sequence, n: np.ndarray, r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(thresholds, values) (C,) at ``[c, n[c], r[c]]`` of ``arrays(valid, stage, priors)``, without
        assembling the whole arrays (a decision that needs the current stage only)."""
        C = self.problem.n_carriers
        priors = tuple(priors) or (None,) * C
        th = [math.inf] * C
        val = [0.0] * C
        n_left, r_left = n.tolist(), r.tolist()
        tables = self._posterior_tables(valid, stage, priors, n_left)
        if len(tables) < C:
            tables = dict(enumerate(self._carrier_tables(valid, stage, priors, False, n)))
        for c, (table, values) in tables.items():
            th[c], val[c] = _entry(table, values, n_left[c], r_left[c])
        return np.array(th, dtype=np.float64), np.array(val, dtype=np.float64)

    def warmed_entries(
        self, state: StageState, n: np.ndarray, r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """``entries`` for a state whose carriers each learn a Poisson-Gamma prior from their own values
        under a known horizon, read from the warmed-up tables by each posterior's statistics (count,
        sum) without forming the posteriors; None when some carrier's table was not warmed up (or the
        state is not of that kind): then the caller looks the tables up by posterior."""
        stats = self.posteriors.stats(state) if self._by_count else None
        if stats is None:
            return None
        th: list[float] = []
        val: list[float] = []
        for tag, total, count, nc, rc in zip(self._tags, *stats, n.tolist(), r.tolist(), strict=True):
            by_count = self._by_count.get(tag)
            if by_count is None or count >= len(by_count) or by_count[count] is None:
                return None
            table, values = by_count[count]
            i = int(total)
            if i >= table.shape[0] or nc >= table.shape[1]:
                return None
            th_c, val_c = _entry(table[i], values[i], nc, rc)
            th.append(th_c)
            val.append(val_c)
        return np.array(th, dtype=np.float64), np.array(val, dtype=np.float64)

    def _carrier_tables(
        self,
        valid: np.ndarray,
        stage: int,
        priors: tuple,
        plain: bool,
        left: np.ndarray | None = None,
        cut: bool = False,
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per carrier, its (table, values) for deciding at ``stage`` or later (the source of ``arrays``);
        ``left`` (C,): the valid stages >= ``stage`` when the caller has them. A posterior's cached
        table may hold rows beyond them; ``cut`` drops those."""
        problem = self.problem
        N = problem.stages
        batch = {}
        if not plain and any(p is not None for p in priors):
            left = valid[:, stage:].sum(axis=1) if left is None else left
            n_left = left.tolist()
            batch = self._posterior_tables(valid, stage, priors, n_left)
            if cut:
                batch = {c: (t[: n_left[c] + 1], v[: n_left[c] + 1]) for c, (t, v) in batch.items()}
        out = []
        for c in range(problem.n_carriers):
            if c in batch:
                out.append(batch[c])
                continue
            if self._uniform[c] and priors[c] is None and problem.horizons[c].known:
                th = self.for_priors((problem.priors[c][0],) * N, int(problem.passengers[c]))
            else:
                th = self.carrier(c, valid, stage, priors[c])
            out.append((th.table, th.values))
        return out

    def prepare(self, state: StageState) -> int:
        """Between decision points, off a decision's path: the posteriors the decision after ``state``
        (at stage ``state.stage + 1``) may plan with, one per likely value of each refitting carrier
        and one per likely multiset of the values of the carriers sharing a posterior
        (``PosteriorCache.prepare``), and their threshold tables for the stages that can be left
        then, so that decision looks both up instead of refitting (``prepared_entries`` reads its
        thresholds by each carrier's value when no posterior is shared). A decision reads the tables
        of a prepared posterior only when it plans with that very object (otherwise it computes its
        own), so decisions are those without preparing, up to the rounding of the batched
        recurrence. Keeps the last call's tables only; returns the number of posteriors prepared.
        ``state.stage`` -1 (nothing seen yet) prepares the first decision."""
        from marsupial_deploy_ros.planning.learning import completed

        return completed(self.preparing(state))

    def preparing(self, state: StageState) -> Generator[None, None, int]:
        """``prepare`` in steps (``PosteriorCache.preparing``'s refits, then the tables): yields between
        them and returns its result; what it prepares is read by decisions only once it has returned
        (a caller that stops early leaves the tables as they were, the decisions the same)."""
        ready = yield from self.posteriors.preparing(state)
        stage = int(state.stage) + 1
        valid = np.asarray(state.valid, dtype=bool)
        todo: list[tuple[int, tuple, int, float | None]] = []
        posts: list = []
        prepared: dict[tuple, tuple[object, tuple[np.ndarray, np.ndarray]]] = {}
        by_value: list = []
        now = self.posteriors.priors(state) if ready else ()
        for c, post_now in enumerate(now):
            n = int(valid[c, stage:].sum())
            options = ready.get(c)
            if options is None:
                team = ready.get(("team", c))
                for _, post in () if team is None else team.values():
                    self._todo_tables(post, self.posteriors.sharing(c), valid, stage, prepared, todo, posts)
                by_value.append(None)
                continue
            keys: dict = {}  # value (None: no value at that stage) -> table key
            for value, (_, post) in [(None, (None, post_now)), *options.items()]:
                found = self._posterior_key(c, post, valid, stage)
                if found is None:
                    break
                key = keys[value] = found[0]
                if key in prepared or (key in self._posterior and self._posterior[key][0].shape[0] > n):
                    continue
                kept = self._prepared.get(key)  # the last call's, for this very posterior
                if kept is not None and kept[0] is post and kept[1][0].shape[0] > n:
                    prepared[key] = kept
                    continue
                prepared[key] = (post, (np.empty((0, 0)), np.empty((0, 0))))
                todo.append((c, key, n, found[1]))
                posts.append(post)
            by_value.append(keys if len(keys) == len(options) + 1 else None)
        yield from self._fill(prepared, todo, posts)
        self._ready = None
        if now and all(self._known) and all(keys is not None for keys in by_value):
            rows = []
            for keys in by_value:
                tables = {v: prepared[k][1] if k in prepared else self._posterior[k] for v, k in keys.items()}
                rows.append((tables, tables.pop(None)))
            obs = np.asarray(state.observed, dtype=np.float64)
            self._ready = (stage, obs[:, :stage].tobytes(), rows)
        return sum(len(options) for options in ready.values())

    def prepare_last(self, state: StageState, missing: int) -> int:
        """With ``learning: team``, when every value of stage ``state.stage`` is in but carrier
        ``missing``'s (NaN in ``state.observed``, its schedule in ``state.valid``): the posteriors
        that decision may plan with, one per likely value of that carrier
        (``PosteriorCache.prepare_last``), and their threshold tables for every carrier sharing them,
        so that decision looks them up instead of refitting; decisions are those without preparing.
        Returns the number of posteriors prepared."""
        from marsupial_deploy_ros.planning.learning import completed

        return completed(self.preparing_last(state, missing))

    def preparing_last(self, state: StageState, missing: int) -> Generator[None, None, int]:
        """``prepare_last`` in steps (the refits, then the tables): yields between them; the tables are
        read by decisions only once it has returned."""
        ready = yield from self.posteriors.preparing_last(state, missing)
        if not ready:
            return 0
        stage = int(state.stage)
        valid = np.asarray(state.valid, dtype=bool)
        todo: list[tuple[int, tuple, int, float | None]] = []
        posts: list = []
        prepared = dict(self._prepared)
        for _, post in ready.values():
            self._todo_tables(post, self.posteriors.sharing(missing), valid, stage, prepared, todo, posts)
        yield from self._fill(prepared, todo, posts)
        return len(ready)

    def _fill(
        self, prepared: dict, todo: list[tuple[int, tuple, int, float | None]], posts: list
    ) -> Generator[None, None, None]:
        """Tabulate ``todo`` (a step of its own when there is any) into ``prepared``'s placeholders and
        make ``prepared`` the tables decisions read."""
        if todo:
            yield
        for (_, key, _, _), table in zip(todo, self._tabulate(todo, posts), strict=True):
            prepared[key] = (prepared[key][0], table)
        self._prepared = prepared

    def _todo_tables(
        self,
        post: Prior,
        carriers: Sequence[int],
        valid: np.ndarray,
        stage: int,
        prepared: dict,
        todo: list[tuple[int, tuple, int, float | None]],
        posts: list,
    ) -> None:
        """Enter in ``prepared`` (a placeholder), ``todo`` and ``posts`` the tables of ``post`` that
        ``carriers`` plan with from ``stage`` on and that are neither prepared nor cached yet."""
        for c in carriers:
            n = int(valid[c, stage:].sum())
            found = self._posterior_key(c, post, valid, stage)
            if found is None:
                continue
            key = found[0]
            if key in prepared or (key in self._posterior and self._posterior[key][0].shape[0] > n):
                continue
            prepared[key] = (post, (np.empty((0, 0)), np.empty((0, 0))))
            todo.append((c, key, n, found[1]))
            posts.append(post)

    def prepared_entries(
        self, state: StageState, n: np.ndarray, r: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """``entries`` for the state ``prepare`` got ready for (every carrier refitting under a known
        horizon, the same values before this stage), read from the prepared tables by each carrier's
        value now, without forming the posteriors; None otherwise (a value not prepared included)."""
        ready = self._ready
        if ready is None or ready[0] != state.stage:
            return None
        j = ready[0]
        obs = state.observed
        if type(obs) is not np.ndarray or obs.dtype != np.float64:
            obs = np.asarray(obs, dtype=np.float64)
        if obs[:, :j].tobytes() != ready[1]:
            return None
        th: list[float] = []
        val: list[float] = []
        for (tables, stay), v, nc, rc in zip(
            ready[2], obs[:, j].tolist(), n.tolist(), r.tolist(), strict=True
        ):
            table, values = stay if v != v else tables.get(v, (None, None))
            if table is None or nc >= table.shape[0]:
                return None
            th_c, val_c = _entry(table, values, nc, rc)
            th.append(th_c)
            val.append(val_c)
        return np.array(th, dtype=np.float64), np.array(val, dtype=np.float64)

    def _posterior_key(
        self, c: int, prior: Prior, valid: np.ndarray, stage: int
    ) -> tuple[tuple, float | None] | None:
        """(cache key, survival factor) of carrier c's posterior table when it plans with ``prior`` at
        every valid stage >= ``stage`` under a known or constant-hazard horizon; None otherwise."""
        from marsupial_deploy_ros.planning.learning import UncertainPrior

        if not isinstance(prior, UncertainPrior):
            return None
        survival: float | None = None
        if not self._known[c]:
            horizon = self.problem.horizons[c]
            if len(horizon.hazards) > 1 or horizon.hazards[0] >= 1.0 or not valid[c, stage:].all():
                return None
            survival = 1.0 - horizon.hazards[0]
        return (prior.state, self._passengers[c], survival), survival

    def _tabulate(
        self, todo: list[tuple[int, tuple, int, float | None]], priors: Sequence
    ) -> list[tuple[np.ndarray, np.ndarray]]:
        """The (table, values) of each (carrier, key, rows, survival) of ``todo`` with the posterior
        ``priors[i]``: one batched recurrence (``ssap.batch_thresholds``) up to the largest rows."""
        from marsupial_deploy_ros.planning.learning import posterior_knots

        if not todo:
            return []
        rows = max(n for _, _, n, _ in todo)
        r_max = max(key[1] for _, key, _, _ in todo)
        hazard = any(s is not None for _, _, _, s in todo)
        surv = np.array([1.0 if s is None else s for _, _, _, s in todo]) if hazard else None
        table, values = batch_thresholds(posterior_knots(priors), rows, r_max, surv)
        return [
            (table[i, :, : key[1] + 1], values[i, :, : key[1] + 1]) for i, (_, key, _, _) in enumerate(todo)
        ]

    def _posterior_tables(
        self, valid: np.ndarray, stage: int, priors: Sequence, left: list[int]
    ) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """(table, values), rows 0..n at least, of the carriers planning with a discrete posterior
        predictive at every valid stage left (n of them) under a known or constant-hazard horizon:
        cached by the posterior's state (or prepared for this very posterior), the missing ones
        computed together (``_tabulate``). Other carriers are left to ``carrier``."""
        out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        todo: list[tuple[int, tuple, int, float | None]] = []
        for c, prior in enumerate(priors):
            found = self._posterior_key(c, prior, valid, stage)
            if found is None:
                continue
            key, survival = found
            n = left[c]
            hit = self._posterior.get(key)
            if hit is None and key in self._prepared:
                post, table = self._prepared.pop(key)
                if post is prior:
                    hit = self._posterior[key] = table
            if hit is not None and hit[0].shape[0] > n:
                out[c] = hit
            else:
                todo.append((c, key, n, survival))
        if todo and self._warm_up(todo):  # the likely states are in now: look the misses up again
            again = todo
            todo = []
            for c, key, n, survival in again:
                hit = self._posterior.get(key)
                if hit is not None and hit[0].shape[0] > n:
                    out[c] = hit
                else:
                    todo.append((c, key, n, survival))
        if todo:
            tables = self._tabulate(todo, [priors[c] for c, _, _, _ in todo])
            if len(self._posterior) + len(todo) > _POSTERIOR_LIMIT:
                self._posterior.clear()
                self._warmed.clear()
                self._by_count.clear()
            first: dict[tuple, int] = {}  # carriers of one posterior state (a team) share its first row
            for i, (c, key, _, _) in enumerate(todo):
                self._posterior[key] = out[c] = tables[first.setdefault(key, i)]
        return out

    def _warm_up(self, todo: list[tuple[int, tuple, int, float | None]]) -> bool:
        """Once per (Poisson-Gamma prior, passengers, survival) of the carriers in ``todo``: the tables
        of every posterior state a mission is likely to reach, (shape + sum, rate + count) for each
        count of values and the sums ``learning.poisson_gamma_reach`` gives, one batched recurrence
        per count (its rows: the valid stages that can be left with that many values seen), within
        WARM_CELLS cells of tables and predictive grids. The posterior state space is small, so a
        learning decision then costs a look-up, as a fixed-prior one does. True when something was
        added."""
        from marsupial_deploy_ros.planning.learning import PoissonGamma, nb_stoploss_grid, poisson_gamma_reach

        problem = self.problem
        added = False
        for c, key, _, survival in todo:
            base = problem.priors[c][0]
            passengers = key[1]
            tag = (id(base), passengers, survival)
            if not isinstance(base, PoissonGamma) or tag in self._warmed:
                continue
            self._warmed[tag] = base
            added = True
            group = 1
            if problem.learning == "team":
                group = sum(1 for row in problem.priors if row[0] is base)
            by_count: list = [None]  # count 0: the prior itself, not warmed up
            if group == 1 and survival is None:
                self._by_count[(id(base), passengers)] = by_count
            n_max = problem.stages
            budget = WARM_CELLS
            for count in range(1, group * n_max + 1):
                rows = n_max - (count - 1) // group  # count values: at least ceil(count / group) stages seen
                sums = poisson_gamma_reach(base, count)
                rate = base.rate + float(count)
                top = base.shape + float(sums[-1])  # the widest predictive: its grid, mean + 10 sd + 40
                grid = top / rate + 10.0 * math.sqrt(top * (rate + 1.0)) / rate + 40.0
                cells = len(sums) * ((rows + 2) * (passengers + 1) + grid)
                if cells > budget:
                    break
                budget -= cells
                shapes = [base.shape + float(total) for total in sums]
                grid = nb_stoploss_grid(shapes, [rate] * len(shapes))
                if grid is None:
                    by_count.append(None)
                    continue
                x, stop = grid
                surv = None if survival is None else np.full(len(shapes), survival)
                table, values = batch_thresholds([(x, row) for row in stop], rows, passengers, surv)
                by_count.append((table, values))
                for i, shape in enumerate(shapes):
                    self._posterior[((base.family, shape, rate), passengers, survival)] = (
                        table[i],
                        values[i],
                    )
        return added

    def _store(self, key: tuple, th: Thresholds) -> Thresholds:
        if len(self._by_priors) >= _MEMO_LIMIT:
            self._by_priors.clear()
            self._arrays.clear()
            self._keep.clear()
        self._by_priors[key] = th
        return th


@dataclass(frozen=True, eq=False)
class StageView:
    """The rules at ``stage`` for a state: stages left, allowed and forced carriers, thresholds in force.

    ``stages_left`` and the threshold arrays serve every later stage of the same schedule as well
    (rollouts read ``stages_left[:, s]`` and ``thresholds[c, n, r]`` at stage s >= stage).
    """

    problem: Problem
    stage: int
    valid: np.ndarray  # (C, N) the schedule, column `stage` = the actual validity now
    stages_left: np.ndarray  # (C, N + 1) valid stages >= s
    passengers: np.ndarray  # (C,) passengers left (r)
    allowed: np.ndarray  # (C,) may deploy now
    forced: np.ndarray  # (C,) must deploy now
    state: StageState | None = None  # the state viewed (its observations give a learner's posteriors)

    @classmethod
    def of(cls, problem: Problem, state: StageState) -> StageView:
        """The view of ``state`` (its schedule, stage and passengers left) on ``problem``."""
        valid = np.asarray(state.valid, dtype=bool)
        j = int(state.stage)
        left = stages_left(valid)
        r = np.asarray(state.remaining, dtype=np.int64)
        allowed, forced = deploy_masks(valid[:, j], r, left[:, j])
        return cls(problem, j, valid, left, r, allowed, forced, state)

    @cached_property
    def priors(self) -> tuple:
        """Per carrier, the posterior predictive it plans with (None = its own); () without learning."""
        if not self.problem.learns or self.state is None:
            return ()
        return self.problem.tables.posteriors.priors(self.state)

    @cached_property
    def thresholds(self) -> np.ndarray:
        """(C, N + 1, R + 1) SSAP thresholds ``[c, n, r]`` (see ``ThresholdTables.arrays``)."""
        return self.problem.tables.arrays(self.valid, self.stage, self.priors)[0]

    @cached_property
    def values(self) -> np.ndarray:
        """(C, N + 1, R + 1) SSAP expected rewards before the value is seen, as ``thresholds``."""
        return self.problem.tables.arrays(self.valid, self.stage, self.priors)[1]

    @property
    def n(self) -> np.ndarray:
        """(C,) valid stages left now, the current one included."""
        return self.stages_left[:, self.stage]

    @property
    def free(self) -> np.ndarray:
        """Indices of the carriers free to choose now (allowed, not forced)."""
        return np.flatnonzero(self.allowed & ~self.forced)

    @cached_property
    def _now(self) -> tuple[np.ndarray, np.ndarray]:
        """(threshold, value) (C,) at the current stage: read from the arrays when they are built (or
        shared by the whole problem), else looked up per carrier (a learning planner's posteriors)."""
        C = self.valid.shape[0]
        if self.problem.learns and self.state is not None and "thresholds" not in self.__dict__:
            tables = self.problem.tables
            warmed = tables.warmed_entries(self.state, self.n, self.passengers)
            if warmed is None:
                warmed = tables.prepared_entries(self.state, self.n, self.passengers)
            if warmed is not None:
                return warmed
        if self.priors and any(p is not None for p in self.priors) and "thresholds" not in self.__dict__:
            return self.problem.tables.entries(self.valid, self.stage, self.priors, self.n, self.passengers)
        r = np.minimum(self.passengers, self.thresholds.shape[2] - 1)
        idx = (np.arange(C), self.n, r)
        return self.thresholds[idx], self.values[idx]

    def threshold_now(self) -> np.ndarray:
        """(C,) the value each carrier has to beat now (+inf without a valid stage or passenger)."""
        return self._now[0]

    def value_now(self) -> np.ndarray:
        """(C,) each carrier's SSAP expected reward from now on, before the current value is seen."""
        return self._now[1]

    def ssap_action(self, x: np.ndarray) -> np.ndarray:
        """(C,) per-carrier SSAP at this stage for the values ``x`` (C,)."""
        return ssap_deploy(x, self.threshold_now(), self.allowed, self.forced)

    def enforce(self, action: np.ndarray) -> np.ndarray:
        """(action & allowed) | forced: the joint action actually executed."""
        return (np.asarray(action, dtype=bool).reshape(-1) & self.allowed) | self.forced

    def joint_actions(self, limit: int | None = None) -> np.ndarray:
        """(A, C) every joint action between forced and allowed; row 0 deploys the forced ones only."""
        return enumerate_actions(self.forced, self.free, limit, self.stage)
