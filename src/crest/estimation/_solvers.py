"""Generic nonlinear least-squares solvers on a *batched* residual function.

Every solver here takes ``fun(X) -> R`` with ``X`` of shape ``(B, n)`` (B
parameter vectors) and ``R`` of shape ``(B, m)`` (their residuals).  One call
evaluates many parameter vectors, so a forward-difference Jacobian costs ONE
call with ``B = n + 1`` rows (for a rod: one batched ``crest.mechanics.integrate``),
never a Python loop over parameters.

Residuals are expected *whitened* (divided by a nominal noise level, or by the
square root of their weight), so the least-squares objective is
``0.5 * sum(r**2)``.  Unknowns are scaled internally by ``x_scale`` to order
one (the damping and the convergence tests act on ``x / x_scale``); results are
returned in the caller's coordinates.

* :func:`levenberg_marquardt` -- damped Gauss-Newton with Nielsen's damping
  update and a batched line of trial dampings.
* :func:`iterated_ekf` -- the iterated extended Kalman filter of eq. 4.2 with
  ``Q`` as damping (dissertation sec. 4.1).
* :func:`gauss_newton_covariance` -- ``sigma^2 (J^T J)^-1`` with ``sigma``
  estimated from the residuals: the Cramer-Rao bound evaluated at the estimate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class LeastSquaresResult:
    """Outcome of a solver, in the caller's coordinates.

    ``x`` (n,) solution; ``r`` (m,) residuals at ``x``; ``J`` (m, n) their
    Jacobian; ``cov`` (n, n) covariance of ``x`` (Gauss-Newton, or the EKF
    posterior); ``sigma`` the noise level estimated from the residuals (in
    residual units: 1 means "as nominal"); ``iterations``; ``n_rows`` number of
    parameter vectors evaluated in all; ``converged`` by the step/gradient
    tests (the caller should also judge the residual against the noise);
    ``message`` says which test stopped the iteration.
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


def _call(fun, X):
    R = np.asarray(fun(np.atleast_2d(X)), dtype=float)
    if R.ndim != 2 or R.shape[0] != np.atleast_2d(X).shape[0]:
        raise ValueError(f"fun must map (B, n) to (B, m); got {R.shape} for B = {np.atleast_2d(X).shape[0]}")
    return R


def fd_jacobian(fun, x, *, x_scale=1.0, step=1e-6, r0=None):
    """Forward-difference Jacobian in one batched call.

    ``x`` (n,); the perturbation of unknown ``j`` is ``step * x_scale[j]``.
    Returns ``(r0, J)`` with ``r0`` (m,) and ``J`` (m, n) in the caller's units.
    If ``r0`` is given the base point is not re-evaluated.
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    h = step * np.broadcast_to(np.asarray(x_scale, dtype=float), (n,))
    X = np.repeat(x[None, :], n + (r0 is None), axis=0)
    off = 1 if r0 is None else 0
    X[off + np.arange(n), np.arange(n)] += h
    R = _call(fun, X)
    if r0 is None:
        r0 = R[0]
    J = (R[off:] - r0[None, :]).T / h
    return r0, J


def gauss_newton_covariance(J, r, dof=None, *, rcond=1e-12):
    """``(cov, sigma)``: ``sigma^2 (J^T J)^-1`` with ``sigma^2 = sum r^2 / dof``.

    ``dof`` defaults to ``m - n``.  ``J`` is (m, n) and ``r`` (m,), both whitened.
    A rank-deficient ``J^T J`` gives a pseudo-inverse (directions it cannot
    resolve come out with zero variance, so check :func:`rank` or pass a
    well-posed problem); ``rcond`` is relative to the largest singular value.
    """
    J = np.asarray(J, dtype=float)
    r = np.asarray(r, dtype=float)
    m, n = J.shape
    dof = m - n if dof is None else dof
    if dof <= 0:
        raise ValueError(f"need more residuals than unknowns (dof = {dof})")
    sigma = float(np.sqrt(np.sum(r**2) / dof))
    # SVD of J: (J^T J)^-1 = V diag(1/s^2) V^T, better conditioned than forming J^T J
    _, s, Vt = np.linalg.svd(J, full_matrices=False)
    keep = s > rcond * (s[0] if s.size else 0.0)
    inv = np.where(keep, 1.0 / np.where(keep, s, 1.0) ** 2, 0.0)
    cov = (Vt.T * inv) @ Vt
    return sigma**2 * cov, sigma


def _scaled(fun, x_scale):
    return lambda U: fun(U * x_scale)


def levenberg_marquardt(
    fun,
    x0,
    *,
    x_scale=1.0,
    step: float = 1e-6,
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
    covariance: bool = True,
    mu0: float | None = None,
) -> LeastSquaresResult:
    """Levenberg-Marquardt on a batched residual ``fun((B, n)) -> (B, m)``.

    Each iteration costs two calls: the Jacobian (``n + 1`` rows, or ``n``
    when the point is already evaluated) and one call with a few trial steps
    at dampings ``mu * trial_dampings`` (the best is kept; Nielsen's update of
    ``mu`` from the gain ratio).  Damping is ``mu I`` in the scaled unknowns
    ``x / x_scale``.  Optional ``lower``/``upper`` clip the unknowns (a simple
    projection; prefer smooth reparameterizations).

    Stops when ``max |J^T r| <= gtol * (1 + cost)`` (scaled gradient), the scaled
    step is below ``xtol * (xtol + |u|)``, or an accepted step reduces the cost by
    less than ``ftol`` relative; ``converged`` is False after ``max_iter``.

    Two statistical tests for whitened residuals: ``decrement_tol`` stops when
    the undamped Gauss-Newton step would lower the cost by less than this (1e-6:
    every unknown is within ~1e-3 of its standard deviation of the minimum);
    ``cost_atol`` stops after two consecutive accepted steps that each lowered the
    cost by less than this -- an optimum *beyond* a bounded reparameterization (a
    load pressed to the tip, ``mu = L`` with the flat sine bound) keeps a finite
    decrement while the steps shrink geometrically.  ``covariance=False`` skips
    the final covariance (``cov`` is NaN) for callers that compute their own.
    ``mu0``: the initial damping (scaled unknowns; default ``1e-3 max diag J^T J``), e.g. the
    ``extra["mu"]`` a previous solve of a nearly equal problem ended with (a warm start that
    does not spend its first steps shrinking a cold damping).
    """
    xs = np.broadcast_to(np.asarray(x_scale, dtype=float), np.shape(x0)).copy()
    f = _scaled(fun, xs)
    u = np.asarray(x0, dtype=float) / xs
    n = u.size
    lo = None if lower is None else np.broadcast_to(np.asarray(lower, float), (n,)) / xs
    hi = None if upper is None else np.broadcast_to(np.asarray(upper, float), (n,)) / xs

    def clip(U):
        if lo is not None:
            U = np.maximum(U, lo)
        if hi is not None:
            U = np.minimum(U, hi)
        return U

    r, J = fd_jacobian(f, u, step=step)
    rows = n + 1
    cost = 0.5 * float(r @ r)
    A = J.T @ J
    g = J.T @ r
    mu = 1e-3 * max(float(np.max(np.diag(A))), 1e-12) if mu0 is None else float(mu0)
    nu = 2.0
    trial = np.asarray(trial_dampings, dtype=float)
    it = 0
    converged, message = False, f"no convergence after {max_iter} iterations"
    eye = np.eye(n)
    small_gain = 0
    while it < max_iter:
        if np.max(np.abs(g)) <= gtol * (1.0 + cost):
            converged, message = True, "gradient below tolerance"
            break
        if decrement_tol is not None and it > 0:
            dec = 0.5 * float(g @ np.linalg.lstsq(A, g, rcond=1e-12)[0])
            if dec <= decrement_tol:
                converged, message = True, "Gauss-Newton decrement below tolerance"
                break
        it += 1
        # a small line of dampings, evaluated in one batched call
        H = []
        for t in trial:
            try:
                H.append(-np.linalg.solve(A + mu * t * eye, g))
            except np.linalg.LinAlgError:
                H.append(-np.linalg.lstsq(A + mu * t * eye, g, rcond=None)[0])
        H = np.array(H)
        U = clip(u[None, :] + H)
        H = U - u[None, :]
        Rt = _call(f, U)
        rows += len(U)
        costs = 0.5 * np.sum(Rt**2, axis=1)
        costs[~np.isfinite(costs)] = np.inf
        k = int(np.argmin(costs))
        h = H[k]
        pred = -(g @ h) - 0.5 * h @ A @ h  # predicted reduction of the model
        actual = cost - costs[k]
        small_step = np.linalg.norm(h) <= xtol * (xtol + np.linalg.norm(u))
        if actual > 0 and np.isfinite(costs[k]):
            rho = actual / pred if pred > 0 else 1.0
            mu_used = mu * trial[k]
            mu = mu_used * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            u = U[k]
            old = cost
            cost = costs[k]
            r, J = fd_jacobian(f, u, step=step, r0=Rt[k])
            rows += n
            A = J.T @ J
            g = J.T @ r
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
        else:
            if small_step:
                converged, message = True, "step below tolerance"
                break
            mu *= nu * trial.max()
            nu *= 2.0
            if not np.isfinite(mu) or mu > 1e30:
                message = "damping diverged (no descent direction)"
                break
    Jx = J / xs[None, :]
    m = r.size
    d = (m - n) if dof is None else dof
    if d > 0 and covariance:
        cov, sigma = gauss_newton_covariance(Jx, r, d)
    else:
        cov, sigma = np.full((n, n), np.nan), (float(np.sqrt(np.sum(r**2) / d)) if d > 0 else np.nan)
    return LeastSquaresResult(
        x=u * xs, r=r, J=Jx, cov=cov, sigma=sigma, cost=cost, iterations=it, n_rows=rows, converged=converged, message=message, extra={"mu": mu}
    )


def iterated_ekf(
    fun,
    x0,
    *,
    x_scale=1.0,
    Sigma0=None,
    Q=None,
    W=None,
    step: float = 1e-6,
    max_iter: int = 200,
    xtol: float = 1e-9,
    dof=None,
    decrement_tol: float | None = None,
    cost_atol: float | None = None,
) -> LeastSquaresResult:
    """The iterated extended Kalman filter of eq. 4.2 on time-invariant data.

    ``Sigma_bar = Sigma + Q;  K = Sigma_bar H^T (H Sigma_bar H^T + W^-1)^-1;
    x <- x + K z;  Sigma <- (I - K H) Sigma_bar`` with ``z = -fun(x)`` (the
    residual is model minus measurement) and ``H`` its batched FD Jacobian.
    ``Q`` acts as a Levenberg-Marquardt-like damping (``Sigma_bar^-1`` is the
    damping of the equivalent normal equations); the fixed point is a
    stationary point of ``0.5 |W^1/2 r|^2``, the same as least squares.

    All matrices are in the *scaled* unknowns ``x / x_scale``; defaults:
    ``Sigma0 = 1e4 I`` (a diffuse prior), ``Q = 1e-2 I``, ``W = I`` (whitened
    residuals).  The update is computed in information form,
    ``(Sigma_bar^-1 + H^T W H)^-1``, which is exact and costs n x n solves.

    Returned covariance: re-using the same data at every iteration would count
    it once per iteration, so the recursion's ``Sigma`` (kept in
    ``extra["filter_cov"]``) is over-confident.  ``cov`` is the posterior of a
    single measurement update from the prior ``Sigma0`` at the converged
    linearization, with ``W`` rescaled by the residual-estimated noise:
    ``(Sigma0^-1 + H^T H / sigma^2)^-1`` -- with a diffuse prior this is the
    Gauss-Newton covariance.

    Stops when the scaled step is below ``xtol``, after two iterations that each
    lowered the cost by less than ``cost_atol``, or (``decrement_tol``, whitened
    residuals) when the undamped Gauss-Newton step would lower the cost by
    less than ``decrement_tol``: the filter's damping makes its last steps
    geometric, so a step test alone needs many iterations for digits that are
    statistically meaningless.
    """
    xs = np.broadcast_to(np.asarray(x_scale, dtype=float), np.shape(x0)).copy()
    f = _scaled(fun, xs)
    u = np.asarray(x0, dtype=float) / xs
    n = u.size
    S0 = 1e4 * np.eye(n) if Sigma0 is None else np.asarray(Sigma0, dtype=float)
    Qm = 1e-2 * np.eye(n) if Q is None else np.asarray(Q, dtype=float)
    Sigma = S0.copy()
    rows = 0
    converged, message = False, f"no convergence after {max_iter} iterations"
    r = None
    it = 0
    small_gain = 0
    while it < max_iter:
        r, H = fd_jacobian(f, u, step=step, r0=r)
        rows += n + (1 if it == 0 else 0)
        Wm = np.eye(r.size) if W is None else W
        HtW = H.T * np.diag(Wm)[None, :] if np.ndim(Wm) == 2 and np.allclose(Wm, np.diag(np.diag(Wm))) else H.T @ Wm
        if decrement_tol is not None:
            g = HtW @ r
            if 0.5 * float(g @ np.linalg.lstsq(HtW @ H, g, rcond=1e-12)[0]) <= decrement_tol:
                converged, message = True, "Gauss-Newton decrement below tolerance"
                break
        old_cost = 0.5 * float(r @ r)
        it += 1
        for shrink in range(10):
            # a step into a region where the model has no solution (non-finite
            # residuals) is retried with the predicted covariance reduced tenfold:
            # Q as the damping of eq. 4.2 (without this the next Jacobian was NaN and
            # LAPACK failed: rod bench, seed 1, double-03)
            scale = 0.1**shrink
            Sbar = scale * (Sigma + Qm)
            info = np.linalg.inv(Sbar) + HtW @ H
            S_new = np.linalg.inv(info)
            S_new = 0.5 * (S_new + S_new.T)
            du = -S_new @ (HtW @ r)
            r_new = _call(f, (u + du)[None, :])[0]
            rows += 1
            if np.all(np.isfinite(r_new)):
                break
        else:
            message = "the filter step leaves the region where the model has a solution"
            break
        Sigma, u, r = S_new, u + du, r_new
        gain = old_cost - 0.5 * float(r @ r)
        small_gain = small_gain + 1 if (cost_atol is not None and 0 <= gain < cost_atol) else 0
        if small_gain >= 2:
            converged, message = True, "cost reduction below absolute tolerance"
            break
        if np.linalg.norm(du) <= xtol * (xtol + np.linalg.norm(u)):
            converged, message = True, "step below tolerance"
            break
    r, H = fd_jacobian(f, u, step=step, r0=r)
    rows += n
    m = r.size
    d = (m - n) if dof is None else dof
    sigma = float(np.sqrt(np.sum(r**2) / d)) if d > 0 else np.nan
    Jx = H / xs[None, :]
    post = np.linalg.inv(np.linalg.inv(S0) + H.T @ H / max(sigma, 1e-300) ** 2)
    cov = post * xs[:, None] * xs[None, :]
    return LeastSquaresResult(
        x=u * xs,
        r=r,
        J=Jx,
        cov=cov,
        sigma=sigma,
        cost=0.5 * float(r @ r),
        iterations=it,
        n_rows=rows,
        converged=converged,
        message=message,
        extra={"filter_cov": Sigma * xs[:, None] * xs[None, :]},
    )
