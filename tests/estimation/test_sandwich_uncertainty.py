"""Each row's own error level (HC3 sandwich) in the rod estimator's sigma (docs/estimate.md, Uncertainty).

On the virtual bench the segmented base point is 25-55 um off the interior
centreline's offset (3-8 interior sigmas) at a point of leverage 0.15-0.5; a
sigma that gives every row the interior's noise level under-covers.  Here: a
planar 200 mm rod, 1 N at 120 mm, 74 points (the bench's 200 mm count), interior
i.i.d. noise 5 um (the segmentation's per-seed noise, ~4 um), base and tip
points with 30 um errors, redrawn for every one of 150 shapes.
"""

import numpy as np
import pytest

from crest.estimation import _estimate, fit_rod
from crest.estimation._covariance import inverse_psd
from crest.estimation._estimate import sandwich_covariance
from crest.mechanics import PointLoads, Rod, solve_cantilever

N_DRAWS = 150


def _z_scores(n_draws=N_DRAWS, interior=5e-6, anchors=30e-6):
    """|error| / sigma of (location, magnitude, |n0|) for ``n_draws`` noisy shapes, (n_draws, 3)."""
    rod = Rod.circular(L=0.2, diameter=1.4e-3, E=207e9, G=79e9)
    res = solve_cantilever(rod, [(PointLoads(s=np.array([0.12]), F=np.array([[1.0, 0, 0]])), np.zeros(0))])
    s = np.linspace(0.0, 0.2, 74)
    q0 = res.solution.positions_at(s)[0]
    q0[:, 1] = 0.0
    n0 = float(np.linalg.norm(res.n0[0]))
    rng = np.random.default_rng(0)
    z = []
    for _ in range(n_draws):
        q = q0.copy()
        q[:, [0, 2]] += interior * rng.standard_normal((len(s), 2))
        q[0, [0, 2]] += anchors * rng.standard_normal(2)
        q[-1, [0, 2]] += anchors * rng.standard_normal(2)
        f = fit_rod(rod, q, s, method="dirac", K=1)
        ld = f.loads[0]
        z.append((abs(ld.s - 0.12) / ld.s_std, abs(ld.magnitude - 1.0) / ld.magnitude_std, abs(np.linalg.norm(f.n0) - n0) / f.resultant_std))
    return np.array(z)


def test_sigma_covers_noisy_end_anchors():
    """1-sigma coverage of location, magnitude and resultant over 150 draws is ~68 %.

    Measured: 67 / 68 / 68 % (RMS |z| 0.94 / 0.97 / 0.97); with one noise level for
    all rows (``SANDWICH = False``) 59 / 51 / 51 % (RMS |z| 1.16 / 1.26 / 1.26).
    Bounds: 68 % +- 10 %, 2.6 binomial sd (3.8 % for n = 150); RMS |z| within
    0.85-1.15 (its sampling sd ~0.06).
    """
    z = _z_scores()
    cover = np.mean(z <= 1, axis=0)
    assert np.all(cover >= 0.58) and np.all(cover <= 0.78), cover
    rms = np.sqrt(np.mean(z**2, axis=0))
    assert np.all(rms >= 0.85) and np.all(rms <= 1.15), rms


def test_sandwich_does_not_inflate_iid_noise():
    """Anchors as noisy as the interior (5 um everywhere): still ~68 %, no blanket inflation.

    Measured 63 / 69 / 69 % (RMS |z| 1.06 / 1.03 / 1.03); the same bounds as above.
    """
    z = _z_scores(anchors=5e-6)
    cover = np.mean(z <= 1, axis=0)
    assert np.all(cover >= 0.58) and np.all(cover <= 0.78), cover
    rms = np.sqrt(np.mean(z**2, axis=0))
    assert np.all(rms >= 0.85) and np.all(rms <= 1.15), rms


def test_old_sigma_under_covers(monkeypatch):
    """Guard that the case shows the effect: one noise level for every row under-covers.

    Magnitude and resultant below the bound of the test above (measured 51 %), RMS |z|
    above its bound (measured 1.26); the location is hit less (59 %, 1.16).
    """
    monkeypatch.setattr(_estimate, "SANDWICH", False)
    z = _z_scores()
    assert np.all(np.mean(z[:, 1:] <= 1, axis=0) < 0.58)
    assert np.all(np.sqrt(np.mean(z[:, 1:] ** 2, axis=0)) > 1.15)


def test_sandwich_is_the_model_covariance_at_the_model_noise_level():
    """Rows whose leverage-corrected residuals are exactly at the level ``s2 infl`` (interior)
    and ``s2 infl`` (anchors) give ``cov infl`` (+ the prior part); a noisy anchor adds
    ``(e^2 - s2 infl)`` through ``cov``; a quiet one is floored at the interior level."""
    rng = np.random.default_rng(1)
    m, n, n_int = 12, 3, 8
    Jd = rng.standard_normal((m, n))
    s2, infl = 0.5, 1.4
    B = Jd.T @ Jd / s2  # no prior
    cov = np.linalg.inv(B)
    h = np.einsum("ij,jk,ik->i", Jd, cov, Jd) / s2
    assert np.all(h < 0.95)  # no row at the 1 - h floor, so the exact formulas below apply
    r = np.sqrt(s2) * (1 - h)  # |r / (1 - h)| = sqrt(s2) for every row
    Z = np.zeros((n, n))
    assert sandwich_covariance(Jd, r, n_int, B, Z, s2, infl) == pytest.approx(cov * infl, rel=1e-12)
    quiet = r.copy()
    quiet[n_int:] = 0.0  # anchors with zero residual: floored at s2 infl, the same answer
    assert sandwich_covariance(Jd, quiet, n_int, B, Z, s2, infl) == pytest.approx(cov * infl, rel=1e-12)
    noisy = r.copy()
    noisy[n_int] = 3.0 * (1 - h[n_int])  # one anchor 3 whitened units off after the correction
    g = cov @ Jd[n_int]
    extra = np.outer(g, g) * (9.0 - s2 * infl) / s2**2
    assert sandwich_covariance(Jd, noisy, n_int, B, Z, s2, infl) == pytest.approx(cov * infl + extra, rel=1e-12)
    # with a prior: at v = s2 (infl = 1) the sandwich is the model covariance itself
    Jp = np.diag([2.0, 0.5, 1.0])
    Bp = Jd.T @ Jd / s2 + Jp.T @ Jp
    covp = np.linalg.inv(Bp)
    hp = np.einsum("ij,jk,ik->i", Jd, covp, Jd) / s2
    assert sandwich_covariance(Jd, np.sqrt(s2) * (1 - hp), n_int, Bp, Jp.T @ Jp, s2, 1.0) == pytest.approx(covp, rel=1e-12)


def test_sandwich_keeps_unresolved_directions_unbounded():
    """Two parameters the data see only in one combination (column 1 = 2 x column 0, e.g. a
    third load the data do not need) keep the model's ~1e300 variance times ``infl``; a plain
    sandwich ``G^T G`` with ``G = J B^-1`` overflows to inf there (checked below)."""
    rng = np.random.default_rng(2)
    Jd = rng.standard_normal((12, 3))
    Jd[:, 1] = 2.0 * Jd[:, 0]
    s2, infl = 0.5, 1.3
    B = Jd.T @ Jd / s2
    C = sandwich_covariance(Jd, rng.standard_normal(12), 8, B, np.zeros((3, 3)), s2, infl)
    assert np.all(np.isfinite(C))
    assert C[0, 0] > 1e250 and C[1, 1] > 1e250
    # the unresolved part dominates every entry here (as in the model covariance): equal to 1e-9
    assert C == pytest.approx(inverse_psd(B) * infl, rel=1e-9)
    G = Jd @ inverse_psd(B)
    with np.errstate(over="ignore", invalid="ignore"):
        assert not np.all(np.isfinite(G.T @ G))
