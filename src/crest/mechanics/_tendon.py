"""Tendon-driven continuum robot (dissertation sec. 4.1.2, model of Rucker & Webster 2011).

Straight tendons parallel to the backbone at body-frame offsets ``r_i``, each
pulled with tension ``tau_i`` and terminating at a disk (arc length ``end_i``).
Distributed loads (gravity ``rho a_g``, eq. 4.9, and any load parameterization
of :mod:`crest.mechanics`) and point loads act on the backbone; the
compiled kernel (:mod:`._tendon_kernel`) integrates many parameter sets in one
call, exactly like :func:`crest.mechanics.integrate` does for a bare rod.

The unknowns of the boundary-value problem are the base wrench
``alpha = [n(0), m(0)]`` (eq. 4.8, base frame, the backbone's internal force and
moment just distal of the clamp); the residual is the free-tip condition of
eq. 4.7 after every tendon termination and tip load has been applied,
``c = [n(L+), m(L+)] = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Sequence

import numpy as np

from ._loads import Gaussian, Gravity, PointLoads
from ._rod import Applied, Rod, _hermite, _Pose, build_grid, discretize
from ._tendon_kernel import STATE_SIZE, disk_nodes, gaussian_grid, integrate_gaussian, integrate_tendon_rk4

#: RK4 steps between consecutive knots (disks, load knots) for estimation.
#: The grid of a 9-disk robot then has ~10 * 8 steps; disk positions are
#: converged to well below a micrometre (see ``tests/mechanics/test_tendon.py``).
TENDON_STEPS = 8


@dataclass(frozen=True)
class Tendon:
    """A straight tendon: ``offset`` [m] from the centreline at ``angle`` [rad] (from +x toward +y), ending at ``end`` [m]."""

    offset: float
    angle: float
    end: float
    name: str = ""

    @property
    def r(self) -> np.ndarray:
        """Body-frame offset vector ``r_i`` [m]."""
        return self.offset * np.array([np.cos(self.angle), np.sin(self.angle), 0.0])


@dataclass(frozen=True)
class TendonRobot:
    """A backbone ``rod`` with spacer ``disks`` (arc lengths [m]) and ``tendons``.

    ``a_g`` is the gravitational acceleration in the base frame [m/s^2].
    Every tendon must end at a disk.
    """

    rod: Rod
    disks: tuple
    tendons: tuple
    a_g: tuple = (0.0, -9.81, 0.0)

    def __post_init__(self):
        d = np.asarray(self.disks, dtype=float)
        if d.ndim != 1 or len(d) == 0 or np.any(np.diff(d) <= 0) or d[0] < 0 or d[-1] > self.rod.L * (1 + 1e-12):
            raise ValueError("disks must be increasing arc lengths within [0, L]")
        for t in self.tendons:
            if np.min(np.abs(d - t.end)) > 1e-9:
                raise ValueError(f"tendon {t.name or ''} must end at a disk, got {t.end}")

    @property
    def L(self) -> float:
        return self.rod.L

    @property
    def n_tendons(self) -> int:
        return len(self.tendons)

    @property
    def r(self) -> np.ndarray:
        """``(T, 3)`` tendon offsets, body frame [m]."""
        return np.array([t.r for t in self.tendons]).reshape(-1, 3)

    @property
    def end_disk(self) -> np.ndarray:
        """``(T,)`` index of each tendon's termination disk."""
        d = np.asarray(self.disks, dtype=float)
        return np.array([int(np.argmin(np.abs(d - t.end))) for t in self.tendons], dtype=np.int64)

    @cached_property
    def _arrays(self):
        """The kernel's constant inputs, built once per robot: ``(kse, kbt, r, disks, end_disk, a_g)``
        (``diag(Kse)``, ``diag(Kbt)`` (3,), ``r`` (T, 3), disks (D,), termination disks (T,), (3,))."""
        return (
            np.diag(self.rod.Kse).copy(), np.diag(self.rod.Kbt).copy(), np.ascontiguousarray(self.r),
            np.ascontiguousarray(self.disks, dtype=float), self.end_disk, np.asarray(self.a_g, dtype=float),
        )


@dataclass
class TendonSolution(_Pose):
    """States of B robots at the grid nodes: ``s`` (B, N+1) [m], ``y`` (B, N+1, 18) = ``[p, R, v, u]``.

    ``disk_node`` (B, D) indexes the node of each disk (before its jumps are
    applied the state at that node equals the proximal limit).
    """

    robot: TendonRobot
    s: np.ndarray
    y: np.ndarray
    disk_node: np.ndarray
    #: the tip wrench and the disk positions as the compiled model path computed them (the same
    #: numbers as :attr:`tip_wrench` and :meth:`disk_positions` derive from ``y``); None: derived
    tip: np.ndarray | None = field(default=None, repr=False)
    disk_p: np.ndarray | None = field(default=None, repr=False)

    @property
    def v(self):
        return self.y[..., 12:15]

    @property
    def u(self):
        return self.y[..., 15:18]

    @property
    def nb(self):
        """Backbone internal force, body frame [N]."""
        rod = self.robot.rod
        return np.diag(rod.Kse) * (self.v - np.array([0.0, 0.0, 1.0]))

    @property
    def mb(self):
        """Backbone internal moment, body frame [N m]."""
        return np.diag(self.robot.rod.Kbt) * self.u

    @property
    def n(self):
        """Backbone internal force, base frame [N]."""
        return np.einsum("...ij,...j->...i", self.R, self.nb)

    @property
    def m(self):
        """Backbone internal moment, base frame [N m]."""
        return np.einsum("...ij,...j->...i", self.R, self.mb)

    @property
    def tip_wrench(self):
        """``(B, 6)`` body-frame ``[nb(L+), mb(L+)]``: zero for a free tip (eq. 4.7)."""
        if self.tip is not None:
            return self.tip
        kse, kbt = self.robot._arrays[:2]
        yL = self.y[:, -1]
        return np.concatenate([kse * (yL[:, 12:15] - np.array([0.0, 0.0, 1.0])), kbt * yL[:, 15:18]], axis=1)

    def disk_positions(self) -> np.ndarray:
        """``(B, D, 3)`` backbone positions at the disks [m] (exact grid nodes)."""
        if self.disk_p is not None:
            return self.disk_p
        return np.take_along_axis(self.p, self.disk_node[:, :, None], axis=1)

    def dp_ds(self):
        return np.einsum("...ij,...j->...i", self.R, self.v)

    def positions_at(self, s_query) -> np.ndarray:
        """Backbone ``p(s)`` [m] at ``s_query`` ((Q,) or (B, Q)), cubic Hermite, (B, Q, 3)."""
        sq = np.asarray(s_query, dtype=float)
        B = self.s.shape[0]
        if sq.ndim == 1:
            sq = np.broadcast_to(sq, (B, sq.shape[0]))
        out = np.empty(sq.shape + (3,))
        _hermite(self.s, np.ascontiguousarray(self.p), np.ascontiguousarray(self.dp_ds()), np.ascontiguousarray(sq), out)
        return out


def _rows(x, B, width):
    a = np.asarray(x, dtype=float)
    if a.ndim <= 1:
        a = a.reshape(1, -1) if width else a.reshape(-1, 1)
    if a.shape[0] == 1 and B > 1:
        a = np.broadcast_to(a, (B, a.shape[1]))
    return np.ascontiguousarray(a)


def _batch_size(*arrays) -> int:
    B = 1
    for a in arrays:
        if a is None:
            continue
        a = np.asarray(a)
        if a.ndim == 2:
            B = max(B, a.shape[0])
    return B


def tendon_base_state(robot: TendonRobot, alpha, p0=None, R0=None) -> np.ndarray:
    """``(B, 18)`` state ``[p, R, v, u]`` from the base wrench ``alpha = [n0, m0]`` (base frame)."""
    alpha = np.atleast_2d(np.asarray(alpha, dtype=float))
    B = alpha.shape[0]
    kse, kbt = robot._arrays[:2]
    y0 = np.zeros((B, STATE_SIZE))
    if p0 is None and R0 is None:
        # R0 = I: the body frame is the base frame (the estimator's case; the same numbers)
        y0[:, 3:12] = np.eye(3).reshape(9)
        y0[:, 12:15] = alpha[:, :3] / kse + np.array([0.0, 0.0, 1.0])
        y0[:, 15:18] = alpha[:, 3:6] / kbt
        return y0
    R = np.broadcast_to(np.eye(3) if R0 is None else np.asarray(R0, float).reshape(-1, 3, 3), (B, 3, 3))
    y0[:, 0:3] = 0.0 if p0 is None else np.asarray(p0, dtype=float).reshape(-1, 3)
    y0[:, 3:12] = R.reshape(B, 9)
    y0[:, 12:15] = np.einsum("bji,bj->bi", R, alpha[:, :3]) / kse + np.array([0.0, 0.0, 1.0])
    y0[:, 15:18] = np.einsum("bji,bj->bi", R, alpha[:, 3:6]) / kbt
    return y0


def _discretize_distributed(robot, rho, loads, B, steps):
    """Lean :func:`discretize` for gravity plus purely distributed loads (the estimator's hot path).

    Returns None when a load has point forces (then the general path is used).  Gravity with at
    most one local Gaussian load (the tendon estimator's model) is discretized in one compiled
    pass (:func:`crest.mechanics._tendon_kernel.gaussian_grid`: ~20x faster than the numpy
    path below, which was ~40 % of a tracking frame; issue 13).
    """
    if len(loads) <= 1 and all(isinstance(ld, Gaussian) and ld.frame == "local" for ld, _ in loads):
        return _discretize_gaussian(robot, rho, loads, B, steps)
    gammas = []
    for ld, g in loads:
        g = np.broadcast_to(np.atleast_2d(np.asarray(g, dtype=float)), (B, ld.n_params))
        if ld.knot_forces(g[:1]).size and np.any(ld.knot_forces(g)):
            return None
        gammas.append(g)
    disks = np.broadcast_to(np.asarray(robot.disks, dtype=float), (B, len(robot.disks)))
    knots = np.concatenate([disks] + [ld.knots(g) for (ld, _), g in zip(loads, gammas)], axis=1)
    if not np.all(np.isfinite(knots)) or np.any(knots < 0) or np.any(knots > robot.L):
        raise ValueError("load locations must lie within [0, L]")
    s, _ = build_grid(robot.L, knots, steps)
    s_mid = 0.5 * (s[:, 1:] + s[:, :-1])
    N = s.shape[1] - 1
    f_nodes = np.zeros((B, N + 1, 6))
    f_mid = np.zeros((B, N, 6))
    fg = rho[:, 0, None] * np.asarray(robot.a_g, dtype=float)  # (B, 3)
    f_nodes[:, :, 3:6] = fg[:, None, :]
    f_mid[:, :, 3:6] = fg[:, None, :]
    for (ld, _), g in zip(loads, gammas):
        c = 0 if ld.frame == "local" else 3
        f_nodes[:, :, c : c + 3] += ld.distributed(g, s)
        f_mid[:, :, c : c + 3] += ld.distributed(g, s_mid)
    if not (np.all(np.isfinite(f_nodes)) and np.all(np.isfinite(f_mid))):
        raise ValueError("non-finite load values")
    return s, f_nodes, f_mid, np.zeros((B, N + 1, 6)), np.zeros(N + 1, dtype=np.bool_)


def _gaussian_args(loads, B):
    """``(K, eps, w_min, w_max, gamma (B, 4 K))`` of at most one :class:`Gaussian` load for the compiled grid."""
    if not loads:
        return 0, 1.0, 0.0, 0.0, np.zeros((B, 0))
    ld, g = loads[0]
    g = np.ascontiguousarray(np.broadcast_to(np.atleast_2d(np.asarray(g, dtype=float)), (B, ld.n_params)))
    return ld.K, ld.eps, ld.w_min, ld.w_max, g


def _discretize_gaussian(robot, rho, loads, B, steps):
    """:func:`_discretize_distributed` for gravity plus at most one local :class:`Gaussian` load (compiled)."""
    K, eps, w_min, w_max, g = _gaussian_args(loads, B)
    disks, a_g = robot._arrays[3], robot._arrays[5]
    N = (disks.size + 3 * K + 1) * steps
    s = np.empty((B, N + 1))
    f_nodes = np.zeros((B, N + 1, 6))
    f_mid = np.zeros((B, N, 6))
    fg = np.ascontiguousarray(rho[:, 0, None] * a_g)
    if not gaussian_grid(disks, g, K, float(robot.L), float(eps), float(w_min), float(w_max), fg, int(steps), s, f_nodes, f_mid):
        raise ValueError("non-finite load values")
    return s, f_nodes, f_mid, np.zeros((B, N + 1, 6)), np.zeros(N + 1, dtype=np.bool_)


def _integrate_gaussian(robot, alpha, g, K, eps, w_min, w_max, fg, tau, steps) -> TendonSolution:
    """:func:`crest.mechanics._tendon_kernel.integrate_gaussian` on C-contiguous float arrays."""
    kse, kbt, r, disks, end_disk, _ = robot._arrays
    status, s, out, disk_node, tip, disk_p = integrate_gaussian(alpha, g, K, float(robot.L), float(eps), float(w_min), float(w_max), fg, int(steps), disks, tau, r, end_disk, kse, kbt)
    if status:
        raise ValueError("tendon tensions must be finite and non-negative" if status == 2 else "non-finite load values")
    return TendonSolution(robot=robot, s=s, y=out, disk_node=disk_node, tip=tip, disk_p=disk_p)


def _c_float(a) -> bool:
    return type(a) is np.ndarray and a.dtype == np.float64 and a.flags.c_contiguous


def _integrate_model(robot, alpha, tau, rho, loads, steps):
    """:func:`integrate_tendon` of the estimator's model given as arrays, without the broadcasting
    of the general path: ``alpha`` (B, 6), ``tau`` (B, T) C-contiguous float arrays, ``rho`` (B,)
    float, gravity and at most one local :class:`Gaussian` with ``gamma`` (B, 4 K) C-contiguous
    (the same numbers as the general path); None for any other input."""
    if not (_c_float(alpha) and alpha.ndim == 2 and _c_float(tau) and tau.ndim == 2 and type(rho) is np.ndarray and rho.ndim == 1 and len(loads) <= 1):
        return None
    B = alpha.shape[0]
    a_g = robot._arrays[5]
    if alpha.shape[1] != 6 or tau.shape != (B, robot._arrays[4].size) or rho.shape != (B,) or rho.dtype != np.float64:
        return None
    if loads:
        ld, g = loads[0]
        if not (type(ld) is Gaussian and ld.frame == "local" and _c_float(g) and g.shape == (B, 4 * ld.K)):
            return None
        K, eps, w_min, w_max = ld.K, ld.eps, ld.w_min, ld.w_max
    else:
        K, eps, w_min, w_max, g = 0, 1.0, 0.0, 0.0, np.zeros((B, 0))
    return _integrate_gaussian(robot, alpha, g, K, eps, w_min, w_max, rho[:, None] * a_g, tau, steps)


def integrate_tendon(
    robot: TendonRobot,
    alpha,
    tau,
    rho=0.0,
    loads: Sequence[Applied] = (),
    *,
    steps: int = TENDON_STEPS,
    p0=None,
    R0=None,
) -> TendonSolution:
    """Integrate B tendon robots from the base in one compiled call.

    ``alpha`` (B, 6) base wrench ``[n0, m0]`` [N, N m] (base frame); ``tau``
    (B, T) or (T,) tensions [N]; ``rho`` (B,) or scalar linear density [kg/m]
    (gravity ``rho a_g``, eq. 4.9); ``loads`` extra ``(parameterization, gamma)``
    pairs (local-frame Gaussians, point loads, ...).  ``steps`` RK4 steps are
    taken between consecutive knots (disks and load knots).
    """
    if p0 is None and R0 is None:
        sol = _integrate_model(robot, alpha, tau, rho, loads, steps)
        if sol is not None:
            return sol
    alpha = np.atleast_2d(np.asarray(alpha, dtype=float))
    kse, kbt, r, disks, end_disk, a_g = robot._arrays
    T = end_disk.size
    B = _batch_size(alpha, tau if np.ndim(tau) == 2 else None, *(g for _, g in loads))
    alpha = _rows(alpha, B, 6)
    tau = _rows(np.asarray(tau, dtype=float).reshape(-1, T) if T else np.zeros((1, 0)), B, T)
    if np.any(tau < 0) or not np.all(np.isfinite(tau)):
        raise ValueError("tendon tensions must be finite and non-negative")
    rho = np.broadcast_to(np.asarray(rho, dtype=float).reshape(-1, 1), (B, 1))
    if p0 is None and R0 is None and len(loads) <= 1 and all(isinstance(ld, Gaussian) and ld.frame == "local" for ld, _ in loads):
        # gravity and at most one local Gaussian from the straight clamp (the estimator's model):
        # discretization, base state and integration in one compiled call
        K, eps, w_min, w_max, g = _gaussian_args(loads, B)
        return _integrate_gaussian(robot, alpha, g, K, eps, w_min, w_max, np.ascontiguousarray(rho[:, 0, None] * a_g), tau, steps)
    fast = _discretize_distributed(robot, rho, loads, B, int(steps))
    if fast is not None:
        s, f_nodes, f_mid, F_nodes, has_jump = fast
    else:
        all_loads = [(PointLoads(s=disks, F=np.zeros((len(disks), 3)), frame="global"), np.zeros((B, 0)))]
        if np.any(rho != 0):
            all_loads.append((Gravity(a_g=tuple(robot.a_g)), rho))
        all_loads += list(loads)
        s, f_nodes, f_mid, F_nodes, has_jump = discretize(robot.rod, all_loads, B, int(steps))
    # first node at each disk's arc length: the state there is the proximal limit
    disk_node = np.empty((B, len(disks)), dtype=np.int64)
    disk_nodes(s, disks, disk_node)
    end_node = np.ascontiguousarray(disk_node[:, end_disk]) if T else np.zeros((B, 0), dtype=np.int64)
    y0 = tendon_base_state(robot, alpha, p0, R0)
    out = np.empty((B, s.shape[1], STATE_SIZE))
    integrate_tendon_rk4(y0, s, f_nodes, f_mid, F_nodes, has_jump, tau, r, end_node, kse, kbt, out)
    return TendonSolution(robot=robot, s=s, y=out, disk_node=disk_node)


def wrench_scale(robot: TendonRobot) -> np.ndarray:
    """``(6,)`` force/moment scales ``EI/L^2``, ``EI/L`` that make wrench residuals order one."""
    Fc = robot.rod.EI / robot.L**2
    return np.array([Fc, Fc, Fc, Fc * robot.L, Fc * robot.L, Fc * robot.L])


@dataclass
class TendonBVPSolution:
    solution: TendonSolution
    alpha: np.ndarray  # (B, 6) base wrench [N, N m]
    residual: np.ndarray  # (B,) max |scaled tip wrench|
    iterations: int
    converged: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))


def straight_guess(robot: TendonRobot, tau, rho) -> np.ndarray:
    """``(B, 6)`` base wrench [N, N m] of the straight robot: gravity's resultant and the tendons' pull.

    ``n0 = rho L a_g - sum tau_i e3`` (every tendon compresses the backbone at the
    base) and ``m0 = rho L^2/2 (e3 x a_g) - sum tau_i r_i x e3`` (gravity's
    moment about the base for the straight robot, the tendons' offset pulls).
    The starting point of :func:`solve_tendon`: from zero the damped Newton
    iteration took 7-60 iterations on the bench's poses (7-35 ms).
    """
    tau = np.atleast_2d(np.asarray(tau, dtype=float))
    rho = np.asarray(rho, dtype=float).reshape(-1, 1)
    L, a_g, e3 = robot.L, np.asarray(robot.a_g, dtype=float), np.array([0.0, 0.0, 1.0])
    n0 = rho * L * a_g[None] - tau.sum(axis=1)[:, None] * e3[None]
    m0 = rho * 0.5 * L**2 * np.cross(e3, a_g)[None] - tau @ np.cross(robot.r, e3)  # (T = 0: an empty sum)
    return np.concatenate([n0, np.broadcast_to(m0, n0.shape)], axis=1)


def solve_tendon(
    robot: TendonRobot,
    tau,
    rho=0.0,
    loads: Sequence[Applied] = (),
    *,
    steps: int = TENDON_STEPS,
    guess=None,
    tol: float = 1e-11,
    max_iter: int = 60,
) -> TendonBVPSolution:
    """Forward kinetostatics: shoot on the base wrench until the free-tip condition (eq. 4.7) holds.

    Batched like :func:`crest.mechanics.solve_cantilever` (damped Newton with
    forward differences of all B problems in one integration of 7 B robots).
    """
    loads = list(loads)
    T = robot.n_tendons
    B = _batch_size(guess, tau if np.ndim(tau) == 2 else None, np.reshape(rho, (-1, 1)) if np.size(rho) > 1 else None, *(g for _, g in loads))
    scale = wrench_scale(robot)
    tau_b = _rows(np.asarray(tau, dtype=float).reshape(-1, T) if T else np.zeros((1, 0)), B, T)
    rho_b = np.broadcast_to(np.asarray(rho, dtype=float).reshape(-1), (B,))
    x = (straight_guess(robot, tau_b, rho_b) if guess is None else np.array(guess, dtype=float).reshape(B, 6)) / scale

    def rep(a, k):
        return np.repeat(a, k, axis=0)

    def loads_rep(k):
        out = []
        for ld, g in loads:
            g = np.asarray(g, dtype=float)
            out.append((ld, rep(np.broadcast_to(np.atleast_2d(g), (B, ld.n_params)), k)))
        return out

    def resid(xs, k):
        sol = integrate_tendon(robot, xs * scale, rep(tau_b, k), rep(rho_b, k), loads_rep(k), steps=steps)
        return sol, sol.tip_wrench / scale

    sol, r = resid(x, 1)
    norm = np.max(np.abs(r), axis=1)
    lam = np.full(B, 1e-4)
    eps = 1e-7
    it = 0
    stuck = np.zeros(B, dtype=bool)
    while it < max_iter and np.any((norm > tol) & ~stuck):
        it += 1
        X = np.repeat(x, 7, axis=0).reshape(B, 7, 6)
        X[:, 1:, :] += eps * np.eye(6)
        _, RX = resid(X.reshape(-1, 6), 7)
        RX = RX.reshape(B, 7, 6)
        J = (RX[:, 1:, :] - RX[:, :1, :]).transpose(0, 2, 1) / eps
        JtJ = J.transpose(0, 2, 1) @ J
        g = np.einsum("bji,bj->bi", J, RX[:, 0, :])
        active = (norm > tol) & ~stuck
        for _ in range(12):
            dx = -np.linalg.solve(JtJ + lam[:, None, None] * np.eye(6), g[..., None])[..., 0]
            xt = np.where(active[:, None], x + dx, x)
            sol_t, rt = resid(xt, 1)
            better = (np.sum(rt**2, axis=1) < np.sum(r**2, axis=1)) & active
            x = np.where(better[:, None], xt, x)
            r = np.where(better[:, None], rt, r)
            norm = np.where(better, np.max(np.abs(rt), axis=1), norm)
            lam = np.where(better, np.maximum(lam / 10, 1e-12), np.where(active & ~better, lam * 10, lam))
            if np.all(better | ~active):
                break
            # no descent left: at round-off (below 1e-9 one failed Newton step says so)
            stuck |= active & ~better & ((lam >= 1e12) | (norm <= 1e-9))
            active = active & ~better & ~stuck
    sol, r = resid(x, 1)
    norm = np.max(np.abs(r), axis=1)
    ok = norm <= max(tol, 1e-9)
    if guess is None and not np.all(ok):
        # large external loads can make the straight robot a worse start than zero
        bad = np.nonzero(~ok)[0]
        z = solve_tendon(robot, tau_b[bad], rho_b[bad], [(ld, np.broadcast_to(np.atleast_2d(np.asarray(g, dtype=float)), (B, ld.n_params))[bad]) for ld, g in loads], steps=steps, guess=np.zeros((bad.size, 6)), tol=tol, max_iter=max_iter)
        better = z.residual < norm[bad]
        if np.any(better):
            x[bad[better]] = z.alpha[better] / scale
            sol, r = resid(x, 1)
            norm = np.max(np.abs(r), axis=1)
            ok = norm <= max(tol, 1e-9)
        it += z.iterations
    return TendonBVPSolution(solution=sol, alpha=x * scale, residual=norm, iterations=it, converged=ok)


def _cross(a, b):
    """``np.cross(a, b)`` of 3-vectors on the last axis (broadcast): its arithmetic, without its
    dispatch (~80 us a call)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    cp = np.empty(np.broadcast_shapes(a0.shape, b0.shape) + (3,))
    np.subtract(a1 * b2, a2 * b1, out=cp[..., 0])
    np.subtract(a2 * b0, a0 * b2, out=cp[..., 1])
    np.subtract(a0 * b1, a1 * b0, out=cp[..., 2])
    return cp


def _trapezoid(f, s):
    """``np.trapezoid(f, s[..., None], axis=1)`` of ``f`` (B, N+1, k) on grids ``s`` (B, N+1): its arithmetic."""
    d = (s[:, 1:] - s[:, :-1])[..., None]
    return np.add.reduce(d * (f[:, 1:] + f[:, :-1]) / 2.0, axis=1)


def applied_resultant(sol: TendonSolution, tau, rho, loads: Sequence[Applied] = ()):
    """Resultant ``(B, 6)`` [force, moment about the base origin] of all loads on the backbone.

    Sums gravity, the given loads and the tendons' net pull on the backbone
    (``-tau_i t_i(0)`` at the base exit point ``R0 r_i``, by equilibrium of each
    tendon); by global equilibrium this equals the base wrench ``[n(0), m(0)]``.
    Used to check the model, integrated by the trapezoid rule on a fine grid.
    """
    robot = sol.robot
    B = sol.s.shape[0]
    tau = _rows(np.asarray(tau, dtype=float).reshape(-1, robot.n_tendons), B, robot.n_tendons)
    rho = np.broadcast_to(np.asarray(rho, dtype=float).reshape(-1), (B,))
    s, p, R = sol.s, sol.p, sol.R
    F = np.zeros((B, 3))
    M = np.zeros((B, 3))
    dist = [(Gravity(a_g=tuple(robot.a_g)), rho[:, None])] + list(loads)
    for ld, g in dist:
        g = np.broadcast_to(np.atleast_2d(np.asarray(g, float)), (B, ld.n_params))
        f = ld.distributed(g, s)
        if ld.frame == "local":
            f = np.einsum("bnij,bnj->bni", R, f)
        F += _trapezoid(f, s)
        M += _trapezoid(_cross(p, f), s)
        kn = ld.knots(g)
        Fk = ld.knot_forces(g)
        if kn.shape[1] and np.any(Fk):
            pk = sol.positions_at(kn)
            if ld.frame == "local":
                Rk = np.stack([R[b, np.searchsorted(s[b], kn[b])] for b in range(B)])
                Fk = np.einsum("bkij,bkj->bki", Rk, Fk)
            F += Fk.sum(axis=1)
            M += np.cross(pk, Fk).sum(axis=1)
    v0, u0 = sol.v[:, 0], sol.u[:, 0]
    R0 = R[:, 0]
    for i, r in enumerate(robot.r):
        pb = _cross(u0, r) + v0
        t = np.einsum("bij,bj->bi", R0, pb / np.linalg.norm(pb, axis=1, keepdims=True))
        Ft = -tau[:, i, None] * t
        F += Ft
        M += _cross(sol.p[:, 0] + np.einsum("bij,j->bi", R0, r), Ft)
    return np.concatenate([F, M], axis=1)
