"""The static Cosserat rod: material, batched fixed-step integration, sampling.

Integration is classical RK4 (order 4) on a grid that has a node at every
load knot (point-load location, Gaussian edge).  The rod is split at the knots
into segments of ``steps`` equal RK4 steps each, so the grid moves smoothly with
the load parameters: finite differences through it are clean derivatives, not
adaptive-step noise.  Error decreases as ``steps**-4``; the trade-off is
tabulated in ``benchmarks/README.md`` (``DEFAULT_STEPS`` keeps the tip position
within ~1e-7 L of the converged value over the dissertation's load range).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Sequence

import numpy as np
from numba import njit

from ._kernel import STATE_SIZE, integrate_rk4
from ._loads import Dirac, Gaussian, Reversed, _NoDistributed

DEFAULT_STEPS = 48


@dataclass(frozen=True)
class Rod:
    """A straight, uniform, isotropic rod (SI units).

    ``L`` length [m], ``E`` Young's and ``G`` shear modulus [Pa], ``A`` area
    [m^2], ``I`` second moment [m^4], ``J`` polar moment [m^4].
    ``Kse = diag(GA, GA, EA)`` and ``Kbt = diag(EI, EI, GJ)`` (eq. 1.3).
    """

    L: float
    E: float
    G: float
    A: float
    I: float
    J: float

    @classmethod
    def circular(cls, L: float, diameter: float, E: float, G: float) -> "Rod":
        r = diameter / 2
        return cls(L=L, E=E, G=G, A=np.pi * r**2, I=np.pi * r**4 / 4, J=np.pi * r**4 / 2)

    @property
    def Kse(self) -> np.ndarray:
        return np.diag([self.G * self.A, self.G * self.A, self.E * self.A])

    @property
    def Kbt(self) -> np.ndarray:
        return np.diag([self.E * self.I, self.E * self.I, self.G * self.J])

    @property
    def EI(self) -> float:
        return self.E * self.I

    @cached_property
    def _inv(self):
        return (
            np.array([1 / (self.G * self.A), 1 / (self.G * self.A), 1 / (self.E * self.A)]),
            np.array([1 / (self.E * self.I), 1 / (self.E * self.I), 1 / (self.G * self.J)]),
        )

    def _inverses(self):
        """``(diag(Kse)^-1, diag(Kbt)^-1)`` as (3,) arrays (cached)."""
        return self._inv


Applied = tuple  # (parameterization, gamma)


def _batched_gamma(load, gamma, B):
    """``gamma`` as ``(B, load.n_params)`` (a single row is broadcast); ValueError on any other shape."""
    g = np.asarray(gamma, dtype=float)
    if g.ndim == 1:
        g = g[None, :]
    if g.shape[-1] != load.n_params:
        raise ValueError(f"expected {load.n_params} load parameters, got {g.shape[-1]}")
    if g.shape[0] == 1 and B > 1:
        g = np.broadcast_to(g, (B, g.shape[1]))
    if g.ndim != 2 or g.shape[0] != B:
        raise ValueError(f"load parameters of shape {g.shape} for {B} rods")
    return g


def _frame_col(load) -> int:
    if load.frame == "local":
        return 0
    if load.frame == "global":
        return 3
    raise ValueError(f"unknown load frame {load.frame!r}")


def build_grid(L: float, knots: np.ndarray, steps: int):
    """Grid ``(B, (K+1) steps + 1)`` with ``steps`` equal steps between sorted knots.

    Returns ``(s, order)``: ``order[b]`` sorts row ``b``'s knots; sorted knot
    ``i`` sits at node ``(i + 1) * steps``.
    """
    B, K = knots.shape
    order = np.argsort(knots, axis=1, kind="stable")
    ks = np.take_along_axis(knots, order, axis=1)
    edges = np.concatenate([np.zeros((B, 1)), ks, np.full((B, 1), L)], axis=1)
    t = np.arange(steps) / steps
    seg = edges[:, :-1, None] + (edges[:, 1:] - edges[:, :-1])[:, :, None] * t
    s = np.concatenate([seg.reshape(B, -1), np.full((B, 1), L)], axis=1)
    return s, order


class _Pose:
    """``p`` and ``R`` views of states ``y`` laid out as ``[p (3), R row-major (9), ...]``."""

    @property
    def p(self):
        return self.y[..., 0:3]

    @property
    def R(self):
        return self.y[..., 3:12].reshape(self.y.shape[:-1] + (3, 3))


@dataclass
class RodSolution(_Pose):
    """States of B rods at the grid nodes: ``s`` (B, N+1) [m], ``y`` (B, N+1, 18)."""

    rod: Rod
    s: np.ndarray
    y: np.ndarray

    @property
    def n(self):
        return self.y[..., 12:15]

    @property
    def m(self):
        return self.y[..., 15:18]

    @property
    def tip_wrench(self):
        """``(B, 6)``: ``[n(L), m(L)]`` after any tip point force."""
        return self.y[:, -1, 12:18]

    def dp_ds(self):
        """``p' = R v`` at the nodes, ``(B, N+1, 3)``."""
        kse_inv, _ = self.rod._inverses()
        R = self.R
        v = kse_inv * np.einsum("...ji,...j->...i", R, self.n)
        v[..., 2] += 1.0
        return np.einsum("...ij,...j->...i", R, v)

    def positions_at(self, s_query) -> np.ndarray:
        """Centreline ``p(s)`` [m] at ``s_query`` ((Q,) or (B, Q)), cubic Hermite, (B, Q, 3).

        Interpolation error is O(h^4), far below the integration error.
        """
        sq = np.asarray(s_query, dtype=float)
        B = self.s.shape[0]
        if sq.ndim == 1:
            sq = np.broadcast_to(sq, (B, sq.shape[0]))
        out = np.empty(sq.shape + (3,))
        _hermite(self.s, np.ascontiguousarray(self.p), np.ascontiguousarray(self.dp_ds()), np.ascontiguousarray(sq), out)
        return out


@njit(cache=True)
def _hermite(s, p, dp, sq, out):
    B, N1 = s.shape
    Q = sq.shape[1]
    for b in range(B):
        j = 0
        for q in range(Q):
            x = sq[b, q]
            # rows of s are sorted; queries usually are too, so walk forward
            if j > 0 and x < s[b, j]:
                j = 0
            while j < N1 - 2 and s[b, j + 1] <= x:
                j += 1
            # skip zero-length steps
            while j < N1 - 2 and s[b, j + 1] - s[b, j] <= 0.0:
                j += 1
            h = s[b, j + 1] - s[b, j]
            if h <= 0.0:
                for i in range(3):
                    out[b, q, i] = p[b, j, i]
                continue
            t = (x - s[b, j]) / h
            h00 = (1 + 2 * t) * (1 - t) ** 2
            h10 = t * (1 - t) ** 2
            h01 = t * t * (3 - 2 * t)
            h11 = t * t * (t - 1)
            for i in range(3):
                out[b, q, i] = h00 * p[b, j, i] + h10 * h * dp[b, j, i] + h01 * p[b, j + 1, i] + h11 * h * dp[b, j + 1, i]


@dataclass
class Discretization:
    """Loads sampled on the integration grid of B rows (what the kernel consumes).

    Loads do not depend on the state, so a solver that varies only the base
    state (shooting, Jacobian columns of the base wrench) discretizes once and
    calls :meth:`run` repeatedly.
    """

    s: np.ndarray  # (B, N+1)
    f_nodes: np.ndarray  # (B, N+1, 6)
    f_mid: np.ndarray  # (B, N, 6)
    F_nodes: np.ndarray  # (B, N+1, 6)
    has_jump: np.ndarray  # (N+1,)

    def __iter__(self):  # unpacks as (s, f_nodes, f_mid, F_nodes, has_jump)
        return iter((self.s, self.f_nodes, self.f_mid, self.F_nodes, self.has_jump))

    def repeat(self, k: int) -> "Discretization":
        """Each row repeated ``k`` times (row b -> rows b*k ... b*k+k-1)."""
        r = lambda a: np.ascontiguousarray(np.repeat(a, k, axis=0))  # noqa: E731
        return Discretization(r(self.s), r(self.f_nodes), r(self.f_mid), r(self.F_nodes), self.has_jump)

    def scaled(self, t: float) -> "Discretization":
        """All loads multiplied by ``t`` (load continuation)."""
        return Discretization(self.s, self.f_nodes * t, self.f_mid * t, self.F_nodes * t, self.has_jump)

    def run(self, rod: Rod, y0: np.ndarray) -> RodSolution:
        """Integrate from ``y0`` (B, 18) over this grid."""
        y0 = np.ascontiguousarray(y0, dtype=float)
        kse_inv, kbt_inv = rod._inverses()
        out = np.empty((y0.shape[0], self.s.shape[1], STATE_SIZE))
        integrate_rk4(y0, self.s, self.f_nodes, self.f_mid, self.F_nodes, self.has_jump, kse_inv, kbt_inv, out)
        return RodSolution(rod=rod, s=self.s, y=out)


@njit(cache=True)
def _grid_points(L, knots, forces, cols, steps, s, F_nodes, has_jump):
    """Compiled :func:`build_grid` plus the point forces' jumps, in place.

    ``knots`` (B, K) [m] and ``forces`` (B, K, 3) [N] of every load's knots,
    ``cols`` (K,) their frame column (0 local, 3 global).  Sorted knot ``r`` of
    a row sits at node ``(r + 1) steps`` (stable order: ties keep the loads'
    order, as ``np.argsort(kind="stable")``); ``F_nodes`` gets the forces there
    and ``has_jump`` flags the nodes with a nonzero force in any row.  The grid
    arithmetic is :func:`build_grid`'s, so the two agree bitwise.  Returns 1 if
    a knot lies outside [0, L] or is not finite, 2 if a force is not finite.
    """
    B, K = knots.shape
    for b in range(B):
        for k in range(K):
            x = knots[b, k]
            if not (x >= 0.0 and x <= L):
                return 1
            for i in range(3):
                if not np.isfinite(forces[b, k, i]):
                    return 2
    order = np.empty(K, dtype=np.int64)
    for b in range(B):
        for i in range(K):
            order[i] = i
        for i in range(1, K):  # insertion sort: stable, K is small
            o = order[i]
            v = knots[b, o]
            j = i - 1
            while j >= 0 and knots[b, order[j]] > v:
                order[j + 1] = order[j]
                j -= 1
            order[j + 1] = o
        e0 = 0.0
        for seg in range(K + 1):
            e1 = knots[b, order[seg]] if seg < K else L
            d = e1 - e0
            for j in range(steps):
                s[b, seg * steps + j] = e0 + d * (j / steps)
            e0 = e1
        s[b, (K + 1) * steps] = L
        for r in range(K):
            k = order[r]
            node = (r + 1) * steps
            c = cols[k]
            for i in range(3):
                F_nodes[b, node, c + i] += forces[b, k, i]
                if forces[b, k, i] != 0.0:
                    has_jump[node] = True
    return 0


@njit(cache=True)
def _dirac_knots(gamma, K, L, flip, knots, forces, k0):
    """:class:`Dirac` knots ``mu_k = L/2 (1 + sin eta_k)`` [m] (eq. 3.11) and local forces ``[a^x, a^y, 0]`` [N].

    Rows of ``gamma`` (B, 3K) go to columns ``k0 .. k0 + K`` of ``knots`` (B, .) and ``forces``
    (B, ., 3); ``flip``: seen from the tip (:class:`~crest.mechanics._loads.Reversed`: ``L - mu``,
    ``D a``).  The arithmetic is :meth:`Dirac.knots` / :meth:`Dirac.knot_forces`' (bitwise).
    """
    for b in range(gamma.shape[0]):
        for k in range(K):
            mu = 0.5 * L * (1.0 + np.sin(gamma[b, 2 * K + k]))
            knots[b, k0 + k] = L - mu if flip else mu
            forces[b, k0 + k, 0] = gamma[b, k]
            forces[b, k0 + k, 1] = -gamma[b, K + k] if flip else gamma[b, K + k]
            forces[b, k0 + k, 2] = 0.0


@njit(cache=True)
def _gaussian_knots(gamma, K, L, eps, width, flip, mu, sig, knots, k0):
    """:class:`Gaussian` centres ``mu`` and steepness ``sig`` (B, K) and its knots ``mu - 6w, mu, mu + 6w``
    clipped to [0, L] into columns ``k0 .. k0 + 3K`` of ``knots`` (``L - knot`` with ``flip``).

    ``width`` (B, K) [m] is :meth:`Gaussian.width` (numpy's ``tanh`` is not libm's); the rest of the
    arithmetic is :meth:`Gaussian.mu` / :meth:`Gaussian.sigma` / :meth:`Gaussian.knots`' (bitwise).
    A non-finite knot stays non-finite (the grid then rejects it).
    """
    for b in range(gamma.shape[0]):
        for k in range(K):
            eta = gamma[b, 2 * K + k]
            m = 0.5 * L * (1.0 + eta / np.sqrt(eps + eta**2))
            w = width[b, k]
            mu[b, k] = m
            sig[b, k] = 0.5 / w**2
            for i, x in enumerate((m - 6 * w, m, m + 6 * w)):
                if np.isfinite(x):
                    x = min(max(x, 0.0), L)
                knots[b, k0 + i * K + k] = L - x if flip else x


@njit(cache=True)
def _gaussian_fill(gamma, K, mu, sig, L, flip, c, s, f_nodes, f_mid):
    """Add ``sum_k a_k exp(-sig_k (x - mu_k)^2)`` at the nodes and step midpoints of ``s`` (B, N+1)
    to columns ``c, c + 1`` of ``f_nodes`` / ``f_mid`` (``x = L - s``, ``y`` negated with ``flip``).

    The arithmetic is :meth:`Gaussian.distributed`'s on ``s`` and ``0.5 (s[1:] + s[:-1])`` (bitwise
    for K <= 3).  Returns False if a value is not finite.
    """
    B, N1 = s.shape
    for b in range(B):
        for j in range(2 * N1 - 1):
            h = j // 2
            x = s[b, h] if j % 2 == 0 else 0.5 * (s[b, h + 1] + s[b, h])
            if flip:
                x = L - x
            fx = 0.0
            fy = 0.0
            for k in range(K):
                e = np.exp(-sig[b, k] * (x - mu[b, k]) ** 2)
                fx += e * gamma[b, k]
                fy += e * gamma[b, K + k]
            if flip:
                fy = -fy
            if not (np.isfinite(fx) and np.isfinite(fy)):
                return False
            f = f_nodes[b, h] if j % 2 == 0 else f_mid[b, h]
            f[c] += fx
            f[c + 1] += fy
    return True


def _unflip(ld):
    """``(parameterization, flip)``: a :class:`Reversed` load is its inner one seen from the tip."""
    if isinstance(ld, Reversed) and type(ld.load) in (Dirac, Gaussian) and ld.L == ld.load.L:
        return ld.load, True
    return ld, False


def _knots(loads, gammas, B):
    """``(knots (B, K), forces (B, K, 3), cols (K,), gauss)`` of all loads' knots.

    If every load is a :class:`Dirac` or :class:`Gaussian` (or one :class:`Reversed`), compiled
    from the parameters, and ``gauss`` lists ``(load, gamma, mu, sig, flip, col)`` of the
    Gaussians for :func:`_gaussian_fill`; otherwise by the loads' methods, ``gauss`` None.
    """
    counts, gauss = [], []
    for (ld, _), g in zip(loads, gammas):
        inner, _flip = _unflip(ld)
        counts.append(inner.K if type(inner) is Dirac else 3 * inner.K if type(inner) is Gaussian else None)
    if all(c is not None for c in counts):  # all compiled: fill one set of arrays in place
        Kt = sum(counts)
        knots, forces = np.empty((B, Kt)), np.zeros((B, Kt, 3))
        cols = np.empty(Kt, dtype=np.int64)
        k0 = 0
        for (ld, _), g, k in zip(loads, gammas, counts):
            inner, flip = _unflip(ld)
            g = np.ascontiguousarray(g, dtype=float)
            cols[k0 : k0 + k] = _frame_col(ld)
            if type(inner) is Dirac:
                _dirac_knots(g, inner.K, float(inner.L), flip, knots, forces, k0)
            else:
                mu, sig = np.empty((B, inner.K)), np.empty((B, inner.K))
                _gaussian_knots(g, inner.K, float(inner.L), float(inner.eps), np.ascontiguousarray(inner.width(g)), flip, mu, sig, knots, k0)
                gauss.append((inner, g, mu, sig, flip, _frame_col(ld)))
            k0 += k
        return knots, forces, cols, gauss
    knot_list, force_list, col_list = [], [], []
    for (ld, _), g in zip(loads, gammas):
        kn = ld.knots(g)
        k = kn.shape[1]
        if k:
            Fk = ld.knot_forces(g)
            knot_list.append(kn if kn.shape[0] == B else np.broadcast_to(kn, (B, k)))
            force_list.append(Fk if Fk.shape[0] == B else np.broadcast_to(Fk, (B, k, 3)))
            col_list.append(np.full(k, _frame_col(ld), dtype=np.int64))
    if len(knot_list) == 1:
        return np.ascontiguousarray(knot_list[0], dtype=float), np.ascontiguousarray(force_list[0], dtype=float), col_list[0], None
    if knot_list:
        return np.concatenate(knot_list, axis=1), np.concatenate(force_list, axis=1), np.concatenate(col_list), None
    return np.zeros((B, 0)), np.zeros((B, 0, 3)), np.zeros(0, dtype=np.int64), None


def _raise_bad(bad):
    if bad == 1:
        raise ValueError("load locations must lie within [0, L]")
    if bad == 2:
        raise ValueError("non-finite load values")


def discretize(rod: Rod, loads: Sequence[Applied], B: int, steps: int = DEFAULT_STEPS) -> Discretization:
    """Grid and load arrays for :func:`integrate_rk4` from ``(parameterization, gamma)`` pairs.

    The grid and the point forces' jumps are built by one compiled call
    (:func:`_grid_points`); :class:`Dirac` and :class:`Gaussian` loads (also
    :class:`Reversed`) are discretized compiled from their parameters
    (:func:`_dirac_knots`, :func:`_gaussian_knots`, :func:`_gaussian_fill`), other
    distributed loads are sampled by their parameterization (skipped for purely
    point-force ones).
    """
    steps = int(steps)
    gammas = [_batched_gamma(ld, g, B) for ld, g in loads]
    knots, forces, cols, gauss = _knots(loads, gammas, B)
    K = knots.shape[1]
    N = (K + 1) * steps
    s = np.empty((B, N + 1))
    F_nodes = np.zeros((B, N + 1, 6))
    has_jump = np.zeros(N + 1, dtype=np.bool_)
    _raise_bad(_grid_points(float(rod.L), knots, forces, cols, steps, s, F_nodes, has_jump))
    f_nodes = np.zeros((B, N + 1, 6))
    f_mid = np.zeros((B, N, 6))
    for ld, g, mu, sig, flip, c in gauss or ():
        if not _gaussian_fill(g, ld.K, mu, sig, float(ld.L), flip, c, s, f_nodes, f_mid):
            raise ValueError("non-finite load values")
    s_mid = None
    for (ld, _), g in zip(loads, gammas):
        if isinstance(ld, _NoDistributed) or gauss is not None:  # compiled: Gaussians filled above
            continue
        c = _frame_col(ld)
        fd_n = ld.distributed(g, s)
        if np.any(fd_n):
            if s_mid is None:
                s_mid = 0.5 * (s[:, 1:] + s[:, :-1])
            f_nodes[:, :, c : c + 3] += fd_n
            f_mid[:, :, c : c + 3] += ld.distributed(g, s_mid)
    if s_mid is not None and not (np.all(np.isfinite(f_nodes)) and np.all(np.isfinite(f_mid))):
        raise ValueError("non-finite load values")
    return Discretization(s, f_nodes, f_mid, F_nodes, has_jump)


@njit(cache=True)
def _integrate_points(L, y0, knots, forces, cols, steps, kse_inv, kbt_inv):
    """Grid, point-force jumps and RK4 in one compiled call (no distributed load).

    Returns ``(bad, s, y)``: ``bad`` as :func:`_grid_points` (``y`` unset unless 0), ``s``
    (B, N+1), ``y`` (B, N+1, 18) as :meth:`Discretization.run` gives them (bitwise).
    """
    B, K = knots.shape
    N = (K + 1) * steps
    s = np.empty((B, N + 1))
    F_nodes = np.zeros((B, N + 1, 6))
    has_jump = np.zeros(N + 1, dtype=np.bool_)
    y = np.empty((B, N + 1, STATE_SIZE))
    bad = _grid_points(L, knots, forces, cols, steps, s, F_nodes, has_jump)
    if bad == 0:
        integrate_rk4(y0, s, np.zeros((B, N + 1, 6)), np.zeros((B, N, 6)), F_nodes, has_jump, kse_inv, kbt_inv, y)
    return bad, s, y


@njit(cache=True)
def _integrate_dirac(L, y0, gamma, K, L_load, flip, col, steps, kse_inv, kbt_inv):
    """:func:`_integrate_points` for one :class:`Dirac` load (on ``[0, L_load]``), its knots computed in the same call."""
    B = y0.shape[0]
    knots = np.empty((B, K))
    forces = np.empty((B, K, 3))
    _dirac_knots(gamma, K, L_load, flip, knots, forces, 0)
    return _integrate_points(L, y0, knots, forces, np.full(K, col, dtype=np.int64), steps, kse_inv, kbt_inv)


def base_state(n0, m0, p0=None, R0=None) -> np.ndarray:
    """``(B, 18)`` initial state from base force/moment (global frame) and pose."""
    n0 = np.atleast_2d(np.asarray(n0, dtype=float))
    m0 = np.atleast_2d(np.asarray(m0, dtype=float))
    B = max(n0.shape[0], m0.shape[0])
    y0 = np.zeros((B, STATE_SIZE))
    y0[:, 0:3] = 0.0 if p0 is None else np.asarray(p0, dtype=float).reshape(-1, 3)
    y0[:, 3:12] = np.eye(3).ravel() if R0 is None else np.asarray(R0, dtype=float).reshape(-1, 9)
    y0[:, 12:15] = n0
    y0[:, 15:18] = m0
    return y0


def integrate(rod: Rod, y0, loads: Sequence[Applied] = (), steps: int = DEFAULT_STEPS) -> RodSolution:
    """Integrate B rods from the base in one compiled call.

    ``y0`` is ``(B, 18)`` (see :func:`base_state`); ``loads`` is a sequence of
    ``(parameterization, gamma)`` with ``gamma`` of shape ``(n_params,)`` (shared)
    or ``(B, n_params)``.  ``steps`` RK4 steps are taken between consecutive
    knots (so ``(K+1) steps`` in all for K knots).  Rows are independent: the
    result for a row is bitwise the one of integrating that row alone.
    """
    y0 = np.ascontiguousarray(np.atleast_2d(np.asarray(y0, dtype=float)))
    B = y0.shape[0]
    loads = list(loads)
    if len(loads) == 1:  # the common case: one Dirac load, discretized and integrated in ONE compiled call
        inner, flip = _unflip(loads[0][0])
        if type(inner) is Dirac:
            g = np.ascontiguousarray(_batched_gamma(inner, loads[0][1], B), dtype=float)
            kse_inv, kbt_inv = rod._inverses()
            bad, s, y = _integrate_dirac(float(rod.L), y0, g, inner.K, float(inner.L), flip, _frame_col(loads[0][0]), int(steps), kse_inv, kbt_inv)
            _raise_bad(bad)
            return RodSolution(rod=rod, s=s, y=y)
    if all(isinstance(ld, _NoDistributed) for ld, _ in loads):  # point forces only
        knots, forces, cols, _ = _knots(loads, [_batched_gamma(ld, g, B) for ld, g in loads], B)
        kse_inv, kbt_inv = rod._inverses()
        bad, s, y = _integrate_points(float(rod.L), y0, knots, forces, cols, int(steps), kse_inv, kbt_inv)
        _raise_bad(bad)
        return RodSolution(rod=rod, s=s, y=y)
    return discretize(rod, loads, B, int(steps)).run(rod, y0)
