"""The smooth error's size under a weak prior (estimator version 9; issues 14 and 15, docs/estimate.md).

Version 8 took the smooth part's level at the REML maximum.  On one camera-bench shape (single-01,
seed 2, tilt 0 deg, k1 -0.15: ``tests/_support/camera_k1_single01_seed2.csv``) that maximum is 3 modes
at 773 um RMS on residuals whose white level is 6.5 um: one whitened component of 5.8 sigma along a
direction the fit absorbs to 5e-5 of its variance, extrapolated into the load's directions; sigma
25 mm and 3.7 N and an accurate load (66.91 mm, 4.20 N against 67 mm, 4.17 N) refused.  Version 9
takes the level and the mode count at the maximum of the posterior with a half-Cauchy prior of
scale ``SMOOTH_PRIOR`` = 10 on the smooth error's RMS over the white level's (the likelihood-ratio
gate unchanged): 8 modes at 24 um, sigma 0.90 mm and 0.18 N.
"""

from pathlib import Path

import numpy as np
import pytest

from crest.estimation import _estimate, estimate_rod, fit_rod
from crest.estimation._covariance import smooth_levels, nested_smooth_spectra
from crest.mechanics import Rod

CASE = Path(__file__).resolve().parents[1] / "_support" / "camera_k1_single01_seed2.csv"
ROD = Rod.circular(L=0.2, diameter=1.4e-3, E=207e9, G=79e9)  # the bench's 200 mm rod (crest.toml [rod])
TRUE_S, TRUE_F = 0.067, 4.17


def _shape():
    d = np.loadtxt(CASE, delimiter=",", comments="#", skiprows=3)
    s, x, z = d.T * 1e-3
    return np.column_stack([x, np.zeros_like(x), z]), s


def _with_prior(prior, fn):
    old = _estimate.SMOOTH_PRIOR
    try:
        _estimate.SMOOTH_PRIOR = prior
        return fn()
    finally:
        _estimate.SMOOTH_PRIOR = old


def test_the_refused_camera_load_is_determined_with_a_reasonable_sigma():
    """Measured: 66.91 +- 0.90 mm, 4.202 +- 0.181 N, 8 modes at 23.9 um (version 8: +- 24.8 mm, +- 3.71 N,
    3 modes at 773 um, not determined).  The bounds: location sigma below 2 mm (the brief) and above the
    error (0.09 mm) and the white-only sigma's scale (0.1 mm); the magnitude's sigma below 10 % of it."""
    q, s = _shape()
    f = estimate_rod(ROD, q, s, method="dirac", n_loads=1)
    ld = f.loads[0]
    assert f.converged and f.determined, f.reason
    assert abs(ld.s - TRUE_S) < 0.3e-3 and abs(ld.magnitude - TRUE_F) < 0.02 * TRUE_F
    assert 0.1e-3 < ld.s_std < 2e-3 and ld.magnitude_std < 0.1 * ld.magnitude
    assert abs(ld.s - TRUE_S) < 2 * ld.s_std and abs(ld.magnitude - TRUE_F) < 2 * ld.magnitude_std
    sm = f.extra["smooth"]
    assert sm["n_modes"] == 8 and sm["sigma_smooth"] == pytest.approx(23.9e-6, rel=0.05)
    # the same data, version 8's level (no prior): the runaway this test is about
    f8 = _with_prior(None, lambda: fit_rod(ROD, q, s, method="dirac", K=1))
    assert f8.extra["smooth"]["n_modes"] == 3 and f8.extra["smooth"]["sigma_smooth"] > 500e-6
    assert f8.loads[0].s_std > 10e-3 and not f8.converged
    # sigma only: the estimate is the same
    assert (f8.loads[0].s, f8.loads[0].magnitude) == (ld.s, ld.magnitude)


def test_auto_k_finds_the_load():
    """``n_loads="auto"`` on the same shape: K = 1 (version 8: K = 0, the load not significant at 3 sigma)."""
    q, s = _shape()
    f = estimate_rod(ROD, q, s, method="dirac", n_loads="auto")
    assert f.extra["auto_K"] == 1 and abs(f.loads[0].s - TRUE_S) < 0.3e-3
    f8 = _with_prior(None, lambda: estimate_rod(ROD, q, s, method="dirac", n_loads="auto"))
    assert f8.extra["auto_K"] == 0


def _spectra(seed, amp_smooth):
    """One linear fit's residual spectra (a quartic absorbs the lowest modes, as a load does) of white + 7-mode errors."""
    rng = np.random.default_rng(seed)
    m = 136
    t = np.linspace(0, 1, m)
    B = np.cos(np.pi * np.arange(7)[None, :] * t[:, None])
    J = np.column_stack([t**k for k in range(5)])
    R = np.eye(m) - J @ np.linalg.pinv(J)
    r = R @ (rng.standard_normal(m) + B @ (amp_smooth * rng.standard_normal(7)))
    return nested_smooth_spectra(r, R, B, (4, 7))


@pytest.mark.parametrize("seed", range(4))
def test_the_prior_lowers_the_level_and_vanishes_when_weak(seed):
    """The posterior's maximum (a prior decreasing in the amplitude) is at a level no higher than the
    likelihood's, its objective is the likelihood there plus the prior's log density, and with the
    prior's scale 1e6 x the amplitude it is the REML maximum (to the grid's refinement, 1e-9 here)."""
    spectra, zz, n = _spectra(seed, 3.0)
    amp = np.array([2.5, 4.0])  # rho^2 / lambda: the mean square of modes 0-3 / 0-6 per unit variance (sigma_ref 1)
    reml = smooth_levels(spectra, zz, n, None)
    for scale in (1.0, 10.0):
        post = smooth_levels(spectra, zz, n, None, prior=(amp, scale))
        for (sw, ss, ll), (sw_p, ss_p, lp) in zip(reml, post):
            assert ss_p <= ss * (1 + 1e-12)
            assert lp <= ll + 1e-12  # the prior's log density is <= 0
        for (sw, ss, ll), (sw_p, ss_p, lp), a, (mu, zt2) in zip(reml, post, amp, spectra):
            lam = ss_p / sw_p
            d = 1.0 + lam * mu  # the profiled likelihood there (smooth_noise_levels' docstring)
            s_w2 = (np.sum(zt2 / d) + zz - np.sum(zt2)) / n
            assert sw_p == pytest.approx(s_w2, rel=1e-12)
            assert lp == pytest.approx(-0.5 * (n * np.log(s_w2) + np.sum(np.log(d))) - np.log1p(lam * a / scale**2), rel=1e-12)
    weak = smooth_levels(spectra, zz, n, None, prior=(amp, 1e6))
    for (sw, ss, ll), (sw_p, ss_p, lp) in zip(reml, weak):
        assert ss_p == pytest.approx(ss, rel=1e-9) and sw_p == pytest.approx(sw, rel=1e-9)
