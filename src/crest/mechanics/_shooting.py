"""Shooting solution of the free-tip cantilever (eq. 3.1: ``n(L) = m(L) = 0``).

Unknowns are the base wrench ``[n0, m0]`` (global frame).  Residuals are
scaled to order one (force by ``EI/L^2``, moment by ``EI/L``).  Each Newton
iteration costs one batched integration of ``7 B`` rods (forward differences
for all six unknowns of all B problems at once); a Levenberg-Marquardt damping
with step acceptance makes the iteration converge from a zero guess over the
dissertation's load range (up to ~9 N on 0.2-0.3 m, 1.4 mm steel rods).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ._rod import DEFAULT_STEPS, Applied, Rod, RodSolution, base_state, integrate


@dataclass
class CantileverSolution:
    """Result of :func:`solve_cantilever` for B problems."""

    solution: RodSolution  # the rods at the solved base wrench
    n0: np.ndarray  # (B, 3) base force [N]
    m0: np.ndarray  # (B, 3) base moment [N m]
    residual: np.ndarray  # (B,) max |scaled tip wrench|
    iterations: int
    converged: np.ndarray  # (B,) bool


def _tile_loads(loads, B, reps):
    """Repeat each problem's load parameters ``reps`` times (row b -> rows b*reps ...)."""
    out = []
    for ld, g in loads:
        g = np.asarray(g, dtype=float)
        if g.ndim == 2 and g.shape[0] == B and B > 1:
            g = np.repeat(g, reps, axis=0)
        out.append((ld, g))
    return out


def solve_cantilever(
    rod: Rod,
    loads: Sequence[Applied] = (),
    *,
    steps: int = DEFAULT_STEPS,
    guess=None,
    p0=None,
    R0=None,
    tol: float = 1e-11,
    max_iter: int = 60,
    batch: int = 1,
) -> CantileverSolution:
    """Solve the free-tip cantilever BVP for ``batch`` problems at once.

    ``guess``: optional ``(B, 6)`` base wrench to warm-start (zero by default).
    ``p0``/``R0``: base pose (default origin, identity).  ``tol`` applies to the
    scaled tip residual.  Loads with ``gamma`` of shape ``(B, n)`` give B
    different problems; ``(n,)`` shares them.
    """
    loads = list(loads)
    B = batch
    for _, g in loads:
        g = np.asarray(g)
        if g.ndim == 2:
            B = max(B, g.shape[0])
    Fc = rod.EI / rod.L**2
    scale = np.array([Fc, Fc, Fc, Fc * rod.L, Fc * rod.L, Fc * rod.L])
    x = np.zeros((B, 6)) if guess is None else np.array(guess, dtype=float).reshape(B, 6) / scale
    p0b = None if p0 is None else np.broadcast_to(np.asarray(p0, float).reshape(-1, 3), (B, 3))
    R0b = None if R0 is None else np.broadcast_to(np.asarray(R0, float).reshape(-1, 9), (B, 9))
    fd_loads = _tile_loads(loads, B, 7)
    eps = 1e-6
    lam = np.full(B, 1e-3)

    def residual(xs, ld, reps):
        w = xs * scale
        pp = None if p0b is None else np.repeat(p0b, reps, axis=0)
        RR = None if R0b is None else np.repeat(R0b, reps, axis=0)
        sol = integrate(rod, base_state(w[:, :3], w[:, 3:], pp, RR), ld, steps)
        return sol, sol.tip_wrench / scale

    sol, r = residual(x, loads if B == 1 else _tile_loads(loads, B, 1), 1)
    norm = np.max(np.abs(r), axis=1)
    it = 0
    while it < max_iter and np.any(norm > tol):
        it += 1
        # one batched integration: base point and 6 perturbations per problem
        X = np.repeat(x, 7, axis=0).reshape(B, 7, 6)
        X[:, 1:, :] += eps * np.eye(6)
        _, RX = residual(X.reshape(-1, 6), fd_loads, 7)
        RX = RX.reshape(B, 7, 6)
        Jm = (RX[:, 1:, :] - RX[:, :1, :]).transpose(0, 2, 1) / eps  # (B, 6res, 6x)
        r0 = RX[:, 0, :]
        JtJ = Jm.transpose(0, 2, 1) @ Jm
        g = np.einsum("bji,bj->bi", Jm, r0)
        accepted = np.zeros(B, dtype=bool)
        for _ in range(12):
            A = JtJ + lam[:, None, None] * np.eye(6)
            dx = -np.linalg.solve(A, g[..., None])[..., 0]
            active = norm > tol
            xt = np.where(active[:, None], x + dx, x)
            sol_t, rt = residual(xt, loads if B == 1 else _tile_loads(loads, B, 1), 1)
            nt = np.max(np.abs(rt), axis=1)
            better = (np.sum(rt**2, axis=1) < np.sum(r**2, axis=1)) & active
            x = np.where(better[:, None], xt, x)
            r = np.where(better[:, None], rt, r)
            norm = np.where(better, nt, norm)
            lam = np.where(better, np.maximum(lam / 10, 1e-12), np.where(active, lam * 10, lam))
            accepted |= better | ~active
            if np.all(accepted):
                break
        if not np.any(accepted & (norm > tol)) and not np.all(accepted):
            break
    sol, r = residual(x, loads if B == 1 else _tile_loads(loads, B, 1), 1)
    norm = np.max(np.abs(r), axis=1)
    w = x * scale
    return CantileverSolution(solution=sol, n0=w[:, :3], m0=w[:, 3:], residual=norm, iterations=it, converged=norm <= max(tol, 1e-9))
