"""Kinetostatics of a six-rod Stewart-Gough parallel continuum robot (dissertation §2.1).

Six identical Cosserat rods (:class:`Rod`) are clamped upright to linear
actuators at the base, ``p_i(0) = [b_i, q_i]`` with ``R_i(0) = I`` (so
``p_i(0)·e3 = q_i``), and clamped at their tips to a rigid end-effector plate of
pose ``g = (p, R)`` at body-frame points ``r_i``.  The distal boundary
conditions are the plate equilibrium (eq. 2.3)::

    sum_i n_i(L) - F = 0,     sum_i [(p_i(L) - p) x n_i(L) + m_i(L)] - M = 0

(moments about the plate centre ``p``; the dissertation's form about the
origin is this plus ``p x`` the force equation), and the rod-to-plate
constraints (eqs. 2.4-2.5)::

    p + R r_i - p_i(L) = 0,   [log(R_i(L)^T R)]^v = 0.

``F`` and ``M`` are the external force and moment on the plate, base frame
(``M`` about ``p``).  ``tau_i = n_i(0)·e3`` is the axial force the rod puts on
its actuator's load cell (positive in tension).

Shooting: unknowns are the six base wrenches ``w_i = [n_i(0), m_i(0)]`` and the
plate pose (an increment ``dtheta`` with ``R <- R exp(dtheta^)``).  Rod ``i``'s
tip depends only on its own ``w_i``; its six Jacobian columns are exact
forward-mode sensitivities (the variational equations integrated with the
state, :mod:`crest.mechanics._pcr_kernel`), so the whole Jacobian is one
compiled integration of the six rods with six tangent columns each; the
plate-pose columns are analytic.  The Newton iteration (Levenberg-Marquardt
fallback) runs compiled, recomputing the Jacobian only when a step contracts
the residual by less than ``_RHO``, on a grid of a quarter of the steps (a
chord Jacobian: a quarter of the cost; the solution's own Jacobian is on the
full grid).  (Until issue 17 the rod columns were
forward differences, a 42-row batch per iteration, and the actuation
Jacobian central differences over 72 rods.)  :func:`actuation_jacobian` and
:func:`tip_compliance` follow from the exact Jacobian at the solution by the
implicit function theorem (one factorization for both).

* :func:`forward_kinetostatics` -- ``FK_{q,F,M}`` (eq. 2.6): ``q, F, M -> g, tau``.
* :func:`sense_tip_wrench` -- ``FK_{q,tau}`` (eq. 2.7): ``q, tau -> g, F, M``
  (the ``n_i(0)·e3`` unknowns become known, ``F, M`` follow from eq. 2.3).
* :func:`actuation_jacobian` -- ``d xi / d q`` at constant tip wrench, with
  ``xi = [R^T dp, dtheta]`` the body-frame twist of the plate (as in eqs. 2.8-2.9).
* :func:`tip_compliance` -- ``d[p, theta] / d[F, M]`` at constant ``q``.
* :func:`inverse_kinetostatics` -- ``q`` that puts the plate at a pose under a load.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np

from . import _pcr_kernel as _pk
from ._lie import se3, se3_inv, se3_log
from ._rod import DEFAULT_STEPS, Rod, base_state, discretize, integrate

_E3 = np.array([0.0, 0.0, 1.0])


class KinetostaticsError(RuntimeError):
    """The PCR boundary-value problem has no acceptable solution (diverged, unreachable, unstable).

    ``residual`` is the last max scaled residual; ``state`` the last iterate.
    """

    def __init__(self, message: str, residual: float = math.nan, state=None):
        super().__init__(message)
        self.residual = residual
        self.state = state


@dataclass(frozen=True)
class PCR:
    """Geometry and material of a 6-rod Stewart-Gough PCR, SI units.

    Defaults are the dissertation's robot (§2.3): rods 0.3 m, 1.4 mm spring
    steel, clamped to the actuators at radius 0.12 m in pairs at ±18.6° about
    0°/120°/240°, and to the plate at radius 0.11 m in pairs at ±10° about
    pair centres rotated 60° from the base pairs.  ``E = 207 GPa`` is spring
    steel's nominal modulus (the dissertation calibrated 96.86 GPa to absorb
    the prototype's structural compliance).  Angles in radians.

    Rod ``i`` (0..5) sits at base angle ``[-a, a, 120-a, 120+a, 240-a, 240+a]``
    (``a`` = base half-angle) and goes to the nearest plate point, at
    ``[-60+b, 60-b, 60+b, 180-b, 180+b, 300-b]`` (``b`` = plate half-angle,
    pair centres offset by ``plate_rotation``).
    """

    L: float = 0.3
    diameter: float = 1.4e-3
    E: float = 207e9
    G: float = 79e9
    base_radius: float = 0.12
    base_half_angle: float = math.radians(18.6)
    plate_radius: float = 0.11
    plate_half_angle: float = math.radians(10.0)
    plate_rotation: float = math.radians(60.0)

    @property
    def rod(self) -> Rod:
        return Rod.circular(L=self.L, diameter=self.diameter, E=self.E, G=self.G)

    def with_E(self, E: float) -> "PCR":
        return replace(self, E=float(E))

    @property
    def base_angles(self) -> np.ndarray:
        a = self.base_half_angle
        c = np.repeat(np.radians([0.0, 120.0, 240.0]), 2)
        return c + np.tile([-a, a], 3)

    @property
    def plate_angles(self) -> np.ndarray:
        b = self.plate_half_angle
        c = np.repeat(np.radians([0.0, 120.0, 240.0]), 2) + np.tile([-1.0, 1.0], 3) * self.plate_rotation
        return c + np.tile([b, -b], 3)

    @property
    def base_points(self) -> np.ndarray:
        """``(6, 3)`` base attachment points at ``q = 0`` [m]."""
        t = self.base_angles
        return np.stack([self.base_radius * np.cos(t), self.base_radius * np.sin(t), np.zeros(6)], axis=1)

    @property
    def plate_points(self) -> np.ndarray:
        """``(6, 3)`` rod attachment points ``r_i`` in the plate frame [m]."""
        t = self.plate_angles
        return np.stack([self.plate_radius * np.cos(t), self.plate_radius * np.sin(t), np.zeros(6)], axis=1)

    @property
    def force_scale(self) -> float:
        """``EI / L^2`` [N]: scale of rod forces (residual and unknown scaling)."""
        return self.E * math.pi * self.diameter**4 / 64 / self.L**2


@dataclass
class PCRState:
    """A solved kinetostatic state of a :class:`PCR` (SI, base frame)."""

    robot: PCR
    q: np.ndarray  # (6,) actuator strokes [m]
    w: np.ndarray  # (6, 6) base wrenches [n_i(0), m_i(0)] [N, N m]
    p: np.ndarray  # (3,) plate centre [m]
    R: np.ndarray  # (3, 3) plate orientation
    F: np.ndarray  # (3,) external force on the plate [N]
    M: np.ndarray  # (3,) external moment on the plate about p [N m]
    tips: np.ndarray  # (6, 18) rod tip states
    residual: float  # max |scaled residual|
    iterations: int
    converged: bool
    steps: int = DEFAULT_STEPS
    K_env: np.ndarray | None = None  # (3, 3) environment stiffness in the load model (FK_{q,F,M})
    _lin: tuple | None = field(default=None, repr=False)
    _J: np.ndarray | None = field(default=None, repr=False)  # exact Jacobian here or nearby (warm starts)
    _J_here: bool = field(default=False, repr=False)  # _J is the one at this state

    @property
    def tau(self) -> np.ndarray:
        """``(6,)`` load-cell forces ``n_i(0)·e3`` [N], positive in tension."""
        return self.w[:, 2].copy()

    @property
    def g(self) -> np.ndarray:
        """``(4, 4)`` plate pose."""
        return se3(self.R, self.p)

    def rods(self, steps: int | None = None):
        """The six rods integrated at this state (a :class:`RodSolution`, B = 6)."""
        return integrate(self.robot.rod, _y0(self.robot, self.q, self.w), (), steps or self.steps)


# ---------------------------------------------------------------------------
# residual pieces


def _base_positions(robot: PCR, q) -> np.ndarray:
    P = robot.base_points.copy()
    P[:, 2] = q
    return P


def _y0(robot: PCR, q, w, P=None) -> np.ndarray:
    """Base states ``(reps * 6, 18)`` for wrenches ``w (reps, 6, 6)`` (or ``(6, 6)``) at strokes ``q``."""
    if P is None:
        P = _base_positions(robot, np.asarray(q, float))
    w = np.asarray(w, float).reshape(-1, 6, 6)
    reps = w.shape[0]
    P = np.broadcast_to(P, (reps, 6, 3)).reshape(-1, 3)
    W = w.reshape(-1, 6)
    return base_state(W[:, :3], W[:, 3:], P, None)


def _plate_wrench(tips, p) -> np.ndarray:
    """``(6,)`` eq. 2.3's rod side at the tips ``(6, 18)``: ``[sum n_i(L), sum (p_i(L) - p) x n_i(L) + m_i(L)]``."""
    out = np.empty(6)
    _pk.plate_wrench(np.ascontiguousarray(tips, dtype=float), np.asarray(p, dtype=float), out)
    return out


@lru_cache(maxsize=64)
def _grid(rod: Rod, B: int, steps: int):
    """The unloaded integration grid of ``B`` rods (what :func:`integrate` builds), built once."""
    return discretize(rod, (), B, steps)


_COLS = {
    "FM": np.arange(42),
    "tau": np.array([6 * i + j for i in range(6) for j in (0, 1, 3, 4, 5)] + list(range(36, 42))),
}


@lru_cache(maxsize=64)
def _geometry(robot: PCR, steps: int):
    """What every problem of ``robot`` shares, built once: ``(rod, base points, plate points, grid row,
    chord-Jacobian grid row, kse_inv, kbt_inv)``."""
    rod = robot.rod
    kse_inv, kbt_inv = rod._inverses()
    if kse_inv[0] != kse_inv[1] or kbt_inv[0] != kbt_inv[1]:
        raise ValueError("the PCR kernels assume circular rods")
    s = _grid(rod, 1, steps).s[0].copy()
    s_jac = np.linspace(s[0], s[-1], _chord_steps(steps) + 1)
    return rod, robot.base_points, np.ascontiguousarray(robot.plate_points), s, s_jac, kse_inv, kbt_inv


def _chord_steps(steps: int) -> int:
    """RK4 steps of the chord Jacobians' rod integrations: a quarter of ``steps``, at least 12 (or ``steps``)."""
    return min(steps, max(12, -(-steps // 4)))


class _Problem:
    """Scaled residual and exact Jacobian of eqs. 2.3-2.5 for one robot and one set of knowns.

    Unknowns (scaled): the six base wrenches ``w_i / [Fc, Fc, Fc, Fc L, Fc L, Fc L]``
    (``Fc = EI / L^2``) and the plate pose ``[dp / L, dtheta]``; residuals: the
    rod-to-plate constraints ``[(p_i(L) - p - R r_i) / L, log(R^T R_i(L))^v]``
    and, in FK_{q,F,M}, the plate equilibrium over ``[Fc, Fc L]``.  Evaluated by
    the compiled kernels of :mod:`crest.mechanics._pcr_kernel`.
    """

    def __init__(self, robot: PCR, q, *, mode: str, F=None, M=None, tau=None, K_env=None, p_env=None, steps=DEFAULT_STEPS):
        self.robot = robot
        self.q = np.asarray(q, dtype=float).reshape(6)
        self.mode = mode
        self.steps = int(steps)
        self.rod, base, self.r, s, self.s_jac, kse_inv, kbt_inv = _geometry(robot, self.steps)
        self.P0 = base.copy()
        self.P0[:, 2] = self.q
        Fc = robot.force_scale
        L = robot.L
        self.L, self.Fc = L, Fc
        self.wscale = np.array([Fc, Fc, Fc, Fc * L, Fc * L, Fc * L])
        self.F = np.zeros(3) if F is None else np.asarray(F, float).reshape(3)
        self.M = np.zeros(3) if M is None else np.asarray(M, float).reshape(3)
        self.tau = None if tau is None else np.asarray(tau, float).reshape(6)
        self.K_env = None if K_env is None else np.asarray(K_env, float).reshape(3, 3)
        self.p_env = np.zeros(3) if p_env is None else np.asarray(p_env, float).reshape(3)
        self.last_J = None
        self.last_J_here = False
        self.n_res = 42 if mode == "FM" else 36
        # the compiled kernels' problem arguments: (P0, s, kse_inv, kbt_inv, rp, L, Fc, fm, F, M, K_env, has_K, p_env)
        self._args = (
            self.P0, s, kse_inv, kbt_inv, self.r, L, Fc, mode == "FM",
            self.F, self.M, np.zeros((3, 3)) if self.K_env is None else self.K_env, self.K_env is not None, self.p_env,
        )

    def applied_force(self, p):
        if self.K_env is None:
            return self.F
        return self.F - self.K_env @ (p - self.p_env)

    # --- evaluation -------------------------------------------------------
    def evaluate(self, w, p, R, tangent: bool = False):
        """One integration of the six rods at base wrenches ``w (6, 6)`` and plate pose ``(p, R)``.

        Returns ``(tips (6, 18), r (n_res,), J)``: with ``tangent`` the exact
        scaled Jacobian ``J (42, 42)`` (always the FK_{q,F,M} layout: FK_{q,tau}
        uses its first 36 rows, the equilibrium rows serve the stability check),
        else ``None``.
        """
        tips, r, J = np.empty((6, 18)), np.empty(42), np.empty((42, 42))
        ok = _pk.evaluate(
            *self._args, np.ascontiguousarray(w, dtype=float), np.asarray(p, float), np.ascontiguousarray(R, dtype=float),
            tangent, np.empty((6, 18)), tips, np.empty((6, _pk.NTAN, _pk.NCOL)), r, np.empty((6, 3)), J,
        )
        r = r[: self.n_res] if ok else np.full(self.n_res, np.inf)
        return tips, r, (J if tangent else None)

    def residual(self, tips, p, R):
        """Scaled residual ``(n_res,)`` at given tips ``(6, 18)``."""
        r = np.empty(42)
        ok = _pk.residual(
            np.ascontiguousarray(tips, dtype=float), np.asarray(p, float), np.ascontiguousarray(R, dtype=float), self.r,
            self.L, self.Fc, self.mode == "FM", self.applied_force(np.asarray(p, float)), self.M, r, np.empty((6, 3)),
        )
        return r[: self.n_res] if ok else np.full(self.n_res, np.inf)

    # --- unknown packing ---------------------------------------------------
    def cols(self):
        """The free unknowns among the 42: all in FK_{q,F,M}, all but the known ``n_i(0)·e3`` in FK_{q,tau}."""
        return _COLS[self.mode]

    def toward(self, start: "PCRState", lam: float) -> "_Problem":
        """The problem whose knowns are ``lam`` of the way from ``start``'s to this one's (homotopy)."""
        q = start.q + lam * (self.q - start.q)
        if self.mode == "tau":
            return _Problem(self.robot, q, mode="tau", tau=start.tau + lam * (self.tau - start.tau), steps=self.steps)
        F = (1 - lam) * start.F + lam * self.F
        M = (1 - lam) * start.M + lam * self.M
        K = None if self.K_env is None else lam * self.K_env
        return _Problem(self.robot, q, mode="FM", F=F, M=M, K_env=K, p_env=self.p_env, steps=self.steps)

    def fix_known(self, w):
        if self.mode == "tau":
            w = w.copy()
            w[:, 2] = self.tau
        return w


def _initial_guess(robot: PCR, q, F, tau):
    """Guided-beam (fixed-fixed, parallel ends) base wrenches for the nominal plate pose."""
    q = np.asarray(q, float)
    rod = robot.rod
    base = _base_positions(robot, q)
    lateral = robot.plate_points[:, :2] - base[:, :2]
    d2 = np.mean(np.sum(lateral**2, axis=1))
    p = np.array([0.0, 0.0, np.mean(q) + robot.L - 0.6 * d2 / robot.L])
    R = np.eye(3)
    w = np.zeros((6, 6))
    w[:, :2] = 12 * rod.EI / robot.L**3 * lateral
    if tau is not None:
        w[:, 2] = tau
    elif F is not None:
        w[:, :3] += np.asarray(F, float) / 6
    w[:, 3:] = 0.5 * robot.L * np.cross(_E3, w[:, :3])
    return w, p, R


_RHO = 0.1  # recompute the chord Jacobian when a Newton step contracts the residual by less than this


def _newton(prob: _Problem, w, p, R, lam, tol, max_iter, J0=None, want_J=False):
    """Newton steps (LM-damped when a step does not reduce the residual) from ``(w, p, R)``, compiled.

    Trials integrate the six rods alone; a chord Jacobian (the rods with their
    tangent columns, one integration on the coarser grid ``prob.s_jac``) is
    recomputed at the current point only when a step contracted the residual
    by less than ``_RHO``, or failed from an older Jacobian
    (:func:`crest.mechanics._pcr_kernel.newton`).  ``J0``: a
    Jacobian from a nearby point (the previous solution) for the first step.
    Sets ``prob.last_J`` to the newest Jacobian of this call (None if there was
    none) and ``prob.last_J_here`` if it is the one at the returned point
    (always, if converged, with ``want_J``: computed in the compiled call).
    """
    w = np.array(w, dtype=float, order="C")
    p = np.array(p, dtype=float)
    R = np.array(R, dtype=float, order="C")
    J = np.zeros((42, 42)) if J0 is None else np.array(J0, dtype=float, order="C")
    T = np.empty((6, 18))
    tau = np.zeros(6) if prob.tau is None else prob.tau
    norm, it, jstate = _pk.newton(
        *prob._args, tau, prob.cols(), w, p, R, float(lam), float(tol), int(max_iter), J, 0 if J0 is None else 1, _RHO, T, prob.s_jac, bool(want_J),
    )
    prob.last_J = J if jstate > 0 else None
    prob.last_J_here = jstate == 1
    return w, p, R, T, float(norm), int(it)


def _solve(prob: _Problem, guess, tol, max_iter, direct: bool = True, want_J: bool = True):
    """Direct Newton from ``guess``; on failure, a homotopy in the knowns from ``guess``.

    Cold starts (``guess=None``) first solve the unloaded robot at the same
    strokes from a guided-beam guess, then continue the load from there.
    ``direct=False`` goes straight to the homotopy from ``guess``.  ``want_J``:
    the solution comes with its exact Jacobian (for the stability check and the linearization).
    """
    if guess is None:
        w, p, R = _initial_guess(prob.robot, prob.q, None, None)
        free = _Problem(prob.robot, prob.q, mode="FM", steps=prob.steps)
        w, p, R, T, norm, it = _newton(free, w, p, R, 1e-3, tol, max_iter)
        if norm > tol:
            return w, p, R, T, norm, it
        guess = _state(free, w, p, R, T, norm, it, tol, np.zeros(3), np.zeros(3))
        total = it
    else:
        total = 0
        J0 = guess._J
        if prob.mode == "FM" and (prob.K_env is not None or guess.K_env is not None):
            J0 = None  # the environment's columns differ
        w, p, R, T, norm = prob.fix_known(np.array(guess.w, float)), np.array(guess.p, float), np.array(guess.R, float), None, math.inf
        if direct:
            w, p, R, T, norm, it = _newton(prob, w, p, R, 0.0, tol, min(max_iter, 20), J0=J0, want_J=want_J)
            total += it
            if norm <= tol:
                return w, p, R, T, norm, total
    lam, h = 0.0, 1.0
    start = guess
    best = (w, p, R, T, norm)
    while lam < 1.0 and total < 4 * max_iter:
        trial = min(1.0, lam + h)
        sub = prob.toward(guess, trial)
        w, p, R, T, norm, it = _newton(
            sub, sub.fix_known(np.array(start.w, float)), np.array(start.p, float), np.array(start.R, float), 0.0, tol, 15, want_J=want_J and trial == 1.0
        )
        total += it
        if norm <= tol and np.isfinite(w).all():
            lam = trial
            F = sub.applied_force(p) if sub.mode == "FM" else np.zeros(3)
            start = _state(sub, w, p, R, T, norm, it, tol, F, sub.M)
            prob.last_J = sub.last_J if trial == 1.0 else None
            prob.last_J_here = sub.last_J_here and trial == 1.0
            best = (w, p, R, T, norm)
            h = min(2 * h, 1.0)
        else:
            h /= 2
            if h < 1 / 256:
                break
    if lam < 1.0:  # report the target problem's residual at the furthest point reached
        w, p, R, T, _ = best
        w = prob.fix_known(w)
        T, r, _ = prob.evaluate(w, p, R)
        norm = float(np.max(np.abs(r))) if np.isfinite(r).all() else float("inf")
    return w, p, R, T, norm, total


def _check_q(q):
    q = np.asarray(q, dtype=float).reshape(-1)
    if q.shape != (6,) or not np.isfinite(q).all():
        raise ValueError(f"q must be 6 finite actuator strokes [m], got {q!r}")
    return q


def _state(prob, w, p, R, T, norm, it, tol, F, M, K_env=None):
    return PCRState(
        robot=prob.robot, q=prob.q.copy(), w=w, p=p, R=R, F=np.asarray(F, float), M=np.asarray(M, float), tips=T,
        residual=norm, iterations=it, converged=bool(norm <= tol), steps=prob.steps, K_env=K_env,
    )


def _fail(what, state, tol):
    return KinetostaticsError(
        f"{what} did not converge after {state.iterations} iterations: last residual {state.residual:.3g} "
        f"(scaled; tolerance {tol:.0e}); the pose is unreachable or the load cannot be held",
        residual=state.residual,
        state=state,
    )


def forward_kinetostatics(
    robot: PCR,
    q,
    F=(0.0, 0.0, 0.0),
    M=(0.0, 0.0, 0.0),
    *,
    guess: PCRState | None = None,
    K_env=None,
    p_env=None,
    steps: int = DEFAULT_STEPS,
    tol: float = 1e-12,
    max_iter: int = 60,
    check: bool = True,
) -> PCRState:
    """``FK_{q,F,M}`` (eq. 2.6): plate pose and load-cell forces from strokes and tip wrench.

    ``q`` (6,) actuator strokes [m]; ``F`` [N] and ``M`` [N m] external wrench on
    the plate (base frame, ``M`` about the plate centre).  Optionally the
    force depends on the plate position, ``F(p) = F - K_env (p - p_env)``
    (a spring environment, ``K_env`` (3, 3) [N/m]).  ``guess``: a previous
    state to warm-start from.  ``tol`` bounds the max scaled residual
    (positions / L, forces / (EI/L^2)).  With ``check`` (default) a
    non-converged or unstable (buckled) solution raises
    :class:`KinetostaticsError` naming the last residual.
    """
    q = _check_q(q)
    F = np.asarray(F, dtype=float).reshape(3)
    M = np.asarray(M, dtype=float).reshape(3)
    if not (np.isfinite(F).all() and np.isfinite(M).all()):
        raise ValueError("F and M must be finite")
    prob = _Problem(robot, q, mode="FM", F=F, M=M, K_env=K_env, p_env=p_env, steps=steps)
    w, p, R, T, norm, it = _solve(prob, guess, tol, max_iter, want_J=check)
    Fa = prob.applied_force(p)
    st = _state(prob, w, p, R, T, norm, it, tol, Fa, M, K_env=prob.K_env)
    st._J, st._J_here = prob.last_J, prob.last_J_here
    if check:
        if not st.converged or not np.isfinite(w).all():
            raise _fail("forward kinetostatics FK_{q,F,M}", st, tol)
        _check_stable(st, st._J if st._J_here else None)
    return st


def sense_tip_wrench(
    robot: PCR,
    q,
    tau,
    *,
    guess: PCRState | None = None,
    steps: int = DEFAULT_STEPS,
    tol: float = 1e-12,
    max_iter: int = 60,
    check: bool = True,
) -> PCRState:
    """``FK_{q,tau}`` (eq. 2.7): plate pose and tip wrench from strokes and load-cell forces.

    ``tau`` (6,) [N] are the axial forces ``n_i(0)·e3`` (tension positive).
    Returns a state whose ``F``, ``M`` are the estimated external wrench
    (from eq. 2.3 at the solved tips).  Warm-start with ``guess``.
    """
    q = _check_q(q)
    tau = np.asarray(tau, dtype=float).reshape(-1)
    if tau.shape != (6,) or not np.isfinite(tau).all():
        raise ValueError(f"tau must be 6 finite load-cell forces [N], got {tau!r}")
    prob = _Problem(robot, q, mode="tau", tau=tau, steps=steps)

    def solve(direct):
        w, p, R, T, norm, it = _solve(prob, guess, tol, max_iter, direct=direct, want_J=check)
        wrench = _plate_wrench(T, p)
        st = _state(prob, w, p, R, T, norm, it, tol, wrench[:3], wrench[3:])
        st._J, st._J_here = prob.last_J, prob.last_J_here
        return st

    st = solve(True)
    if not check:
        return st
    if not st.converged or not np.isfinite(st.w).all():
        raise _fail("tip-wrench sensing FK_{q,tau}", st, tol)
    try:
        _check_stable(st, st._J if st._J_here else None)
    except KinetostaticsError:
        # at large loads q, tau can also be met by an unstable equilibrium: follow the stable
        # branch from the guess by continuation instead
        if guess is None:
            raise
        st = solve(False)
        if not st.converged:
            raise _fail("tip-wrench sensing FK_{q,tau}", st, tol) from None
        _check_stable(st, st._J if st._J_here else None)
    return st


def _linearize(state: PCRState, J=None):
    """The exact Jacobian at ``state`` (FK_{q,F,M} formulation, with the state's environment spring) and,
    from its one factorization, the plate compliance and the actuation Jacobian (cached).

    Implicit function theorem on the scaled residual ``r(x; q, F, M) = 0``:
    ``dx = -J^-1 (d r / d [F, M, q]) d[F, M, q]`` (compiled, :func:`crest.mechanics._pcr_kernel.linearize`;
    raises :class:`KinetostaticsError` if ``J`` is singular).  The Jacobian becomes the
    state's warm-start Jacobian (``_J``) for the next solve.  ``J``: the solver's
    exact Jacobian at ``state``, if it has one (saves an integration).
    """
    if state._lin is None:
        L, Fc = state.robot.L, state.robot.force_scale
        if J is None:
            prob = _Problem(state.robot, state.q, mode="FM", F=state.F, M=state.M, K_env=state.K_env, p_env=state.p, steps=state.steps)
            T, _, J = prob.evaluate(state.w, state.p, state.R, tangent=True)
        else:
            T = state.tips
        C, Jq = np.empty((6, 6)), np.empty((6, 6))
        if not _pk.linearize(J, np.ascontiguousarray(T, dtype=float), np.ascontiguousarray(state.R, dtype=float), L, Fc, C, Jq):
            raise KinetostaticsError(
                f"the kinetostatic Jacobian is singular at this state (a bifurcation), last residual {state.residual:.3g}",
                residual=state.residual,
                state=state,
            )
        state._lin = (J, C, Jq)
        state._J = J
    return state._lin


def actuation_jacobian(state: PCRState) -> np.ndarray:
    """``J (6, 6)``: body twist ``[R^T dp, dtheta]`` of the plate per unit stroke [m/m, rad/m].

    Holds the external wrench (and any environment spring of the state)
    constant.  Exact (forward-mode sensitivities of the rods and the implicit
    function theorem), computed once per state together with :func:`tip_compliance`.
    """
    return _linearize(state)[2].copy()


def tip_compliance(state: PCRState) -> np.ndarray:
    """``C (6, 6)``: ``[dp, R dtheta]`` (base frame) per ``[dF, dM]`` at constant strokes [m/N, ...].

    Includes the environment spring if the state was solved with one.  The
    plate's natural translational stiffness is ``inv(C[:3, :3])``.
    """
    return _linearize(state)[1].copy()


def _check_stable(state: PCRState, J=None):
    """Raise if the equilibrium is unstable: the plate compliance (exact, at ``state``) is not positive definite.

    ``J``: the solver's exact Jacobian at ``state``, if it has one.
    """
    C = _linearize(state, J)[1]
    L = state.robot.L
    # [dp, L dtheta] per [F, M / L]: congruent, same inertia; positive definite iff a Cholesky factorization exists
    if _pk.positive_definite(C, L, state.robot.force_scale / L):
        return
    D = np.diag([1, 1, 1, L, L, L])
    Cs = D @ C @ D * (state.robot.force_scale / L)
    ev = np.linalg.eigvalsh(0.5 * (Cs + Cs.T))
    if not np.all(ev > 0):
        raise KinetostaticsError(
            f"the robot cannot hold this load: the equilibrium found is unstable (rods buckle; smallest compliance "
            f"eigenvalue {ev.min():.3g}), last residual {state.residual:.3g}",
            residual=state.residual,
            state=state,
        )


def inverse_kinetostatics(
    robot: PCR,
    g_target,
    F=(0.0, 0.0, 0.0),
    M=(0.0, 0.0, 0.0),
    *,
    q0=None,
    guess: PCRState | None = None,
    steps: int = DEFAULT_STEPS,
    tol: float = 1e-10,
    max_iter: int = 30,
) -> PCRState:
    """Strokes ``q`` that put the plate at ``g_target`` (4x4) under the wrench ``F, M``.

    Newton on ``q`` with :func:`actuation_jacobian`; ``tol`` is on the pose
    error twist (metres and radians).  Raises :class:`KinetostaticsError` with
    the last pose error when the pose is unreachable.
    """
    g_target = np.asarray(g_target, dtype=float)
    q = np.zeros(6) if q0 is None else _check_q(q0)
    st = forward_kinetostatics(robot, q, F, M, guess=guess, steps=steps)
    err = se3_log(se3_inv(st.g) @ g_target)
    for it in range(max_iter):
        e = float(np.max(np.abs(err)))
        if e <= tol:
            return st
        Jq = actuation_jacobian(st)
        dq = np.linalg.solve(Jq, err)
        # keep steps moderate (a fraction of the rod length) so FK stays near its branch
        s = min(1.0, 0.05 * robot.L / max(np.max(np.abs(dq)), 1e-300))
        try:
            st = forward_kinetostatics(robot, st.q + s * dq, F, M, guess=st, steps=steps)
        except KinetostaticsError as ex:
            raise KinetostaticsError(f"inverse kinetostatics: target pose unreachable ({ex}); last pose error {e:.3g}", residual=e) from None
        err = se3_log(se3_inv(st.g) @ g_target)
    e = float(np.max(np.abs(err)))
    if e <= tol:
        return st
    raise KinetostaticsError(f"inverse kinetostatics did not reach the pose after {max_iter} iterations: last pose error {e:.3g} (m, rad)", residual=e, state=st)


def nominal_pose(robot: PCR, q=None) -> np.ndarray:
    """The unloaded plate pose at strokes ``q`` (default all zero), ``(4, 4)``."""
    return forward_kinetostatics(robot, np.zeros(6) if q is None else q).g
