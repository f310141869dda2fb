"""Data-driven starting points: a linear fit of the measured tangent angles.

For a planar rod with loads normal to it and a free tip, the bending moment at
``s`` is the moment of the distal loads about ``p(s)``:
``m_y(s) = sum_{mu_k > s} [(p(mu_k) - p(s)) x F_k]_y`` with ``F_k = a_k nu(mu_k)``
(``nu`` the local x direction), and the tangent angle is
``theta(s) = theta_0 + (1/EI) int_0^s m_y``.  Evaluating ``p`` and ``nu`` on the
*measured* shape makes this linear in the amplitudes ``a_k`` (and
``theta_0``) for given locations -- large deflection included -- so every
candidate set of locations on a grid is one small linear least-squares
problem, all solved at once.  The best few (kept apart) seed the nonlinear fit;
distributed loads (Fourier) get the same linear fit on their coefficients.
"""

from __future__ import annotations

import functools
import itertools

import numpy as np


def _cumtrapz(y, x, axis=-1):
    y = np.moveaxis(y, axis, -1)
    d = np.diff(x)
    c = np.concatenate([np.zeros(y.shape[:-1] + (1,)), np.cumsum(0.5 * (y[..., 1:] + y[..., :-1]) * d, axis=-1)], axis=-1)
    return np.moveaxis(c, -1, axis)


class AngleData:
    """Chord angles of a planar (x-z) measured shape: ``theta = atan2(dx, dz)``."""

    def __init__(self, q, s, EI):
        q = np.asarray(q, dtype=float)
        self.q, self.s, self.EI = q, np.asarray(s, dtype=float), EI
        d = np.diff(q, axis=0)
        self.theta_c = np.unwrap(np.arctan2(d[:, 0], d[:, 2]))
        self.s_c = 0.5 * (self.s[1:] + self.s[:-1])
        # angle at the data points (for nu(mu)) by interpolation of chord angles
        self.theta_p = np.interp(self.s, self.s_c, self.theta_c)

    def _at_chords(self, cum):
        # cumulative integrals at the data points -> chord midpoints
        return 0.5 * (cum[..., 1:] + cum[..., :-1])

    def point_basis(self, mu):
        """``(M, n_chords)``: angle change at the chords per newton at each ``mu`` (M,)."""
        mu = np.asarray(mu, dtype=float)
        px = np.interp(mu, self.s, self.q[:, 0])
        pz = np.interp(mu, self.s, self.q[:, 2])
        th = np.interp(mu, self.s, self.theta_p)
        h = (pz[:, None] - self.q[None, :, 2]) * np.cos(th)[:, None] + (px[:, None] - self.q[None, :, 0]) * np.sin(th)[:, None]
        h = np.where(self.s[None, :] < mu[:, None], h, 0.0)
        return self._at_chords(_cumtrapz(h, self.s)) / self.EI

    def distributed_basis(self, phi):
        """``(J, n_chords)`` for distributed loads with shape functions ``phi`` (J, N) at the data points."""
        q, s = self.q, self.s
        c, sn = np.cos(self.theta_p), np.sin(self.theta_p)
        # m_j(s_i) = int_{s_i}^L [(p(t) - p(s_i)) x nu(t)]_y phi_j(t) dt
        #          = int_{s_i}^L (pz(t) c(t) + px(t) sn(t)) phi_j dt - pz(s_i) int c phi_j - px(s_i) int sn phi_j
        def tail(f):  # int_{s_i}^L f dt for all i
            cum = _cumtrapz(f, s)
            return cum[..., -1:] - cum

        A = tail(phi * (q[:, 2] * c + q[:, 0] * sn))
        Bc = tail(phi * c)
        Bs = tail(phi * sn)
        m = A - q[None, :, 2] * Bc - q[None, :, 0] * Bs
        return self._at_chords(_cumtrapz(m, s)) / self.EI


@functools.lru_cache(maxsize=8)
def _combos(M: int, K: int) -> np.ndarray:
    """``(C, K)`` all ``K``-subsets of ``range(M)`` in lexicographic order (read-only, cached)."""
    if K == 0:
        c = np.zeros((1, 0), dtype=int)  # the one empty subset
    else:
        c = np.fromiter(itertools.chain.from_iterable(itertools.combinations(range(M), K)), dtype=int).reshape(-1, K)
    c.flags.writeable = False
    return c


def point_load_starts(data: AngleData, L: float, K: int, *, spacing=None, min_sep=0.006, n_starts=3, exclude=0.01):
    """Up to ``n_starts`` ``(mu (K,), a (K,), theta0, rss)`` for K point loads, best first.

    Candidate locations on a grid of ``spacing`` [m] over ``[0.01 L, L]``; pairs
    closer than ``min_sep`` are skipped (overlapping loads make the problem
    singular).  Starts differ by more than ``exclude`` [m] in some location.
    """
    if spacing is None:
        spacing = 0.002 if K <= 2 else 0.004
    grid = np.arange(max(0.01 * L, spacing), L + 1e-12, spacing)
    if grid[-1] < L - 1e-9:
        grid = np.append(grid, L)
    G = data.point_basis(grid)  # (M, C)
    y = data.theta_c
    nc = y.size
    one = np.ones(nc)
    M = G @ G.T
    g1 = G @ one
    gy = G @ y
    yy = y @ y
    sy = one @ y
    combos = _combos(len(grid), K)
    combos = combos[np.all(np.diff(grid[combos], axis=1) >= min_sep, axis=1)]
    if combos.size == 0:
        return []
    n = K + 1
    A = np.empty((len(combos), n, n))
    b = np.empty((len(combos), n))
    A[:, 0, 0] = nc
    b[:, 0] = sy
    for i in range(K):
        ci = combos[:, i]
        A[:, 0, i + 1] = A[:, i + 1, 0] = g1[ci]
        b[:, i + 1] = gy[ci]
        for j in range(K):
            A[:, i + 1, j + 1] = M[ci, combos[:, j]]
    A += 1e-14 * np.trace(A, axis1=1, axis2=2)[:, None, None] * np.eye(n)
    sol = np.linalg.solve(A, b[..., None])[..., 0]
    rss = yy - np.einsum("ci,ci->c", b, sol)
    order = np.argsort(rss)
    starts = []
    for c in order:
        mu = grid[combos[c]]
        if any(np.max(np.abs(mu - s0[0])) <= exclude for s0 in starts):
            continue
        starts.append((mu, sol[c, 1:], sol[c, 0], rss[c]))
        if len(starts) >= n_starts:
            break
    return starts


def fourier_start(data: AngleData, L: float, n_terms: int, ridge=1e-6):
    """In-plane Fourier coefficients ``(a^x (N+1), b^x (N))`` [N/m] and ``theta0`` fitted linearly."""
    s = data.s
    k = np.arange(1, n_terms + 1)
    phi = np.concatenate([np.ones((1, s.size)), np.sin(np.pi / L * k[:, None] * s), np.cos(np.pi / L * k[:, None] * s)])
    G = data.distributed_basis(phi)  # (2N+1, C)
    Am = np.concatenate([np.ones((1, G.shape[1])), G]).T
    AtA = Am.T @ Am
    reg = ridge * np.trace(AtA) / AtA.shape[0] * np.eye(AtA.shape[0])
    reg[0, 0] = 0.0
    c = np.linalg.solve(AtA + reg, Am.T @ data.theta_c)
    return c[1 : n_terms + 2], c[n_terms + 2 :], c[0]
