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



class ResidualWhitener:
    """The row space of a residual map ``R`` (n_obs, m), for :func:`smooth_noise_levels`.

    ``R = alpha (I - Q Q^T) + left diag(sv) right^T`` with ``left``, ``right`` (n_obs / m, p)
    orthonormal: either ``R`` itself by an SVD (``alpha = 0``, :func:`residual_whitener`) or a
    square ``R`` that is the identity but on a few directions (``alpha = 1``, ``Q`` (m, q)
    orthonormal, ``left``, ``right`` in its span; :func:`low_rank_whitener`), e.g. ``I - H`` for
    the hat matrix ``H`` of a fit with few unknowns: then nothing here is larger than (m, q).
    Directions of singular value at most ``sqrt(1e-9)`` of the largest are left out (the rank
    threshold of the eigenvalues of ``R R^T`` at ``1e-9``).  :meth:`solve` gives ``R^+ r`` (its
    norm is that of the whitened components ``T^T r``, ``T^T R R^T T = I``), :meth:`project`
    ``R^+ R B`` (the projection on the row space: the singular values and left vectors of
    ``T^T R B`` are those of it, rotated), ``rank`` the number of directions kept and ``frob2``
    ``sum R_ij^2``.
    """

    def __init__(self, left, sv, right, Q=None):
        self.Q = Q
        m_free = 0 if Q is None else Q.shape[0] - Q.shape[1]  # singular value 1 on the complement of Q
        self.frob2 = float(m_free + np.sum(sv**2))
        top = max(float(sv.max()) ** 2 if sv.size else 0.0, 1.0 if m_free else 0.0, 1e-300)
        ok = sv**2 > 1e-9 * top
        self.left, self.sv, self.right = left[:, ok], sv[ok], right[:, ok]
        self.rank = m_free + int(np.count_nonzero(ok))

    def solve(self, r):
        """``R^+ r`` (m,) for ``r`` (n_obs,): the minimum-norm ``x`` with ``R x = r`` on the kept directions."""
        x = self.right @ ((self.left.T @ r) / self.sv)
        return x if self.Q is None else x + r - self.Q @ (self.Q.T @ r)

    def project(self, B):
        """``R^+ R B`` (m, nb): ``B`` (m, nb) projected on the row space kept."""
        x = self.right @ (self.right.T @ B)
        return x if self.Q is None else x + B - self.Q @ (self.Q.T @ B)


def residual_whitener(R):
    """:class:`ResidualWhitener` of a residual map ``R`` (n_obs, m) given as a matrix (an SVD of it)."""
    U, sv, Vt = np.linalg.svd(np.asarray(R, float), full_matrices=False)
    return ResidualWhitener(U, sv, Vt.T)


def low_rank_whitener(Q, S):
    """:class:`ResidualWhitener` of ``R = I - Q (I - S) Q^T`` (m, m): ``Q`` (m, q) orthonormal, ``S`` (q, q),
    ``R`` the identity on the complement of ``Q`` (costs an SVD of ``S``, nothing of size m^2)."""
    a, sv, bt = np.linalg.svd(S)
    return ResidualWhitener(Q @ a, sv, Q @ bt.T, Q)


def _profile(lams, mu, zt2, rest, n, prior=None):
    """``(loglik, s_w2)`` (K, G) of the profiled likelihood at ``lambda = lams`` (K, G) for K spectra ``mu``,
    ``zt2`` (K, w) (zero-padded: ``mu = 0`` adds nothing), ``rest`` (K,) (see :func:`smooth_noise_levels`);
    ``prior`` ``(amp (K,), scale)``: plus the log of a half-Cauchy prior of scale ``scale`` on the smooth
    error's amplitude relative to the white level, ``rho = sqrt(lambda amp)`` (:func:`smooth_levels`)."""
    d = 1.0 + lams[:, :, None] * mu[:, None, :]
    s_w2 = (np.sum(zt2[:, None, :] / d, axis=2) + rest[:, None]) / n
    ll = -0.5 * (n * np.log(np.maximum(s_w2, 1e-300)) + np.sum(np.log(d), axis=2))
    if prior is not None:
        amp, scale = prior
        ll = ll - np.log1p(lams * np.asarray(amp, float)[:, None] / scale**2)
    return ll, s_w2


def _best(best, lams, ll, s_w2):
    """``(loglik, lambda, s_w2)``: the largest ``(loglik, lambda)`` among ``best`` and ``(ll, lams)`` (G,)
    (ties: the larger lambda; NaN never) and the white level there."""
    ok = ~np.isnan(ll)
    if ok.any():
        for i in np.flatnonzero(ll == ll[ok].max()):
            best = max(best, (float(ll[i]), float(lams[i]), float(s_w2[i])))
    return best


#: the lambda grid of :func:`smooth_noise_levels` (times 1 / max mu) and its refinement around the best
_GRID, _REFINE = np.logspace(-3, 5, 33), np.logspace(-0.25, 0.25, 11)


def smooth_levels(spectra, zz, n, lambdas, prior=None):
    """``[(s_w2, s_s2, loglik)]`` for each ``(mu, zt2)`` of ``spectra``: the spectrum ``mu`` of ``C C^T`` and
    the whitened residuals' squared components ``zt2`` along its vectors; ``zz`` their squared norm and
    ``n`` their number (:func:`smooth_noise_levels`; the likelihoods of all spectra at once).
    The spectra come from :func:`nested_smooth_spectra`; without ``prior`` the REML maximum.

    ``prior`` ``(amp (K,), scale)``: the maximum a posteriori instead, with a half-Cauchy prior of scale
    ``scale`` on ``rho = sqrt(lambda amp)`` (``amp`` per spectrum: ``rho`` the smooth error's RMS over the
    white level's, :func:`~crest.estimation._estimate._smooth_part`), and ``loglik`` the log posterior
    (up to the same constant; ``lambda = 0`` has the prior's log density 0)."""
    mu, zt2 = np.zeros((2, len(spectra), max(len(m) for m, _ in spectra)))
    for i, (m, z) in enumerate(spectra):
        mu[i, : len(m)], zt2[i, : len(z)] = m, z
    rest = np.maximum(zz - np.sum(zt2, axis=1), 0.0)
    if lambdas is None:
        scale = 1.0 / np.maximum(np.max(mu, axis=1, initial=0.0), 1e-300)
        grid = scale[:, None] * _GRID[None, :]
    else:
        grid = np.broadcast_to(np.asarray(lambdas, float), (len(spectra), len(lambdas)))
    # lambda = 0 first: white residuals
    lams = np.concatenate([np.zeros((len(spectra), 1)), grid], axis=1)
    best = [_best((-np.inf, -np.inf, np.nan), *args) for args in zip(lams, *_profile(lams, mu, zt2, rest, n, prior))]
    lams = np.array([b[1] for b in best])[:, None] * _REFINE[None, :]
    refined = _profile(lams, mu, zt2, rest, n, prior)
    best = [_best(b, *args) if b[1] > 0 else b for b, *args in zip(best, lams, *refined)]
    return [(s_w2, lam * s_w2, ll) for ll, lam, s_w2 in best]


def white_loglik(r, whitener):
    """The log-likelihood of :func:`smooth_noise_levels` at ``lambda = 0`` (white residuals; the same for every
    basis): ``-n/2 log(|z|^2 / n)``, ``z`` the ``n`` whitened components of ``r``."""
    zz = float(np.sum(whitener.solve(r) ** 2))
    return -0.5 * whitener.rank * np.log(max(zz / whitener.rank, 1e-300))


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
    empty: white only, ``lambda = 0``).  ``whitener``: :func:`residual_whitener` of ``R`` or
    :func:`low_rank_whitener` (the same for every basis ``B`` of one fit: computed once; ``R`` is
    then not used).  Units: those of ``r`` squared (whitened residuals: per ``sigma_ref^2``);
    ``loglik`` up to a constant that depends on ``R`` only (comparable between bases ``B`` for
    the same fit).  :func:`nested_smooth_noise_levels`: the same for several leading column
    blocks of one ``B`` at once.

    With ``T^T R R^T T = I`` on the range of ``R R^T``, the whitened residuals ``z = T^T r`` have
    the covariance ``s_w2 (I + lambda C C^T)``, ``C = T^T R B``; ``T^T R`` has orthonormal rows
    spanning the row space of ``R``, so ``|z| = |R^+ r|``, ``C`` has the singular values of
    ``R^+ R B`` and ``U^T z`` is ``U'^T R^+ r`` with ``U'`` the left vectors of ``R^+ R B``:
    all from (m, nb) matrices.
    """
    return nested_smooth_noise_levels(r, R, B, (np.shape(B)[1],), lambdas, whitener)[0]


def nested_smooth_noise_levels(r, R, B, sizes, lambdas=None, whitener=None):
    """:func:`smooth_noise_levels` of the bases ``B[:, :c]`` for ``c`` in ``sizes``, as a list.

    ``R^+ R B = Z Rz`` (thin QR) once, so ``R^+ R B[:, :c] = Z[:, :c] Rz[:c, :c]`` and each basis
    costs an SVD of ``Rz[:c, :c]`` (c, c) (the order of a basis' columns does not matter).
    """
    return smooth_levels(*nested_smooth_spectra(r, R, B, sizes, whitener), lambdas)


def nested_smooth_spectra(r, R, B, sizes, whitener=None):
    """``(spectra, zz, n)`` of :func:`nested_smooth_noise_levels` for :func:`smooth_levels`: per size ``c`` the spectrum
    ``mu`` of ``C C^T`` and the whitened residuals' squared components along its vectors, their squared norm
    and number (one whitening and one QR for every size; :func:`smooth_levels` then with or without a prior)."""
    W = residual_whitener(R) if whitener is None else whitener
    rho = W.solve(r)
    zz = float(rho @ rho)
    Z, Rz = np.linalg.qr(W.project(B))
    zc = Z.T @ rho
    spectra = []
    for c in sizes:
        U, sv, _ = np.linalg.svd(Rz[: min(c, Rz.shape[0]), :c], full_matrices=False)
        # mu: the nonzero eigenvalues of C C^T; the other directions have mu = 0
        spectra.append((sv**2, (U.T @ zc[: U.shape[0]]) ** 2))
    return spectra, zz, W.rank
