"""Forward-mode sensitivities, the compiled shooting solver and the compiled discretization (issue 17).

* ``wrench_sensitivity`` (the variational equations integrated with the state)
  against central differences of the tip wrench in the base wrench, relative 1e-6;
* ``solve_cantilever`` (Newton on those sensitivities, compiled) against the base
  wrenches the forward-difference solver it replaced gave (recorded below), within
  1e-10 relative (the iteration counts are today's: follower rows start from the
  tip-to-base integration, fixed-direction rows solve for the base moment alone);
* the reduced path (fixed-direction loads: base force from equilibrium, 3 unknowns)
  against the general one (6 unknowns), and follower / mixed loads on the general path;
* ``discretize`` (grid and jumps compiled) bitwise against the numpy construction
  it replaced.
"""

import numpy as np
import pytest

from crest.mechanics import Dirac, Fourier, Gaussian, Gravity, PointLoads, Rod, base_state, solve_cantilever
from crest.mechanics._kernel import integrate_rk4, wrench_sensitivity
from crest.mechanics._rod import build_grid, discretize

NONE = np.zeros(0)
R2 = Rod.circular(L=0.2, diameter=1.4e-3, E=207e9, G=79e9)
R3 = Rod.circular(L=0.3, diameter=1.4e-3, E=207e9, G=79e9)
D1, D2, G1 = Dirac(0.2, 1), Dirac(0.2, 2), Gaussian(0.2, 1)
_c, _s = np.cos(0.4), np.sin(0.4)
ROT = np.array([[_c, 0, _s], [0, 1, 0], [-_s, 0, _c]])


def _cases():
    return {
        "bench": (R2, [(D1, D1.pack([4.17], [0.0], [0.067]))], {}),
        "two_point": (R2, [(PointLoads(s=np.array([0.067, 0.194]), F=np.array([[5.5, 0, 0], [-3.2, 0, 0]])), NONE)], {}),
        "dirac2_3d": (R2, [(D2, D2.pack([1.0, -0.5], [0.7, 0.3], [0.05, 0.15]))], {}),
        "gauss_gravity_pose": (
            R2,
            [(G1, G1.pack([20.0], [-5.0], [0.12], [0.01])), (Gravity(), [0.012])],
            {"p0": [0.01, 0.0, 0.02], "R0": ROT},
        ),
        "tip_9N_global": (R3, [(PointLoads(s=np.array([0.3]), F=np.array([[9.0, 0, 0]]), frame="global"), NONE)], {}),
        "follower_9N": (R3, [(Dirac(0.3, 1), Dirac(0.3, 1).pack([9.0], [0.0], [0.3]))], {}),
        "batch": (
            R2,
            [(D1, np.stack([D1.pack([a], [b], [m]) for a, b, m in [(1.0, 0.0, 0.1), (-2.0, 1.0, 0.18), (3.0, -1.0, 0.03)]]))],
            {},
        ),
    }


# [n0, m0] of the forward-difference solver (commit 92931e4) on the cases above, and today's
# iteration counts (the FD solver's and the LM before the follower start / reduced path:
# 5, 12, 5, 3, 20, 31, 5)
RECORDED = {
    "bench": (1, [[4.0511557388140229e00, 0, -9.8845191027666213e-01, 0, 2.7779185604294232e-01, 0]]),
    "two_point": (1, [[3.5185399988469093e00, 0, -3.5169888333395466e-01, 0, -1.6570166689578864e-01, 0]]),
    "dirac2_3d": (
        1,
        [[5.0414154365871788e-01, 9.9470148518673174e-01, -8.9591625962121529e-02, -7.9860101919542847e-02, -2.4834552849353739e-02, 4.8165246301570735e-14]],
    ),
    "gauss_gravity_pose": (2, [[0.44030851961855877, -0.148212926134013, -0.24004419922014464, 0.01600599528788575, 0.06010230817091872, -0.00676722626622768]]),
    "tip_9N_global": (19, [[8.9999999999999929e00, 0, 6.3433199287172553e-15, 0, 8.3796483805416233e-01, 0]]),
    "follower_9N": (3, [[-8.431575005324966e00, 0, -3.147760612158548e00, 0, -4.957284754384350e-01, 0]]),
    "batch": (
        1,
        [
            [9.9181653318994267e-01, 0, -1.2767131426671441e-01, 0, 9.9836173314324636e-02, 0],
            [-1.2393748132829963e00, 6.1968740664149813e-01, -1.7549750837690716e00, -1.6553606742042284e-01, -3.3107213484084558e-01, 8.8927942143820160e-18],
            [2.9980069186401201e00, -9.9933563954670690e-01, -1.1525101004960256e-01, 2.9996019343871187e-02, 8.9988058031613583e-02, 7.4949789005577049e-20],
        ],
    ),
}


@pytest.mark.parametrize("name", list(RECORDED))
def test_solution_unchanged_from_forward_differences(name):
    rod, loads, kw = _cases()[name]
    its, w_ref = RECORDED[name]
    w_ref = np.array(w_ref)
    res = solve_cantilever(rod, loads, **kw)
    w = np.concatenate([res.n0, res.m0], axis=1)
    assert res.converged.all()
    assert res.iterations == its
    rel = np.abs(w - w_ref).max(axis=1) / np.abs(w_ref).max(axis=1)
    assert rel.max() < 1e-10, rel


def _tip_jacobian_fd(rod, disc, y0, h):
    """Central differences of the tip wrench in the base wrench: (B, 6, 6)."""
    B = y0.shape[0]
    kse, kbt = rod._inverses()
    out = np.empty((B, disc.s.shape[1], 18))
    J = np.empty((B, 6, 6))
    for c in range(6):
        yp, ym = y0.copy(), y0.copy()
        yp[:, 12 + c] += h[c]
        ym[:, 12 + c] -= h[c]
        integrate_rk4(yp, disc.s, disc.f_nodes, disc.f_mid, disc.F_nodes, disc.has_jump, kse, kbt, out)
        tp = out[:, -1, 12:18].copy()
        integrate_rk4(ym, disc.s, disc.f_nodes, disc.f_mid, disc.F_nodes, disc.has_jump, kse, kbt, out)
        J[:, :, c] = (tp - out[:, -1, 12:18]) / (2 * h[c])
    return J


LARGE = ("tip_9N_global", "follower_9N")  # P L^2 / EI = 21: beyond the dissertation's range


def _sensitivity_error(name, where, steps):
    rod, loads, kw = _cases()[name]
    res = solve_cantilever(rod, loads, steps=steps, **kw)
    B = res.n0.shape[0]
    n0, m0 = res.n0, res.m0
    if where == "off":  # away from equilibrium: residual and rotations of order one
        n0 = n0 * 0.7 + 0.3 * rod.EI / rod.L**2
        m0 = m0 * 1.2 - 0.2 * rod.EI / rod.L
    R0 = np.broadcast_to(np.asarray(kw.get("R0", np.eye(3))).reshape(-1, 9), (B, 9))
    p0 = np.broadcast_to(np.asarray(kw.get("p0", np.zeros(3))).reshape(-1, 3), (B, 3))
    y0 = base_state(n0, m0, p0, R0)
    disc = discretize(rod, loads, B, steps)
    kse, kbt = rod._inverses()
    tip = np.empty((B, 18))
    J = np.empty((B, 6, 6))
    wrench_sensitivity(y0, disc.s, disc.f_nodes, disc.f_mid, disc.F_nodes, disc.has_jump, kse, kbt, tip, J)
    Fc = rod.EI / rod.L**2
    scale = np.array([Fc, Fc, Fc, Fc * rod.L, Fc * rod.L, Fc * rod.L])
    Jfd = _tip_jacobian_fd(rod, disc, y0, 1e-4 * scale)
    ref = disc.run(rod, y0).tip_wrench
    np.testing.assert_array_equal(tip[:, 12:18], ref)  # the state part is the plain kernel's arithmetic
    Js, Jfds = J * scale / scale[:, None], Jfd * scale / scale[:, None]  # scaled: d(r / scale) / d(x / scale)
    return max(np.abs(Js[b] - Jfds[b]).max() / np.abs(Jfds[b]).max() for b in range(B))


@pytest.mark.parametrize("name", [k for k in RECORDED if k not in LARGE])
@pytest.mark.parametrize("where", ["solution", "off"])
def test_wrench_sensitivity_matches_central_differences(name, where):
    assert _sensitivity_error(name, where, 48) < 1e-6


@pytest.mark.parametrize("name", LARGE)
@pytest.mark.parametrize("where", ["solution", "off"])
def test_wrench_sensitivity_large_loads_converge_at_fourth_order(name, where):
    """The tangents discretize the variational equations (body-frame rotation), not the
    discrete map: they differ from its central differences by the integration error,
    which at P L^2 / EI = 21 and 48 steps reaches 2e-5; it falls as steps^-4."""
    e48, e96, e192 = (_sensitivity_error(name, where, n) for n in (48, 96, 192))
    assert e48 < 1e-4
    assert e96 < e48 / 8 and e192 < 1e-6, (e48, e96, e192)


def _numpy_discretize(rod, loads, B, steps):
    """The numpy discretization that ``discretize`` replaced (point forces and grid), as reference."""
    from crest.mechanics._rod import _batched_gamma, _frame_col

    gammas = [_batched_gamma(ld, g, B) for ld, g in loads]
    knot_list = [ld.knots(g) for (ld, _), g in zip(loads, gammas)]
    knots = np.concatenate(knot_list, axis=1) if knot_list else np.zeros((B, 0))
    if knots.shape[0] == 1 and B > 1:
        knots = np.broadcast_to(knots, (B, knots.shape[1]))
    s, order = build_grid(rod.L, knots, steps)
    N = s.shape[1] - 1
    F_nodes = np.zeros((B, N + 1, 6))
    has_jump = np.zeros(N + 1, dtype=np.bool_)
    K = knots.shape[1]
    rank = np.empty_like(order)
    np.put_along_axis(rank, order, np.arange(K)[None, :].repeat(B, axis=0), axis=1)
    node = (rank + 1) * steps
    col, rows = 0, np.arange(B)[:, None]
    for (ld, _), g, kn in zip(loads, gammas, knot_list):
        c, k = _frame_col(ld), kn.shape[1]
        if k:
            Fk = ld.knot_forces(g)
            if np.any(Fk):
                idx = node[:, col : col + k]
                np.add.at(F_nodes, (np.broadcast_to(rows, idx.shape), idx, slice(c, c + 3)), Fk)
                has_jump[np.unique(idx[np.any(Fk != 0, axis=2)])] = True
        col += k
    return s, F_nodes, has_jump


@pytest.mark.parametrize("steps", [12, 48, 97])
def test_compiled_discretization_is_bitwise_the_numpy_one(steps):
    rng = np.random.default_rng(3)
    load_sets = [
        ([], 1),
        ([(D1, D1.pack([4.17], [0.0], [0.067]))], 1),
        ([(D2, rng.normal(size=(5, 6)))], 5),
        ([(D2, D2.pack([1, 2], [0, 1], [0.1, 0.1]))], 1),  # tied knots
        ([(PointLoads(s=np.array([0.067, 0.194]), F=np.array([[5.5, 0, 0], [-3.2, 0, 0]]), frame="global"), NONE), (D2, rng.normal(size=(3, 6)))], 3),
        ([(Gaussian(0.2, 2), rng.normal(size=(4, 8))), (Gravity(), [0.3]), (D1, D1.pack([0.0], [0.0], [0.2]))], 4),
        ([(Fourier(0.2, 5), rng.normal(size=(2, 22)))], 2),
        ([(PointLoads(s=np.array([0.0, 0.2]), F=np.array([[1.0, 0, 0], [0, 2.0, 0]])), NONE)], 2),
    ]
    for loads, B in load_sets:
        d = discretize(R2, loads, B, steps)
        s, F_nodes, has_jump = _numpy_discretize(R2, loads, B, steps)
        np.testing.assert_array_equal(d.s, s)
        np.testing.assert_array_equal(d.F_nodes, F_nodes)
        np.testing.assert_array_equal(d.has_jump, has_jump)


def test_discretization_rejects_bad_loads():
    with pytest.raises(ValueError, match="within"):
        discretize(R2, [(PointLoads(s=np.array([0.3]), F=np.array([[1.0, 0, 0]])), NONE)], 1)
    with pytest.raises(ValueError, match="non-finite"):
        discretize(R2, [(D2, D2.pack([1, np.nan], [0, 1], [0.1, 0.15]))], 1)
    with pytest.raises(ValueError, match="within"):
        discretize(R2, [(D1, np.array([1.0, 0.0, np.nan]))], 1)
