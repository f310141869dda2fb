"""The shooting solver's paths (issue 17, item 3).

* fixed-direction (global-frame) loads: the base force is known from equilibrium and
  only the base moment is solved for (3 unknowns); the result equals the general
  6-unknown solve to 1e-10 relative, for point loads, two point loads, gravity, both,
  a rotated base and a large load (continuation);
* follower (local-frame) and mixed loads take the general path: switching the reduced
  path off changes nothing, bitwise;
* the follower start (one tip-to-base integration) is the forward solution up to the
  integration error.
"""

import numpy as np
import pytest

from crest.mechanics import Dirac, Gaussian, Gravity, PointLoads, Rod, solve_cantilever
from crest.mechanics import _shooting
from crest.mechanics._rod import discretize

NONE = np.zeros(0)
R2 = Rod.circular(L=0.2, diameter=1.4e-3, E=207e9, G=79e9)
R3 = Rod.circular(L=0.3, diameter=1.4e-3, E=207e9, G=79e9)
_c, _s = np.cos(0.4), np.sin(0.4)
ROT = np.array([[_c, 0, _s], [0, 1, 0], [-_s, 0, _c]])
D1 = Dirac(0.2, 1)


def glob(s, F):
    return (PointLoads(s=np.asarray(s, float), F=np.asarray(F, float), frame="global"), NONE)


FIXED = {
    "one_point": (R2, [glob([0.067], [[4.17, 0, 0]])], {}),
    "two_points_3d": (R2, [glob([0.08, 0.2], [[2.0, 0.5, 0], [-1.0, 0, 0.3]])], {}),
    "gravity": (R3, [(Gravity(), [0.012])], {}),
    "two_points_gravity_pose": (R2, [glob([0.05, 0.15], [[1.5, 0, 0], [0, 0.7, 0]]), (Gravity(), [0.012])], {"R0": ROT, "p0": [0.01, 0, 0.02]}),
    "tip_9N_continuation": (R3, [glob([0.3], [[9.0, 0, 0]])], {}),
    "batch": (R2, [(PointLoads(s=np.array([0.1]), F=np.array([[1.0, 0, 0]]), frame="global"), NONE), (Gravity(), np.array([[0.0], [0.012], [0.05]]))], {}),
}
GENERAL = {
    "follower_dirac": (R2, [(D1, D1.pack([4.17], [0.0], [0.067]))], {}),
    "follower_two_points": (R2, [(PointLoads(s=np.array([0.067, 0.194]), F=np.array([[5.5, 0, 0], [-3.2, 0, 0]])), NONE)], {}),
    "follower_9N_large": (R3, [(PointLoads(s=np.array([0.3]), F=np.array([[9.0, 0, 0]])), NONE)], {}),
    "mixed_gauss_gravity": (R2, [(Gaussian(0.2, 1), Gaussian(0.2, 1).pack([20.0], [-5.0], [0.12], [0.01])), (Gravity(), [0.012])], {"R0": ROT}),
    "mixed_points": (R2, [(D1, D1.pack([2.0], [0.5], [0.12])), glob([0.2], [[0, 0.8, 0]])], {}),
}


def _wrench(res):
    return np.concatenate([res.n0, res.m0], axis=1)


def _general(monkeypatch, rod, loads, kw):
    monkeypatch.setattr(_shooting, "_REDUCED", False)
    res = solve_cantilever(rod, loads, **kw)
    monkeypatch.setattr(_shooting, "_REDUCED", True)
    return res


@pytest.mark.parametrize("name", list(FIXED))
def test_reduced_path_equals_general_path(monkeypatch, name):
    rod, loads, kw = FIXED[name]
    red = solve_cantilever(rod, loads, **kw)
    gen = _general(monkeypatch, rod, loads, kw)
    assert red.converged.all() and gen.converged.all()
    w_red, w_gen = _wrench(red), _wrench(gen)
    rel = np.abs(w_red - w_gen).max(axis=1) / np.abs(w_gen).max(axis=1)
    assert rel.max() < 1e-10, rel
    # global equilibrium: the base force is the sum of the applied forces (gravity: rho g L)
    B = w_red.shape[0]
    F = np.zeros((B, 3))
    for ld, g in loads:
        if isinstance(ld, PointLoads):
            F += np.asarray(ld.F).sum(axis=0)
        else:
            F += np.asarray(g, float).reshape(-1, 1) * np.asarray(ld.a_g) * rod.L
    np.testing.assert_allclose(red.n0, F, rtol=0, atol=1e-13 * max(1.0, np.abs(F).max()))
    np.testing.assert_allclose(red.solution.tip_wrench[:, :3], 0.0, rtol=0, atol=1e-13)


@pytest.mark.parametrize("name", list(GENERAL))
def test_follower_and_mixed_loads_take_the_general_path(monkeypatch, name):
    rod, loads, kw = GENERAL[name]
    res = solve_cantilever(rod, loads, **kw)
    gen = _general(monkeypatch, rod, loads, kw)
    assert res.converged.all()
    np.testing.assert_array_equal(_wrench(res), _wrench(gen))
    assert res.iterations == gen.iterations


def _solve_rows(rod, loads, x, start, budget, reduced=True, steps=48):
    """One call of the compiled solver on one row: returns ``(x, iterations)`` (scaled wrench)."""
    disc = discretize(rod, loads, 1, steps)
    Fc = rod.EI / rod.L**2
    scale = np.array([Fc, Fc, Fc, Fc * rod.L, Fc * rod.L, Fc * rod.L])
    y0 = np.zeros((1, 18))
    y0[0, 3:12] = np.eye(3).ravel()
    x = np.array(x, dtype=float).reshape(1, 6)
    its = np.zeros(1, dtype=np.int64)
    out = np.empty((1, disc.s.shape[1], 18))
    kse, kbt = rod._inverses()
    _shooting._solve_rows(y0, disc.s, disc.f_nodes, disc.f_mid, disc.F_nodes, disc.has_jump, kse, kbt, scale, x, np.array([1e-11]),
                          budget, np.array([start]), its, np.empty(1, dtype=np.bool_), np.empty(1), out, False, reduced, _shooting._coarse_factor(steps))
    return x[0] * scale, int(its[0])


def test_path_selection_in_the_compiled_solver():
    # Without a start and no iteration, a fixed-direction row still gets its exact base
    # force (the reduced path fixes it); a follower or mixed row keeps the given wrench.
    x, its = _solve_rows(R2, [glob([0.067, 0.2], [[4.17, 0, 0], [0, -1.0, 0.5]])], np.zeros(6), False, 0)
    np.testing.assert_array_equal(x[3:], 0.0)
    np.testing.assert_allclose(x[:3], [4.17, -1.0, 0.5], rtol=0, atol=1e-14)
    x, _ = _solve_rows(R2, [glob([0.067], [[4.17, 0, 0]])], np.zeros(6), False, 0, reduced=False)
    np.testing.assert_array_equal(x, 0.0)
    for loads in (GENERAL["follower_dirac"][1], GENERAL["mixed_points"][1]):
        x, _ = _solve_rows(R2, loads, np.zeros(6), False, 0)
        np.testing.assert_array_equal(x, 0.0)
    kinds = np.empty(4, dtype=np.int64)
    d = discretize(R2, [(D1, np.stack([D1.pack([1.0], [0], [0.1])] * 2 + [D1.pack([0.0], [0], [0.1])] * 2)), (Gravity(), np.array([[0.0], [0.01], [0.01], [0.0]]))], 4)
    _shooting._load_kinds(d.f_nodes, d.f_mid, d.F_nodes, kinds)
    assert list(kinds) == [_shooting._LOCAL, _shooting._MIXED, _shooting._GLOBAL, _shooting._NONE]


@pytest.mark.parametrize("name", ["follower_dirac", "follower_two_points", "follower_9N_large"])
def test_follower_start_is_the_forward_solution_up_to_the_integration_error(name):
    # The tip-to-base integration solves the same equations on the same grid, backwards:
    # it differs from the forward shooting solution by the RK4 error, which falls as
    # steps^-4 (x 1/16 per doubling; asserted: 1/8), and one to three Newton steps solve it
    # (48 steps: 5e-11, 4e-9 and 2e-6 relative).
    rod, loads, _ = GENERAL[name]
    rel = []
    for steps in (48, 96):
        x0, its0 = _solve_rows(rod, loads, np.zeros(6), True, 0, steps=steps)
        x, its = _solve_rows(rod, loads, np.zeros(6), True, 40, steps=steps)
        assert its0 == 0 and 1 <= its <= 3
        rel.append(np.abs(x0 - x).max() / np.abs(x).max())
    assert 0 < rel[1] < rel[0] / 8 and rel[0] < 1e-5, rel


def test_coarse_grid_is_the_coarser_discretization():
    # The approximate Jacobian's grid (every k-th node, midpoints the fine nodes k/2 in)
    # is the discretization with steps / k steps between knots, to rounding.
    assert [_shooting._coarse_factor(n) for n in (12, 48, 50, 96, 97, 192)] == [1, 4, 2, 8, 1, 16]
    G = Gaussian(0.2, 1)
    loads = [(D1, D1.pack([1.0], [0.5], [0.07])), (G, G.pack([20.0], [-5.0], [0.12], [0.01])), glob([0.2], [[0, 0.3, 0]])]
    fine, coarse = discretize(R2, loads, 1, 48), discretize(R2, loads, 1, 12)
    sc, fnc, fmc, Fnc, hjc = _shooting._coarse_grid(fine.s[0], fine.f_nodes[0], fine.f_mid[0], fine.F_nodes[0], fine.has_jump, 4)
    np.testing.assert_allclose(sc, coarse.s[0], rtol=0, atol=1e-16)
    f_max = np.abs(coarse.f_nodes).max()
    np.testing.assert_allclose(fnc, coarse.f_nodes[0], rtol=0, atol=1e-12 * f_max)
    np.testing.assert_allclose(fmc, coarse.f_mid[0], rtol=0, atol=1e-12 * f_max)
    np.testing.assert_array_equal(Fnc, coarse.F_nodes[0])
    np.testing.assert_array_equal(hjc, coarse.has_jump)
