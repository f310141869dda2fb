"""The Fourier peak's sigma includes the series' own load-model bias (docs/estimate.md, Uncertainty)."""

import numpy as np
import pytest

from crest.estimation import _estimate, fit_rod


def test_fourier_sigma_covers_the_series_bias_near_the_base(shape_factory, monkeypatch):
    """Table 3.2 test 12 (300 mm rod, 4.43 N at 100 mm), 134 points, 0.02 mm i.i.d. noise.

    The 21-term series puts ~3 % too much force in the peak's lobe (measured: 4.57 N;
    the noise sigma alone 0.037 N, so the peak is 3.7 sigma away).  The point load
    refitted on the Fourier curve finds the bias (measured d = 0.14 N); the load is reported
    at the midpoint of the two (issue 15: 4.50 N) with ``sqrt(max(sigma, sigma_crb)^2 + d^2 / 12)``
    (measured 0.054 N): the truth within 2 sigma (measured 1.2).
    """
    rod, q, s, _ = shape_factory(0.3, [100.0], [4.43], 134, seed=0)
    fit = fit_rod(rod, q, s, method="fourier", K=1)
    ld = fit.loads[0]
    err = abs(ld.magnitude - 4.43)
    assert err <= 2 * ld.magnitude_std
    (disc,) = fit.extra["fourier_discrepancy"]
    # the discrepancy is the bias, not noise: the point load refitted on the Fourier curve
    # is within 0.05 N of the truth (measured 0.003 N; the peak itself is 0.14 N off)
    assert abs(disc["F_point"] - 4.43) < 0.05
    assert disc["d_F"] == pytest.approx(disc["F_peak"] - disc["F_point"])
    assert abs(disc["F_peak"] - 4.43) > 0.1
    # the midpoint, and its sigmas from the parts
    assert ld.magnitude == pytest.approx(0.5 * (disc["F_peak"] + disc["F_point"]))
    assert ld.s == pytest.approx(0.5 * (disc["s_peak"] + disc["s_point"]))
    assert ld.magnitude_std == pytest.approx(np.sqrt(max(disc["F_stat"], disc["F_crb"]) ** 2 + disc["d_F"] ** 2 / 12))
    assert ld.s_std == pytest.approx(np.sqrt(max(disc["s_stat"], disc["s_crb"]) ** 2 + disc["d_s"] ** 2 / 12))
    assert disc["s_stat"] == pytest.approx(fit.extra["fourier_stat_s_std"][0])
    # the point loads reproduce the Fourier curve within half the data's noise (0.02 mm; measured 0.0064 mm)
    assert disc["rms_point"] < 0.01e-3
    monkeypatch.setattr(_estimate, "FOURIER_DISCREPANCY", False)
    stat = fit_rod(rod, q, s, method="fourier", K=1).loads[0]
    assert stat.s_std == pytest.approx(disc["s_stat"]) and stat.magnitude == pytest.approx(disc["F_peak"])
    # without the term this case is not covered (guards that the case shows the bias)
    assert abs(stat.magnitude - 4.43) > 2 * stat.magnitude_std
    # the previous rule (the peak, d^2 / 3) is kept behind FOURIER_MIDPOINT = False
    monkeypatch.setattr(_estimate, "FOURIER_DISCREPANCY", True)
    monkeypatch.setattr(_estimate, "FOURIER_MIDPOINT", False)
    peak = fit_rod(rod, q, s, method="fourier", K=1).loads[0]
    assert peak.magnitude == pytest.approx(disc["F_peak"])
    assert peak.magnitude_std == pytest.approx(np.sqrt(disc["F_stat"] ** 2 + disc["d_F"] ** 2 / 3))
