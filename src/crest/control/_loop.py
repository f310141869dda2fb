"""Quasi-static closed-loop simulation of the PCR stiffness controller (Figs. 2.3-2.4).

Each control cycle:

1. the *true* robot (its own :class:`~crest.mechanics.PCR`, possibly not the
   controller's model) is solved at its actuator strokes under the
   environment's load (``FK_{q,F,M}``, eq. 2.6);
2. sensors read it with seeded noise: strokes ``q_m``, load cells ``tau_m``,
   tracker ``p_s`` (the tracker only measures; the controller never sees it);
3. the controller estimates ``g_hat, F_hat`` from ``q_m, tau_m`` with its model
   (``FK_{q,tau}``, eq. 2.7), forms ``g_c`` (eq. 2.9), the target ``p_t``
   (eq. 2.2, ``R_t = R_r``) and the command ``q_c`` (eq. 2.8);
4. the servos reach ``q_c`` before the next cycle.

``g_c`` (eq. 2.9) is evaluated at the start of each cycle with the newest
estimate ``g_hat`` and the previous command, i.e. the pose the model predicts
at the commanded strokes under the current load.  The loop is then a single
integrator on the stiffness error ``e = K_d^-1 F - (p - p_r)``: in free space
(or under a hanging mass) one cycle with ``alpha = beta = 1`` removes it to
first order (2-3 cycles with the nonlinearity), and
against a spring environment of stiffness ``K_e`` a scalar analysis gives the
per-cycle factor ``1 - alpha beta K_r (K_d + K_e) / (K_d (K_r + K_e))`` (``K_r``
the robot's natural stiffness), so convergence is monotone when
``alpha beta <= K_d (K_r + K_e) / (K_r (K_d + K_e))`` (see :func:`monotone_alpha`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..mechanics._lie import se3
from ..mechanics._pcr import PCR, KinetostaticsError, PCRState, actuation_jacobian, forward_kinetostatics, sense_tip_wrench
from ._law import commanded_pose, damped_step, stiffness_matrix, stiffness_target

G_STANDARD = 9.80665  # m/s^2


@dataclass(frozen=True)
class SensorNoise:
    """One-sigma Gaussian sensor noise, SI (defaults: the dissertation's ±0.5 N, ±0.3 mm, ±0.2 mm)."""

    load_cell: float = 0.5  # N
    actuator: float = 0.3e-3  # m
    tracker: float = 0.2e-3  # m

    @classmethod
    def none(cls) -> "SensorNoise":
        return cls(0.0, 0.0, 0.0)


@dataclass(frozen=True)
class HangingMass:
    """A mass hung from the plate centre: constant force ``mass * g * direction`` [N]."""

    mass: float  # kg
    direction: tuple = (0.0, 0.0, -1.0)  # unit vector of gravity, base frame
    g: float = G_STANDARD

    def force(self) -> np.ndarray:
        d = np.asarray(self.direction, float)
        return self.mass * self.g * d / np.linalg.norm(d)

    def solve(self, robot: PCR, q, guess=None, **kw) -> PCRState:
        return forward_kinetostatics(robot, q, self.force(), guess=guess, **kw)


@dataclass(frozen=True)
class SpringEnvironment:
    """A spring contact at the plate centre, any stiffness (compliant to rigid).

    ``stiffness`` [N/m]; ``anchor`` a point of the undeformed surface [m];
    ``normal`` its outward unit normal (toward free space).  Unilateral:
    the force ``k max(0, -n·(p - anchor)) n`` only pushes.  With
    ``normal=None`` it is a bilateral spring ``-K (p - anchor)`` (``K`` scalar
    or 3x3).
    """

    stiffness: float | np.ndarray
    anchor: tuple
    normal: tuple | None = (0.0, 0.0, -1.0)

    def _K(self):
        if self.normal is None:
            return stiffness_matrix(self.stiffness)
        n = np.asarray(self.normal, float)
        n = n / np.linalg.norm(n)
        return float(self.stiffness) * np.outer(n, n)

    def penetration(self, p) -> float:
        if self.normal is None:
            return 0.0
        n = np.asarray(self.normal, float)
        return float(-(n / np.linalg.norm(n)) @ (np.asarray(p, float) - np.asarray(self.anchor, float)))

    def solve(self, robot: PCR, q, guess=None, **kw) -> PCRState:
        K = self._K()
        if self.normal is None:
            return forward_kinetostatics(robot, q, guess=guess, K_env=K, p_env=self.anchor, **kw)
        in_contact = guess is not None and guess.K_env is not None
        for _ in range(3):  # active set: free <-> contact
            if in_contact:
                st = forward_kinetostatics(robot, q, guess=guess, K_env=K, p_env=self.anchor, **kw)
                if self.penetration(st.p) >= 0:
                    return st
            else:
                st = forward_kinetostatics(robot, q, guess=guess, **kw)
                if self.penetration(st.p) <= 0:
                    return st
            in_contact = not in_contact
        return st


def monotone_alpha(K_r: float, K_d: float, K_e: float = 0.0, beta: float = 1.0) -> float:
    """Largest ``alpha`` for monotone (non-oscillating) convergence, scalar analysis (module docstring)."""
    return K_d * (K_r + K_e) / (K_r * (K_d + K_e)) / beta


@dataclass
class Estimate:
    """What the controller believed in one cycle (SI, base frame)."""

    p_hat: np.ndarray
    F_hat: np.ndarray
    M_hat: np.ndarray
    p_t: np.ndarray
    q_c: np.ndarray


@dataclass
class StiffnessController:
    """The controller of Fig. 2.4 around the model ``model``.

    ``K_d`` desired stiffness (scalar, diagonal or 3x3) [N/m]; ``g_r`` (4, 4)
    reference pose; ``beta`` integral gain (eq. 2.2); ``alpha`` damping of the
    inverse kinetostatics (eq. 2.8).  ``tol`` is the sensing solve tolerance.
    """

    model: PCR
    K_d: np.ndarray
    g_r: np.ndarray
    beta: float = 1.0
    alpha: float = 1.0
    tol: float = 1e-11
    q_c: np.ndarray | None = None
    state: PCRState | None = field(default=None, repr=False)

    def __post_init__(self):
        self.K_d = stiffness_matrix(self.K_d)
        self.g_r = np.asarray(self.g_r, dtype=float)

    def update(self, q_m, tau_m) -> Estimate:
        """One cycle: measured strokes [m] and load cells [N] -> command (``Estimate.q_c``)."""
        q_m = np.asarray(q_m, dtype=float)
        est = sense_tip_wrench(self.model, q_m, tau_m, guess=self.state, tol=self.tol)
        self.state = est
        J = actuation_jacobian(est)
        q_prev = q_m if self.q_c is None else self.q_c
        g_c = commanded_pose(est.g, J, q_prev, q_m)  # eq. 2.9
        p_t = stiffness_target(est.p, est.F, self.g_r[:3, 3], g_c[:3, 3], self.K_d, self.beta)  # eq. 2.2
        g_t = se3(self.g_r[:3, :3], p_t)
        q_c = damped_step(q_m, J, est.g, g_t, self.alpha)  # eq. 2.8
        self.q_c = q_c
        return Estimate(p_hat=est.p.copy(), F_hat=est.F.copy(), M_hat=est.M.copy(), p_t=p_t, q_c=q_c.copy())


@dataclass
class ClosedLoopResult:
    """Per-cycle history, arrays with a leading cycle axis (SI, base frame)."""

    q: np.ndarray  # (K, 6) true strokes
    p: np.ndarray  # (K, 3) true plate position
    p_s: np.ndarray  # (K, 3) tracker reading
    F: np.ndarray  # (K, 3) true external force
    p_hat: np.ndarray  # (K, 3)
    F_hat: np.ndarray  # (K, 3)
    p_t: np.ndarray  # (K, 3)
    true_state: PCRState  # last true state (warm start for a continuation)
    q_next: np.ndarray  # strokes commanded after the last cycle


def simulate_closed_loop(
    robot: PCR,
    controller: StiffnessController,
    environment,
    q0,
    cycles: int,
    *,
    noise: SensorNoise = SensorNoise(),
    rng: np.random.Generator | None = None,
    true_state: PCRState | None = None,
    steps: int | None = None,
) -> ClosedLoopResult:
    """Run ``cycles`` control cycles of the true ``robot`` from strokes ``q0`` [m].

    ``environment`` is a :class:`HangingMass` or :class:`SpringEnvironment`
    (anything with ``solve(robot, q, guess) -> PCRState``).  ``rng`` seeds the
    sensor noise (default: seed 0).  Raises
    :class:`~crest.mechanics.KinetostaticsError` if the true robot cannot
    hold the load at some cycle.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    kw = {} if steps is None else {"steps": steps}
    q = np.asarray(q0, dtype=float).copy()
    rec = {k: [] for k in ("q", "p", "p_s", "F", "p_hat", "F_hat", "p_t")}
    st = true_state
    for _ in range(int(cycles)):
        st = environment.solve(robot, q, guess=st, **kw)
        q_m = q + noise.actuator * rng.standard_normal(6)
        tau_m = st.tau + noise.load_cell * rng.standard_normal(6)
        p_s = st.p + noise.tracker * rng.standard_normal(3)
        est = controller.update(q_m, tau_m)
        for k, v in (("q", q), ("p", st.p), ("p_s", p_s), ("F", st.F), ("p_hat", est.p_hat), ("F_hat", est.F_hat), ("p_t", est.p_t)):
            rec[k].append(np.array(v, dtype=float))
        q = est.q_c
    if st is None:
        raise ValueError("cycles must be at least 1")
    return ClosedLoopResult(**{k: np.array(v) for k, v in rec.items()}, true_state=st, q_next=q)


__all__ = [
    "ClosedLoopResult",
    "Estimate",
    "HangingMass",
    "KinetostaticsError",
    "SensorNoise",
    "SpringEnvironment",
    "StiffnessController",
    "monotone_alpha",
    "simulate_closed_loop",
]
