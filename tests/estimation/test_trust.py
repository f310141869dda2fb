"""Estimates you can trust on shapes crest did not make (issue 15; benchmarks/bench_trust.py has the full tables).

Shapes from the independent reference (tests/_support/reference.py: scipy DOP853 at rtol 1e-10),
300 mm spring-steel rod, 1 N at 173 mm, 134 points.  Seeds here are held out from the tuning
(seeds 0-3 chose the Fourier weight and the location rule).
"""

import numpy as np
import pytest
from _support.reference import ISSUE_ROD, issue_3d, issue_planar, measure, solve_reference

from crest.estimation import fit_rod
from crest.estimation._estimate import undetermined_reason
from crest.mechanics import Rod

S, F = 0.173, 1.0


@pytest.mark.parametrize("noise, loc_tol, mag_tol", [(0.1e-3, 3e-3, 0.05), (0.2e-3, 6e-3, 0.10)])
def test_fourier_planar_accuracy_at_real_noise_levels(noise, loc_tol, mag_tol):
    """Acceptance, reduced to two held-out seeds: location within 3 / 6 mm, magnitude 0.05 / 0.10 N
    (before the noise-scaled weight: 7.6 / 16.6 mm mean over 4 seeds)."""
    for seed in (101, 102):
        rod, q, s, _ = issue_planar(noise, seed)
        fit = fit_rod(rod, q, s, method="fourier", K=1)
        ld = fit.loads[0]
        assert fit.converged and fit.determined
        assert abs(ld.s - S) <= loc_tol
        assert abs(ld.magnitude - F) <= mag_tol
        # honest sigmas: the truth within 2 sigma (the location's includes the point-load bound)
        assert abs(ld.s - S) <= 2 * ld.s_std
        assert abs(ld.magnitude - F) <= 2 * ld.magnitude_std


def test_the_issue_3d_registered_case():
    """The issue's exact data: base registration off by 0.5 mm / 1 deg, 0.05 mm noise, 1.0 N at 173 mm
    (30 deg out of the image plane).  Was 6.17 +- 15.2 N at 265.3 +- 1.6 mm with converged = true."""
    rod, q, s, _ = issue_3d(seed=0)
    fit = fit_rod(rod, q, s, method="fourier", K=1)
    ld = fit.loads[0]
    ok = abs(ld.s - S) <= 3e-3 and abs(ld.magnitude - F) <= 0.05
    assert ok or not fit.converged, f"confident wrong answer: {ld.magnitude:.3f} N at {ld.s * 1e3:.1f} mm"
    assert ok  # measured: 172.2 +- 0.8 mm, 1.010 +- 0.020 N
    # the force's direction: 30 deg out of the image plane (local frame ~ base frame near the load's side)
    assert ld.F[1] / np.hypot(ld.F[0], ld.F[1]) == pytest.approx(0.5, abs=0.05)


def test_dirac_on_independent_shapes_is_not_worse():
    """Dirac: the issue's 0.42 / 0.83 mm mean location error at 0.1 / 0.2 mm noise (bound-limited)."""
    for noise, tol in ((0.1e-3, 1.5e-3), (0.2e-3, 3e-3)):
        errs = []
        for seed in (101, 102, 103):
            rod, q, s, _ = issue_planar(noise, seed)
            fit = fit_rod(rod, q, s, method="dirac", K=1)
            assert fit.converged and fit.determined
            errs.append(abs(fit.loads[0].s - S))
        assert np.mean(errs) <= tol


def test_a_load_the_data_do_not_determine_is_flagged():
    """Two point loads on a one-load shape: the second is noise, within 3 sigma of zero -> not determined."""
    rod, q, s, _ = issue_planar(0.1e-3, 104)
    fit = fit_rod(rod, q, s, method="dirac", K=2)
    if any(ld.magnitude < 3 * ld.magnitude_std for ld in fit.loads):
        assert not fit.determined and not fit.converged
        assert "within 3 sigma of zero" in fit.reason and fit.reason in fit.message
    one = fit_rod(rod, q, s, method="dirac", K=1)
    assert one.determined and undetermined_reason(one) is None


def test_undetermined_reasons_on_a_stub():
    class _Ld:
        def __init__(self, s, m, ss, ms):
            self.s, self.magnitude, self.s_std, self.magnitude_std = s, m, ss, ms

    class _Fit:
        method = "dirac"

        class problem:
            class rod:
                L = 0.3

        loads = [_Ld(0.1, 6.17, 1e-3, 15.2)]

    assert "within 3 sigma" in undetermined_reason(_Fit)
    _Fit.loads = [_Ld(0.1, 1.0, 0.05, 0.01)]
    assert "location sigma" in undetermined_reason(_Fit)
    _Fit.loads = [_Ld(0.1, 1.0, 1e-3, 0.01)]
    assert undetermined_reason(_Fit) is None


@pytest.mark.parametrize("what", ["E +5 %", "scale +1 %"])
def test_model_mismatch_E_and_camera_scale(what):
    """E 5 % off scales the force by ~5 % (EI / L^2 sets the force scale) and leaves the location;
    a 1 % camera scale moves the location ~1 %.  Reduced: dirac, 2 seeds at 0.05 mm noise."""
    base = solve_reference(ISSUE_ROD, [(S, [F, 0, 0])])
    for seed in (105, 106):
        q, s = measure(base, 134, noise=0.05e-3, seed=seed)
        rod = ISSUE_ROD.crest()
        nominal = fit_rod(rod, q, s, method="dirac", K=1).loads[0]
        if what == "E +5 %":
            rod = Rod.circular(L=ISSUE_ROD.L, diameter=ISSUE_ROD.diameter, E=1.05 * ISSUE_ROD.E, G=ISSUE_ROD.G)
        else:
            q, s = 1.01 * q, 1.01 * s
        ld = fit_rod(rod, q, s, method="dirac", K=1).loads[0]
        if what == "E +5 %":
            # the shape depends on F / EI: the force is 5 % high, the location unchanged
            assert ld.magnitude / nominal.magnitude == pytest.approx(1.05, rel=2e-3)
            assert abs(ld.s - nominal.s) < 0.05e-3
        else:
            # a 1 % longer image of the 300 mm rod: the fit stays within ~1 mm and a few % of the nominal
            # (measured on seed 105: +0.33 mm; bench_trust.py --mismatch has the table)
            assert abs(ld.s - nominal.s) < 1.0e-3
            assert ld.magnitude / nominal.magnitude == pytest.approx(1.0, abs=0.05)


def test_unique_rows_keeps_first_appearance():
    """The hashed row dedup of the batched evaluation (issue 15 speed) maps every row back."""
    from crest.estimation._rod_problem import _unique_rows

    A = np.array([[1.0, 2.0], [0.0, 0.0], [1.0, 2.0], [3.0, 4.0], [0.0, 0.0]])
    u, inv = _unique_rows(A)
    assert u.shape == (3, 2) and np.array_equal(u[inv], A) and list(inv) == [0, 1, 0, 2, 1]


def test_fourier_midpoint_between_peak_and_point_load():
    """Version 6: a Fourier peak is reported half-way to its point-load refit, sigma from the parts."""
    rod, q, s, _ = issue_planar(0.1e-3, 110)
    fit = fit_rod(rod, q, s, method="fourier", K=1)
    ld, (d,) = fit.loads[0], fit.extra["fourier_discrepancy"]
    assert ld.s == pytest.approx(0.5 * (d["s_peak"] + d["s_point"]))
    assert ld.s_std == pytest.approx(np.sqrt(max(d["s_stat"], d["s_crb"]) ** 2 + d["d_s"] ** 2 / 12))
    assert abs(ld.s - S) <= 2 * ld.s_std and abs(ld.magnitude - F) <= 2 * ld.magnitude_std
