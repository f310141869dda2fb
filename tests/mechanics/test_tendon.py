"""Tendon-robot model (Rucker & Webster 2011, dissertation sec. 4.1.2): known solutions."""

import numpy as np
import pytest

from crest.mechanics import Gaussian, PointLoads, Rod, Tendon, TendonRobot, integrate_tendon, solve_tendon
from crest.mechanics._tendon import TENDON_STEPS, applied_resultant


@pytest.fixture(scope="module")
def rod400():
    """The 1-DoF robot's backbone: 40 cm, 1.4 mm ASTM A228 spring steel (sec. 4.2)."""
    return Rod.circular(L=0.4, diameter=1.4e-3, E=207e9, G=79e9)


def _disks(L):
    return tuple(L * k / 9 for k in range(1, 10))


def test_single_tendon_constant_curvature(rod400):
    # one straight tendon at r, no gravity or load: the tip wrench is a pure moment
    # tau r about the bending axis, so u = tau r / EI exactly along the whole length
    tau, r = 3.0, 7e-3
    robot = TendonRobot(rod400, _disks(0.4), (Tendon(r, 0.0, 0.4),), a_g=(0.0, 0.0, 0.0))
    res = solve_tendon(robot, [tau])
    assert res.converged[0]
    sol = res.solution
    u = sol.u[0, sol.s[0] < 0.4]  # nodes at s = L are after the tip jump (free tip: u = 0)
    expected = tau * r / rod400.EI
    # acceptance: within 0.5 %; the model gives it to round-off (1e-9 relative)
    np.testing.assert_allclose(u[:, 1], expected, rtol=1e-9)
    assert np.max(np.abs(u[:, [0, 2]])) < 1e-9 * expected
    # the tendon at +x curls the tip toward +x, in the x-z plane: the arc of radius 1/u
    p = res.solution.p[0, -1]
    v = 1 - tau / (rod400.E * rod400.A)  # stretch of the backbone compressed by the tendon
    th = expected * 0.4
    # RK4 on an exact arc: error far below 1e-9 m with the default grid
    np.testing.assert_allclose(p, [(1 - np.cos(th)) / expected * v, 0.0, np.sin(th) / expected * v], atol=1e-9)


def test_global_equilibrium(rod400):
    # two tendons (one ending mid-robot), point loads between the disks: the base wrench
    # balances every applied load (tendons by their net pull -tau t(0) at the base).
    # Point loads make the tendons kink; without the kink force this is off by ~tau F/(GA) ~ 1e-6.
    d = _disks(0.4)
    robot = TendonRobot(rod400, d, (Tendon(7e-3, 0.0, 0.4), Tendon(7e-3, np.pi / 2, d[4])), a_g=(0.0, 0.0, 0.0))
    pl = PointLoads(s=np.array([0.1, 0.3]), F=np.array([[0.3, 0.1, 0.0], [0.0, -0.2, 0.0]]), frame="local")
    loads = [(pl, np.zeros(0))]
    res = solve_tendon(robot, [1.0, 2.0], 0.0, loads)
    assert res.converged[0]
    ar = applied_resultant(res.solution, [1.0, 2.0], 0.0, loads)
    # acceptance 1e-9 (N and N m, loads ~1 N); the shooting tolerance is 1e-11 EI/L^2
    np.testing.assert_allclose(res.alpha, ar, atol=1e-9)


def test_rows_independent_and_batched(rod400):
    robot = TendonRobot(rod400, _disks(0.4), (Tendon(7e-3, 0.0, 0.4),), a_g=(-9.81, 0.0, 0.0))
    g = Gaussian(0.4, 1)
    gam = np.array([g.pack([20.0], [5.0], [0.2], [0.01]), g.pack([-10.0], [0.0], [0.3], [0.02])])
    alpha = np.array([[0.1, 0.0, -2.0, 0.0, 0.05, 0.0], [0.0, 0.1, -1.0, 0.02, 0.0, 0.0]])
    both = integrate_tendon(robot, alpha, [[2.0], [5.0]], [0.144, 0.1], [(g, gam)])
    for b in range(2):
        one = integrate_tendon(robot, alpha[b : b + 1], [[2.0, 5.0][b]], [0.144, 0.1][b], [(g, gam[b : b + 1])])
        # rows are integrated independently: bitwise equal
        np.testing.assert_array_equal(both.y[b], one.y[0])


def test_grid_convergence(rod400):
    # estimation's grid (TENDON_STEPS per knot interval) against a 12x finer one on a
    # Gaussian-loaded, gravity-loaded, actuated robot: disk positions agree to < 1 um
    # (the tracker noise is 200 um)
    robot = TendonRobot(rod400, _disks(0.4), (Tendon(7e-3, 0.0, 0.4),), a_g=(-9.81, 0.0, 0.0))
    g = Gaussian(0.4, 1, w_min=2e-3, w_max=0.04)
    gam = g.pack([-1.0 / (np.sqrt(2 * np.pi) * 0.003)], [0.3 / (np.sqrt(2 * np.pi) * 0.003)], [0.15], [0.003])
    a = solve_tendon(robot, [12.0], 0.144, [(g, gam)], steps=TENDON_STEPS).solution.disk_positions()
    b = solve_tendon(robot, [12.0], 0.144, [(g, gam)], steps=12 * TENDON_STEPS).solution.disk_positions()
    assert np.max(np.abs(a - b)) < 1e-6


def test_gravity_cantilever_small_deflection():
    # no tension, weak gravity: the Euler-Bernoulli tip deflection rho g L^4 / (8 EI)
    rod = Rod.circular(L=0.4, diameter=3e-3, E=207e9, G=79e9)
    robot = TendonRobot(rod, _disks(0.4), (Tendon(7e-3, 0.0, 0.4),), a_g=(-0.01, 0.0, 0.0))
    res = solve_tendon(robot, [0.0], 0.144)
    w = 0.144 * 0.01 * 0.4**4 / (8 * rod.EI)
    # geometric nonlinearity is O((w/L)^2) ~ 1e-8 relative here; shear ~ (d/L)^2 ~ 6e-5
    np.testing.assert_allclose(-res.solution.p[0, -1, 0], w, rtol=1e-4)


def test_bad_tensions_rejected(rod400):
    robot = TendonRobot(rod400, _disks(0.4), (Tendon(7e-3, 0.0, 0.4),))
    with pytest.raises(ValueError):
        integrate_tendon(robot, np.zeros((1, 6)), [-1.0])
    with pytest.raises(ValueError):
        TendonRobot(rod400, _disks(0.4), (Tendon(7e-3, 0.0, 0.25),))


@pytest.mark.parametrize("K", [0, 1, 2])
def test_compiled_gaussian_discretization_equals_the_general_one(K, rod400):
    # the estimator's hot path (gravity + one local Gaussian load, compiled) against the general
    # numpy discretization of the same loads with the disks as zero point forces: same grid, the
    # same forces to round-off (tanh / exp of the compiled code: 1e-15 relative)
    from crest.mechanics import Gravity
    from crest.mechanics._rod import discretize
    from crest.mechanics._tendon import _discretize_gaussian

    robot = TendonRobot(rod400, _disks(0.4), (Tendon(7e-3, 0.0, 0.4),))
    B, rng = 9, np.random.default_rng(K)
    gam = rng.standard_normal((B, 4 * K)) * np.r_[np.full(2 * K, 50.0), np.full(2 * K, 1.5)]
    gam[3] = gam[2]  # an equal row is copied, not recomputed
    loads = [(Gaussian(robot.L, K, w_min=2e-3, w_max=0.03), gam)] if K else []
    rho = rng.uniform(0.05, 0.2, (B, 1))
    s1, fn1, fm1, _, _ = _discretize_gaussian(robot, rho, loads, B, 8)
    disks = np.asarray(robot.disks)
    general = [(PointLoads(s=disks, F=np.zeros((len(disks), 3)), frame="global"), np.zeros((B, 0))), (Gravity(a_g=tuple(robot.a_g)), rho)]
    s2, fn2, fm2, _, _ = discretize(robot.rod, general + loads, B, 8)
    assert s1.shape == s2.shape
    assert np.max(np.abs(s1 - s2)) <= 1e-15 * robot.L
    scale = np.max(np.abs(fn2))
    assert np.max(np.abs(fn1 - fn2)) <= 1e-13 * scale and np.max(np.abs(fm1 - fm2)) <= 1e-13 * scale
