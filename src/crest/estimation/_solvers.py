"""crest's one fitting core: Levenberg-Marquardt and the iterated EKF on a :class:`~crest.estimation.Problem`.

Every robot's model -- the rod (:class:`~crest.estimation.RodShapeProblem`), the tendon robot
(:class:`~crest.estimation.TendonProblem`), a toy in a test -- is fitted by these functions; a
model declares its residuals, scales, bounds, Jacobian and its own convergence policy
(:meth:`Problem.solver_options`), never a solver of its own.  A plain batched function
``fun((B, n)) -> (B, m)`` is accepted too (wrapped in a :class:`FunctionProblem`).

Residuals are *whitened*, so the objective is ``0.5 * sum(r**2)``.  Unknowns are scaled
internally by ``x_scale`` to order one (the damping and the convergence tests act on
``x / x_scale``); results are returned in the caller's coordinates.

* :func:`levenberg_marquardt` -- damped Gauss-Newton with Nielsen's damping update, a batched
  line of trial dampings, optional geodesic acceleration and bounds by projection.
* :func:`iterated_ekf` -- the iterated extended Kalman filter of eq. 4.2 with ``Q`` as damping
  (dissertation sec. 4.1).
* :func:`solve` -- either, with the problem's policy; :func:`solve_from_starts` -- the
  multi-start driver (the lowest cost wins; stop at the first start that explains the data).
* convergence: the Gauss-Newton decrement (:func:`gn_decrement`: the cost a full undamped
  step would still remove -- in chi^2 / 2 units, half the squared Mahalanobis length of the
  remaining step), besides the usual gradient / step / cost tests.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ._covariance import posterior_covariance
from ._problem import FunctionProblem, Problem, _call, as_problem


@dataclass
class LeastSquaresResult:
    """Outcome of a solver, in the caller's coordinates.

    ``x`` (n,) solution; ``r`` (m,) residuals at ``x``; ``J`` (m, n) their
    Jacobian; ``cov`` (n, n) covariance of ``x`` (:func:`posterior_covariance`:
    Gauss-Newton with the problem's prior rows, or the EKF posterior); ``sigma`` the
    noise level estimated from the residuals (in residual units: 1 means "as nominal");
    ``iterations``; ``n_rows`` number of parameter vectors evaluated in all (by the
    solver's own calls; a problem's :meth:`~Problem.linearize` override is counted as
    ``n + 1``); ``converged`` by the step/gradient/decrement tests (the caller should also
    judge the residual against the noise); ``message`` says which test stopped the iteration.
    """

    x: np.ndarray
    r: np.ndarray
    J: np.ndarray
    cov: np.ndarray
    sigma: float
    cost: float
    iterations: int
    n_rows: int
    converged: bool
    message: str
    extra: dict = field(default_factory=dict)


def _cost(r) -> float:
    return 0.5 * float(r @ r) if np.all(np.isfinite(r)) else np.inf


def gn_decrement(A, g, free=None) -> float:
    """``0.5 g^T A^-1 g``: the cost decrease of the undamped Gauss-Newton step (``A = J^T J``, ``g = J^T r``).

    ``free``: mask of the unknowns not held on a bound (the others take no step).
    """
    if free is not None and not np.all(free):
        A, g = A[np.ix_(free, free)], g[free]
    if g.size == 0:
        return 0.0
    return 0.5 * float(g @ np.linalg.lstsq(A, g, rcond=1e-12)[0])


def _bounded_step(S, u, A, g, free, damping):
    """Damped Gauss-Newton step on the ``free`` unknowns that respects the bounds.

    ``h = -(A_ff + damping I)^-1 g_f``; the unknowns this step would carry across a bound
    (:meth:`Problem.project` moves them) are then fixed where the projection puts them and
    the others re-solved given that move, ``(A_ff + damping I) h_f = -(g_f + A_fc h_c)``
    (the minimum of the damped model on that face).  Clipping the first step instead
    changes it into one the model does not predict -- with the unknowns coupled it need
    not even descend: a load centre on the tip bound whose gradient points inward while
    the coupled step points outward had its steps rejected until the damping was 1e6 times
    too large (tendon two-load cases, measured).  ``damping = 0``: the undamped step
    (least squares on a singular ``A``).  Returns ``(h, fixed, M)``: the step (n,), the
    unknowns fixed on a bound by it, and the damped matrix of the re-solved system.
    """
    H, fixed, Ms = _bounded_steps(S, u, A, g, free, (damping,))
    return H[0], fixed[0], Ms[0]


def _eye(k: int) -> np.ndarray:
    """``np.eye(k)``, read-only and cached (the damping's identity, allocated once per size)."""
    e = _EYES.get(k)
    if e is None:
        e = _EYES[k] = np.eye(k)
        e.flags.writeable = False
    return e


_EYES: dict = {}


def _damped_solve(A_f, rhs, damping):
    """``(h, M)``: the solve of :func:`_bounded_step` on one set of free unknowns, ``M = A_f + damping I``."""
    M = A_f + damping * _eye(A_f.shape[0])
    if damping == 0:
        return np.linalg.lstsq(M, rhs, rcond=1e-12)[0], M
    try:
        return np.linalg.solve(M, rhs), M
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(M, rhs, rcond=None)[0], M


def _bounded_steps(S, u, A, g, free, dampings):
    """:func:`_bounded_step` at each of ``dampings`` (T,): ``(H (T, n), fixed (T, n), [M] * T)``.

    The same arithmetic as one call per damping (every result bitwise equal), with the
    shared work done once: the free block of ``A``, the damped systems solved in one batched
    call (LAPACK's ``gesv`` per matrix, as single calls do), one projection of all trial steps.
    """
    n = u.size
    T = len(dampings)
    all_free = bool(free.all())
    k = n if all_free else int(np.count_nonzero(free))
    A_f = A if all_free else A[np.ix_(free, free)]
    rhs = -g if all_free else -g[free]
    eye = _eye(k)
    sols = None
    if T > 1 and all(d != 0 for d in dampings):
        St = A_f + np.asarray(dampings, dtype=float)[:, None, None] * eye
        Ms = list(St)
        B = np.empty((T, k, 1))
        B[:] = rhs[:, None]
        try:
            sols = np.linalg.solve(St, B)[..., 0]
        except np.linalg.LinAlgError:
            sols = None  # one of them singular: each on its own (with its lstsq fallback)
    if sols is None:
        sols, Ms = [], []
        for d in dampings:
            h_f, M = _damped_solve(A_f, rhs, d)
            sols.append(h_f)
            Ms.append(M)
    H = np.zeros((T, n))
    if all_free:
        H[:] = sols
    else:
        H[:, free] = sols
    V = u + H
    target = S.project(V)
    fixed = free & (np.abs(target - V) > 1e-12 * (1.0 + np.abs(u)))
    if not fixed.any():
        return H, fixed, Ms
    for i in np.nonzero(fixed.any(axis=1))[0]:
        fx = fixed[i]
        f = free & ~fx
        h = np.zeros(n)
        h[fx] = target[i, fx] - u[fx]
        if f.any():
            h[f], Ms[i] = _damped_solve(A[np.ix_(f, f)], -(g[f] + A[np.ix_(f, fx)] @ h[fx]), dampings[i])
        else:
            Ms[i] = np.zeros((0, 0))
        H[i] = h
    return H, fixed, Ms


def _decrement(S, u, A, g, free) -> float:
    """:func:`gn_decrement` of the bounded undamped step (:func:`_bounded_step`): the cost it
    would remove by the local model; equal to ``gn_decrement`` when no bound stops it.

    Then it is computed from that step, ``h_f = -lstsq(A_ff, g_f)``, without a second
    least-squares solve: the step's matrix ``A_ff + 0 I`` is ``A_ff`` bit for bit unless
    ``A_ff`` holds a ``-0.0`` (then :func:`gn_decrement` solves again), and ``lstsq`` is odd
    in its right-hand side up to the signs of zeros, so the value is the same.
    """
    H, fixed, _ = _bounded_steps(S, u, A, g, free, (0.0,))
    h = H[0]
    if not fixed[0].any():
        all_free = bool(free.all())
        A_f = A if all_free else A[np.ix_(free, free)]
        if h.size == 0 or np.any((A_f == 0) & np.signbit(A_f)):
            return gn_decrement(A, g, free)
        g_f, h_f = (g, h) if all_free else (g[free], h[free])
        return 0.5 * float(g_f @ -h_f) if g_f.size else 0.0
    return max(-(g @ h) - 0.5 * h @ A @ h, 0.0)


class _Scaled:
    """A problem seen in the scaled unknowns ``u = x / x_scale``."""

    def __init__(self, problem):
        self.p = problem
        self.xs = np.broadcast_to(np.asarray(problem.x_scale(), dtype=float), (problem.n,)).copy()
        self.rows = 0

    def residuals(self, U):
        U = np.atleast_2d(U)
        self.rows += U.shape[0]
        return _call(self.p.residuals, U * self.xs)

    def linearize(self, u, r=None):
        self.rows += self.p.n + (r is None)
        r, J = self.p.linearize(u * self.xs, r)
        return np.asarray(r, dtype=float), np.asarray(J, dtype=float) * self.xs[None, :]

    def project(self, U):
        return self.p.project(np.asarray(U) * self.xs) / self.xs

    def free(self, u, g):
        return ~np.asarray(self.p.active(u * self.xs, g), dtype=bool)


def _result(S, u, r, J, cost, it, converged, message, *, dof, covariance, prior_information=None, extra=None):
    n = u.size
    Jx = J / S.xs[None, :]
    d = (r.size - n) if dof is None else dof
    if covariance and d > 0:
        pi = None if prior_information is None else prior_information / S.xs[:, None] / S.xs[None, :]
        cov, sigma = posterior_covariance(Jx, r, S.p.n_data, d, pi)
    else:
        cov = np.full((n, n), np.nan)
        sigma = float(np.sqrt(np.sum(r**2) / d)) if d > 0 and np.all(np.isfinite(r)) else np.nan
    return LeastSquaresResult(
        x=u * S.xs, r=r, J=Jx, cov=cov, sigma=sigma, cost=cost, iterations=it, n_rows=S.rows, converged=converged, message=message, extra=extra or {}
    )


def levenberg_marquardt(
    problem,
    x0,
    *,
    x_scale=None,
    step: float | None = None,
    max_iter: int = 200,
    gtol: float = 1e-8,
    xtol: float = 1e-9,
    ftol: float = 1e-12,
    trial_dampings=(1.0, 8.0, 1.0 / 8.0),
    dof=None,
    lower=None,
    upper=None,
    decrement_tol: float | None = None,
    cost_atol: float | None = None,
    stall: tuple[int, float] | None = None,
    accel: bool = False,
    covariance: bool = True,
    mu0: float | None = None,
) -> LeastSquaresResult:
    """Levenberg-Marquardt on a :class:`Problem` (or a batched residual ``fun((B, n)) -> (B, m)``).

    Each iteration costs one linearization (:meth:`Problem.linearize`: ``n`` rows of
    forward differences by default, the base point already evaluated) and one batched call
    with a few trial steps at dampings ``mu * trial_dampings`` (the best is kept; Nielsen's
    update of ``mu`` from the gain ratio).  Damping is ``mu I`` in the scaled unknowns
    ``x / x_scale``.  Bounds: unknowns the problem reports :meth:`~Problem.active` (on a
    bound, pushed outward) take no step; those a step would carry across a bound
    (:meth:`Problem.project`) are fixed on it and the others re-solved
    (:func:`_bounded_step`; the decrement test uses the same bounded step).  ``x_scale``, ``lower``, ``upper``, ``step`` only with a plain function.

    Stops when ``max |J^T r| <= gtol * (1 + cost)`` (scaled gradient over the free
    unknowns), the scaled step is below ``xtol * (xtol + |u|)``, or an accepted step reduces
    the cost by less than ``ftol`` relative; ``converged`` is False after ``max_iter``.

    Statistical tests for whitened residuals: ``decrement_tol`` stops when the undamped
    Gauss-Newton step would lower the cost by less than this (:func:`gn_decrement`; 1e-6:
    every unknown is within ~1e-3 of its standard deviation of the minimum), checked at
    every new point including the start; ``cost_atol`` stops after two consecutive accepted
    steps that each lowered the cost by less than this -- an optimum *beyond* a bounded
    reparameterization (a load pressed to the tip, ``mu = L`` with the flat sine bound)
    keeps a finite decrement while the steps shrink geometrically; ``stall = (k, tol)``
    stops when the last ``k`` accepted steps together lowered it by less than ``tol`` (a flat
    valley the local model cannot cross).  ``accel``: geodesic acceleration (Transtrum &
    Sethna 2012: the second directional derivative of ``r`` along the step bends it along a
    curved valley; one extra row per trial).  ``covariance=False`` skips the final
    covariance (``cov`` is NaN) for callers that compute their own.  ``mu0``: the initial
    damping (scaled unknowns; default ``1e-3 max diag J^T J``), e.g. the ``extra["mu"]`` a
    previous solve of a nearly equal problem ended with.
    """
    P = as_problem(problem, x0, x_scale=x_scale, lower=lower, upper=upper, step=step)
    S = _Scaled(P)
    u = S.project(np.asarray(x0, dtype=float) / S.xs)
    n = u.size
    r, J = S.linearize(u)
    cost = _cost(r)
    A, g = J.T @ J, J.T @ r
    mu = 1e-3 * max(float(np.max(np.diag(A))), 1e-12) if mu0 is None else float(mu0)
    nu = 2.0
    trial = np.asarray(trial_dampings, dtype=float)
    it = 0
    converged, message = False, f"no convergence after {max_iter} iterations"
    small_gain, history, fresh = 0, [cost], True
    free = None  # S.free(u, g), recomputed only when u and g change
    while it < max_iter:
        if free is None:
            free = S.free(u, g)
        if np.max(np.abs(g[free]), initial=0.0) <= gtol * (1.0 + cost):
            converged, message = True, "gradient below tolerance"
            break
        if decrement_tol is not None and fresh:
            fresh = False
            if _decrement(S, u, A, g, free) <= decrement_tol:
                converged, message = True, "Gauss-Newton decrement below tolerance"
                break
        it += 1
        H, fixed, Ms = _bounded_steps(S, u, A, g, free, mu * trial)
        frees = free[None, :] & ~fixed
        if accel:
            # geodesic acceleration: rvv ~ second directional derivative of r along h
            tt = 0.1
            Rv = S.residuals(u[None, :] + tt * H)
            for i in range(trial.size):
                if not np.all(np.isfinite(Rv[i])):
                    continue
                rvv = (2.0 / tt) * ((Rv[i] - r) / tt - J @ H[i])
                a = np.zeros(n)
                fi = frees[i]
                if not np.any(fi):
                    continue
                try:
                    a[fi] = -np.linalg.solve(Ms[i], J[:, fi].T @ rvv)
                except np.linalg.LinAlgError:
                    continue
                if 2.0 * np.linalg.norm(a) <= 0.75 * np.linalg.norm(H[i]):
                    H[i] = H[i] + 0.5 * a
        U = S.project(u[None, :] + H)
        H = U - u[None, :]
        Rt = S.residuals(U)
        with np.errstate(over="ignore", invalid="ignore"):
            costs = 0.5 * np.sum(Rt**2, axis=1)
        costs[~np.isfinite(costs) | ~np.all(np.isfinite(Rt), axis=1)] = np.inf
        k = int(np.argmin(costs))
        h = H[k]
        pred = -(g @ h) - 0.5 * h @ A @ h  # predicted reduction of the model
        actual = cost - costs[k]
        small_step = math.sqrt(h @ h) <= xtol * (xtol + math.sqrt(u @ u))  # = np.linalg.norm, bit for bit
        if actual > 0 and np.isfinite(costs[k]):
            rho = actual / pred if pred > 0 else 1.0
            mu = mu * trial[k] * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            u = U[k]
            old, cost = cost, costs[k]
            history.append(cost)
            r, J = S.linearize(u, Rt[k])
            A, g = J.T @ J, J.T @ r
            free = None
            fresh = True
            if small_step:
                converged, message = True, "step below tolerance"
                break
            if actual <= ftol * old:
                converged, message = True, "cost reduction below tolerance"
                break
            small_gain = small_gain + 1 if (cost_atol is not None and actual < cost_atol) else 0
            if small_gain >= 2:
                converged, message = True, "cost reduction below absolute tolerance"
                break
            if decrement_tol is not None:
                fresh = False
                free = S.free(u, g)
                if _decrement(S, u, A, g, free) <= decrement_tol:
                    converged, message = True, "Gauss-Newton decrement below tolerance"
                    break
            if stall is not None and len(history) > stall[0] and history[-stall[0] - 1] - cost < stall[1]:
                converged, message = True, f"cost flat (< {stall[1]} over {stall[0]} steps)"
                break
        else:
            if small_step:
                converged, message = True, "step below tolerance"
                break
            mu *= nu * trial.max()
            nu *= 2.0
            if not np.isfinite(mu) or mu > 1e30:
                message = "damping diverged (no descent direction)"
                break
    return _result(S, u, r, J, cost, it, converged, message, dof=dof, covariance=covariance, extra={"mu": mu})


def iterated_ekf(
    problem,
    x0,
    *,
    x_scale=None,
    Sigma0=None,
    Q=None,
    W=None,
    step: float | None = None,
    max_iter: int = 200,
    xtol: float = 1e-9,
    dof=None,
    decrement_tol: float | None = None,
    cost_atol: float | None = None,
    descent: bool = False,
    q_growth: float | None = None,
) -> LeastSquaresResult:
    """The iterated extended Kalman filter of eq. 4.2 on time-invariant data.

    ``Sigma_bar = Sigma + Q;  K = Sigma_bar H^T (H Sigma_bar H^T + W^-1)^-1;
    x <- x + K z;  Sigma <- (I - K H) Sigma_bar`` with ``z = -r(x)`` (the residual is model
    minus measurement) and ``H`` from :meth:`Problem.linearize`.  ``Q`` acts as a
    Levenberg-Marquardt-like damping (``Sigma_bar^-1`` is the damping of the equivalent
    normal equations); the fixed point is a stationary point of ``0.5 |W^1/2 r|^2``, the
    same as least squares.  Bounds as in :func:`levenberg_marquardt`.

    All matrices are in the *scaled* unknowns ``x / x_scale``; defaults: ``Sigma0 = 1e4 I``
    (a diffuse prior), ``Q = 1e-2 I``, ``W = I`` (whitened residuals); scalars mean that
    times ``I``.  The update is computed in information form, ``(Sigma_bar^-1 + H^T W
    H)^-1``, which is exact and costs n x n solves.

    A filter step into a region where the model has no solution (non-finite residuals) --
    or, with ``descent``, one that raises the cost -- is retried with ``Sigma_bar`` reduced
    tenfold (``Q`` as the damping of eq. 4.2; up to ten times).  With ``q_growth`` the
    reduction is kept: ``Sigma`` stays reduced and ``Q`` regrows by ``q_growth`` per
    accepted step up to its initial value; without it the next step starts again from ``Q``.

    Stops when the scaled step is below ``xtol``, after two iterations that each lowered the
    cost by less than ``cost_atol``, or (``decrement_tol``) when the undamped Gauss-Newton
    step would lower the cost by less than it (:func:`gn_decrement`): the filter's damping
    makes its last steps geometric, so a step test alone needs many iterations for digits
    that are statistically meaningless.

    Returned covariance: re-using the same data at every iteration would count it once per
    iteration, so the recursion's ``Sigma`` (kept in ``extra["filter_cov"]``) is
    over-confident.  ``cov`` is the posterior of a single measurement update from the prior
    ``Sigma0`` at the converged linearization, the measurement rows rescaled by the
    residual-estimated noise (:func:`posterior_covariance`): with a diffuse prior this is
    the Gauss-Newton covariance.
    """
    P = as_problem(problem, x0, x_scale=x_scale, step=step)
    S = _Scaled(P)
    u = S.project(np.asarray(x0, dtype=float) / S.xs)
    n = u.size
    eye = np.eye(n)
    S0 = 1e4 * eye if Sigma0 is None else (np.asarray(Sigma0, dtype=float) * (eye if np.ndim(Sigma0) == 0 else 1.0))
    Qm = 1e-2 * eye if Q is None else (np.asarray(Q, dtype=float) * (eye if np.ndim(Q) == 0 else 1.0))
    Sigma, q = S0.copy(), 1.0  # q: the current fraction of Q
    Wd = None if W is None else np.asarray(W, dtype=float)
    r, H = S.linearize(u)
    cost = _cost(r)
    it, small_gain = 0, 0
    converged, message = False, f"no convergence after {max_iter} iterations"
    while it < max_iter:
        free = S.free(u, H.T @ r)
        ix = np.ix_(free, free)
        Hf = H[:, free]
        HtW = Hf.T if Wd is None else Hf.T @ Wd
        if decrement_tol is not None and gn_decrement(HtW @ Hf, HtW @ r) <= decrement_tol:
            converged, message = True, "Gauss-Newton decrement below tolerance"
            break
        it += 1
        old_cost = cost
        for shrink in range(10):
            scale = 0.1**shrink
            if q_growth is None:
                Sbar = scale * (Sigma[ix] + Qm[ix])
            else:
                Sbar = Sigma[ix] * scale + q * scale * Qm[ix]
            S_new = np.linalg.inv(np.linalg.inv(Sbar) + HtW @ Hf)
            S_new = 0.5 * (S_new + S_new.T)
            du = np.zeros(n)
            du[free] = -S_new @ (HtW @ r)
            du = S.project(u + du) - u
            r_new = S.residuals((u + du)[None, :])[0]
            c_new = _cost(r_new)
            if np.isfinite(c_new) and (not descent or c_new <= cost * (1 + 1e-12)):
                break
        else:
            message = "no descent along the filter step" if descent else "the filter step leaves the region where the model has a solution"
            break
        if q_growth is not None:
            Sigma = Sigma * scale
            q = min(q * scale * q_growth, 1.0)
        Sigma[ix] = S_new
        u, cost = u + du, c_new
        r, H = S.linearize(u, r_new)
        gain = old_cost - cost
        small_gain = small_gain + 1 if (cost_atol is not None and 0 <= gain < cost_atol) else 0
        if small_gain >= 2:
            converged, message = True, "cost reduction below absolute tolerance"
            break
        if np.linalg.norm(du) <= xtol * (xtol + np.linalg.norm(u)):
            converged, message = True, "step below tolerance"
            break
    else:
        if decrement_tol is not None and gn_decrement(H.T @ H, H.T @ r, S.free(u, H.T @ r)) <= decrement_tol:
            converged, message = True, "Gauss-Newton decrement below tolerance"
    return _result(
        S, u, r, H, cost, it, converged, message, dof=dof, covariance=True,
        prior_information=np.linalg.inv(S0),
        extra={"filter_cov": Sigma * S.xs[:, None] * S.xs[None, :]},
    )


def least_squares_trf(
    problem,
    x0,
    *,
    ftol: float = 1e-8,
    xtol: float = 1e-8,
    gtol: float = 1e-8,
    max_iter: int = 200,
    dof=None,
    covariance: bool = True,
    x_scale=None,
    step: float | None = None,
) -> LeastSquaresResult:
    """``scipy.optimize.least_squares(method="trf")`` on a :class:`Problem`, as a backend of the core.

    The Jacobian is the problem's own (:meth:`Problem.linearize`: for a rod one batched call
    of ``n`` forward-difference rows, the base point re-used from scipy's last residual),
    the scaling its :meth:`~Problem.x_scale` (scipy sees ``x / x_scale`` with unit scale);
    rows are counted as by the other solvers.  scipy's tests (``ftol`` on an accepted step's
    relative cost reduction, ``xtol``, ``gtol``; defaults 1e-8) replace crest's statistical
    ones.  ``max_iter`` bounds the residual evaluations (``max_nfev``); ``iterations`` is the
    number of Jacobians.  ``converged`` is scipy's ``status > 0``.  Bounds: only problems
    without a projection (scipy's reflective trust region keeps iterates strictly inside
    bounds, crest's LM holds an unknown on one).
    """
    from scipy.optimize import least_squares

    P = as_problem(problem, x0, x_scale=x_scale, step=step)
    bounded = (P._lo is not None or P._hi is not None) if isinstance(P, FunctionProblem) else type(P).project is not Problem.project
    if bounded:
        raise TypeError(f"least_squares_trf: {type(P).__name__} has bounds (project); use levenberg_marquardt")
    S = _Scaled(P)
    u0 = np.asarray(x0, dtype=float) / S.xs
    last = {}

    def fun(u):
        r = S.residuals(u[None, :])[0]
        last["u"], last["r"] = u.copy(), r
        return r

    def jac(u):
        r0 = last["r"] if "u" in last and np.array_equal(last["u"], u) else None
        r, J = S.linearize(u, r0)
        last["u"], last["r"] = u.copy(), r
        return J

    res = least_squares(fun, u0, jac=jac, method="trf", x_scale=1.0, ftol=ftol, xtol=xtol, gtol=gtol, max_nfev=max_iter)
    r = np.asarray(res.fun, dtype=float)
    converged = bool(res.status > 0)
    message = f"trf: {res.message}" if converged else f"trf: no convergence ({res.message})"
    return _result(S, res.x, r, np.asarray(res.jac, dtype=float), _cost(r), int(res.njev or 0), converged, message, dof=dof, covariance=covariance)


SOLVERS = ("lm", "ekf")
#: LM backends: crest's :func:`levenberg_marquardt` or scipy's trust region (:func:`least_squares_trf`)
BACKENDS = ("crest", "trf")
#: options of crest's LM that have no counterpart in scipy's (dropped for ``backend="trf"``)
_LM_ONLY = ("decrement_tol", "cost_atol", "stall", "accel", "trial_dampings", "mu0", "lower", "upper")


def solve(problem, x0, solver: str = "lm", **options) -> LeastSquaresResult:
    """:func:`levenberg_marquardt` (``"lm"``) or :func:`iterated_ekf` (``"ekf"``) with the problem's
    policy (:meth:`Problem.solver_options`), ``options`` overriding it.

    ``backend`` (an option or a policy key, "lm" only): ``"crest"`` (default) or ``"trf"``
    (:func:`least_squares_trf`; crest's LM-only options -- its statistical stopping tests,
    damping and acceleration settings -- are dropped, scipy's ``ftol``/``xtol``/``gtol`` decide).
    """
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
    kw = {**problem.solver_options(solver), **options}
    backend = kw.pop("backend", "crest")
    if backend not in BACKENDS or (backend != "crest" and solver != "lm"):
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)} (trf for solver 'lm' only), got {backend!r}")
    if backend == "trf":
        for k in _LM_ONLY:
            kw.pop(k, None)
        return least_squares_trf(problem, x0, **kw)
    return (levenberg_marquardt if solver == "lm" else iterated_ekf)(problem, x0, **kw)


def solve_from_starts(starts, run, explains=None):
    """The multi-start driver: ``run(start)`` for each start in turn, the lowest cost wins.

    ``run(start) -> LeastSquaresResult`` (a start whose model has no solution may raise
    ``FloatingPointError``: it is skipped); ``explains(best) -> bool``: stop at the first
    start after which the best result explains the data (the other starts only matter when
    it does not).  Returns the best result, or None when no start could be solved.
    """
    best = None
    for start in starts:
        try:
            res = run(start)
        except FloatingPointError:
            continue
        if best is None or res.cost < best.cost:
            best = res
        if explains is not None and explains(best):
            break
    return best


def levenberg_marquardt_rows(linearize, evaluate, live, *, iterations: int, retries: int = 4, lam0: float = 1e-3):
    """Levenberg-Marquardt on many independent problems at once, each row with its own damping.

    For start searches: a batch of ``B`` candidate starts (e.g. a grid of load centres) each
    fitted a few iterations, every linearization and every trial one batched call.
    ``linearize(idx) -> (r (b, m), J (b, m, c), aux)``: at the current rows ``idx`` (b,), their
    residuals, their Jacobians in the ``c`` fitted unknowns (per scaled unknown) and a tuple
    of per-row arrays ``aux`` (b, ...) the trial evaluation needs;
    ``evaluate(idx, h, aux) -> (cost (b,), commit)``: the costs of the rows moved by scaled
    steps ``h`` (b, c) (``inf`` where the model has no solution) and ``commit(mask)``, which
    makes the trial the current point of the rows where ``mask``.  The damping of each row is
    ``lam * max diag J^T J`` (``lam`` starts at ``lam0``, /3 on success, x10 on failure; a
    failed row retries at once, ``retries`` trials per iteration).  ``live`` (B,) rows to
    fit.  Returns the cost (B,) at each row's last linearization (``inf`` if never).
    """
    live = np.asarray(live, dtype=bool)
    B = live.size
    cost = np.full(B, np.inf)
    lam = np.full(B, lam0)
    for it in range(iterations + 1):
        idx = np.nonzero(live)[0]
        if idx.size == 0:
            break
        r, J, aux = linearize(idx)
        cost[idx] = 0.5 * np.sum(r**2, axis=1)
        if it == iterations:
            break
        JtJ = np.einsum("bmi,bmj->bij", J, J)
        g = np.einsum("bmi,bm->bi", J, r)
        dmax = np.max(np.diagonal(JtJ, axis1=1, axis2=2), axis=1)
        eye = np.eye(J.shape[2])[None]
        for _ in range(retries):
            h = -np.linalg.solve(JtJ + (lam[idx] * dmax)[:, None, None] * eye, g[..., None])[..., 0]
            ct, commit = evaluate(idx, h, aux)
            better = ct < cost[idx]
            commit(better)
            lam[idx[better]] = np.maximum(lam[idx[better]] / 3, 1e-7)
            lam[idx[~better]] *= 10
            if np.all(better):
                break
            keep = ~better
            idx, JtJ, g, dmax = idx[keep], JtJ[keep], g[keep], dmax[keep]
            aux = tuple(a[keep] for a in aux)
    return cost
