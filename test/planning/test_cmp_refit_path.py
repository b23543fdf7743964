"""The CMP refit's optimiser path against an independent computation of it: projected Newton on the
pooled negative mean log-likelihood log Z - theta . (t1, t2) over the box of theta = (log lam, -nu),
each step the full Newton step (on the coordinates not held at a bound by an outward gradient), halved
until it does not raise the loss, else the projected gradient step, first of length 1 / trace(H) (the
trace taken as at least 1e-12), halved likewise; stopped where Newton's predicted decrease is below
what a step could confirm or a step changes the loss by less than 1e-13 at a gradient below 1e-9. The
reference evaluates log Z and the moments on its own window (every integer whose log-weight is within
60 nats of the mode's, by scipy), with no window kept between steps and no early refusal of a
candidate: the refit's step count and fit must be the reference's, on hard starts (borrowed fits far
from the data, under- and over-dispersed data, optima on the box's edges, steps where Newton's
direction fails, starts outside the box, which the refit projects into it first)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import special

from marsupial_deploy_ros.planning.learning import refit_cmp_counted
from marsupial_deploy_ros.planning.priors import CMP, LOG_LAM_BOUNDS, LOG_NU_BOUNDS

LO = (LOG_LAM_BOUNDS[0], -math.exp(LOG_NU_BOUNDS[1]))
HI = (LOG_LAM_BOUNDS[1], -math.exp(LOG_NU_BOUNDS[0]))


def _window(a: float, b: float) -> np.ndarray | None:
    """The integers holding CMP(e^a, -b) but e^-60 of it (the log-weight is concave in x); None when
    its mode lies beyond 1e7 (outside the refit's domain)."""
    nu = -b
    if a / nu > math.log(1e7):
        return None
    mode = math.floor(math.exp(a / nu))

    def logw(x: int) -> float:
        return a * x - nu * math.lgamma(x + 1.0)

    top = logw(mode)
    lo, step = mode, 1
    while lo > 0 and logw(lo) > top - 60:
        lo, step = max(0, lo - step), 2 * step
    hi, step = mode, 1
    while logw(hi) > top - 60:
        hi, step = hi + step, 2 * step
    return np.arange(lo, hi + 1, dtype=float)


def _stats(a: float, b: float) -> tuple[float, ...] | None:
    """(log Z, E[x], E[log x!], Var x, Cov(x, log x!), Var log x!) of CMP(e^a, -b)."""
    x = _window(a, b)
    if x is None:
        return None
    s = np.vstack([x, special.gammaln(x + 1.0)])
    logw = a * s[0] + b * s[1]
    log_z = float(special.logsumexp(logw))
    p = np.exp(logw - log_z)
    m = s @ p
    c = (s * p) @ s.T - np.outer(m, m)
    return log_z, float(m[0]), float(m[1]), float(c[0, 0]), float(c[0, 1]), float(c[1, 1])


def _pooled(lam: float, nu: float, weight: float, observed: list) -> tuple[float, float]:
    """(t1, t2): the pooled means of x and log x! (``weight`` pseudo-observations of the start)."""
    start = _stats(math.log(lam), -nu)
    vals = np.array([v for v, _ in observed], dtype=float)
    cnt = np.array([k for _, k in observed], dtype=float)
    total = weight + float(cnt.sum())
    t1 = (weight * start[1] + float(cnt @ vals)) / total
    t2 = (weight * start[2] + float(cnt @ special.gammaln(vals + 1.0))) / total
    return t1, t2


def reference_refit(
    lam: float, nu: float, weight: float, observed: list, trace: list | None = None
) -> tuple[float, float, int]:
    """(lam, nu, steps) of the projected Newton path described above, from the start CMP(lam, nu);
    ``trace`` gets (a, b, ceiling) of each point evaluated: the start (projected into the box when
    it lies outside; ceiling +inf), then each line
    search candidate (ceiling: the loss it must not exceed)."""
    a, b = math.log(lam), -nu
    if not (
        LOG_LAM_BOUNDS[0] <= a <= LOG_LAM_BOUNDS[1] and LOG_NU_BOUNDS[0] <= math.log(nu) <= LOG_NU_BOUNDS[1]
    ):
        a, b = min(max(a, LO[0]), HI[0]), min(max(b, LO[1]), HI[1])  # a start outside the box: projected
    t1, t2 = _pooled(lam, nu, weight, observed)
    trace = [] if trace is None else trace
    trace.append((a, b, math.inf))

    def loss(a: float, b: float) -> tuple[float, ...] | None:
        st = _stats(a, b)
        if st is None:
            return None
        log_z, m0, m1, c00, c01, c11 = st
        return log_z - a * t1 - b * t2, m0 - t1, m1 - t2, c00, c01, c11

    def free(a: float, b: float, g0: float, g1: float) -> tuple[bool, bool]:
        return (
            not ((a <= LO[0] and g0 > 0) or (a >= HI[0] and g0 < 0)),
            not ((b <= LO[1] and g1 > 0) or (b >= HI[1] and g1 < 0)),
        )

    f, g0, g1, h00, h01, h11 = loss(a, b)
    steps = 0
    for _ in range(100):
        on0, on1 = free(a, b, g0, g1)
        if not (on0 or on1):
            break
        d0, d1 = (g0 if on0 else 0.0), (g1 if on1 else 0.0)
        e00, e11 = h00 + 1e-12, h11 + 1e-12
        if on0 and on1:
            det = e00 * e11 - h01 * h01
            n0, n1 = (e11 * g0 - h01 * g1) / det, (e00 * g1 - h01 * g0) / det
        else:
            n0, n1 = (g0 / e00, 0.0) if on0 else (0.0, g1 / e11)
        if max(abs(d0), abs(d1)) < 1e-9 and 0.5 * (d0 * n0 + d1 * n1) < 1e-14:
            break
        found = None
        for (s0, s1), size in (((n0, n1), 1.0), ((d0, d1), 1.0 / max(h00 + h11, 1e-12))):
            while found is None and size > 1e-9:
                cand = (min(max(a - size * s0, LO[0]), HI[0]), min(max(b - size * s1, LO[1]), HI[1]))
                res = loss(*cand)
                trace.append((*cand, f + 1e-12))
                if res is not None and res[0] <= f + 1e-12:
                    found = cand, res
                size /= 2
        if found is None:
            break
        (a, b), (f2, g0, g1, h00, h01, h11) = found
        steps += 1
        p0, p1 = free(a, b, g0, g1)
        if abs(f - f2) < 1e-13 and max(abs(g0) if p0 else 0.0, abs(g1) if p1 else 0.0) < 1e-9:
            break
        f = f2
    return math.exp(a), -b, steps


# (start lam, start nu, weight, observed (value, count))
CASES = [
    (3.0, 1.0, 1e-3, [(30, 200)]),  # the optimum beyond lam's bound: on the edge lam = 1e3
    (3.0, 0.7, 10.0, [(8, 1), (9, 1), (10, 1), (11, 2), (12, 1), (15, 1)]),  # under-dispersed
    (3.0, 1.0, 5.0, [(0, 50)]),  # all zero: nu at its lower bound
    (2.0, 0.5, 1.0, [(1, 3), (40, 2)]),  # over-dispersed
    (0.01, 2.0, 0.5, [(200, 3), (180, 2), (220, 1)]),  # a start far below the data
    (500.0, 1.0, 0.5, [(0, 3), (1, 2), (2, 1)]),  # a start far above the data
    (3.0, 1.0, 1e-3, [(4, 200)]),  # more regular than nu = 5 allows
    (5.0, 0.2, 2.0, [(0, 5), (300, 3), (1000, 2)]),
    (1e-6, 5.0, 1.0, [(3, 4), (5, 1)]),  # from the box's corner
    (50.0, 0.3, 1e-3, [(2, 1), (3, 1)]),
    (2.7, 0.65, 3.5, [(11, 1)]),
    (1.0, 0.05, 1.0, [(0, 2), (1, 1), (2, 1), (50, 1), (120, 1)]),
    (
        1.88499e-06,
        0.0117133,
        0.0616598,
        [(15, 15), (16, 8), (69, 15), (71, 14), (79, 17), (171, 18), (186, 1)],
    ),
    (9.66936e-06, 0.485649, 0.136595, [(0, 27)]),  # lam held at its lower bound
    (0.135683, 0.0290348, 0.00266631, [(347, 12)]),
    (0.0696385, 0.833139, 0.0120797, [(73, 20), (75, 3)]),
    (9.50437e-05, 3.28788, 0.00148413, [(0, 18)]),
    (0.983085, 0.0838023, 1.14981, [(9, 20)]),
    # Newton's direction refused at some steps: projected gradient steps
    (2.59457e-05, 0.031326, 0.00447984, [(303, 8)]),
    (0.00011215, 0.0139999, 6.02512, [(62, 13), (242, 16), (252, 2), (266, 20), (308, 19), (1527, 15)]),
    (1.99618e-05, 0.0697466, 0.51031, [(190, 18), (468, 3), (717, 15)]),
    (8.16751e-06, 0.0106866, 0.393203, [(340, 4), (530, 13), (560, 8), (765, 6), (798, 11), (885, 17)]),
    (1.02374e-05, 0.0200319, 0.0055433, [(100, 1)]),
    (0.000632795, 0.227861, 0.032083, [(1, 15)]),
    (0.00260261, 0.022429, 0.180979, [(1, 2)]),
    (12.5431, 0.481904, 0.0126597, [(0, 41), (2409, 9)]),
    (
        1.44393,
        0.0633131,
        12.4311,
        [(25, 4), (505, 3), (542, 16), (1250, 7), (1293, 19), (1312, 14), (1453, 16), (2110, 19)],
    ),
    # flat objectives (all zeros, lam held at its lower bound): Newton's predicted decrease near the
    # converged test's 1e-14 at gradients below 1e-9
    (5.22611e-06, 0.0225457, 0.00738601, [(0, 139)]),
    (7.03395e-05, 0.213789, 3.52468, [(0, 88)]),
    # starts outside the box (a CMP built directly: its lam and nu are only > 0), projected into it
    # first, on each side of each bound, with values and without (the start's pseudo-observations
    # alone, whose optimum in the box is then not the start)
    (1e-20, 1.0, 1.0, [(3, 5)]),
    (1e-15, 2.0, 1.0, [(1, 1)]),
    (1e-9, 1.0, 1.0, []),
    (1e-9, 1.0, 1.0, [(0, 50)]),  # all zeros: lam held at its lower bound (the start lies below it)
    (2000.0, 2.0, 1.0, []),
    (2000.0, 2.0, 1.0, [(30, 2)]),
    (0.5, 0.005, 1.0, []),
    (0.5, 0.005, 2.0, [(3, 2)]),
    (3.0, 6.0, 1.0, []),
    (3.0, 6.0, 1.0, [(1, 20)]),
    (3.0, 6.0, 1e-3, [(4, 200)]),  # more regular than nu = 5 allows: held at nu's upper bound
    (1e-9, 7.0, 1.0, []),  # below lam's bound and above nu's: the corner (1e-6, 5)
]


@pytest.mark.parametrize("case", range(len(CASES)))
def test_the_refit_takes_the_reference_path_to_the_reference_fit(case):
    lam, nu, weight, observed = CASES[case]
    observed = [(float(v), k) for v, k in observed]
    fit, steps = refit_cmp_counted(CMP(lam, nu), weight, observed)
    want_lam, want_nu, want_steps = reference_refit(lam, nu, weight, observed)
    assert steps == want_steps
    assert fit.lam == pytest.approx(want_lam, rel=1e-9)
    assert fit.nu == pytest.approx(want_nu, rel=1e-9)


def test_the_reference_path_ends_at_the_maximum_likelihood_fit():
    """The reference's own check: where it stops, each coordinate's gradient (the fit's moment less the
    pooled one) is below 1e-8, or the coordinate is held at a bound by a gradient pointing out."""
    for lam, nu, weight, observed in CASES:
        observed = [(float(v), k) for v, k in observed]
        got_lam, got_nu, _ = reference_refit(lam, nu, weight, observed)
        t1, t2 = _pooled(lam, nu, weight, observed)
        a, b = math.log(got_lam), -got_nu
        _, m0, m1, *_ = _stats(a, b)
        g0, g1 = m0 - t1, m1 - t2
        assert abs(g0) < 1e-8 or (a <= LO[0] + 1e-12 and g0 > 0) or (a >= HI[0] - 1e-12 and g0 < 0)
        assert abs(g1) < 1e-8 or (b <= LO[1] + 1e-12 and g1 > 0) or (b >= HI[1] - 1e-12 and g1 < 0)


@pytest.mark.parametrize("case", range(len(CASES)))
def test_no_window_is_searched_for_a_candidate_surely_refused(case, monkeypatch):
    """log Z is at least the log-weight at the mode, so a candidate whose loss that bound puts above the
    line search's ceiling (beyond a relative 1e-9 for rounding) is refused without searching its
    window: every window the refit searches is for a point of the reference path's evaluations whose
    bound is not above its ceiling (the start: none; to 1e-7 relative, as the two paths' losses agree)."""
    from marsupial_deploy_ros.planning.priors import CMPTerms

    lam, nu, weight, observed = CASES[case]
    observed = [(float(v), k) for v, k in observed]
    trace: list = []
    reference_refit(lam, nu, weight, observed, trace)
    t1, t2 = _pooled(lam, nu, weight, observed)
    start = CMP(lam, nu)
    searched = []
    real = CMPTerms.around.__func__
    monkeypatch.setattr(CMPTerms, "around", classmethod(lambda cls, *x: searched.append(x) or real(cls, *x)))
    refit_cmp_counted(start, weight, observed)
    fit_search = searched[-1:]  # the fit itself may search its own window when it leaves the last one
    for lam_s, nu_s in searched:
        a, b = math.log(lam_s), -nu_s
        # the same point of the path (the two compute it to about 1e-8; the candidates of a line search
        # lie a factor of 2 apart)
        hits = [c for ca, cb, c in trace if abs(ca - a) <= 1e-6 * (1.0 + abs(a)) and abs(cb - b) <= 1e-6]
        assert hits, (lam_s, nu_s)
        x = _window(a, b)
        bound = float(np.max(a * x + b * special.gammaln(x + 1.0))) - a * t1 - b * t2
        if (lam_s, nu_s) in fit_search or max(hits) == math.inf:
            continue
        ceiling = max(hits)
        slack = 1e-9 * (1.0 + abs(bound)) + 1e-7 * (1.0 + abs(ceiling))
        assert bound <= ceiling + slack, (a, b, bound, ceiling)
