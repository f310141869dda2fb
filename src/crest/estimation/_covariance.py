"""Covariance of a least-squares estimate: the Cramer-Rao bound at the solution, with priors.

All matrices here are in the units of the unknowns the Jacobian is taken in, and the
residuals are whitened (divided by their nominal noise level), so ``J^T J`` is the
information of the data when the nominal level is right; the residuals' own level ``s``
(``s^2 = sum r^2 / dof``) rescales the measurement rows when it is not.
"""

from __future__ import annotations

import numpy as np


def inverse_split(M):
    """:func:`inverse_psd` as ``(resolved part, unresolved part)``: the directions the data see, and
    those given ~1e300 variance (kept apart so that products with them do not overflow)."""
    d = np.sqrt(np.clip(np.diag(M), 1e-300, None))
    Ms = M / d[:, None] / d[None, :]
    w, V = np.linalg.eigh(Ms)
    ok = w > 1e-15 * max(w.max(), 1e-300)
    Vr, Vu = V[:, ok], V[:, ~ok]
    res = (Vr / w[ok]) @ Vr.T / d[:, None] / d[None, :]
    unres = (Vu / 1e-300) @ Vu.T / d[:, None] / d[None, :]
    return res, unres


def inverse_psd(M):
    """Inverse of a symmetric positive (semi)definite matrix; unresolvable directions get infinite variance.

    A pseudo-inverse would report *zero* variance along directions the data
    cannot see (e.g. a load pressed against the clamp), the opposite of the truth.
    """
    resolved, unresolved = inverse_split(M)
    return resolved + unresolved


def inverse_split_rows(R, rcond=1e-12):
    """:func:`inverse_split` of ``R^T R`` from the rows ``R`` (m, n) themselves, by an SVD.

    The eigenvalues of the normal matrix are only accurate to ~1e-16 of the largest; the singular
    values of ``R`` are, so a direction is unresolved here when its singular value is below
    ``rcond`` of the largest (an eigenvalue below ``rcond^2``), not when rounding says so.
    """
    d = np.sqrt(np.clip(np.sum(R * R, axis=0), 1e-300, None))
    _, sv, Vt = np.linalg.svd(R / d[None, :], full_matrices=False)
    ok = sv > rcond * max(sv.max(), 1e-300)
    Vr, Vu = Vt[ok].T, Vt[~ok].T
    res = (Vr / sv[ok] ** 2) @ Vr.T / d[:, None] / d[None, :]
    unres = (Vu / 1e-300) @ Vu.T / d[:, None] / d[None, :]
    return res, unres


def gauss_newton_covariance(J, r, dof=None, *, rcond=1e-12):
    """``(cov, sigma)``: ``sigma^2 (J^T J)^-1`` with ``sigma^2 = sum r^2 / dof``.

    ``dof`` defaults to ``m - n``.  ``J`` is (m, n) and ``r`` (m,), both whitened.
    A rank-deficient ``J^T J`` gives a pseudo-inverse (directions it cannot
    resolve come out with zero variance, so check the rank or pass a
    well-posed problem; :func:`posterior_covariance` gives them infinite variance
    instead); ``rcond`` is relative to the largest singular value.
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


def posterior_covariance(J, r, n_data=None, dof=None, prior_information=None):
    """``(cov, s)``: ``(J_d^T J_d / s^2 + J_p^T J_p + P)^-1`` at a least-squares solution.

    ``J`` (m, n), ``r`` (m,) whitened; the first ``n_data`` rows (default all) are
    measurements, scaled by their level ``s^2 = sum r^2 / dof`` over *all* rows (``dof``
    default ``m - n``: the expected chi^2 of a problem with priors); the rows after them are
    priors whose sigmas are known and enter as they are.  ``prior_information`` (n, n): an
    extra information matrix (e.g. a filter's ``Sigma_0^-1``).  Unresolvable directions get
    infinite variance (:func:`inverse_psd`).  NaN when ``dof <= 0`` or anything is non-finite.
    """
    J = np.asarray(J, dtype=float)
    r = np.asarray(r, dtype=float)
    m, n = J.shape
    k = m if n_data is None else int(n_data)
    d = (m - n) if dof is None else dof
    if d <= 0 or not (np.all(np.isfinite(J)) and np.all(np.isfinite(r))):
        return np.full((n, n), np.nan), np.nan
    s2 = max(float(r @ r) / d, 1e-300)
    info = J[:k].T @ J[:k] / s2 + J[k:].T @ J[k:]
    if prior_information is not None:
        info = info + prior_information
    return inverse_psd(info), float(np.sqrt(s2))



def smooth_noise_levels(r, R, B, lambdas=None, whitener=None):
    """``(s_w2, s_s2, loglik)``: white and smooth error variances of residuals ``r`` by restricted maximum likelihood.

    Error model of the data rows: ``e = w + B c``, ``w ~ N(0, s_w2 I)`` white and ``c ~ N(0, s_s2 I)``
    the coefficients of a smooth error (``B`` (m, nb), e.g.
    :meth:`~crest.estimation._rod_problem.RodShapeProblem.smooth_basis`), so
    ``Sigma = s_w2 I + s_s2 B B^T``.  The fit absorbs part of it: the residuals are ``r = R e``
    with ``R = I - H`` (``H`` the hat matrix of the linearized fit), ``r ~ N(0, R Sigma R^T)``,
    so the residuals see only the part of the smooth error the load model cannot explain and
    ``s_s2`` is inferred from that part (the absorbed part is taken to have the same variance
    per coefficient: an error shaped exactly like a load is invisible, its share an
    extrapolation).  The likelihood is that of ``r`` in the range of ``R R^T`` (REML: the fitted
    directions carry no information about the errors), with ``s_w2`` profiled out and
    ``lambda = s_s2 / s_w2`` maximized over a log grid refined once; ``lambda = 0`` (white
    residuals) is a candidate, so ``s_s2 = 0`` when the residuals show no smooth part.
    ``r`` may be a subset of the rows (n_obs,): then ``R`` is (n_obs, m), the rows of ``I - H``
    that give them.  ``lambdas``: the grid (default 33 values over 8 decades scaled to ``B``;
    empty: white only, ``lambda = 0``).  ``whitener``: :func:`residual_whitener` of ``R`` (the same
    for every basis ``B`` of one fit: computed once).  Units: those of ``r`` squared
    (whitened residuals: per ``sigma_ref^2``); ``loglik`` up to a constant that depends on ``R``
    only (comparable between bases ``B`` for the same fit).
    """
    T = residual_whitener(R) if whitener is None else whitener
    zr = T.T @ r
    U, sv, _ = np.linalg.svd(T.T @ (R @ B), full_matrices=False)
    mu = sv**2  # the nonzero eigenvalues of C C^T; the other directions have mu = 0
    zt2 = (U.T @ zr) ** 2
    rest = max(float(zr @ zr) - float(np.sum(zt2)), 0.0)
    n = zr.size

    def profile(lam):
        d = 1.0 + lam * mu
        s_w2 = (float(np.sum(zt2 / d)) + rest) / n
        return -0.5 * (n * np.log(max(s_w2, 1e-300)) + float(np.sum(np.log(d)))), s_w2

    best = (profile(0.0)[0], 0.0)
    scale = 1.0 / max(float(mu.max()) if mu.size else 0.0, 1e-300)
    grid = scale * np.logspace(-3, 5, 33) if lambdas is None else np.asarray(lambdas, float)
    for lam in grid:
        best = max(best, (profile(lam)[0], lam))
    if best[1] > 0:
        for lam in best[1] * np.logspace(-0.25, 0.25, 11):
            best = max(best, (profile(lam)[0], lam))
    ll, lam = best
    s_w2 = profile(lam)[1]
    return s_w2, lam * s_w2, ll


def residual_whitener(R):
    """``T`` (n_obs, p): ``T^T R R^T T = I`` on the range of ``R R^T`` (p its rank), for
    :func:`smooth_noise_levels` (``T^T r`` are the residuals' independent components under white errors)."""
    w0, U0 = np.linalg.eigh(R @ R.T)
    ok = w0 > 1e-9 * max(w0.max(), 1e-300)
    return U0[:, ok] / np.sqrt(w0[ok])
