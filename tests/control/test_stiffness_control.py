"""Stiffness controller (eqs. 2.1-2.2, 2.8-2.9) in quasi-static closed loop: the issue's acceptance numbers.

Closed-loop runs here are noise-free unless a test says otherwise, with few
masses (0, 0.3, 0.6 kg) and few cycles; ``crest stiffness`` runs the full
experiment.  With the controller's model equal to the true robot the loop's
fixed point satisfies eq. 2.1 exactly, so the slopes are exact to the
solver tolerance (measured ~1e-9 relative); the issue's bounds are asserted.
"""

import math

import numpy as np
import pytest

from crest.control import (
    DISSERTATION_KD,
    SensorNoise,
    Series,
    SpringEnvironment,
    StiffnessController,
    commanded_pose,
    damped_step,
    dissertation_series,
    expected_stiffness,
    fit_stiffness,
    fit_youngs_modulus,
    monotone_alpha,
    run_series,
    simulate_calibration,
    simulate_closed_loop,
    stiffness_target,
)
from crest.mechanics import PCR, actuation_jacobian, forward_kinetostatics, nominal_pose, tip_compliance
from crest.mechanics._lie import se3, se3_exp, se3_log

QUICK = {"axial_masses": (0.0, 0.3, 0.6), "transverse_masses": (0.0, 0.3, 0.6)}
NONE = SensorNoise.none()


@pytest.fixture(scope="module")
def robot():
    return PCR()


@pytest.fixture(scope="module")
def g0(robot):
    return nominal_pose(robot)


def slopes(true_robot, model, K_d, series, **kw):
    out = {}
    for s in series:
        rows = run_series(true_robot, model, s, K_d, noise=NONE, settle=5, **kw)
        k, _ = fit_stiffness([r["force_N"] for r in rows], [r["displacement_m"] for r in rows])
        out[s.name] = k
    return out


# --- the law ---------------------------------------------------------------


def test_law_fixed_point():
    """Eq. 2.2 leaves p_t = p_c exactly when eq. 2.1 holds; otherwise moves by beta times the error."""
    K = np.diag([500.0, 200.0, 1000.0])
    p_r = np.array([0.0, 0.0, 0.29])
    p = p_r + [0.01, -0.02, 0.003]
    F = K @ (p - p_r)
    p_c = np.array([0.001, 0.002, 0.3])
    assert np.allclose(stiffness_target(p, F, p_r, p_c, K, beta=1.0), p_c, rtol=0, atol=1e-15)
    dF = np.array([1.0, 0.0, 0.0])
    assert np.allclose(stiffness_target(p, F + dF, p_r, p_c, K, beta=0.5) - p_c, 0.5 * np.linalg.solve(K, dF), rtol=0, atol=1e-15)


def test_damped_step_and_commanded_pose(robot, g0):
    """Eq. 2.8 with alpha scales the Newton step; eq. 2.9 predicts the pose reached, to first order."""
    st = forward_kinetostatics(robot, np.zeros(6))
    J = actuation_jacobian(st)
    g_t = g0 @ se3_exp([1e-3, -2e-3, 0.5e-3, 0.01, 0.0, -0.005])
    q1 = damped_step(np.zeros(6), J, st.g, g_t, alpha=0.5)
    assert np.allclose(J @ q1, 0.5 * se3_log(np.linalg.inv(st.g) @ g_t), rtol=0, atol=1e-12)
    g_c = commanded_pose(st.g, J, q1, np.zeros(6))
    reached = forward_kinetostatics(robot, q1, guess=st).g
    # first order in a ~1 mm / 0.3 deg step: second-order error ~1e-6 m
    assert np.max(np.abs(se3_log(np.linalg.inv(reached) @ g_c))) < 1e-5


# --- acceptance ----------------------------------------------------------


def test_matched_model_every_series_within_1_percent(robot):
    for K_d in DISSERTATION_KD:
        series = dissertation_series(robot, **QUICK)
        for name, k in slopes(robot, robot, K_d, series).items():
            assert abs(k - K_d) / K_d < 0.01, (K_d, name, k)


@pytest.fixture(scope="module")
def calibrated(robot):
    """True robot E = 207 GPa, the model's 10 % low; E calibrated from simulated tracker data."""
    model = robot.with_E(0.9 * robot.E)
    q, F, d = simulate_calibration(robot, readings=25, rng=np.random.default_rng(7))
    fit = fit_youngs_modulus(model, q, F, d)
    return model, fit


def test_modulus_error_then_calibration(robot, calibrated):
    model, fit = calibrated
    series = dissertation_series(model, **QUICK)
    K_d = 500.0
    wrong = slopes(robot, model, K_d, series)
    err = {n: abs(k - K_d) / K_d for n, k in wrong.items()}
    # the errors are there, and (as the dissertation observed) larger for transverse than axial loads
    assert max(err["transverse-nominal"], err["transverse-translated"], err["transverse-bent"]) > 0.02
    for pose in ("nominal", "translated"):
        assert err[f"transverse-{pose}"] > 5 * err[f"axial-{pose}"]
    # calibration (25-reading tracker averages, 12 loads) recovers E to within its few-percent sigma
    assert abs(fit.E - robot.E) < 3 * fit.std and fit.std < 0.05 * robot.E
    fixed = slopes(robot, robot.with_E(fit.E), K_d, dissertation_series(robot.with_E(fit.E), **QUICK))
    for name, k in fixed.items():
        assert abs(k - K_d) / K_d < 0.02, (name, k)


def test_anisotropic_stiffness_per_axis(robot, g0):
    K_d = np.diag([500.0, 200.0, 1000.0])
    for axis, k_axis in enumerate(np.diag(K_d)):
        u = np.zeros(3)
        u[axis] = -1.0
        s = Series(f"axis{axis}", "test", "nominal", g0, tuple(u), (0.0, 0.3, 0.6))
        rows = run_series(robot, robot, s, K_d, noise=NONE, settle=5)
        F = np.array([r["force_N"] for r in rows])
        d_axis = -np.array([(r["dx_m"], r["dy_m"], r["dz_m"])[axis] for r in rows])
        k, _ = fit_stiffness(F, d_axis)
        assert abs(k - k_axis) / k_axis < 0.02
        assert expected_stiffness(K_d, u) == pytest.approx(k_axis)
        # and no cross-axis motion (eq. 2.1 with a diagonal K_d)
        off = [np.hypot(*[(r["dx_m"], r["dy_m"], r["dz_m"])[j] for j in range(3) if j != axis]) for r in rows]
        assert max(off) < 1e-6


def test_stiffer_than_natural(robot, g0):
    """K_d three times the robot's own transverse stiffness is achieved within 2 %."""
    C = tip_compliance(forward_kinetostatics(robot, np.zeros(6)))
    u = np.array([1.0, 0.0, 0.0])
    k_nat = 1.0 / (u @ C[:3, :3] @ u)
    assert 3000 < k_nat < 6000  # this robot: ~4.2e3 N/m sideways
    K_d = 3 * k_nat
    s = Series("x", "transverse", "nominal", g0, tuple(-u), (0.0, 0.3, 0.6))
    rows = run_series(robot, robot, s, K_d, noise=NONE, settle=5)
    k, _ = fit_stiffness([r["force_N"] for r in rows], [r["displacement_m"] for r in rows])
    assert abs(k - K_d) / K_d < 0.02 and k > 2.5 * k_nat


def test_rigid_contact_converges_without_oscillation(robot, g0):
    """A 1e5 N/m wall 1 mm beside the plate, reference 6 mm into it, beta = 1.

    Steady state: the robot rests on the wall with F = K_d (p - p_r), so
    |F| = K_d (5 mm - F / K_e).  alpha from the scalar analysis (half the
    monotone bound) -> the contact force rises monotonically to it.
    """
    K_d, K_e = 500.0, 1e5
    C = tip_compliance(forward_kinetostatics(robot, np.zeros(6)))
    k_nat = 1.0 / C[0, 0]
    alpha = 0.5 * monotone_alpha(k_nat, K_d, K_e)
    wall = SpringEnvironment(K_e, anchor=tuple(g0[:3, 3] + [1e-3, 0, 0]), normal=(-1.0, 0.0, 0.0))
    g_r = se3(np.eye(3), g0[:3, 3] + [6e-3, 0, 0])
    ctl = StiffnessController(robot, K_d, g_r, beta=1.0, alpha=alpha)
    run = simulate_closed_loop(robot, ctl, wall, np.zeros(6), 80, noise=NONE)
    Fx = -run.F[:, 0]  # contact force magnitude (pushes toward -x)
    contact = np.nonzero(Fx > 0)[0]
    assert len(contact) > 10
    Fs = Fx[contact[0] :]
    F_expected = K_d * 5e-3 / (1 + K_d / K_e)
    assert Fs[-1] == pytest.approx(F_expected, rel=1e-4)
    # monotone: no overshoot, no oscillation.  Round-off: the wall force is K_e times a
    # position solved to 1e-12 L = 3e-13 m, i.e. ~3e-8 N
    assert np.all(np.diff(Fs) >= -1e-7)
    assert np.all(Fs <= F_expected + 1e-7)


def test_compliant_contact_series_springs(robot, g0):
    """A 200 N/m spring: the plate settles where K_d (p - p_r) balances the spring (springs in series)."""
    K_d, K_e = 500.0, 200.0
    anchor = g0[:3, 3] + [1e-3, 0, 0]
    env = SpringEnvironment(K_e, anchor=tuple(anchor), normal=(-1.0, 0.0, 0.0))
    g_r = se3(np.eye(3), g0[:3, 3] + [10e-3, 0, 0])
    ctl = StiffnessController(robot, K_d, g_r, beta=1.0, alpha=1.0)
    run = simulate_closed_loop(robot, ctl, env, np.zeros(6), 25, noise=NONE)
    x_exp = (K_d * g_r[0, 3] + K_e * anchor[0]) / (K_d + K_e)
    assert run.p[-1, 0] == pytest.approx(x_exp, abs=1e-8)
    assert np.allclose(run.p[-1, 1:], g0[1:3, 3], rtol=0, atol=1e-8)


def test_noise_is_seeded_and_averages_out(robot, g0):
    """Dissertation noise: reproducible per seed; slope error within 3 fitted sigmas."""
    s = Series("t", "transverse", "nominal", g0, (math.cos(math.radians(195)), math.sin(math.radians(195)), 0.0), (0.0, 0.2, 0.4, 0.6))
    kw = dict(noise=SensorNoise(), settle=2, average=15)
    a = run_series(robot, robot, s, 500.0, rng=np.random.default_rng(3), **kw)
    b = run_series(robot, robot, s, 500.0, rng=np.random.default_rng(3), **kw)
    assert [r["displacement_m"] for r in a] == [r["displacement_m"] for r in b]
    k, k_std = fit_stiffness([r["force_N"] for r in a], [r["displacement_m"] for r in a])
    assert abs(k - 500.0) < 3 * k_std + 1e-9
    assert k_std < 0.1 * 500.0


def test_rigid_contact_undamped_is_not_monotone(robot, g0):
    """The same wall with alpha = 1 (far above the bound): the loop overshoots (the analysis is not vacuous)."""
    from crest.mechanics import KinetostaticsError

    wall = SpringEnvironment(1e5, anchor=tuple(g0[:3, 3] + [1e-3, 0, 0]), normal=(-1.0, 0.0, 0.0))
    ctl = StiffnessController(robot, 500.0, se3(np.eye(3), g0[:3, 3] + [6e-3, 0, 0]), beta=1.0, alpha=1.0)
    try:
        run = simulate_closed_loop(robot, ctl, wall, np.zeros(6), 8, noise=NONE)
    except KinetostaticsError:
        return  # diverged until the robot could not hold the wall's force
    Fx = -run.F[:, 0]
    assert np.any(np.diff(Fx[Fx > 0]) < 0) or Fx.max() > 2 * 500.0 * 5e-3
