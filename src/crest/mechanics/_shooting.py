"""Shooting solution of the free-tip cantilever (eq. 3.1: ``n(L) = m(L) = 0``).

Unknowns are the base wrench ``[n0, m0]`` (global frame), scaled to order one
(force by ``EI/L^2``, moment by ``EI/L``), and so are the tip residuals.  The
loads are discretized once; the whole iteration runs compiled (:func:`_solve_rows`),
row by row: a trial is ONE integration of the state and the tangent columns (the
variational equations, ``crest.mechanics._kernel``), which gives the tip wrench and
its Jacobian in the base wrench together.  (Until issue 17 the Jacobian was six
forward differences, one numpy-driven batch of ``7 B`` rods per iteration; the
converged wrenches agree to ~1e-11 relative, tests/mechanics/test_sensitivities.py.)

Issue 17, item 3 (tests/mechanics/test_shooting_paths.py):

* follower loads (all in the body frame, the dissertation's): the rod is determined
  by its free tip up to a rigid motion, so ONE state integration from the tip
  (``n = m = 0``, frame I) to the base, turned onto the base frame, gives the base
  wrench up to the integration error (:func:`_follower_start`); one Newton step on
  the forward shooting then converges, at any load, and from so small a residual its
  Jacobian may come from the tangents on a 4x coarser grid (:func:`_coarse_grid`);
* fixed-direction loads (all global): ``n`` does not depend on the shape, so the base
  force is the sum of the loads exactly and only ``m0`` is unknown: 3 tangent columns,
  a 3x3 system, from the linear-theory base moment (:func:`_linear_start`);
* mixed loads: all six unknowns from the linear-theory wrench;
* the step is undamped Newton while it lowers the residual (the exact Jacobian away
  from the solution: quadratic convergence), Levenberg-Marquardt (the former solver)
  after the first rejected step; a trial from a small residual integrates the state
  alone, into the returned solution.

The convergence test is unchanged: ``max |scaled tip wrench| <= tol`` (1e-11).

Large loads.  From the zero wrench the first Newton step is linear theory
(base moment ~ P L, i.e. a bend of P L^2 / EI radians) and, for a follower load,
turns the load with the linearized tip rotation as well; beyond P L^2 / EI of a
few that step lands far away and the iteration either stalls or converges to
another equilibrium: from zero, a fixed-direction tip load of P L^2 / EI >= 15
came out curled the wrong way round (tip 0.1-1.3 L off the elastica), and 9 N
normal to the tip of the 0.3 m bench rod (21) did not converge at all (the old
fallback, four fixed continuation steps of 10 iterations each, was too coarse).
So the solver measures the load, ``(sum |F_k| s_k^2 + int |f| s^2 ds) / EI``
(``P L^2 / EI`` for a tip load): up to ``_STEP`` it solves directly (the
common case: one solve of 1-4 iterations), beyond it it follows the
load from the unloaded rod (load factor t, loads x t) in steps of at most
``_STEP``, the first from the row's own start at that load, the next from a secant
predictor, halved on failure and doubled when easy.  Follower rows are first tried
directly at any load (their start is the solution up to the integration error).  That path stays on the physical branch (the one reached by loading the
rod); tests/mechanics/test_shooting_large_loads.py checks it against the exact
elastica up to P L^2 / EI = 30 at the tip and at mid-span, for follower and
fixed-direction loads.  A ``guess`` is tried directly first; rows it does not
solve fall back to the continuation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from numba import njit

from ._dense import solve_small
from ._kernel import TANGENT_SIZE, integrate_rk4, tip_tangent_row
from ._rod import DEFAULT_STEPS, Applied, Discretization, Rod, RodSolution, base_state, discretize

_EYE = np.eye(3).ravel()
_REDUCED = True  # global-load rows solve for the base moment alone (False: all six unknowns; for tests)
_STEP = 3.0  # largest continuation step in load measure (P L^2 / EI of a tip load)
_STEP_ITER = 8  # iteration budget of one continuation step
_TOL_STEP = 1e-4  # scaled residual accepted on intermediate steps
_DT_MIN = 1.0 / 64  # smallest step, as a fraction of the largest


@dataclass
class CantileverSolution:
    """Result of :func:`solve_cantilever` for B problems."""

    solution: RodSolution  # the rods at the solved base wrench
    n0: np.ndarray  # (B, 3) base force [N]
    m0: np.ndarray  # (B, 3) base moment [N m]
    residual: np.ndarray  # (B,) max |scaled tip wrench|
    iterations: int
    converged: np.ndarray  # (B,) bool


@njit(cache=True)
def _evaluate(y0, s, fn, fm, Fn, has_jump, kse_inv, kbt_inv, scale, x, o, y, T, work, r, J):
    """Scaled tip wrench ``r`` (6,) at the scaled base wrench ``x`` (6,) and, for ``T`` of
    ``6 - o`` rows, its Jacobian ``J[:, o:]`` in ``x[o:]`` (``o = 0``: all six; ``o = 3``: the
    base moment alone); ``T`` of 0 rows integrates the state alone.

    One integration of the state and the tangent columns (the variational equations,
    seeded with the unit base force / moment components).  ``y0`` (18,) carries the
    base pose; its wrench entries are overwritten with ``x * scale``.
    """
    for i in range(6):
        y0[12 + i] = x[i] * scale[i]
    C = T.shape[0]
    for c in range(C):  # the seeds of _kernel._wrench_seed, columns o .. 5
        for i in range(TANGENT_SIZE):
            T[c, i] = 0.0
        k = (o + c) % 3
        off = 3 if o + c < 3 else 6
        for i in range(3):
            T[c, off + i] = y0[3 + 3 * k + i]
    tip_tangent_row(y0, s, fn, fm, Fn, has_jump, kse_inv, kbt_inv, y, T, work)
    for i in range(6):
        r[i] = y[12 + i] / scale[i]
    for c in range(C):
        col = o + c
        for k in range(3):
            J[k, col] = (y[3 + 3 * k] * T[c, 3] + y[4 + 3 * k] * T[c, 4] + y[5 + 3 * k] * T[c, 5]) * scale[col] / scale[k]
            J[3 + k, col] = (y[3 + 3 * k] * T[c, 6] + y[4 + 3 * k] * T[c, 7] + y[5 + 3 * k] * T[c, 8]) * scale[col] / scale[3 + k]


# load kinds of a row (_load_kinds)
_NONE, _LOCAL, _GLOBAL, _MIXED = 0, 1, 2, 3


@njit(cache=True)
def _load_kinds(fn, fm, Fn, kinds):
    """``kinds`` (B,): whether row ``b``'s loads are all local (follower), all global (fixed
    direction), both, or none (nonzero entries of columns 0:3 / 3:6 of the load arrays).
    Returns the number of follower rows."""
    count = 0
    for b in range(fn.shape[0]):
        loc = False
        glo = False
        for a in (fn[b], fm[b], Fn[b]):
            for j in range(a.shape[0]):
                for i in range(3):
                    if a[j, i] != 0.0:
                        loc = True
                    if a[j, 3 + i] != 0.0:
                        glo = True
        kinds[b] = (_LOCAL if loc else 0) + (_GLOBAL if glo else 0)
        count += kinds[b] == _LOCAL
    return count


@njit(cache=True)
def _linear_start(y0, s, fn, fm, Fn, w):
    """Base wrench ``w`` (6,) [N, N m] of the loads on the undeformed rod (linear theory).

    ``n0 = sum F + int f ds`` and ``m0 = sum s_i e x F_i + int s e x f ds`` with ``e = R0 e3``
    and local loads turned by ``R0``; the integrals by the RK4 (Simpson) weights of the
    grid.  For global (fixed-direction) loads ``n0`` is the discrete solution's exactly:
    ``n`` does not depend on the shape.
    """
    R = y0[3:12]
    e0, e1, e2 = R[2], R[5], R[8]
    for i in range(6):
        w[i] = 0.0
    N = s.shape[0] - 1
    for j in range(N + 1):
        for q in range(3):  # 0: point force at node j, 1: distributed at node j, 2: at midpoint j
            if q == 2 and j == N:
                continue
            if q == 0:
                a, sj, c = Fn[j], s[j], 1.0
            elif q == 1:
                a = fn[j]
                sj = s[j]
                c = ((s[j + 1] - s[j]) if j < N else 0.0) + ((s[j] - s[j - 1]) if j > 0 else 0.0)
                c /= 6.0
            else:
                a, sj, c = fm[j], 0.5 * (s[j + 1] + s[j]), 4.0 * (s[j + 1] - s[j]) / 6.0
            f0 = c * (R[0] * a[0] + R[1] * a[1] + R[2] * a[2] + a[3])
            f1 = c * (R[3] * a[0] + R[4] * a[1] + R[5] * a[2] + a[4])
            f2 = c * (R[6] * a[0] + R[7] * a[1] + R[8] * a[2] + a[5])
            w[0] += f0
            w[1] += f1
            w[2] += f2
            w[3] += sj * (e1 * f2 - e2 * f1)
            w[4] += sj * (e2 * f0 - e0 * f2)
            w[5] += sj * (e0 * f1 - e1 * f0)


@njit(cache=True)
def _follower_start(y0, s, fn, fm, Fn, has_jump, kse_inv, kbt_inv, w):
    """Base wrench ``w`` (6,) [N, N m] of follower (local-frame) loads from ONE integration tip to base.

    With the loads in the body frame the rod is determined by its free tip up to a rigid
    motion: from ``n(L) = m(L) = 0`` with the tip frame at identity, integrate back to the
    base (the same grid, steps ``-h``, jumps ``n(s-) = n(s+) + R F``), read the base frame
    ``Q`` there and turn the base wrench by ``R0 Q^T``.  That is the continuous solution up
    to the integration error (~1e-9 relative at the default steps): a start the forward
    shooting solves in one Newton step, at any load (the equilibrium is unique).
    """
    N = s.shape[0] - 1
    sr = np.empty((1, N + 1))
    fnr = np.empty((1, N + 1, 6))
    fmr = np.empty((1, N, 6))
    Fnr = np.empty((1, N + 1, 6))
    hjr = np.empty(N + 1, dtype=np.bool_)
    for j in range(N + 1):
        sr[0, j] = s[N - j]
        hjr[j] = has_jump[N - j]
        for i in range(6):
            fnr[0, j, i] = fn[N - j, i]
            Fnr[0, j, i] = -Fn[N - j, i]
            if j < N:
                fmr[0, j, i] = fm[N - 1 - j, i]
    yt = np.zeros((1, 18))
    yt[0, 3] = 1.0
    yt[0, 7] = 1.0
    yt[0, 11] = 1.0
    states = np.empty((1, N + 1, 18))
    integrate_rk4(yt, sr, fnr, fmr, Fnr, hjr, kse_inv, kbt_inv, states)
    yb = states[0, N]
    Q = yb[3:12]
    R0 = y0[3:12]
    for v in range(2):
        # body components Q^T n_b, then R0 times them
        b0 = Q[0] * yb[12 + 3 * v] + Q[3] * yb[13 + 3 * v] + Q[6] * yb[14 + 3 * v]
        b1 = Q[1] * yb[12 + 3 * v] + Q[4] * yb[13 + 3 * v] + Q[7] * yb[14 + 3 * v]
        b2 = Q[2] * yb[12 + 3 * v] + Q[5] * yb[13 + 3 * v] + Q[8] * yb[14 + 3 * v]
        for k in range(3):
            w[3 * v + k] = R0[3 * k] * b0 + R0[3 * k + 1] * b1 + R0[3 * k + 2] * b2


_COARSE_STEPS = 12  # steps between knots of the approximate Jacobian's grid (at least)
_QUADRATIC = 1e-4  # scaled residual below which a Newton trial is expected to converge (state-only trial)


@njit(cache=True)
def _run_state(y0, s, fn, fm, Fn, has_jump, kse_inv, kbt_inv, scale, x, out, r):
    """The states of one row (``y0`` (1, 18) ... ``out`` (1, N+1, 18)) at the scaled base wrench
    ``x`` (6,), and its scaled tip wrench ``r`` (6,): :func:`integrate_rk4` alone."""
    for i in range(6):
        y0[0, 12 + i] = x[i] * scale[i]
    integrate_rk4(y0, s, fn, fm, Fn, has_jump, kse_inv, kbt_inv, out)
    N = out.shape[1] - 1
    for i in range(6):
        r[i] = out[0, N, 12 + i] / scale[i]


@njit(cache=True)
def _coarse_grid(s, fn, fm, Fn, has_jump, k):
    """Every ``k``-th node of a grid (``k`` even, dividing the steps between knots): ``(s, f_nodes,
    f_mid, F_nodes, has_jump)`` of the coarse grid, its midpoints the fine nodes ``k/2`` in."""
    N = (s.shape[0] - 1) // k
    sc = np.empty(N + 1)
    fnc = np.empty((N + 1, 6))
    fmc = np.empty((N, 6))
    Fnc = np.empty((N + 1, 6))
    hjc = np.empty(N + 1, dtype=np.bool_)
    for j in range(N + 1):
        sc[j] = s[k * j]
        hjc[j] = has_jump[k * j]
        for i in range(6):
            fnc[j, i] = fn[k * j, i]
            Fnc[j, i] = Fn[k * j, i]
            if j < N:
                fmc[j, i] = fn[k * j + k // 2, i]
    return sc, fnc, fmc, Fnc, hjc


@njit(cache=True)
def _solve_rows(y0, s, fn, fm, Fn, has_jump, kse_inv, kbt_inv, scale, x, tol, budget, start, its, conv, norm, out, store, reduced, k_coarse):
    """Newton (LM as fallback) on the scaled tip wrench of every row, in place on ``x`` (n, 6).

    Each row on its own: with ``reduced``, rows whose loads are all global (fixed
    direction) know their base force exactly (:func:`_linear_start`) and solve for the
    base moment alone (3 tangent columns, a 3x3 system); the others (follower or mixed
    loads, where ``n0`` depends on the shape) for the whole base wrench (6).
    ``start`` (n,): compute the row's start (follower rows :func:`_follower_start`, others
    :func:`_linear_start`) instead of taking ``x``.  An iteration takes the undamped
    Newton step while it lowers the residual; after the first rejected step with the
    exact Jacobian the row continues by Levenberg-Marquardt (lambda from 1e-3, / 10 on
    success, x 10 on failure, stalled beyond 1e10).

    Small residuals (below ``_QUADRATIC``, e.g. from the follower start) need no exact
    Jacobian: a trial there integrates the state alone (into ``out[b]``) and the step
    uses the Jacobian at hand, or one from the tangents on every ``k_coarse``-th node
    (``k_coarse`` > 1; its error ~1e-4 relative only slows the convergence from
    quadratic to a factor ~1e-4 per step).  A step with such a Jacobian that fails is
    retried with the exact one.  A row from the follower start takes at least one step
    (the start solves the backward integration, not the forward one).

    ``its`` (n,) counts each row's iterations, ``norm`` gets ``max |r|`` and ``conv``
    flags ``norm <= tol``; with ``store`` ``out`` (n, N+1, 18) ends holding every row's
    states at its ``x`` (bitwise :meth:`Discretization.run`).  Returns ``its.max()``.
    """
    n = x.shape[0]
    work = np.empty((5, 1, 18))
    y = np.empty(18)
    r = np.empty(6)
    J = np.zeros((6, 6))
    Jt = np.zeros((6, 6))
    rt = np.empty(6)
    w = np.empty(6)
    A = np.empty((6, 6))
    g = np.empty(6)
    dx = np.empty(6)
    piv = np.empty(6, dtype=np.int64)
    xt = np.empty(6)
    kinds = np.empty(n, dtype=np.int64)
    _load_kinds(fn, fm, Fn, kinds)
    T6 = np.empty((6, TANGENT_SIZE))
    T3 = np.empty((3, TANGENT_SIZE))
    coarse = k_coarse > 1 and k_coarse % 2 == 0 and (s.shape[1] - 1) % k_coarse == 0
    for j in range(has_jump.shape[0]):
        if has_jump[j] and j % k_coarse != 0:
            coarse = False  # a jump between coarse nodes (cannot happen for k dividing the steps)
    total = 0
    for b in range(n):
        kind = kinds[b]
        o = 3 if reduced and kind == _GLOBAL else 0
        m = 6 - o
        T = T3 if o == 3 else T6
        follower = start[b] and kind == _LOCAL
        if follower:
            _follower_start(y0[b], s[b], fn[b], fm[b], Fn[b], has_jump, kse_inv, kbt_inv, w)
            for i in range(6):
                x[b, i] = w[i] / scale[i]
        elif start[b] or o == 3:
            _linear_start(y0[b], s[b], fn[b], fm[b], Fn[b], w)
            for i in range(6 if start[b] else o):
                x[b, i] = w[i] / scale[i]
        # jac: 0 none, 1 approximate (coarse, or from an earlier x), 2 exact at x
        yb, sb, fnb, fmb, Fnb, ob = y0[b : b + 1], s[b : b + 1], fn[b : b + 1], fm[b : b + 1], Fn[b : b + 1], out[b : b + 1]
        if follower:  # a small residual: the state alone
            _run_state(yb, sb, fnb, fmb, Fnb, has_jump, kse_inv, kbt_inv, scale, x[b], ob, r)
            jac = 0
            stored = True
        else:
            _evaluate(y0[b], s[b], fn[b], fm[b], Fn[b], has_jump, kse_inv, kbt_inv, scale, x[b], o, y, T, work, r, J)
            jac = 2
            stored = False
        approx = coarse
        cost = 0.0
        for i in range(o, 6):
            cost += r[i] ** 2
        newton = True
        lam = 1e-3
        k = 0
        k_min = 1 if follower else 0
        while k < budget:
            rmax = 0.0
            for i in range(6):
                rmax = max(rmax, abs(r[i]))
            if (rmax <= tol[b] and k >= k_min) or (not newton and lam > 1e10):
                break
            light = rmax < _QUADRATIC
            if jac == 1 and not light:
                jac = 0
            if jac == 0:
                if light and approx:
                    sc, fnc, fmc, Fnc, hjc = _coarse_grid(s[b], fn[b], fm[b], Fn[b], has_jump, k_coarse)
                    _evaluate(y0[b], sc, fnc, fmc, Fnc, hjc, kse_inv, kbt_inv, scale, x[b], o, y, T, work, rt, J)
                    jac = 1
                else:
                    _evaluate(y0[b], s[b], fn[b], fm[b], Fn[b], has_jump, kse_inv, kbt_inv, scale, x[b], o, y, T, work, r, J)
                    jac = 2
            k += 1
            ok = False
            if newton:
                for i in range(m):
                    g[i] = -r[o + i]
                    for j in range(m):
                        A[i, j] = J[o + i, o + j]
                ok = solve_small(A[:m, :m], g[:m], dx[:m], piv[:m])
                if not ok:
                    newton = False
            if not newton:
                for i in range(m):
                    acc = 0.0
                    for q in range(o, 6):
                        acc += J[q, o + i] * r[q]
                    g[i] = -acc
                    for j in range(m):
                        acc = 0.0
                        for q in range(o, 6):
                            acc += J[q, o + i] * J[q, o + j]
                        A[i, j] = acc
                    A[i, i] += lam
                ok = solve_small(A[:m, :m], g[:m], dx[:m], piv[:m])
            if not ok:  # a singular system: counts as a rejected step
                lam *= 10.0
                continue
            for i in range(6):
                xt[i] = x[b, i]
            for i in range(m):
                xt[o + i] += dx[i]
            if light:
                _run_state(yb, sb, fnb, fmb, Fnb, has_jump, kse_inv, kbt_inv, scale, xt, ob, rt)
            else:
                _evaluate(y0[b], s[b], fn[b], fm[b], Fn[b], has_jump, kse_inv, kbt_inv, scale, xt, o, y, T, work, rt, Jt)
            ct = 0.0
            for i in range(o, 6):
                ct += rt[i] ** 2
            if ct < cost:
                for i in range(6):
                    x[b, i] = xt[i]
                    r[i] = rt[i]
                if light:  # the Jacobian at hand stays (now from an earlier x)
                    jac = 1
                else:
                    for i in range(6):
                        for j in range(o, 6):
                            J[i, j] = Jt[i, j]
                    jac = 2
                stored = light
                cost = ct
                if not newton:
                    lam = max(lam * 0.1, 1e-12)
            else:
                stored = False
                if jac == 1 and newton:  # retry with the exact Jacobian
                    jac = 0
                    approx = False
                elif newton:
                    newton = False
                else:
                    lam *= 10.0
        its[b] += k
        total = max(total, k)
        rmax = 0.0
        for i in range(6):
            rmax = max(rmax, abs(r[i]))
        conv[b] = rmax <= tol[b]
        norm[b] = rmax
        if store and not stored:
            _run_state(yb, sb, fnb, fmb, Fnb, has_jump, kse_inv, kbt_inv, scale, x[b], ob, rt)
    return total


def _coarse_factor(steps: int) -> int:
    """The largest even ``k`` dividing ``steps`` with ``steps / k >= _COARSE_STEPS`` (1: none)."""
    for k in range(steps // _COARSE_STEPS, 1, -1):
        if k % 2 == 0 and steps % k == 0:
            return k
    return 1


def _batch_size(loads, batch):
    B = batch
    for _, g in loads:
        g = np.asarray(g)
        if g.ndim == 2:
            B = max(B, g.shape[0])
    return B


def _load_measure(rod: Rod, disc: Discretization) -> np.ndarray:
    """``(B,)`` load measure ``(sum_k |F_k| s_k^2 + int |f| s^2 ds) / EI`` (``P L^2 / EI`` for a tip load).

    ``|.|`` is the sum of the absolute components, local and global frame (no
    smaller than the Euclidean norm, equal to it for a load along one axis).  It
    bounds how far a direct solve from the zero wrench has to go.
    """
    s2 = disc.s * disc.s
    lam = np.einsum("bnc,bn->b", np.abs(disc.F_nodes), s2)
    if disc.f_mid.any():
        lam += np.einsum("bnc,bn->b", np.abs(disc.f_mid), 0.5 * (s2[:, 1:] + s2[:, :-1]) * np.diff(disc.s, axis=1))
    return lam / rod.EI


def _continuation(newton, x, rows, ok, xs, cap, it, max_iter, tol):
    """Load continuation for the rows not solved by the direct attempt.

    ``rows``/``ok``/``xs``: rows tried directly, which converged, their results;
    ``cap`` (B,): largest step in the load factor t.  Returns ``(x, iterations)``;
    rows that ran out of steps or iterations keep their last load's wrench (the
    caller flags them by their residual at the full load).
    """
    B = x.shape[0]
    t = np.zeros(B)
    dt = cap.copy()
    x = np.zeros_like(x)
    x[rows[ok]] = xs[ok]
    t[rows[ok]] = 1.0
    dt[rows[~ok & (cap[rows] == 1.0)]] = 0.5  # a failed direct solve: start at half the load
    x_prev, t_prev = x.copy(), t.copy()
    while it < max_iter:
        act = np.flatnonzero((t < 1.0) & (dt >= _DT_MIN * cap))
        if act.size == 0:
            break
        t0, tn = t[act], np.minimum(t[act] + dt[act], 1.0)
        h = t0 - t_prev[act]
        w = np.divide(tn - t0, h, out=np.zeros_like(h), where=h > 0)
        xp = x[act] + w[:, None] * (x[act] - x_prev[act])  # secant predictor
        xn, its, conv, _, _ = newton(act, tn, xp, min(_STEP_ITER, max_iter - it), np.where(tn >= 1.0, tol, max(tol, _TOL_STEP)), t0 == 0.0)
        it += int(its.max(initial=0))
        acc, rej = act[conv], act[~conv]
        x_prev[acc], t_prev[acc] = x[acc], t[acc]
        x[acc], t[acc] = xn[conv], tn[conv]
        dt[acc] = np.where(its[conv] <= _STEP_ITER // 2, np.minimum(2 * dt[acc], cap[acc]), dt[acc])
        dt[rej] *= 0.5
    return x, it


def solve_cantilever(
    rod: Rod,
    loads: Sequence[Applied] = (),
    *,
    steps: int = DEFAULT_STEPS,
    guess=None,
    p0=None,
    R0=None,
    tol: float = 1e-11,
    max_iter: int = 80,
    batch: int = 1,
) -> CantileverSolution:
    """Solve the free-tip cantilever BVP for ``batch`` problems at once.

    ``guess``: optional ``(B, 6)`` base wrench ``[n0, m0]`` [N, N m] to warm-start
    (tried directly at the full load; by default a direct solve from the rows' own
    starts, for follower loads at any load, otherwise for moderate loads, and a load
    continuation from the unloaded rod beyond, see the module docstring).  ``p0`` /
    ``R0``: base pose (default origin, identity).  ``tol`` applies to the scaled tip
    residual; ``max_iter`` bounds the iterations (the most any row took, summed over the
    continuation's steps) in all.  Loads with ``gamma``
    of shape ``(B, n)`` give B different problems; ``(n,)`` shares them.
    """
    loads = list(loads)
    B = _batch_size(loads, batch)
    Fc = rod.EI / rod.L**2
    scale = np.array([Fc, Fc, Fc, Fc * rod.L, Fc * rod.L, Fc * rod.L])
    base = np.zeros((B, 18))  # the base pose; solves write the wrench entries
    base[:, 3:12] = _EYE if R0 is None else np.asarray(R0, float).reshape(-1, 9)
    if p0 is not None:
        base[:, 0:3] = np.asarray(p0, float).reshape(-1, 3)
    disc = discretize(rod, loads, B, steps)
    kse_inv, kbt_inv = rod._inverses()
    k_coarse = _coarse_factor(int(steps))

    def newton(rows, t, x, budget, tol_, start):
        """Newton / LM (:func:`_solve_rows`) for ``rows`` at load factors ``t`` (n,) from ``x`` (n, 6).

        ``t`` None: the full load; ``start`` (n,): rows from their own starts instead of ``x``.
        ``budget``: iterations; ``tol_``: scaled tolerance (scalar or (n,)).  Returns
        ``(x, iterations, converged, norm, states)``: iterations per row, or their number
        for the whole call when ``t`` is None; ``states`` (n, N+1, 18) at ``x`` for ``t`` None.
        """
        n = len(rows)
        if n == B:
            s, fn, fm, Fn, y0 = disc.s, disc.f_nodes, disc.f_mid, disc.F_nodes, base
        else:
            s, fn, fm, Fn, y0 = disc.s[rows], disc.f_nodes[rows], disc.f_mid[rows], disc.F_nodes[rows], base[rows]
        if t is not None:
            tt = np.asarray(t, dtype=float)[:, None, None]
            fn, fm, Fn = fn * tt, fm * tt, Fn * tt
        x = np.array(x, dtype=float, order="C")
        its = np.zeros(n, dtype=np.int64)
        conv = np.empty(n, dtype=np.bool_)
        norm = np.empty(n)
        out = np.empty((n, s.shape[1], 18))
        total = _solve_rows(y0, s, fn, fm, Fn, disc.has_jump, kse_inv, kbt_inv, scale, x, np.full(n, tol_) if np.ndim(tol_) == 0 else np.array(tol_, dtype=float),
                            int(budget), start, its, conv, norm, out, t is None, _REDUCED, k_coarse)
        return x, (its if t is not None else int(total)), conv, norm, out

    # A direct solve at the full load first: from the guess, or from the rows' own
    # starts (follower loads: the tip-to-base integration, any magnitude; others: linear
    # theory, where the loads are moderate, load measure <= _STEP: the common case).
    # Rows left over continue in t (all loads x t) from the unloaded rod, whose
    # solution is the zero wrench, so the iteration follows the physical branch:
    # a step raises the load measure by at most _STEP, starts from a secant
    # predictor and has _STEP_ITER iterations; it is halved when it fails and
    # doubled (up to the cap) when it converged within half of them.
    x = np.zeros((B, 6)) if guess is None else np.array(guess, dtype=float).reshape(B, 6) / scale
    it = 0
    kinds = np.empty(B, dtype=np.int64)
    if guess is None and _load_kinds(disc.f_nodes, disc.f_mid, disc.F_nodes, kinds) == B:  # all from the follower start (any load)
        cap = None
        rows = np.arange(B)
    else:
        cap = np.minimum(1.0, _STEP / np.maximum(_load_measure(rod, disc), 1e-300))
        rows = np.arange(B) if guess is not None or cap.min() == 1.0 else np.flatnonzero((cap == 1.0) | (kinds == _LOCAL))
    ok = np.zeros(0, dtype=bool)
    if rows.size:
        xs, it, ok, norm, states = newton(rows, None, x if rows.size == B else x[rows], max_iter // 2, tol, np.full(rows.size, guess is None))
    if rows.size == B and ok.sum() == B:
        x = xs
        sol = RodSolution(rod=rod, s=disc.s, y=states)
    else:
        if cap is None:
            cap = np.minimum(1.0, _STEP / np.maximum(_load_measure(rod, disc), 1e-300))
        x, it = _continuation(newton, x, rows, ok, xs if rows.size else x, cap, it, max_iter, tol)
        sol = disc.run(rod, base_state(x[:, :3] * scale[:3], x[:, 3:] * scale[3:], base[:, 0:3], base[:, 3:12]))
        norm = np.max(np.abs(sol.tip_wrench / scale), axis=1)
    X = x * scale
    converged = norm <= max(tol, 1e-9)
    return CantileverSolution(solution=sol, n0=X[:, :3], m0=X[:, 3:], residual=norm, iterations=it, converged=converged)
