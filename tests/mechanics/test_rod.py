"""The static Cosserat rod against known solutions (foundation issue acceptance)."""

import numpy as np
import pytest
from _support.elastica import BISSHOPP_DRUCKER, elastica_tip
from scipy.integrate import quad
from scipy.optimize import brentq

from crest.mechanics import (
    DEFAULT_STEPS,
    Dirac,
    Fourier,
    Gaussian,
    PointLoads,
    Rod,
    base_state,
    cantilever_point_load_deflection,
    integrate,
    point_load_sensitivities,
    sine_load_rms,
    solve_cantilever,
)

NONE = np.zeros(0)


def point(s, F, frame="local"):
    return (PointLoads(s=np.atleast_1d(np.asarray(s, float)), F=np.atleast_2d(np.asarray(F, float)), frame=frame), NONE)


def tip(rod, loads, steps=DEFAULT_STEPS):
    res = solve_cantilever(rod, loads, steps=steps)
    assert res.converged.all()
    return res.solution.p[0, -1]


def kirchhoff(rod):
    """The same rod with shear and extension stiffened 1e6x (Kirchhoff limit of the Cosserat rod)."""
    return Rod(L=rod.L, E=rod.E, G=rod.G, A=rod.A * 1e6, I=rod.I, J=rod.J)


@pytest.mark.parametrize("F,mu", [(0.02, 0.05), (0.02, 0.1), (0.01, 0.2), (-0.015, 0.15)])
def test_small_load_matches_euler_bernoulli(rod200, F, mu):
    # eq. 3.5; at delta/L < 1 % the geometric nonlinearity is ~(delta/L)^2 < 1e-4
    # and shear adds 3 EI / (GA mu^2) < 1e-3 at mu = 5 cm: 0.2 % holds with margin.
    x = tip(rod200, [point(mu, [F, 0, 0])])[0]
    ref = cantilever_point_load_deflection(F, mu, rod200.L, rod200.EI)
    assert x == pytest.approx(ref, rel=2e-3)


@pytest.mark.parametrize("alpha", sorted(BISSHOPP_DRUCKER))
def test_large_deflection_matches_exact_elastica(rod200, alpha):
    P = alpha * rod200.EI / rod200.L**2
    loads = [point(rod200.L, [P, 0, 0], frame="global")]
    dv, dh = BISSHOPP_DRUCKER[alpha]
    # The physical rod (shear and extension kept) at the estimation step count:
    # within 1e-4 of the published 5-digit values.
    p = tip(rod200, loads)
    assert p[0] / rod200.L == pytest.approx(dv, abs=1e-4)
    assert (rod200.L - p[2]) / rod200.L == pytest.approx(dh, abs=1e-4)
    # Kirchhoff limit against the exact elliptic-integral solution: the
    # published table is reproduced to its last digit (rounding 5e-6).
    ev, eh = elastica_tip(alpha)
    assert ev == pytest.approx(dv, abs=5.1e-6) and eh == pytest.approx(dh, abs=5.1e-6)
    k = kirchhoff(rod200)
    pk = tip(k, loads)
    assert pk[0] / k.L == pytest.approx(ev, abs=2e-6)
    assert (k.L - pk[2]) / k.L == pytest.approx(eh, abs=2e-6)


def test_converges_to_exact_elastica_as_steps_grow(rod200):
    k = kirchhoff(rod200)  # model error of the Kirchhoff limit ~1e-10 L, below all of these
    worst = []
    for steps in (8, 16, 32, 64):
        e = 0.0
        for alpha in sorted(BISSHOPP_DRUCKER):
            P = alpha * k.EI / k.L**2
            ev, eh = elastica_tip(alpha)
            p = tip(k, [point(k.L, [P, 0, 0], frame="global")], steps)
            e = max(e, abs(p[0] / k.L - ev), abs((k.L - p[2]) / k.L - eh))
        worst.append(e)
    assert all(a > b for a, b in zip(worst, worst[1:]))
    assert worst[-1] < 1e-7


def test_rk4_observed_order_is_four(rod200):
    """Richardson estimate of the order from tips at N, 2N, 4N steps (two point loads)."""
    loads = [point([0.067, 0.194], [[4.0, 0.5, 0], [-2.0, 0, 0]])]
    x = [tip(rod200, loads, n) for n in (12, 24, 48)]
    order = np.log2(np.linalg.norm(x[0] - x[1]) / np.linalg.norm(x[1] - x[2]))
    assert 3.5 < order < 5.0


def test_batched_equals_loop(rod200):
    rng = np.random.default_rng(3)
    B = 16
    dirac = Dirac(rod200.L, K=2)
    four = Fourier(rod200.L, n_terms=5)
    g_d = np.column_stack([rng.normal(0, 2, (B, 4)), rng.uniform(-1.5, 1.5, (B, 2))])
    g_f = rng.normal(0, 5, (B, four.n_params))
    y0 = base_state(rng.normal(0, 1, (B, 3)), rng.normal(0, 0.1, (B, 3)))
    batch = integrate(rod200, y0, [(dirac, g_d), (four, g_f)])
    for b in range(B):
        one = integrate(rod200, y0[b : b + 1], [(dirac, g_d[b]), (four, g_f[b])])
        np.testing.assert_allclose(batch.y[b], one.y[0], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(batch.s[b], one.s[0])


def test_global_equilibrium_and_point_load_jump(rod200):
    """Base wrench balances the applied loads: n0 = sum F, m0 = sum p x F (global)."""
    d = Dirac(rod200.L, K=2)
    g = d.pack([3.0, -1.5], [0.5, 0.2], [0.067, 0.194])
    res = solve_cantilever(rod200, [(d, g)])
    sol = res.solution
    F_glob, M = np.zeros(3), np.zeros(3)
    for mu, Fl in zip(d.mu(g)[0], d.amplitudes(g)[0]):
        j = int(np.argmin(np.abs(sol.s[0] - mu)))
        assert sol.s[0, j] == pytest.approx(mu, abs=1e-15)  # the load is a grid node
        F = sol.R[0, j] @ Fl
        F_glob += F
        M += np.cross(sol.p[0, j], F)
    np.testing.assert_allclose(res.n0[0], F_glob, atol=1e-9)
    np.testing.assert_allclose(res.m0[0], M, atol=1e-9)
    np.testing.assert_allclose(sol.tip_wrench[0], 0, atol=1e-9)


def test_symmetry(rod200):
    """-F mirrors the shape in x; a load along local y is the x shape turned 90 deg about z."""
    px = tip(rod200, [point(0.12, [2.0, 0, 0])])
    mx = tip(rod200, [point(0.12, [-2.0, 0, 0])])
    py = tip(rod200, [point(0.12, [0, 2.0, 0])])
    np.testing.assert_allclose(mx, [-px[0], px[1], px[2]], atol=1e-12)
    np.testing.assert_allclose(py, [px[1], px[0], px[2]], atol=1e-12)


def test_uniform_fourier_load_matches_euler_bernoulli(rod200):
    # f = a0 (N/m) normal to the rod: delta(L) = w L^4 / (8 EI); delta/L ~ 0.5 %
    w = 0.05
    four = Fourier(rod200.L, n_terms=3)
    g = np.zeros(four.n_params)
    g[0] = w
    x = tip(rod200, [(four, g)])[0]
    assert x == pytest.approx(w * rod200.L**4 / (8 * rod200.EI), rel=2e-3)


def test_narrow_gaussian_equals_point_load(rod200):
    # A Gaussian of width w with resultant F acts like F at mu, plus the
    # second-moment term of linear theory: averaging eq. 3.5 over the Gaussian
    # adds w^2/2 d2/dmu2 (3 L mu^2 - mu^3), i.e. a relative 3 w^2 (L - mu) / (3 L mu^2 - mu^3).
    L = rod200.L
    g = Gaussian(L, K=1, w_min=5e-4, w_max=0.02)
    F, mu, w = 0.5, 0.11, 2e-3
    a = F / (w * np.sqrt(2 * np.pi))
    gam = g.pack([a], [0.0], [mu], [w])
    np.testing.assert_allclose(g.resultants(gam)[0, 0, 0], F, rtol=1e-9)  # eq. 4.5
    xg = tip(rod200, [(g, gam)])[0]
    xp = tip(rod200, [point(mu, [F, 0, 0])])[0]
    predicted = 3 * w**2 * (L - mu) / (3 * L * mu**2 - mu**3)  # 1.8e-4
    # the geometric nonlinearity at delta/L ~ 6 % changes the correction by ~10 %
    assert (xg - xp) / xp == pytest.approx(predicted, rel=0.15)


def test_sliding_load_is_smooth_in_location(rod200):
    """Fixed-step grids move with the load: finite differences in mu are clean.

    Central differences with steps 1e-4, 1e-5 and 1e-6 m agree to 1e-6
    relative (truncation O(h^2) ~ 1e-8 plus rounding 1e-16 / h ~ 1e-10); an
    adaptive integrator gives differences that are noise at these steps.
    """
    d = Dirac(rod200.L, K=1)
    mu0 = 0.1
    hs = np.array([1e-4, 1e-5, 1e-6])
    mus = np.concatenate([mu0 - hs, mu0 + hs])
    gam = np.stack([d.pack([1.0], [0.0], [m]) for m in mus])
    B = len(mus)
    sol = integrate(rod200, base_state(np.tile([1.0, 0, 0], (B, 1)), np.tile([0, 0.1, 0], (B, 1))), [(d, gam)])
    x = sol.p[:, -1, 0]
    deriv = (x[3:] - x[:3]) / (2 * hs)
    assert abs(deriv[0]) > 0.01
    np.testing.assert_allclose(deriv, deriv[1], rtol=1e-6)


@pytest.mark.parametrize("L,F_max", [(0.2, 9.0), (0.3, 5.0)])
def test_shooting_converges_from_zero_over_dissertation_range(L, F_max):
    # Tables 3.2/3.3: up to 8.6 N on the 200 mm rod, 5 N on the 300 mm rod; a
    # follower load anywhere, from a zero guess (up to P L^2 / EI = 12 at the tip).
    rod = Rod.circular(L=L, diameter=1.4e-3, E=207e9, G=79e9)
    for F in (0.1, F_max / 2, F_max):
        for frac in (0.2, 0.5, 0.9, 1.0):
            res = solve_cantilever(rod, [point(frac * rod.L, [F, 0, 0])])
            assert res.converged[0], (rod.L, F, frac, res.residual)
            assert res.iterations <= 40
    # beyond it (9 N at 0.5 L on 300 mm, P L^2 / EI = 5.2 as a follower load) too
    assert solve_cantilever(rod, [point(0.5 * rod.L, [9.0, 0, 0])]).converged[0]


def test_batched_shooting(rod200):
    d = Dirac(rod200.L, K=1)
    gam = np.stack([d.pack([F], [0.0], [0.1]) for F in (0.5, 2.0, 5.0)])
    res = solve_cantilever(rod200, [(d, gam)])
    assert res.converged.all()
    for b, F in enumerate((0.5, 2.0, 5.0)):
        one = solve_cantilever(rod200, [(d, gam[b])])
        np.testing.assert_allclose(res.n0[b], one.n0[0], atol=1e-9)


def test_sine_load_cantilever_matches_euler_bernoulli(rod200):
    """f = A sin(omega s) normal to a cantilever: exact linear-theory deflection."""
    L, EI = rod200.L, rod200.EI
    A = 0.05
    four = Fourier(L, n_terms=3)
    for k in (1, 2, 3):
        om = k * np.pi / L
        g = np.zeros(four.n_params)
        g[k] = A  # a_k^x multiplies sin(k pi s / L)
        res = solve_cantilever(rod200, [(four, g)], steps=96)
        s = np.linspace(0, L, 21)
        x = res.solution.positions_at(s)[0, :, 0]

        def M(t):
            return A * (-(L - t) * np.cos(om * L) / om + (np.sin(om * L) - np.sin(om * t)) / om**2)

        ref = np.array([quad(lambda t: (si - t) * M(t), 0, si)[0] / EI for si in s])
        # delta/L <= 0.2 %: nonlinear and shear terms below 1e-3 relative
        np.testing.assert_allclose(x, ref, atol=2e-3 * np.abs(ref).max())


def _simply_supported_rms(rod, A, k, steps=96):
    """Cosserat rod pinned at both ends (m(0) = m(L) = 0, x(L) = 0) under A sin(k pi s / L)."""
    L = rod.L
    four = Fourier(L, n_terms=max(k, 1))
    g = np.zeros(four.n_params)
    g[k] = A
    s = np.linspace(0, L, 401)

    def shoot(x):
        th, nx = x
        R0 = np.array([[np.cos(th), 0, np.sin(th)], [0, 1, 0], [-np.sin(th), 0, np.cos(th)]])
        sol = integrate(rod, base_state([nx, 0, 0], [0, 0, 0], R0=R0), [(four, g)], steps)
        return sol, np.array([sol.p[0, -1, 0], sol.m[0, -1, 1]])

    from scipy.optimize import fsolve

    x = fsolve(lambda x: shoot(x)[1] * [1 / L, L / rod.EI], [0.0, 0.0], xtol=1e-13)
    sol, _ = shoot(x)
    d = sol.positions_at(s)[0, :, 0]
    return np.sqrt(np.trapezoid(d**2, s) / L)


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_sine_load_rms_matches_eq_3_4(unit_rod, k):
    # Fig. 3.2 setting: L = 1 m, EI = 1 N m^2; amplitude scaled so delta stays
    # linear (delta/L ~ 1e-3): eq. 3.4 is then exact for the pinned beam.
    A = 1e-3 * (k * np.pi) ** 4
    rms = _simply_supported_rms(unit_rod, A, k)
    assert rms == pytest.approx(sine_load_rms(A, k * np.pi, unit_rod.EI), rel=5e-3)


def test_axial_ambiguity(rod200):
    """Fig. 3.3: a normal load and one with a sizeable axial part bend the rod alike."""
    mu = 0.1
    s = np.linspace(0, rod200.L, 201)

    def shape(Fn, Fa):
        res = solve_cantilever(rod200, [point(mu, [Fn, 0, Fa])])
        return res.solution.positions_at(s)[0]

    ref = shape(1.0, 0.0)
    Fa = 0.35
    # normal part chosen to match the tip deflection with the axial part present
    Fn = brentq(lambda f: shape(f, Fa)[-1, 0] - ref[-1, 0], 0.8, 1.2, xtol=1e-12)
    diff = np.linalg.norm(shape(Fn, Fa) - ref, axis=1).max()
    assert diff < 1e-5  # 0.01 mm
    # ... although the two force vectors differ by 6 % in magnitude and 19 degrees in angle
    assert abs(np.hypot(Fn, Fa) - 1.0) > 0.05
    assert np.degrees(np.arctan2(Fa, Fn)) > 18


def test_sensitivities_match_eq_3_6_then_rise(unit_rod):
    """dF/d delta, dmu/d delta from the model: eq. 3.6 when linear, larger when not (Fig. 3.6)."""
    L, EI = unit_rod.L, unit_rod.EI

    def delta(F, mu):
        return tip(unit_rod, [point(mu, [F, 0, 0])])[0]

    def sens(F, mu, hF=1e-4, hm=1e-4):
        dF = (delta(F + hF, mu) - delta(F - hF, mu)) / (2 * hF)
        dm = (delta(F, mu + hm) - delta(F, mu - hm)) / (2 * hm)
        return 1 / dF, 1 / dm

    for mu in (0.4, 0.7, 1.0 - 1e-3):
        F = 0.01  # delta/L ~ 0.3 %
        num = sens(F, mu)
        lin = point_load_sensitivities(F, mu, L, EI)
        assert num[0] == pytest.approx(lin[0], rel=5e-3)
        assert num[1] == pytest.approx(lin[1], rel=5e-3)
    # nonlinear regime (Fig. 3.6): at the tip both uncertainties rise above
    # linear theory, more with the load (measured ratios 1.03, 1.13, 1.62 for dF)
    mu = 1.0 - 1e-3
    ratios = []
    for F in (0.5, 1.0, 2.0):
        num = sens(F, mu)
        lin = point_load_sensitivities(F, mu, L, EI)
        ratios.append((num[0] / lin[0], num[1] / lin[1]))
    ratios = np.array(ratios)
    assert np.all(np.diff(ratios, axis=0) > 0)
    assert np.all(ratios[-1] > 1.5)
