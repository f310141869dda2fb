"""Smooth (non-i.i.d.) centreline errors in the rod estimators' sigma (issue 15; docs/estimate.md, Uncertainty).

A segmentation that is off by the same amount over many points gives residuals the fit partly
absorbs; ``_estimate._smooth_part`` fits white + cosine-mode variances to the residuals (REML) and
the sandwich carries them.  Coverage needs many seeds (benchmarks/bench_trust.py); here the
parts: the variance fit on a linear problem whose truth is known, and on the issue's rod with the
*held-out* generator (a squared-exponential process, ``bench_trust.gp_error``; the rule was chosen
on a sine-mode generator) on seeds 200-205 (neither tuning 0-19 nor the bench's 100-119), the
sigma against the oracle sandwich with the generator's true covariance.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from crest.estimation import _estimate, fit_rod
from crest.estimation._covariance import nested_smooth_noise_levels, smooth_noise_levels, white_loglik
from crest.estimation._threads import one_blas_thread

_spec = importlib.util.spec_from_file_location("bench_trust", Path(__file__).resolve().parents[2] / "benchmarks" / "bench_trust.py")
bench_trust = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_trust)

S = 0.173
NOISE = 0.05e-3


@one_blas_thread
def test_smooth_noise_levels_recovers_the_variances_through_the_fit():
    """A linear fit (a quartic in s: absorbs the lowest modes, as a load and the registration do) of
    white + 7-mode errors: over 200 draws the REML white variance's mean is within 5 % (measured -1 %)
    and the smooth one's within 15 % (measured -8 %: 7 coefficients a draw, the lowest mostly absorbed,
    a skewed spread; median -26 %)."""
    rng = np.random.default_rng(0)
    m, n = 136, 5
    s = np.linspace(0, 1, m)
    B = np.cos(np.pi * np.arange(7)[None, :] * s[:, None])
    J = np.column_stack([s**k for k in range(n)])  # smooth columns: absorb the lowest modes, as a load does
    R = np.eye(m) - J @ np.linalg.pinv(J)
    sw2, ss2 = 1.0, 4.0
    est = np.array([smooth_noise_levels(R @ (np.sqrt(sw2) * rng.standard_normal(m) + B @ (np.sqrt(ss2) * rng.standard_normal(7))), R, B)[:2] for _ in range(200)])
    assert np.mean(est[:, 0]) == pytest.approx(sw2, rel=0.05)
    assert np.mean(est[:, 1]) == pytest.approx(ss2, rel=0.15)
    # white residuals: the smooth variance is mostly zero (lambda = 0 is the maximum)
    white = np.array([smooth_noise_levels(R @ rng.standard_normal(m), R, B)[1] for _ in range(100)])
    assert np.mean(white == 0.0) >= 0.4 and np.median(white) < 0.05 * ss2  # measured: 62 % exactly 0


def _oracle_location_sd(fit, s, smooth_rms):
    """Location sigma [m] of the linearized fit under the generator's true covariance (white ``NOISE``
    plus the squared-exponential process of RMS ``smooth_rms`` in x and z; ``bench_trust.oracle_sd``)."""
    return bench_trust.oracle_sd(fit, s, NOISE, smooth_rms, "gp")[1]


def _fits(seed, smooth_rms):
    rod, q, s, _ = bench_trust.planar_case(NOISE, seed, smooth_rms, "gp")
    with_smooth = fit_rod(rod, q, s, method="dirac", K=1)
    modes = _estimate.SMOOTH_MODES
    try:
        _estimate.SMOOTH_MODES = ()
        white_only = fit_rod(rod, q, s, method="dirac", K=1)
    finally:
        _estimate.SMOOTH_MODES = modes
    return s, with_smooth, white_only


def test_smooth_errors_widen_sigma_towards_the_oracle():
    """Held-out generator, 0.05 mm white + 0.05 mm smooth, seeds 201-205 (200: no smooth part detected).

    Measured (location sigma, mm): oracle 1.50-1.53; with the smooth part 0.56-1.59, white residuals
    only (the correlation inflation of before) 0.39-1.16: ratio 1.17-1.48.  The estimates are the
    same; the largest |z| falls from 2.30 to 1.67.  The absorbed part of the error is extrapolated
    from the rest, so the sigma stays below the oracle's on most seeds (bench_trust.py has the coverage).
    """
    ratios, z, z0 = [], [], []
    for seed in range(201, 206):
        s, f, f0 = _fits(seed, NOISE)
        ld, l0 = f.loads[0], f0.loads[0]
        assert ld.s == l0.s and ld.magnitude == l0.magnitude  # sigma only
        assert "smooth" in f.extra and f.extra["smooth"]["sigma_smooth"] > 0.2 * NOISE
        ratios.append(ld.s_std / l0.s_std)
        assert ld.s_std <= 1.25 * _oracle_location_sd(f, s, NOISE)  # never wider than the truth warrants
        z.append(abs(ld.s - S) / ld.s_std)
        z0.append(abs(l0.s - S) / l0.s_std)
    assert min(ratios) >= 1.1 and np.mean(ratios) >= 1.25
    assert max(z) <= 2.0 < max(z0)


def test_error_covariance_is_the_generators():
    """``bench_trust.error_covariance`` (the oracle's) against the generators' sample covariance: 4000 draws of
    each (white 0.5 + smooth RMS 2, 60 points on 0.3 m), the RMS difference over all entries within 1.75x its
    expectation for Gaussian draws, ``sqrt(mean((C_ij^2 + C_ii C_jj) / n))`` (measured 0.94x gp, 0.99x sine;
    the smooth RMS 10 % off gives 4.8x / 4.7x, the GP's length 20 % off 3.8x, the sine's L 10 % off 4.3x)."""
    from _support.reference import smooth_error

    s = np.linspace(0.0, 0.3, 60)
    rng = np.random.default_rng(5)
    n, rms, nz = 4000, 2.0, 0.5
    for gen in ("gp", "sine"):
        e = (bench_trust.gp_error(s, rms, rng, dims=n) if gen == "gp" else smooth_error(s, 0.3, rms, rng, dims=n)).T  # draws as coordinates
        e += nz * rng.standard_normal(e.shape)
        C = bench_trust.error_covariance(s, nz, rms, gen)
        expected = np.sqrt(np.mean((C**2 + np.outer(np.diag(C), np.diag(C))) / n))
        assert np.sqrt(np.mean((e.T @ e / n - C) ** 2)) <= 1.75 * expected, gen


def test_white_noise_is_not_taken_for_a_smooth_error():
    """White noise only (seeds 200-205): the smooth part is detected on at most 2 of 6 (measured: 1,
    sigma x1.55; the likelihood-ratio threshold is 3.84) and the sigma is unchanged on the others."""
    detected = 0
    for seed in range(200, 206):
        _, f, f0 = _fits(seed, 0.0)
        if "smooth" in f.extra:
            detected += 1
        else:
            assert f.loads[0].s_std == pytest.approx(f0.loads[0].s_std, rel=1e-9)
    assert detected <= 2


def test_fourier_sigma_uses_the_point_load_fits_smooth_part():
    """A Fourier fit takes the smooth error from the point-load fit to the same data (its residuals
    hold the series' own misfit, which is smooth too): the same estimate is in ``extra["smooth"]``."""
    rod, q, s, _ = bench_trust.planar_case(NOISE, 202, NOISE, "gp")
    fo = fit_rod(rod, q, s, method="fourier", K=1)
    d = fit_rod(rod, q, s, method="dirac", K=1, max_rms=np.inf, noise_factor=np.inf)
    assert fo.extra["smooth"]["s_s2"] == pytest.approx(d.extra["smooth"]["s_s2"], rel=1e-9)
    disc = fo.extra["fourier_discrepancy"][0]
    assert disc["s_crb"] == pytest.approx(d.loads[0].s_std, rel=1e-9)
    assert fo.loads[0].s_std >= d.loads[0].s_std


@pytest.mark.parametrize("three_d", [False, True])
def test_smooth_basis_is_the_residuals_response_to_a_smooth_error(three_d):
    """Each column of ``smooth_basis`` is the change of the whitened residuals when every point moves
    by that cosine mode in that coordinate (interior: the normal part, anchors: all of it), to first order."""
    from crest.estimation._rod_problem import RodShapeProblem
    from _support.reference import issue_3d

    rod, q, s, _ = issue_3d(0, noise=0.0) if three_d else bench_trust.planar_case(0.0, 0, 0.0)
    fit = fit_rod(rod, q, s, method="dirac", K=1)
    P = fit.problem
    B = P.smooth_basis(3)
    coords = [0, 1, 2] if three_d else [0, 2]
    r0 = P.evaluate(fit.x[None, :]).r[0, : P.m_data]
    eps = 1e-7
    for col in (1, 3 + 2, B.shape[1] - 1):  # (x, k=1), (next coordinate, k=1), (last coordinate, k=3)
        c, k = divmod(col, 4)
        dq = np.zeros_like(q)
        dq[:, coords[c]] = eps * np.cos(np.pi * k * s / rod.L)
        P2 = RodShapeProblem(rod, P.model, q + dq, s, planar=P.planar, steps=P.steps)
        dr = (P2.evaluate(fit.x[None, :]).r[0, : P.m_data] - r0) / eps
        assert dr == pytest.approx(B[:, col], rel=2e-3, abs=2e-3 * np.abs(B[:, col]).max())


# --- the fast (low-rank) smooth part against the dense formulas it replaced (81437b0) -----------------


def _dense_residual_whitener(R):
    """The dense reference (81437b0): ``T`` (n_obs, p), ``T^T R R^T T = I`` on the range of ``R R^T``."""
    w0, U0 = np.linalg.eigh(R @ R.T)
    ok = w0 > 1e-9 * max(w0.max(), 1e-300)
    return U0[:, ok] / np.sqrt(w0[ok])


def _dense_smooth_noise_levels(r, R, B, lambdas=None, whitener=None, prior=None):
    """The dense reference (81437b0) of :func:`smooth_noise_levels`; ``prior`` ``(amp, scale)``: the maximum of the
    log posterior with a half-Cauchy prior of scale ``scale`` on ``sqrt(lambda amp)`` (version 9)."""
    T = _dense_residual_whitener(R) if whitener is None else whitener
    zr = T.T @ r
    U, sv, _ = np.linalg.svd(T.T @ (R @ B), full_matrices=False)
    mu = sv**2
    zt2 = (U.T @ zr) ** 2
    rest = max(float(zr @ zr) - float(np.sum(zt2)), 0.0)
    n = zr.size

    def profile(lam):
        d = 1.0 + lam * mu
        s_w2 = (float(np.sum(zt2 / d)) + rest) / n
        log_prior = 0.0 if prior is None else -np.log(1.0 + lam * prior[0] / prior[1] ** 2)
        return -0.5 * (n * np.log(max(s_w2, 1e-300)) + float(np.sum(np.log(d)))) + log_prior, s_w2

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


def _dense_interior(Jd, r, n_int, cov_res, s2):
    """The dense reference (81437b0) of ``_estimate._interior_whitener``: ``(ri, Ri)`` with ``Ri`` (n_int, n_int)."""
    H = Jd[:n_int] @ cov_res @ Jd.T / s2
    R = np.eye(len(r))[:n_int] - H
    Na = np.linalg.svd(R[:, n_int:], full_matrices=False)[0]
    ri = r[:n_int] - Na @ (Na.T @ r[:n_int])
    return ri, R[:, :n_int] - Na @ (Na.T @ R[:, :n_int])


def _dense_smooth_part(P, Jd, r, n_int, cov_res, s2):
    """The dense reference (81437b0) of ``_estimate._smooth_part``."""
    ri, Ri = _dense_interior(Jd, r, n_int, cov_res, s2)
    T = _dense_residual_whitener(Ri)
    ll_white = _dense_smooth_noise_levels(ri, Ri, P.smooth_basis(0)[:n_int], lambdas=(), whitener=T)[2]
    best, ll_max = None, -np.inf
    for n_modes in _estimate.SMOOTH_MODES:
        for slope in _estimate.SMOOTH_SLOPES:
            B_k = P.smooth_basis(n_modes, slope)
            fit_k = _dense_smooth_noise_levels(ri, Ri, B_k[:n_int], whitener=T)
            ll_max = max(ll_max, fit_k[2])  # the gate: the likelihood's maximum
            if _estimate.SMOOTH_PRIOR is not None:  # version 9: the level and the modes by the posterior
                ms = 1.0 + 0.5 * sum((1.0 + k) ** -slope for k in range(1, n_modes + 1))
                fit_k = _dense_smooth_noise_levels(ri, Ri, B_k[:n_int], whitener=T, prior=(ms / P.sigma_ref**2, _estimate.SMOOTH_PRIOR))
            if best is None or fit_k[2] > best[0][2]:
                best = (fit_k, B_k, n_modes, slope)
    (s_w2, s_s2, _), B, n_modes, slope = best
    if s_s2 <= 0 or 2.0 * (ll_max - ll_white) < _estimate.SMOOTH_LR:
        return None
    white = min(s_w2 * float(np.sum(Ri * Ri)) / max(float(ri @ ri), 1e-300), 1.0)
    U, sv, _ = np.linalg.svd(B[:n_int], full_matrices=False)
    Q = U[:, sv > 1e-10 * sv.max()]
    r_white = ri - Q @ (Q.T @ ri)
    return dict(B=B, s_s2=s_s2, s_w2=s_w2, white=white, r_white=r_white, sigma_smooth=float(np.sqrt(s_s2 * (1.0 + 0.5 * np.sum((1.0 + np.arange(1, n_modes + 1)) ** -slope)))), n_modes=n_modes, slope=slope)


REL = 1e-9


def _assert_same_smooth_part(fast, dense):
    assert (fast is None) == (dense is None)
    if fast is None:
        return
    assert fast["n_modes"] == dense["n_modes"] and fast["slope"] == dense["slope"]
    assert np.array_equal(fast["B"], dense["B"])
    for key in ("s_s2", "s_w2", "white", "sigma_smooth"):
        assert fast[key] == pytest.approx(dense[key], rel=REL), key
    assert fast["r_white"] == pytest.approx(dense["r_white"], rel=REL, abs=REL * np.abs(dense["r_white"]).max())


def _assert_same_candidates(P, Jd, r, n_int, cov_res, s2):
    """Every candidate basis' ``(s_w2, s_s2, loglik)`` and the white log-likelihood, fast vs dense."""
    ri, T = _estimate._interior_whitener(Jd, r, n_int, cov_res, s2)
    ri_d, Ri = _dense_interior(Jd, r, n_int, cov_res, s2)
    Td = _dense_residual_whitener(Ri)
    assert T.rank == Td.shape[1]
    for slope in _estimate.SMOOTH_SLOPES:
        by_mode, bases = _estimate._smooth_bases(P, slope)
        fast = nested_smooth_noise_levels(ri, None, by_mode[:n_int], [B.shape[1] for B in bases], whitener=T)
        for k, B, got in zip(_estimate.SMOOTH_MODES, bases, fast):
            assert np.array_equal(B, P.smooth_basis(k, slope))  # the nested columns are smooth_basis' own
            assert got == pytest.approx(_dense_smooth_noise_levels(ri_d, Ri, B[:n_int], whitener=Td), rel=REL)
    assert white_loglik(ri, T) == pytest.approx(_dense_smooth_noise_levels(ri_d, Ri, P.smooth_basis(0)[:n_int], lambdas=(), whitener=Td)[2], rel=REL)


class _CosineRows:
    """A stand-in for a rod problem's :meth:`smooth_basis`: column (coordinate c, mode k) is ``M_c cos(pi k t)``
    (rows whitened by ``sigma_ref`` = 1 m: the prior's amplitude ratio is the coefficients' over the rows')."""

    sigma_ref = 1.0

    def __init__(self, M, t):
        self.M, self.t = M, t

    def smooth_basis(self, n_modes, slope=0.0):
        k = np.arange(n_modes + 1)
        phi = np.cos(np.pi * k[None, :] * self.t[:, None]) * (1.0 + k) ** (-0.5 * slope)
        return np.column_stack([Mc @ phi[:, j] for Mc in self.M for j in range(n_modes + 1)])  # a column per product: the same bits in every basis


@pytest.mark.parametrize("seed", range(6))
def test_low_rank_smooth_part_equals_the_dense_one_on_random_fits(seed):
    """Random linear fits (n = 4-9 smooth unknowns, 4 or 6 anchor rows, 60-150 interior rows) with
    white + smooth residuals (none, weak, strong; 3-9 true modes): each candidate's levels and
    likelihood and the returned smooth part (None or not) equal the dense formulas' to 1e-9 relative
    (measured <= ~1e-13 on the real fits' candidates)."""
    rng = np.random.default_rng([seed, 17])
    n_int, na, n = int(rng.integers(60, 150)), int(rng.choice([4, 6])), int(rng.integers(6, 10))
    t = np.linspace(0, 1, n_int + na)
    Jd = np.column_stack([np.cos(np.pi * j * t + rng.uniform(0, np.pi)) for j in range(n)]) * rng.uniform(0.1, 10, n)
    Jd[n_int:] += rng.standard_normal((na, n))  # anchors: rows of their own
    s2 = float(rng.uniform(0.5, 2.0))
    cov_res = s2 * np.linalg.inv(Jd.T @ Jd)
    P = _CosineRows([rng.standard_normal((n_int + na, n_int + na)) * 0.1 + np.eye(n_int + na) for _ in range(2)], t)
    B = P.smooth_basis(int(rng.integers(2, 9)))  # the true modes
    e = rng.standard_normal(n_int + na) + B @ ([0.0, 0.3, 3.0][seed % 3] * rng.standard_normal(B.shape[1]))
    r = e - Jd @ (cov_res @ (Jd.T @ e)) / s2
    args = (P, Jd, r, n_int, cov_res, s2)
    _assert_same_candidates(*args)
    _assert_same_smooth_part(_estimate._smooth_part(*args), _dense_smooth_part(*args))


def test_smooth_noise_levels_of_a_dense_map_equals_the_dense_formula():
    """:func:`smooth_noise_levels` given ``R`` itself (square, and a subset of its rows) equals the dense formula."""
    rng = np.random.default_rng(3)
    m = 120
    s = np.linspace(0, 1, m)
    B = np.cos(np.pi * np.arange(7)[None, :] * s[:, None])
    J = np.column_stack([s**k for k in range(5)])
    R = np.eye(m) - J @ np.linalg.pinv(J)
    for rows in (slice(None), slice(10, 100)):
        r = (R @ (rng.standard_normal(m) + B @ (2.0 * rng.standard_normal(7))))[rows]
        assert smooth_noise_levels(r, R[rows], B) == pytest.approx(_dense_smooth_noise_levels(r, R[rows], B), rel=REL)


def _three_d_with_smooth_error(seed):
    from _support.reference import issue_3d

    rod, q, s, sh = issue_3d(seed)
    q = q.copy()
    q += bench_trust.gp_error(s, NOISE, np.random.default_rng([seed, 17]), dims=3)
    return rod, q, s, sh


@pytest.mark.parametrize("case", ["planar", "three_d"])
def test_fits_with_the_low_rank_smooth_part_equal_those_with_the_dense_one(case, monkeypatch):
    """A real dirac fit (planar: held-out GP seed 202; 3-D registered: GP smooth error, seed 0), both
    with a smooth part detected: the smooth part on the fit's own Jacobian, and the fit's sigmas,
    chosen number of modes and flags with the dense smooth part, equal to 1e-9 relative."""
    rod, q, s, _ = bench_trust.planar_case(NOISE, 202, NOISE, "gp") if case == "planar" else _three_d_with_smooth_error(0)
    calls = []
    fast_part = _estimate._smooth_part

    def recording(*args):
        out = fast_part(*args)
        calls.append((args, out))
        return out

    monkeypatch.setattr(_estimate, "_smooth_part", recording)
    fast = fit_rod(rod, q, s, method="dirac", K=1)
    assert calls and calls[-1][1] is not None  # a smooth part was detected
    for args, out in calls:
        _assert_same_candidates(*args)
        _assert_same_smooth_part(out, _dense_smooth_part(*args))
    monkeypatch.setattr(_estimate, "_smooth_part", _dense_smooth_part)
    dense = fit_rod(rod, q, s, method="dirac", K=1)
    assert fast.converged == dense.converged and fast.determined == dense.determined
    assert fast.extra["smooth"]["n_modes"] == dense.extra["smooth"]["n_modes"]
    for a, b in zip(fast.loads, dense.loads, strict=True):
        assert (a.s, a.magnitude) == (b.s, b.magnitude)
        assert a.s_std == pytest.approx(b.s_std, rel=REL) and a.magnitude_std == pytest.approx(b.magnitude_std, rel=REL)
