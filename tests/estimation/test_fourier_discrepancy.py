"""The Fourier peak's sigma includes the series' own load-model bias (docs/estimate.md, Uncertainty)."""

import numpy as np
import pytest

from crest.estimation import _estimate, fit_rod


def test_fourier_sigma_covers_the_series_bias_near_the_base(shape_factory, monkeypatch):
    """Table 3.2 test 12 (300 mm rod, 4.43 N at 100 mm), 134 points, 0.02 mm i.i.d. noise.

    The 21-term series puts ~3 % too much force in the peak's lobe (measured: 4.57 N;
    the noise sigma alone 0.035 N, so the truth is 3.8 sigma away).  The point load
    refitted on the Fourier curve finds the bias (measured d = 0.14 N); with
    ``sqrt(sigma^2 + d^2 / 3)`` the truth is within 2 sigma (measured 1.6).
    """
    rod, q, s, _ = shape_factory(0.3, [100.0], [4.43], 134, seed=0)
    fit = fit_rod(rod, q, s, method="fourier", K=1)
    ld = fit.loads[0]
    err = abs(ld.magnitude - 4.43)
    assert err <= 2 * ld.magnitude_std
    (disc,) = fit.extra["fourier_discrepancy"]
    # the discrepancy is the bias, not noise: the point load refitted on the Fourier curve
    # is within 0.05 N of the truth (measured 0.01 N; the peak itself is 0.14 N off)
    assert abs(disc["F_point"] - 4.43) < 0.05
    assert disc["d_F"] == pytest.approx(ld.magnitude - disc["F_point"])
    # the point loads reproduce the Fourier curve within half the data's noise (0.02 mm; measured 0.0065 mm)
    assert disc["rms_point"] < 0.01e-3
    # no blanket inflation: d / sqrt(3) leaves the sigma below the error (measured 0.088 vs 0.136 N)
    assert ld.magnitude_std < err
    # the location sigma adds the point-load bound and the location discrepancy (issue 15)
    assert ld.s_std == pytest.approx(np.sqrt(fit.extra["fourier_stat_s_std"][0] ** 2 + disc["s_crb"] ** 2 + disc["d_s"] ** 2 / 3))
    monkeypatch.setattr(_estimate, "FOURIER_DISCREPANCY", False)
    stat = fit_rod(rod, q, s, method="fourier", K=1).loads[0]
    assert stat.s_std == pytest.approx(fit.extra["fourier_stat_s_std"][0]) and stat.magnitude == ld.magnitude
    # without the term this case is not covered (guards that the case shows the bias)
    assert err > 2 * stat.magnitude_std
    assert ld.magnitude_std == pytest.approx(np.sqrt(stat.magnitude_std**2 + disc["d_F"] ** 2 / 3))
