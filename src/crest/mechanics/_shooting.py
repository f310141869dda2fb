"""Shooting solution of the free-tip cantilever (eq. 3.1: ``n(L) = m(L) = 0``).

Unknowns are the base wrench ``[n0, m0]`` (global frame), scaled to order one
(force by ``EI/L^2``, moment by ``EI/L``), and so are the tip residuals.  The
loads are discretized once; every iteration is ONE compiled integration of
``7 B`` rods: the trial point and its six forward-difference perturbations for
each of the B problems, so an accepted trial already carries its Jacobian.
Levenberg-Marquardt damping (lambda / 10 on success, x 10 on failure) makes the
iteration converge from a zero guess over the dissertation's load range (up to
9 N on the 0.2 m and 5 N on the 0.3 m, 1.4 mm steel rod, a follower load
anywhere: P L^2 / EI up to ~12) and quadratically near the solution; load
continuation takes over when the direct iteration stalls.  Beyond that (e.g.
9 N at the tip of the 0.3 m rod, P L^2 / EI = 21, the rod curling past 180
degrees) pass a ``guess``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ._rod import DEFAULT_STEPS, Applied, Rod, RodSolution, base_state, discretize

_EPS = 1e-7  # forward-difference step in scaled units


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

    ``guess``: optional ``(B, 6)`` base wrench ``[n0, m0]`` to warm-start (zero by
    default).  ``p0`` / ``R0``: base pose (default origin, identity).  ``tol``
    applies to the scaled tip residual.  Loads with ``gamma`` of shape
    ``(B, n)`` give B different problems; ``(n,)`` shares them.
    """
    loads = list(loads)
    B = _batch_size(loads, batch)
    Fc = rod.EI / rod.L**2
    scale = np.array([Fc, Fc, Fc, Fc * rod.L, Fc * rod.L, Fc * rod.L])
    x = np.zeros((B, 6)) if guess is None else np.array(guess, dtype=float).reshape(B, 6) / scale
    p0b = np.zeros((B, 3)) if p0 is None else np.broadcast_to(np.asarray(p0, float).reshape(-1, 3), (B, 3))
    R0b = np.tile(np.eye(3).ravel(), (B, 1)) if R0 is None else np.broadcast_to(np.asarray(R0, float).reshape(-1, 9), (B, 9))
    disc = discretize(rod, loads, B, steps)
    disc7 = disc.repeat(7)
    p07, R07 = np.repeat(p0b, 7, axis=0), np.repeat(R0b, 7, axis=0)
    pert = np.vstack([np.zeros(6), _EPS * np.eye(6)])  # (7, 6)

    def newton(d7, x, budget):
        """Damped Newton / LM from ``x`` on discretization ``d7``; returns (x, iterations)."""

        def evaluate(xs):
            """Residual (B, 6) and Jacobian (B, 6, 6) at scaled base wrenches ``xs``."""
            X = (xs[:, None, :] + pert).reshape(-1, 6) * scale
            sol = d7.run(rod, base_state(X[:, :3], X[:, 3:], p07, R07))
            Rz = (sol.tip_wrench / scale).reshape(B, 7, 6)
            return Rz[:, 0], (Rz[:, 1:] - Rz[:, :1]).transpose(0, 2, 1) / _EPS

        r, J = evaluate(x)
        cost = np.sum(r**2, axis=1)
        lam = np.full(B, 1e-3)
        it = 0
        while it < budget:
            active = np.max(np.abs(r), axis=1) > tol
            if not active.any():
                break
            it += 1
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
            if np.all(lam[active] > 1e10):
                break
        return x, it, np.max(np.abs(r), axis=1) <= tol

    x1, it, ok = newton(disc7, x, max_iter // 2)
    if not ok.all():
        # load continuation from the unloaded rod for the hard cases (large follower loads)
        xc = np.zeros_like(x)
        for t in (0.25, 0.5, 0.75, 1.0):
            xc, k, _ = newton(disc7.scaled(t), xc, max_iter // 8)
            it += k
        x = np.where(ok[:, None], x1, xc)
    else:
        x = x1
    X = x * scale
    sol = disc.run(rod, base_state(X[:, :3], X[:, 3:], p0b, R0b))
    norm = np.max(np.abs(sol.tip_wrench / scale), axis=1)
    return CantileverSolution(solution=sol, n0=X[:, :3], m0=X[:, 3:], residual=norm, iterations=it, converged=norm <= max(tol, 1e-9))
