"""Load estimation for tendon-driven robots from tracked disks (dissertation sec. 4.1-4.2).

The weighted least-squares problem of eq. 4.1 with unknowns
``x = [alpha (6), gamma (4 K), zeta (6), dtau (T)]`` -- the base wrench of
eq. 4.8, the Gaussian loads of eq. 4.3 (:class:`crest.mechanics.Gaussian`), the
registration twist and the tension errors; the solvers see ``gamma`` with each
Gaussian's resultant [N] and centre [m] in place of its amplitude and ``eta``
(:meth:`TendonProblem.split`) -- and whitened residuals

* marker residuals ``(T(zeta) p_hat_k(x) - p_k) / sigma`` for the D disks,
  with ``T(zeta) p = exp(omega^) p + t`` mapping the model's base frame into
  the tracker frame (``zeta = [omega, t]``);
* the distal boundary conditions ``c(x)`` of eq. 4.7 with ``W_c -> infinity``:
  ``alpha`` is eliminated -- every evaluation solves ``c(alpha; u) = 0`` for
  its rows (chord Newton, warm-started and predicted to first order), and the
  Jacobian follows from the implicit-function theorem, ``d alpha / du =
  -(dc/d alpha)^-1 dc/du``, out of ONE batched integration of ``7 + 4 K + T``
  robots.  (Left free with a large ``W_c``, ``alpha`` makes LM and the EKF crawl
  along the constraint: measured 80 mm RMS after 100 LM iterations.)
* Gaussian priors: on ``zeta`` (the registration fitted by ``crest calibrate``,
  or a few mm / degrees), on each width parameter (centred on a point-like
  5 mm load: 9 markers cannot resolve a width), and ``dtau / sigma_tau`` (the
  measured tensions carry noise; taken as exact, 0.05 N biases the shape by
  ~0.7 mm at the tip of the 1-DoF robot).

Solvers: the iterated EKF of eq. 4.2 (``Q`` as a damping that is reduced when a
step would raise the cost), as the opening move, polished by
Levenberg-Marquardt; or LM alone.  Load centres are bounded to [0, L] by
projection.  Converged when a full Gauss-Newton step would lower the cost by
less than :data:`GAIN_TOL` (chi^2 / 2 units: at most 0.2 sigma left to go).
Starts (:func:`grid_starts`): every K-tuple of a grid of centres, its forces,
registration and tension errors fitted with the centres held -- all tuples in
one batch (:func:`fit_rows`) -- and the best few solved in full.
Covariance: Gauss-Newton, ``(J_m^T J_m / sigma_hat^2 + J_p^T J_p)^-1`` (marker rows scaled by
the residuals' level over all ``m - n`` degrees of freedom, prior rows as they are;
:func:`~crest.estimation._covariance.posterior_covariance`).  The solvers are crest's one fitting
core (:mod:`crest.estimation._solvers`); this module is the tendon robot's adapter on it: the
problem, its policy (:meth:`TendonProblem.solver_options`), the start search and the mapping
from the unknowns to loads.

:func:`calibrate_density` fits the linear density ``rho`` (eq. 4.9) over many
gravity-only poses at once (sec. 4.2.1), with one shared registration -- or, for poses
registered one by one through base markers, one registration per pose with its own prior.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from itertools import combinations

import numpy as np
from scipy.special import erf

from ..mechanics import Gaussian
from ..mechanics._loads import sigmoid_bound_inverse
from ..mechanics._tendon import TENDON_STEPS, TendonRobot, applied_resultant, integrate_tendon, solve_tendon, wrench_scale
from ._covariance import posterior_covariance
from ._problem import Problem
from ._registration import register, rotation
from ._selection import bic, select_by_bic, undetermined_loads
from ._solvers import levenberg_marquardt, levenberg_marquardt_rows, solve, solve_from_starts
from ._threads import one_blas_thread

#: forward-difference step in the scaled unknowns; the nested boundary-condition
#: solve is exact to ~1e-12, so derivatives carry ~1e-7 relative noise
FD_STEP = 1e-5
#: stop when a step changes the scaled unknowns by less than this (relative) ...
XTOL = 1e-3
#: ... or an accepted LM step lowers the cost (a chi^2 / 2) by less than this, relative
FTOL = 1e-6
#: converged when a full Gauss-Newton step would lower the cost (chi^2 / 2) by less than this:
#: the gain is half the squared Mahalanobis length of the remaining step in the estimate's
#: own covariance, so 0.02 leaves at most 0.2 sigma to go (1e-3 made LM crawl 80 iterations
#: along the curved valley of a load at the tip for nothing: measured)
GAIN_TOL = 0.02
#: ... or its accepted steps lowered the cost by less than STALL_TOL (chi^2 / 2) over the
#: last STALL_STEPS: a flat valley the local model cannot cross (a load pressed on the
#: tip bound against its width prior crept on for 50 iterations by 1e-3 each: measured);
#: the fit is judged by its residual against the noise downstream
STALL_TOL = 0.01
STALL_STEPS = 5
#: iterations of the EKF (eq. 4.2) before Levenberg-Marquardt polishes: the filter's
#: steps shrink like 1/i as it re-uses the same data, so it is the opening move
EKF_ITER = 12


def gaussian_magnitude(g: Gaussian, gamma, L) -> np.ndarray:
    """``(B, K)`` resultant magnitude [N] of each Gaussian, integrated over [0, L].

    Eq. 4.5, ``sqrt(pi/sigma) |a|``, for a load away from the ends; near an end
    only the part on the robot counts (error functions).
    """
    gamma = np.atleast_2d(gamma)
    K = g.K
    amp = np.hypot(gamma[:, :K], gamma[:, K : 2 * K])
    mu, sig = g.mu(gamma), g.sigma(gamma)
    rs = np.sqrt(sig)
    frac = 0.5 * (erf(rs * (L - mu)) + erf(rs * mu))
    return amp * np.sqrt(np.pi / sig) * frac


_EYE6 = np.eye(6)
_EYE6.flags.writeable = False


def _broyden(Jinv, s, y):
    """Broyden's ("good") rank-one update of inverse Jacobians ``Jinv`` (B, 6, 6) after steps ``s``
    (B, 6) changed the residuals by ``y`` (B, 6): ``H + (s - H y) s^T H / (s^T H y)`` (the new
    ``H`` maps ``y`` to ``s``); a row whose denominator vanishes is left as it is."""
    Hy = np.einsum("bij,bj->bi", Jinv, y)
    sH = np.einsum("bi,bij->bj", s, Jinv)
    den = np.sum(s * Hy, axis=1)
    ok = np.abs(den) > 1e-300
    den = np.where(ok, den, 1.0)
    return Jinv + np.where(ok[:, None, None], (s - Hy)[:, :, None] * sH[:, None, :] / den[:, None, None], 0.0)


@dataclass
class TendonProblem(Problem):
    """One case of eq. 4.1: a robot, its measured tensions and marker positions.

    Unknowns of the outer solver: ``u = [gamma (4 K), zeta (6), dtau (T)]``
    (``dtau``: tension minus its measurement);
    the base wrench ``alpha`` of eq. 4.8 is eliminated: every residual
    evaluation solves the boundary conditions ``c(alpha; u) = 0`` (eq. 4.7) for
    its rows by chord-Newton, warm-started from the last solution.  This is
    eq. 4.1 with ``W_c -> infinity`` made well-conditioned (with ``alpha`` left
    free and a large ``W_c``, LM and the EKF crawl along the constraint).  The
    measured tensions enter with their noise (``dtau`` unknowns with a
    Gaussian prior of ``sigma_tau``).
    """

    robot: TendonRobot
    tau: np.ndarray  # (T,) N, measured
    rho: float  # kg/m
    markers: np.ndarray  # (D, 3) m, tracker frame
    n_loads: int = 1
    sigma: float = 0.2e-3  # m, marker noise
    sigma_tau: float = 0.05  # N, tension noise
    registration: float = 5e-3  # m, prior sigma of t
    registration_angle: float = np.radians(2.0)  # rad, prior sigma of omega
    zeta_prior: np.ndarray | None = None  # (6,) prior mean [omega rad, t m] (e.g. from crest calibrate); default 0
    zeta_sigma: np.ndarray | None = None  # (6,) per-component prior sigma; default from the two scalars above
    #: (6, 6) full prior covariance of zeta (e.g. a rigid fit through base markers: its rotation and
    #: translation errors are correlated); overrides ``zeta_sigma`` and the two scalars
    zeta_cov: np.ndarray | None = None
    width_prior: float = 1.0  # prior sigma of each Gaussian's width parameter (tanh argument)
    width0: float = 5e-3  # m, prior centre of each Gaussian's width (standard deviation)
    steps: int = TENDON_STEPS
    gauss: Gaussian = field(init=False)

    def __post_init__(self):
        L = self.robot.L
        self.gauss = Gaussian(L, self.n_loads, w_min=2e-3, w_max=0.03)
        # prior centre of each Gaussian's width parameter: a point-like load (the
        # bench's loads are load cells tied to a disk); wider loads stay reachable
        self._zw0 = float(self.gauss.pack([0.0], [0.0], [L / 2], [self.width0])[3]) if self.n_loads else 0.0
        self.tau = np.asarray(self.tau, dtype=float)
        self.markers = np.asarray(self.markers, dtype=float)
        # a missing marker (a NaN row: not seen by the tracker) adds no residual
        self.seen = np.all(np.isfinite(self.markers), axis=-1)
        self._mk = np.where(self.seen[:, None], self.markers, 0.0)
        self.zeta0 = np.zeros(6) if self.zeta_prior is None else np.asarray(self.zeta_prior, dtype=float)
        if self.zeta_sigma is None:
            self.zsig = np.concatenate([np.full(3, self.registration_angle), np.full(3, self.registration)])
        else:
            self.zsig = np.asarray(self.zeta_sigma, dtype=float)
        # whitening of the registration prior: r_z = Wz (zeta - zeta0), Wz = chol(S)^-1
        if self.zeta_cov is None:
            self.Wz = np.diag(1.0 / self.zsig)
        else:
            S = np.asarray(self.zeta_cov, dtype=float)
            self.Wz = np.linalg.inv(np.linalg.cholesky(S))
            self.zsig = np.sqrt(np.diag(S))
        # per-problem constants, built once (read-only: shared by every evaluation)
        self._sc = wrench_scale(self.robot)
        K = self.n_loads
        self._xs = np.concatenate([np.ones(2 * K), np.full(K, 0.05), np.ones(K), np.full(3, 1e-2), np.full(3, 1e-3), np.full(self.T, self.sigma_tau)])
        ng, n, T = 4 * K, self.n, self.T
        self._lt = np.concatenate([np.arange(ng), ng + 6 + np.arange(T)])  # the load and tension columns
        # the prior rows of the Jacobian per scaled unknown (the priors are linear in the unknowns)
        xs = self._xs
        self._Jp = np.zeros((6 + K + T, n))
        self._Jp[:6, ng : ng + 6] = self.Wz * xs[None, ng : ng + 6]
        self._Jp[6 + np.arange(K), 3 * K + np.arange(K)] = xs[3 * K : 4 * K] / self.width_prior
        self._Jp[6 + K + np.arange(T), ng + 6 + np.arange(T)] = xs[ng + 6 :] / self.sigma_tau
        for a in (self._sc, self._xs, self._lt, self._Jp):
            a.flags.writeable = False
        self._alpha = None  # warm start of the boundary-condition solve (scaled)
        self._Jinv = None
        self._last = None  # (x, alpha, solution) of the last single-row evaluation
        self._lin = None  # (x, alpha, d alpha / d u) of the last linearization

    @property
    def T(self) -> int:
        return self.tau.size

    @property
    def n(self) -> int:
        return 4 * self.n_loads + 6 + self.T

    def split(self, X):
        """``(gamma, zeta, tau)`` of each row (``tau`` = measurement + ``dtau``).

        The outer unknowns carry each Gaussian's resultant on the robot
        ``F = [F^x, F^y]`` [N] instead of its amplitude ``a`` (eq. 4.5 with the
        part on [0, L]: ``a = F sqrt(sigma / pi) / frac``, ``frac`` the
        Gaussian's mass on [0, L]: near the tip a centre shift then leaves the
        load's resultant alone instead of halving it)
        and its centre ``mu`` [m] instead of ``eta`` (eq. 4.4), bounded by
        projection onto [0, L] (:meth:`project`): with ``eta`` a load at the tip
        sits at ``eta = inf`` and the solvers crawl towards it (measured: 90
        iterations for 1 cm); and
        nine markers barely see a load's width, and with the amplitude as the
        unknown a width change must be matched by an amplitude change -- a curved
        valley Levenberg-Marquardt crawled along for 80 iterations (measured);
        with the resultant the width is a nearly idle direction held by its
        prior.
        """
        X = np.atleast_2d(X)
        K = self.n_loads
        k = 4 * K
        gamma = X[:, :k].copy()
        if K:
            L = self.robot.L
            mu = np.minimum(np.maximum(X[:, 2 * K : 3 * K], 0.0), L)  # np.clip, without its dispatch cost
            gamma[:, 2 * K : 3 * K] = sigmoid_bound_inverse(mu, L, self.gauss.eps)
            g = self.gauss  # its sigma(gamma), without the batch check
            sig = 0.5 / (g.w_min + (g.w_max - g.w_min) * 0.5 * (1.0 + np.tanh(gamma[:, 3 * K :]))) ** 2
            rs = np.sqrt(sig)
            frac = 0.5 * (erf(rs * (L - mu)) + erf(rs * mu))  # part on [0, L]
            a = np.sqrt(sig / np.pi) / frac
            gamma[:, :K] *= a
            gamma[:, K : 2 * K] *= a
        return gamma, X[:, k : k + 6], self.tau[None] + X[:, k + 6 :]

    def project(self, X) -> np.ndarray:
        """Rows X with every load centre clipped into [0, L] (the bounds of eq. 4.4)."""
        X = np.array(X, dtype=float)
        K = self.n_loads
        X[..., 2 * K : 3 * K] = np.clip(X[..., 2 * K : 3 * K], 0.0, self.robot.L)
        return X

    def fd_signs(self, X) -> np.ndarray:
        """``(B, n)`` signs of forward-difference steps: backward for a centre on its upper bound."""
        X = np.atleast_2d(X)
        sg = np.ones(X.shape)
        K = self.n_loads
        sg[:, 2 * K : 3 * K] = np.where(X[:, 2 * K : 3 * K] >= self.robot.L * (1 - 1e-9), -1.0, 1.0)
        return sg

    def active(self, x, g) -> np.ndarray:
        """``(n,)`` True for centres on a bound whose gradient ``g`` (per scaled unknown) pushes outward."""
        K = self.n_loads
        act = np.zeros(self.n, dtype=bool)
        mu = np.asarray(x)[2 * K : 3 * K]
        L = self.robot.L
        act[2 * K : 3 * K] = ((mu >= L * (1 - 1e-9)) & (g[2 * K : 3 * K] < 0)) | ((mu <= L * 1e-9) & (g[2 * K : 3 * K] > 0))
        return act

    @property
    def n_data(self) -> int:
        """Marker rows (3 per disk; the registration, width and tension priors follow)."""
        return 3 * len(self.markers)

    def solver_options(self, solver: str) -> dict:
        """The tendon robot's policy: converged when a full Gauss-Newton step would gain less than
        :data:`GAIN_TOL` or the cost is flat (:data:`STALL_TOL` over :data:`STALL_STEPS`); LM with one
        damping per iteration and geodesic acceleration; the EKF with ``Q`` as damping, reduced
        on a step that would raise the cost (eq. 4.2)."""
        # the residual level's degrees of freedom: rows minus unknowns, without a missing
        # marker's 3 zero rows (m - n = 3 D - 3 K when every marker is seen)
        dof = 3 * int(np.sum(self.seen)) - 3 * self.n_loads
        if solver == "ekf":
            return {"Sigma0": 1e3, "Q": 1e3, "descent": True, "q_growth": 3.0, "xtol": 0.0, "decrement_tol": GAIN_TOL, "dof": dof}
        return {"trial_dampings": (1.0,), "accel": True, "xtol": 0.0, "ftol": 0.0, "decrement_tol": GAIN_TOL, "stall": (STALL_STEPS, STALL_TOL), "dof": dof}

    def x_scale(self) -> np.ndarray:
        """Scales of the unknowns (read-only, built once): forces 1 N, centres 5 cm, width parameters 1,
        rotations 10 mrad, translations 1 mm, tensions ``sigma_tau``."""
        return self._xs

    def _loads(self, gamma):
        return [(self.gauss, gamma)] if self.n_loads else []

    def _rho(self, rho, B):
        if rho is None:
            return np.full(B, float(self.rho))
        r = np.asarray(rho, dtype=float).reshape(-1)
        return r if r.shape == (B,) else np.broadcast_to(r, (B,))

    def _integrate(self, alpha_scaled, gamma, tau, rho=None):
        sc = self._sc
        sol = integrate_tendon(self.robot, alpha_scaled * sc, np.maximum(tau, 0.0), self._rho(rho, len(alpha_scaled)), self._loads(gamma), steps=self.steps)
        return sol, sol.tip_wrench / sc

    def _integrate_live(self, sol, c, alpha, gamma, tau, rho, live):
        """:meth:`_integrate` of the rows ``live`` into ``sol`` (in place) and a copy of ``c``: the other
        rows' base wrenches did not move, so their robots are not integrated again (the same numbers:
        rows are integrated independently).  All rows when every row is live or a solution lacks the
        compiled path's tip wrench and disk positions."""
        if live.all() or sol.tip is None:
            return self._integrate(alpha, gamma, tau, rho)
        idx = np.flatnonzero(live)
        part, c_live = self._integrate(alpha[idx], gamma[idx], tau[idx], rho[idx])
        if part.tip is None or part.s.shape[1] != sol.s.shape[1]:
            return self._integrate(alpha, gamma, tau, rho)
        for a, b in ((sol.s, part.s), (sol.y, part.y), (sol.disk_node, part.disk_node), (sol.tip, part.tip), (sol.disk_p, part.disk_p)):
            a[idx] = b
        c = c.copy()
        c[idx] = c_live
        return sol, c

    def _jacobian_alpha(self, alpha, gamma, tau, rho, c0=None):
        """``(dc/d alpha)^-1`` (6, 6) at one row."""
        return self._jacobian_alpha_rows(alpha[None], gamma[None], tau[None], np.reshape(rho, (1,)), None if c0 is None else c0[None])[0]

    def _jacobian_alpha_rows(self, alpha, gamma, tau, rho, c0=None):
        """``(dc/d alpha)^-1`` (B, 6, 6) of rows (B, .): one integration of 7 B robots, or 6 B given
        ``c0`` (B, 6), the rows' scaled tip wrenches at ``alpha`` (their last integration)."""
        eps = 1e-7
        B = alpha.shape[0]
        A = np.repeat(alpha, 7, axis=0).reshape(B, 7, 6)
        A[:, 1:] += eps * _EYE6
        if c0 is None:
            rep = lambda a: np.repeat(a, 7, axis=0)  # noqa: E731
            _, c = self._integrate(A.reshape(-1, 6), rep(gamma), rep(tau), rep(np.asarray(rho, dtype=float)))
            c = c.reshape(B, 7, 6)
        else:
            rep = lambda a: np.repeat(a, 6, axis=0)  # noqa: E731
            _, c = self._integrate(A[:, 1:].reshape(-1, 6), rep(gamma), rep(tau), rep(np.asarray(rho, dtype=float)))
            c = np.concatenate([np.asarray(c0, dtype=float)[:, None], c.reshape(B, 6, 6)], axis=1)
        return np.linalg.inv(np.swapaxes((c[:, 1:] - c[:, :1]) / eps, 1, 2))

    def solve_alpha(self, gamma, tau, rho=None, tol=1e-9, max_iter=15, rescue=False, alpha_init=None, Jinv=None):
        """Base wrench (scaled, (B, 6)) satisfying eq. 4.7 for each row; returns ``(sol, alpha, converged)``.

        ``rho`` (B,) overrides the problem's density per row (calibration).
        ``tol`` (scaled tip wrench) sits just above the round-off floor of the
        ``v``-state formulation: ``EA eps_machine / (EI/L^2)`` ~ 1e-10.
        Rows where the iteration does not contract fast are given up
        (a trial step too far: the caller rejects it) unless ``rescue``, which
        re-solves them by damped Newton.  ``Jinv`` (B, 6, 6): per-row chord
        Jacobians ``(dc/d alpha)^-1`` (from :meth:`linearize_rows`); default
        the shared one of the last linearization, updated per row by Broyden's
        rank-one formula after every step (:func:`_broyden`: superlinear
        without new Jacobians; measured in tracking, it replaced the 7-robot
        forward-difference refresh the chord iteration needed on most trial
        steps, ~8 -> ~4 integrations a solve) and refreshed by forward
        differences at row 0 if that does not contract.
        """
        B = gamma.shape[0]
        rho = self._rho(rho, B)
        if self._alpha is None:
            self._alpha = solve_tendon(self.robot, self.tau, rho[0], steps=self.steps).alpha[0] / wrench_scale(self.robot)
        alpha = np.repeat(self._alpha[None], B, axis=0) if alpha_init is None else np.array(alpha_init, dtype=float)
        alpha0 = alpha.copy()
        sol, c = self._integrate(alpha, gamma, tau, rho)
        if self._Jinv is None and Jinv is None:
            self._Jinv = self._jacobian_alpha(alpha[0], gamma[0], tau[0], rho[0], c[0])
        norm = np.abs(c).max(axis=1)
        live = norm > tol
        shared = Jinv is None
        Jinv = np.repeat(self._Jinv[None], B, axis=0) if shared else np.array(Jinv, dtype=float)
        refreshes = 0
        for it in range(max_iter):
            if not live.any():
                break
            step = np.einsum("bij,bj->bi", Jinv, c)
            alpha = np.where(live[:, None], alpha - step, alpha)
            sol, c_new = self._integrate_live(sol, c, alpha, gamma, tau, rho, live)
            new = np.abs(c_new).max(axis=1)
            fin = np.isfinite(new)
            if not shared:
                # per-row chord Jacobians: rows that contract slowly (a long step from
                # the linearization point) get Newton's Jacobian at their iterate, twice at most
                slow = live & (new > 0.1 * norm) & (new > tol) & fin
                if np.any(slow) and refreshes < 2:
                    Jinv[slow] = self._jacobian_alpha_rows(alpha[slow], gamma[slow], tau[slow], rho[slow], c_new[slow])
                    refreshes += 1
                live = live & (new > tol) & fin & ((new < 0.7 * norm) | slow)
                norm = np.where(fin, new, np.inf)
                c = c_new
                continue
            upd = live & fin & (new > tol)
            if upd.all():
                Jinv = _broyden(Jinv, -step, c_new - c)
            elif upd.any():
                Jinv[upd] = _broyden(Jinv[upd], -step[upd], c_new[upd] - c[upd])
            if refreshes == 0 and (upd & (new > 0.5 * norm)).any():
                # no contraction even along the updated model: a Jacobian at row 0's iterate
                Jinv[upd] = self._jacobian_alpha(alpha[0], gamma[0], tau[0], rho[0], c_new[0])
                refreshes += 1
                live = live & (new > tol) & fin
            else:
                # rows that stall or grow go to full Newton (``rescue``) or are given up
                live = live & (new > tol) & (new < 0.7 * norm) & fin
            norm = np.where(fin, new, np.inf)
            c = c_new
        ok = norm <= max(tol * 10, 1e-8)
        if rescue and not ok.all():
            bad = np.nonzero(~ok)[0]
            sc = wrench_scale(self.robot)
            bvp = solve_tendon(self.robot, np.maximum(tau[bad], 0.0), rho[bad], self._loads(gamma[bad]), steps=self.steps, guess=alpha0[bad] * sc, tol=tol, max_iter=40)
            if np.all(np.isfinite(bvp.alpha)):
                alpha[bad] = bvp.alpha / sc
                ok[bad] = bvp.residual <= max(tol * 10, 1e-8)
                sol, c = self._integrate(alpha, gamma, tau, rho)
            if ok[0] and shared:
                self._Jinv = self._jacobian_alpha(alpha[0], gamma[0], tau[0], rho[0], c[0])
        elif ok[0] and shared:
            self._Jinv = Jinv[0]
        if ok[0] and shared:
            self._alpha = alpha[0].copy()
        return sol, alpha, ok

    def model(self, X, alpha_init=None, rescue=None):
        """``(sol, P, alpha, ok)`` of rows X: solutions, registered disk positions (B, D, 3), scaled base wrenches.

        ``alpha_init`` (B, 6): starting base wrenches of the boundary-condition
        solve (default: predicted from the last linearization); ``rescue``:
        re-solve rows whose chord iteration fails (default: single rows only).
        """
        return self._model(X, alpha_init, rescue)[:4]

    def _solution(self, x):
        """``(sol, alpha, ok)`` of one row ``x`` (n,): :meth:`model` without the registered positions."""
        sol, _, alpha, ok, _ = self._model(np.asarray(x, dtype=float)[None], positions=False)
        return sol, alpha, ok

    def _model(self, X, alpha_init=None, rescue=None, positions=True):
        """:meth:`model`, and the rows' :meth:`split` ``(gamma, zeta, tau)`` last (``positions``
        False: None for the registered positions)."""
        parts = gamma, zeta, tau = self.split(X)
        if not np.isfinite(X).all():
            raise FloatingPointError("non-finite unknowns")
        if rescue is None:
            rescue = X.shape[0] == 1
        if alpha_init is None and X.shape[0] == 1 and self._last is not None and np.array_equal(self._last[0], X[0]):
            # the point of the last single-row solve (the solver's accepted iterate, then the
            # result's loads and moment): its solution, not a new integration of the same robot
            sol, alpha, ok = self._last[2], self._last[1][None], np.ones(1, dtype=bool)
        else:
            sol, alpha, ok = self.solve_alpha(gamma, tau, rescue=rescue, alpha_init=self._predict_alpha(X) if alpha_init is None else alpha_init)
            if X.shape[0] == 1 and ok[0]:
                self._last = (X[0].copy(), alpha[0].copy(), sol)
        return sol, register(sol.disk_positions(), zeta) if positions else None, alpha, ok, parts

    def _predict_alpha(self, X):
        """First-order base wrench of rows X from the last linearization (None if there is none)."""
        if self._lin is None:
            return None
        x0, a0, da_du = self._lin
        du = ((X - x0[None]) / self._xs[None])[:, self._lt]
        return a0[None] + du @ da_du.T

    def residuals(self, X, alpha_init=None, rescue=None) -> np.ndarray:
        """Whitened residuals ``(B, 3 D + 6 + K + T)``: markers, then priors (inf where no static solution).

        ``alpha_init``, ``rescue``: as in :meth:`model`.
        """
        X = np.atleast_2d(X)
        B = X.shape[0]
        try:
            sol, P, alpha, ok, parts = self._model(X, alpha_init, rescue)
        except (FloatingPointError, ValueError, np.linalg.LinAlgError):
            return np.full((B, 3 * len(self.markers) + 6 + self.n_loads + self.T), np.inf)
        rm = self.marker_residuals(P)
        rm[~ok] = np.inf
        return self._with_priors(rm, *parts)

    def linearize(self, x, r=None):
        """``(r, J)`` at ``x``: whitened residuals (m,) and their Jacobian (m, n) per unit of ``x``
        (``r`` is recomputed: the linearization also solves the boundary conditions).

        One integration of ``7 + 4 K + T`` robots (:meth:`linearize_rows`).
        Also refreshes the chord Jacobian and the first-order base-wrench
        prediction used by the next evaluations.
        """
        x = np.asarray(x, dtype=float)
        if self._last is not None and np.array_equal(self._last[0], x):
            alpha, sol = self._last[1][None], self._last[2]
        else:
            gamma, zeta, tau = self.split(x[None])
            sol, alpha, ok = self.solve_alpha(gamma, tau, rescue=True, alpha_init=self._predict_alpha(x[None]))
            if not ok[0]:
                raise FloatingPointError("no static solution at the current point")
            self._last = (x.copy(), alpha[0].copy(), sol)
        # the base point's robot is the solve's last integration: not integrated again
        r, J, Jinv, da_du = self.linearize_rows(x[None], alpha, base=(sol.disk_positions(), sol.tip_wrench / self._sc))
        self._Jinv = Jinv[0]
        self._lin = (x.copy(), alpha[0].copy(), da_du[0])
        return r[0], J[0] / self._xs[None, :]

    def linearize_rows(self, X, alpha, free=None, base=None):
        """Batched linearization of rows ``X`` (B, n) with solved scaled base wrenches ``alpha`` (B, 6).

        Returns ``r`` (B, m), ``J`` (B, m, n) per *scaled* unknown (zero in the
        columns not in ``free``), the chord Jacobians ``(dc/d alpha)^-1``
        (B, 6, 6) and ``d alpha / du`` (B, 6, ng + T) over the load and tension
        unknowns (zero where not free).  ONE integration of ``B (7 + f)``
        robots, ``f`` the free load/tension unknowns: per row the base point,
        the six base-wrench perturbations and one per free unknown; the base
        wrench is eliminated by the implicit-function theorem,
        ``d alpha/du = -(dc/d alpha)^-1 dc/du``, and the registration part is
        analytic-cheap (no integration).  ``free``: indices into the load and
        tension unknowns ``[0, ng) U [ng + 6, n)`` (default all of them).
        ``base``: ``(P (B, D, 3), c (B, 6))``, the disk positions and scaled tip wrenches of the
        rows' own robots (the boundary-condition solve's last integration at ``alpha``), which
        are then not integrated again (``B (6 + f)`` robots).
        """
        X = np.atleast_2d(np.asarray(X, dtype=float))
        B = X.shape[0]
        xs = self._xs
        K, T = self.n_loads, self.T
        ng, n = 4 * K, self.n
        lt = self._lt
        cols = lt if free is None else np.asarray(free, dtype=int)
        f = cols.size
        eps = 1e-6
        R = 7 + f
        A = np.repeat(np.asarray(alpha, dtype=float), R, axis=0).reshape(B, R, 6)
        A[:, 1:7] += eps * _EYE6
        Xr = np.repeat(X, R, axis=0).reshape(B, R, n)
        hs = eps * self.fd_signs(X)[:, cols]  # (B, f): backward at a centre's upper bound
        Xr[:, 7 + np.arange(f), cols] += hs * xs[cols]
        G, _, Tt = self.split(Xr.reshape(B * R, n))
        if base is None:
            sol, c = self._integrate(A.reshape(B * R, 6), G, Tt)
            P = sol.disk_positions()
        else:

            def perturbed(a):  # the rows' perturbed robots (all but the first of each row's R)
                w = a.shape[-1]
                return a.reshape(B, R, w)[:, 1:].reshape(B * (R - 1), w)

            P0, c0 = base
            sol, c = self._integrate(perturbed(A), perturbed(G), perturbed(Tt))
            D = P0.shape[1]
            P = np.concatenate([P0[:, None], sol.disk_positions().reshape(B, R - 1, D, 3)], axis=1).reshape(B * R, D, 3)
            c = np.concatenate([c0[:, None], c.reshape(B, R - 1, 6)], axis=1).reshape(B * R, 6)
        D = P.shape[1]
        zeta = X[:, ng : ng + 6]
        # each row's R robots registered by its own zeta, and its base point's positions by the
        # six perturbed registrations (the registration columns), in one call
        P0 = P.reshape(B, R, D, 3)[:, 0]
        Z = np.repeat(zeta, 6, axis=0) + np.tile(np.diag(eps * xs[ng : ng + 6]), (B, 1))
        Pr = register(np.concatenate([P, np.repeat(P0, 6, axis=0)]), np.concatenate([np.repeat(zeta, R, axis=0), Z]))
        rm = self.marker_residuals(Pr[: B * R]).reshape(B, R, 3 * D)
        rz = self.marker_residuals(Pr[B * R :]).reshape(B, 6, 3 * D)
        c = c.reshape(B, R, 6)
        dR_da = (rm[:, 1:7] - rm[:, :1]) / eps  # (B, 6, 3D)
        dc_da = (c[:, 1:7] - c[:, :1]) / eps  # (B, 6, 6)
        dR_du = (rm[:, 7:] - rm[:, :1]) / hs[..., None]  # (B, f, 3D), per scaled unit
        dc_du = (c[:, 7:] - c[:, :1]) / hs[..., None]
        Jinv = np.linalg.inv(np.swapaxes(dc_da, 1, 2))
        da = -Jinv @ np.swapaxes(dc_du, 1, 2)  # (B, 6, f)
        Jm = np.zeros((B, 3 * D, n))
        Jm[:, :, cols] = np.swapaxes(dR_du, 1, 2) + np.swapaxes(dR_da, 1, 2) @ da
        # registration: zeta perturbed on each row's base-point positions
        Jm[:, :, ng : ng + 6] = np.swapaxes((rz - rm[:, :1]) / eps, 1, 2)
        # priors are linear in the unknowns (row b R of the split is row b of X)
        r_full = self._with_priors(rm[:, 0], G[::R], zeta, Tt[::R])
        Jp = self._Jp
        da_du = np.zeros((B, 6, ng + T))
        da_du[:, :, np.searchsorted(lt, cols)] = da
        return r_full, np.concatenate([Jm, np.broadcast_to(Jp, (B,) + Jp.shape)], axis=1), Jinv, da_du

    def marker_residuals(self, P) -> np.ndarray:
        """Whitened marker residuals ``(B, 3 D)`` of registered disk positions ``P`` (B, D, 3); 0 for a missing marker."""
        return ((P - self._mk[None]) / self.sigma * self.seen[None, :, None]).reshape(len(P), -1)

    def residuals_from(self, rm, X):
        """Append the prior residuals to marker residuals ``rm`` (B, 3D)."""
        return self._with_priors(rm, *self.split(X))

    def _with_priors(self, rm, gamma, zeta, tau):
        """:meth:`residuals_from` given the rows' :meth:`split`."""
        rz = (zeta - self.zeta0[None]) @ self.Wz.T
        rw = (gamma[:, 3 * self.n_loads :] - self._zw0) / self.width_prior
        rt = (tau - self.tau[None]) / self.sigma_tau
        return np.concatenate([rm, rz, rw, rt], axis=1)

    @property
    def dof(self) -> int:
        return 3 * int(np.sum(self.seen)) - (4 * self.n_loads + 6)

    def start(self, mus) -> np.ndarray:
        """Unknowns for zero loads at centres ``mus`` (K,), the prior width, no registration, measured tensions."""
        g = self.gauss
        K = self.n_loads
        zw = g.pack(np.zeros(K), np.zeros(K), np.full(K, 0.5 * self.robot.L), np.full(K, self.width0))[3 * K :]
        return np.concatenate([np.zeros(2 * K), np.clip(np.asarray(mus, float), 0.0, self.robot.L), zw, self.zeta0, np.zeros(self.T)])


@dataclass
class TendonEstimate:
    """Result for one case: loads in physical units, one-sigma errors, fit quality."""

    x: np.ndarray
    cov: np.ndarray
    s: np.ndarray  # (K,) m, load centres
    s_std: np.ndarray
    magnitude: np.ndarray  # (K,) N
    magnitude_std: np.ndarray
    force: np.ndarray  # (K, 3) N, base frame (resultant direction at the centre)
    resultant: np.ndarray  # (3,) N, sum of the loads, base frame
    resultant_std: float
    rms: float  # m, marker RMS of the fit
    converged: bool
    iterations: int
    message: str
    #: (3,) N m, base frame: the moment of the estimated loads about the base origin, the loads'
    #: part of the backbone's base moment m(0) (as ``resultant`` is their part of n(0); gravity's
    #: and the tendons' parts are left out of both) -- :func:`loads_wrench`
    moment: np.ndarray | None = None
    #: the data determine the loads (:func:`crest.estimation._selection.undetermined_loads`: every
    #: magnitude 3 sigma from zero, every location sigma within 10 % of the robot); False makes
    #: ``converged`` False and ``reason`` says why (issue 15: "converged" means determined)
    determined: bool = True
    reason: str = ""
    #: marker residual sum of squares [m^2] and the number of seen markers (for K selection)
    rss: float = float("nan")
    n_seen: int = 0


def loads_wrench(problem: TendonProblem, x) -> np.ndarray:
    """``(6,)`` [N, N m] force and moment about the base origin (base frame) of the estimated loads alone.

    By global equilibrium: the model's base wrench ``[n(0), m(0)]`` at ``x`` (the
    boundary-value solution, RK4: 4th order in the grid step) less the wrenches of gravity and
    of the tendons' pull (:func:`crest.mechanics._tendon.applied_resultant` without loads:
    the pull is exact, gravity is smooth).  Integrating ``p x f`` of the Gaussians on the
    solution's grid instead is only 2nd order where the step changes at a load's centre
    (measured on a 2-load case against a 16x finer grid: 8e-4 relative, against 2e-6 this way).
    """
    x = np.asarray(x, dtype=float)
    sol, alpha, ok = problem._solution(x)
    if not bool(np.all(ok)):
        return np.full(6, np.nan)
    _, _, tau = problem.split(x[None])
    rest = applied_resultant(sol, np.maximum(tau, 0.0), problem.rho, ())[0]
    return alpha[0] * problem._sc - rest


def _derived(problem: TendonProblem, X):
    """Centres ``(B, K)`` [m] and magnitudes ``(B, K)`` [N] of each row of X, and the rows' ``gamma``."""
    gamma, _, _ = problem.split(X)
    return problem.gauss.mu(gamma), gaussian_magnitude(problem.gauss, gamma, problem.robot.L), gamma


def _loads_in_base(problem: TendonProblem, x, derived=None):
    """``(mu, mag, F)``: centres, magnitudes and base-frame forces (K, 3) of the loads at ``x``
    (``derived``: :func:`_derived` of ``x``'s row, when known)."""
    sol, _, _ = problem._solution(x)
    K = problem.n_loads
    mu, mag, gamma = _derived(problem, x[None]) if derived is None else derived
    mu, mag = mu[0], mag[0]
    F = np.zeros((K, 3))
    for k in range(K):
        j = min(np.searchsorted(sol.s[0], mu[k]), sol.s.shape[1] - 1)
        d = np.array([gamma[0, k], gamma[0, K + k], 0.0])
        nd = np.linalg.norm(d)
        F[k] = sol.R[0, j] @ (d / nd * mag[k]) if nd > 0 else 0.0
    return mu, mag, F


#: boundary-condition tolerance (scaled tip wrench) of the start search: a 1e-7 error
#: moves the markers by ~1e-7 L, far below any tracker noise
START_TOL = 1e-7


def fit_rows(problem: TendonProblem, X, alpha=None, *, base=None, iterations: int = 5, centres: bool = False):
    """Levenberg-Marquardt on many rows at once (the core's :func:`levenberg_marquardt_rows`), every load's width (and centre) held fixed.

    ``X`` (B, n) starting unknowns (e.g. a grid of candidate centres): per row
    the forces, registration and tension errors -- and the centres if
    ``centres`` -- are fitted (the nonlinear model, so the forces of large
    bends come out right) with one :meth:`TendonProblem.linearize_rows`
    integration of ``B (7 + 2 K + T)`` robots (``3 K`` with centres) and one
    batched residual evaluation per iteration, each row with its own damping.
    ``alpha`` (B, 6): solved scaled base wrenches of X (solved here when
    None); ``base``: with ``alpha``, the rows' disk positions and scaled tip wrenches there (as
    returned; each row's own robot is then never integrated again by the linearizations).
    Returns ``(X, cost, alpha, base)``; rows without a static solution get ``cost = inf``.
    """
    X = problem.project(X)
    B, n = X.shape
    K, T = problem.n_loads, problem.T
    ng = 4 * K
    xs = problem.x_scale()
    nl = 3 * K if centres else 2 * K  # forces (and centres)
    free_lt = np.concatenate([np.arange(nl), ng + 6 + np.arange(T)])
    cols = np.concatenate([np.arange(nl), ng + np.arange(6 + T)])
    lt = np.searchsorted(np.concatenate([np.arange(ng), ng + 6 + np.arange(T)]), free_lt)  # free_lt in d alpha / du
    if alpha is None:
        g, _, tau = problem.split(X)
        sol, alpha, ok = problem.solve_alpha(g, tau, rescue=True, tol=START_TOL)
        base = (sol.disk_positions().copy(), sol.tip_wrench / problem._sc)
    else:
        alpha = np.array(alpha, dtype=float)
        ok = np.ones(B, dtype=bool)
        base = None if base is None else (np.array(base[0], dtype=float), np.array(base[1], dtype=float))

    calls = [0]

    def linearize(idx):
        calls[0] += 1
        if calls[0] > iterations and base is not None:
            # the core's last call (iteration ``iterations + 1``) only reads the residuals (the
            # cost it returns): from the rows' own robots, no integration; NaN in the Jacobian
            # and its companions, so a core that used them would fail loudly
            Xi = X[idx]
            r = problem.residuals_from(problem.marker_residuals(register(base[0][idx], Xi[:, ng : ng + 6])), Xi)
            nan = np.full((idx.size, r.shape[1], cols.size), np.nan)
            return r, nan, (np.full((idx.size, 6, ng + T), np.nan), np.full((idx.size, 6, 6), np.nan))
        r, J, Jinv, da_du = problem.linearize_rows(X[idx], alpha[idx], free=free_lt, base=None if base is None else (base[0][idx], base[1][idx]))
        return r, J[:, :, cols], (da_du, Jinv)

    def evaluate(idx, h, aux):
        da_du, Jinv = aux
        Xt = X[idx].copy()
        Xt[:, cols] += h * xs[cols]
        Xt = problem.project(Xt)
        Xt[:, ng + 6 :] = np.maximum(Xt[:, ng + 6 :], -problem.tau[None])
        du = np.zeros((idx.size, ng + T))
        du[:, lt] = np.concatenate([h[:, :nl], h[:, nl + 6 :]], axis=1)
        a_pred = alpha[idx] + np.einsum("bij,bj->bi", da_du, du)
        g_t, _, tau_t = problem.split(Xt)
        try:
            sol, a_t, ok_t = problem.solve_alpha(g_t, tau_t, alpha_init=a_pred, Jinv=Jinv, tol=START_TOL)
            P_t, c_t = sol.disk_positions(), sol.tip_wrench / problem._sc
            rt = problem.residuals_from(problem.marker_residuals(register(P_t, Xt[:, ng : ng + 6])), Xt)
            with np.errstate(over="ignore", invalid="ignore"):  # a wild trial row is simply rejected
                ct = np.where(ok_t & np.all(np.isfinite(rt), axis=1), 0.5 * np.sum(rt**2, axis=1), np.inf)
            ct = np.where(np.isfinite(ct), ct, np.inf)
        except (FloatingPointError, ValueError, np.linalg.LinAlgError):
            ct, a_t, P_t, c_t = np.full(idx.size, np.inf), alpha[idx], None, None

        def commit(better):
            X[idx[better]] = Xt[better]
            alpha[idx[better]] = a_t[better]
            if base is not None and P_t is not None:
                base[0][idx[better]] = P_t[better]
                base[1][idx[better]] = c_t[better]

        return ct, commit

    cost = levenberg_marquardt_rows(linearize, evaluate, ok, iterations=iterations)
    problem._last = problem._lin = None
    return X, cost, alpha, base


#: candidate centres of :func:`grid_starts`: ``(k - 1/2) L / N`` for one load, pairs of a
#: coarser such grid for two (and K-tuples for more)
GRID_POINTS = {1: 8, 2: 5}
#: fixed-centre iterations of :func:`grid_starts`
GRID_ITERATIONS = 3


def grid_starts(problem: TendonProblem, *, n_best: int = 3, points: int | None = None, iterations: int = GRID_ITERATIONS, n_refine: int = 4, refine_iterations: int = 4):
    """Starting points: every K-tuple of a grid of centres, fitted at once with the centres fixed.

    Centres ``(k - 1/2) L / N``, ``k = 1..N`` (``N`` from :data:`GRID_POINTS`,
    K-tuples of distinct points), each tuple's forces, registration and
    tension errors fitted by :func:`fit_rows` -- all tuples in one
    batch --, then the ``n_refine`` best refitted with their centres free
    (again one batch).  Returns up to ``n_best`` ``(cost, x, alpha)``, lowest
    cost first.
    Replaces a walk along the robot: from a single start at 0.6 L a load at
    0.25 L took ~40 Levenberg-Marquardt iterations to reach (measured).
    """
    K, L = problem.n_loads, problem.robot.L
    N = points or GRID_POINTS.get(K, 5)
    grid = (np.arange(1, N + 1) - 0.5) * L / N
    tuples = list(combinations(grid, K))
    X0 = np.array([problem.start(list(t)) for t in tuples])
    # a start needs no more than a coarse grid: half the RK4 steps (the base
    # wrenches returned still warm-start the full-resolution solves)
    coarse = replace(problem, steps=max(2, problem.steps // 2))
    X, cost, alpha, base = fit_rows(coarse, X0, iterations=iterations)
    top = [i for i in np.argsort(cost, kind="stable") if np.isfinite(cost[i])][:n_refine]
    if not top:
        return []
    # the best few, centres freed, again in one batch: a start that only looked
    # good on the grid then shows it (measured: a two-load start in a local
    # minimum cost 70 full iterations before the next start solved in 13)
    X, cost, alpha, _ = fit_rows(coarse, X[top], alpha[top], base=(base[0][top], base[1][top]), iterations=refine_iterations, centres=True)
    order = [i for i in np.argsort(cost, kind="stable") if np.isfinite(cost[i])][:n_best]
    return [(float(cost[i]), X[i], alpha[i]) for i in order]


@one_blas_thread
def estimate_case(problem: TendonProblem, *, solver: str = "ekf", x0=None, max_iter: int = 80, polish: bool = True) -> TendonEstimate:
    """Solve eq. 4.1 for one case.

    ``x0`` warm-starts (tracking).  Otherwise the best grid fits of
    :func:`grid_starts` are solved in turn until one's marker RMS is within
    1.2x the noise (``sigma sqrt 3``); the lowest cost wins.
    """
    D, n_seen = len(problem.markers), max(int(np.sum(problem.seen)), 1)

    def run(start):
        res = solve(problem, start, solver, max_iter=min(max_iter, EKF_ITER) if solver == "ekf" and polish else max_iter)
        if solver == "ekf" and not (np.all(np.isfinite(res.x)) and np.all(np.isfinite(res.r))):
            # a step into a region without a static solution ends the filter;
            # Levenberg-Marquardt takes over from the same start
            res = solve(problem, start, "lm", max_iter=max_iter)
            res.message = "ekf diverged; lm: " + res.message
        elif solver == "ekf" and not res.converged and polish:
            # the filter's steps shrink as its covariance accumulates the (re-used)
            # data; in the long location/magnitude valley it may stop short.
            # Levenberg-Marquardt polishes from where it stopped.
            pol = solve(problem, res.x, "lm", max_iter=max_iter)
            if pol.cost <= res.cost:
                pol.message = f"ekf ({res.iterations} it.), lm polish: " + pol.message
                pol.iterations += res.iterations
                res = pol
        return res

    def rms_of(res):
        rm = res.r[: 3 * D] * problem.sigma
        return float(np.sqrt(np.sum(rm**2) / n_seen)) if np.all(np.isfinite(rm)) else np.inf

    good = 1.2 * problem.sigma * np.sqrt(3)  # a good fit has RMS ~ sigma sqrt(3 dof / 3D) < sigma sqrt 3
    if x0 is not None:
        res = run(x0)
    else:

        def run_start(start):
            _, xs0, alpha = start
            problem._alpha, problem._last, problem._lin = alpha, None, None
            return run(xs0)

        res = solve_from_starts(grid_starts(problem), run_start, explains=lambda best: rms_of(best) <= good)
        problem._last = problem._lin = None
        if res is None:
            raise FloatingPointError("no starting point has a static solution")
    x, cov = res.x, res.cov
    xs = problem.x_scale()
    # one-sigma errors by first-order propagation through x -> (mu, |F|): x and its n
    # perturbations in one batch
    K = problem.n_loads
    h = 1e-6 * xs * problem.fd_signs(x[None])[0]  # backward at a centre's upper bound
    mu_a, mag_a, gamma_a = _derived(problem, np.concatenate([x[None], x[None] + np.diag(h)]))
    mu_p, mag_p = mu_a[1:], mag_a[1:]
    mu, mag, F = _loads_in_base(problem, x, (mu_a[:1], mag_a[:1], gamma_a[:1]))
    Gmu = (mu_p - mu[None]) / h[:, None]  # (n, K)
    Gmag = (mag_p - mag[None]) / h[:, None]
    s_std = np.sqrt(np.maximum(np.einsum("ik,ij,jk->k", Gmu, cov, Gmu), 0.0))
    m_std = np.sqrt(np.maximum(np.einsum("ik,ij,jk->k", Gmag, cov, Gmag), 0.0))
    resultant = F.sum(axis=0)
    nr = np.linalg.norm(resultant)
    u = np.array([F[k] @ resultant / (np.linalg.norm(F[k]) * nr) if nr > 0 and np.linalg.norm(F[k]) > 0 else 0.0 for k in range(K)])
    Gr = Gmag @ u
    r_std = float(np.sqrt(max(Gr @ cov @ Gr, 0.0)))
    rm = res.r[: 3 * D] * problem.sigma
    rms = float(np.sqrt(np.sum(rm**2) / n_seen))
    ok = bool(np.all(np.isfinite(res.r)))
    why = undetermined_loads(list(zip(mu, s_std, mag, m_std)), problem.robot.L, "robot") if ok else None
    return TendonEstimate(
        x=x, cov=cov, s=mu, s_std=s_std, magnitude=mag, magnitude_std=m_std, force=F, resultant=resultant,
        resultant_std=r_std, rms=rms, converged=ok and why is None, iterations=res.iterations,
        message=f"not determined by the data: {why}" if why else res.message,
        moment=loads_wrench(problem, x)[3:] if ok else np.full(3, np.nan),
        determined=why is None, reason=why or "", rss=float(np.sum(rm**2)), n_seen=int(np.sum(problem.seen)),
    )


def estimate_auto(make_problem, *, max_k: int = 3, solver: str = "ekf", max_iter: int = 80):
    """``(estimate, K, scores)``: the number of loads chosen from the data, as for rods.

    ``make_problem(K) -> TendonProblem`` for ``K = 1 .. max_k``; each is solved
    (:func:`estimate_case`) and the lowest BIC (``m ln(RSS/m) + n ln m``, ``m = 3`` x seen
    markers, ``n`` the load and registration unknowns; :func:`crest.estimation.select_by_bic`)
    among the fits the data determine wins -- a load the data cannot tell from zero is not
    counted as a load.  When no K is determined, K = 1's fit is returned (flagged).
    ``scores``: ``{K: BIC}`` (inf for the fits not determined).
    """
    fits = []
    for K in range(1, max_k + 1):
        pb = make_problem(K)
        try:
            fits.append((K, estimate_case(pb, solver=solver, max_iter=max_iter)))
        except FloatingPointError:
            continue
    if not fits:
        raise FloatingPointError("no number of loads has a static solution")
    best, scores = select_by_bic(
        fits,
        lambda f: bic(f[1].rss, 3 * f[1].n_seen, 4 * f[0] + 6),
        lambda f: f[1].converged,
    )
    K, est = fits[best] if np.isfinite(scores[best]) else fits[0]
    return est, K, {k: s for (k, _), s in zip(fits, scores)}


@one_blas_thread
def track(problems, *, solver: str = "ekf", max_iter: int = 2):
    """Tracking mode: estimate a sequence of frames, each warm-started from the last.

    The first frame is solved fully; later ones take at most ``max_iter``
    filter (or LM) iterations from the previous frame's solution -- the EKF of
    eq. 4.2 used as a filter over time.  Yields :class:`TendonEstimate`.
    """
    x, prev = None, None
    for pb in problems:
        if prev is not None:
            # the last frame's base wrench and chord Jacobian warm-start the boundary conditions,
            # and its linearization predicts this frame's base wrench to first order: its
            # tension unknowns are offsets from the previous measurement, so the reference point
            # moves by the change of the measured tensions (measured: the first solve of a frame
            # started at a scaled tip residual ~1 without it)
            pb._alpha, pb._Jinv, pb._lin = prev._alpha, prev._Jinv, prev._lin
            if prev._lin is not None and pb.T == prev.T:
                x0, a0, da_du = prev._lin
                x0 = x0.copy()
                x0[4 * pb.n_loads + 6 :] += prev.tau - pb.tau
                pb._lin = (x0, a0, da_du)
        est = estimate_case(pb, solver=solver, x0=x, max_iter=60 if x is None else max_iter, polish=x is None)
        x, prev = est.x, pb
        yield est


# --- calibration of the linear density (sec. 4.2.1) -------------------------


@dataclass
class DensityCalibration:
    rho: float  # kg/m
    rho_std: float
    rms: float  # m, marker RMS over all cases
    per_case_rms: np.ndarray
    converged: bool
    iterations: int
    zeta: np.ndarray = field(default_factory=lambda: np.zeros(6))  # shared registration [omega rad, t m]
    zeta_std: np.ndarray = field(default_factory=lambda: np.zeros(6))
    case_zeta: np.ndarray | None = None  # (C, 6) each pose's own registration (``case_registration`` given)
    case_zeta_std: np.ndarray | None = None


@one_blas_thread
def calibrate_density(robot: TendonRobot, tensions, markers, *, sigma=0.2e-3, sigma_tau=0.05, registration=5e-3, registration_angle=np.radians(2.0), rho0=0.1, steps=TENDON_STEPS, max_iter=40, case_registration=None, registration_groups=None) -> DensityCalibration:
    """Fit ``rho`` to C gravity-only poses at once (eq. 4.1 with ``gamma = rho``), by LM as in sec. 4.2.1.

    ``tensions`` (C, T) [N], ``markers`` (C, D, 3) [m].  Unknowns
    ``[rho, zeta (6), dtau (C T)]`` (the measured tensions carry noise
    ``sigma_tau``: a prior, as in :class:`TendonProblem`); each pose's base wrench is eliminated by its
    boundary conditions as in :class:`TendonProblem`.  The tracker and the
    robot's base do not move between poses, so one registration ``zeta`` is
    shared by all of them (6 unknowns instead of 6 C: the density is then not
    traded against per-pose rigid motions).  Residuals: every pose's markers and
    the registration prior.  ``rho_std`` is the Gauss-Newton
    one-sigma error (noise level estimated from the residuals).

    ``case_registration`` (C, 6, 6): each pose registered on its own (``crest ingest``'s
    rigid fit through base markers, DIR/registration.parquet), this is the covariance of
    each pose's registration error [omega rad, t m] -- then every pose gets its own
    registration unknowns with that prior (:func:`_calibrate_density_per_case`) instead
    of the shared ``zeta``: independent per-pose registration errors are not noise a
    shared registration can absorb (measured, 1-DoF bench, 3 base markers on a 30 mm
    circle: density within 1 % on 6 of 12 seeds shared, see docs/tendon.md).
    ``registration_groups`` (C,) ints: poses that share one registration (``crest ingest``
    pooled them: their base did not move) share one unknown ``zeta_g`` with the prior
    ``case_registration[g]`` ((G, 6, 6)); default: every pose its own group.
    """
    tau = np.asarray(tensions, dtype=float)
    Pm = np.asarray(markers, dtype=float)
    C, D = Pm.shape[0], Pm.shape[1]
    probs = [TendonProblem(robot, tau[c], rho0, Pm[c], n_loads=0, sigma=sigma, registration=registration, registration_angle=registration_angle, steps=steps) for c in range(C)]
    if case_registration is not None:
        return _calibrate_density_per_case(probs, tau, case_registration, sigma=sigma, sigma_tau=sigma_tau, rho0=rho0, max_iter=max_iter, groups=registration_groups)
    T = tau.shape[1]
    x0 = np.concatenate([[rho0], np.zeros(6 + C * T)])
    xs = np.concatenate([[0.05], np.full(3, 1e-2), np.full(3, 1e-3), np.full(C * T, sigma_tau)])

    def fun(X):
        X = np.atleast_2d(X)
        B = X.shape[0]
        rho = X[:, 0]
        if not np.all(np.isfinite(X)) or np.any(rho < 0):
            return np.full((B, C * 3 * D + 6 + C * T), np.inf)
        out = []
        zeta = X[:, 1:7]
        for c, pb in enumerate(probs):
            dtau = X[:, 7 + c * T : 7 + (c + 1) * T]
            sol, _, ok = pb.solve_alpha(np.zeros((B, 0)), pb.tau[None] + dtau, rho)
            rm = pb.marker_residuals(register(sol.disk_positions(), zeta))
            rm[~ok] = np.inf
            out.append(rm)
        out.append(np.concatenate([zeta[:, :3] / registration_angle, zeta[:, 3:] / registration], axis=1))
        out.append(X[:, 7:] / sigma_tau)
        return np.concatenate(out, axis=1)

    dof = 3 * int(sum(np.sum(pb.seen) for pb in probs)) - 7
    res = levenberg_marquardt(fun, x0, x_scale=xs, max_iter=max_iter, ftol=FTOL, xtol=XTOL, step=FD_STEP, dof=dof)
    r = res.r[: 3 * D * C].reshape(C, D, 3) * sigma
    per = np.sqrt(np.sum(r**2, axis=(1, 2)) / np.maximum([np.sum(pb.seen) for pb in probs], 1))
    return DensityCalibration(
        rho=float(res.x[0]), rho_std=float(np.sqrt(max(res.cov[0, 0], 0.0))), rms=float(np.sqrt(np.mean(per**2))),
        per_case_rms=per, converged=bool(np.all(np.isfinite(res.r))), iterations=res.iterations,
        zeta=res.x[1:7], zeta_std=np.sqrt(np.maximum(np.diag(res.cov)[1:7], 0.0)),
    )


def _unique_rows(A):
    """``(first, back)``: row indices of the distinct rows of ``A`` (B, k) in order of first
    occurrence, and for every row the position of its distinct row in ``first``."""
    _, idx, inv = np.unique(A, axis=0, return_index=True, return_inverse=True)
    perm = np.argsort(idx, kind="stable")
    rank = np.empty_like(perm)
    rank[perm] = np.arange(perm.size)
    return idx[perm], rank[np.asarray(inv).reshape(-1)]


def _calibrate_density_per_case(probs, tau, case_registration, *, sigma, sigma_tau, rho0, max_iter, groups=None) -> DensityCalibration:
    """:func:`calibrate_density` with one registration per pose: unknowns
    ``[rho, zeta_1 .. zeta_C (6 C), dtau (C T)]``, pose c's registration with the Gaussian
    prior ``N(0, case_registration[c])`` (whitened by its Cholesky factor).  A Jacobian
    row that changes only registrations re-uses its pose's static solution (the
    boundary-value solves are per distinct ``(rho, dtau_c)``).  Covariance as in
    :func:`~crest.estimation._covariance.posterior_covariance`: ``(J_m^T J_m / s^2 + J_p^T J_p)^-1``, ``s^2`` over all ``m - n``
    degrees of freedom (the priors' sigmas are known).  ``zeta`` / ``zeta_std``: the mean
    of the poses' registrations and its one sigma; each pose's in ``case_zeta``.
    ``groups`` (C,): pose c's registration unknown is its group's (G = groups.max() + 1
    unknowns, ``case_registration`` (G, 6, 6)); default ``arange(C)``.
    """
    C, T, D = len(probs), tau.shape[1], len(probs[0].markers)
    g = np.arange(C) if groups is None else np.asarray(groups, dtype=int)
    G = int(g.max()) + 1
    S = np.asarray(case_registration, dtype=float)
    if S.shape == (G, 6):  # per-component sigmas
        S = np.einsum("ci,ij->cij", S**2, np.eye(6))
    if g.shape != (C,) or g.min() < 0 or S.shape != (G, 6, 6) or not np.all(np.isfinite(S)):
        raise ValueError(f"case_registration must be (G, 6, 6) covariances for the {G} registration group(s), got shape {S.shape}")
    Winv = np.linalg.inv(np.linalg.cholesky(S))  # r_g = L_g^-1 zeta_g: |r_g|^2 = zeta_g^T S_g^-1 zeta_g
    nz = 6 * G
    x0 = np.concatenate([[rho0], np.zeros(nz + C * T)])
    xs = np.concatenate([[0.05], np.tile(np.concatenate([np.full(3, 1e-2), np.full(3, 1e-3)]), G), np.full(C * T, sigma_tau)])
    m3 = C * 3 * D

    def fun(X):
        X = np.atleast_2d(X)
        B = X.shape[0]
        rho = X[:, 0]
        if not np.all(np.isfinite(X)) or np.any(rho < 0):
            return np.full((B, m3 + nz + C * T), np.inf)
        Z = X[:, 1 : 1 + nz].reshape(B, G, 6)
        out = []
        for c, pb in enumerate(probs):
            dtau = X[:, 1 + nz + c * T : 1 + nz + (c + 1) * T]
            first, back = _unique_rows(np.concatenate([rho[:, None], dtau], axis=1))
            sol, _, ok = pb.solve_alpha(np.zeros((first.size, 0)), pb.tau[None] + dtau[first], rho[first])
            rm = pb.marker_residuals(register(sol.disk_positions()[back], Z[:, g[c]]))
            rm[~ok[back]] = np.inf
            out.append(rm)
        out.append(np.einsum("cij,bcj->bci", Winv, Z).reshape(B, nz))
        out.append(X[:, 1 + nz :] / sigma_tau)
        return np.concatenate(out, axis=1)

    res = levenberg_marquardt(fun, x0, x_scale=xs, max_iter=max_iter, ftol=FTOL, xtol=XTOL, step=FD_STEP, covariance=False)
    n_seen = int(sum(np.sum(pb.seen) for pb in probs))
    n = x0.size
    J, r = res.J, res.r
    d = 3 * n_seen + nz + C * T - n  # m - n over the rows that are there (a missing marker has a 0 row)
    ok = bool(np.all(np.isfinite(r)) and np.all(np.isfinite(J)))
    cov, _ = posterior_covariance(J, r, n_data=m3, dof=d)
    rr = r[:m3].reshape(C, D, 3) * sigma
    per = np.sqrt(np.sum(rr**2, axis=(1, 2)) / np.maximum([np.sum(pb.seen) for pb in probs], 1))
    Zc = res.x[1 : 1 + nz].reshape(G, 6)[g]
    Czz = cov[1 : 1 + nz, 1 : 1 + nz].reshape(G, 6, G, 6)[g][:, :, g]
    zeta_std = np.sqrt(np.maximum(np.einsum("aibi->i", Czz) / C**2, 0.0))
    return DensityCalibration(
        rho=float(res.x[0]), rho_std=float(np.sqrt(max(cov[0, 0], 0.0))), rms=float(np.sqrt(np.mean(per**2))),
        per_case_rms=per, converged=ok, iterations=res.iterations, zeta=Zc.mean(axis=0), zeta_std=zeta_std,
        case_zeta=Zc, case_zeta_std=np.sqrt(np.maximum(np.diagonal(cov)[1 : 1 + nz], 0.0)).reshape(G, 6)[g],
    )
