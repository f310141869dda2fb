"""Independent reference for the tendon-driven continuum robot (issue 15, dissertation ch. 4).

Nothing here uses crest's tendon solver (``crest.mechanics._tendon`` / ``_tendon_kernel``): only
crest's dataclasses (:class:`crest.mechanics.TendonRobot`, its ``Rod`` and ``Tendon`` s) are read
for the robot's parameters, so the conventions are the same (tendon ``i`` at body-frame offset
``r_i`` runs parallel to the backbone from the base to its termination disk ``end_i``; gravity
``rho a_g`` in the base frame; loads in the backbone's local frame where they act).

The model is the Cosserat rod with frictionless tendons of Rucker & Webster (2011), written here
in a different form from crest's kernel: the state is the *composite* cross-section's wrench --
backbone plus every tendon still running there -- in the base frame,

    N = n + sum_i tau_i t_i,        M = m + sum_i (R r_i) x tau_i t_i,

with ``n = R Kse (v - e3)``, ``m = R Kbt u`` the backbone's internal force and moment and
``t_i = R q_i / |q_i|``, ``q_i = v + u x r_i`` the unit tangent of tendon ``i``'s path
``p + R r_i``.  A tendon is internal to the composite (it only pushes on the disks and pulls at
its termination), so the composite sees the external loads alone:

    p' = R v,   R' = R [u]x,   N' = -f,   M' = -p' x N        (l = 0)

and it is continuous where a tendon ends (the set of tendons in the sum changes instead); a point
force ``F`` makes ``N(s-) = N(s+) + F``.  Every right-hand side recovers ``(v, u)`` from
``(R^T N, R^T M)`` by Newton's method on the 6 constitutive equations above (the tendon tangents
depend on ``v`` and ``u``).  The kinks of the tendons where ``v, u`` jump (at a termination or a
point force) and their push on the disk come out of the continuity of ``N, M`` by themselves.

Integration: ``scipy.integrate.solve_ivp`` (DOP853, ``rtol`` 1e-10, ``atol`` 1e-13 on every
component) from the free tip (``N = M = 0`` beyond it) to the base, one piece between
consecutive breakpoints (disks, point loads, Gaussian centres and their +-4 w); shooting by
``scipy.optimize.root`` on the tip orientation (rotation vector, 3 unknowns) until the base frame
is the identity; the position is then shifted so the base is at the origin.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import root
from scipy.spatial.transform import Rotation

E3 = np.array([0.0, 0.0, 1.0])
RTOL = 1e-10
ATOL = 1e-13


def _skew(a):
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


@dataclass(frozen=True)
class RefLoads:
    """External loads on the backbone, all in its local (body) frame where they act.

    ``points``: ``[(s [m], (Fx, Fy, Fz) [N]), ...]`` point forces (as crest's simulator's
    ``PointLoads(frame="local")``); ``gaussians``: ``[(ax, ay [N/m], mu [m], w [m]), ...]``,
    ``f(s) = a exp(-(s - mu)^2 / (2 w^2))`` normal to the backbone (eq. 4.3 with the width as a
    standard deviation, as ``crest.mechanics.Gaussian``).
    """

    points: tuple = ()
    gaussians: tuple = ()

    def local_density(self, s) -> np.ndarray:
        f = np.zeros(3)
        for ax, ay, mu, w in self.gaussians:
            e = np.exp(-((s - mu) ** 2) / (2.0 * w * w))
            f[0] += ax * e
            f[1] += ay * e
        return f


@dataclass
class RefTendonShape:
    """A reference solution, base frame (base at the origin, ``R(0) = I``).

    ``s`` (M,) [m] the breakpoints and a fine grid, ``p`` (M, 3) [m], ``R`` (M, 3, 3),
    ``disks`` (D, 3) [m] backbone positions at the disks, ``tip_rotvec`` the shooting unknowns.
    """

    s: np.ndarray
    p: np.ndarray
    R: np.ndarray
    disks: np.ndarray
    base_wrench: np.ndarray  # composite [N(0), M(0)] (base frame): the clamp's and actuators' reaction
    tip_rotvec: np.ndarray
    residual: float
    nfev: int = 0
    loads: RefLoads = field(default_factory=RefLoads)


class _Model:
    """Right-hand side and pieces of one robot under one set of tensions and loads."""

    def __init__(self, robot, tau, rho, loads: RefLoads):
        rod = robot.rod
        self.L = float(rod.L)
        self.kse = np.array([rod.G * rod.A, rod.G * rod.A, rod.E * rod.A])
        self.kbt = np.array([rod.E * rod.I, rod.E * rod.I, rod.G * rod.J])
        self.r = np.array([[t.offset * np.cos(t.angle), t.offset * np.sin(t.angle), 0.0] for t in robot.tendons]).reshape(-1, 3)
        self.end = np.array([t.end for t in robot.tendons], dtype=float)
        self.tau = np.asarray(tau, dtype=float).reshape(-1)
        self.fg = float(rho) * np.asarray(robot.a_g, dtype=float)
        self.disks = np.asarray(robot.disks, dtype=float)
        self.loads = loads
        self.vu = np.concatenate([E3, np.zeros(3)])  # warm start of the constitutive solve
        self.active = np.ones(len(self.tau), dtype=bool)
        self.kvec = np.concatenate([self.kse, self.kbt])
        self.Jdiag = np.diag(self.kvec)
        self.Sr = [_skew(r) for r in self.r]  # r^ : r^ a = r x a
        self.dq = [np.hstack([np.eye(3), -S]) for S in self.Sr]  # d q / d (v, u), q = v + u x r = v - r^ u

    def strains(self, Nb, Mb):
        """``(v, u)`` with ``Kse (v - e3) + sum tau t = Nb`` and ``Kbt u + sum r x tau t = Mb`` (body frame).

        Newton from the last call's answer; it converges quadratically, so once a step is below
        1e-9 (relative) the error left after it is ~1e-18: stop there.
        """
        x = self.vu.copy()
        live = [i for i in np.nonzero(self.active & (self.tau != 0))[0]]
        target = np.concatenate([Nb + self.kse * E3, Mb])
        for _ in range(30):
            v, u = x[:3], x[3:]
            g = self.kvec * x - target
            Jm = self.Jdiag.copy()
            for i in live:
                Sr = self.Sr[i]
                q = v - Sr @ u  # v + u x r
                nq = np.sqrt(q @ q)
                t = q / nq
                ti = self.tau[i] * t
                dt = (self.tau[i] / nq) * (self.dq[i] - np.outer(t, t @ self.dq[i]))  # tau d t / d (v, u)
                g[:3] += ti
                g[3:] += Sr @ ti
                Jm[:3] += dt
                Jm[3:] += Sr @ dt
            dx = np.linalg.solve(Jm, g)
            x -= dx
            if np.all(np.abs(dx) <= 1e-9 * (1.0 + np.abs(x))):
                break
        self.vu = x
        return x[:3], x[3:]

    def rhs(self, s, y):
        R = y[3:12].reshape(3, 3)
        N, M = y[12:15], y[15:18]
        v, u = self.strains(R.T @ N, R.T @ M)
        dp = R @ v
        f = R @ self.loads.local_density(s) + self.fg
        return np.concatenate([dp, (R @ _skew(u)).ravel(), -f, _skew(N) @ dp])  # -p' x N = N x p'

    def breakpoints(self):
        L = self.L
        b = {0.0, L} | {float(d) for d in self.disks} | {float(e) for e in self.end}
        b |= {float(a) for a, _ in self.loads.points}
        for _, _, mu, w in self.loads.gaussians:
            b |= {float(np.clip(mu + k * w, 0.0, L)) for k in (-4, -2, 0, 2, 4)}
        return sorted(x for x in b if 0.0 <= x <= L)

    def integrate(self, tip_rotvec, dense=0, rtol=RTOL, atol=ATOL):
        """Tip to base.  Returns ``(s (M,), Y (M, 18))`` at the breakpoints (and ``dense`` extra points per piece), base first."""
        y = np.zeros(18)
        y[3:12] = Rotation.from_rotvec(tip_rotvec).as_matrix().ravel()
        knots = self.breakpoints()[::-1]
        S, Y, nfev = [], [], 0
        self.vu = np.concatenate([E3, np.zeros(3)])
        for hi, lo in pairwise(knots):
            R = y[3:12].reshape(3, 3)
            for a, F in self.loads.points:  # N(a-) = N(a+) + R F_local
                if abs(a - hi) <= 1e-12:
                    y[12:15] += R @ np.asarray(F, dtype=float)
            S.append(hi)
            Y.append(y.copy())
            if hi - lo <= 0:
                continue
            self.active = self.end >= hi - 1e-12  # tendons running over (lo, hi)
            sol = solve_ivp(self.rhs, (hi, lo), y, method="DOP853", rtol=rtol, atol=atol, t_eval=np.linspace(hi, lo, dense + 2)[1:])
            if sol.status != 0:
                raise RuntimeError(f"reference integration failed: {sol.message}")
            nfev += sol.nfev
            S.extend(sol.t[:-1])
            Y.extend(sol.y.T[:-1])
            y = sol.y[:, -1].copy()
        S.append(0.0)
        Y.append(y.copy())
        self.nfev = nfev
        return np.array(S[::-1]), np.array(Y[::-1])


def solve_tendon_reference(robot, tau, rho=0.0, loads: RefLoads = RefLoads(), *, guess=None, dense=0, steps=1) -> RefTendonShape:
    """Static shape of ``robot`` (a ``crest.mechanics.TendonRobot``) under tensions ``tau`` (T,) [N],
    linear density ``rho`` [kg/m] and ``loads``.

    Shooting on the tip's rotation vector (``guess``, default straight) until ``R(0) = I``
    (``scipy.optimize.root``, hybr, at rtol 1e-7; then chord Newton at rtol 1e-10 to a base
    rotation below 1e-13 rad, accepted below 1e-10 rad).  ``steps`` > 1 ramps tensions and loads in that
    many steps (continuation, for large bends from a straight start).  ``dense`` extra points per
    piece in ``s``/``p``/``R`` (for plots and interpolation).
    """
    tau = np.asarray(tau, dtype=float).reshape(-1)
    x = np.zeros(3) if guess is None else np.asarray(guess, dtype=float)
    for k in range(1, steps + 1):
        c = k / steps
        ld = RefLoads(points=tuple((a, c * np.asarray(F, float)) for a, F in loads.points), gaussians=tuple((c * ax, c * ay, mu, w) for ax, ay, mu, w in loads.gaussians))
        model = _Model(robot, c * tau, rho, ld)

        def base_rotation(z, rtol=RTOL, atol=ATOL, model=model):
            _, Y = model.integrate(z, rtol=rtol, atol=atol)
            return Rotation.from_matrix(Y[0, 3:12].reshape(3, 3)).as_rotvec()

        # a loose pass (~3x fewer steps) finds the tip rotation, chord Newton with its
        # forward-difference Jacobian polishes it at the tight tolerance
        loose = {"rtol": 1e-7, "atol": 1e-11}
        x = root(lambda z, loose=loose: base_rotation(z, **loose), x, method="hybr", options={"xtol": 1e-9}).x
        r0 = base_rotation(x, **loose)
        J = np.stack([(base_rotation(x + 1e-6 * e, **loose) - r0) / 1e-6 for e in np.eye(3)], axis=1)
        for _ in range(8):
            r = base_rotation(x)
            if np.max(np.abs(r)) <= 1e-13:
                break
            x = x - np.linalg.solve(J, r)
    res = float(np.max(np.abs(base_rotation(x))))
    if not np.isfinite(res) or res > 1e-10:
        raise RuntimeError(f"reference shooting did not converge (base rotation {res:.2e} rad)")
    s, Y = model.integrate(x, dense=dense)
    p = Y[:, :3] - Y[0, :3]
    R = Y[:, 3:12].reshape(-1, 3, 3)
    idx = [int(np.argmin(np.abs(s - d))) for d in model.disks]
    return RefTendonShape(
        s=s, p=p, R=R, disks=p[idx], base_wrench=np.concatenate([Y[0, 12:15], Y[0, 15:18]]), tip_rotvec=x, residual=res,
        nfev=model.nfev, loads=loads,
    )


def constant_curvature_tip(robot, tau) -> np.ndarray:
    """Tip position [m] of the weightless, unloaded robot with one tendon ending at the tip.

    Then ``n = -tau t`` and ``m = -r x tau t`` everywhere, the tendon stays parallel to the
    backbone (``t = e3``: ``q = v + u x r`` with ``u x r`` along ``e3``), so the backbone is an arc of
    curvature ``u = tau |r| / EI`` about the axis ``e3 x r``, compressed to ``v3 = 1 - tau / EA``:
    the constant-curvature result of the dissertation (sec. 4.1.1) with the axial strain.
    """
    (t,) = robot.tendons
    rod = robot.rod
    k = float(tau) * t.offset / (rod.E * rod.I)
    v3 = 1.0 - float(tau) / (rod.E * rod.A)
    th = k * rod.L
    # bends toward the tendon's side: +x for a tendon at angle 0 (rotate by its angle)
    d = np.array([np.cos(t.angle), np.sin(t.angle), 0.0])
    return v3 * ((1 - np.cos(th)) / k * d + np.sin(th) / k * E3)
