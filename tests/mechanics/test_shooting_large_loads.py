"""The shooting solver at large loads (P L^2 / EI up to 30 and beyond), from its default start.

References are exact large-deflection solutions of the inextensible, unshearable
(Kirchhoff) rod:

* a fixed-direction (global-frame) point load: the Bisshopp-Drucker elastica
  (``tests/_support/elastica.py``);
* a follower load normal to the rod at its point of application (local frame, the
  dissertation's loads): the "pendulum" elastica below, by quadrature.

A load at ``mu < L`` bends only ``[0, mu]``; the unloaded rest stays straight along
the tangent at ``mu``, so both references extend to a load at mid-span.
"""

import numpy as np
import pytest
from _support.elastica import elastica_tip
from scipy.integrate import quad, solve_ivp
from scipy.optimize import brentq

from crest.mechanics import DEFAULT_STEPS, Dirac, PointLoads, Rod, solve_cantilever

NONE = np.zeros(0)


def bench_rod(L):
    """The dissertation's 1.4 mm ASTM A228 spring-steel rod."""
    return Rod.circular(L=L, diameter=1.4e-3, E=207e9, G=79e9)


def kirchhoff(rod):
    """Shear and extension stiffened 1e6x: the Kirchhoff limit the references describe."""
    return Rod(L=rod.L, E=rod.E, G=rod.G, A=rod.A * 1e6, I=rod.I, J=rod.J)


def fixed_direction_tip(alpha):
    """Bisshopp-Drucker: tip ``(x, z)`` / length and tip slope ``theta0`` of a loaded length
    under a fixed-direction end load ``P`` along x, ``alpha = P l^2 / EI``."""
    dv, dh = elastica_tip(alpha)
    # delta_h = 1 - sqrt(2 sin(theta0) / alpha)  =>  sin(theta0) = alpha (1 - delta_h)^2 / 2
    theta0 = np.arcsin(alpha * (1 - dh) ** 2 / 2)
    return dv, 1 - dh, theta0


# Follower end load P normal to the rod (along its local x) on a loaded length l.
# With theta the tangent angle from the base axis and psi = theta(l) - theta, the
# moment balance is EI psi'' = P cos(psi) with psi(l) = psi'(l) = 0, so
# EI psi'^2 / 2 = P sin(psi): the "pendulum" elastica.  For alpha = P l^2 / EI below
# alpha_c = (2 K(1/2))^2 = 13.75, psi falls monotonically from psi0 = theta(l) at the
# base to 0 at the load; above it psi first rises to pi (the base moment has
# reversed: the rod leaves the clamp bending away from the load), then falls to 0.  1 / sqrt(sin psi) is
# integrated after a change of variable that removes the end-point singularities.


def _pendulum(fun, a, b):
    """``int_a^b fun(psi) / sqrt(sin psi) d psi`` for ``0 <= a < b <= pi``.

    Split at pi / 2; ``psi = u^2`` on the left and ``psi = pi - u^2`` on the right make
    both parts smooth (the integrand tends to ``2 fun``), so quad reaches ~1e-12.
    """

    def left(u):
        return fun(u * u) * 2 * u / np.sqrt(np.sin(u * u)) if u > 0 else 2 * fun(0.0)

    def right(u):
        return fun(np.pi - u * u) * 2 * u / np.sqrt(np.sin(u * u)) if u > 0 else 2 * fun(np.pi)

    h = np.pi / 2
    total = 0.0
    if a < h:
        total += quad(left, np.sqrt(a), np.sqrt(min(b, h)), epsabs=1e-13, epsrel=1e-12, limit=200)[0]
    if b > h:
        total += quad(right, np.sqrt(np.pi - b), np.sqrt(np.pi - max(a, h)), epsabs=1e-13, epsrel=1e-12, limit=200)[0]
    return total


def follower_tip(alpha):
    """Tip ``(x, z)`` / length and tip angle of a length under a follower end load, ``alpha = P l^2 / EI``."""
    c = 1 / np.sqrt(2 * alpha)
    full = c * _pendulum(lambda p: 1.0, 0.0, np.pi)  # length of a monotone pi -> 0 arc
    if full >= 1.0:  # monotone: psi0 -> 0
        psi0 = brentq(lambda q: c * _pendulum(lambda p: 1.0, 0.0, q) - 1.0, 1e-12, np.pi, xtol=1e-15)
        arcs = [(0.0, psi0)]
    else:  # up psi0 -> pi, then down pi -> 0
        psi0 = brentq(lambda q: c * _pendulum(lambda p: 1.0, q, np.pi) + full - 1.0, 1e-12, np.pi - 1e-14, xtol=1e-15)
        arcs = [(psi0, np.pi), (0.0, np.pi)]
    x = sum(c * _pendulum(lambda p: np.sin(psi0 - p), a, b) for a, b in arcs)
    z = sum(c * _pendulum(lambda p: np.cos(psi0 - p), a, b) for a, b in arcs)
    return x, z, psi0


def exact_tip(alpha, frac, frame):
    """Exact Kirchhoff tip ``(x, z) / L`` for ``P`` at ``s = frac L`` with ``alpha = P L^2 / EI``."""
    a_loaded = alpha * frac**2
    x, z, th = (follower_tip if frame == "local" else fixed_direction_tip)(a_loaded)
    return frac * x + (1 - frac) * np.sin(th), frac * z + (1 - frac) * np.cos(th)


def solve_point(rod, alpha, frac, frame, steps=DEFAULT_STEPS):
    P = alpha * rod.EI / rod.L**2
    load = PointLoads(s=np.array([frac * rod.L]), F=np.array([[P, 0.0, 0.0]]), frame=frame)
    return solve_cantilever(rod, [(load, NONE)], steps=steps)


def test_references_agree_with_known_values():
    # The pendulum quadrature reproduces linear theory at small loads (tip slope
    # alpha / 2, deflection alpha / 3 to O(alpha^3)) ...
    x, z, th = follower_tip(1e-3)
    assert th == pytest.approx(5e-4, rel=1e-6) and x == pytest.approx(1e-3 / 3, rel=1e-6)
    # ... and its critical load: zero base moment with psi0 = pi at alpha_c = (2 K(1/2))^2.
    from scipy.special import ellipk

    alpha_c = (2 * ellipk(0.5)) ** 2
    assert follower_tip(alpha_c * (1 - 1e-6))[2] == pytest.approx(np.pi, abs=1e-4)
    assert follower_tip(alpha_c * (1 + 1e-6))[2] == pytest.approx(np.pi, abs=1e-4)
    # Both pendulum branches against a direct integration of the planar elastica
    # theta'' = -alpha cos(theta - theta(1)) from the base curvature the reference implies
    # (bending towards the load below alpha_c, away from it above): the free-end
    # conditions theta(1) = psi0, theta'(1) = 0 and the tip close to 1e-9.
    for alpha in (5.0, 21.0, 30.0):
        x, z, psi0 = follower_tip(alpha)
        k0 = np.sqrt(2 * alpha * np.sin(psi0)) * (1 if alpha < alpha_c else -1)
        ode = solve_ivp(
            lambda s, y: [y[1], -alpha * np.cos(y[0] - psi0), np.sin(y[0]), np.cos(y[0])],
            (0, 1), [0, k0, 0, 0], rtol=1e-12, atol=1e-13,
        ).y[:, -1]
        np.testing.assert_allclose(ode, [psi0, 0, x, z], atol=1e-9)
    # The fixed-direction reference against the table's 5 digits, tip slope below 90 degrees.
    dv, z, th = fixed_direction_tip(10.0)
    assert dv == pytest.approx(0.81061, abs=5.1e-6) and 0 < th < np.pi / 2


ALPHAS = (1.0, 5.0, 10.0, 15.0, 21.0, 25.0, 30.0)


@pytest.mark.parametrize("frame", ["local", "global"])
@pytest.mark.parametrize("frac", [1.0, 0.5])
def test_tip_matches_exact_elastica_from_default_start(frame, frac):
    """Every load from the zero guess, on the physical branch, against the exact solution.

    Tolerances.  Integration: RK4 error falls as steps^-4 and grows with the curvature;
    measured against these references at alpha = 30 (follower load at the tip, the
    worst case) it is 2.5e-5 L at the default 48 steps per span and 1.4e-6 L at 96.
    The Kirchhoff limit (model error ~1e-10 L) is therefore solved at 96 steps and
    held to 3e-6 L.  The physical rod, at the default steps, also stretches and
    shears: strains ~P / EA and ~P / GA over L move the tip by at most
    alpha I / (A L^2) (1 + E / G) relative to L to first order (3.3e-4 at alpha = 30
    on the 200 mm rod); it is held to that plus 3e-5 of integration error.  The wrong
    equilibria a direct solve from zero used to find miss by 0.1-1.3 L.
    """
    for L in (0.2, 0.3):
        rod = bench_rod(L)
        k = kirchhoff(rod)
        for alpha in ALPHAS:
            ex, ez = exact_tip(alpha, frac, frame)
            res_k = solve_point(k, alpha, frac, frame, steps=96)
            assert res_k.converged[0], (L, alpha, res_k.residual)
            pk = res_k.solution.p[0, -1] / L
            assert abs(pk[0] - ex) < 3e-6 and abs(pk[2] - ez) < 3e-6, (L, alpha, pk, ex, ez)
            assert abs(pk[1]) < 1e-12  # stays in its plane
            res = solve_point(rod, alpha, frac, frame)
            assert res.converged[0], (L, alpha, res.residual)
            p = res.solution.p[0, -1] / L
            bound = alpha * rod.I / (rod.A * L**2) * (1 + rod.E / rod.G) + 3e-5
            assert abs(p[0] - ex) < bound and abs(p[2] - ez) < bound, (L, alpha, p, ex, ez, bound)
            # its iteration count stays within the default budget with margin
            assert res.iterations <= 60


def test_nine_newton_tip_load_on_the_300_mm_rod():
    """The reported case: 9 N normal to the tip of the 300 mm bench rod (P L^2 / EI = 20.8)."""
    rod = bench_rod(0.3)
    res = solve_cantilever(rod, [(PointLoads(s=np.array([0.3]), F=np.array([[9.0, 0, 0]]), frame="local"), NONE)])
    assert res.converged[0]
    alpha = 9.0 * rod.L**2 / rod.EI
    ex, ez = exact_tip(alpha, 1.0, "local")
    psi0 = follower_tip(alpha)[2]
    # past alpha_c = 13.75: the tip tangent has turned by psi0 = 2.78 rad (159 degrees) and the
    # base moment has reversed (the rod leaves the clamp bending away from the load)
    assert psi0 == pytest.approx(2.78, abs=0.01) and res.m0[0, 1] < 0
    t_tip = res.solution.R[0, -1][:, 2]
    assert t_tip[0] == pytest.approx(np.sin(psi0), abs=1e-3) and t_tip[2] == pytest.approx(np.cos(psi0), abs=1e-3)
    p = res.solution.p[0, -1] / rod.L
    bound = alpha * rod.I / (rod.A * rod.L**2) * (1 + rod.E / rod.G) + 3e-5  # as above
    assert abs(p[0] - ex) < bound and abs(p[2] - ez) < bound


def test_batch_mixes_small_and_large_loads():
    """Rows are independent: a batch of easy (direct) and hard (continued) problems solves each as alone.

    Each row takes its own continuation steps and the kernel integrates rows
    independently (bitwise), so batch and single solves agree to rounding (1e-12,
    as in test_rod.py's batched = looped).
    """
    rod = bench_rod(0.3)
    d = Dirac(rod.L, K=1)
    F = (0.5, 4.0, 9.0, 13.0)
    gam = np.stack([d.pack([f], [0.0], [rod.L]) for f in F])
    res = solve_cantilever(rod, [(d, gam)])
    assert res.converged.all()
    for b, f in enumerate(F):
        one = solve_cantilever(rod, [(d, gam[b])])
        np.testing.assert_allclose(res.n0[b], one.n0[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(res.solution.p[b, -1], one.solution.p[0, -1], rtol=0, atol=1e-12)
    assert res.iterations < 60  # the batch costs about its hardest row (13 N: 44), not the sum


def test_warm_start_from_a_neighbouring_solution_is_fast():
    """A guess from a nearby load (tracking) goes straight to the full load."""
    rod = bench_rod(0.3)
    loads = lambda f: [(PointLoads(s=np.array([0.3]), F=np.array([[f, 0, 0]]), frame="local"), NONE)]  # noqa: E731
    cold = solve_cantilever(rod, loads(9.0))
    warm = solve_cantilever(rod, loads(9.1), guess=np.concatenate([cold.n0[0], cold.m0[0]]))
    assert warm.converged[0] and warm.iterations <= 8  # cold: 31
    # the same equilibrium as the cold solve (both converged to the scaled tol 1e-11)
    assert warm.solution.p[0, -1] == pytest.approx(solve_cantilever(rod, loads(9.1)).solution.p[0, -1], abs=1e-9)
