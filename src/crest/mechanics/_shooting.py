"""Shooting solution of the free-tip cantilever (eq. 3.1: ``n(L) = m(L) = 0``).

Unknowns are the base wrench ``[n0, m0]`` (global frame), scaled to order one
(force by ``EI/L^2``, moment by ``EI/L``), and so are the tip residuals.  The
loads are discretized once; the whole Levenberg-Marquardt iteration (lambda / 10
on success, x 10 on failure) runs compiled (:func:`_lm`): every trial is ONE
integration of the state and six tangent columns (the variational equations,
``crest.mechanics._kernel``), which gives the tip wrench and its Jacobian in the
base wrench together, so an accepted trial already carries its Jacobian.  (Until
issue 17 the Jacobian was six forward differences, one numpy-driven batch of
``7 B`` rods per iteration; the converged wrenches agree to ~1e-12 relative and
the iteration counts are the same, tests/mechanics/test_sensitivities.py.)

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
common case, unchanged: one solve of ~5 iterations), beyond it it follows the
load from the unloaded rod (load factor t, loads x t) in steps of at most
``_STEP``, each from a secant predictor, halved on failure and doubled when
easy.  That path stays on the physical branch (the one reached by loading the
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

from ._kernel import TANGENT_SIZE, _wrench_seed, tip_tangent_row
from ._rod import DEFAULT_STEPS, Applied, Discretization, Rod, RodSolution, base_state, discretize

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
def _residual_jacobian(y0, s, fn, fm, Fn, has_jump, kse_inv, kbt_inv, scale, x, y, T, work, r, J):
    """Scaled tip wrench ``r`` (6,) and its Jacobian ``J`` (6, 6) in the scaled base wrench ``x`` (6,).

    One integration of the state and six tangent columns (the variational
    equations, seeded with the unit base force / moment components).  ``y0``
    (18,) carries the base pose; its wrench entries are overwritten with
    ``x * scale``.
    """
    for i in range(6):
        y0[12 + i] = x[i] * scale[i]
    _wrench_seed(y0[3:12], T)
    tip_tangent_row(y0, s, fn, fm, Fn, has_jump, kse_inv, kbt_inv, y, T, work)
    for i in range(6):
        r[i] = y[12 + i] / scale[i]
    for c in range(6):
        for k in range(3):
            J[k, c] = (y[3 + 3 * k] * T[c, 3] + y[4 + 3 * k] * T[c, 4] + y[5 + 3 * k] * T[c, 5]) * scale[c] / scale[k]
            J[3 + k, c] = (y[3 + 3 * k] * T[c, 6] + y[4 + 3 * k] * T[c, 7] + y[5 + 3 * k] * T[c, 8]) * scale[c] / scale[3 + k]


@njit(cache=True)
def _solve6(A, b, out):
    """``out = A^-1 b`` for a 6x6 ``A`` (Gaussian elimination, partial pivoting; ``A``, ``b`` overwritten)."""
    n = 6
    for k in range(n):
        piv = k
        best = abs(A[k, k])
        for i in range(k + 1, n):
            if abs(A[i, k]) > best:
                best = abs(A[i, k])
                piv = i
        if piv != k:
            for j in range(n):
                A[k, j], A[piv, j] = A[piv, j], A[k, j]
            b[k], b[piv] = b[piv], b[k]
        for i in range(k + 1, n):
            f = A[i, k] / A[k, k]
            for j in range(k, n):
                A[i, j] -= f * A[k, j]
            b[i] -= f * b[k]
    for i in range(n - 1, -1, -1):
        acc = b[i]
        for j in range(i + 1, n):
            acc -= A[i, j] * out[j]
        out[i] = acc / A[i, i]


@njit(cache=True)
def _lm(y0, s, fn, fm, Fn, has_jump, kse_inv, kbt_inv, scale, x, tol, budget, its, conv):
    """Levenberg-Marquardt on the scaled tip wrench of every row, in place on ``x`` (n, 6).

    The batch logic of the former numpy loop: an iteration steps every active
    row (residual above ``tol``); the loop ends when no row is active or every
    active row has stalled (lambda > 1e10), or after ``budget`` iterations.
    ``its`` (n,) counts each row's iterations, ``conv`` flags convergence;
    returns the number of iterations of the whole batch.
    """
    n = x.shape[0]
    work = np.empty((5, 1, 18))
    y = np.empty(18)
    T = np.empty((6, TANGENT_SIZE))
    r = np.empty((n, 6))
    J = np.empty((n, 6, 6))
    cost = np.empty(n)
    lam = np.full(n, 1e-3)
    rt = np.empty(6)
    Jt = np.empty((6, 6))
    A = np.empty((6, 6))
    g = np.empty(6)
    dx = np.empty(6)
    xt = np.empty(6)
    active = np.zeros(n, dtype=np.bool_)
    for b in range(n):
        _residual_jacobian(y0[b], s[b], fn[b], fm[b], Fn[b], has_jump, kse_inv, kbt_inv, scale, x[b], y, T, work, r[b], J[b])
        c = 0.0
        for i in range(6):
            c += r[b, i] ** 2
        cost[b] = c
    total = 0
    for _ in range(budget):
        any_active = False
        all_stalled = True
        for b in range(n):
            rmax = 0.0
            for i in range(6):
                rmax = max(rmax, abs(r[b, i]))
            active[b] = rmax > tol[b]
            if active[b]:
                any_active = True
                if not lam[b] > 1e10:
                    all_stalled = False
        if not any_active or all_stalled:
            break
        total += 1
        for b in range(n):
            if not active[b]:
                continue
            its[b] += 1
            for i in range(6):
                acc = 0.0
                for k in range(6):
                    acc += J[b, k, i] * r[b, k]
                g[i] = -acc
                for j in range(6):
                    acc = 0.0
                    for k in range(6):
                        acc += J[b, k, i] * J[b, k, j]
                    A[i, j] = acc
                A[i, i] += lam[b]
            _solve6(A, g, dx)
            for i in range(6):
                xt[i] = x[b, i] + dx[i]
            _residual_jacobian(y0[b], s[b], fn[b], fm[b], Fn[b], has_jump, kse_inv, kbt_inv, scale, xt, y, T, work, rt, Jt)
            ct = 0.0
            for i in range(6):
                ct += rt[i] ** 2
            if ct < cost[b]:
                for i in range(6):
                    x[b, i] = xt[i]
                    r[b, i] = rt[i]
                    for j in range(6):
                        J[b, i, j] = Jt[i, j]
                cost[b] = ct
                lam[b] = max(lam[b] * 0.1, 1e-12)
            else:
                lam[b] *= 10.0
    for b in range(n):
        rmax = 0.0
        for i in range(6):
            rmax = max(rmax, abs(r[b, i]))
        conv[b] = rmax <= tol[b]
    return total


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
        xn, its, conv = newton(act, tn, xp, min(_STEP_ITER, max_iter - it), np.where(tn >= 1.0, tol, max(tol, _TOL_STEP)))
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
    (tried directly at the full load; by default a direct solve from zero for
    moderate loads and a load continuation from the unloaded rod beyond, see the
    module docstring).  ``p0`` / ``R0``: base pose (default origin, identity).
    ``tol`` applies to the scaled tip residual; ``max_iter`` bounds the batched
    iterations (one integration of B rods with six tangent columns each) in all.  Loads with ``gamma``
    of shape ``(B, n)`` give B different problems; ``(n,)`` shares them.
    """
    loads = list(loads)
    B = _batch_size(loads, batch)
    Fc = rod.EI / rod.L**2
    scale = np.array([Fc, Fc, Fc, Fc * rod.L, Fc * rod.L, Fc * rod.L])
    p0b = np.zeros((B, 3)) if p0 is None else np.broadcast_to(np.asarray(p0, float).reshape(-1, 3), (B, 3))
    R0b = np.tile(np.eye(3).ravel(), (B, 1)) if R0 is None else np.broadcast_to(np.asarray(R0, float).reshape(-1, 9), (B, 9))
    disc = discretize(rod, loads, B, steps)
    kse_inv, kbt_inv = rod._inverses()

    def newton(rows, t, x, budget, tol_):
        """Damped Newton / LM for ``rows`` at load factors ``t`` (n,) from ``x`` (n, 6).

        ``t`` None: the full load.  ``budget``: iterations; ``tol_``: scaled tolerance
        (scalar or (n,)).  Stops when every row has converged or stalled (lambda >
        1e10).  Returns ``(x, iterations, converged)``: iterations per row, or
        their number for the whole call when ``t`` is None.
        """
        n = len(rows)
        if n == B:
            s, fn, fm, Fn, p, R = disc.s, disc.f_nodes, disc.f_mid, disc.F_nodes, p0b, R0b
        else:
            s, fn, fm, Fn, p, R = disc.s[rows], disc.f_nodes[rows], disc.f_mid[rows], disc.F_nodes[rows], p0b[rows], R0b[rows]
        if t is not None:
            tt = np.asarray(t, dtype=float)[:, None, None]
            fn, fm, Fn = fn * tt, fm * tt, Fn * tt
        y0 = np.zeros((n, 18))
        y0[:, 0:3] = p
        y0[:, 3:12] = R
        x = np.array(x, dtype=float, order="C")
        its = np.zeros(n, dtype=np.int64)
        conv = np.zeros(n, dtype=np.bool_)
        total = _lm(y0, np.ascontiguousarray(s), np.ascontiguousarray(fn), np.ascontiguousarray(fm), np.ascontiguousarray(Fn),
                    disc.has_jump, kse_inv, kbt_inv, scale, x, np.broadcast_to(np.asarray(tol_, dtype=float), (n,)).copy(),
                    int(budget), its, conv)
        return x, (its if t is not None else int(total)), conv

    # A direct solve at the full load first, from the guess or from zero where
    # the loads are moderate (load measure <= _STEP: the common case).  Rows
    # left over continue in t (all loads x t) from the unloaded rod, whose
    # solution is the zero wrench, so the iteration follows the physical branch:
    # a step raises the load measure by at most _STEP, starts from a secant
    # predictor and has _STEP_ITER iterations; it is halved when it fails and
    # doubled (up to the cap) when it converged within half of them.
    cap = np.minimum(1.0, _STEP / np.maximum(_load_measure(rod, disc), 1e-300))
    x = np.zeros((B, 6)) if guess is None else np.array(guess, dtype=float).reshape(B, 6) / scale
    it = 0
    rows = np.arange(B) if guess is not None or cap.min() == 1.0 else np.flatnonzero(cap == 1.0)
    ok = np.zeros(0, dtype=bool)
    if rows.size:
        xs, it, ok = newton(rows, None, x if rows.size == B else x[rows], max_iter // 2, tol)
    if rows.size == B and ok.all():
        x = xs
    else:
        x, it = _continuation(newton, x, rows, ok, xs if rows.size else x, cap, it, max_iter, tol)
    X = x * scale
    sol = disc.run(rod, base_state(X[:, :3], X[:, 3:], p0b, R0b))
    norm = np.max(np.abs(sol.tip_wrench / scale), axis=1)
    converged = norm <= max(tol, 1e-9)
    return CantileverSolution(solution=sol, n0=X[:, :3], m0=X[:, 3:], residual=norm, iterations=it, converged=converged)
