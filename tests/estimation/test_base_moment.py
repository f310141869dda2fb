"""The contract-2 base moment on the load-0 row: a rod's m(0) against known solutions.

Convention (docs/estimate.md): ``mx/my/mz_Nmm`` is the internal moment m(0) at the clamp, in the
base frame, with the same sign as the base force n(0) of ``fx/fy/fz_N``: the wrench the loads
put on the clamp (the resultant of the loads and their moment about the rod's base), the
reaction's negative.  A force +F x at s = a of a straight rod along z gives
m0 = (a z) x (F x) = +F a y.
"""

import numpy as np
import pytest

from crest.estimation import fit_rod
from crest.mechanics import PointLoads, solve_cantilever
from crest.pipeline.estimate_rod import fit_rows

from .conftest import measured_shape, rod_of


def _solved(L, loads_mm_N, steps=192):
    rod = rod_of(L)
    s_l = np.array([a for a, _ in loads_mm_N]) * 1e-3
    F = np.zeros((len(s_l), 3))
    F[:, 0] = [f for _, f in loads_mm_N]
    return rod, solve_cantilever(rod, [(PointLoads(s=s_l, F=F), np.zeros(0))], steps=steps)


def test_small_load_base_moment_is_F_times_a():
    # Euler-Bernoulli: 0.02 N at 120 mm of the 200 mm, EI = 0.039 N m^2 rod deflects the load
    # point by F a^3 / 3 EI = 0.3 mm; the moment arm shortens by ~ (slope)^2 a / 3 ~ 1.4e-6
    # relative and the backbone's stretch/shear are 1e-9: |m0| = F a far within 1e-3.
    # The shape is the solution plus 5 nm of noise (something for the fit's noise check to
    # compare with): the fit's magnitude sigma is then 1.4e-4 relative (measured), so 1e-3
    # against the true F a is 7 sigma; against the fit's own F a the deflected arm is all.
    F, a = 0.02, 120.0
    rod, q, s, _ = measured_shape(0.2, [a], [F], 98, sigma=5e-9, seed=3)
    fit = fit_rod(rod, q, s, method="dirac", K=1)
    assert fit.converged, fit.message
    rows, _, _ = fit_rows("c", fit, rod.L)
    base = rows[0]
    assert base["load"] == 0
    m = np.array([base["mx_Nmm"], base["my_Nmm"], base["mz_Nmm"]])
    assert np.linalg.norm(m) == pytest.approx(F * a, rel=1e-3)  # N mm
    ld = rows[1]
    assert np.linalg.norm(m) == pytest.approx(ld["magnitude_N"] * ld["s_mm"], rel=1e-5)
    # the sign: +x force at +z arm -> +y moment (right-handed, the same sense as n0 = +F x)
    assert m[1] == pytest.approx(F * a, rel=1e-3) and base["fx_N"] == pytest.approx(F, rel=1e-3)
    assert abs(m[0]) < 1e-6 * F * a and abs(m[2]) < 1e-6 * F * a  # planar fit: exactly in-plane
    for r in rows[1:]:  # the load rows carry no moment
        assert np.isnan(r["mx_Nmm"]) and np.isnan(r["my_Nmm"]) and np.isnan(r["mz_Nmm"])


def test_large_loads_base_moment_is_the_loads_moment_on_the_solved_shape():
    # two loads of the dissertation's size (the 300 mm rod sags ~100 mm): F a is far off
    # (the arms shorten), but m(0) = sum_k (p(a_k) - p(0)) x F_k exactly, F_k the local-normal
    # forces turned with the rod: the mechanics' m0 meets it to round-off (measured 8e-15).
    # The fit (20 um noise) recovers the loads to ~1 % (test_estimate.py), its m0 the true one
    # to 0.05 % (measured): 1 % is the bound.  With its own loads on its own curve (fits rows
    # 0.5 mm apart, interpolated linearly: h^2 kappa / 8 ~ 1e-7 m against 100 mm arms) its
    # m0 agrees to 1e-6 relative (measured 6e-9).
    L, loads = 0.3, [(173.0, 3.2), (275.0, -0.6)]
    rod, sol = _solved(L, loads)
    assert sol.converged[0]
    p = sol.solution.positions_at(np.array([a * 1e-3 for a, _ in loads]))[0]
    p0 = sol.solution.positions_at(np.array([0.0]))[0, 0]
    R = [sol.solution.R[0, np.argmin(np.abs(sol.solution.s[0] - a * 1e-3))] for a, _ in loads]
    Fw = [Rk @ np.array([f, 0.0, 0.0]) for Rk, (_, f) in zip(R, loads)]
    m_true = sum(np.cross(pk - p0, Fk) for pk, Fk in zip(p, Fw))
    np.testing.assert_allclose(sol.m0[0], m_true, rtol=1e-9, atol=1e-12)  # the mechanics' m0 itself

    rod, q, s, _ = measured_shape(L, [a for a, _ in loads], [f for _, f in loads], 134, seed=2)
    fit = fit_rod(rod, q, s, method="dirac", K=2)
    assert fit.converged, fit.message
    rows, fits, _ = fit_rows("c", fit, rod.L)
    m = np.array([rows[0][k] for k in ("mx_Nmm", "my_Nmm", "mz_Nmm")])
    assert np.linalg.norm(m - m_true * 1e3) < 0.01 * np.linalg.norm(m_true * 1e3)
    c = fits[["s_mm", "x_mm", "y_mm", "z_mm"]].to_numpy()
    own = np.zeros(3)
    for r in rows[1:]:
        pk = np.array([np.interp(r["s_mm"], c[:, 0], c[:, k]) for k in (1, 2, 3)])
        own += np.cross(pk - c[0, 1:], [r["fx_N"], r["fy_N"], r["fz_N"]])
    np.testing.assert_allclose(m, own, rtol=1e-6, atol=1e-6 * np.linalg.norm(m))
    # and the force of the same row is the loads' resultant (the same wrench)
    np.testing.assert_allclose([rows[0]["fx_N"], rows[0]["fy_N"], rows[0]["fz_N"]], sum(np.array([r["fx_N"], r["fy_N"], r["fz_N"]]) for r in rows[1:]), rtol=1e-9, atol=1e-12)
