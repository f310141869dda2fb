"""The rod shape problem: exact elimination of the free-tip conditions, residuals, uncertainty."""

import numpy as np
import pytest

from crest.estimation import DiracModel, RodShapeProblem, fit_rod, noise_from_data
from crest.estimation._estimate import correlation_inflation
from crest.mechanics import PointLoads, solve_cantilever


def test_tip_first_integration_reproduces_the_cantilever(shape_factory):
    """At the true loads and zero registration the residuals vanish and n0, m0 are the BVP's."""
    rod, q, s, _ = shape_factory(0.2, [67.0], [4.17], 98, sigma=0.0)
    res = solve_cantilever(rod, [(PointLoads(s=np.array([0.067]), F=np.array([[4.17, 0, 0]])), np.zeros(0))], steps=192)
    for planar in (True, False):
        P = RodShapeProblem(rod, DiracModel(rod.L, 1), q, s, planar=planar)
        full = np.zeros(P.n_full)
        full[:3] = P.model.from_phys(np.array([4.17, 0.0, 0.067]))
        ev = P.evaluate(P.free_part(full))
        # 48 vs 192 RK4 steps per segment: the model curve differs by ~1e-8 m (RK4 error ~h^4)
        assert np.max(np.abs(ev.r)) * P.sigma_ref < 1e-7
        np.testing.assert_allclose(ev.n0[0], res.n0[0], atol=1e-8)
        np.testing.assert_allclose(ev.m0[0], res.m0[0], atol=1e-9)


def test_registration_rows_share_one_integration(shape_factory, monkeypatch):
    rod, q, s, _ = shape_factory(0.2, [120.0], [1.0], 50, sigma=0.0)
    P = RodShapeProblem(rod, DiracModel(rod.L, 1), q, s)
    calls = []
    import crest.estimation._rod_problem as rp

    real = rp.integrate
    monkeypatch.setattr(rp, "integrate", lambda rod, y0, loads, steps: calls.append(len(y0)) or real(rod, y0, loads, steps))
    X = np.repeat(P.free_part(np.zeros(P.n_full)), 4, axis=0)
    X[1:, -1] += [1e-4, 2e-4, 3e-4]  # base rotation only
    P.evaluate(X)
    assert calls == [1]


def test_noise_from_data_measures_the_noise(shape_factory):
    rod, q, s, _ = shape_factory(0.3, [173.0], [0.99], 134, sigma=2e-5, seed=3)
    # 130 residuals: the RMS estimate has ~6 % relative scatter; allow 20 %
    assert noise_from_data(q, s) == pytest.approx(2e-5, rel=0.2)


def test_correlation_inflation():
    rng = np.random.default_rng(0)
    assert correlation_inflation(rng.standard_normal(2000)) < 1.1
    # an AR(1) with rho = 0.8 has 1 + 2 sum rho^k = (1 + rho)/(1 - rho) = 9
    e = rng.standard_normal(20000)
    r = np.empty_like(e)
    r[0] = e[0]
    for i in range(1, len(e)):
        r[i] = 0.8 * r[i - 1] + e[i]
    assert correlation_inflation(r) == pytest.approx(9.0, rel=0.15)


def test_load_at_the_tip_is_found_despite_the_flat_sine_bound(shape_factory):
    """Table 3.3 test 5 puts a load at 300 mm on the 300 mm rod, where d mu / d eta = 0."""
    rod, q, s, R = shape_factory(0.3, [169.0, 300.0], [2.7, -0.81], 134, seed=5)
    fit = fit_rod(rod, q, s, method="dirac", K=2)
    assert fit.converged
    locs = [ld.s * 1e3 for ld in fit.loads]
    # sigma = 0.02 mm noise: the Cramer-Rao bound is ~0.5 mm; allow 2 mm
    assert locs[0] == pytest.approx(169.0, abs=2.0)
    assert locs[1] == pytest.approx(300.0, abs=2.0)
    assert fit.loads[1].s_std > 0  # uncertainty computed one-sided at the bound, not zero
