"""Exact PCR sensitivities and the compiled Newton iteration (issue 17, `crest.mechanics._pcr_kernel`).

* the rods' tip tangents (variational equations integrated with the state) against
  central differences of the rod kernel, relative 1e-6;
* the scaled Jacobian of eqs. 2.3-2.5 in all 42 unknowns (rod wrenches and plate pose)
  against central differences of the residual, at a converged and a perturbed point;
* the actuation Jacobian (implicit function theorem on the exact Jacobian) against
  central differences of FK_{q,F,M} in the strokes, relative 1e-6 (and converging
  with the grid);
* converged states against those of the forward-difference solver this replaced
  (recorded below from commit e3c1ffd), within 1e-10 relative.
"""

import math

import numpy as np
import pytest

from crest.mechanics import (
    PCR,
    actuation_jacobian,
    forward_kinetostatics,
    sense_tip_wrench,
    tip_compliance,
)
from crest.mechanics._lie import so3_exp, so3_log
from crest.mechanics._pcr import _Problem, _y0
from crest.mechanics._pcr_kernel import NCOL, NTAN, rod_tips
from crest.mechanics._rod import integrate

U195 = np.array([math.cos(math.radians(195)), math.sin(math.radians(195)), 0.0])
Q3 = np.array([0.01, -0.005, 0.02, 0.004, 0.012, -0.003])


@pytest.fixture(scope="module")
def robot():
    return PCR()


@pytest.fixture(scope="module")
def loaded(robot):
    """The bench's state: 5 N transverse at q = 0."""
    return forward_kinetostatics(robot, np.zeros(6), 5.0 * U195)


def _rel(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def test_rod_tangents_match_central_differences(robot, loaded):
    rod = robot.rod
    y0 = _y0(robot, loaded.q, loaded.w)
    s = integrate(rod, y0[:1]).s[0].copy()
    kse_inv, kbt_inv = rod._inverses()
    tips, D = np.empty((6, 18)), np.empty((6, NTAN, NCOL))
    rod_tips(y0, s, kse_inv, kbt_inv, tips, D, True)
    # the tips are the rod kernel's, bitwise
    assert np.array_equal(tips, integrate(rod, y0).y[:, -1])
    scale = robot.force_scale * np.array([1, 1, 1, robot.L, robot.L, robot.L])
    for k in range(6):
        e = 1e-4 * scale[k]
        yp, ym = y0.copy(), y0.copy()
        yp[:, 12 + k] += e
        ym[:, 12 + k] -= e
        tp, tm = integrate(rod, yp).y[:, -1], integrate(rod, ym).y[:, -1]
        Rp, Rm = tp[:, 3:12].reshape(-1, 3, 3), tm[:, 3:12].reshape(-1, 3, 3)
        theta = so3_log(Rp @ np.transpose(Rm, (0, 2, 1))) / (2 * e)  # spatial rotation
        fd = np.concatenate([theta, (tp[:, :3] - tm[:, :3]) / (2 * e), (tp[:, 15:18] - tm[:, 15:18]) / (2 * e), (tp[:, 12:15] - tm[:, 12:15]) / (2 * e)], axis=1)
        for i in range(6):
            assert _rel(D[i, :, k], fd[i]) < 1e-6, (k, i, _rel(D[i, :, k], fd[i]))


def _fd_jacobian(prob, w, p, R, h=1e-5):
    """Central differences of the scaled residual in the 42 scaled unknowns (rod tips by the rod kernel)."""
    J = np.zeros((prob.n_res, 42))

    def res(x):
        wt = w + x[:36].reshape(6, 6) * prob.wscale
        pt = p + x[36:39] * prob.L
        Rt = R @ so3_exp(x[39:42])
        tips = integrate(prob.rod, _y0(prob.robot, prob.q, wt)).y[:, -1]
        return prob.residual(tips, pt, Rt)

    for j in range(42):
        x = np.zeros(42)
        x[j] = h
        J[:, j] = (res(x) - res(-x)) / (2 * h)
    return J


@pytest.mark.parametrize("perturbed", [False, True])
def test_jacobian_matches_central_differences(robot, loaded, perturbed):
    """All 42 columns, FK_{q,F,M} rows (the layout both solvers use), at the solution and off it."""
    w, p, R = loaded.w.copy(), loaded.p.copy(), loaded.R.copy()
    if perturbed:  # a Newton iterate: residuals ~1e-2
        rng = np.random.default_rng(1)
        w = w + 0.02 * robot.force_scale * rng.standard_normal((6, 6)) * [1, 1, 1, robot.L, robot.L, robot.L]
        p = p + 1e-3 * rng.standard_normal(3)
        R = R @ so3_exp(0.01 * rng.standard_normal(3))
    prob = _Problem(robot, Q3, mode="FM", F=loaded.F, M=loaded.M, K_env=200.0 * np.eye(3), p_env=p)
    _, r, J = prob.evaluate(w, p, R, tangent=True)
    assert np.max(np.abs(r)) > (1e-3 if perturbed else 0.0)
    fd = _fd_jacobian(prob, w, p, R)
    blocks = [slice(0, 36), slice(36, 39), slice(39, 42)]  # rod wrenches, plate position, plate rotation
    for rows in (slice(0, 36), slice(36, 42)):
        for cols in blocks:
            ex, ref = J[rows, cols], fd[rows, cols]
            if np.max(np.abs(ref)) > 0:
                assert _rel(ex, ref) < 1e-6, (rows, cols, _rel(ex, ref))
            else:
                assert np.max(np.abs(ex)) == 0.0


@pytest.mark.parametrize("steps, bound", [(48, 1e-6), (96, 2e-7)])
def test_actuation_jacobian_matches_central_differences(robot, steps, bound):
    """IFT on the exact Jacobian vs central differences of FK_{q,F,M} (h = 3e-5 m; truncation ~1e-9 there).

    The tangents are RK4 on the variational equations, not the derivative of the
    discrete map: they differ by the integration error, measured 8.1e-7 relative at
    the default 48 steps on this 5 N case and 1.0e-7 at 96 (converging with the grid).
    """
    st = forward_kinetostatics(robot, np.zeros(6), 5.0 * U195, steps=steps)
    J = actuation_jacobian(st)
    h = 3e-5
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        a = forward_kinetostatics(robot, st.q + dq, st.F, st.M, guess=st, tol=1e-14, steps=steps)
        b = forward_kinetostatics(robot, st.q - dq, st.F, st.M, guess=st, tol=1e-14, steps=steps)
        col = np.concatenate([st.R.T @ (a.p - b.p) / (2 * h), so3_log(b.R.T @ a.R) / (2 * h)])
        assert np.max(np.abs(col - J[:, j])) < bound * np.max(np.abs(J[:, j])), (j, col, J[:, j])


# Converged states of the forward-difference solver (commit e3c1ffd, tol 1e-12): plate position,
# rotation vector, load cells, external wrench.
RECORDED = {
    "fm_general_cold": {"p": [0.012574602724550028, -0.012949550203122447, 0.29572502056045613], "rot": [0.01915255964409473, 0.03405918865929522, -0.26178719829299063], "tau": [-3.2215022202348687, 1.5789002989193819, -2.5015193786335357, 4.555470475648598, -4.724642635886643, 1.3132934601870672], "F": [1.0, -2.0, -3.0], "M": [0.05, -0.02, 0.03]},
    "tau_noisy_warm": {"p": [-0.0008930561124103676, -0.0006300410765368412, 0.29193063927603524], "rot": [0.00043297977989199186, -0.0010476336335556965, 0.00015876839036005458], "tau": [6.563597065197573, 4.423146932363961, -5.262598445370502, 1.6623378834094433, -1.323765946939755, -6.212729579552607], "F": [-4.992798219573512, -1.2600944264442695, -0.15001209089188627], "M": [-0.06276098137711972, -0.1717996452550441, -0.0031547225317617097]},
    "fm_spring_warm": {"p": [0.010422045824541279, -0.011195241749952437, 0.295778761590442], "rot": [0.01682529054165329, 0.03510546762299094, -0.25747415339346114], "tau": [-2.9745319705660065, 8.276481271332635, -9.291433930845487, -2.8430204333883324, 2.219949548515717, -1.5486055667807992], "F": [-3.488510333508735, 3.2683381953388517, -6.161161081732267], "M": [0.0, 0.0, 0.0]},
}


@pytest.mark.parametrize("case", sorted(RECORDED))
def test_converged_states_as_recorded(robot, loaded, case):
    if case == "fm_general_cold":
        st = forward_kinetostatics(robot, Q3, [1.0, -2.0, -3.0], [0.05, -0.02, 0.03])
    elif case == "tau_noisy_warm":
        rng = np.random.default_rng(0)
        q, tau = loaded.q + 0.3e-3 * rng.standard_normal(6), loaded.tau + 0.5 * rng.standard_normal(6)
        st = sense_tip_wrench(robot, q, tau, guess=loaded)
    else:
        st = forward_kinetostatics(robot, Q3, [0.0, 0.0, -2.0], guess=loaded, K_env=300.0 * np.eye(3), p_env=loaded.p - [0, 0, 0.01])
    ref = RECORDED[case]
    assert _rel(st.p, np.array(ref["p"])) < 1e-10
    assert np.max(np.abs(st.R - so3_exp(ref["rot"]))) < 1e-10  # |R| = 1
    for key, got in (("tau", st.tau), ("F", st.F), ("M", st.M)):
        want = np.array(ref[key])
        assert np.max(np.abs(got - want)) <= 1e-10 * max(np.max(np.abs(want)), 1e-300), key


def test_compliance_is_the_inverse_stiffness_of_one_factorization(robot, loaded):
    """Compliance and actuation Jacobian come from one exact Jacobian: equal strokes lift the plate one for one."""
    C = tip_compliance(loaded)
    assert np.all(np.linalg.eigvalsh(0.5 * (C[:3, :3] + C[:3, :3].T)) > 0)
    up = actuation_jacobian(loaded) @ np.ones(6)
    assert np.allclose(up, np.concatenate([loaded.R.T @ [0, 0, 1.0], np.zeros(3)]), rtol=0, atol=1e-10)


def test_newton_is_quadratic_with_rho_zero(robot, loaded):
    """With the Jacobian recomputed every step (rho = 0: exact, or on the coarse grid in the local phase) the
    iteration takes fewer (costlier) steps than the chord variant."""
    from crest.mechanics import _pcr

    rng = np.random.default_rng(3)
    q, tau = loaded.q + 0.3e-3 * rng.standard_normal(6), loaded.tau + 0.5 * rng.standard_normal(6)
    prob = _Problem(robot, q, mode="tau", tau=tau)
    old = _pcr._RHO
    try:
        _pcr._RHO = 0.0
        *_, norm0, it0 = _pcr._newton(prob, loaded.w, loaded.p, loaded.R, 0.0, 1e-12, 20, J0=loaded._J)
    finally:
        _pcr._RHO = old
    *_, norm1, it1 = _pcr._newton(prob, loaded.w, loaded.p, loaded.R, 0.0, 1e-12, 20, J0=loaded._J)
    assert norm0 <= 1e-12 and norm1 <= 1e-12
    assert it0 < it1  # Newton's method takes fewer (costlier) steps than the chord variant


def test_compiled_post_processing_is_the_numpy_arithmetic(robot, loaded):
    """The compiled plate wrench is the numpy expression it replaced, bitwise; the Cholesky stability
    test agrees with the eigenvalues of the symmetrized compliance (a stable state and a buckled one)."""
    from crest.mechanics import _pcr_kernel as pk
    from crest.mechanics._pcr import _plate_wrench

    T, p = loaded.tips, loaded.p
    n, d = T[:, 12:15], T[:, :3] - p
    mom = d[:, [1, 2, 0]] * n[:, [2, 0, 1]] - d[:, [2, 0, 1]] * n[:, [1, 2, 0]] + T[:, 15:18]
    assert np.array_equal(_plate_wrench(T, p), np.concatenate([n.sum(axis=0), mom.sum(axis=0)]))
    L, s = robot.L, robot.force_scale / robot.L
    Dm = np.diag([1, 1, 1, L, L, L])
    C = tip_compliance(loaded)
    for M in (C, C - 2.0 * np.max(np.abs(C)) * np.outer(np.eye(6)[0], np.eye(6)[0])):
        Cs = Dm @ M @ Dm * s
        assert pk.positive_definite(M, L, s) == bool(np.all(np.linalg.eigvalsh(0.5 * (Cs + Cs.T)) > 0))
    assert pk.positive_definite(C, L, s) and not pk.positive_definite(-C, L, s)


def test_solutions_carry_their_exact_jacobian(robot, loaded):
    """Chord Jacobians (coarse grid) serve the iteration only: every converged warm solve returns the exact
    Jacobian at its own point, bitwise the one a fresh tangent integration there gives."""
    rng = np.random.default_rng(7)
    for _ in range(12):
        q, tau = loaded.q + 0.3e-3 * rng.standard_normal(6), loaded.tau + 0.5 * rng.standard_normal(6)
        st = sense_tip_wrench(robot, q, tau, guess=loaded)
        assert st._J_here
        prob = _Problem(robot, st.q, mode="FM", F=st.F, M=st.M)
        _, _, J = prob.evaluate(st.w, st.p, st.R, tangent=True)
        assert np.array_equal(st._J, J)
