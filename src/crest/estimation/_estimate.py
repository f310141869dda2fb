"""Estimate the loads on a cantilevered rod from its measured centreline.

:func:`fit_rod` runs one parameterization with one K; :func:`estimate_rod`
adds the choice of K (``n_loads="auto"``).  Everything is SI; the pipeline
converts at the file boundary.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from itertools import permutations

import numpy as np

from ..mechanics import DEFAULT_STEPS, Rod
from ._init import AngleData, fourier_start, point_load_starts
from ._rod_problem import DECREMENT_TOL, DiracModel, FourierModel, GaussianModel, RodShapeProblem
from ._covariance import inverse_psd, inverse_split, inverse_split_rows, low_rank_whitener, smooth_levels, nested_smooth_spectra, white_loglik
from ._selection import bic, select_by_bic, undetermined_loads
from ._solvers import SOLVERS, solve, solve_from_starts
from ._threads import one_blas_thread

METHODS = ("fourier", "dirac", "gaussian")
#: RK4 steps between load knots for point/Gaussian loads and over the whole rod for
#: Fourier (no knots); see benchmarks/bench_estimate.py for the convergence study.
STEPS = {"dirac": DEFAULT_STEPS, "gaussian": DEFAULT_STEPS, "fourier": 80}
#: Gaussian widths [m]: narrow enough for a peg contact, wide enough to be resolved by the grid
GAUSSIAN_WIDTHS = (0.25e-3, 0.05)
#: Fourier prior: coefficients ~ N(0, tau^2), tau = FOURIER_PRIOR * EI / L^3 [N/m]
FOURIER_PRIOR = 1.0


@dataclass
class LoadRow:
    """One estimated load: location ``s`` [m], ``magnitude`` [N], ``F`` (3,) base-frame force [N], 1-sigma stds."""

    s: float
    magnitude: float
    F: np.ndarray
    s_std: float
    magnitude_std: float


@dataclass
class RodFit:
    """Result of fitting one parameterization with K loads to one shape."""

    method: str
    solver: str
    K: int
    problem: RodShapeProblem
    x: np.ndarray  # free unknowns
    rms: float  # RMS distance of the points to the model curve [m]
    sigma: float  # noise level estimated from the residuals [m]
    n0: np.ndarray  # (3,) base force, base frame [N]
    m0: np.ndarray  # (3,) base moment [N m]
    resultant_std: float  # 1-sigma of |n0| [N]
    loads: list  # LoadRow, in report order
    cov_phys: np.ndarray  # covariance of the free physical parameters
    iterations: int
    solver_converged: bool
    message: str
    bic: float
    converged: bool = False
    extra: dict = field(default_factory=dict)
    #: the data determine the reported loads (:func:`undetermined_reason`); False makes ``converged`` False
    determined: bool = True
    reason: str = ""

    def curve(self, s):
        """Fitted centreline at ``s`` (M,) [m] in the base frame, (M, 3) [m]."""
        return self.problem.model_curve(self.x, s)

    def distribution(self, s):
        """Fourier/Gaussian: ``(M, 3)`` force per length [N/m] in the base frame at ``s``."""
        P = self.problem
        F = P.full(self.x)[0]
        ev = P.evaluate(self.x[None, :])
        sol, inv = ev.solution
        s = np.asarray(s, dtype=float)
        fl = P.load.distributed(F[None, : P.n_gamma], s[None, :])[0]
        # orientation along the rod: the reversed solution's R at L - s, flipped back
        s_rev = sol.s[inv[0]]
        R = sol.R[inv[0]]
        idx = np.clip(np.searchsorted(s_rev, P.rod.L - s), 0, len(s_rev) - 1)
        Rf = R[idx] * np.array([1.0, -1.0, -1.0])[None, None, :]
        return np.einsum("ij,mjk,mk->mi", ev.R_T[0], Rf, fl)


def noise_from_data(q, s, window=9):
    """Model-free estimate [m] of the per-point noise normal to the shape, per normal component.

    Fits a cubic in ``s`` to each coordinate over sliding windows of ``window``
    points and takes the centre residuals, corrected for the fit's leverage.
    Curvature varies slowly over ~16 mm of a rod, so the cubic's bias is far
    below the noise.  Planar (x-z) data: the signed in-plane normal residual;
    3-D data: the residual's part normal to the local chord, RMS per normal
    component (two of them).
    """
    q = np.asarray(q, dtype=float)
    s = np.asarray(s, dtype=float)
    n = len(s)
    h = window // 2
    if n < window + 2:
        return np.nan
    planar = bool(np.all(np.abs(q[:, 1]) <= 1e-9))
    c = np.arange(h, n - h)
    win = c[:, None] + np.arange(-h, h + 1)[None, :]  # (W, window) indices of each window
    t = s[win] - s[c][:, None]
    V = (t / (t[:, -1] - t[:, 0])[:, None])[:, :, None] ** np.arange(3, -1, -1)  # np.vander per window
    Ph = np.einsum("wk,wkj->wj", V[:, h], np.linalg.pinv(V))  # the centre row of each hat matrix
    lev = Ph[:, h]
    e = q[c] - np.einsum("wj,wjd->wd", Ph, q[win])
    d = q[c + 1] - q[c - 1]
    if planar:
        nu = np.stack([d[:, 2], -d[:, 0]], axis=1) / np.hypot(d[:, 0], d[:, 2])[:, None]
        res = (e[:, 0] * nu[:, 0] + e[:, 2] * nu[:, 1]) / np.sqrt(1.0 - lev)
    else:
        tng = d / np.linalg.norm(d, axis=1)[:, None]
        en = e - np.sum(e * tng, axis=1)[:, None] * tng
        res = np.linalg.norm(en, axis=1) / np.sqrt(2.0 * (1.0 - lev))
    return float(np.sqrt(np.mean(np.square(res))))


#: prior roll-off: tau_k = tau_0 / (1 + (k / FOURIER_K0) ** FOURIER_P)
FOURIER_K0 = 1e9
FOURIER_P = 4.0


def fourier_prior_tau(model, EI, L):
    """Prior standard deviation [N/m] of every Fourier coefficient (length ``n_params``)."""
    N = model.N
    k = np.concatenate([np.arange(N + 1), np.arange(N + 1), np.arange(1, N + 1), np.arange(1, N + 1)])
    return FOURIER_PRIOR * EI / L**3 / (1.0 + (k / FOURIER_K0) ** FOURIER_P)


#: weight of the L1 norm of the distribution, in chi^2 units per newton (0: Gaussian prior only)
FOURIER_L1 = 32.0
FOURIER_IRLS = 6
#: each reweighting but the last stops when the Gauss-Newton decrement is below this (chi^2 / 2
#: units: the weights move on anyway), warm-started with the previous solve's damping
FOURIER_IRLS_DECREMENT = 0.05


def _fourier_basis(P, s):
    """Fourier shape functions of the free coefficients at ``s`` (M,): ``(Phi_x, Phi_y)``, each (M, n_free_gamma).

    ``Phi_x @ g`` is the distribution's local-x component, ``Phi_y @ g`` its local-y one
    (zero columns for the other component's coefficients; planar fits have no y ones).
    """
    N, L = P.model.N, P.rod.L
    k = np.arange(1, N + 1)
    fx = np.zeros((P.n_gamma, s.size))
    fx[0] = 1.0
    fx[1 : N + 1] = np.sin(np.pi / L * k[:, None] * s)
    fx[2 * N + 2 : 3 * N + 2] = np.cos(np.pi / L * k[:, None] * s)
    fy = np.zeros_like(fx)
    fy[N + 1] = 1.0
    fy[N + 2 : 2 * N + 2] = fx[1 : N + 1]
    fy[3 * N + 2 :] = fx[2 * N + 2 : 3 * N + 2]
    sel = P.free[: P.n_gamma]
    return fx[sel].T, fy[sel].T


def _fourier_l1(P, x0, dof, max_iter, noise=None):
    """Iteratively reweighted least squares for ``lambda int |f| ds`` on the distribution.

    A point contact is sparse along the rod; an L1 norm keeps the 21-term series
    from spreading it into side lobes (which a Gaussian prior does).  Each
    reweighting is a warm-started LM solve; the last weights stay as the
    problem's regularization rows (so the covariance includes them).  ``|f|`` is the
    norm of the local (x, y) force per length (a group L1 in 3-D).  The weight
    ``lambda`` = :data:`FOURIER_L1` per newton is in units of the *data's own* noise
    chi^2: the rows are scaled by ``noise / sigma_ref`` (``noise`` the model-free
    estimate, :func:`noise_from_data`), so the balance of data and regularization does
    not change with the noise level (issue 15: with a fixed weight in ``sigma_ref``
    units, 0.1 mm of noise made it 25x weaker and the fit put newtons into noise lobes).
    Below ``sigma_ref`` the scale stays 1 (the fixed weight of before): there the residual is
    the series' own misfit of a point contact, not noise (200 mm bench, 4 um of noise: the fit's
    RMS 6 um, a point load's 1.7 um), and a weight scaled down with the noise let that misfit
    split the lobe (0.24 N at 154 mm for 0.32 N at 167 mm).
    """
    L = P.rod.L
    s = np.linspace(0.0, L, 201)
    ds = np.full(s.size, s[1] - s[0])
    ds[[0, -1]] /= 2
    Phx, Phy = _fourier_basis(P, s)
    gsel = np.flatnonzero(P.free[: P.n_gamma])
    x = x0.copy()
    tau = fourier_prior_tau(P.model, P.rod.EI, L)[gsel]
    scale = 1.0 if noise is None or not np.isfinite(noise) or noise <= 0 else max(noise / P.sigma_ref, 1.0)
    mu = None
    for it in range(FOURIER_IRLS):
        g = P.full(x)[0, gsel]
        f = np.hypot(Phx @ g, Phy @ g)
        eps = max(1e-2 * np.max(f), P.rod.EI / L**3 * 0.1)
        w = FOURIER_L1 / np.maximum(f, eps)
        rows = [np.sqrt(w * ds)[:, None] * Phx]
        if not P.planar:
            rows.append(np.sqrt(w * ds)[:, None] * Phy)
        M = np.concatenate(rows + [np.diag(1.0 / (100 * tau))])  # a weak ridge keeps the normal equations regular
        P.set_prior_matrix(scale * M)
        last = it == FOURIER_IRLS - 1
        res = solve(P, x, "lm", max_iter=max_iter, dof=dof, decrement_tol=DECREMENT_TOL if last else FOURIER_IRLS_DECREMENT, mu0=mu)
        x, mu = res.x, res.extra.get("mu")
    return x


def _model_for(method, L, K, n_terms):
    if method == "dirac":
        return DiracModel(L, K)
    if method == "gaussian":
        return GaussianModel(L, K, *GAUSSIAN_WIDTHS)
    if method == "fourier":
        return FourierModel(L, n_terms)
    raise ValueError(f"unknown method {method!r} (choose {', '.join(METHODS)})")


def _starts(problem: RodShapeProblem, method, K, data: AngleData, n_starts):
    """Free-unknown start vectors from the linear angle fit."""
    P = problem
    L = P.rod.L
    out = []
    base = np.zeros(P.n_full)
    if method == "fourier":
        tau = P.prior_tau[0] if P.prior_tau is not None else np.inf
        ax, bx, th0 = fourier_start(data, L, P.model.N, ridge=(1e-2 / tau) ** 2)
        N = P.model.N
        g = np.zeros(P.n_gamma)
        g[: N + 1] = ax
        g[2 * N + 2 : 3 * N + 2] = bx
        full = base.copy()
        full[: P.n_gamma] = g
        full[P.n_gamma + 4] = th0
        return [P.free_part(full)[0]]
    if K == 0:
        return [P.free_part(base)[0]]
    for mu, a, th0, _ in point_load_starts(data, L, K, n_starts=n_starts):
        mu = np.clip(mu, 0.0, L * (1 - 1e-6))  # the sine bound is flat at L: start just inside
        if method == "dirac":
            phys = np.concatenate([a, np.zeros(K), mu])
        else:
            phys = np.concatenate([a, np.zeros(K), mu, np.full(K, 2 * GAUSSIAN_WIDTHS[0])])
        full = base.copy()
        full[: P.n_gamma] = P.model.from_phys(phys[None, :])[0]
        full[P.n_gamma + 4] = th0
        out.append(P.free_part(full)[0])
    return out


# every data row with its own error level (leverage-corrected sandwich, :func:`sandwich_covariance`),
# the residual noise level from the interior points; False: the model covariance of before (all
# rows one noise level, times the correlation inflation), kept for the benchmark's before/after
SANDWICH = True


def _uncertainty(P: RodShapeProblem, x, details=None, smooth_from=None):
    """Covariance in physical coordinates by one batched FD, and d n0 / d phys.

    ``cov = (J_d^T J_d / s^2 + J_p^T J_p)^-1`` with ``J_d`` the data rows,
    ``J_p`` the prior rows (if any) and ``s`` the residual noise level (in
    units of ``sigma_ref``) over the effective degrees of freedom
    ``m - tr(hat)``; without a prior this is ``s^2 (J^T J)^-1``, the
    Gauss-Newton covariance.  With :data:`SANDWICH` and no prior, ``s`` is the interior
    points' level (residuals and degrees of freedom of the interior rows) and
    the reported covariance is the leverage-corrected sandwich of
    :func:`sandwich_covariance` (each row's own error level, the interior's
    inflated for correlation along the rod); without, ``cov`` times the
    correlation inflation.
    Returns ``(cov, dn0, phys, idx, J, sigma [m], inflation)``.
    """
    F = P.full(x)[0]
    Ph = P.phys_full(F)[0]
    h = P.phys_steps(Ph)
    idx = np.flatnonzero(P.free)
    rows = np.repeat(Ph[None, :], len(idx) + 1, axis=0)
    rows[1 + np.arange(len(idx)), idx] += h[idx]
    X = P.free_part(P.full_from_phys(rows))
    ev = P.evaluate(X)
    J = (ev.r[1:] - ev.r[0]).T / h[idx]
    dn0 = (ev.n0[1:] - ev.n0[0]).T / h[idx]  # (3, n)
    md = P.m_data
    Jd, Jp = J[:md], J[md:]
    n_int = P.interior.shape[0] * (1 if P.planar else 3)  # interior rows; then the base and tip anchors
    A = Jd.T @ Jd
    Pp = Jp.T @ Jp
    # the sandwich for the unregularized fits (dirac, gaussian); the Fourier fit (a prior) keeps
    # the model covariance, to which its load-model discrepancy term was calibrated (with the
    # sandwich its location coverage fell from 70 % to 60-63 % on the rod bench, seeds 0 and 1)
    sandwich = SANDWICH and len(Jp) == 0
    if sandwich:
        # the noise level from the interior points alone (the anchors get their own, below)
        rss = float(np.sum(ev.r[0, :n_int] ** 2))
        A_s = Jd[:n_int].T @ Jd[:n_int]
        m_s = P.m_eff - (md - n_int)
    else:
        rss, A_s, m_s = float(np.sum(ev.r[0, :md] ** 2)), A, P.m_eff
    n_eff = float(len(idx))
    # unknowns at an active bound (a Gaussian as narrow as allowed: the data say
    # "a point", and the width cannot go below zero) are held fixed in the
    # covariance, the usual convention of bounded least squares
    active = P.model.active_bounds(Ph[: P.n_gamma]) if hasattr(P.model, "active_bounds") else np.zeros(P.n_gamma, bool)
    keep = ~np.concatenate([active, np.zeros(P.n_full - P.n_gamma, bool)])[idx]
    unresolved = getattr(P.model, "unresolved", None)
    for it in range(3 if len(Jp) else 2 if unresolved else 1):
        s2 = rss / max(m_s - n_eff, 1.0)
        cov = np.zeros((len(idx), len(idx)))
        if len(Jp):
            # a prior: from the stacked square-root rows (the normal matrix squares their condition,
            # and at a few um of noise A / s^2 outgrew the prior until its eigenvalues were rounding)
            res_part, unres_part = inverse_split_rows(np.concatenate([Jd / np.sqrt(s2), Jp])[:, keep])
        else:
            res_part, unres_part = inverse_split((A / s2 + Pp)[np.ix_(keep, keep)])
        cov[np.ix_(keep, keep)] = res_part + unres_part
        # the effective number of parameters from the resolved part alone: a direction given
        # ~1e300 variance is one the data do not see (A v ~ 0), but rounding in A v times 1e300
        # made the trace any sign and size (a Fourier fit on 4 um data: n_eff ~ -1e283, s -> 5e-147 m)
        c_res = np.zeros_like(cov)
        c_res[np.ix_(keep, keep)] = res_part
        n_eff = float(np.clip(np.trace(A_s @ c_res) / s2, 0.0, len(idx)))
        if unresolved is not None and it == 0:
            # a width not significantly above zero: the data see a point load; hold it
            sd = np.full(P.n_full, np.inf)
            sd[idx] = np.sqrt(np.clip(np.diag(cov), 0, None))
            keep &= ~np.concatenate([unresolved(Ph[: P.n_gamma], sd[: P.n_gamma]), np.zeros(P.n_full - P.n_gamma, bool)])[idx]
    k = np.ix_(keep, keep)
    if sandwich and len(SMOOTH_MODES):
        smooth = _smooth_part(P, Jd[:, keep], ev.r[0, :md], n_int, c_res[k], s2)
    elif smooth_from is not None:
        # a prior (Fourier): the smooth part from another fit to the same data (the series' own misfit
        # of a point contact is smooth and would be taken for a smooth error), the white level its own
        smooth = dict(B=P.smooth_basis(smooth_from["n_modes"], smooth_from["slope"]), s_s2=smooth_from["s_s2"], white=1.0) if "n_modes" in smooth_from else None
    else:
        smooth = None
    infl = correlation_inflation(ev.r[0, :n_int] if smooth is None or "r_white" not in smooth else smooth["r_white"])
    if details is not None:
        details.update(smooth or {})
    if sandwich:
        cs = np.zeros_like(cov)
        cs[k] = sandwich_covariance(Jd[:, keep], ev.r[0, :md], n_int, (A / s2 + Pp)[k], Pp[k], s2, infl, smooth=smooth)
        cov = cs
    else:
        if details is not None:
            # the regularized estimator's sampling covariance (no prior term): how the data's errors,
            # white and smooth, move the coefficients
            G = Jd[:, keep] @ c_res[k]
            cn = np.zeros_like(cov)
            # the white level: the other fit's (the series' misfit is no noise), else this fit's
            w2 = s2 * infl if smooth_from is None else smooth_from["white_level"] / P.sigma_ref**2
            cn[k] = G.T @ G * (w2 / s2**2)
            if smooth is not None and FOURIER_STAT_SMOOTH:
                GB = G.T @ smooth["B"]
                cn[k] += GB @ GB.T * (smooth["s_s2"] / s2**2)
            details["cov_noise"] = cn
        cov = cov * infl
    return cov, dn0, Ph[idx], idx, J, float(np.sqrt(s2)) * P.sigma_ref, infl


#: smooth errors along the rod in the sigmas (issue 15): cosine modes 0..k of every coordinate
#: (:meth:`RodShapeProblem.smooth_basis`), k among these by the residuals' likelihood, their
#: variance from the residuals (:func:`~crest.estimation._covariance.smooth_noise_levels`);
#: empty: white residuals only
SMOOTH_MODES = (3, 4, 6, 8, 12)
#: ... used when it raises the residuals' log-likelihood over white residuals by SMOOTH_LR / 2
SMOOTH_LR = 3.84
#: ... and the spectrum's slope: mode k's variance falls as (1 + k)^-slope, slope among these
SMOOTH_SLOPES = (0.0,)
#: ... and its level: None, the REML maximum (version 8); a number c, the maximum a posteriori with a
#: half-Cauchy prior of scale c on the smooth error's RMS over the white level's (the mode count too)
SMOOTH_PRIOR = 10.0


def _interior_whitener(Jd, r, n_int, cov_res, s2):
    """``(ri, T)``: the interior residuals less the anchors' part (n_int,) and the
    :func:`~crest.estimation._covariance.low_rank_whitener` of the map ``Ri`` (n_int, n_int) from the
    interior errors to them, for :func:`_smooth_part` (arguments as there).

    The hat matrix's interior rows are ``H = X G [X^T, Y^T]``, ``X`` the interior rows of ``Jd``,
    ``Y`` the anchors', ``G = cov_res / s2``; the anchors' part is spanned by ``Na``, the left
    singular vectors of ``R[:, n_int:] = -X G Y^T`` (n_int, n_anchor rows).  ``Ri = (I - Na Na^T)
    (I - X G X^T)`` is the identity but on the span of ``[X, Na]`` (n + n_anchor columns, ``Q`` by a
    thin QR), ``Ri = I - Q (I - S) Q^T`` with ``S = Q^T Ri Q``: nothing here is larger than
    (n_int, n + n_anchor).  (``Na`` lies in the span of ``X``; it is taken as it comes, not projected
    on it: its direction of least singular value, ~1e-7 of the largest on the bench, is only known
    to ~1e-9, and so the results are those of the dense ``Ri`` to that.)
    """
    X, Y = Jd[:n_int], Jd[n_int:]
    XC = X @ cov_res
    # the anchors' errors are their own (an extraction 25-55 um off on the bench, docs/estimate.md):
    # the interior residuals' part they explain is left out (it is smooth: the curve bends to them)
    Na = np.linalg.svd(-(XC @ Y.T / s2), full_matrices=False)[0]
    ri = r[:n_int] - Na @ (Na.T @ r[:n_int])
    Q = np.linalg.qr(np.hstack([X, Na]))[0]
    QNa = Q.T @ Na
    PaX = X - Na @ (Na.T @ X)  # (I - Na Na^T) X
    S = np.eye(Q.shape[1]) - QNa @ QNa.T - (Q.T @ PaX) @ ((XC.T @ Q) / s2)
    return ri, low_rank_whitener(Q, S)


def _smooth_bases(P, slope):
    """``(by_mode, bases)``: ``P.smooth_basis(max(SMOOTH_MODES), slope)`` (m_data, nc (K + 1)) with its
    columns mode-major (the bases of modes 0..k are its leading nc (k + 1) columns, for
    :func:`~crest.estimation._covariance.nested_smooth_noise_levels`) and the bases of
    ``SMOOTH_MODES``, columns of it as :meth:`RodShapeProblem.smooth_basis` gives them
    (column (coordinate, k), coordinate-major): one basis computed, not one per candidate."""
    K = max(SMOOTH_MODES)
    B_all = P.smooth_basis(K, slope)
    cols = np.arange(B_all.shape[1]).reshape(-1, K + 1)  # (coordinate, k)
    return B_all[:, cols.T.ravel()], [B_all[:, cols[:, : k + 1].ravel()] for k in SMOOTH_MODES]


def _smooth_part(P, Jd, r, n_int, cov_res, s2):
    """The smooth error's share of the data rows' errors (:func:`~crest.estimation._covariance.smooth_noise_levels`), or None.

    ``Jd`` (m_data, n) whitened Jacobian, ``r`` (m_data,) residuals, ``n_int`` interior rows,
    ``cov_res`` (n, n) the resolved covariance at level ``s2`` (the hat matrix is
    ``Jd cov_res Jd^T / s2``).  The variances come from the interior rows alone (the anchors
    have their own errors).  A smooth part is used when the likelihood's maximum over the bases beats
    white residuals by ``SMOOTH_LR / 2``; its level and mode count are then the REML maximum (``SMOOTH_PRIOR``
    None, version 8) or the posterior's maximum with a half-Cauchy prior of scale ``SMOOTH_PRIOR`` on
    ``rho = sigma_smooth / white level`` (version 9: a likelihood flat over decades of the level, one
    lump along a direction the fit absorbs to 5e-5 of its variance, no longer extrapolates it 100x into
    the load's directions; tests/estimation/test_smooth_prior.py).  Returns a dict: ``B`` (m_data, nb) the basis, ``s_s2`` [m^2] its
    coefficients' variance and ``s_w2`` the white level (whitened units), ``white`` the white
    share of the interior residuals' sum of squares, ``r_white`` the interior residuals less
    their smooth part (for the correlation inflation), ``sigma_smooth`` [m] the smooth error's
    RMS per coordinate.
    """
    ri, T = _interior_whitener(Jd, r, n_int, cov_res, s2)
    fits = {}
    for slope in SMOOTH_SLOPES:
        by_mode, bases = _smooth_bases(P, slope)
        spectra = nested_smooth_spectra(ri, None, by_mode[:n_int], [B_k.shape[1] for B_k in bases], whitener=T)
        levels = smooth_levels(*spectra, None)
        if SMOOTH_PRIOR is None:
            chosen = levels
        else:
            # rho^2 = lambda amp: the smooth error's mean square per coordinate (sigma_smooth^2, below) over
            # the white level's (s_w2 sigma_ref^2)
            amp = np.array([_smooth_mean_square(n_modes, slope) for n_modes in SMOOTH_MODES]) / P.sigma_ref**2
            chosen = smooth_levels(*spectra, None, prior=(amp, SMOOTH_PRIOR))
        for n_modes, fit_k, map_k, B_k in zip(SMOOTH_MODES, levels, chosen, bases):
            fits[n_modes, slope] = fit_k, map_k, B_k
    ll_white = white_loglik(ri, T)
    # the likelihood-ratio gate on the REML maximum (the prior does not decide whether a smooth error is seen)
    ll_max = max(fit_k[2] for fit_k, _, _ in fits.values())
    best = None
    for n_modes in SMOOTH_MODES:
        for slope in SMOOTH_SLOPES:
            _, map_k, B_k = fits[n_modes, slope]
            if best is None or map_k[2] > best[0][2]:
                best = (map_k, B_k, n_modes, slope)
    (s_w2, s_s2, _), B, n_modes, slope = best
    if s_s2 <= 0 or 2.0 * (ll_max - ll_white) < SMOOTH_LR:
        return None
    white = min(s_w2 * T.frob2 / max(float(ri @ ri), 1e-300), 1.0)
    U, sv, _ = np.linalg.svd(B[:n_int], full_matrices=False)
    Q = U[:, sv > 1e-10 * sv.max()]
    r_white = ri - Q @ (Q.T @ ri)
    return dict(B=B, s_s2=s_s2, s_w2=s_w2, white=white, r_white=r_white, sigma_smooth=float(np.sqrt(s_s2 * _smooth_mean_square(n_modes, slope))), n_modes=n_modes, slope=slope)


def _smooth_mean_square(n_modes, slope):
    """The mean square along the rod of a smooth error of modes ``0..n_modes`` (spectral ``slope``) per unit
    coefficient variance: mode 0's cosine squared averages 1, the others' 1/2."""
    return 1.0 + 0.5 * float(np.sum((1.0 + np.arange(1, n_modes + 1)) ** -slope))


def sandwich_covariance(Jd, r, n_int, B, Pp, s2, infl, smooth=None):
    """Leverage-corrected (HC3) sandwich covariance: each data row's error level from its own residual.

    The model covariance ``cov = B^-1``, ``B = J^T J / s2 + J_p^T J_p``, gives every
    point the same noise level ``s2``.  Centrelines from images are not like
    that: the segmented base and tip points come from a different extraction
    (the clamp, the tip) and on the virtual bench the base point sits 25-55 um
    off the interior centreline's offset, the same way for every noise seed (3-8
    interior sigmas, at leverage 0.15-0.5); single interior points near pegs
    and holes are 20-40 um off.  Points of high leverage pull the curve towards
    themselves and hide their error in a small residual, so each row's variance
    is taken as ``v_i = (r_i / (1 - h_i))^2`` (HC3: the leave-one-out prediction
    error), times the correlation inflation ``infl`` for the interior rows
    (:func:`correlation_inflation`); the few anchor rows are never taken below the
    interior level ``s2 infl`` (one residual can be near zero by chance).  Then
    ``cov_s = cov (J^T diag(v / s2^2) J + J_p^T J_p) cov``, which is ``cov`` when
    ``v = s2`` everywhere.

    ``Jd`` (m, n) data rows of the Jacobian, ``r`` (m,) their residuals (whitened
    by ``sigma_ref``), ``n_int`` the number of interior rows (then the anchors),
    ``B`` (n, n), ``Pp`` (n, n) the prior's ``J_p^T J_p`` (zeros without one),
    ``s2`` the interior residual variance (whitened).  Returns (n, n).  Directions the
    data cannot see (:func:`~crest.estimation._covariance.inverse_psd` gives them ~1e300 variance, e.g. a third load the
    data do not need) keep that variance, times ``infl``: the sandwich is formed on the
    resolved part of ``B^-1`` only (a sandwich would give such a direction zero variance
    where its Jacobian column is zero, and overflow otherwise).

    ``smooth`` (from :func:`_smooth_part`): the rows' errors are ``v`` times the white share
    ``smooth["white"]`` of the residuals plus a smooth error ``s_s2 B_s B_s^T`` along the rod,
    correlated over all rows, ``cov_s = cov (J^T (diag(v white) + s_s2 B_s B_s^T) J / s2^2 + ...) cov``.
    """
    cov, unres = inverse_split(B)
    h = np.einsum("ij,jk,ik->i", Jd, cov, Jd) / s2  # leverages
    e2 = (r / np.maximum(1.0 - h, 0.05)) ** 2  # 1 - h >= 0.05: a fully determined row counts at most 20x its residual
    white = 1.0 if smooth is None else smooth["white"]
    v = e2 * infl * white
    v[n_int:] = np.maximum(e2[n_int:], s2 * infl) * white
    G = Jd @ cov
    out = G.T @ ((v / s2**2)[:, None] * G) + cov @ Pp @ cov + unres * infl
    if smooth is not None:
        GB = G.T @ smooth["B"]
        out += GB @ GB.T * (smooth["s_s2"] / s2**2)
    return out


def correlation_inflation(r, max_lag=None):
    """Variance inflation ``1 + 2 sum_k rho_k`` for residuals correlated along the rod.

    Image-based centrelines have errors that are correlated over neighbouring
    points (the extraction window overlaps), so ``sigma^2 (J^T J)^-1`` assumes
    more independent data than there is.  ``rho_k`` is the lag-k
    autocorrelation of the interior residuals (ordered base to tip), summed over
    the initial positive sequence (Geyer); the factor is at least 1.
    """
    r = np.asarray(r, dtype=float)
    r = r - r.mean()
    n = r.size
    v = float(r @ r)
    if n < 8 or v <= 0:
        return 1.0
    max_lag = max_lag or n // 4
    total = 0.0
    for k in range(1, max_lag):
        rho = float(r[:-k] @ r[k:]) / v
        if rho <= 0:
            break
        total += rho
    return 1.0 + 2.0 * total


def _fourier_peaks(P, phys_free, cov, idx, n_peaks, L, cov_sigma=None):
    """Peaks of the in-plane distribution: location [m], lobe integral [N], their 1-sigmas.

    A peak's lobe is its run of one sign plus the adjacent opposite-sign side lobes
    (the ringing of a band-limited point load); its location is the centroid of the
    main lobe.  Sigmas by the delta method through ``cov`` (including the move of a
    valley cut with the coefficients), and for the magnitude, in quadrature, the
    side lobes' integral: the ambiguity of "the integral over the peak's lobe" for a
    ringing series.  ``cov_sigma`` (default ``cov``): the covariance the reported sigmas come
    from (``cov`` still ranks the lobes).  Returns ``(peaks, s, f)``, peaks as ``(height, s, magnitude,
    s_std, magnitude_std, sign)``, highest first.
    """
    N = P.model.N
    s = np.linspace(0.0, L, 2001)
    k = np.arange(1, N + 1)
    # shape functions of the local-x coefficients (a^x then b^x); the local-y ones are the same
    # functions on the y coefficients
    basis_full = np.zeros((P.n_full, s.size))
    basis_full[0] = 1.0
    basis_full[1 : N + 1] = np.sin(np.pi / L * k[:, None] * s)
    basis_full[2 * N + 2 : 3 * N + 2] = np.cos(np.pi / L * k[:, None] * s)
    # first derivatives of the shape functions (for the location's delta method)
    d1 = np.zeros_like(basis_full)
    d1[1 : N + 1] = (np.pi / L * k)[:, None] * np.cos(np.pi / L * k[:, None] * s)
    d1[2 * N + 2 : 3 * N + 2] = -(np.pi / L * k)[:, None] * np.sin(np.pi / L * k[:, None] * s)
    d2 = np.zeros_like(basis_full)
    d2[1 : N + 1] = -((np.pi / L * k) ** 2)[:, None] * np.sin(np.pi / L * k[:, None] * s)
    d2[2 * N + 2 : 3 * N + 2] = -((np.pi / L * k) ** 2)[:, None] * np.cos(np.pi / L * k[:, None] * s)
    direction = np.array([1.0, 0.0])
    if not P.planar:
        # 3-D: the distribution's principal direction in the local (x, y) plane, and the
        # lobes of its component along it (a point contact has one direction)
        ymap = np.zeros(P.n_full, int)
        ymap[0], ymap[1 : N + 1], ymap[2 * N + 2 : 3 * N + 2] = N + 1, np.arange(N + 2, 2 * N + 2), np.arange(3 * N + 2, 4 * N + 2)
        full = np.zeros(P.n_full)
        full[idx] = phys_free
        xs = np.r_[0, 1 : N + 1, 2 * N + 2 : 3 * N + 2]
        cx_full, cy_full = np.zeros(P.n_full), np.zeros(P.n_full)
        cx_full[xs] = full[xs]
        cy_full[xs] = full[ymap[xs]]
        fx, fy = cx_full @ basis_full, cy_full @ basis_full
        S = np.array([[fx @ fx, fx @ fy], [fx @ fy, fy @ fy]])
        direction = np.linalg.eigh(S)[1][:, -1]
        proj = np.zeros((P.n_full, P.n_full))
        proj[xs, xs] = direction[0]
        proj[ymap[xs], xs] = direction[1]
        basis_full, d1, d2 = proj @ basis_full, proj @ d1, proj @ d2
    B, B1, B2 = basis_full[idx], d1[idx], d2[idx]
    cs = cov if cov_sigma is None else cov_sigma
    c = phys_free
    f = c @ B
    fpp = c @ B2
    sign = np.sign(f)
    # lobes: maximal runs of one sign, split at deep valleys (two same-side contacts
    # with little load between them are two peaks, not one)
    edges = list(np.flatnonzero(np.diff(sign) != 0) + 1)
    af = np.abs(f)
    cuts = []
    for a, b in zip([0] + edges, edges + [s.size]):
        seg = af[a:b]
        if seg.size < 3:
            continue
        pad = np.concatenate([[-np.inf], seg, [-np.inf]])  # a maximum may sit at a lobe's end (the tip)
        mx = np.flatnonzero((pad[1:-1] >= pad[:-2]) & (pad[1:-1] > pad[2:]))
        mx = [m for m in mx if seg[m] > 0.1 * seg.max()]
        for m1, m2 in zip(mx[:-1], mx[1:]):
            v = m1 + int(np.argmin(seg[m1 : m2 + 1]))
            if seg[v] < 0.5 * min(seg[m1], seg[m2]):
                cuts.append(a + v)
    bounds = np.array(sorted(set([0] + edges + cuts + [s.size])))
    cut_set = set(cuts)
    lobes = []
    ds = s[1] - s[0]
    for a, b in zip(bounds[:-1], bounds[1:]):
        seg = slice(a, b)
        j = a + int(np.argmax(np.abs(f[seg])))
        w = np.full(b - a, ds)
        w[0] = w[-1] = ds / 2
        integ = float(np.sum(f[seg] * w))
        g_int = B[:, seg] @ w  # d integral / d c
        g_mom = B[:, seg] @ (s[seg] * w)
        # a cut at a valley (f != 0 there) moves with c: f'(v) = 0 gives dv/dc = -B'(v) / f''(v),
        # and the integrand at the moving end adds f(v) dv/dc (Leibniz); zero crossings add nothing
        for end, sgn_end in ((a, -1.0), (b, 1.0)):
            if end in cut_set and fpp[end] != 0:
                dv = -B1[:, end] / fpp[end]
                g_int = g_int + sgn_end * f[end] * dv
                g_mom = g_mom + sgn_end * s[end] * f[end] * dv
        # location: the lobe's centroid (for a symmetric peak, the extremum); an L1
        # fit of a point load near the tip can leave a shoulder that would pull an
        # argmax to the end of the rod, not the centroid.  Delta method: the zero
        # crossings bounding the lobe move, but f = 0 there, so only the integrand varies
        if integ != 0:
            mom = float(np.sum(s[seg] * f[seg] * w))
            mu = mom / integ
            g_mu = (g_mom - mu * g_int) / integ
            var_mu = float(g_mu @ cs @ g_mu)
        else:
            mu, var_mu = s[j], ((s[b - 1] - s[a]) / 2) ** 2
        lobes.append(dict(height=abs(f[j]), mu=mu, integ=integ, g=g_int, var_mu=var_mu, var_m=float(g_int @ cov @ g_int)))
    # the K most significant lobes (|integral| / sigma): a tall lobe the data cannot
    # see (pressed against the clamp) is prior noise, not a load; reported highest first
    order = sorted(range(len(lobes)), key=lambda i: -abs(lobes[i]["integ"]) / max(np.sqrt(lobes[i]["var_m"]), 1e-300))
    picked = set(order[:n_peaks])
    # a peak's lobe includes the ringing next to it: each adjacent unreported lobe of the
    # opposite sign (a band-limited point load's first side lobe), given to the larger of
    # its reported neighbours when it lies between two
    owner = {}
    for k in range(len(lobes)):
        nb = [i for i in (k - 1, k + 1) if i in picked and np.sign(lobes[i]["integ"]) == -np.sign(lobes[k]["integ"])]
        if k not in picked and nb:
            owner[k] = max(nb, key=lambda i: abs(lobes[i]["integ"]))
    chosen = []
    for i in picked:
        lb = lobes[i]
        integ, g = lb["integ"], lb["g"]
        side = [k for k, o in owner.items() if o == i]
        ext = integ + sum(lobes[k]["integ"] for k in side)
        g_ext = g + sum(lobes[k]["g"] for k in side)
        # sigma^2: noise propagated through the extended integral, plus the ambiguity of the
        # lobe's extent (with or without its side lobes) in quadrature
        var_m = float(g_ext @ cs @ g_ext) + (ext - integ) ** 2
        chosen.append((lb["height"], lb["mu"], abs(ext), np.sqrt(max(lb["var_mu"], 0.0)), np.sqrt(max(var_m, 0.0)), np.sign(integ) * direction))
    chosen.sort(key=lambda t: -t[0])
    return chosen, s, f


#: add the load-model discrepancy of each Fourier peak's magnitude to its sigma (see _fourier_discrepancy)
FOURIER_DISCREPANCY = True


#: Fourier peak locations: add the point-load location bound and the location discrepancy (issue 15)
FOURIER_LOCATION_CRB = True

#: Fourier peaks: the noise part of the sigmas from a point-load fit to the same data (its smooth-error
#: estimate, its sigmas as the bound; issue 15); False: the refit's Gauss-Newton bound at the Fourier level
FOURIER_POINT_SIGMA = True
#: the peaks' own sigma: "posterior" (the regularized fit's posterior) or "noise" (its sampling
#: covariance: white and smooth errors propagated through the fit, no prior term)
FOURIER_STAT = "noise"
#: ... with the smooth error propagated through the regularized fit (False: white only; the smooth
#: part then enters through the point-load fit's sigma, the bound)
FOURIER_STAT_SMOOTH = False

#: Fourier peaks: report the midpoint between the peak and its point-load refit (issue 15; False:
#: the peak itself, with the discrepancy's RMS about an end of the interval, ``d^2 / 3``)
FOURIER_MIDPOINT = True


def _point_load_bounds(d, sigma, infl):
    """Location and magnitude bounds [m], [N] of the point loads of the dirac fit ``d`` (sorted by s)
    with noise level ``sigma`` [m] and correlation inflation ``infl``: its Gauss-Newton covariance."""
    Pd = d.problem
    J = d.extra["J_phys"][: Pd.m_data]
    cov = inverse_psd(J.T @ J) * (sigma / Pd.sigma_ref) ** 2 * infl
    idx = list(d.extra["idx"])
    Kd = Pd.model.K
    ph = Pd.phys_full(Pd.full(d.x))[0]
    order = np.argsort([ph[2 * Kd + k] for k in range(Kd)])  # d.loads is sorted by s
    s_b, f_b = np.zeros(Kd), np.zeros(Kd)
    for j in range(Kd):
        k = int(order[j])
        if 2 * Kd + k in idx:
            ii = idx.index(2 * Kd + k)
            s_b[j] = float(np.sqrt(max(cov[ii, ii], 0.0)))
        g = np.zeros(len(idx))
        mag = float(np.hypot(ph[k], ph[Kd + k]))
        for c, a in ((k, ph[k]), (Kd + k, ph[Kd + k])):
            if c in idx:
                g[idx.index(c)] = a / mag if mag > 0 else 1.0
        f_b[j] = float(np.sqrt(max(g @ cov @ g, 0.0)))
    return s_b, f_b


def _fourier_discrepancy(rod, P, x, s, loads, max_iter=200, sigma=None, infl=1.0, point_fit=None):
    """Load-model discrepancy of Fourier peaks: point loads refitted on the Fourier fit's own curve.

    The 21-term series cannot represent a point contact: its lobe integral is biased
    (2-5 % high for large loads near the base) and its lobe's centroid sits towards the base
    (0.8-1.2 mm on the issue-15 case), systematic errors the Gauss-Newton covariance does not
    contain.  The Fourier fit's *noise-free* model curve at the data's arc lengths ``s`` (N,)
    [m] is refitted with ``len(loads)`` sliding point loads, the model that explains the same
    shape with a point contact; each peak is paired with the point load nearest to it (one to
    one).  The shape does not tell the two apart, so the load is taken as uniform between the
    two answers (measured: the point load errs the other way, towards the tip and low).  With
    :data:`FOURIER_MIDPOINT` each load's location and magnitude become the midpoint of the two,
    and their sigmas ``sqrt(max(sigma_stat, sigma_crb)^2 + d^2 / 12)`` (``d^2 / 12``: the RMS of a
    uniform interval about its centre); without, the peak stays and its sigmas are
    ``sqrt(sigma_stat^2 + sigma_crb^2 + d^2 / 3)`` (the location) and ``sqrt(sigma_stat^2 + d^2 / 3)``.
    ``sigma_stat`` is the peak's posterior sigma; ``sigma_crb`` (with ``sigma``, the Fourier
    fit's residual noise level [m], and :data:`FOURIER_LOCATION_CRB`) the point load's bound
    at the data's noise (the refit's Gauss-Newton covariance at ``sigma`` times the correlation
    inflation ``infl``): the L1 fit's posterior is conditional on the support its weights found
    and shrank with the noise (0.5 mm at 0.2 mm noise for errors of 1-4 mm, issue 15).  With
    ``point_fit`` (a dirac fit with the same K to the data, :data:`FOURIER_POINT_SIGMA`) ``sigma_crb``
    is that fit's sigmas instead: white and smooth errors (:func:`_smooth_part`), HC3 rows.
    Changes ``loads`` in place; returns one dict per load (``F_peak``, ``s_peak``, ``F_point``
    [N], ``s_point`` [m], ``d_F`` = peak - point [N], ``d_s`` [m], ``s_stat``, ``F_stat``,
    ``s_crb`` [m], ``F_crb`` [N], ``rms_point`` [m]: how well the point loads reproduce the
    Fourier curve), or None if the refit fails.
    """
    Kf = len(loads)
    qf = P.model_curve(x, s)
    if P.planar:
        qf[:, 1] = 0.0
    try:
        # one start for one load (the data are noise-free: the starts' early exit never fires, and
        # the three starts found the same minimum to 1e-6 chi^2 on the issue-15 case)
        d = fit_rod(rod, qf, s, method="dirac", K=Kf, max_iter=max_iter, n_starts=1 if Kf == 1 else 3)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError):
        return None
    ps = [ld.s for ld in d.loads]
    best = min(permutations(range(Kf)), key=lambda p: sum(abs(loads[i].s - ps[j]) for i, j in enumerate(p)))
    use_crb = sigma is not None and FOURIER_LOCATION_CRB
    s_crb, f_crb = _point_load_bounds(d, sigma, infl) if use_crb else (np.zeros(Kf), np.zeros(Kf))
    if use_crb and point_fit is not None and len(point_fit.loads) == Kf:
        # the point-load fit to the data itself: its sigmas (white and smooth errors, HC3 rows)
        s_crb = np.array([ld.s_std for ld in point_fit.loads])
        f_crb = np.array([ld.magnitude_std for ld in point_fit.loads])
    out = []
    for i, j in enumerate(best):
        ld, pt = loads[i], d.loads[j]
        dF, ds_ = ld.magnitude - pt.magnitude, ld.s - pt.s
        rec = dict(F_peak=ld.magnitude, s_peak=ld.s, F_point=pt.magnitude, s_point=pt.s, d_F=dF, d_s=ds_, s_stat=ld.s_std, F_stat=ld.magnitude_std, s_crb=s_crb[j], F_crb=f_crb[j], rms_point=d.rms)
        if FOURIER_MIDPOINT:
            # the noise part: at least the point-load bound, at most what the posterior says
            # (the two in quadrature counted the noise twice: 1-sigma coverage 85 % at 0.05 mm)
            ld.magnitude_std = float(np.sqrt(max(ld.magnitude_std, f_crb[j]) ** 2 + dF**2 / 12.0))
            ld.s_std = float(np.sqrt(max(ld.s_std, s_crb[j]) ** 2 + ds_**2 / 12.0))
            ld.s, ld.magnitude = ld.s - 0.5 * ds_, ld.magnitude - 0.5 * dF
        else:
            ld.magnitude_std = float(np.sqrt(ld.magnitude_std**2 + dF**2 / 3.0))
            if use_crb:
                ld.s_std = float(np.sqrt(ld.s_std**2 + s_crb[j] ** 2 + ds_**2 / 3.0))
        out.append(rec)
    return out


@one_blas_thread
def fit_rod(
    rod: Rod,
    points,
    s,
    *,
    method: str = "dirac",
    K: int = 1,
    solver: str = "lm",
    fourier_terms: int = 21,
    n_starts: int = 3,
    max_iter: int = 200,
    max_rms: float = 0.25e-3,
    noise_factor: float = 3.0,
    steps: int | None = None,
) -> RodFit:
    """Fit ``method`` with ``K`` loads (Fourier: K = number of peaks reported).

    ``points`` (N, 3) [m] base frame, base to tip; ``s`` (N,) their arc lengths [m].
    ``converged`` needs the solver's step/gradient test, an RMS below ``max_rms``
    [m], and a residual noise level within ``noise_factor`` of the model-free
    noise estimate of the data (:func:`noise_from_data`).

    Starts come from the linear angle fit (:mod:`._init`); up to ``n_starts``
    are tried, stopping at the first that explains the data.  Fourier fits are
    regularized by an L1 norm of the distribution (:func:`_fourier_l1`).  The
    uncertainty is computed in physical coordinates (:func:`_uncertainty`).

    >>> import numpy as np
    >>> from crest.mechanics import PointLoads, Rod, solve_cantilever
    >>> rod = Rod.circular(L=0.2, diameter=1.4e-3, E=207e9, G=79e9)
    >>> bvp = solve_cantilever(rod, [(PointLoads(s=np.array([0.12]), F=np.array([[1.0, 0, 0]])), np.zeros(0))])
    >>> s = np.linspace(0, 0.2, 98)
    >>> q = bvp.solution.positions_at(s)[0]; q[:, 1] = 0
    >>> q[:, [0, 2]] += 2e-5 * np.random.default_rng(0).standard_normal((98, 2))
    >>> fit = fit_rod(rod, q, s, method="dirac", K=1)
    >>> bool(fit.converged), round(fit.loads[0].s * 1e3), round(fit.loads[0].magnitude, 1)
    (True, 120, 1.0)
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}")
    if solver not in SOLVERS:
        raise ValueError(f"unknown solver {solver!r}")
    q = np.asarray(points, dtype=float)
    s = np.asarray(s, dtype=float)
    L = rod.L
    Kp = 0 if method == "fourier" else K
    model = _model_for(method, L, max(Kp, 1), fourier_terms) if (Kp > 0 or method == "fourier") else None
    if model is None:
        model = DiracModel(L, 1)  # K = 0: one load fixed at zero amplitude
    P = RodShapeProblem(rod, model, q, s, steps=steps or STEPS[method])
    if method == "fourier":
        P.set_prior(fourier_prior_tau(P.model, rod.EI, L)[P.free[: P.n_gamma]])
    if method != "fourier" and Kp == 0:
        P.free[: P.n_gamma] = False
    data = AngleData(q, s, rod.EI)
    starts = _starts(P, method, Kp, data, n_starts)
    if method == "gaussian" and Kp > 0:
        # a bell is a point load in the limit w -> 0: start from the sliding-point-load fit
        # (same basin, few iterations), the angle-fit starts stay as fallbacks
        d = fit_rod(rod, q, s, method="dirac", K=Kp, solver=solver, n_starts=n_starts, max_iter=max_iter, max_rms=max_rms, noise_factor=noise_factor)
        ph = P.phys_full(P.full(P.free_part(np.zeros(P.n_full))))[0]
        w0 = 2 * GAUSSIAN_WIDTHS[0]
        mus = np.array([ld.s for ld in d.loads])
        amps = np.array([float(np.sign(ld.F @ _local_x_at(d.problem, d.x, ld.s))) * ld.magnitude for ld in d.loads])
        ph[: P.n_gamma] = np.concatenate([amps, np.zeros(Kp), np.clip(mus, w0, L - w0), np.full(Kp, w0)])
        full_d = d.problem.full(d.x)[0]
        ph[P.n_gamma :] = full_d[d.problem.n_gamma :]
        starts = [P.free_part(P.full_from_phys(ph[None, :]))[0]] + starts
    dof = P.m_eff - P.n
    noise = noise_from_data(q, s)
    if not np.isfinite(noise):
        noise = np.inf
    if method == "fourier" and FOURIER_L1 > 0:
        starts = [_fourier_l1(P, starts[0], dof, max_iter, noise=noise)]

    def run(x0):
        P._last_s = None
        return solve(P, x0, solver, max_iter=max_iter, dof=dof)

    # the other starts only matter when one does not explain the data
    res = solve_from_starts(starts, run, explains=lambda b: b.converged and np.sqrt(2 * b.cost / max(dof, 1)) * P.sigma_ref <= 1.3 * noise)
    if res is None:
        raise FloatingPointError("no starting point could be fitted")
    x = res.x
    ev = P.evaluate(x[None, :])
    r_m = ev.r[0] * P.sigma_ref
    nq = len(q) - 2
    rms = float(np.sqrt(np.mean(r_m[:nq] ** 2))) if P.planar else float(np.sqrt(np.mean(np.sum(r_m[: 3 * nq].reshape(-1, 3) ** 2, axis=1))))
    point_fit = None
    if method == "fourier" and FOURIER_POINT_SIGMA:
        # the point-load fit to the same data: its smooth-error estimate (its residuals are free of
        # the series' misfit) and its sigmas, the noise part of a peak's (issue 15)
        try:
            point_fit = fit_rod(rod, q, s, method="dirac", K=max(K, 1), max_iter=max_iter, n_starts=n_starts, max_rms=np.inf, noise_factor=np.inf)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError):
            point_fit = None
    details = {}
    smooth_from = None
    if point_fit is not None:
        pf = point_fit.extra.get("smooth", {})
        smooth_from = dict(pf, white_level=point_fit.sigma**2 * point_fit.extra["inflation"] * pf.get("white", 1.0))
    cov, dn0, phys, idx, Jp, sigma, infl = _uncertainty(P, x, details=details, smooth_from=smooth_from)
    n0 = ev.n0[0]
    m0 = ev.m0[0]
    n0n = float(np.linalg.norm(n0))
    g = (n0 / n0n) @ dn0 if n0n > 0 else np.zeros(len(idx))
    res_std = float(np.sqrt(max(g @ cov @ g, 0.0)))
    loads = []
    discrepancy = None
    if method == "fourier":
        lobes, _, _ = _fourier_peaks(P, phys, cov, idx, K, L, cov_sigma=details["cov_noise"] if FOURIER_STAT == "noise" else None)
        for height, mu, mag, mu_sd, mag_sd, sgn in lobes:
            loads.append(LoadRow(s=mu, magnitude=mag, F=np.zeros(3), s_std=mu_sd, magnitude_std=mag_sd))
        extra_stat = [ld.s_std for ld in loads]
        if loads and FOURIER_DISCREPANCY:
            discrepancy = _fourier_discrepancy(rod, P, x, s, loads, max_iter=max_iter, sigma=sigma, infl=infl, point_fit=point_fit)
        for ld, lobe in zip(loads, lobes):
            # the force along the lobe's direction in the local frame where it is reported
            ex, ey = _local_x_at(P, x, ld.s, both=True)
            ld.F = ld.magnitude * (lobe[5][0] * ex + lobe[5][1] * ey)
    elif Kp > 0:
        Kc = P.model.K
        full_phys = P.phys_full(P.full(x))[0]
        Fw = P.load_vectors(x[None, :])
        pos = {j: i for i, j in enumerate(idx)}
        for k in range(Kc):
            ax, ay, mu = full_phys[k], full_phys[Kc + k], full_phys[2 * Kc + k]
            mag = float(np.hypot(ax, ay))
            ia, iy, im = pos.get(k), pos.get(Kc + k), pos.get(2 * Kc + k)
            gm = np.zeros(len(idx))
            if mag > 0:
                if ia is not None:
                    gm[ia] = ax / mag
                if iy is not None:
                    gm[iy] = ay / mag
            else:
                gm[ia] = 1.0
            gs = np.zeros(len(idx))
            gs[im] = 1.0
            loc = float(mu)
            if method == "gaussian":
                # report the centroid of the force on the rod: a bell cut by the tip has
                # its load centred inside the rod, and there mu trades exactly with the width
                iw = pos.get(3 * Kc + k)
                w = full_phys[3 * Kc + k]
                loc, dc = P.model.centroid(mu, w)
                gs[im] = dc[0]
                if iw is not None:
                    gs[iw] = dc[1]
            loads.append(
                LoadRow(
                    s=loc,
                    magnitude=mag,
                    F=Fw[k],
                    s_std=float(np.sqrt(max(gs @ cov @ gs, 0.0))),
                    magnitude_std=float(np.sqrt(max(gm @ cov @ gm, 0.0))),
                )
            )
        loads.sort(key=lambda r: r.s)
    m_eff = P.m_eff
    rss = float(np.sum(r_m[: P.m_data] ** 2))
    bic_ = bic(rss, m_eff, P.n)
    fit = RodFit(
        method=method,
        solver=solver,
        K=K,
        problem=P,
        x=x,
        rms=rms,
        sigma=sigma,
        n0=n0,
        m0=m0,
        resultant_std=res_std,
        loads=loads,
        cov_phys=cov,
        iterations=res.iterations,
        solver_converged=res.converged,
        message=res.message,
        bic=bic_,
        extra={"J_phys": Jp, "idx": idx, "phys": phys, "inflation": infl},
    )
    fit.extra["noise_data"] = noise
    src = point_fit.extra.get("smooth", {}) if point_fit is not None else details
    sm = {key: src[key] for key in ("s_s2", "s_w2", "sigma_smooth", "n_modes", "slope", "white") if key in src}
    if "n_modes" in sm:
        fit.extra["smooth"] = sm  # the smooth error fitted to the (point-load fit's) residuals (_smooth_part)
    if method == "fourier":
        fit.extra["fourier_stat_s_std"] = extra_stat  # the locations' posterior sigma alone
    if discrepancy is not None:
        fit.extra["fourier_discrepancy"] = discrepancy
    ok_noise = not np.isfinite(noise) or sigma <= noise_factor * noise + 1e-6 * P.sigma_ref
    fit.converged = bool(res.converged and rms <= max_rms and ok_noise)
    why = undetermined_reason(fit) if fit.converged else None
    if why:
        fit.determined, fit.reason = False, why
        fit.converged, fit.message = False, f"not determined by the data: {why}"
    elif not fit.converged:
        if not res.converged:
            fit.message = f"{res.message}, rms {rms * 1e3:.3g} mm"
        elif rms > max_rms:
            fit.message = f"rms {rms * 1e3:.3g} mm above the limit {max_rms * 1e3:.3g} mm"
        else:
            fit.message = f"residual noise {sigma * 1e3:.3g} mm is {sigma / noise:.1f}x the data's own ({noise * 1e3:.3g} mm): the model does not explain the shape"
    return fit


#: Fourier: the distribution's total |f| at most this multiple of what the reported peaks carry
DETERMINED_TV = 2.0


def undetermined_reason(fit) -> str | None:
    """Why the data do not determine ``fit``'s loads, or None (issue 15: "converged" means determined).

    A load whose magnitude is within :data:`~crest.estimation._selection.DETERMINED_Z` sigma of zero (a force the shape
    cannot tell from none, e.g. pressed against the clamp, or a K the data do not support);
    a location sigma above :data:`~crest.estimation._selection.DETERMINED_S` of the rod; a Fourier distribution whose
    total ``int |f| ds`` exceeds :data:`DETERMINED_TV` times the reported peaks' magnitudes
    (it oscillates: the peaks are lobes of noise, not loads).
    """
    L = fit.problem.rod.L
    why = undetermined_loads([(ld.s, ld.s_std, ld.magnitude, ld.magnitude_std) for ld in fit.loads], L)
    if why:
        return why
    if fit.method == "fourier" and fit.loads:
        s = np.linspace(0.0, L, 601)
        f = np.linalg.norm(fit.distribution(s), axis=1)
        tv = float(np.sum(0.5 * (f[1:] + f[:-1]) * np.diff(s)))
        peaks = sum(ld.magnitude for ld in fit.loads)
        fit.extra["fourier_total_N"] = tv
        if tv > DETERMINED_TV * peaks:
            return f"the distribution oscillates: int |f| ds = {tv:.3g} N, {tv / max(peaks, 1e-300):.1f}x the {peaks:.3g} N of its reported peaks"
    return None


def _local_x_at(P, x, mu, both=False):
    """Unit base-frame direction of the local x axis at arc length ``mu`` (``both``: and of the local y axis)."""
    ev = P.evaluate(np.atleast_2d(x))
    sol, inv = ev.solution
    s_rev = sol.s[inv[0]]
    j = int(np.argmin(np.abs(s_rev - (P.rod.L - mu))))
    R = sol.R[inv[0], j] * np.array([1.0, -1.0, -1.0])[None, :]
    if both:
        return ev.R_T[0] @ R[:, 0], ev.R_T[0] @ R[:, 1]
    return ev.R_T[0] @ R[:, 0]


def _significant(fit, z=3.0):
    """Every load of ``fit`` is at least ``z`` standard deviations from zero."""
    return all(np.isfinite(ld.magnitude_std) and ld.magnitude > z * ld.magnitude_std for ld in fit.loads)


@one_blas_thread
def estimate_rod(rod, points, s, *, method="dirac", n_loads=1, solver="lm", fourier_terms=21, max_k=3, **kw) -> RodFit:
    """Fit with ``n_loads`` loads, or choose K in ``0..max_k`` when ``n_loads == "auto"``.

    Auto rule: fit sliding point loads for every K and take the K with the
    lowest BIC, ``m ln(RSS/m) + n ln m`` (m independent residual components,
    n unknowns; the noise level is profiled out), among the fits whose every
    load is significant (magnitude above 3 sigma; K = 0 always qualifies) --
    a load the data cannot distinguish from zero (e.g. a huge force pressed
    against the clamp fitting a few pixels there) is not counted as a load.  For ``fourier`` and
    ``gaussian`` the K chosen by the point-load fits is then used.
    """
    if n_loads == "auto":
        fits = [fit_rod(rod, points, s, method="dirac", K=k, solver=solver, **kw) for k in range(0, max_k + 1)]
        k_best, bics = select_by_bic(fits, lambda f: f.bic, _significant)
        if method == "dirac":
            out = fits[k_best]
        else:
            out = fit_rod(rod, points, s, method=method, K=max(k_best, 1), solver=solver, fourier_terms=fourier_terms, **kw)
        out.extra["bic"] = dict(zip(range(0, max_k + 1), bics))
        out.extra["auto_K"] = k_best
        return out
    return fit_rod(rod, points, s, method=method, K=int(n_loads), solver=solver, fourier_terms=fourier_terms, **kw)
