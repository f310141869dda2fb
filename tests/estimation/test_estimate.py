"""The estimator on shapes with known loads (unit level: solved shapes + i.i.d. noise).

Tolerances: at sigma = 0.02 mm the Cramer-Rao bound on these cases is ~0.5 mm in
location and ~1 % in magnitude (estimation notes); the bounds below are 2-4x
that, or 4 reported sigmas, so a correct estimator passes and a biased one fails.
"""

import numpy as np
import pytest

from crest.estimation import estimate_rod, fit_rod


def _check(fit, truth_s_mm, truth_F, loc_tol_mm, mag_tol_N):
    assert fit.converged, fit.message
    assert len(fit.loads) == len(truth_s_mm)
    for ld, s0, F0 in zip(fit.loads, truth_s_mm, truth_F):
        assert abs(ld.s * 1e3 - s0) < max(loc_tol_mm, 4 * ld.s_std * 1e3)
        assert abs(ld.magnitude - abs(F0)) < max(mag_tol_N, 4 * ld.magnitude_std)


def test_dirac_single_load(shape_factory):
    rod, q, s, _ = shape_factory(0.2, [99.0], [4.29], 98, seed=1)  # Table 3.2 test 3
    fit = fit_rod(rod, q, s, method="dirac", K=1)
    _check(fit, [99.0], [4.29], 1.0, 0.05)
    # RMS of the fit ~ the noise (0.02 mm) with 95 of 98 points' degrees of freedom left
    assert fit.rms == pytest.approx(2e-5, rel=0.25)


def test_dirac_double_load_and_resultant(shape_factory):
    rod, q, s, R = shape_factory(0.3, [173.0, 275.0], [3.2, -0.6], 134, seed=2)
    fit = fit_rod(rod, q, s, method="dirac", K=2)
    _check(fit, [173.0, 275.0], [3.2, 0.6], 1.5, 0.05)
    assert abs(np.linalg.norm(fit.n0) - R) < max(0.02, 4 * fit.resultant_std)


def test_gaussian_matches_the_point_load(shape_factory):
    rod, q, s, _ = shape_factory(0.2, [133.0], [3.15], 98, seed=3)
    fit = fit_rod(rod, q, s, method="gaussian", K=1)
    _check(fit, [133.0], [3.15], 1.5, 0.08)


def test_fourier_peak_and_resultant(shape_factory):
    """N = 21 with the L1-reweighted fit: the main lobe sits on the point load.

    Dissertation (real rods, unregularized): 6 mm and 0.30 N; the issue asks 4 mm and 0.15 N
    on the bench.  On this i.i.d. case the fit gets ~0.5 mm and ~0.02 N; allow 3 mm, 0.1 N.
    """
    rod, q, s, R = shape_factory(0.3, [182.0], [1.35], 134, seed=4)
    fit = fit_rod(rod, q, s, method="fourier", K=1)
    assert fit.converged, fit.message
    assert abs(fit.loads[0].s * 1e3 - 182.0) < 3.0
    assert abs(fit.loads[0].magnitude - 1.35) < 0.1
    assert abs(np.linalg.norm(fit.n0) - R) < 0.1


def test_lm_and_ekf_agree_within_sigma(shape_factory):
    rod, q, s, _ = shape_factory(0.2, [123.0], [2.32], 98, seed=6)
    lm = fit_rod(rod, q, s, method="dirac", K=1, solver="lm")
    ekf = fit_rod(rod, q, s, method="dirac", K=1, solver="ekf")
    assert lm.converged and ekf.converged
    a, b = lm.loads[0], ekf.loads[0]
    # the same least-squares minimum: far closer than one sigma (0.1 sigma allowed)
    assert abs(a.s - b.s) < 0.1 * a.s_std
    assert abs(a.magnitude - b.magnitude) < 0.1 * a.magnitude_std
    assert b.s_std == pytest.approx(a.s_std, rel=0.05)


@pytest.mark.parametrize("s_mm,F,K", [([171.0], [0.88], 1), ([92.0, 168.0], [6.3, -1.5], 2)])
def test_auto_k(shape_factory, s_mm, F, K):
    L = 0.2
    rod, q, s, _ = shape_factory(L, s_mm, F, 98, seed=7)
    fit = estimate_rod(rod, q, s, method="dirac", n_loads="auto")
    assert fit.extra["auto_K"] == K
    assert len(fit.loads) == K


def test_uncertainty_is_calibrated_over_noise_draws(shape_factory):
    """With i.i.d. noise the reported 1-sigma covers the truth ~68 % of the time."""
    inside = []
    for seed in range(16):
        rod, q, s, _ = shape_factory(0.3, [100.0], [4.43], 134, seed=100 + seed)
        fit = fit_rod(rod, q, s, method="dirac", K=1)
        ld = fit.loads[0]
        inside += [abs(ld.s * 1e3 - 100.0) <= ld.s_std * 1e3, abs(ld.magnitude - 4.43) <= ld.magnitude_std]
    # 32 Bernoulli(0.68) draws: mean 0.68, sd 0.08; 0.40-0.93 is +-3.5 sd
    assert 0.40 <= np.mean(inside) <= 0.93


def test_near_base_load_reports_large_sigma(shape_factory):
    """A load 8 mm from the clamp bends only the first points: its sigma must say so."""
    rod, q, s, _ = shape_factory(0.2, [8.0], [2.0], 98, seed=9)
    near = fit_rod(rod, q, s, method="dirac", K=1).loads[0]
    rod, q, s, _ = shape_factory(0.2, [150.0], [2.0], 98, seed=9)
    far = fit_rod(rod, q, s, method="dirac", K=1).loads[0]
    assert near.magnitude_std > 10 * far.magnitude_std


def _peaks_by_location(P, phys, cov, idx, K, L):
    from crest.estimation._estimate import _fourier_peaks

    return sorted(_fourier_peaks(P, phys, cov, idx, K, L)[0], key=lambda t: t[1])


def test_fourier_peak_location_sigma_is_the_delta_method(shape_factory):
    """The peak's location sigma is the linear propagation of the coefficient covariance.

    With ``cov = u u^T`` (``u`` a 1-sigma draw of the fit's covariance) the reported
    sigma is ``|d centroid / d c . u|``; compared with a central difference along
    ``u`` (a 0.001-sigma step: the centroid is smooth in c, measured agreement 0.1 %;
    2 % allowed.  0.1 sigma along the prior-only directions, variances ~1e4, moved the
    lobe's cuts: 6 of 12 draws off by 30-300 % with the same covariance).
    """
    rod, q, s, _ = shape_factory(0.3, [182.0], [1.35], 134, seed=4)
    fit = fit_rod(rod, q, s, method="fourier", K=1)
    P, phys, idx, L = fit.problem, fit.extra["phys"], fit.extra["idx"], rod.L
    w, V = np.linalg.eigh(fit.cov_phys)
    u = V @ (np.sqrt(np.clip(w, 0, None)) * np.random.default_rng(0).standard_normal(len(idx)))
    zero = np.zeros_like(fit.cov_phys)
    lin = _peaks_by_location(P, phys, np.outer(u, u), idx, 1, L)[0]
    eps = 1e-3
    hi = _peaks_by_location(P, phys + eps * u, zero, idx, 1, L)[0]
    lo = _peaks_by_location(P, phys - eps * u, zero, idx, 1, L)[0]
    assert lin[3] == pytest.approx(abs(hi[1] - lo[1]) / (2 * eps), rel=0.02)


def test_fourier_uncertainty_over_noise_draws(shape_factory):
    """Fourier N = 21: the 1-sigma of peak locations and magnitudes covers the truth.

    Three single loads of Table 3.2 (300 mm: 173 mm / 0.99 N and 100 mm / 4.43 N;
    200 mm: 123 mm / 2.32 N), five noise draws each.  Measured: locations 80 %,
    magnitudes 53 % (47 % without the load-model discrepancy: the large load near the
    base is represented by the 21-term series ~3 % high, beyond its noise sigma; the
    d^2 / 3 term covers it at 2 sigma, not 1: see docs/estimate.md).  30 Bernoulli
    draws: 0.40-0.93 as in the dirac test.
    """
    inside = []
    for L, s_mm, F in [(0.3, 173.0, 0.99), (0.2, 123.0, 2.32), (0.3, 100.0, 4.43)]:
        for seed in range(5):
            rod, q, s, _ = shape_factory(L, [s_mm], [F], 134, seed=200 + seed)
            ld = fit_rod(rod, q, s, method="fourier", K=1).loads[0]
            inside += [abs(ld.s * 1e3 - s_mm) <= ld.s_std * 1e3, abs(ld.magnitude - F) <= ld.magnitude_std]
    assert 0.40 <= np.mean(inside) <= 0.93
