"""PCR kinetostatics (eqs. 2.3-2.7) against known solutions."""

import math

import numpy as np
import pytest

from crest.mechanics import (
    PCR,
    KinetostaticsError,
    actuation_jacobian,
    forward_kinetostatics,
    inverse_kinetostatics,
    nominal_pose,
    sense_tip_wrench,
    tip_compliance,
)
from crest.mechanics._lie import se3, so3_exp, so3_log

U195 = np.array([math.cos(math.radians(195)), math.sin(math.radians(195)), 0.0])


@pytest.fixture(scope="module")
def robot():
    return PCR()


@pytest.fixture(scope="module")
def nominal(robot):
    return forward_kinetostatics(robot, np.zeros(6))


def test_geometry_defaults(robot):
    # the dissertation's robot: rods 0.3 m / 1.4 mm, radii 0.12 and 0.11 m, pairs +-18.6 and +-10 deg
    assert robot.L == 0.3 and robot.diameter == 1.4e-3
    assert np.allclose(np.linalg.norm(robot.base_points, axis=1), 0.12, rtol=0, atol=1e-15)
    assert np.allclose(np.linalg.norm(robot.plate_points, axis=1), 0.11, rtol=0, atol=1e-15)
    deg = np.degrees(robot.base_angles)
    assert np.allclose(deg, [-18.6, 18.6, 101.4, 138.6, 221.4, 258.6], atol=1e-12)
    # plate pair centres 60 deg from the base pairs, +-10 deg about them
    assert np.allclose(np.degrees(robot.plate_angles), [-50, 50, 70, 170, 190, 290], atol=1e-12)


def test_symmetric_axial_load(robot, nominal):
    """3-fold + mirror symmetry: equal rod forces summing to the load, no lateral motion or rotation."""
    F = np.array([0.0, 0.0, -5.0])
    st = forward_kinetostatics(robot, np.zeros(6), F, guess=nominal)
    assert st.converged
    # round-off level: forces to 1e-9 N, positions to 1e-12 m (residual tolerance 1e-12 scaled)
    assert np.allclose(st.tau, F[2] / 6, rtol=0, atol=1e-9)
    assert abs(st.tau.sum() - F[2]) < 1e-9
    assert np.all(np.abs(st.p[:2]) < 1e-12)
    assert np.linalg.norm(so3_log(st.R)) < 1e-12
    assert st.p[2] < nominal.p[2]  # it sinks


def test_rods_meet_plate(robot):
    """Eqs. 2.4-2.5 hold along the returned rods: tips at p + R r_i with R_i(L) = R."""
    st = forward_kinetostatics(robot, [0.01, -0.005, 0.0, 0.004, 0.002, -0.003], 2.0 * U195, [0.0, 0.05, 0.0])
    sol = st.rods()
    assert np.allclose(sol.p[:, -1], st.p + robot.plate_points @ st.R.T, rtol=0, atol=1e-12)
    # eq. 2.5 (the rotation part of R^T R_i(L)) to round-off; the RK4 R drifts off SO(3) by ~4e-9
    assert np.max(np.abs(so3_log(np.einsum("ji,bjk->bik", st.R, sol.R[:, -1])))) < 1e-12
    assert np.allclose(sol.R[:, -1], st.R, rtol=0, atol=1e-8)
    assert np.allclose(sol.p[:, 0, 2], st.q, rtol=0, atol=0)  # p_i(0).e3 = q_i
    # eq. 2.3 at the tips
    assert np.allclose(sol.n[:, -1].sum(axis=0), st.F, rtol=0, atol=1e-10)
    mom = np.cross(sol.p[:, -1] - st.p, sol.n[:, -1]).sum(axis=0) + sol.m[:, -1].sum(axis=0)
    assert np.allclose(mom, st.M, rtol=0, atol=1e-10)


@pytest.mark.parametrize(
    "q, F, M",
    [
        (np.zeros(6), [0.0, 0.0, -5.0], [0.0, 0.0, 0.0]),
        (np.zeros(6), 5.0 * U195, [0.0, 0.0, 0.0]),
        ([0.01, -0.005, 0.02, 0.004, 0.012, -0.003], [1.0, -2.0, -3.0], [0.05, -0.02, 0.03]),
    ],
)
def test_fk_consistency(robot, nominal, q, F, M):
    """FK_{q,tau} on the tau FK_{q,F,M} predicts recovers F, M and the pose (issue: 1e-6 N, 1e-9 m)."""
    fwd = forward_kinetostatics(robot, q, F, M, guess=nominal)
    for guess in (None, nominal):  # cold and warm
        est = sense_tip_wrench(robot, q, fwd.tau, guess=guess)
        assert np.all(np.abs(est.F - fwd.F) < 1e-6)
        assert np.all(np.abs(est.M - fwd.M) < 1e-6)
        assert np.all(np.abs(est.p - fwd.p) < 1e-9)
        assert np.linalg.norm(so3_log(est.R.T @ fwd.R)) < 1e-9


def test_translation_invariance(robot, nominal):
    """All strokes up by d: the plate rises by exactly d, load cells unchanged."""
    d = 0.0123
    st = forward_kinetostatics(robot, np.full(6, d), guess=nominal)
    assert np.allclose(st.p, nominal.p + [0, 0, d], rtol=0, atol=1e-12)
    assert np.allclose(st.tau, nominal.tau, rtol=0, atol=1e-9)


def test_parallel_rods_stiffness():
    """Straight vertical rods (plate points above base points): closed-form stiffness.

    Plate stiffness K = C^-1 (other DOFs held): axial 6 EA/L; transverse
    6 k_r with the guided (fixed-fixed) Timoshenko rod k_r = 1/(L^3/12EI + L/GA);
    twist 6 (k_r r^2 + GJ/L).  The unloaded rods are straight, the response
    linear; RK4 is exact for the cubic deflection, the central difference of
    the linearization is exact for a linear map up to round-off (~1e-7).
    """
    straight = PCR(plate_radius=0.12, plate_half_angle=-math.radians(18.6), plate_rotation=0.0)
    st = forward_kinetostatics(straight, np.zeros(6))
    assert np.allclose(st.p, [0, 0, straight.L], rtol=0, atol=1e-14)
    K = np.linalg.inv(tip_compliance(st))
    rod = straight.rod
    kr = 1 / (rod.L**3 / (12 * rod.E * rod.I) + rod.L / (rod.G * rod.A))
    assert K[2, 2] == pytest.approx(6 * rod.E * rod.A / rod.L, rel=1e-6)
    assert K[0, 0] == pytest.approx(6 * kr, rel=1e-6)
    assert K[1, 1] == pytest.approx(6 * kr, rel=1e-6)
    assert K[5, 5] == pytest.approx(6 * (kr * 0.12**2 + rod.G * rod.J / rod.L), rel=1e-6)


def test_compliance_matches_finite_differences(robot, nominal):
    """Small-load plate compliance vs central differences of FK_{q,F,M} (h = 0.01 N / N m).

    Truncation of the h-difference on this mildly nonlinear map is ~1e-5 of
    the column scale (measured 1.3e-5): asserted at 1e-4.
    """
    C = tip_compliance(nominal)
    h = 1e-2
    for j in range(6):
        W = np.zeros(6)
        W[j] = h
        a = forward_kinetostatics(robot, np.zeros(6), W[:3], W[3:], guess=nominal)
        b = forward_kinetostatics(robot, np.zeros(6), -W[:3], -W[3:], guess=nominal)
        col = np.concatenate([(a.p - b.p) / (2 * h), so3_log(a.R @ b.R.T) / (2 * h)])
        assert np.max(np.abs(col - C[:, j])) < 1e-4 * np.max(np.abs(C[:, j]))
    # the dissertation robot is far stiffer axially than transversely
    K = np.linalg.inv(C[:3, :3])
    assert K[2, 2] > 10 * K[0, 0]


def test_actuation_jacobian_matches_finite_differences(robot, nominal):
    J = actuation_jacobian(nominal)
    h = 1e-5
    for j in range(6):
        dq = np.zeros(6)
        dq[j] = h
        a = forward_kinetostatics(robot, dq, guess=nominal)
        b = forward_kinetostatics(robot, -dq, guess=nominal)
        col = np.concatenate([nominal.R.T @ (a.p - b.p) / (2 * h), so3_log(b.R.T @ a.R) / (2 * h)])
        # central differences over 1e-5 m: truncation ~1e-10, round-off ~1e-9 relative; measured 4e-7
        assert np.max(np.abs(col - J[:, j])) < 1e-5 * np.max(np.abs(J))
    # equal strokes lift the plate straight up, one for one
    assert np.allclose(J @ np.ones(6), [0, 0, 1, 0, 0, 0], rtol=0, atol=1e-7)


def test_inverse_kinetostatics_reaches_pose(robot, nominal):
    g0 = nominal.g
    g = se3(so3_exp([0.0, math.radians(15), 0.0]), g0[:3, 3] + [0.03, 0.0, 0.0])
    st = inverse_kinetostatics(robot, g, F=[0.0, 0.0, -2.0])
    assert np.allclose(st.p, g[:3, 3], rtol=0, atol=1e-10)
    assert np.linalg.norm(so3_log(st.R.T @ g[:3, :3])) < 1e-10
    assert np.allclose(nominal_pose(robot), g0, rtol=0, atol=1e-12)


def test_unholdable_load_is_an_error(robot, nominal):
    # 300 N of compression buckles the rods (Euler, fixed-fixed: 4 pi^2 EI / L^2 = 17 N per rod)
    with pytest.raises(KinetostaticsError, match="residual"):
        forward_kinetostatics(robot, np.zeros(6), [0.0, 0.0, -300.0], guess=nominal)


def test_unreachable_pose_is_an_error(robot, nominal):
    g = nominal.g.copy()
    g[0, 3] += 0.3  # the plate a rod length sideways
    with pytest.raises(KinetostaticsError, match="pose error"):
        inverse_kinetostatics(robot, g)


def test_bad_arguments(robot):
    with pytest.raises(ValueError, match="6 finite"):
        forward_kinetostatics(robot, np.zeros(5))
    with pytest.raises(ValueError, match="tau"):
        sense_tip_wrench(robot, np.zeros(6), [0.0, np.nan, 0, 0, 0, 0])


def test_sensing_tracks_the_load_branch(robot, nominal):
    """FK_{q,tau} is not unique at large loads; warm starts that follow the load stay on its branch.

    Along -x, 8 N: the straight homotopy from the unloaded robot (a cold start) lands on a second,
    stable equilibrium with the same q and tau (F_x = +11.08 N) -- a genuine solution, as
    FK_{q,F,M} with that wrench confirms.  Sensing warm-started from the previous estimate in
    1 N steps recovers every load to 1e-6 N.
    """
    est = nominal
    true = nominal
    for fx in np.arange(1.0, 13.0, 1.0):
        true = forward_kinetostatics(robot, np.zeros(6), [-fx, 0.0, 0.0], guess=true)
        est = sense_tip_wrench(robot, true.q, true.tau, guess=est)
        assert np.all(np.abs(est.F - true.F) < 1e-6) and np.all(np.abs(est.M) < 1e-6)
    at8 = forward_kinetostatics(robot, np.zeros(6), [-8.0, 0.0, 0.0], guess=nominal)
    other = sense_tip_wrench(robot, at8.q, at8.tau)
    assert other.F[0] > 10.0  # the other branch
    again = forward_kinetostatics(robot, at8.q, other.F, other.M, guess=other)
    assert np.allclose(again.tau, at8.tau, rtol=0, atol=1e-6)
