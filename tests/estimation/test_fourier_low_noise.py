"""Fourier fits on very clean shapes (a few um of noise, e.g. the 200 mm bench's single-07 at 4 um).

Version 6 scaled the L1 weight down with the data's noise below sigma_ref (0.02 mm), which let the
21-term series' own misfit split the lobe, and its covariance's effective parameter count was a trace
through directions given ~1e300 variance: sigma 5e-147 m (or 46 um, 11x the data's 4 um), the load
"not determined" or the fit rejected.  Shapes from the independent reference solver, seeds held out.
"""

import numpy as np
import pytest
from _support.reference import issue_planar

from crest.estimation import fit_rod
from crest.estimation._covariance import inverse_split as _inverse_split
from crest.estimation._covariance import inverse_split_rows as _inverse_split_rows

S, F = 0.173, 1.0


@pytest.mark.parametrize("noise, seed", [(2e-6, 101), (4e-6, 102)])
def test_clean_data_give_an_accepted_fit_and_an_honest_sigma(noise, seed):
    rod, q, s, _ = issue_planar(noise, seed)
    fit = fit_rod(rod, q, s, method="fourier", K=1)
    ld = fit.loads[0]
    # the residual noise level: finite, and the residuals' own (above their RMS, near the data's noise);
    # measured 2.97 / 4.87 um for 2.07 / 4.68 um (version 6: 23 / 49 um)
    assert np.isfinite(fit.sigma) and fit.sigma >= 0.95 * fit.rms
    assert 0.5 * fit.extra["noise_data"] <= fit.sigma <= 3 * fit.extra["noise_data"]
    assert fit.converged and fit.determined, fit.message
    assert abs(ld.s - S) <= 3e-3 and abs(ld.magnitude - F) <= 0.05 * F  # measured 0.04 / 0.12 mm, 0.9 / 1.1 %
    assert 0 < ld.s_std < 5e-3 and 0 < ld.magnitude_std < 0.1  # version 6: 1e140
    assert abs(ld.s - S) <= 2 * ld.s_std and abs(ld.magnitude - F) <= 2 * ld.magnitude_std


def test_noisy_data_sigma_is_positive_and_near_the_noise():
    rod, q, s, _ = issue_planar(0.1e-3, 103)
    fit = fit_rod(rod, q, s, method="fourier", K=1)
    assert np.isfinite(fit.sigma) and fit.sigma >= 0.95 * fit.rms > 0
    assert fit.sigma == pytest.approx(fit.extra["noise_data"], rel=0.3)


def test_inverse_from_rows_matches_the_normal_equations_and_survives_their_rounding():
    rng = np.random.default_rng(0)
    R = rng.standard_normal((60, 8)) * np.logspace(0, 3, 8)
    res, unres = _inverse_split_rows(R)
    assert np.allclose(res, np.linalg.inv(R.T @ R), rtol=1e-9) and not unres.any()
    # a direction at 1e-9 of the others: its normal-matrix eigenvalue (1e-18) is rounding, its
    # singular value is not; the rows resolve it, the normal equations give it 1e300
    Q, _ = np.linalg.qr(rng.standard_normal((60, 8)))
    V, _ = np.linalg.qr(rng.standard_normal((8, 8)))
    R = (Q * np.r_[np.ones(7), 1e-9]) @ V.T  # the weak direction V[:, 7] mixes all columns
    res, unres = _inverse_split_rows(R)
    assert not unres.any() and V[:, 7] @ res @ V[:, 7] == pytest.approx(1e18, rel=1e-6)
    assert _inverse_split(R.T @ R)[1].any()
