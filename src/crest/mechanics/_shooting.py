"""Shooting solution of the free-tip cantilever (eq. 3.1: ``n(L) = m(L) = 0``).

Unknowns are the base wrench ``[n0, m0]`` (global frame), scaled to order one
(force by ``EI/L^2``, moment by ``EI/L``), and so are the tip residuals.  The
loads are discretized once; every iteration is ONE compiled integration of
``7 B`` rods: the trial point and its six forward-difference perturbations for
each of the B problems, so an accepted trial already carries its Jacobian.
Levenberg-Marquardt damping (lambda / 10 on success, x 10 on failure) converges
quadratically near the solution.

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

from ._rod import DEFAULT_STEPS, Applied, Discretization, Rod, RodSolution, base_state, discretize

_EPS = 1e-7  # forward-difference step in scaled units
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
    iterations (one integration of 7 B rods each) in all.  Loads with ``gamma``
    of shape ``(B, n)`` give B different problems; ``(n,)`` shares them.
    """
    loads = list(loads)
    B = _batch_size(loads, batch)
    Fc = rod.EI / rod.L**2
    scale = np.array([Fc, Fc, Fc, Fc * rod.L, Fc * rod.L, Fc * rod.L])
    p0b = np.zeros((B, 3)) if p0 is None else np.broadcast_to(np.asarray(p0, float).reshape(-1, 3), (B, 3))
    R0b = np.tile(np.eye(3).ravel(), (B, 1)) if R0 is None else np.broadcast_to(np.asarray(R0, float).reshape(-1, 9), (B, 9))
    disc = discretize(rod, loads, B, steps)
    disc7 = disc.repeat(7)
    pert = np.vstack([np.zeros(6), _EPS * np.eye(6)])  # (7, 6)
    p07, R07 = np.repeat(p0b, 7, axis=0), np.repeat(R0b, 7, axis=0)

    def newton(rows, t, x, budget, tol_):
        """Damped Newton / LM for ``rows`` at load factors ``t`` (n,) from ``x`` (n, 6).

        ``t`` None: the full load.  ``budget``: iterations; ``tol_``: scaled tolerance
        (scalar or (n,)).  Stops when every row has converged or stalled (lambda >
        1e10).  Returns ``(x, iterations, converged)``: iterations per row, or
        their number for the whole call when ``t`` is None.
        """
        n = len(rows)
        if t is None and n == B:  # the whole batch at full load: no copies
            d7, p7, R7 = disc7, p07, R07
        else:
            idx7 = (rows[:, None] * 7 + np.arange(7)).ravel()
            t7 = np.ones((7 * n, 1, 1)) if t is None else np.repeat(t, 7)[:, None, None]
            d7 = Discretization(disc7.s[idx7], disc7.f_nodes[idx7] * t7, disc7.f_mid[idx7] * t7, disc7.F_nodes[idx7] * t7, disc7.has_jump)
            p7, R7 = p07[idx7], R07[idx7]

        def evaluate(xs):
            """Residual (n, 6) and Jacobian (n, 6, 6) at scaled base wrenches ``xs``."""
            X = (xs[:, None, :] + pert).reshape(-1, 6) * scale
            sol = d7.run(rod, base_state(X[:, :3], X[:, 3:], p7, R7))
            Rz = (sol.tip_wrench / scale).reshape(n, 7, 6)
            return Rz[:, 0], (Rz[:, 1:] - Rz[:, :1]).transpose(0, 2, 1) / _EPS

        r, J = evaluate(x)
        cost = np.sum(r**2, axis=1)
        lam = np.full(n, 1e-3)
        its = np.zeros(n, dtype=int) if t is not None else 0  # per row only when continuing
        for _ in range(budget):
            active = np.max(np.abs(r), axis=1) > tol_
            if not active.any() or np.all(lam[active] > 1e10):
                break
            its += active if t is not None else 1
            JtJ = J.transpose(0, 2, 1) @ J
            g = np.einsum("bji,bj->bi", J, r)
            dx = -np.linalg.solve(JtJ + lam[:, None, None] * np.eye(6), g[..., None])[..., 0]
            xt = np.where(active[:, None], x + dx, x)
            rt, Jt = evaluate(xt)
            ct = np.sum(rt**2, axis=1)
            better = active & (ct < cost)
            x = np.where(better[:, None], xt, x)
            r = np.where(better[:, None], rt, r)
            J = np.where(better[:, None, None], Jt, J)
            cost = np.where(better, ct, cost)
            lam = np.where(better, np.maximum(lam * 0.1, 1e-12), np.where(active, lam * 10, lam))
        return x, its, np.max(np.abs(r), axis=1) <= tol_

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
